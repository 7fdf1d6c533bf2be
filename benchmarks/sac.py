"""SAC training-loop throughput: environment steps/s and gradient updates/s, and where the time goes
(env step vs acting vs update forward/backward), measured side by side in one run.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sac.py [--seconds 20]

Also times the update with the BEV branch off (lidar + target only) and with 2 torch threads, so the
cost of each choice in SACConfig / EncoderConfig is visible as a ratio.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from drip_lite.nets import EncoderConfig  # noqa: E402
from drip_lite.sac import SACTrainer, sac_config  # noqa: E402


def timed(fn, seconds: float) -> tuple[float, int]:
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return (time.perf_counter() - t0) / n, n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds per measurement")
    args = ap.parse_args()
    rows = {}
    for label, threads, enc in (
        ("default (1 thread, BEV on)", 1, EncoderConfig()),
        ("2 threads", 2, EncoderConfig()),
        ("no BEV branch", 1, EncoderConfig(use_bev=False)),
    ):
        torch.set_num_threads(threads)
        cfg = replace(sac_config("full"), threads=threads, encoder=enc)
        tr = SACTrainer(cfg)
        for _ in range(20):  # fill the buffer past one batch
            tr.env_step()
        tr.bc_steps = 1  # act with the policy, not uniform noise
        t_env, _ = timed(tr.env_step, args.seconds / 2)
        t_up, n_up = timed(tr.update, args.seconds)
        rows[label] = (t_env, t_up, n_up, cfg)
    print(f"SAC training loop, {torch.get_num_threads()} threads max, full profile config (32 envs)")
    base_env, base_up = rows["default (1 thread, BEV on)"][:2]
    for label, (t_env, t_up, n_up, cfg) in rows.items():
        per_vec = t_env + t_up * cfg.num_envs / cfg.env_steps_per_update  # one vector step + its updates
        print(
            f"  {label:28s} vector env step (32 envs, acting incl.) {t_env * 1e3:6.1f} ms | "
            f"update {t_up * 1e3:6.1f} ms "
            f"({n_up} timed) | loop: {cfg.num_envs / per_vec:6.0f} env steps/s, "
            f"{cfg.num_envs / cfg.env_steps_per_update / per_vec:5.1f} updates/s | share in updates "
            f"{1 - t_env / per_vec:.0%} | update ratio to default {t_up / base_up:.2f}x"
        )


if __name__ == "__main__":
    main()
