"""Solvability witnesses (issue 9): for every scene of a set, a collision-free parking found by Hybrid A*
with the generous budget (its node expansions; no time limit) or, where it finds none, by the wider
search planner (beam 128, step fractions (1.0, 0.5, 0.25)); each plan is replayed through the env
before it counts (:func:`drip_lite.planners.solvability_witness`). Writes data/results/witnesses.json
and prints, per level, how many scenes have a witness.

    nice -n 19 env OMP_NUM_THREADS=1 .venv/bin/python benchmarks/witnesses.py
        [--scenes data/scenes/test.json] [--out data/results/witnesses.json] [--resume] [--limit N]

The file is rewritten (to a temporary name, then renamed) after every scene, so an interrupted run
keeps what it did; ``--resume`` skips the scenes already in it. Scenes are taken with the levels
interleaved, so that a partial run covers every level. ``complete`` says whether every scene
of the set is in it. Poses are rounded to mm / 1e-4 rad and actions to 1e-6, which keeps the file
small; the replay check ran on the unrounded plan.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

from drip_lite.planners import GENEROUS_BUDGET, WIDE_SEARCH, solvability_witness  # noqa: E402
from drip_lite.scenes import LEVEL_NAMES, load_scenes  # noqa: E402

BUDGET = replace(GENEROUS_BUDGET, max_seconds=float("inf"))
"""the generous budget in node expansions only, so that a witness does not depend on the machine's load"""


def rounded_poses(poses: np.ndarray) -> list:
    return [[round(float(x), 3), round(float(y), 3), round(float(t), 4)] for x, y, t in poses]


def write_atomic(path: Path, doc: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, separators=(",", ":")))
    os.replace(tmp, path)


def per_level(entries: list[dict]) -> dict:
    table = {}
    for level in LEVEL_NAMES:
        sel = [e for e in entries if e["level"] == level]
        table[level] = {
            "scenes": len(sel),
            "witnesses": sum(e["witness"] for e in sel),
            "by_hybrid_astar": sum(e["found_by"] == "hybrid_astar" for e in sel),
            "by_search": sum(e["found_by"] == "search" for e in sel),
        }
    return table


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", default="data/scenes/test.json")
    parser.add_argument("--out", default="data/results/witnesses.json")
    parser.add_argument("--resume", action="store_true", help="keep the scenes already in --out")
    parser.add_argument("--limit", type=int, default=None, help="stop after this many new scenes")
    args = parser.parse_args()
    scenes = load_scenes(args.scenes)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    entries: dict[int, dict] = {}
    if args.resume and out.exists():
        old = json.loads(out.read_text())
        if old.get("scenes_file") != args.scenes:
            raise SystemExit(f"{out} holds witnesses of {old.get('scenes_file')!r}; expected {args.scenes!r}")
        entries = {e["index"]: e for e in old["entries"]}
    # levels interleaved (hard, medium, normal, hard, ...), so that a partial run covers every level
    by_level = [[i for i, s in enumerate(scenes) if s.level == lv and i not in entries] for lv in LEVEL_NAMES]
    todo = [i for group in itertools.zip_longest(*by_level) for i in group if i is not None][: args.limit]
    doc = {
        "scenes_file": args.scenes,
        "hybrid_astar_budget": {
            k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(BUDGET).items() if k != "max_seconds"
        },
        "search": {k: (list(v) if isinstance(v, tuple) else v) for k, v in WIDE_SEARCH.items()},
        "load_average_at_start": os.getloadavg(),
    }
    t0 = time.perf_counter()
    for i in tqdm(todo, desc="witnesses", unit="scene"):
        s = scenes[i]
        w = solvability_witness(s, BUDGET)
        entry = {
            "index": i,
            "kind": s.kind,
            "level": s.level,
            "witness": w["witness"],
            "found_by": w["found_by"],
            "seconds": round(w["seconds"], 3),
            "hybrid_astar": {
                k: (round(v, 3) if isinstance(v, float) else v) for k, v in w["hybrid_astar"].items()
            },
            "search": None
            if w["search"] is None
            else {k: (round(v, 3) if isinstance(v, float) else v) for k, v in w["search"].items()},
        }
        if w["found_by"] is not None:
            entry |= {
                "verified": w["verified"],
                "steps": w["steps"],
                "path_length": round(w["path_length"], 3),
                "gear_shifts": w["gear_shifts"],
                "actions": [[round(float(a), 6), round(float(b), 6)] for a, b in w["actions"]],
                "poses": rounded_poses(w["poses"]),
            }
        entries[i] = entry
        listed = [entries[k] for k in sorted(entries)]
        doc |= {"complete": len(entries) == len(scenes), "entries": listed, "per_level": per_level(listed)}
        write_atomic(out, doc)
    listed = [entries[k] for k in sorted(entries)]
    print(f"{len(todo)} scenes in {time.perf_counter() - t0:.0f} s; {len(listed)} of {len(scenes)} in {out}")
    print(f"  {'level':8s} {'scenes':>6s} {'witness':>8s} {'by HA*':>7s} {'by search':>9s}")
    for level, row in per_level(listed).items():
        print(
            f"  {level:8s} {row['scenes']:6d} {row['witnesses']:8d} {row['by_hybrid_astar']:7d} "
            f"{row['by_search']:9d}"
        )


if __name__ == "__main__":
    main()
