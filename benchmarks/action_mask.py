"""The lidar action mask's cost (drip_lite.action_mask), measured side by side in one run.

    PYTHONPATH=. OMP_NUM_THREADS=1 .venv/bin/python benchmarks/action_mask.py [--seconds S]

Prints, on the observations of N = 256 rows spread over the validation scenes (10 steps into an episode
of the shipped SAC prior, so some rows sit near obstacles): the time of one ``safe_fraction`` call with
the compiled kernel and with the array program, and of one planning step of the shipped prior with and
without the mask (``LidarMaskedPolicy``: up to 8 draws, only blocked rows drawing again), with the ratios.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from drip_lite.action_mask import LidarMaskedPolicy, safe_fraction  # noqa: E402
from drip_lite.env import ParkingCore  # noqa: E402
from drip_lite.policies import load_policy  # noqa: E402
from drip_lite.scenes import load_scenes  # noqa: E402


def timed(fn, seconds: float) -> float:
    """Median seconds per call over ``seconds`` of repeated calls (after one warm-up call)."""
    fn()
    times, t_end = [], time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0, help="seconds per measurement")
    args = ap.parse_args()
    torch.set_num_threads(1)
    scenes = load_scenes("data/scenes/val.json")
    n = 256
    core = ParkingCore(scenes, n)
    core.reset(np.arange(n), np.arange(n) % len(scenes))
    prior = load_policy("data/checkpoints/sac.pt")
    rng = np.random.default_rng(0)
    for _ in range(10):
        core.step(prior.act(core.observe(), rng))
        ended = np.flatnonzero(core.status != 0)
        core.reset(ended, ended % len(scenes))
    obs = core.observe()
    actions = prior.act(obs, rng)
    masked = LidarMaskedPolicy(prior)
    rows = {
        "safe_fraction, compiled kernel": lambda: safe_fraction(actions, obs["lidar"], kernel="numba"),
        "safe_fraction, array program": lambda: safe_fraction(actions, obs["lidar"], kernel="numpy"),
        "SAC prior, one planning step": lambda: prior.act(obs, rng),
        "SAC prior + mask, one planning step": lambda: masked.act(obs, rng),
    }
    t = {name: timed(fn, args.seconds) for name, fn in rows.items()}
    f = safe_fraction(actions, obs["lidar"])
    print(
        f"action mask, N = {n} rows, 1 thread; "
        f"{np.mean(f < 1):.0%} of the prior's actions here are not fully safe"
    )
    for name, s in t.items():
        print(f"  {name:38s} {s * 1e3:8.2f} ms")
    kernel_ratio = t["safe_fraction, array program"] / t["safe_fraction, compiled kernel"]
    step_ratio = t["SAC prior + mask, one planning step"] / t["SAC prior, one planning step"]
    print(f"  array / compiled: {kernel_ratio:.1f}x; masked / plain planning step: {step_ratio:.1f}x")


if __name__ == "__main__":
    main()
