"""The seven methods and their settings: :class:`MethodSpec` (the four switches of the package docstring's
table) and :data:`METHODS`, :class:`DiffusionConfig` (Table I, plus the choices where the paper is silent),
the training profiles (:func:`diffusion_config`) and the noise schedule abar_k (Eq. (8) (diffusion forward),
cosine per Table I). The bottom of the package: it imports no other module of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from drip_lite import schedules as S
from drip_lite.config import DiffusionScheduleConfig
from drip_lite.nets import EncoderConfig, encoder_config_from_dict

ACTION_DIM = 2
"""(step length, steering), normalised to [-1, 1]^2 (ARCHITECTURE.md)"""


# --------------------------------------------------------------------------------------------
# The seven methods
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MethodSpec:
    """The four switches that make a method (package docstring, table)."""

    label: str
    """the row name in the paper's tables"""
    aligned: bool
    """train on the prior-aligned pair of Eq. (22) (new loss) (else the standard one of Eq. (14) (dp loss))"""
    prior_start: bool
    """Alg. 2: start at k* from the RL prior (else the full chain from N(0, I) at k = K)"""
    offline_rl: bool
    """add the critics and the value term of Eq. (27) (dql) (Alg. 1 lines 11-15)"""
    rl_init: bool
    """initialise f_phi from the SAC checkpoint's encoder (else from scratch)"""


METHODS: dict[str, MethodSpec] = {
    "dp": MethodSpec("DP", aligned=False, prior_start=False, offline_rl=False, rl_init=False),
    "dp_rlinit": MethodSpec("DP + RL init", aligned=False, prior_start=False, offline_rl=False, rl_init=True),
    "drip_il": MethodSpec("DRIP (IL)", aligned=True, prior_start=True, offline_rl=False, rl_init=True),
    "prior_init_only": MethodSpec(
        "Prior init. only", aligned=False, prior_start=True, offline_rl=False, rl_init=True
    ),
    "dql": MethodSpec("DQL", aligned=False, prior_start=False, offline_rl=True, rl_init=False),
    "dql_rlinit": MethodSpec(
        "DQL + RL init", aligned=False, prior_start=False, offline_rl=True, rl_init=True
    ),
    "drip_rl": MethodSpec("DRIP (RL)", aligned=True, prior_start=True, offline_rl=True, rl_init=True),
}
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)


def method_spec(method: str) -> MethodSpec:
    """The :class:`MethodSpec` of ``method``; an unknown name is refused with the choices."""
    if method not in METHODS:
        raise ValueError(f"method is {method!r}; expected one of {', '.join(METHOD_NAMES)}")
    return METHODS[method]


# --------------------------------------------------------------------------------------------
# Configuration (Table I) and profiles
# --------------------------------------------------------------------------------------------
PriorStart = Literal["paper", "marginal"]
PRIOR_STARTS: tuple[str, ...] = ("paper", "marginal")


@dataclass
class DiffusionConfig:
    """Settings of every diffusion method; defaults from the paper's Table I where it gives one."""

    schedule: DiffusionScheduleConfig = field(default_factory=DiffusionScheduleConfig)
    """K = 100 train steps, cosine schedule, 25 DDIM inference steps (Table I)"""
    encoder: EncoderConfig | None = None
    """shape of f_phi; None = the SAC checkpoint's shape when one is given (every method the same size),
    else ``EncoderConfig()``"""
    epochs: float = 10.0
    """passes over the dataset (Table I: 60; the CPU profiles size it, see :func:`diffusion_config`)"""
    max_steps: int | None = None
    """cap on the gradient steps (the smaller of this and ``epochs`` wins; the budget sweep sets it)"""
    batch_size: int = 64
    """pairs per gradient step (Table I)"""
    head_lr: float = 1e-4
    """AdamW learning rate of eps_theta ("Diffusion learning rate", Table I)"""
    encoder_lr: float = 1e-5
    """AdamW learning rate of f_phi (Table I), for scratch and SAC-initialised encoders alike"""
    weight_decay: float = 1e-6
    """AdamW weight decay (Diffusion Policy's; Table I gives none)"""
    hidden: int = 256
    """width of eps_theta's hidden layers (Diffusion-QL's MLP)"""
    head_layers: int = 3
    """hidden layers of eps_theta (Diffusion-QL: 3, Mish)"""
    time_embedding_dim: int = 32
    """size of the sinusoidal embedding of k (package docstring, "Timestep embedding")"""
    k_ratio: float | None = None
    """k*/K for the aligned table and the truncated start; None = Eq. (17) (k selection) on the dataset's
    sigma_RL over the DDIM inference grid (the paper's choice, k*/K ~ 0.2 there)"""
    prior_start: PriorStart = "paper"
    """start of a prior-started chain: "paper" = N(mu_RL, sigma_RL^2) (Alg. 2 line 2); "marginal" =
    N(sqrt(abar_k*) mu_RL, 1 - abar_k*) (notebook 02)"""
    clip_sample: bool = True
    """clip a_hat0 of Eq. (12) (ddim 1) to [-1, 1]^2 in every chain (False: the unclipped ablation)"""
    lam: float = 1.0
    """weight lambda of the value term, Eq. (27) (dql) ("DQL weight", Table I)"""
    gamma: float = 0.98
    """discount of the critics' TD target ("RL discount", Table I)"""
    critic_lr: float = 3e-4
    """AdamW learning rate of the critics and their encoder (Diffusion-QL)"""
    critic_hidden: int = 256
    """width of each critic MLP"""
    tau: float = 0.005
    """Polyak rate of the target critics (Diffusion-QL)"""
    max_grad_norm: float | None = None
    """clip the global gradient norm of each optimiser step (None: off, as in Table I)"""

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DiffusionConfig:
        """Inverse of ``dataclasses.asdict`` (how checkpoints store it); unknown fields are refused."""
        names = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - names
        if unknown:
            raise ValueError(
                f"diffusion config has unknown fields {sorted(unknown)}; expected {sorted(names)}"
            )
        d = dict(d)
        if isinstance(d.get("schedule"), Mapping):
            d["schedule"] = DiffusionScheduleConfig(**d["schedule"])
        if isinstance(d.get("encoder"), Mapping):
            d["encoder"] = encoder_config_from_dict(dict(d["encoder"]))
        return cls(**d)


DIFFUSION_PROFILES: tuple[str, ...] = ("ci", "quick", "full", "paper")


def diffusion_config(profile: str) -> DiffusionConfig:
    """The training budget of a profile; everything else is Table I.

    - ``ci``: 1 epoch capped at 20 gradient steps (every code path, seconds).
    - ``quick``: 2 epochs capped at 400 steps.
    - ``full``: 10 epochs (the reduced-scale reproduction on 2 CPU cores).
    - ``paper``: Table I's 60 epochs (for a user with a GPU; not run here, checked in a test).

    Sizing (``benchmarks/diffusion_train.py``: CPU seconds of one torch thread per gradient step, the loop
    as it runs; 2026-12-23, on this 2-core machine with other jobs keeping the load near 7, so an idle core
    may be faster). Batch 64 / 256: an IL step (one f_phi and one eps_theta forward + backward) 13 / 32 ms;
    a DRIP-RL step (5-step chains) 58 / 127 ms; a DQL step (the value term's 25-step chain with gradients,
    the TD target's 25-step chain, three more encoder passes) 256 / 770 ms. The loop costs 1.00-1.06x its
    bare step. An epoch of the 56,528 shipped pairs is 884 steps at batch 64, so ``full``'s 10 epochs
    (8,840 steps) take about 2 min per IL run, 9 min per DRIP-RL run and 38 min per DQL run of one core;
    Table I's 60 epochs (53,040 steps) about 12 min, 51 min and 3.8 h.
    """
    if profile == "ci":
        return DiffusionConfig(epochs=1.0, max_steps=20)
    if profile == "quick":
        return DiffusionConfig(epochs=2.0, max_steps=400)
    if profile == "full":
        return DiffusionConfig(epochs=10.0)
    if profile == "paper":
        return DiffusionConfig(epochs=60.0)
    raise ValueError(f"profile is {profile!r}; expected one of {', '.join(DIFFUSION_PROFILES)}")


def alpha_bars_of(schedule: DiffusionScheduleConfig) -> np.ndarray:
    """abar_k, k = 0..K, of the configured schedule (cosine per Table I, or linear)."""
    if schedule.schedule == "cosine":
        return S.cosine_alpha_bars(schedule.K, s=schedule.cosine_s, max_beta=schedule.max_beta)
    if schedule.schedule == "linear":
        return S.linear_alpha_bars(schedule.K, schedule.beta_start, schedule.beta_end)
    raise ValueError(f"schedule is {schedule.schedule!r}; expected 'cosine' or 'linear'")
