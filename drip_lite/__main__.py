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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drip-lite", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("reproduce", help="run the whole pipeline (the numbered notebooks) under a profile")
    p.add_argument("--profile", choices=PROFILES, default="full")
    p.set_defaults(func=_cmd_reproduce)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
