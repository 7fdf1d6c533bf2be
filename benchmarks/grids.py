"""Occupancy-grid scenes (drip_lite.grids), one core, measured side by side in one run (issue 11 goals).

    PYTHONPATH=. OMP_NUM_THREADS=1 .venv/bin/python benchmarks/grids.py [--seconds S]

Prints: the time to load a 400 x 400 grid (40 m x 40 m at 0.1 m: a garage of four rows of bays with
parked cars as imperfect blobs, pillars and speckle, drawn with drip_lite.grids.GridCanvas) split into
reading the PNG, merging the cells and building + validating the scene; how many obstacles the cells
become (one per cell, the row runs, the row-run partition merged vertically, the greedy cover that
load_grid uses); and the env's batched steps/s (N = 256, uniform random actions, full observation) on
each grid scene with the default config (the obstacle window, ``EnvConfig.obstacle_window``, where it
applies: column "window") and without the window (every obstacle every step), and on a generated
scene, measured in interleaved rounds in the same run (medians), with the ratios generated / grid.
Rates are per second of this process's CPU time (``time.process_time``, one thread), so that other
work on a shared machine does not enter them.
Goals: load <= 1 s; grid steps/s within 2x of a generated scene's.

Measured (shared 2-core machine, ``--seconds 1.5``, expansion off, ratio generated / grid, two runs):
big_garage 1.87x / 1.23x, garage_bay 1.35x / 1.51x, garage_turnaround 1.96x / 2.06x, wall_protrusion
1.45x / 1.50x; the code before commit e2c0903 in the same period: 2.37x, 1.85x, 2.37x, 1.75x
(environment.md, "Big maps").
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from drip_lite.env import EnvConfig, ParkingCore, make_vector_env  # noqa: E402
from drip_lite.grids import GridCanvas, load_grid, merge_cells, read_occupancy, save_grid  # noqa: E402
from drip_lite.scenes import generate_scene  # noqa: E402
from drip_lite.vehicle import PAPER_SUV  # noqa: E402

GRIDS = Path(__file__).resolve().parent.parent / "data" / "grids"


def big_garage(seed: int = 0) -> tuple[np.ndarray, dict]:
    """A 40 m x 40 m garage at 0.1 m (400 x 400 cells): four rows of 14 bays (two double rows around two
    aisles), 80 % occupied by jittered rounded cars, pillars every three bays, 40 specks."""
    rng = np.random.default_rng(seed)
    cv = GridCanvas(40.0, 40.0, 0.1)
    for b in ((0, 0, 40, 0.3), (0, 39.7, 40, 40), (0, 0, 0.3, 40), (39.7, 0, 40, 40)):
        cv.box(*b)
    depth, bay, L, W = 5.3, 2.6, PAPER_SUV.length, PAPER_SUV.width
    rows = [(0.3, 1.0), (19.6, -1.0), (20.4, 1.0), (39.7, -1.0)]  # (back edge y, direction into the bay)
    slot = None
    for back, side in rows:
        for i in range(14):
            x0 = 1.0 + i * bay + 0.6 * (i // 3)
            if i % 3 == 0 and i:
                cv.box(x0 - 0.6, back + side * (depth - 0.7) - 0.3, x0, back + side * (depth - 0.7) + 0.3)
            if (back, i) == (0.3, 6):
                slot = (x0 + bay / 2, back + depth / 2)
                continue
            if rng.uniform() < 0.8:
                yaw = (math.pi / 2 if rng.uniform() < 0.5 else -math.pi / 2) + rng.uniform(-0.02, 0.02)
                cy = back + side * (rng.uniform(0.25, 0.5) + L / 2)
                cv.rounded_rectangle(
                    x0 + bay / 2 + rng.uniform(-0.15, 0.15), cy, L, W, yaw, rng.uniform(0.2, 0.35)
                )
    cv.box(19.6, 19.6, 20.4, 20.4)  # the double rows' divider is open but for a pillar
    start = [4.0, 9.4, 0.0]
    keep = [np.array([[slot[0] - 2, 0.3], [slot[0] + 2, 0.3], [slot[0] + 2, 7], [slot[0] - 2, 7]])]
    keep.append(PAPER_SUV.footprint(np.array(start), margin=0.5))
    cv.speckle(40, rng, keep_out=keep)
    meta = {
        "image": "big_garage.png",
        "resolution": 0.1,
        "kind": "bay",
        "slot": {"centre": list(slot), "mouth_heading": math.pi / 2, "width": bay, "depth": depth},
        "start": start,
    }
    return cv.image, meta


def steps_per_s(
    scene, seconds: float, n_envs: int = 256, expansion: bool = False, window: bool = True
) -> float:
    """Env steps per CPU second on ``scene``; ``window``: the default config, or no obstacle window."""
    config = EnvConfig() if window else EnvConfig(obstacle_window=None)
    env = make_vector_env(n_envs, scenes=[scene], seed=0, analytic_expansion=expansion, config=config)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(64, n_envs, 2))
    for t in range(3):  # warm-up
        env.step(actions[t])
    n, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        env.step(actions[n % 64])
        n += 1
    return n * n_envs / (time.process_time() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=3.0, help="CPU time per configuration [s]")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds per grid (medians)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as d:
        image, meta = big_garage()
        path = Path(d) / "big_garage.json"
        save_grid(path, image, meta)
        load_grid(path)  # warm caches (imports, numba kernels of the checks)
        loads, reads, merges = [], [], []
        for _ in range(5):
            t0 = time.process_time()
            big = load_grid(path)
            loads.append(time.process_time() - t0)
            t0 = time.process_time()
            occ = read_occupancy(Path(d) / "big_garage.png")
            t1 = time.process_time()
            rects = merge_cells(occ)
            merges.append(time.process_time() - t1)
            reads.append(t1 - t0)
    load_s, read_s, merge_s = (float(np.median(x)) for x in (loads, reads, merges))
    print(f"occupancy grids, 1 core (OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']})")
    print(
        f"  load_grid, 400 x 400 cells (40 m x 40 m at 0.1 m), median of 5: {load_s * 1e3:7.1f} CPU ms  "
        "(goal <= 1000 ms)"
    )
    print(
        f"    read PNG + thresholds {read_s * 1e3:.1f} ms, merge cells {merge_s * 1e3:.1f} ms, "
        f"scene + validation {max(load_s - read_s - merge_s, 0) * 1e3:.1f} ms"
    )
    grids = {"big_garage (400 x 400)": big}
    for name in ("garage_bay", "garage_turnaround", "wall_protrusion"):
        g = load_grid(GRIDS / f"{name}.json")
        grids[f"{name} ({g.occupied.shape[0]} x {g.occupied.shape[1]})"] = g
    print("  obstacles per grid: occupied cells | row runs | runs merged vertically | greedy cover (used)")
    for name, g in grids.items():
        occ = g.occupied
        runs = int((np.diff(np.pad(occ.astype(np.int8), ((0, 0), (1, 0))), axis=1) == 1).sum())
        print(
            f"    {name:32s} {int(occ.sum()):7d} | {runs:5d} | {len(merge_cells(occ, 'runs')):5d} | "
            f"{g.n_cell_obstacles:4d}"
        )
    assert len(rects) == big.n_cell_obstacles
    generated = generate_scene("bay", "medium", np.random.default_rng([0, 0]))
    print(
        f"  env steps per CPU second, batched N=256, uniform random actions, full observation, "
        f"{args.seconds:g} s each in {args.rounds} interleaved rounds (medians); generated scene: "
        f"bay/medium, {len(generated.obstacles)} obstacles (measured with each grid); "
        "ratio = generated / grid"
    )
    print(
        f"    {'scene':32s} {'obstacles':>9s} {'window':>6s} {'default':>9s} {'none':>9s} {'generated':>10s} "
        f"{'ratio':>7s} {'ratio, none':>11s}"
    )
    steps_per_s(generated, 0.5)  # compile (or load) the kernels before timing anything
    for expansion in (False, True):
        print(f"    analytic expansion {'on (tried every step)' if expansion else 'off'}:")
        for name, g in grids.items():
            # rounds of (generated, window, none), args.seconds in all per configuration; medians, so that
            # a change in the machine's load during one measurement does not decide a ratio
            t = args.seconds / args.rounds
            base, rate, bare = (
                float(np.median(r))
                for r in zip(
                    *[
                        (
                            steps_per_s(generated, t, expansion=expansion),
                            steps_per_s(g.scene, t, expansion=expansion),
                            steps_per_s(g.scene, t, expansion=expansion, window=False),
                        )
                        for _ in range(args.rounds)
                    ],
                    strict=True,
                )
            )
            uses = "on" if ParkingCore([g.scene], 1)._win_centre is not None else "off"
            print(
                f"    {name:32s} {len(g.scene.obstacles):9d} {uses:>6s} {rate:9,.0f} {bare:9,.0f} "
                f"{base:10,.0f} {base / rate:6.2f}x {base / bare:10.2f}x"
                f"{'' if expansion else '  (goal <= 2x)'}"
            )


if __name__ == "__main__":
    main()
