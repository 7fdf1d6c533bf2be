"""Throughput of drip_lite.reeds_shepp, side by side with the independent implementation.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reeds_shepp.py [--quick]

Prints, measured in one run on the same random poses (R = 2.5 m, both poses uniform in a
24 m x 24 m square, headings uniform):
- batched shortest_length (numba kernel) in poses/s at N = 1, 64, 4096, 65536,
- the straightforward numpy version of the same formulas (the baseline that motivated numba),
- the reference, rsplan (pure Python, one query at a time; timed on up to 2000 of the N poses,
  since its cost per query does not depend on N), and the ratios,
- how many of the compared poses disagree with the reference by more than 1e-9 m,
- single-query latency of shortest_length / shortest_path / all_paths, the batched
  candidates() throughput, and sample throughput.
Each figure is the best of several repeats (timing noise on a shared machine only adds time).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, before numpy loads a BLAS
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse  # noqa: E402
import itertools  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402

from drip_lite import reeds_shepp as rs  # noqa: E402

RADIUS = 2.5  # [m]
EXTENT = 12.0  # [m], poses in [-EXTENT, EXTENT]^2
TOLERANCE = 1e-9  # [m], agreement with the reference
POOL = 65536  # distinct poses cycled through at every N


def random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(-EXTENT, EXTENT, (n, 2)), rng.uniform(-math.pi, math.pi, n)])


def best_times(fn, repeats: int, min_time: float = 0.05) -> tuple[float, float]:
    """Best wall time and best CPU time of this thread [s] of one call of fn.

    fn is called in loops of at least min_time. On a shared machine the wall time also counts
    the time the process waited for a core; the thread's CPU time does not.
    """
    fn()  # warm-up (compilation, caches)
    loops = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(loops):
            fn()
        if time.perf_counter() - t0 >= min_time:
            break
        loops *= 4
    wall = cpu = math.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        for _ in range(loops):
            fn()
        wall = min(wall, (time.perf_counter() - t0) / loops)
        cpu = min(cpu, (time.thread_time() - c0) / loops)
    return wall, cpu


def best_time(fn, repeats: int) -> float:
    return best_times(fn, repeats)[0]


def reference():
    """rsplan's shortest length [m] of one query, or None when rsplan is not installed."""
    try:
        from rsplan import planner
    except ImportError:
        return None

    def length(start, goal) -> float:
        paths = planner._solve_path(tuple(start), tuple(goal), RADIUS, 1.0)
        return min(p.total_length for p in paths)

    return length


def rate(n: int, seconds: float) -> str:
    return f"{n / seconds / 1e6:8.3f} M/s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and reference poses")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    ref_cap = 300 if args.quick else 2000

    rng = np.random.default_rng(0)
    ref = reference()
    threads = os.environ["OMP_NUM_THREADS"]
    print(f"reeds-shepp shortest_length, 1 core (OMP_NUM_THREADS={threads}), R = {RADIUS} m")
    versions = f"numba {numba.__version__}, numpy {np.__version__}"
    print(f"{versions}; best of {repeats} repeats; wall time unless marked CPU time")
    print()
    head = f"{'N':>7} | {'drip_lite (numba)':>17} | {'(CPU time)':>10} | {'numpy baseline':>14}"
    head += f" | {'rsplan (per query)':>18}"
    print(head + f" | {'numba/rsplan':>12} | {'numba/numpy':>11} | {'compared':>8} | disagree")
    print("-" * (len(head) + 48))
    compared = disagree = 0
    for n in (1, 64, 4096, 65536):
        # distinct batches in turn: repeating one small batch would let the branch predictor
        # learn its poses and flatter the small-N figures
        batches = [(random_poses(rng, n), random_poses(rng, n)) for _ in range(max(1, POOL // n))]
        start, goal = batches[0]
        turn = itertools.cycle(batches)
        t_fast, c_fast = best_times(lambda t=turn: rs.shortest_length(*next(t), RADIUS), repeats)
        t_np = best_time(lambda t=turn: rs._shortest_length_numpy(*next(t), RADIUS), max(2, repeats // 2))
        cells = [f"{n:>7}", f"{rate(n, t_fast):>17}", f"{rate(n, c_fast):>10}", f"{rate(n, t_np):>14}"]
        if ref is None:
            cells += [f"{'(rsplan absent)':>18}", f"{'-':>12}", f"{t_np / t_fast:10.1f}x", f"{0:>8}", "-"]
        else:
            m = min(n, ref_cap)
            s_ref, g_ref = start[:m], goal[:m]
            t_ref = best_time(lambda s=s_ref, g=g_ref: [ref(a, b) for a, b in zip(s, g, strict=True)], 2) / m
            ours = rs.shortest_length(s_ref, g_ref, RADIUS)
            theirs = np.array([ref(a, b) for a, b in zip(s_ref, g_ref, strict=True)])
            bad = int(np.sum(np.abs(ours - theirs) > TOLERANCE))
            compared, disagree = compared + m, disagree + bad
            cells += [
                f"{rate(1, t_ref):>18}",
                f"{t_ref * n / t_fast:11.0f}x",
                f"{t_np / t_fast:10.1f}x",
                f"{m:>8}",
                f"{bad}",
            ]
        print(" | ".join(cells))
    print()
    if ref is not None:
        print(f"agreement with rsplan: {disagree} of {compared} poses differ by more than {TOLERANCE:g} m")
    else:
        print("rsplan not installed (`pip install -e .[reference]`): no reference column")

    # single queries, as the environment makes them (one pose pair, Python floats)
    pairs = [
        (tuple(a), tuple(b)) for a, b in zip(random_poses(rng, 4096), random_poses(rng, 4096), strict=True)
    ]
    q = itertools.cycle(pairs)
    print()
    print("single query (one pose pair of Python floats; 4096 distinct pairs in turn)")
    for name, fn in (
        ("shortest_length", lambda: rs.shortest_length(*next(q), RADIUS)),
        ("shortest_length(max_gear_changes=1)", lambda: rs.shortest_length(*next(q), RADIUS, 1)),
        ("shortest_path", lambda: rs.shortest_path(*next(q), RADIUS)),
        ("shortest_path(max_gear_changes=1)", lambda: rs.shortest_path(*next(q), RADIUS, 1)),
        ("all_paths", lambda: rs.all_paths(*next(q), RADIUS)),
    ):
        print(f"  {name:<38} {best_time(fn, repeats) * 1e6:8.1f} us")

    # candidates: every evaluation for a batch, as the environment's expansion uses it
    n = 4096
    start, goal = random_poses(rng, n), random_poses(rng, n)
    t_c = best_time(lambda: rs.candidates(start, goal, RADIUS), repeats)
    x, y, phi = rs._normalise(start, goal, RADIUS)
    t_cn = best_time(lambda: rs._candidates_numpy(x, y, phi), max(2, repeats // 2))
    print()
    print(f"candidates (all 44 evaluations, unpruned), N = {n}")
    print(f"  drip_lite (numba) {rate(n, t_c)}   numpy version {rate(n, t_cn)}   ratio {t_cn / t_c:.1f}x")

    # sample: poses every 0.1 m along shortest paths
    step = 0.1  # [m]
    starts, goals = random_poses(rng, 200), random_poses(rng, 200)
    paths = [rs.shortest_path(a, b, RADIUS) for a, b in zip(starts, goals, strict=True)]
    n_out = sum(len(rs.sample(p, a, step)) for p, a in zip(paths, starts, strict=True))
    t = best_time(lambda: [rs.sample(p, a, step) for p, a in zip(paths, starts, strict=True)], repeats)
    print()
    print(
        f"sample(step={step} m) on 200 shortest paths, mean length {np.mean([p.length for p in paths]):.1f} m"
    )
    per_path = f"{t / len(paths) * 1e6:.1f} us per path ({n_out / len(paths):.0f} poses)"
    print(f"  {n_out / t / 1e6:.3f} M poses/s, {per_path}")


if __name__ == "__main__":
    main()
