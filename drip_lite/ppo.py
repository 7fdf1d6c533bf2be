"""PPO, the plain on-policy baseline of Table II (the paper's other "Pretrain (RL)" row, Sec. V-A).

One readable loop after CleanRL's ``ppo_continuous_action.py`` (Schulman et al. 2017), over the same
batched env as SAC (:func:`drip_lite.env.make_vector_env`), with the same observation encoder
architecture (``EncoderConfig()``, :class:`drip_lite.nets.ObservationEncoder`) and, per profile, the
same environment-step budget as :func:`drip_lite.sac.sac_config` (ci 2,000; quick 60,000; full 500,000)
and the same discount gamma = 0.98 (Table I). Unlike the SAC prior it sees **no demonstrations** (no
demonstration batches, no behaviour cloning, no demonstration start poses): PPO is the plain RL baseline.

Key equations, with the policy a = tanh(u), u ~ N(m(o), s(o)^2) (the tanh-squashed Gaussian head of SAC,
:class:`drip_lite.nets.GaussianActorHead`), and r_t(theta) = pi_theta(a_t | o_t) / pi_old(a_t | o_t):

* GAE (Schulman et al. 2016):  delta_t = r_t + gamma (1 - d_t) V(o_{t+1}) - V(o_t),
                               A_t = delta_t + gamma lambda (1 - d_t) A_{t+1},   R_t = A_t + V(o_t)
  (d_t = 1 when the episode ended at step t; a timeout is a truncation, so its reward is bootstrapped,
  r_t += gamma V(o_final), as the observation carries no clock)
* clipped objective:  L_clip = -E[min(r_t A_t, clip(r_t, 1 - eps, 1 + eps) A_t)]
* value:              L_V = 1/2 E[max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)]
* total:              L = L_clip + c_V L_V - c_H H[N(m, s^2)]

The ratio needs log pi(a | o) of the stored action. We store the pre-tanh sample u, so log pi is exact
(no atanh of a saturated action); the tanh Jacobian of the ratio cancels, and the entropy bonus uses the
pre-tanh Gaussian's entropy (the squashed one has no closed form; ``ent_coef`` is 0 by default, as in
CleanRL).

Actor and critic do **not** share the encoder: each has its own f_phi of the same architecture (CleanRL's
continuous-action agent also keeps separate actor and critic networks). A shared trunk would put the
value loss, whose scale follows the returns (+10 per parking), and the policy loss, whose scale follows
the normalised advantages, on one set of weights, and the split between them (c_V) would become a
tuning knob; the cost of the second encoder is small next to the env step. The checkpoint then holds
``encoder`` + ``actor`` exactly as SAC's, so a PPO policy reads as a prior the same way
(:meth:`PPOPolicy.prior`, :func:`drip_lite.nets.squashed_moments`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from drip_lite.checkpoints import generator_from_state, load_checkpoint, save_checkpoint
from drip_lite.env import make_vector_env
from drip_lite.episodes import run_episodes, success_rates
from drip_lite.nets import (
    EncoderConfig,
    GaussianActorHead,
    ObservationEncoder,
    encoder_config_dict,
    mlp,
    obs_to_tensor,
    squash_with_log_prob,
)
from drip_lite.sac import (  # the same config dict and resume place
    SACPolicy,
    _config_dict,
    finished_training,
    read_resume,
    restore_resume_state,
    resume_path,
    sac_chain_env_steps,
    sac_config,
    start_or_resume,
)
from drip_lite.scenes import load_scenes

ROOT = Path(__file__).resolve().parent.parent
OBS_KEYS = ("bev", "lidar", "target")


@dataclass
class PPOConfig:
    """Every number of PPO training (the profiles in :func:`ppo_config` change the budget only)."""

    seed: int = 0
    """one seed for numpy, torch and the env"""
    total_env_steps: int = 500_000
    """environment steps (all envs together); the same budget as SAC's ``full`` profile"""
    num_envs: int = 32
    """envs stepped together by the batched env (as SAC)"""
    num_steps: int = 25
    """steps per env per rollout: a rollout is num_envs x num_steps = 800 transitions, and 500,000 /
    800 = 625 policy updates exactly (GAE bootstraps V at the rollout's end)"""
    train_max_steps: int = 50
    """interaction steps per training episode (evaluation always uses 50, Sec. V-A; as SAC)"""
    gamma: float = 0.98
    """discount factor (paper, Table I; as SAC)"""
    gae_lambda: float = 0.95
    """lambda of GAE (CleanRL)"""
    lr: float = 3e-4
    """Adam learning rate (CleanRL), annealed linearly to 0 over the run when ``anneal_lr``"""
    anneal_lr: bool = True
    """linear learning-rate decay to 0 at ``total_env_steps`` (CleanRL)"""
    update_epochs: int = 10
    """passes over each rollout (CleanRL)"""
    num_minibatches: int = 4
    """minibatches per pass: 800 / 4 = 200 transitions per gradient step"""
    clip_coef: float = 0.2
    """epsilon of the clipped objective (CleanRL)"""
    clip_vloss: bool = True
    """clip the value update around the rollout's values as well (CleanRL)"""
    norm_adv: bool = True
    """normalise advantages per minibatch (CleanRL)"""
    ent_coef: float = 0.0
    """c_H, weight of the entropy bonus (CleanRL's 0 for continuous actions)"""
    vf_coef: float = 0.5
    """c_V, weight of the value loss (CleanRL)"""
    max_grad_norm: float = 0.5
    """global gradient-norm clip (CleanRL)"""
    target_kl: float | None = None
    """stop the epochs of an update early when the approximate KL exceeds this (None: never; CleanRL)"""
    eval_every_s: float = 300.0
    """wall seconds between success checks on the validation scenes (as SAC)"""
    eval_scenes: int = 140
    """validation scenes per check, evenly spaced through ``val_scenes`` (the file is sorted by level, so
    its first 40 would all be hard), one sampled episode each"""
    checkpoint_every_s: float = 300.0
    """wall seconds between resumable checkpoints (taken between updates)"""
    threads: int = 1
    """torch intra-op threads (1, as SAC: 2 shared cores)"""
    train_scenes: str = "data/scenes/train.json"
    val_scenes: str = "data/scenes/val.json"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    """architecture of both f_phi (actor's and critic's): SAC's default"""
    device: str = "cpu"
    """torch device for the networks (the env stays on the CPU)"""

    @property
    def batch_size(self) -> int:
        """transitions per rollout"""
        return self.num_envs * self.num_steps


def ppo_config(profile: str, **overrides) -> PPOConfig:
    """The PPO budget of a profile, env steps equal to :func:`drip_lite.sac.sac_config`'s (``ci``: 2,000,
    seconds; ``quick``: 60,000; ``full``: 500,000; ``wide``: 1,500,000 on the wide splits, the continued
    SAC prior's 1M + 500k, :func:`drip_lite.sac.sac_chain_env_steps`)."""
    budgets = {
        # 16 envs x 25 steps = 400 per update, so the ci budget is 5 updates exactly
        "ci": dict(total_env_steps=2_000, num_envs=16, eval_every_s=1e9, eval_scenes=8),
        "quick": dict(total_env_steps=20_000, eval_every_s=60.0, eval_scenes=40),  # = quick SAC's env steps
        "full": dict(),
        "wide": dict(
            total_env_steps=sac_chain_env_steps("wide"),
            train_scenes=sac_config("wide").train_scenes,
            val_scenes=sac_config("wide").val_scenes,
        ),
        # no "wide_next": the reproduction on that prior keeps wide's PPO row (Budget.ppo_profile). The
        # 500k steps the prior adds would cost ~2.3 h of one core, and PPO's val checks were flat to falling
        # from 446k to 1.5M (39.3 -> 34.3 %, data/wide/checkpoints/ppo.pt's log)
    }
    if profile not in budgets:
        raise ValueError(f"profile is {profile!r}; expected one of {', '.join(budgets)}")

    # the same encoder as the SAC prior of this profile (a fair comparison of the two RL rows)
    shared = {"encoder": sac_config(profile).encoder}
    return replace(PPOConfig(), **{**shared, **budgets[profile], **overrides})


# ------------------------------------------------------------------------------------------- GAE


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    dones: np.ndarray,
    last_value: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation (Schulman et al. 2016, Eq. 16) over a rollout.

    rewards, values, dones: (T, N), step t of env n; ``dones[t]`` = the episode ended at step t (its next
    observation belongs to a new episode, so nothing flows back across it); last_value: (N,) V of the
    observation after the last step. Returns (advantages, returns = advantages + values), both (T, N).
    """
    T = len(rewards)
    adv = np.zeros_like(values, dtype=np.float64)
    next_adv = np.zeros_like(last_value, dtype=np.float64)
    next_value = np.asarray(last_value, dtype=np.float64)
    for t in reversed(range(T)):
        live = 1.0 - dones[t]
        delta = rewards[t] + gamma * live * next_value - values[t]
        next_adv = delta + gamma * lam * live * next_adv
        adv[t] = next_adv
        next_value = values[t]
    return adv, adv + values


def evenly_spaced(items: list, n: int) -> list:
    """``n`` items spread evenly from first to last (all when ``n >= len(items)``): a validation subset
    of a level-sorted scene file keeps the file's mix of levels."""
    pick = np.unique(np.linspace(0, len(items) - 1, min(n, len(items))).round().astype(int))
    return [items[i] for i in pick]


# ------------------------------------------------------------------------------------------- agent


class PPOAgent(nn.Module):
    """Actor f_phi + Gaussian head, critic f_phi' + value MLP (separate encoders, module docstring)."""

    def __init__(self, encoder_config: EncoderConfig | None = None):
        super().__init__()
        self.encoder = ObservationEncoder(encoder_config)
        self.actor = GaussianActorHead(self.encoder.latent_dim)
        self.critic_encoder = ObservationEncoder(encoder_config)
        self.critic = mlp(self.encoder.latent_dim, 1)

    def value(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.critic(self.critic_encoder(obs)).squeeze(-1)

    def evaluate(
        self, obs: dict[str, torch.Tensor], u: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(log pi(tanh(u) | o), entropy of the pre-tanh Gaussian, V(o)) for stored pre-tanh actions u."""
        m, log_s = self.actor(self.encoder(obs))
        _, logp = squash_with_log_prob(u, m, log_s)
        entropy = (log_s + 0.5 * np.log(2 * np.pi * np.e)).sum(-1)
        return logp, entropy, self.value(obs)


class PPOTrainer:
    """Training state (agent, optimiser, env, RNGs, counters) that can be saved and resumed between
    updates."""

    def __init__(self, cfg: PPOConfig, root: Path = ROOT):

        self.cfg, self.root = cfg, Path(root)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.device = torch.device(cfg.device)
        self.agent = PPOAgent(cfg.encoder).to(self.device)
        self.opt = torch.optim.Adam(self.agent.parameters(), lr=cfg.lr, eps=1e-5)
        self.scenes = load_scenes(self.root / cfg.train_scenes)
        self.val = evenly_spaced(load_scenes(self.root / cfg.val_scenes), cfg.eval_scenes)
        self.envs = make_vector_env(
            cfg.num_envs, scenes=self.scenes, seed=cfg.seed, max_steps=cfg.train_max_steps
        )
        self.obs, _ = self.envs.reset(seed=cfg.seed)
        self.env_steps = self.updates = self.gradient_steps = self.episodes = 0
        self.wall = 0.0
        self.recent: list[float] = []  # success of the last 500 training episodes
        self.log: list[dict] = []

    # ---------------------------------------------------------------------------------- rollout
    @torch.no_grad()
    def rollout(self) -> dict[str, np.ndarray]:
        """``num_steps`` batched env steps with the current policy; returns the flattened batch with
        advantages and returns (:func:`gae`)."""
        cfg, ag, T, N = self.cfg, self.agent, self.cfg.num_steps, self.cfg.num_envs
        buf = {k: np.zeros((T, N, *v.shape[1:]), np.float32) for k, v in self.obs.items()}
        buf["bev"] = buf["bev"].astype(np.uint8)  # 0/1 occupancy, 1 kB per observation
        for k in ("u", "logp", "value", "reward", "done"):
            buf[k] = np.zeros((T, N, 2) if k == "u" else (T, N), np.float32)
        for t in range(T):
            o = obs_to_tensor(self.obs, self.device)
            m, log_s = ag.actor(ag.encoder(o))
            u = m + log_s.exp() * torch.as_tensor(self.rng.standard_normal(m.shape), dtype=torch.float32)
            a, logp = squash_with_log_prob(u, m, log_s)
            nxt, r, term, trunc, infos = self.envs.step(a.cpu().numpy().astype(np.float64))
            r = r.astype(np.float64)
            if "final_obs" in infos:
                ended = np.flatnonzero(infos["_final_obs"])
                self.recent = (self.recent + infos["success"][ended].astype(float).tolist())[-500:]
                self.episodes += ended.size
                cut = np.flatnonzero(trunc & ~term)  # timeouts: bootstrap from the last observation
                if cut.size:
                    final = {k: v[cut] for k, v in infos["final_obs"].items()}
                    r[cut] += cfg.gamma * ag.value(obs_to_tensor(final, self.device)).cpu().numpy()
            for k in OBS_KEYS:
                buf[k][t] = self.obs[k]
            buf["u"][t], buf["logp"][t] = u.cpu().numpy(), logp.cpu().numpy()
            buf["value"][t] = ag.value(o).cpu().numpy()
            buf["reward"][t], buf["done"][t] = r, term | trunc
            self.obs = nxt
            self.env_steps += N
        last_value = ag.value(obs_to_tensor(self.obs, self.device)).cpu().numpy()
        adv, ret = gae(buf["reward"], buf["value"], buf["done"], last_value, cfg.gamma, cfg.gae_lambda)
        buf["adv"], buf["ret"] = adv.astype(np.float32), ret.astype(np.float32)
        return {k: v.reshape(T * N, *v.shape[2:]) for k, v in buf.items()}

    # ---------------------------------------------------------------------------------- update
    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """``update_epochs`` passes of clipped-objective minibatch steps over one rollout."""
        cfg, ag = self.cfg, self.agent
        if cfg.anneal_lr:
            frac = 1.0 - self.updates * cfg.batch_size / cfg.total_env_steps
            for g in self.opt.param_groups:
                g["lr"] = cfg.lr * max(frac, 0.0)
        t = {k: torch.as_tensor(v, dtype=torch.float32, device=self.device) for k, v in batch.items()}
        n, mb = cfg.batch_size, cfg.batch_size // cfg.num_minibatches
        clip_fracs, approx_kl = [], 0.0
        for _ in range(cfg.update_epochs):
            order = self.rng.permutation(n)
            for start in range(0, n, mb):
                idx = torch.as_tensor(order[start : start + mb])
                logp, entropy, v = ag.evaluate({k: t[k][idx] for k in OBS_KEYS}, t["u"][idx])
                log_ratio = logp - t["logp"][idx]
                ratio = log_ratio.exp()
                with torch.no_grad():
                    approx_kl = float(((ratio - 1) - log_ratio).mean())  # Schulman's k3 estimator
                    clip_fracs.append(float(((ratio - 1.0).abs() > cfg.clip_coef).float().mean()))
                adv = t["adv"][idx]
                if cfg.norm_adv:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = torch.max(
                    -adv * ratio, -adv * torch.clamp(ratio, 1 - cfg.clip_coef, 1 + cfg.clip_coef)
                ).mean()
                ret, v_old = t["ret"][idx], t["value"][idx]
                v_loss = (v - ret) ** 2
                if cfg.clip_vloss:
                    v_clipped = v_old + torch.clamp(v - v_old, -cfg.clip_coef, cfg.clip_coef)
                    v_loss = torch.max(v_loss, (v_clipped - ret) ** 2)
                v_loss = 0.5 * v_loss.mean()
                ent = entropy.mean()
                loss = pg_loss - cfg.ent_coef * ent + cfg.vf_coef * v_loss
                self.opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(ag.parameters(), cfg.max_grad_norm)
                self.opt.step()
                self.gradient_steps += 1
            if cfg.target_kl is not None and approx_kl > cfg.target_kl:
                break
        self.updates += 1
        y, v = batch["ret"], batch["value"]
        explained = 1.0 - np.var(y - v) / np.var(y) if np.var(y) > 0 else float("nan")
        return {
            "pg_loss": pg_loss.item(),
            "v_loss": v_loss.item(),
            "entropy": ent.item(),
            "approx_kl": approx_kl,
            "clip_frac": float(np.mean(clip_fracs)),
            "explained_var": float(explained),
        }

    # ---------------------------------------------------------------------------------- evaluation
    def validate(self, seed: int = 0) -> dict[str, float]:
        """Success by level on the first ``eval_scenes`` validation scenes, one sampled episode each."""
        pol = PPOPolicy(self.agent.encoder, self.agent.actor, mode="sample", device=self.device)
        res = run_episodes(pol, self.val, trials=1, seed=seed)
        self.agent.train()  # the policy wrapper switched the shared modules to eval mode
        return success_rates(res, self.val)

    def log_validation(self) -> dict[str, float]:
        """:meth:`validate` and append the result to the training log (the curve of notebook 08)."""
        val = self.validate()
        self.log.append(
            {"env_steps": self.env_steps, "updates": self.updates, "wall_s": round(self.wall, 1), "val": val}
        )
        return val

    # ---------------------------------------------------------------------------------- save / resume
    def policy_payload(self) -> dict:
        return {
            "config": _config_dict(self.cfg),
            "encoder_config": encoder_config_dict(self.cfg.encoder),
            "encoder": self.agent.encoder.state_dict(),
            "actor": self.agent.actor.state_dict(),
            "critic_encoder": self.agent.critic_encoder.state_dict(),
            "critic": self.agent.critic.state_dict(),
            "log": self.log,
            "env_steps": self.env_steps,
            "updates": self.updates,
            "gradient_steps": self.gradient_steps,
            "wall_s": self.wall,
        }

    def save_resume(self, path: Path) -> None:
        """Everything needed to continue bit-exactly: networks, optimiser, env, RNGs, counters (tensors,
        numpy arrays and plain data: no code runs when it is read back)."""
        state = {
            "agent": self.agent.state_dict(),
            "opt": self.opt.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "counters": (self.env_steps, self.updates, self.gradient_steps, self.episodes, self.wall),
            "recent": self.recent,
            "log": self.log,
            "rng": self.rng.bit_generator.state,
            "envs": self.envs.state_dict(),
            "obs": self.obs,
        }
        save_checkpoint(path, "ppo_resume", {"config": _config_dict(self.cfg), "state": state})

    def load_resume(self, path: Path) -> None:
        ck = read_resume(path, "ppo_resume")
        if ck["config"] != _config_dict(self.cfg):
            raise ValueError(
                f"resume file {str(path)!r} was written with another PPOConfig; delete it to start over"
            )
        restore_resume_state(path, lambda: self._restore(ck["state"]))

    def _restore(self, s: dict) -> None:
        self.agent.load_state_dict(s["agent"])
        self.opt.load_state_dict(s["opt"])
        torch.set_rng_state(s["torch_rng"])
        self.env_steps, self.updates, self.gradient_steps, self.episodes, self.wall = s["counters"]
        self.recent, self.log = s["recent"], s["log"]
        self.rng = generator_from_state(s["rng"])
        self.envs.load_state_dict(s["envs"])
        self.obs = {k: np.asarray(s["obs"][k]) for k in self.obs}


def train(
    cfg: PPOConfig,
    out: str | Path,
    progress: bool = True,
    stop_after_updates: int | None = None,
    resume: str | Path | None = None,
) -> dict:
    """Train PPO with ``cfg`` and write the policy checkpoint ``out`` (kind ``ppo``); resumes from the
    resume file (``resume``, default ``resume_path(out)``) if a run with the same config was killed. An
    update is one rollout of ``num_envs x num_steps`` env steps and its ``update_epochs`` passes (CleanRL's
    iteration); the resume file is rewritten between updates every ``checkpoint_every_s`` and deleted at
    the end; ``out`` is written once, when the run has finished (``complete: True``).
    ``stop_after_updates`` saves the resume file after that many updates and returns early (tests of
    resumption). Returns the checkpoint payload."""
    from tqdm import tqdm

    if cfg.batch_size % cfg.num_minibatches:
        raise ValueError(
            f"num_envs x num_steps = {cfg.batch_size} is not divisible by num_minibatches = "
            f"{cfg.num_minibatches}; expected equal minibatches"
        )
    torch.set_num_threads(cfg.threads)
    out = Path(out)
    rpath = Path(resume) if resume is not None else resume_path(out)
    tr = start_or_resume(lambda: PPOTrainer(cfg), rpath)
    t_start = time.perf_counter()
    wall0 = tr.wall
    last_ckpt = last_eval = tr.wall
    bar = tqdm(total=cfg.total_env_steps, initial=tr.env_steps, desc="PPO", unit="step", disable=not progress)
    while tr.env_steps < cfg.total_env_steps:
        steps0 = tr.env_steps
        info = tr.update(tr.rollout())
        bar.update(tr.env_steps - steps0)
        tr.wall = wall0 + time.perf_counter() - t_start
        sr = float(np.mean(tr.recent)) if tr.recent else float("nan")
        bar.set_postfix(success=f"{sr:.2f}", kl=f"{info['approx_kl']:.3f}", upd=tr.updates)
        tr.log.append(
            {
                "env_steps": tr.env_steps,
                "updates": tr.updates,
                "wall_s": round(tr.wall, 1),
                "train_success": sr,
                **info,
            }
        )
        if tr.wall - last_eval >= cfg.eval_every_s:
            last_eval = tr.wall
            tqdm.write(f"[{tr.wall / 60:.1f} min, {tr.env_steps} steps] val success {tr.log_validation()}")
        if tr.wall - last_ckpt >= cfg.checkpoint_every_s:  # the resume file only: ``out`` stays as it was
            last_ckpt = tr.wall
            tr.save_resume(rpath)
        if stop_after_updates is not None and tr.updates >= stop_after_updates:
            tr.save_resume(rpath)
            bar.close()
            return tr.policy_payload()
    bar.close()
    tr.log_validation()
    payload = {**tr.policy_payload(), "complete": True}
    save_checkpoint(out, "ppo", payload)
    rpath.unlink(missing_ok=True)
    return payload


# ------------------------------------------------------------------------------------------- policy


class PPOPolicy(SACPolicy):
    """The PPO actor as an evaluation policy: the same tanh-squashed Gaussian head as SAC, so the same
    modes (``sample``, the default and the Table II row: a = tanh(u), u ~ N(m, s^2); ``mean``: tanh(m);
    ``prior``: the moment-matched Gaussian N(mu_RL, sigma_RL^2), clipped) and the same ``prior``."""

    name = "ppo"
    label = "PPO"  # from_checkpoint is SAC's: the actor's encoder and head, of kind 'ppo'


def load_or_train(path: str | Path, cfg: PPOConfig, retrain: bool = False, progress: bool = True) -> dict:
    """The PPO checkpoint at ``path`` when it exists, was trained with ``cfg`` and finished
    (:func:`drip_lite.sac.finished_training`) (and ``retrain`` is False); otherwise train it (resuming a
    killed run of the same config) and return the new one."""
    path = Path(path)
    if path.exists() and not retrain:
        ck = load_checkpoint(path, kinds=("ppo",))
        if ck["config"] == _config_dict(cfg) and finished_training(ck, cfg):
            return ck
    train(cfg, path, progress=progress)
    return load_checkpoint(path, kinds=("ppo",))
