"""Inference time per planning step at batch 1 on one CPU core, every diffusion method side by side
(issue 8 goal: DRIP <= 2 ms per planning step with >= 4x fewer network evaluations than DP).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/inference.py [--sac FILE] [--checkpoints DIR] [--calls N]

What is timed is ``policy.act(obs, rng)`` of :class:`drip_lite.diffusion.DiffusionPolicy` (the evaluation
harness's call: numpy observation in, numpy actions out) on one start observation of a generated scene; the
env step is not included. Weights are untrained unless ``--sac`` names a SAC checkpoint (the prior); timing
depends on the network shapes and the number of network evaluations, not on the weights. The policies are
timed round-robin (one call of each in turn, in a fresh random order each turn, ``rounds`` x ``calls`` times)
so that load from other processes falls on all of them alike; the figures are medians, of wall-clock time and
of the thread's CPU time. The RL prior row (one pass of the SAC encoder + actor
and a Gaussian draw) is the cost floor every prior-started method pays on top of its chain.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from drip_lite import diffusion as D  # noqa: E402
from drip_lite.checkpoints import load_checkpoint  # noqa: E402
from drip_lite.env import ParkingCore  # noqa: E402
from drip_lite.evaluate import BasePolicy  # noqa: E402
from drip_lite.nets import (  # noqa: E402
    EncoderConfig,
    GaussianActorHead,
    ObservationEncoder,
    encoder_config_dict,
    obs_to_tensor,
)
from drip_lite.scenes import generate_scenes  # noqa: E402


class PriorSample(BasePolicy):
    """a ~ N(mu_RL, sigma_RL^2) from the SAC prior: the reference row (what a prior start costs by itself)."""

    name = "rl_prior"

    def __init__(self, prior: D.RLPrior):
        self.prior = prior
        self.n_network_evals = 0
        self.n_encoder_evals = 1

    @torch.inference_mode()
    def act(self, obs, rng):
        mu, sigma = self.prior.moments(obs_to_tensor(obs))
        z = torch.as_tensor(rng.standard_normal(mu.shape), dtype=torch.float32)
        return np.clip((mu + sigma * z).numpy().astype(np.float64), -1.0, 1.0)


def random_sac(seed: int = 0) -> dict:
    torch.manual_seed(seed)
    c = EncoderConfig()
    return {
        "encoder": ObservationEncoder(c).state_dict(),
        "encoder_config": encoder_config_dict(c),
        "actor": GaussianActorHead(c.latent_dim).state_dict(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sac", default=None, help="SAC checkpoint for the prior (default: random weights)")
    parser.add_argument("--calls", type=int, default=40, help="timed calls per policy per round")
    parser.add_argument("--rounds", type=int, default=5, help="rounds of round-robin timing")
    parser.add_argument(
        "--checkpoints",
        default=None,
        help="folder with the trained METHOD.pt files (data/checkpoints): time the shipped models at their "
        "own k* (Eq. (17) on the dataset) instead of untrained ones at k*/K = 0.2",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)

    sac = load_checkpoint(args.sac, kinds=("sac",)) if args.sac else random_sac()
    policies: dict[str, BasePolicy] = {}
    for method in D.METHOD_NAMES:
        if args.checkpoints:
            policies[method] = D.load_diffusion_policy(f"{args.checkpoints}/{method}.pt", method)
        else:
            model, prior = D.untrained(method, sac, k_star=20)  # k*/K = 0.2, Table I's ratio
            policies[method] = D.DiffusionPolicy(model, prior)
    model, prior = D.untrained("drip_il", sac, k_star=20)
    for ratio in (0.1, 0.4):
        policies[f"drip_il k*/K={ratio}"] = D.DiffusionPolicy(model, prior, k_ratio=ratio)
    policies["rl_prior (reference)"] = PriorSample(D.RLPrior.from_state(sac))

    scenes = generate_scenes(2, seed=0, split="val")
    core = ParkingCore(scenes[:1], 1)
    core.reset(np.array([0]), np.array([0]))
    obs = core.observe()
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {name: [] for name in policies}
    cpu: dict[str, list[float]] = {name: [] for name in policies}
    for p in policies.values():  # warm-up
        for _ in range(5):
            p.act(obs, rng)
    names = list(policies)
    order_rng = np.random.default_rng(1)
    for _ in range(args.rounds):
        for _ in range(args.calls):
            for name in order_rng.permutation(names):  # a fresh order each turn: no policy always goes first
                p = policies[name]
                t0, c0 = time.perf_counter(), time.thread_time()
                p.act(obs, rng)
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.thread_time() - c0)
    ms = {name: float(np.median(t) * 1e3) for name, t in times.items()}
    cpu_ms = {name: float(np.median(t) * 1e3) for name, t in cpu.items()}

    n = args.rounds * args.calls
    print(f"diffusion inference per planning step, batch 1, 1 CPU thread, median of {n} calls (round-robin)")
    print(f"  load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    head = (
        f"{'method':<26} {'ms/step':>8} {'x DP':>6} {'cpu ms':>7} {'x DP':>6} {'eps_theta calls':>16} "
        f"{'encoders':>9}"
    )
    print("  " + head)
    for name, p in policies.items():
        print(
            f"  {name:<26} {ms[name]:8.3f} {ms[name] / ms['dp']:6.2f} {cpu_ms[name]:7.3f} "
            f"{cpu_ms[name] / cpu_ms['dp']:6.2f} {p.n_network_evals:>16d} {p.n_encoder_evals:>9d}"
        )
    print("  (ms/step: wall clock; cpu ms: this thread's CPU time, not inflated by waiting for a busy core)")
    drip, dp = policies["drip_il"], policies["dp"]
    fewer = dp.n_network_evals / drip.n_network_evals
    worst = max(ms["drip_il"], ms["drip_rl"])
    verdict = "met" if worst <= 2.0 and fewer >= 4 else "NOT met"
    print(
        f"goal: DRIP <= 2 ms with >= 4x fewer network evaluations than DP: DRIP (IL) {ms['drip_il']:.3f} ms, "
        f"DRIP (RL) {ms['drip_rl']:.3f} ms, {fewer:.0f}x fewer evaluations ({verdict})"
    )


if __name__ == "__main__":
    main()
