"""The command line: ``python -m drip_lite COMMAND ...`` (also installed as ``drip-lite``).

Commands appear here as the modules that implement them land (DESIGN.md, "CLI").
"""

from __future__ import annotations

import argparse
import sys

from drip_lite.config import PROFILES


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from drip_lite.reproduce import reproduce

    timings = reproduce(args.profile)
    print(f"reproduce ({args.profile}): {len(timings)} notebooks in {sum(timings.values()):.0f} s")
    return 0


def _cmd_scenes(args: argparse.Namespace) -> int:
    from drip_lite.scenes import generate_scenes, save_scenes, split_levels

    if args.n <= 0:
        print(f"--n is {args.n}; expected a positive number of scenes", file=sys.stderr)
        return 2
    scenes = generate_scenes(args.n, args.seed, split=args.split, progress=True)
    meta = {
        "split": args.split,
        "n": args.n,
        "seed": args.seed,
        "command": f"python -m drip_lite scenes --split {args.split} --n {args.n} --seed {args.seed}",
    }
    save_scenes(scenes, args.out, meta=meta)
    levels = split_levels(args.split, args.n)
    counts = ", ".join(f"{lvl} {levels.count(lvl)}" for lvl in ("normal", "medium", "hard"))
    print(f"wrote {len(scenes)} scenes ({counts}; bay and parallel alternating) to {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drip-lite", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("reproduce", help="run the whole pipeline (the numbered notebooks) under a profile")
    p.add_argument("--profile", choices=PROFILES, default="full")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("scenes", help="generate a scene set (environment.md, 'Scenes')")
    p.add_argument(
        "--split",
        required=True,
        help="name of the split; 'test' has equal thirds per level, "
        "any other name the paper's 2:3:2 (hard : medium : normal)",
    )
    p.add_argument("--n", type=int, required=True, help="number of scenes")
    p.add_argument("--seed", type=int, required=True, help="seed; scene i draws from default_rng([seed, i])")
    p.add_argument("--out", required=True, help="output JSON file")
    p.set_defaults(func=_cmd_scenes)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
