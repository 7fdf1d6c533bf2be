"""SAC training-loop throughput: environment steps/s and gradient updates/s, and where the time goes, measured
side by side in one run (issue 7's goal).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sac.py [--seconds 10]

Rows: the shipped configuration (``sac_config("full")``: lidar + target with the near-field channel, no BEV,
1 torch thread), the same with 2 torch threads, and the same with the BEV branch on (the CNN that the lever
rows of notebook 03 dropped). Per row, the pieces of one pass of the loop (one vector step of 32 envs, then
32 / 8 = 4 gradient updates):

* env physics: ``VectorEnv.step`` (kinematics, collision checks, lidar, BEV, reward, resets);
* acting: the encoder + actor forward pass at batch 32 and the tanh-Gaussian draw;
* bookkeeping: the rest of ``SACTrainer.env_step`` (replay buffer, episode rows);
* update, batch: drawing 256 transitions (a quarter from the demonstrations) and making tensors;
* update, networks: forward + backward + Adam of critics, encoder, actor and alpha, and the Polyak step;

and the loop itself timed as it runs (``env_step`` then 4 ``update``), next to the sum of its parts. The
ratios between rows are what to read: absolute times drift with the machine.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from drip_lite.sac import SACTrainer, _batch_tensors, sac_config  # noqa: E402


def timed(fn, seconds: float) -> float:
    """Mean seconds per call of ``fn`` over about ``seconds`` of calls."""
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return (time.perf_counter() - t0) / n


def measure(cfg, seconds: float) -> dict[str, float]:
    """Seconds per call of each piece of the loop, and of one pass of the loop, for ``cfg``."""
    torch.set_num_threads(cfg.threads)
    tr = SACTrainer(replace(cfg, bc_pretrain_steps=0))
    for _ in range(20):  # fill the buffer past one batch
        tr.env_step()
    tr.bc_steps = 1  # act with the policy, not the uniform warm-up noise
    updates_per_pass = cfg.num_envs // cfg.env_steps_per_update
    a = tr.act(tr.obs)
    t = {
        "env physics": timed(lambda: tr.envs.step(a), seconds / 2),
        "acting": timed(lambda: tr.act(tr.obs), seconds / 2),
        "env_step": timed(tr.env_step, seconds / 2),
        "update, batch": timed(lambda: _batch_tensors(tr._sample(cfg.batch_size), tr.device), seconds / 2),
        "update": timed(tr.update, seconds),
    }

    def one_pass():
        tr.env_step()
        for _ in range(updates_per_pass):
            tr.update()

    t["loop pass"] = timed(one_pass, seconds)
    t["bookkeeping"] = max(t["env_step"] - t["env physics"] - t["acting"], 0.0)
    t["update, networks"] = t["update"] - t["update, batch"]
    t["updates per pass"] = updates_per_pass
    return t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds per measurement")
    args = ap.parse_args()
    shipped = sac_config("full")
    configs = {
        "shipped (1 thread)": shipped,
        "shipped, 2 threads": replace(shipped, threads=2),
        "shipped + BEV branch": replace(shipped, encoder=replace(shipped.encoder, use_bev=True)),
    }
    rows = {label: measure(cfg, args.seconds) for label, cfg in configs.items()}
    n = shipped.num_envs
    print(
        f"SAC training loop, sac_config('full'): {n} envs, "
        f"one update per {shipped.env_steps_per_update} env steps"
    )
    print(
        f"{'':22s} {'env steps/s':>11s} {'updates/s':>9s} {'vs shipped':>10s} {'parts sum':>9s} | share of a "
        "pass: env physics, acting, bookkeeping, update batch, update networks"
    )
    base = rows["shipped (1 thread)"]["loop pass"]
    for label, t in rows.items():
        k = t["updates per pass"]
        parts = {
            "env physics": t["env physics"],
            "acting": t["acting"],
            "bookkeeping": t["bookkeeping"],
            "update batch": k * t["update, batch"],
            "update networks": k * t["update, networks"],
        }
        total = sum(parts.values())
        shares = "  ".join(f"{v / total:5.1%}" for v in parts.values())
        print(
            f"{label:22s} {n / t['loop pass']:11.0f} {k / t['loop pass']:9.1f} {base / t['loop pass']:9.2f}x "
            f"{total / t['loop pass']:8.2f}x | {shares}"
        )
    print("(vs shipped: loop speed relative to the first row; parts sum: the pieces' time over the loop's)")
    for label, t in rows.items():
        print(
            f"{label:22s} ms per call: env physics {t['env physics'] * 1e3:.1f}, "
            f"acting {t['acting'] * 1e3:.1f}, "
            f"update {t['update'] * 1e3:.1f} (batch {t['update, batch'] * 1e3:.1f})"
        )


if __name__ == "__main__":
    main()
