"""Search-planner demonstrations for a scene set, split over processes (issue 23: the wide training split).

:func:`drip_lite.rollouts.plan_demonstrations` plans one scene after another and is resumable, but one file
cannot take two writers. This script gives each process every n-th scene (``--part i/n``, its own
resumable file ``<out stem>.part<i>of<n>.json``) and ``--merge`` joins the finished parts into the one
file SAC reads (``SACConfig.demo_file``), refusing parts that are incomplete or planned with other settings.
Planning the 1,400 wide training scenes takes hours on this machine (a failed parallel search runs its whole
depth: ~12 s a scene, loaded), so run it in the background:

    for i in 0 1; do nohup nice -n 5 env OMP_NUM_THREADS=1 .venv/bin/python tools/plan_demos.py \\
        --scenes data/scenes/wide/train.json --out data/demos/search_train_wide.json --part $i/2 \\
        > build/demos_$i.log 2>&1 & done
    .venv/bin/python tools/plan_demos.py --scenes data/scenes/wide/train.json \\
        --out data/demos/search_train_wide.json --merge 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from drip_lite.files import atomic_write_text, repo_relative
from drip_lite.rollouts import DEMO_PLANNER, plan_demonstrations
from drip_lite.scenes import load_scenes


def part_path(out: Path, i: int, n: int) -> Path:
    return out.with_name(f"{out.stem}.part{i}of{n}.json")


def merge(out: Path, scenes_file: str, n_scenes: int, n: int) -> dict:
    """Join parts 0..n-1 of ``out`` into ``out``; a ValueError names what is missing or inconsistent."""
    merged = {"planner": DEMO_PLANNER, "scenes_file": scenes_file, "plans": {}, "failed": [], "seconds": {}}
    for i in range(n):
        path = part_path(out, i, n)
        if not path.exists():
            raise ValueError(f"{path} is missing: plan it with --part {i}/{n}")
        part = json.loads(path.read_text())
        if part["planner"] != DEMO_PLANNER or part["scenes_file"] != scenes_file:
            raise ValueError(f"{path} was planned with {part['planner']} on {part['scenes_file']}")
        want = {str(k) for k in range(i, n_scenes, n)}
        done = set(part["plans"]) | {str(k) for k in part["failed"]}
        if done != want:
            raise ValueError(f"{path}: {len(want - done)} of its {len(want)} scenes are not planned yet")
        merged["plans"].update(part["plans"])
        merged["failed"].extend(part["failed"])
        merged["seconds"].update(part["seconds"])
    merged["plans"] = dict(sorted(merged["plans"].items(), key=lambda kv: int(kv[0])))
    merged["failed"].sort()
    merged["seconds"] = dict(sorted(merged["seconds"].items(), key=lambda kv: int(kv[0])))
    atomic_write_text(out, json.dumps(merged))
    return merged


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path, help="the merged demonstration file")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--part", help="i/n: plan scenes i, i + n, i + 2n, ... into this part's file")
    g.add_argument("--merge", type=int, metavar="N", help="join the N finished parts into --out")
    args = p.parse_args(argv)
    scenes = load_scenes(args.scenes)
    scenes_file = repo_relative(args.scenes)
    if args.merge is not None:
        try:
            d = merge(args.out, scenes_file, len(scenes), args.merge)
        except ValueError as e:
            print(f"plan_demos: {e}", file=sys.stderr)
            return 1
        print(f"{args.out}: {len(d['plans'])} of {len(scenes)} scenes planned successfully")
        return 0
    i, n = (int(x) for x in args.part.split("/"))
    if not 0 <= i < n:
        print(f"plan_demos: --part {args.part}: expected i/n with 0 <= i < n", file=sys.stderr)
        return 2
    plan_demonstrations(
        scenes, part_path(args.out, i, n), scenes_file=scenes_file, indices=list(range(i, len(scenes), n))
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
