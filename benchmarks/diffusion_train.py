"""Steps per second of the diffusion training loop against its bare step, side by side (issue 22, item 1).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/diffusion_train.py [--pairs N] [--steps S] [--rounds R]

For each method (by default IL ``drip_il``; offline RL ``drip_rl``, 5-step chains, and ``dql``, 25-step
chains) and batch size (64, 256),
:func:`drip_lite.diffusion.train` runs S steps on a synthetic dataset with the rollout dataset's shapes (a
32 x 32 BEV, 36 lidar rays, the 6-D target; the values do not change the cost) and the shipped prior's
encoder, with its step function (``training._train_step``: the loss, backward and AdamW step, the critics'
TD step first for RL) wrapped in a stopwatch. Two figures per run, side by side:

- **loop**: from the first step's start to the last step's end, over S: what a step of the loop costs as a
  user runs it (drawing the batch from numpy and making tensors of it, the step, the loss history, the
  progress bar), without the set-up;
- **bare**: the time inside the step function alone, over S.

Times are this process's CPU seconds (one torch thread), not wall seconds, so that other processes on a
busy machine do not enter them; each configuration runs ``rounds`` times and is read as its median. The
ratio loop / bare is what this prints (the goal: <= 1.2). Step budgets are sized from the loop's rate.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from drip_lite import diffusion as D  # noqa: E402
from drip_lite.diffusion import training  # noqa: E402
from drip_lite.nets import EncoderConfig, GaussianActorHead, ObservationEncoder, encoder_config_dict  # noqa: E402


def synthetic_data(n: int, seed: int = 0) -> D.TransitionData:
    """A dataset of ``n`` transitions with the rollout file's shapes and dtypes (values random)."""
    rng = np.random.default_rng(seed)

    def obs():
        return {
            "bev": (rng.random((n, 32, 32)) < 0.2).astype(np.uint8),
            "lidar": rng.uniform(0.0, 10.0, (n, 36)).astype(np.float32),
            "target": rng.normal(size=(n, 6)).astype(np.float32),
        }

    return D.TransitionData(
        obs=obs(),
        action=rng.uniform(-1, 1, (n, 2)),
        mu_rl=rng.uniform(-0.5, 0.5, (n, 2)),
        sigma_rl=np.full((n, 2), 0.15),
        reward=rng.normal(size=n),
        next_obs=obs(),
        done=(rng.random(n) < 0.1).astype(np.float64),
    )


def sac_like(encoder: EncoderConfig) -> dict:
    """A SAC checkpoint dict of the shipped prior's shapes (random weights)."""
    return {
        "kind": "sac",
        "encoder": ObservationEncoder(encoder).state_dict(),
        "encoder_config": encoder_config_dict(encoder),
        "actor": GaussianActorHead(encoder.latent_dim).state_dict(),
    }


def loop_and_bare(method: str, data, sac: dict, batch: int, steps: int) -> tuple[float, float]:
    """One run of ``train`` for ``steps`` steps with its step function wrapped in a stopwatch: (the loop's
    CPU seconds per step, from the first step's start to the last step's end; the step's own) [s]."""
    step = training._train_step
    marks = {"first": None, "last": None, "inside": 0.0}

    def timed_step(*args, **kwargs):
        t0 = time.process_time()
        marks["first"] = t0 if marks["first"] is None else marks["first"]
        out = step(*args, **kwargs)
        marks["last"] = time.process_time()
        marks["inside"] += marks["last"] - t0
        return out

    cfg = D.DiffusionConfig(batch_size=batch, max_steps=steps, epochs=1e6)
    training._train_step = timed_step
    try:
        D.train(method, data, cfg, sac=sac, seed=0, progress=True)
    finally:
        training._train_step = step
    return (marks["last"] - marks["first"]) / steps, marks["inside"] / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=8192, help="dataset size (the shipped one has 56,528)")
    ap.add_argument("--steps", type=int, default=100, help="gradient steps per run")
    ap.add_argument("--rounds", type=int, default=3, help="runs per configuration (read as the median)")
    ap.add_argument("--methods", nargs="+", default=["drip_il", "drip_rl", "dql"], choices=D.METHOD_NAMES)
    args = ap.parse_args()
    torch.set_num_threads(1)
    data = synthetic_data(args.pairs)
    encoder = EncoderConfig(use_bev=False, lidar_near_m=0.5)  # the shipped prior's encoder
    sac = sac_like(encoder)
    threads = torch.get_num_threads()
    print(f"torch {torch.__version__}, {threads} thread, {args.pairs} pairs, {args.steps} steps, CPU seconds")
    print(f"{'method':<10}{'batch':>6}{'loop steps/s':>15}{'bare steps/s':>15}{'loop / bare':>13}")
    for method in args.methods:
        for batch in (64, 256):
            runs = np.array([loop_and_bare(method, data, sac, batch, args.steps) for _ in range(args.rounds)])
            lo, ba = float(np.median(runs[:, 0])), float(np.median(runs[:, 1]))
            print(f"{method:<10}{batch:>6}{1 / lo:>15.1f}{1 / ba:>15.1f}{lo / ba:>13.2f}", flush=True)


if __name__ == "__main__":
    main()
