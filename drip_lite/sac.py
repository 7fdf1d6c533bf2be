"""SAC pretraining of the RL prior (Sec. V-A "Pretrain (RL)"; notebook 03 derives and measures it).

One readable loop after CleanRL's ``sac_continuous_action.py``, over the batched env
(:func:`drip_lite.env.make_vector_env`), with automatic entropy tuning (Haarnoja et al. 2018b).

Key equations (notebook 03, "Key equations"), with h = f_phi(o) and a = tanh(u), u ~ N(m(h), s(h)^2):

* critic:  y = r + gamma (1 - d) [min_j Q'_j(h'_targ, a') - alpha log pi(a' | o')],  a' ~ pi(. | o')
           L_Q = sum_j (Q_j(h, a) - y)^2
* actor:   L_pi = alpha log pi(a~ | o) - min_j Q_j(h, a~),  a~ ~ pi(. | o)  (h detached: the encoder
           learns from the critic only, as in SAC-AE / DrQ)
* alpha:   L_alpha = -log alpha (log pi(a~ | o) + H_target)

What the prior sees (issue 7, lever (a)): besides its own experience, an optional demonstration set of
search-planner episodes (``SACConfig.demo_file``): a share ``demo_ratio`` of every batch comes from it
(as RLPD / SACfD do), and the actor may be pre-trained on it by behaviour cloning (``bc_pretrain_steps``)
and keep a decaying BC term (``bc_weight``). The prior is then "RL-pretrained with demonstrations";
notebook 10's ablation shows what each part does.

The prior for the diffusion methods is :meth:`SACAgent.prior`: mu_RL, sigma_RL = the exact mean and std
of tanh(u) per action dimension (:func:`drip_lite.nets.squashed_moments`).
"""

from __future__ import annotations

import json
import time
import warnings
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from drip_lite.action_mask import LidarMaskedPolicy, masked_choice
from drip_lite.checkpoints import (  # the resume-file helpers are re-exported (ppo imports them here)
    UnreadableResume as UnreadableResume,
)
from drip_lite.checkpoints import (
    generator_from_state,
    load_checkpoint,
    load_state_checked,
    read_resume,
    require_entries,
    restore_resume_state,
    save_checkpoint,
)
from drip_lite.config import HIDDEN_DTYPES
from drip_lite.env import RUNNING, SUCCESS, EnvConfig, ParkingCore, _with_max_steps, make_vector_env
from drip_lite.episodes import run_episodes, success_rates
from drip_lite.files import file_sha256
from drip_lite.nets import (
    EncoderConfig,
    GaussianActorHead,
    ObservationEncoder,
    TwinCritic,
    cpu_has_native_bfloat16,
    encoder_config_dict,
    encoder_config_from_dict,
    obs_to_tensor,
    squashed_moments,
)
from drip_lite.policy import BasePolicy, checked_sigma_scale
from drip_lite.scenes import load_scenes

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class SACConfig:
    """Every number of SAC pretraining (the profiles in :func:`sac_config` change the budget only)."""

    seed: int = 0
    """one seed for numpy, torch and the env"""
    total_env_steps: int = 600_000
    """environment steps (all envs together); the CPU budget lives here and in ``env_steps_per_update``"""
    num_envs: int = 32
    """envs stepped together by the batched env"""
    train_max_steps: int = 50
    """interaction steps per training episode (evaluation always uses 50, Sec. V-A); HOPE trains longer"""
    gamma: float = 0.98
    """discount factor (paper, Table I)"""
    collision_reward: float = -5.0
    """terminal reward of a training episode that collides or leaves the map (``RewardConfig.collision``
    and ``out_of_bounds``; success pays +10). HOPE pays -5 for a crash and +5 for parking, a ratio of 1:1
    where ours is 1:2. Training only: evaluation counts successes"""
    timeout_reward: float = 0.0
    """terminal reward of a training episode that runs out of interaction steps (``RewardConfig.timeout``).
    The issue's hypothesis: with a timeout at 0 and a crash at -5, hovering is a safe local optimum; a
    negative value makes it cost (-5 traded timeouts for collisions, no gain: notebook 10). Training only"""
    tau: float = 0.005
    """Polyak factor of the target encoder + critics"""
    batch_size: int = 256
    """transitions per gradient step. 128 runs the loop 1.45x as fast on an AVX2 CPU (benchmarks/sac.py) with
    the same updates per env step; from scratch on the wide split its val checks kept pace with 256's at the
    same steps, and one of three 41-minute runs passed the levers' rule, but like its batch-256 twin it parked
    far fewer HOPE-style parallel slots than the longer chains (notebook 03, "Smaller gradient steps"), so
    the profiles keep 256"""
    lr: float = 3e-4
    """Adam learning rate of actor, critics + encoder and alpha (CleanRL's 3e-4 / 1e-3 made alpha collapse)"""
    lr_final: float | None = None
    """None = ``lr`` throughout. Else every optimiser's learning rate falls linearly with the run's env
    steps, from ``lr`` at the first update to ``lr_final`` at ``total_env_steps`` (annealed, as CleanRL's
    PPO and SB3's schedules do). BC pretraining keeps ``lr``. Measured on the wide prior continued 500k
    steps (notebook 03, "Levers tried after 1.34 M steps"): annealed to 0 minus constant, val x 10, seeds 1
    and 0: +0.2 [-3.3, +3.8] points, so the profiles keep the constant rate"""
    buffer_size: int = 400_000
    """replay capacity [transitions]"""
    learning_starts: int = 4_000
    """env steps of uniform-random actions before learning (skipped when the actor is BC-pretrained)"""
    env_steps_per_update: int = 8
    """one gradient step per this many env steps (update-to-data ratio 1/8; 93 % of wall time is updates)"""
    target_entropy: float = -2.0
    """H_target = -|A| (SAC's heuristic); -1 (wider sampling) parked less on both seeds tried (notebook 10)"""
    init_alpha: float = 0.1
    """initial entropy coefficient"""
    min_log_alpha: float = -7.0
    """floor of log alpha (the issue measured alpha falling to 0.003 by minute 15 without one)"""
    demo_file: str | None = None
    """search-planner plans (``rollouts.plan_demonstrations``) replayed into a demonstration buffer"""
    demo_ratio: float = 0.25
    """share of every batch drawn from the demonstrations (0 = off)"""
    n_step: int = 1
    """transitions summed into the TD target before it bootstraps (multi-step returns, Sutton 1988; Hessel
    et al. 2018): y = sum_{k<m} gamma^k r_{t+k} + gamma^m (1 - d) (min Q' - alpha log pi)(o_{t+m}), with
    m <= n_step transitions of the same episode stored from t on (the sum stops at a crash, a parking, a
    timeout and at the newest stored row). Uncorrected, as in Rainbow: the entropy bonus of the summed
    steps is left out and the steps are the behaviour policy's. 1 = SAC's one-step target"""
    mc_lower_bound: bool = False
    """bound the TD target from below by the discounted return actually observed after a transition,
    where the episode ended by itself (demonstrations, and own episodes that parked or crashed): the value
    of a demonstrated manoeuvre reaches its first state at once instead of one TD step per update
    (Monte-Carlo augmented actor-critic, Wilcox et al. 2022)"""
    demo_start_prob: float = 0.0
    """probability that a training episode starts from a pose along a demonstration of its scene instead
    of the scene's start (a start-pose curriculum from demonstrations, Salimans & Chen 2018); evaluation
    always starts from the scene's start"""
    bc_pretrain_steps: int = 0
    """behaviour-cloning steps of actor + encoder on the demonstrations before RL (0 = off)"""
    bc_weight: float = 0.0
    """weight of the BC term -log pi(a_demo | o_demo) in the actor loss, decayed linearly to 0 over
    ``bc_decay_steps`` updates"""
    bc_decay_steps: int = 20_000
    """updates over which bc_weight decays to 0"""
    action_mask: bool = False
    """act through the lidar action mask while training (HOPE's protocol, :mod:`drip_lite.action_mask`):
    the stored action is the one played; the actor's Gaussian is unchanged, so mu_RL, sigma_RL are read
    from it as without the mask"""
    mask_proposals: int = 8
    """draws per row the mask may take before it shortens the safest one"""
    mask_margin: float = 0.05
    """[m] the footprint's growth in the mask's check"""
    init_from: str | None = None
    """a SAC checkpoint whose networks (encoder, actor, twin critics; the targets start as copies of them)
    and temperature at its kept check start this run: training continued past a finished run's budget.
    Its replay buffer is not in a policy checkpoint, so the buffer starts empty. BC pretraining, the
    random-action warm-up and the decaying BC term are skipped (they exist to start an untrained actor),
    and a validation check of the starting networks comes first, so ``keep_best_val`` keeps them unless a
    later check beats them. The encoder configuration must be the checkpoint's"""
    max_wall_s: float | None = None
    """stop after this much training wall time [s] even if ``total_env_steps`` is not reached (the
    equal-wall-time ablations of notebook 10)"""
    eval_every_s: float = 300.0
    """wall seconds between success checks on the validation scenes"""
    eval_every_steps: int | None = None
    """env steps between the checks; when set it replaces ``eval_every_s``, so the checks fall on the same
    steps on any machine (with ``keep_best_val`` the written networks then do not depend on its speed)"""
    eval_scenes: int = 140
    """validation scenes per check (N evenly spaced ones of ``val_scenes``)"""
    eval_trials: int = 1
    """sampled episodes per validation scene in each check (more: a less noisy check)"""
    keep_best_val: bool = False
    """write the networks of the validation check with the highest overall success (the periodic checks
    and the final one) instead of the last ones. SAC's validation success swings by several points from
    one check to the next (notebook 10's curves), so the last snapshot is one draw from that swing. The
    choice is made on ``val_scenes``, never on test; the checkpoint's ``selected`` says which check won.
    Checks timed by ``eval_every_s`` fall on other steps on a slower machine; ``eval_every_steps`` fixes
    them"""
    checkpoint_every_s: float = 300.0
    """wall seconds between resumable checkpoints"""
    hidden_dtype: str = "float32"
    """dtype of the hidden layers' matmuls in the gradient steps (SAC updates and BC pretraining):
    ``float32``, or ``bfloat16`` (``torch.autocast``; the weights, their gradients, Adam, the output
    layers of actor and critics, the TD target and every loss stay float32, :func:`nets.float32_head`).
    Acting and evaluation stay float32. Measured (notebook 03, "A cheaper gradient step"): the loop 1.57x as
    fast on an AMD EPYC with AVX512-BF16, but 0.12x on an AVX2-only one (Zen 2), where torch emulates
    bfloat16 (benchmarks/sac.py; the trainer warns there, :func:`nets.cpu_has_native_bfloat16`); continued
    from the wide prior, val x 10 +0.3 [-2.7, +3.1] points against float32 (two seeds); from scratch, 2.0
    and 4.4 points below float32 at the same steps. The profiles keep float32 (their shipped checkpoints
    were trained with it)"""
    threads: int = 1
    """torch intra-op threads (1: the pipeline runs two one-thread processes on the 2 cores; alone on an
    idle machine two threads train 1.28-1.47x faster, ``benchmarks/sac.py``, but beside other work a
    second thread competes with the env for the other core: 3x slower when first measured)"""
    train_scenes: str = "data/scenes/train.json"
    val_scenes: str = "data/scenes/val.json"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    device: str = "cpu"
    """torch device for the networks (the env stays on the CPU)"""


WIDE_SOURCE = "data/checkpoints/sac_wide_1m.pt"
"""the first run of the ``wide`` prior: 1M env steps on the wide splits (issue 23), continued by 500k"""
WIDE_SOURCE_STEPS = 1_000_000
WIDE_PRIOR = "data/checkpoints/sac_wide_1m_cont500k.pt"
"""the ``wide`` prior (the shipped reproduction's until 2026-12-25), and the start of ``wide_next``"""
WIDE_NEXT_PRIOR = "data/checkpoints/sac_wide_1m_cont500k_cont500k_lr0.pt"
"""the ``wide_next`` prior: issue 23's candidate, five of its six success goals met (notebook 03); the
shipped reproduction's since its rerun landed (2026-12-25)"""
SOURCE_PROFILES: dict[str, str] = {"wide_next": "wide"}
"""continued profiles whose source run is another profile's prior (:func:`sac_source_config`)"""


def sac_config(profile: str, **overrides) -> SACConfig:
    """The SAC budget of a profile (``ci``: seconds, ``quick``: minutes, ``full``: the shipped prior,
    <= 45 min on 2 cores; ``paper``: Table I's 100,000 RL episodes; ``wide``: issue 23's prior on the wide
    splits, ``full``'s configuration continued: :data:`WIDE_SOURCE` (:func:`sac_source_config`, 1M steps)
    and then 500k steps from its kept networks, 1.34 M steps of training behind the kept ones);
    ``wide_next``: ``wide``'s prior continued by 500k more steps with the rate annealed to 0 (issue 23's
    candidate, :data:`WIDE_NEXT_PRIOR`; 1.34-1.79 M steps behind its kept networks), the shipped
    reproduction's prior)."""
    base = SACConfig(
        demo_file="data/demos/search_train.json",
        bc_pretrain_steps=2000,
        bc_weight=1.0,
        demo_start_prob=0.3,
        total_env_steps=500_000,
        # lidar + target only: at equal wall time the BEV branch cost more than it brought (notebook 10,
        # "Which levers mattered": 75 / 53 / 12.5 % vs 72.5 / 28 / 0 % on val after 15 minutes); the
        # near-field channel exp(-clearance / 0.5 m) lifted val from 56.6 / 55.6 to 70.1 / 67.5 % on
        # seeds 0 / 1 at the same budget ("The last levers")
        encoder=EncoderConfig(use_bev=False, lidar_near_m=0.5),
    )
    # the networks of the best validation check (140 x 3 every 64k steps), and of the seed whose written
    # networks validation picks (72.1 against seed 0's 68.0 %; notebook 10, "keep_best_val")
    full = dict(seed=1, keep_best_val=True, eval_trials=3, eval_every_steps=64_000)
    budgets = {
        "ci": dict(
            total_env_steps=2_000, learning_starts=256, bc_pretrain_steps=20, eval_every_s=1e9, eval_scenes=8
        ),
        # quick is the pipeline's smoke run (issue 22: from scratch <= 15 min): 20k steps take ~3 min and
        # already park ~25 % of the training episodes (60k: ~10 min, ~34 %), enough rollouts for every stage
        "quick": dict(total_env_steps=20_000, bc_pretrain_steps=500, eval_every_s=60.0, eval_scenes=40),
        "full": full,
        "wide": dict(
            **full,
            demo_file="data/demos/search_train_wide.json",
            train_scenes="data/scenes/wide/train.json",
            val_scenes="data/scenes/wide/val.json",
            init_from=WIDE_SOURCE,
        ),
        "paper": dict(total_env_steps=100_000 * 30, buffer_size=1_000_000),
    }
    budgets["wide_next"] = dict(budgets["wide"], init_from=WIDE_PRIOR, lr_final=0.0)
    if profile not in budgets:
        raise ValueError(f"profile is {profile!r}; expected one of {', '.join(budgets)}")
    return replace(base, **{**budgets[profile], **overrides})


def sac_source_config(profile: str) -> SACConfig:
    """The config of the run a continued profile's prior starts from (its ``init_from``): another profile's
    prior where :data:`SOURCE_PROFILES` names one (``wide_next`` -> ``wide``), else the same configuration
    from scratch, :data:`WIDE_SOURCE_STEPS` long. ValueError for a profile trained in one run."""
    cfg = sac_config(profile)
    if cfg.init_from is None:
        raise ValueError(f"profile {profile!r} trains its prior in one run (no init_from)")
    if profile in SOURCE_PROFILES:
        return sac_config(SOURCE_PROFILES[profile])
    return replace(cfg, init_from=None, total_env_steps=WIDE_SOURCE_STEPS)


def sac_chain_env_steps(profile: str) -> int:
    """Env steps of training behind a profile's prior, its source runs included (``wide``: 1M + 500k,
    ``wide_next``: 1M + 500k + 500k): the PPO row's budget (:func:`drip_lite.ppo.ppo_config`)."""
    cfg = sac_config(profile)
    if cfg.init_from is None:
        return cfg.total_env_steps
    if profile in SOURCE_PROFILES:  # the source is another profile's prior, perhaps continued itself
        return cfg.total_env_steps + sac_chain_env_steps(SOURCE_PROFILES[profile])
    return cfg.total_env_steps + sac_source_config(profile).total_env_steps


# ------------------------------------------------------------------------------------------- buffer


class ReplayBuffer:
    """Transitions in numpy (BEV as uint8 0/1: 1 kB per observation)."""

    def __init__(self, capacity: int, bev_shape=(32, 32), lidar_rays: int = 36, target_dim: int = 6):
        self.capacity, self.size, self.ptr = int(capacity), 0, 0
        c = self.capacity
        self.data = {
            "bev": np.zeros((c, *bev_shape), np.uint8),
            "lidar": np.zeros((c, lidar_rays), np.float32),
            "target": np.zeros((c, target_dim), np.float32),
            "next_bev": np.zeros((c, *bev_shape), np.uint8),
            "next_lidar": np.zeros((c, lidar_rays), np.float32),
            "next_target": np.zeros((c, target_dim), np.float32),
            "action": np.zeros((c, 2), np.float32),
            "reward": np.zeros(c, np.float32),
            "done": np.zeros(c, np.float32),
            # discounted return-to-go of the stored episode when it ended by itself (success or crash),
            # -inf when unknown (running or timed out): a lower bound for the TD target (mc_lower_bound)
            "mc": np.full(c, -np.inf, np.float32),
        }

    def add(self, obs, action, reward, next_obs, done) -> np.ndarray:
        """Append a batch of transitions; returns their buffer indices."""
        n = len(action)
        idx = (self.ptr + np.arange(n)) % self.capacity
        for k in ("bev", "lidar", "target"):
            self.data[k][idx] = obs[k]
            self.data["next_" + k][idx] = next_obs[k]
        self.data["action"][idx] = action
        self.data["reward"][idx] = reward
        self.data["done"][idx] = done
        self.data["mc"][idx] = -np.inf
        self.ptr = int((self.ptr + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))
        return idx

    def sample_rows(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` stored rows, uniformly with replacement."""
        return rng.integers(0, self.size, size=n)

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = self.sample_rows(n, rng)
        return {k: v[idx] for k, v in self.data.items()}

    def successor(self, rows: np.ndarray, stride: int) -> np.ndarray:
        """The row of the next transition of the same episode as each of ``rows``, -1 where none is stored.
        The trainer adds one row per env per vector step, so the same env's next row is ``stride`` (the
        number of envs) rows on, if it was written after ``rows`` (the newest rows have none yet) and if
        it starts where ``rows`` ended: its observation is their next observation, where an episode that
        ended (crash, parking, timeout) was followed by a reset."""
        rows = np.asarray(rows, dtype=np.int64)
        nxt = (rows + stride) % self.capacity
        newer = (self.ptr - rows - 1) % self.capacity  # rows written after each of ``rows``
        same = newer >= stride
        for k in ("lidar", "target"):
            same &= (self.data["next_" + k][rows] == self.data[k][nxt]).all(axis=1)
        return np.where(same, nxt, -1)

    def state_dict(self) -> dict:
        """The filled rows only (``size``; until the buffer wraps they are the first ones), with the write
        position: a resume file early in a run stays small (the whole preallocated 400k-row buffer of the
        full profile is 977 MB)."""
        return {"size": self.size, "ptr": self.ptr, "data": {k: v[: self.size] for k, v in self.data.items()}}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` into a buffer of the same capacity and observation shapes."""
        size, ptr, data = int(state["size"]), int(state["ptr"]), state["data"]
        if not 0 <= size <= self.capacity or not 0 <= ptr < self.capacity or set(data) != set(self.data):
            raise ValueError(
                f"replay buffer state holds {size} rows at {ptr} of {sorted(data)}; expected at most "
                f"{self.capacity} rows of {sorted(self.data)}"
            )
        for k, v in data.items():
            own = self.data[k]
            if not isinstance(v, np.ndarray) or v.dtype != own.dtype or v.shape != (size, *own.shape[1:]):
                got = f"{v.dtype} {v.shape}" if isinstance(v, np.ndarray) else type(v).__name__
                raise ValueError(
                    f"replay buffer column {k!r} is {got}; expected {own.dtype} {(size, *own.shape[1:])}"
                )
        for k, v in data.items():
            self.data[k][:size] = v
        self.size, self.ptr = size, ptr


def discounted_returns(reward: np.ndarray, done: np.ndarray, gamma: float) -> np.ndarray:
    """Return-to-go G_t = r_t + gamma G_{t+1} of consecutive stored episodes (``done`` = 1 at each end)."""
    g = np.zeros(len(reward))
    acc = 0.0
    for t in range(len(reward) - 1, -1, -1):
        acc = reward[t] + gamma * acc * (1.0 - done[t])
        g[t] = acc
    return g


def n_step_returns(
    reward: np.ndarray, done: np.ndarray, successor, rows: np.ndarray, n: int, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The n-step part of a TD target for each of ``rows`` (``SACConfig.n_step``): follow each row through
    ``successor`` (rows -> the next row of the same episode, -1 for none) while it has not ended (done = 0),
    at most n - 1 times. Returns (sum_{k<m} gamma^k r_k, done of the last row, the last row, gamma^m), m the
    transitions summed (1 <= m <= n); the target bootstraps from the last row's next observation."""
    if n < 1:
        raise ValueError(f"n_step is {n}; expected at least 1")
    rows = np.asarray(rows, dtype=np.int64)
    ret = reward[rows].astype(np.float64)
    last, d = rows.copy(), done[rows].astype(np.float32)
    m = np.ones(len(rows), np.int64)
    for _ in range(n - 1):
        nxt = successor(last)
        go = (d == 0) & (nxt >= 0)
        if not go.any():
            break
        last = np.where(go, nxt, last)
        ret += np.where(go, gamma**m * reward[last], 0.0)
        d = np.where(go, done[last], d).astype(np.float32)
        m += go
    return ret.astype(np.float32), d, last, (gamma**m).astype(np.float32)


def demo_successors(scene: np.ndarray, done: np.ndarray) -> np.ndarray:
    """For :func:`replay_plans`' transitions (one plan per scene, stored in time order within a scene):
    the index of each one's next transition of the same plan, -1 at a plan's end."""
    succ = np.full(len(scene), -1, np.int64)
    for sc in np.unique(scene):
        idx = np.flatnonzero(scene == sc)
        succ[idx[:-1]] = idx[1:]
    succ[np.asarray(done) != 0] = -1
    return succ


def replay_plans(
    plans: dict, scenes, config=None, train_max_steps: int = 50, gamma: float = 0.98
) -> dict[str, np.ndarray]:
    """Replay stored plans (``{scene index: [[a0, a1], ...]}``) through one ParkingCore, all scenes in
    lockstep, and return their transitions (obs, action, reward, next obs, done) with the env's reward.
    Plans that do not park on replay are dropped (none should: the env is deterministic)."""

    keys = sorted(plans, key=int)
    if not keys:
        raise ValueError("the demonstration file holds no successful plan")
    acts = [np.asarray(plans[k], dtype=np.float64).reshape(-1, 2) for k in keys]
    n, T = len(keys), max(len(a) for a in acts)
    core = ParkingCore(scenes, n, config=_with_max_steps(config, train_max_steps))
    core.reset(np.arange(n), np.array([int(k) for k in keys]))
    rows: dict[str, list] = {k: [] for k in ("obs", "next", "action", "reward", "done", "row", "pose")}
    live = np.ones(n, bool)
    obs = core.observe()
    for t in range(T):
        a = np.zeros((n, 2))
        for i in np.flatnonzero(live):
            a[i] = acts[i][t] if t < len(acts[i]) else 0.0
        sel = np.flatnonzero(live)
        rows["pose"].append(core.pose[sel].copy())
        reward, term, trunc = core.step(a)
        nxt = core.observe()
        rows["obs"].append({k: v[sel] for k, v in obs.items()})
        rows["next"].append({k: v[sel] for k, v in nxt.items()})
        rows["action"].append(a[sel])
        rows["reward"].append(reward[sel])
        rows["done"].append(term[sel].astype(np.float32))
        rows["row"].append(sel)
        rows.setdefault("t", []).append(np.full(len(sel), t))
        live &= core.status == RUNNING
        obs = nxt
        if not live.any():
            break
    parked = core.status == SUCCESS
    row = np.concatenate(rows["row"])
    keep = parked[row]
    out = {k: np.concatenate([o[k] for o in rows["obs"]])[keep] for k in ("bev", "lidar", "target")}
    out.update(
        {"next_" + k: np.concatenate([o[k] for o in rows["next"]])[keep] for k in ("bev", "lidar", "target")}
    )
    out["action"] = np.concatenate(rows["action"])[keep].astype(np.float32)
    out["reward"] = np.concatenate(rows["reward"])[keep].astype(np.float32)
    out["done"] = np.concatenate(rows["done"])[keep]
    out["bev"], out["next_bev"] = out["bev"].astype(np.uint8), out["next_bev"].astype(np.uint8)
    # return-to-go per plan: order the kept transitions plan by plan, in time
    order = np.lexsort((np.concatenate(rows["t"])[keep], row[keep]))
    r_ord = out["reward"][order]
    last = np.r_[row[keep][order][1:] != row[keep][order][:-1], True].astype(np.float32)
    mc = np.empty(len(order), np.float32)
    mc[order] = discounted_returns(r_ord, last, gamma)
    out["mc"] = mc
    out["parked"] = np.array([int(parked.sum()), n])
    out["pose"] = np.concatenate(rows["pose"])[keep]  # pose before each action [m, m, rad]
    out["scene"] = np.array([int(k) for k in keys])[row][keep]
    return out


# ------------------------------------------------------------------------------------------- agent


class SACAgent(nn.Module):
    """f_phi + actor head + twin critics, and the target encoder + critics."""

    def __init__(self, encoder_config: EncoderConfig | None = None):
        super().__init__()
        self.encoder = ObservationEncoder(encoder_config)
        d = self.encoder.latent_dim
        self.actor = GaussianActorHead(d)
        self.critic = TwinCritic(d)
        self.target_encoder = ObservationEncoder(encoder_config)
        self.target_critic = TwinCritic(d)
        self.target_encoder.load_state_dict(self.encoder.state_dict())
        self.target_critic.load_state_dict(self.critic.state_dict())
        for p in (*self.target_encoder.parameters(), *self.target_critic.parameters()):
            p.requires_grad_(False)

    @torch.no_grad()
    def prior(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu_RL, sigma_RL) of Eq. (15) (RL distribution) in the normalised action space."""
        m, log_s = self.actor(self.encoder(obs))
        return squashed_moments(m, log_s)


def _batch_tensors(
    b: dict[str, np.ndarray], device
) -> tuple[dict, dict, torch.Tensor, torch.Tensor, torch.Tensor]:
    t = lambda x: torch.as_tensor(x, dtype=torch.float32, device=device)  # noqa: E731
    obs = {k: t(b[k]) for k in ("bev", "lidar", "target")}
    nxt = {k: t(b["next_" + k]) for k in ("bev", "lidar", "target")}
    return obs, nxt, t(b["action"]), t(b["reward"]), t(b["done"])


def _n_step_rows(
    data: dict, columns, rows: np.ndarray, successor, n: int, gamma: float
) -> dict[str, np.ndarray]:
    """``columns`` of ``rows`` of a transition table (the replay buffer, or the demonstrations) with their
    n-step reward, done and next observation (:func:`n_step_returns`) and a ``discount`` column."""
    ret, done, last, discount = n_step_returns(data["reward"], data["done"], successor, rows, n, gamma)
    out = {k: data[k][rows] for k in columns}
    out.update(reward=ret, done=done, discount=discount)
    for k in ("bev", "lidar", "target"):
        out["next_" + k] = data["next_" + k][last]
    return out


@contextmanager
def _frozen(net: nn.Module):
    """``net``'s parameters without gradients inside the block: backward then computes the gradient of the
    inputs through ``net`` and not of its weights (the actor's step needs dQ/da only; the weight gradients
    it used to compute were cleared, unused, by the critic's next zero_grad). Restored on leaving."""
    params = [p for p in net.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def _concat(a: dict, b: dict | None) -> dict:
    return a if b is None else {k: np.concatenate([a[k], b[k]]) for k in a}


def training_env_config(cfg: SACConfig):
    """The :class:`~drip_lite.env.EnvConfig` SAC trains in: the env's defaults with ``cfg``'s terminal rewards
    for a collision or an exit from the map and for a timeout (demonstrations are replayed with the same
    rewards)."""

    env = EnvConfig()
    crash = float(cfg.collision_reward)
    reward = replace(env.reward, collision=crash, out_of_bounds=crash, timeout=float(cfg.timeout_reward))
    return replace(env, reward=reward)


class SACTrainer:
    """Training state (agent, optimisers, buffers, env, counters) that can be saved and resumed."""

    def __init__(self, cfg: SACConfig, root: Path = ROOT, warm_start: bool = True):
        """``warm_start`` False: leave the networks of ``init_from`` unread (a resume file restores them, and
        the record of what the run started from, so a resumed run does not depend on that file any more)."""

        if cfg.n_step < 1:
            raise ValueError(f"n_step is {cfg.n_step}; expected at least 1 (1: the one-step TD target)")
        if cfg.lr_final is not None and not (np.isfinite(cfg.lr_final) and 0 <= cfg.lr_final <= cfg.lr):
            raise ValueError(f"lr_final is {cfg.lr_final!r}; expected None or a rate in [0, lr = {cfg.lr}]")
        if cfg.hidden_dtype not in HIDDEN_DTYPES:
            expected = ", ".join(HIDDEN_DTYPES)
            raise ValueError(f"hidden_dtype is {cfg.hidden_dtype!r}; expected one of {expected}")
        self.cfg, self.root = cfg, Path(root)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.device = torch.device(cfg.device)
        if cfg.hidden_dtype == "bfloat16" and self.device.type == "cpu" and not cpu_has_native_bfloat16():
            warnings.warn(
                "hidden_dtype bfloat16 on a CPU without bfloat16 matmuls (no AVX512-BF16 or AMX): torch "
                "emulates them, and the SAC loop ran 0.12x as fast as in float32 on such a CPU "
                "(benchmarks/sac.py); float32 is the faster choice here",
                UserWarning,
                stacklevel=2,
            )
        self.agent = SACAgent(cfg.encoder).to(self.device)
        self.opt_actor = torch.optim.Adam(self.agent.actor.parameters(), lr=cfg.lr)
        self.opt_critic = torch.optim.Adam(
            [*self.agent.critic.parameters(), *self.agent.encoder.parameters()], lr=cfg.lr
        )
        self.log_alpha = torch.tensor(np.log(cfg.init_alpha), dtype=torch.float32, requires_grad=True)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=cfg.lr)
        self.scenes = load_scenes(self.root / cfg.train_scenes)
        val = load_scenes(self.root / cfg.val_scenes)
        # evenly spaced, so a subset keeps the file's level mix (the files come in blocks by level)
        pick = np.linspace(0, len(val) - 1, min(cfg.eval_scenes, len(val))).round().astype(int)
        self.val = [val[i] for i in pick]
        self.env_config = training_env_config(cfg)
        self.envs = make_vector_env(
            cfg.num_envs,
            scenes=self.scenes,
            seed=cfg.seed,
            max_steps=cfg.train_max_steps,
            config=self.env_config,
        )
        self.obs, _ = self.envs.reset(seed=cfg.seed)
        e = cfg.encoder
        self.buffer = ReplayBuffer(cfg.buffer_size, e.bev_shape, e.lidar_rays, e.target_dim)
        self.demos: dict[str, np.ndarray] | None = None
        self.demo_next: np.ndarray | None = None  # each demonstration row's successor (n_step)
        if cfg.demo_file:
            plans = json.loads((self.root / cfg.demo_file).read_text())["plans"]
            self.demos = replay_plans(
                plans, self.scenes, self.env_config, train_max_steps=cfg.train_max_steps, gamma=cfg.gamma
            )
            self.demo_next = demo_successors(self.demos["scene"], self.demos["done"])
        self.demo_poses: dict[int, np.ndarray] = {}
        if self.demos is not None:
            for sc in np.unique(self.demos["scene"]):
                self.demo_poses[int(sc)] = self.demos["pose"][self.demos["scene"] == sc]
        self.env_steps = self.updates = self.bc_steps = 0
        self.episodes = 0
        self.recent: list[float] = []  # success of the last episodes (running success rate)
        self.episode_rows: list[list[int]] = [[] for _ in range(cfg.num_envs)]  # buffer indices per env
        self.log: list[dict] = []  # one row per progress report: env_steps, updates, wall_s, ...
        self.wall = 0.0  # training wall time so far [s] (summed over resumed runs)
        self.best: dict | None = None  # keep_best_val: the best validation check and its networks
        if self.warm and warm_start:
            self._warm_start(self.root / cfg.init_from)

    @property
    def warm(self) -> bool:
        """Whether the networks came from a trained run (``SACConfig.init_from``)."""
        return self.cfg.init_from is not None

    def _warm_start(self, path: Path) -> None:
        """Networks and temperature of the checkpoint ``path`` (see ``SACConfig.init_from``)."""
        ck = load_checkpoint(path, ("sac",))
        require_entries(
            ck, ("encoder_config", "encoder", "actor", "critic", "log", "env_steps"), "init_from SAC"
        )
        if ck["encoder_config"] != encoder_config_dict(self.cfg.encoder):
            raise ValueError(
                f"init_from {str(path)!r} has encoder {ck['encoder_config']}; this run's is "
                f"{encoder_config_dict(self.cfg.encoder)}"
            )
        a = self.agent
        load_state_checked(a.encoder, ck["encoder"], "init_from encoder")
        load_state_checked(a.actor, ck["actor"], "init_from actor head")
        load_state_checked(a.critic, ck["critic"], "init_from critics")
        a.target_encoder.load_state_dict(ck["encoder"])
        a.target_critic.load_state_dict(ck["critic"])
        kept = ck.get("selected", {}).get("env_steps", ck["env_steps"])  # the networks' own step count
        # the temperature is logged every 50 vector steps, not stored with the networks: take the nearest
        rows = [r for r in ck["log"] if "alpha" in r]
        alpha = min(rows, key=lambda r: abs(r["env_steps"] - kept))["alpha"] if rows else self.cfg.init_alpha
        if kept == 0 and "init_from" in ck:  # a continued run that kept its start: those networks' own
            alpha = ck["init_from"]["alpha"]
            kept = ck["init_from"]["env_steps"]
        with torch.no_grad():
            self.log_alpha.fill_(float(np.log(alpha)))
        self.init_info = {
            "path": str(self.cfg.init_from),
            "sha256": file_sha256(path),
            "env_steps": int(kept),
            "alpha": float(alpha),
        }

    # ---------------------------------------------------------------------------------- updates
    def _sample(self, n: int) -> dict[str, np.ndarray]:
        """A batch of the replay buffer's columns: ``demo_ratio`` of it from the demonstrations (all of it
        while the buffer is empty), those rows last. With ``n_step`` > 1 each row's reward is the n-step sum
        and its next observation and done those of its last summed row, with ``discount`` = gamma^m."""
        cfg, buf = self.cfg, self.buffer
        n_demo = 0
        if self.demos is not None and cfg.demo_ratio > 0:
            n_demo = int(round(n * cfg.demo_ratio)) if buf.size else n
        demo_rows = self.rng.integers(0, len(self.demos["action"]), size=n_demo) if n_demo else None
        parts = []
        if n > n_demo:
            follow = lambda r: buf.successor(r, cfg.num_envs)  # noqa: E731
            parts.append(self._rows(buf.data, buf.sample_rows(n - n_demo, self.rng), follow))
        if demo_rows is not None:
            parts.append(self._rows(self.demos, demo_rows, self.demo_next.__getitem__))
        return parts[0] if len(parts) == 1 else _concat(*parts)

    def _rows(self, data: dict, rows: np.ndarray, successor) -> dict[str, np.ndarray]:
        """The replay buffer's columns of ``rows`` of ``data``, as n-step rows where ``n_step`` > 1."""
        if self.cfg.n_step == 1:
            return {k: data[k][rows] for k in self.buffer.data}
        return _n_step_rows(data, self.buffer.data, rows, successor, self.cfg.n_step, self.cfg.gamma)

    def _hidden_precision(self):
        """The autocast block of a gradient step's forward passes (``hidden_dtype``; disabled: float32)."""
        return torch.autocast(
            device_type=self.device.type,
            dtype=torch.bfloat16,
            enabled=self.cfg.hidden_dtype == "bfloat16",
        )

    def bc_step(self) -> float:
        """One behaviour-cloning step of encoder + actor on the demonstrations: -log pi(a_demo | o)."""
        idx = self.rng.integers(0, len(self.demos["action"]), size=self.cfg.batch_size)
        obs = {
            k: torch.as_tensor(self.demos[k][idx], dtype=torch.float32) for k in ("bev", "lidar", "target")
        }
        a = torch.as_tensor(self.demos["action"][idx]).clamp(-0.97, 0.97)
        with self._hidden_precision():
            h = self.agent.encoder(obs)
            loss = -self.agent.actor.log_prob(h, a).mean()
        self.opt_actor.zero_grad()
        self.opt_critic.zero_grad()
        loss.backward()
        self.opt_actor.step()
        self.opt_critic.step()  # the encoder's optimiser (shared with the critics)
        self.bc_steps += 1
        return float(loss.detach())

    def learning_rate(self) -> float:
        """The optimisers' rate at the current env step: ``lr``, or with ``lr_final`` the linear anneal
        lr + (lr_final - lr) * min(env_steps / total_env_steps, 1)."""
        cfg = self.cfg
        if cfg.lr_final is None:
            return cfg.lr
        done = min(self.env_steps / max(cfg.total_env_steps, 1), 1.0)
        return cfg.lr + (cfg.lr_final - cfg.lr) * done

    def update(self) -> dict[str, float]:
        cfg, ag = self.cfg, self.agent
        if cfg.lr_final is not None:  # set every update, so a resumed run needs no schedule state
            rate = self.learning_rate()
            for opt in (self.opt_critic, self.opt_actor, self.opt_alpha):
                for group in opt.param_groups:
                    group["lr"] = rate
        batch = self._sample(cfg.batch_size)
        obs, nxt, a, r, d = _batch_tensors(batch, self.device)
        mc = torch.as_tensor(batch["mc"], dtype=torch.float32, device=self.device)
        # gamma^m of an n-step row (n_step > 1), else gamma itself: the one-step target as it always was
        discount = cfg.gamma
        if "discount" in batch:
            discount = torch.as_tensor(batch["discount"], device=self.device)
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad(), self._hidden_precision():
            a2, logp2 = ag.actor.sample(ag.encoder(nxt))
            q1t, q2t = ag.target_critic(ag.target_encoder(nxt), a2)
            y = r + discount * (1.0 - d) * (torch.min(q1t, q2t) - alpha * logp2)
            if cfg.mc_lower_bound:
                y = torch.maximum(y, mc)
        with self._hidden_precision():
            h = ag.encoder(obs)
            q1, q2 = ag.critic(h, a)
            critic_loss = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
        self.opt_critic.zero_grad()
        critic_loss.backward()
        self.opt_critic.step()
        hd = h.detach()
        with self._hidden_precision():
            a_pi, logp = ag.actor.sample(hd)
            with _frozen(ag.critic):  # dQ/da reaches the actor; the critic's weight gradients are not needed
                q_pi = torch.min(*ag.critic(hd, a_pi))
            actor_loss = (alpha * logp - q_pi).mean()
            w_bc = cfg.bc_weight * max(0.0, 1.0 - self.updates / max(cfg.bc_decay_steps, 1))
            w_bc = 0.0 if self.warm else w_bc  # a continued run's BC term had decayed in the run it continues
            if w_bc > 0 and self.demos is not None:
                n_demo = int(round(cfg.batch_size * cfg.demo_ratio))
                if n_demo:  # the demonstration rows sit at the end of the batch (see _sample)
                    a_demo = a[-n_demo:].clamp(-0.97, 0.97)
                    actor_loss = actor_loss - w_bc * ag.actor.log_prob(hd[-n_demo:], a_demo).mean()
        self.opt_actor.zero_grad()
        actor_loss.backward()
        self.opt_actor.step()
        alpha_loss = -(self.log_alpha * (logp.detach() + cfg.target_entropy)).mean()
        self.opt_alpha.zero_grad()
        alpha_loss.backward()
        self.opt_alpha.step()
        with torch.no_grad():
            self.log_alpha.clamp_(min=cfg.min_log_alpha)
            for net, targ in ((ag.encoder, ag.target_encoder), (ag.critic, ag.target_critic)):
                online, target = list(net.parameters()), list(targ.parameters())
                # Polyak: targ <- (1 - tau) targ + tau online, every tensor of a network in one call
                torch._foreach_mul_(target, 1 - cfg.tau)
                torch._foreach_add_(target, torch._foreach_mul(online, cfg.tau))
        self.updates += 1
        return {"critic": critic_loss.item(), "actor": actor_loss.item(), "alpha": alpha.item()}

    # ---------------------------------------------------------------------------------- acting
    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        cfg = self.cfg
        if not self.warm and self.bc_steps == 0 and self.env_steps < cfg.learning_starts:
            return self.rng.uniform(-1, 1, size=(cfg.num_envs, 2))
        if cfg.action_mask:
            return masked_choice(self._draw, obs, cfg.mask_proposals, cfg.mask_margin)[0]
        return self._draw(obs)

    @torch.no_grad()
    def _draw(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """a = tanh(u), u ~ N(m, s^2) from the actor, for the rows of ``obs``."""
        m, log_s = self.agent.actor(self.agent.encoder(obs_to_tensor(obs, self.device)))
        u = m + log_s.exp() * torch.as_tensor(self.rng.standard_normal(m.shape), dtype=torch.float32)
        return torch.tanh(u).cpu().numpy()

    def env_step(self) -> None:
        a = self.act(self.obs)
        nxt, r, term, trunc, infos = self.envs.step(a)
        real_next = nxt
        if "final_obs" in infos:
            real_next = {k: v.copy() for k, v in nxt.items()}
            done = infos["_final_obs"]
            for k in real_next:
                real_next[k][done] = infos["final_obs"][k][done]
            ended = np.flatnonzero(done)
            self.recent = (self.recent + infos["success"][ended].astype(float).tolist())[-500:]
            self.episodes += ended.size
        idx = self.buffer.add(self.obs, a, r, real_next, term.astype(np.float32))
        for i in range(self.cfg.num_envs):
            self.episode_rows[i].append(int(idx[i]))
        for i in np.flatnonzero(term | trunc):
            rows = np.array(self.episode_rows[i])
            self.episode_rows[i] = []
            if self.cfg.mc_lower_bound and term[i]:  # ended by itself: the observed return is exact
                done = np.zeros(len(rows))
                done[-1] = 1.0
                self.buffer.data["mc"][rows] = discounted_returns(
                    self.buffer.data["reward"][rows], done, self.cfg.gamma
                )
        if "final_obs" in infos and self.cfg.demo_start_prob > 0 and self.demo_poses:
            nxt = self._demo_starts(np.flatnonzero(infos["_final_obs"]), nxt)
        self.obs = nxt
        self.env_steps += self.cfg.num_envs

    def _demo_starts(self, rows: np.ndarray, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Move some freshly reset rows to a pose along a demonstration of their scene (the curriculum of
        ``demo_start_prob``); the reward's reference distance d_0 is taken from the new pose."""
        core = self.envs.core
        moved = []
        for i in rows.tolist():
            poses = self.demo_poses.get(int(core.scene[i]))
            if poses is None or self.rng.uniform() >= self.cfg.demo_start_prob:
                continue
            core.pose[i] = poses[self.rng.integers(len(poses))]
            moved.append(i)
        if not moved:
            return obs
        m = np.array(moved)
        core.history[m, 0] = core.pose[m]
        goal = core.scene_goal[core.scene[m]]
        d = core._distance(core.pose[m], goal)
        core.d0[m], core.prev_dist[m] = np.maximum(d, 1.0), d
        core.best_overlap[m] = core._overlap(core.pose[m], goal)
        fresh = core.observe(m)
        for k in obs:
            obs[k][m] = fresh[k]
        return obs

    # ---------------------------------------------------------------------------------- evaluation
    def validate(self, seed: int = 0) -> dict[str, float]:
        """Success by level on the ``eval_scenes`` validation scenes, ``eval_trials`` sampled episodes
        each."""
        pol = SACPolicy(self.agent.encoder, self.agent.actor, mode="sample", device=self.device)
        if self.cfg.action_mask:  # judged as it acts
            pol = LidarMaskedPolicy(pol, self.cfg.mask_proposals, self.cfg.mask_margin)
        trials = self.cfg.eval_trials
        res = run_episodes(pol, self.val, trials=trials, seed=seed)
        return success_rates(res, self.val)

    def record_validation(self, val: dict[str, float]) -> None:
        """Log a validation check and, with ``keep_best_val``, keep a copy of the networks if its overall
        success beats every earlier check (ties keep the earlier, shorter-trained one)."""
        self.log.append(
            {"env_steps": self.env_steps, "updates": self.updates, "wall_s": round(self.wall, 1), "val": val}
        )
        if self.cfg.keep_best_val and (self.best is None or val["overall"] > self.best["val"]["overall"]):
            a = self.agent
            self.best = {
                "env_steps": self.env_steps,
                "updates": self.updates,
                "wall_s": round(self.wall, 1),
                "val": val,
                "nets": {
                    name: {k: v.detach().clone() for k, v in net.state_dict().items()}
                    for name, net in (("encoder", a.encoder), ("actor", a.actor), ("critic", a.critic))
                },
            }

    # ---------------------------------------------------------------------------------- save / resume
    def policy_payload(self) -> dict:
        return {
            "config": _config_dict(self.cfg),
            "encoder_config": encoder_config_dict(self.cfg.encoder),
            "encoder": self.agent.encoder.state_dict(),
            "actor": self.agent.actor.state_dict(),
            "critic": self.agent.critic.state_dict(),
            "log": self.log,
            "env_steps": self.env_steps,
            "updates": self.updates,
            "wall_s": self.wall,
            **({"init_from": self.init_info} if self.warm else {}),
        }

    def selected_payload(self) -> dict:
        """The checkpoint to ship: :meth:`policy_payload`, with ``keep_best_val`` the best check's networks
        in place of the last ones and ``selected`` naming that check (the counters stay the run's)."""
        payload = self.policy_payload()
        if self.cfg.keep_best_val and self.best is not None:
            payload.update(self.best["nets"])
            payload["selected"] = {k: v for k, v in self.best.items() if k != "nets"}
        return payload

    def save_resume(self, path: Path) -> None:
        """Everything needed to continue bit-exactly: networks, optimisers, alpha, buffer, env, RNGs, as
        tensors, numpy arrays and plain data (read back with ``weights_only``: no code runs from the file)."""
        state = {
            "agent": self.agent.state_dict(),
            "opt": [o.state_dict() for o in (self.opt_actor, self.opt_critic, self.opt_alpha)],
            "log_alpha": self.log_alpha.detach().clone(),
            "torch_rng": torch.get_rng_state(),
            "counters": (self.env_steps, self.updates, self.bc_steps, self.episodes, self.wall),
            "recent": self.recent,
            "log": self.log,
            "best": self.best,
            "rng": self.rng.bit_generator.state,
            "envs": self.envs.state_dict(),
            "obs": self.obs,
            "buffer": self.buffer.state_dict(),
            "episode_rows": self.episode_rows,
            "init_info": getattr(self, "init_info", None),  # what a continued run started from
        }
        save_checkpoint(path, "sac_resume", {"config": _config_dict(self.cfg), "state": state})

    def load_resume(self, path: Path) -> None:
        ck = read_resume(path, "sac_resume")
        if not same_config(ck["config"], self.cfg):
            raise ValueError(
                f"resume file {str(path)!r} was written with another SACConfig; delete it to start over"
            )
        restore_resume_state(path, lambda: self._restore(ck["state"]))

    def _restore(self, s: dict) -> None:
        self.agent.load_state_dict(s["agent"])
        for o, st in zip((self.opt_actor, self.opt_critic, self.opt_alpha), s["opt"], strict=True):
            o.load_state_dict(st)
        with torch.no_grad():
            self.log_alpha.copy_(s["log_alpha"])
        torch.set_rng_state(s["torch_rng"])
        self.env_steps, self.updates, self.bc_steps, self.episodes, self.wall = s["counters"]
        self.recent, self.log = s["recent"], s["log"]
        self.best = s.get("best")  # resume files written before keep_best_val have none
        self.rng = generator_from_state(s["rng"])
        self.envs.load_state_dict(s["envs"])
        self.buffer.load_state_dict(s["buffer"])
        self.obs = {k: np.asarray(s["obs"][k]) for k in self.obs}
        self.episode_rows = [[int(i) for i in rows] for rows in s["episode_rows"]]
        if s.get("init_info") is not None:  # the record of the start, as it was when the run began
            self.init_info = s["init_info"]
        if len(self.episode_rows) != self.cfg.num_envs:
            raise ValueError(
                f"{len(self.episode_rows)} rows of episode indices; expected {self.cfg.num_envs}"
            )


def start_or_resume(make_trainer, path: Path):
    """``make_trainer()``, resumed from the resume file ``path`` when there is one. A file that cannot be
    used (:class:`UnreadableResume`) is set aside as ``<name>.unreadable`` (kept, not deleted) with a
    warning naming both files, and the run starts over; one written with another config is refused
    (ValueError: it belongs to another run)."""
    import os
    import warnings

    tr = make_trainer()
    if not path.exists():
        return tr
    try:
        tr.load_resume(path)
    except UnreadableResume as e:
        aside = path.with_name(path.name + ".unreadable")
        os.replace(path, aside)
        warnings.warn(f"{e}; moved it to {str(aside)!r} and started the run over", stacklevel=3)
        return make_trainer()  # the refused file may have restored part of the first one
    return tr


def _config_dict(cfg: SACConfig) -> dict:
    d = asdict(cfg)
    d["encoder"] = encoder_config_dict(cfg.encoder)
    return d


def same_config(stored: dict, cfg: SACConfig) -> bool:
    """Whether a checkpoint's stored config is ``cfg``. Fields added to SACConfig after the checkpoint
    was written count as their defaults (the behaviour the checkpoint was trained with)."""
    full = {**_config_dict(SACConfig()), **stored}
    full["encoder"] = {**encoder_config_dict(EncoderConfig()), **stored.get("encoder", {})}
    return full == _config_dict(cfg)


def resume_path(out: Path) -> Path:
    """Where ``train`` keeps its resumable state for output ``out`` (not shipped: build/): named after the
    file and a hash of its absolute path, so two outputs of the same name in different folders never
    resume each other's runs."""
    import hashlib

    tag = hashlib.sha1(str(Path(out).resolve()).encode()).hexdigest()[:8]
    return ROOT / "build" / "resume" / f"{Path(out).name}.{tag}.resume"


def train(
    cfg: SACConfig,
    out: str | Path,
    progress: bool = True,
    stop_after_updates: int | None = None,
    resume: str | Path | None = None,
) -> dict:
    """Train SAC with ``cfg`` and write the policy checkpoint ``out``; resumes from the resume file
    (``resume``, default ``resume_path(out)``) if a run with the same config was killed. The resume file
    is rewritten every ``checkpoint_every_s`` and deleted at the end; ``out`` is written once, when the
    run has finished (with ``complete: True``), so a killed run leaves the file that was there before.
    ``stop_after_updates`` saves the resume file and returns early (tests of resumption). Returns the
    checkpoint payload."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    out = Path(out)
    rpath = Path(resume) if resume is not None else resume_path(out)
    # a continued run reads its start once: resumed, its networks and record come from the resume file
    tr = start_or_resume(lambda: SACTrainer(cfg, warm_start=not rpath.exists()), rpath)
    t_start = time.perf_counter()
    wall0 = tr.wall
    last_ckpt = last_eval = tr.wall
    last_eval_step = tr.env_steps
    bar = tqdm(total=cfg.total_env_steps, initial=tr.env_steps, desc="SAC", unit="step", disable=not progress)
    if tr.warm and not tr.log:  # the starting networks are the first candidate of keep_best_val
        val = tr.validate()
        tr.record_validation(val)
        tqdm.write(f"[start, networks of {cfg.init_from}] val success {val}")
    while not tr.warm and tr.demos is not None and tr.bc_steps < cfg.bc_pretrain_steps:
        loss = tr.bc_step()
        if tr.bc_steps % 100 == 0:
            bar.set_postfix_str(f"BC pretrain {tr.bc_steps}/{cfg.bc_pretrain_steps} nll={loss:.2f}")
    info: dict[str, float] = {}
    while tr.env_steps < cfg.total_env_steps and (cfg.max_wall_s is None or tr.wall < cfg.max_wall_s):
        tr.env_step()
        bar.update(cfg.num_envs)
        ready = tr.env_steps >= cfg.learning_starts or tr.bc_steps > 0 or tr.warm
        if ready and tr.buffer.size >= cfg.batch_size:
            n_up = (tr.env_steps // cfg.env_steps_per_update) - tr.updates
            for _ in range(max(n_up, 0)):
                info = tr.update()
        tr.wall = wall0 + time.perf_counter() - t_start
        if tr.env_steps % (cfg.num_envs * 50) == 0:
            sr = float(np.mean(tr.recent)) if tr.recent else float("nan")
            bar.set_postfix(
                success=f"{sr:.2f}", alpha=f"{info.get('alpha', float('nan')):.3f}", upd=tr.updates
            )
            tr.log.append(
                {
                    "env_steps": tr.env_steps,
                    "updates": tr.updates,
                    "wall_s": round(tr.wall, 1),
                    "train_success": sr,
                    **info,
                }
            )
        if cfg.eval_every_steps is not None:  # a check each time the step count crosses a multiple
            due = tr.env_steps // cfg.eval_every_steps > last_eval_step // cfg.eval_every_steps
        else:
            due = tr.wall - last_eval >= cfg.eval_every_s
        if due:
            last_eval, last_eval_step = tr.wall, tr.env_steps
            val = tr.validate()
            tr.record_validation(val)
            tqdm.write(f"[{tr.wall / 60:.1f} min, {tr.env_steps} steps] val success {val}")
        if tr.wall - last_ckpt >= cfg.checkpoint_every_s:  # the resume file only: ``out`` stays as it was
            last_ckpt = tr.wall
            tr.save_resume(rpath)
        if stop_after_updates is not None and tr.updates >= stop_after_updates:
            tr.save_resume(rpath)
            bar.close()
            return tr.policy_payload()
    bar.close()
    tr.record_validation(tr.validate())
    payload = {**tr.selected_payload(), "complete": True}
    save_checkpoint(out, "sac", payload)
    rpath.unlink(missing_ok=True)
    return payload


# ------------------------------------------------------------------------------------------- policy


class SACPolicy(BasePolicy):
    """The SAC actor as an evaluation policy. ``mode``: "sample" draws a = tanh(u), u ~ N(m, s^2) (the
    policy as trained; the Table II row); "mean" plays tanh(m); "prior" draws from the Gaussian reading
    N(mu_RL, sigma_RL^2), clipped to the action box (what the diffusion methods start from), with
    ``sigma_scale`` tau: N(mu_RL, (tau sigma_RL)^2) (the width study's no-denoising row)."""

    name = "sac"
    """the method name, and the checkpoint kind :meth:`from_checkpoint` reads"""
    label = "SAC"
    """what the error messages call the checkpoint"""

    def __init__(
        self,
        encoder: ObservationEncoder,
        actor: GaussianActorHead,
        mode: str = "sample",
        device="cpu",
        sigma_scale: float = 1.0,
    ):
        if mode not in ("sample", "mean", "prior"):
            raise ValueError(f"mode is {mode!r}; expected 'sample', 'mean' or 'prior'")
        sigma_scale = checked_sigma_scale(sigma_scale)
        if sigma_scale != 1.0 and mode != "prior":
            raise ValueError(f"sigma_scale scales the Gaussian reading; mode is {mode!r}, expected 'prior'")
        self.encoder, self.actor, self.mode, self.device = encoder.eval(), actor.eval(), mode, device
        self.sigma_scale = sigma_scale
        if mode != "sample":  # what a result document calls it: "sac@mean", "sac@prior", "sac@priorx2sigma"
            self.name = f"{type(self).name}@{mode}" + ("" if sigma_scale == 1.0 else f"x{sigma_scale:g}sigma")

    @classmethod
    def from_checkpoint(cls, ck: dict, mode: str = "sample", sigma_scale: float = 1.0, **_) -> SACPolicy:
        """The policy of a checkpoint of kind :attr:`name`: encoder + Gaussian actor head (PPO's too)."""
        if ck.get("kind") != cls.name:
            raise ValueError(f"checkpoint holds a {ck.get('kind')!r} model; expected {cls.name!r}")
        require_entries(ck, ("encoder_config", "encoder", "actor"), cls.label)
        enc = ObservationEncoder(encoder_config_from_dict(ck["encoder_config"]))
        load_state_checked(enc, ck["encoder"], f"{cls.label} encoder")
        actor = GaussianActorHead(enc.latent_dim)
        load_state_checked(actor, ck["actor"], f"{cls.label} actor head")
        return cls(enc, actor, mode=mode, sigma_scale=sigma_scale)

    @torch.no_grad()
    def distribution(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Pre-tanh (m, log s) per row."""
        m, log_s = self.actor(self.encoder(obs_to_tensor(obs, self.device)))
        return m.cpu().numpy().astype(np.float64), log_s.cpu().numpy().astype(np.float64)

    def prior(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(mu_RL, sigma_RL) (N, 2) per row: Eq. (15) (RL distribution), by :func:`nets.squashed_moments`."""
        return squashed_moments(*self.distribution(obs))

    def act(self, obs, rng):
        m, log_s = self.distribution(obs)
        if self.mode == "mean":
            return np.tanh(m)
        if self.mode == "sample":
            return np.tanh(m + np.exp(log_s) * rng.standard_normal(m.shape))
        mu, sigma = squashed_moments(m, log_s)
        return np.clip(mu + self.sigma_scale * sigma * rng.standard_normal(mu.shape), -1.0, 1.0)


def finished_training(ck: dict, cfg) -> bool:
    """Whether checkpoint ``ck`` holds the end of a training run with ``cfg`` (a :class:`SACConfig` or
    :class:`~drip_lite.ppo.PPOConfig`), not a snapshot of a killed one. Checkpoints written since issue 26
    say so (``complete``); older ones, which wrote snapshots to the same path, count as finished when
    their step count reached the budget (``total_env_steps``, or ``max_wall_s`` of training time)."""
    if "complete" in ck:
        return ck["complete"] is True
    if int(ck.get("env_steps", 0)) >= cfg.total_env_steps:
        return True
    max_wall = getattr(cfg, "max_wall_s", None)
    return max_wall is not None and float(ck.get("wall_s", 0.0)) >= max_wall


def sac_current(path: str | Path, cfg: SACConfig) -> bool:
    """Whether ``path`` holds the finished run of ``cfg`` (what :func:`load_or_train` reuses)."""
    path = Path(path)
    if not path.exists():
        return False
    ck = load_checkpoint(path, kinds=("sac",))
    return same_config(ck["config"], cfg) and finished_training(ck, cfg)


def load_or_train(path: str | Path, cfg: SACConfig, retrain: bool = False, progress: bool = True) -> dict:
    """The SAC checkpoint at ``path`` when it exists, was trained with ``cfg`` and finished
    (:func:`finished_training`) (and ``retrain`` is False); otherwise train it (resuming a killed run of
    the same config from its resume file) and return the new one."""
    path = Path(path)
    if not retrain and sac_current(path, cfg):
        return load_checkpoint(path, kinds=("sac",))
    train(cfg, path, progress=progress)
    return load_checkpoint(path, kinds=("sac",))
