"""Are the levels honest? Success per level of a uniform-random policy (with and without the analytic
expansion) and of a simple search planner, on a scene set; plus HOPE's parallel figures rebuilt in our
layout with our goal 0.25 m off the kerb (issue 4), the re-creation that environment.md ("How our levels
relate to HOPE's") compares with HOPE's own scenes (issue 7).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/levels.py [--scenes data/scenes/test.json]
        [--episodes 20] [--planner-scenes 10] [--seed 0] [--kerb-gaps 0.1 0.25 0.45]

``--kerb-gaps`` re-runs the parallel scenes with the goal moved towards or away from the kerb (HOPE draws
the goal's depth from a range; environment.md, "Goal depth"). Measure it on a freshly generated set, never
on test.json.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from drip_lite.env import ParkingCore, footprints_hit, outside_bounds  # noqa: E402
from drip_lite.evaluate import run_policy_episodes, success_by_level  # noqa: E402
from drip_lite.planners import search_plan  # noqa: E402
from drip_lite.scenes import (  # noqa: E402
    HOPE_LEVELS,
    LEVEL_NAMES,
    Scene,
    generate_scene,
    load_scenes,
    scene_problems,
)
from drip_lite.vehicle import PAPER_SUV  # noqa: E402

EMPTY = "–"
"""what a cell with nothing in it prints (no scene of that level and kind), instead of nan% or 0/0"""


def rate(value: float, width: int) -> str:
    """A success rate as a percentage right-aligned in ``width`` characters; :data:`EMPTY` when NaN
    (``success_by_level`` gives NaN for a cell without episodes)."""
    return f"{EMPTY:>{width}s}" if np.isnan(value) else f"{value:{width}.1%}"


def count(k: int, n: int, sep: str = "/") -> str:
    """``k/n`` (or ``k of n``), or :data:`EMPTY` when there is nothing to count (n = 0)."""
    return f"{k}{sep}{n}" if n else EMPTY


def print_table(title: str, table: dict) -> None:
    print(title)
    print(f"  {'level':8s} {'bay':>7s} {'parallel':>9s} {'all':>7s} {'episodes':>9s}")
    for level in LEVEL_NAMES:
        row = table[level]
        print(
            f"  {level:8s} {rate(row['bay'], 7)} {rate(row['parallel'], 9)} {rate(row['all'], 7)} "
            f"{row['episodes']:9d}"
        )


def lane_poses_with_free_path(scene, step: float = 0.3) -> tuple[int, int]:
    """(free lane poses, of them with a free RS path to the goal): "expansion from good poses"."""
    depth, top = scene.slot[:, 1].max(), scene.bounds[3]
    xs = np.arange(-9.0, 9.0, step)
    ys = np.arange(depth + 0.3, top - 0.3, 0.2)
    ths = np.radians(np.arange(-45, 46, 5))
    poses = np.stack(np.meshgrid(xs, ys, ths, indexing="ij"), -1).reshape(-1, 3)
    core = ParkingCore([scene], len(poses))
    core.reset(np.arange(len(poses)), np.zeros(len(poses), dtype=np.int64))
    core.pose[:] = poses
    fp = PAPER_SUV.footprint(poses)[:, None]
    idx = core.scene
    bad = footprints_hit(fp, core.scene_obstacles[idx], core.scene_mask[idx])[:, 0]
    bad |= outside_bounds(fp, core.scene_bounds[idx])[:, 0]
    free = np.flatnonzero(~bad)
    return free.size, int((core.expand(free) >= 0).sum())


def with_kerb_gap(scene: Scene, gap: float) -> Scene:
    """``scene`` (parallel) with its goal moved across the slot so the car's kerb side sits ``gap`` [m]
    off the kerb (y = 0); the generator centres the car, 0.25 m off the kerb in a W + 0.5 m deep slot.
    HOPE draws this depth from a range (0.1-0.9 m, median about 0.45 m, measured on HOPE's generator
    output, issue 7)."""
    goal = scene.goal.copy()
    goal[1] = gap + 0.5 * PAPER_SUV.width  # rear-axle centre [m]; heading 0, along the kerb
    return Scene(scene.kind, scene.level, scene.start, goal, scene.slot, scene.obstacles, scene.bounds)


def print_kerb_gaps(scenes: list[Scene], gaps: list[float], args: argparse.Namespace) -> None:
    """Random play and the planner on the parallel scenes with the goal at each kerb gap, side by side."""
    parallel = [s for s in scenes if s.kind == "parallel"]
    print(
        "parallel goals moved across the slot: kerb gap g = the car's kerb side to the kerb [m] "
        f"({len(parallel)} parallel scenes; random {args.episodes} episodes per scene; planner beam 48 "
        f"on {args.planner_scenes} per level; wider = beam 128, steps 1 / 0.5 / 0.25 s_max, "
        "on the same hard ones)"
    )
    levels = (
        " ".join(f"{lvl:>8s}" for lvl in LEVEL_NAMES) + "  " + " ".join(f"{lvl:>6s}" for lvl in LEVEL_NAMES)
    )
    print(f"  {'g [m]':>6s} {'valid':>7s}  {'random + expansion':^26s}  {'planner':^20s}  {'wider':>6s}")
    print(f"  {'':6s} {'':7s}  {levels}  {'hard':>6s}")
    for gap in gaps:
        moved = [with_kerb_gap(s, gap) for s in parallel]
        ok = [m for m, p in zip(moved, scene_problems(moved), strict=True) if not p]
        res = run_policy_episodes(ok, episodes_per_scene=args.episodes, seed=args.seed) if ok else None
        table = success_by_level(ok, res) if ok else {lvl: {"all": float("nan")} for lvl in LEVEL_NAMES}
        cells = []
        for level in LEVEL_NAMES:
            picked = [s for s in ok if s.level == level][: args.planner_scenes]
            won = [
                search_plan(s, beam=48, step_fractions=(1.0, 0.4), seed=args.seed)["success"] for s in picked
            ]
            cells.append(count(sum(won), len(won)))
        hard = [s for s in ok if s.level == "hard"][: args.planner_scenes]
        wide = [
            search_plan(s, beam=128, step_fractions=(1.0, 0.5, 0.25), seed=args.seed)["success"] for s in hard
        ]
        print(
            f"  {gap:6.2f} {count(len(ok), len(moved)):>7s}  "
            + " ".join(rate(table[lvl]["all"], 8) for lvl in LEVEL_NAMES)
            + "  "
            + " ".join(f"{c:>6s}" for c in cells)
            + f"  {count(sum(wide), len(wide)):>6s}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", default="data/scenes/test.json")
    parser.add_argument("--episodes", type=int, default=20, help="random-policy episodes per scene")
    parser.add_argument(
        "--planner-scenes", type=int, default=10, help="scenes per (level, kind) for the planner"
    )
    parser.add_argument("--hope-scenes", type=int, default=6, help="HOPE-figure parallel scenes per level")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--kerb-gaps",
        type=float,
        nargs="*",
        default=[],
        help="also run the parallel scenes with the goal this far off the kerb [m] (e.g. 0.1 0.25 0.45)",
    )
    args = parser.parse_args()
    scenes = load_scenes(args.scenes)
    print(
        f"{args.scenes}: {len(scenes)} scenes, vehicle rear-axle radius {PAPER_SUV.min_turning_radius:.2f} m"
    )

    t0 = time.perf_counter()
    res = run_policy_episodes(scenes, episodes_per_scene=args.episodes, seed=args.seed)
    print_table(
        f"uniform-random policy + analytic expansion, {args.episodes} episodes per scene "
        f"({time.perf_counter() - t0:.0f} s)",
        success_by_level(scenes, res),
    )
    t0 = time.perf_counter()
    res = run_policy_episodes(
        scenes, episodes_per_scene=args.episodes, seed=args.seed, analytic_expansion=False
    )
    print_table(
        f"uniform-random policy, no expansion ({time.perf_counter() - t0:.0f} s)",
        success_by_level(scenes, res),
    )

    t0 = time.perf_counter()
    picked = []
    for level in LEVEL_NAMES:
        for kind in ("bay", "parallel"):
            picked += [i for i, s in enumerate(scenes) if s.level == level and s.kind == kind][
                : args.planner_scenes
            ]
    plans = [search_plan(scenes[i], beam=48, step_fractions=(1.0, 0.4), seed=args.seed) for i in picked]
    fake = {"scene": np.array(picked), "success": np.array([p["success"] for p in plans])}
    print_table(
        f"beam-search planner (beam 48, 20 actions, expansion at every node), {args.planner_scenes} "
        f"scenes per level and kind ({time.perf_counter() - t0:.0f} s)",
        success_by_level(scenes, fake),
    )
    steps = [p["steps"] for p in plans if p["success"]]
    if steps:
        print(f"  planner steps when successful: median {np.median(steps):.0f}, max {max(steps)}")

    t0 = time.perf_counter()
    hard = [i for i in picked if scenes[i].level == "hard"]
    wide = [search_plan(scenes[i], beam=128, step_fractions=(1.0, 0.5, 0.25), seed=args.seed) for i in hard]
    took = time.perf_counter() - t0
    for kind in ("bay", "parallel"):
        won = [w["success"] for i, w in zip(hard, wide, strict=True) if scenes[i].kind == kind]
        print(
            f"  wider search (beam 128, steps 1 / 0.5 / 0.25 s_max), hard {kind}: {count(sum(won), len(won))}"
            f" ({took:.0f} s for both)"
        )

    print(
        "HOPE's parallel figures with the paper's car (rear-axle radius "
        f"{PAPER_SUV.min_turning_radius:.2f} m):"
    )
    for level, spec in HOPE_LEVELS["parallel"].items():
        hope = [
            generate_scene("parallel", level, np.random.default_rng([99, i]), spec=spec)
            for i in range(args.hope_scenes)
        ]
        if not hope:
            print(f"  {level:7s} {EMPTY} (--hope-scenes 0)")
            continue
        counts = [lane_poses_with_free_path(s) for s in hope]
        wins = [search_plan(s, beam=48, step_fractions=(1.0, 0.4), seed=args.seed)["success"] for s in hope]
        lengths = [s.slot[:, 0].max() - s.slot[:, 0].min() for s in hope]
        print(
            f"  {level:7s} slot {min(lengths):.2f}-{max(lengths):.2f} m: lane poses with a free RS path "
            f"{count(sum(c[1] for c in counts), sum(c[0] for c in counts), ' of ')} free ones; "
            f"planner parks {count(sum(wins), len(wins))}"
        )
    if args.kerb_gaps:
        print_kerb_gaps(scenes, args.kerb_gaps, args)


if __name__ == "__main__":
    main()
