"""Our SAC next to stable-baselines3's SAC on the same env, budget and wall time (issue 7).

Both run plain SAC (no demonstrations, no BC, no demo starts) on the training scenes with 32 envs, one
gradient step per 8 environment steps, batch 256, gamma 0.98, for the same wall time; both are then
evaluated by the same harness on the validation scenes (2 sampled episodes per scene, from the true
start). SB3 sees the same Dict observation through its default ``MultiInputPolicy`` (the 32 x 32 BEV is
not a 3-D image space, so SB3 flattens it into an MLP). Ours uses, by ``--encoder``:

* ``bev`` (default): ``EncoderConfig()``, the BEV CNN + lidar + target encoder that the full profile had when
  ``data/results/sac_vs_sb3.json`` was measured (15 minutes each, 21bfcb9);
* ``shipped``: the shipped prior's encoder, ``sac_config("full").encoder`` (no BEV, the near-field lidar
  channel); its table is ``data/results/sac_vs_sb3_shipped_encoder.json``.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sac_vs_sb3.py --minutes 15 --which ours --encoder shipped \
        --out data/results/sac_vs_sb3_shipped_encoder.json &
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sac_vs_sb3.py --minutes 15 --which sb3 \
        --out data/results/sac_vs_sb3_shipped_encoder.json

(the two sides side by side, one core each; each merges its row into the file when it ends)

stable-baselines3 is a benchmark-only extra (``pip install -e .[benchmark]``), not a runtime dependency.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from drip_lite.evaluate import BasePolicy, run_episodes, summarize  # noqa: E402
from drip_lite.files import write_json  # noqa: E402
from drip_lite.nets import EncoderConfig  # noqa: E402
from drip_lite.sac import SACPolicy, sac_config, train  # noqa: E402
from drip_lite.scenes import load_scenes  # noqa: E402


def sb3_vec_env(num_envs: int, seed: int):
    """Our batched vector env behind SB3's VecEnv interface (terminal observations in infos)."""
    from stable_baselines3.common.vec_env import VecEnv

    from drip_lite.env import make_vector_env

    class Adapter(VecEnv):
        def __init__(self):
            self.env = make_vector_env(num_envs, scenes="data/scenes/train.json", seed=seed)
            super().__init__(num_envs, self.env.single_observation_space, self.env.single_action_space)

        def reset(self):
            obs, _ = self.env.reset(seed=seed)
            return obs

        def step_async(self, actions):
            self._actions = actions

        def step_wait(self):
            obs, r, term, trunc, infos = self.env.step(self._actions)
            done = term | trunc
            out = [{} for _ in range(num_envs)]
            for i in np.flatnonzero(done):
                out[i]["terminal_observation"] = {k: v[i] for k, v in infos["final_obs"].items()}
                out[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                out[i]["is_success"] = bool(infos["success"][i])
            return obs, r.astype(np.float32), done, out

        def close(self):
            pass

        def get_attr(self, name, indices=None):
            return [getattr(self.env, name)] * num_envs

        def set_attr(self, name, value, indices=None):
            setattr(self.env, name, value)

        def env_method(self, name, *args, indices=None, **kwargs):
            return [getattr(self.env, name)(*args, **kwargs)] * num_envs

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * num_envs

        def seed(self, seed=None):
            return [seed] * num_envs

    return Adapter()


class SB3Policy(BasePolicy):
    name = "sb3_sac"

    def __init__(self, model):
        self.model = model

    def act(self, obs, rng):
        a, _ = self.model.predict(obs, deterministic=False)
        return np.asarray(a, dtype=np.float64)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0, help="training wall time of each")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON with both rows (merged with what is already there)")
    ap.add_argument(
        "--which",
        choices=("ours", "sb3", "both"),
        default="both",
        help="run one side only (two processes on two cores), the table merges the JSON",
    )
    ap.add_argument(
        "--encoder",
        choices=("bev", "shipped"),
        default="bev",
        help="our encoder: bev = EncoderConfig() (the measured table), shipped = sac_config('full').encoder",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    val = load_scenes("data/scenes/val.json")
    budget_s = args.minutes * 60
    table = {}

    # ours, plain
    if args.which in ("ours", "both"):
        _ours(args, budget_s, val, table)
    if args.which in ("sb3", "both"):
        _sb3(args, budget_s, val, table)
    if args.out:  # merged with what is there when this side ends (the other side may have written since)
        table = {**(json.loads(open(args.out).read()) if os.path.exists(args.out) else {}), **table}
        write_json(table, args.out)
    _print(table, args.minutes)


OURS_ENCODERS = {"bev": EncoderConfig(), "shipped": sac_config("full").encoder}


def _ours(args, budget_s, val, table) -> None:
    cfg = replace(
        sac_config("full"),
        encoder=OURS_ENCODERS[args.encoder],
        demo_file=None,
        bc_pretrain_steps=0,
        bc_weight=0.0,
        demo_start_prob=0.0,
        max_wall_s=budget_s,
        total_env_steps=10**9,
        seed=args.seed,
        eval_every_s=300.0,  # the same validation curve as the other runs
        eval_every_steps=None,
        eval_trials=1,
        keep_best_val=False,  # the last networks, as stable-baselines3's run is read
    )
    t0 = time.perf_counter()
    out = (
        "build/ablations/sac_plain.pt"
        if args.encoder == "bev"
        else "build/ablations/sac_plain_shipped_enc.pt"
    )
    payload = train(cfg, out, progress=False)
    ours_wall = time.perf_counter() - t0
    from drip_lite.checkpoints import load_checkpoint

    ours = SACPolicy.from_checkpoint(load_checkpoint(out))
    res = run_episodes(ours, val, trials=2, seed=1)
    table["drip_lite SAC"] = dict(
        encoder=args.encoder,
        minutes=args.minutes,
        env_steps=payload["env_steps"],
        updates=payload["updates"],
        wall_s=ours_wall,
        success=summarize(res, val, "sac_plain", 2, 1)["success_rate"],
    )


def _sb3(args, budget_s, val, table) -> None:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    class WallClock(BaseCallback):
        def _on_step(self) -> bool:
            return time.perf_counter() - self.t0 < budget_s

    env = sb3_vec_env(32, args.seed)
    model = SAC(
        "MultiInputPolicy",
        env,
        gamma=0.98,
        batch_size=256,
        buffer_size=400_000,
        learning_starts=4_000,
        train_freq=1,
        gradient_steps=4,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    cb = WallClock()
    cb.t0 = t0 = time.perf_counter()
    model.learn(total_timesteps=10**9, callback=cb)
    sb3_wall = time.perf_counter() - t0
    res = run_episodes(SB3Policy(model), val, trials=2, seed=1)
    table["stable-baselines3 SAC"] = dict(
        minutes=args.minutes,
        env_steps=int(model.num_timesteps),
        updates=int(model._n_updates),
        wall_s=sb3_wall,
        success=summarize(res, val, "sb3_sac", 2, 1)["success_rate"],
    )


def _print(table: dict, minutes: float) -> None:
    print(f"plain SAC, same env / budget / wall time ({minutes:.0f} min each), validation 140 scenes x 2")
    print(f"  {'':24s} {'env steps':>10s} {'updates':>8s} {'wall [s]':>9s}  normal  medium    hard")
    for name, row in table.items():
        s = row["success"]
        print(
            f"  {name:24s} {row['env_steps']:10d} {row['updates']:8d} {row['wall_s']:9.0f}  "
            f"{s['normal']:6.1%}  {s['medium']:6.1%}  {s['hard']:6.1%}"
        )
    if len(table) < 2:
        return
    a, b = table["drip_lite SAC"], table["stable-baselines3 SAC"]
    print(
        "  ratio env steps/s ours / SB3: "
        f"{(a['env_steps'] / a['wall_s']) / (b['env_steps'] / b['wall_s']):.2f}x"
    )


if __name__ == "__main__":
    main()
