"""The command line: ``python -m drip_lite COMMAND ...`` (also installed as ``drip-lite``).

Commands appear here as the modules that implement them land (ARCHITECTURE.md, "Public names").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drip_lite.config import PROFILES


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from drip_lite.reproduce import reproduce

    timings = reproduce(args.profile)
    print(f"reproduce ({args.profile}): {len(timings)} notebooks in {sum(timings.values()):.0f} s")
    return 0


def _int_at_least(low: int, what: str):
    """argparse type: an integer >= ``low`` (argparse names the flag in its error); ``what`` says what
    the number is, for the message."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not an integer; expected {what} >= {low}"
            ) from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} is below {low}; expected {what} >= {low}")
        return value

    return parse


# numpy's default_rng([seed, i]) takes no negative entropy, hence seeds >= 0
_positive_int = _int_at_least(1, "a number of scenes")
_seed = _int_at_least(0, "a seed")


def _scene_file(text: str) -> str:
    """argparse type: a path a scene file can be written to (not a directory, parent not a file)."""
    path = Path(text)
    if not text:
        raise argparse.ArgumentTypeError("is empty; expected the path of a JSON file")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory; expected the path of a JSON file")
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: {parent} is a file, not a directory")
    return text


def _cmd_scenes(args: argparse.Namespace) -> int:
    from drip_lite.scenes import generate_scenes, save_scenes, split_levels

    scenes = generate_scenes(args.n, args.seed, split=args.split, progress=True)
    meta = {
        "split": args.split,
        "n": args.n,
        "seed": args.seed,
        "command": f"python -m drip_lite scenes --split {args.split} --n {args.n} --seed {args.seed}",
    }
    try:
        save_scenes(scenes, args.out, meta=meta)
    except OSError as e:
        print(f"drip-lite scenes: could not write --out {args.out}: {e}", file=sys.stderr)
        return 1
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
    p.add_argument("--n", type=_positive_int, required=True, help="number of scenes (>= 1)")
    p.add_argument(
        "--seed", type=_seed, required=True, help="seed >= 0; scene i draws from default_rng([seed, i])"
    )
    p.add_argument(
        "--out", type=_scene_file, required=True, help="output JSON file (written whole or not at all)"
    )
    p.set_defaults(func=_cmd_scenes)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
