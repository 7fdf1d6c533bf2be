"""The seven methods and their settings: :class:`MethodSpec` (the four switches of the package docstring's
table) and :data:`METHODS`, :class:`DiffusionConfig` (Table I, plus the choices where the paper is silent),
the training profiles (:func:`diffusion_config`) and the noise schedule abar_k (Eq. (8) (diffusion forward),
cosine per Table I). The bottom of the package: it imports no other module of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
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
    head: Literal["diffusion", "gaussian"] = "diffusion"
    """the action head on f_phi: eps_theta (the seven methods) or a Gaussian fitted by likelihood (the
    "Gaussian BC" baseline row, :mod:`~drip_lite.diffusion.gaussian_bc`)"""

    @property
    def imitation_only(self) -> bool:
        """Whether the method learns from its dataset's actions alone (no critic): such a method refuses a
        dataset holding failed episodes (:meth:`~drip_lite.diffusion.TransitionData.failed_pairs`)."""
        return not self.offline_rl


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

BASELINE_METHODS: dict[str, MethodSpec] = {
    "bc_gauss": MethodSpec(
        "Gaussian BC", aligned=False, prior_start=False, offline_rl=False, rl_init=True, head="gaussian"
    ),
}
"""Baseline rows that :func:`~drip_lite.diffusion.train` trains on the same encoder and data as the seven
methods, with another head: ``bc_gauss``, a clipped Gaussian N(m(h), s(h)^2) fitted by the likelihood of
the dataset's actions (:mod:`~drip_lite.diffusion.gaussian_bc`); its f_phi starts from SAC's, as DRIP's."""
TRAIN_METHOD_NAMES: tuple[str, ...] = (*METHOD_NAMES, *BASELINE_METHODS)
"""every name :func:`~drip_lite.diffusion.train` accepts (the seven diffusion methods, then the baselines)"""


def method_spec(method: str) -> MethodSpec:
    """The :class:`MethodSpec` of ``method`` (a diffusion method or a baseline of :data:`BASELINE_METHODS`);
    an unknown name is refused with the choices."""
    if method in METHODS:
        return METHODS[method]
    if method in BASELINE_METHODS:
        return BASELINE_METHODS[method]
    raise ValueError(f"method is {method!r}; expected one of {', '.join(TRAIN_METHOD_NAMES)}")


# --------------------------------------------------------------------------------------------
# Configuration (Table I) and profiles
# --------------------------------------------------------------------------------------------
PriorStart = Literal["paper", "marginal"]
PRIOR_STARTS: tuple[str, ...] = ("paper", "marginal")
EmaKind = Literal["power", "constant"]
EMA_KINDS: tuple[str, ...] = ("power", "constant")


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
    """AdamW learning rate of f_phi (Table I), for scratch and SAC-initialised encoders alike; 0 freezes it
    (no gradient is computed for it: the "SAC encoder frozen" reading of issue 22, with an RL-init method)"""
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
    """clip the global gradient norm of each optimiser step, the actor's and the critics' alike (None: off,
    as in Table I; Diffusion-QL's code clips both at 1.0 by default, ``agents/ql_diffusion.py``)"""
    # ---- options added by issue 22, all off by default; left out of :meth:`to_dict` while at their default
    ema: EmaKind | None = None
    """keep an exponential moving average of the actor's weights (f_phi + eps_theta) with torch's
    ``swa_utils.AveragedModel``: ``"power"`` = Diffusion Policy's warm-up decay, at the n-th update (n = 0,
    1, ...) min(ema_decay, 1 - (1 + n)^-ema_power) (diffusers' ``EMAModel`` with power 0.75: the first
    update copies the weights); ``"constant"`` = ema_decay at every update after the first copy
    (Diffusion-QL: 0.995). None: off (Table I gives none)"""
    ema_decay: float = 0.9999
    """the constant decay, or the cap of the power schedule (Diffusion Policy's ``max_value`` 0.9999)"""
    ema_power: float = 0.75
    """exponent of the power schedule (Diffusion Policy: 0.75)"""
    ema_start: int = 0
    """gradient steps before the first update (Diffusion-QL: 1,000); until then the average holds the
    initial weights, as Diffusion-QL's deep copy does"""
    ema_every: int = 1
    """update the average every this many gradient steps (Diffusion-QL: 5; Diffusion Policy: 1)"""
    ema_eval: bool = True
    """the checkpoint evaluates the averaged weights (Diffusion Policy); False: the raw ones (Diffusion-QL
    evaluates its raw actor and uses the average only for the TD target)"""
    ema_td_target: bool = False
    """offline RL: the next actions a' of the TD target come from the averaged actor (Diffusion-QL), not the
    current one; needs ``ema``"""
    n_candidates: int | None = None
    """inference of the critic methods (DQL, DQL + RL init, DRIP (RL)): sample this many actions per
    observation and pick one by a softmax over Q (Diffusion-QL: 50); None: one chain (off). The
    policy's ``n_candidates`` option overrides it at evaluation"""

    def __post_init__(self) -> None:
        if self.ema not in (None, *EMA_KINDS):
            raise ValueError(f"ema is {self.ema!r}; expected None or one of {', '.join(EMA_KINDS)}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay is {self.ema_decay!r}; expected a number in [0, 1)")
        if not self.ema_power > 0:
            raise ValueError(f"ema_power is {self.ema_power!r}; expected a positive number")
        if isinstance(self.ema_start, bool) or not isinstance(self.ema_start, int) or self.ema_start < 0:
            raise ValueError(f"ema_start is {self.ema_start!r}; expected an integer >= 0 (gradient steps)")
        if isinstance(self.ema_every, bool) or not isinstance(self.ema_every, int) or self.ema_every < 1:
            raise ValueError(f"ema_every is {self.ema_every!r}; expected an integer >= 1 (gradient steps)")
        if self.ema_td_target and self.ema is None:
            raise ValueError("ema_td_target = True takes the TD target's actions from the average; set ema")
        n = self.n_candidates
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise ValueError(f"n_candidates is {self.n_candidates!r}; expected None or an integer >= 1")

    def to_dict(self) -> dict[str, Any]:
        """``dataclasses.asdict`` without the later options (:data:`LATER_OPTIONS`) that sit at their default:
        what a checkpoint stores and the pipeline's currency compares, so that every checkpoint and result
        made before those options existed stays current (``from_dict`` fills them back in)."""
        d = asdict(self)
        for name, default in LATER_OPTIONS.items():
            if d[name] == default:
                del d[name]
        return d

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


LATER_OPTIONS: dict[str, Any] = {
    "ema": None,
    "ema_decay": 0.9999,
    "ema_power": 0.75,
    "ema_start": 0,
    "ema_every": 1,
    "ema_eval": True,
    "ema_td_target": False,
    "n_candidates": None,
}
"""the fields of :class:`DiffusionConfig` added after the shipped checkpoints (issue 22), with their defaults
(off); :meth:`DiffusionConfig.to_dict` leaves them out while at these values (a test pins the defaults)"""


def diffusion_ql_recipe(config: DiffusionConfig, n_candidates: int | None = 50) -> DiffusionConfig:
    """``config`` with the Diffusion-QL authors' recipe (``agents/ql_diffusion.py`` of
    Zhendong-Wang/Diffusion-Policies-for-Offline-RL): an averaged actor with constant decay 0.995 from step
    1,000, updated every 5 steps, whose actions give the TD target; the raw actor evaluated; gradient-norm
    clipping of actor and critics at 1.0; ``n_candidates`` (50) actions chosen by a softmax over Q at
    inference. What the recipe leaves as it is: T = 5 diffusion steps, Adam without weight decay, lr 3e-4,
    ~1M steps at batch 256 (the budget is the caller's)."""
    return replace(
        config,
        ema="constant",
        ema_decay=0.995,
        ema_start=1000,
        ema_every=5,
        ema_eval=False,
        ema_td_target=True,
        max_grad_norm=1.0,
        n_candidates=n_candidates,
    )


def diffusion_policy_ema(config: DiffusionConfig) -> DiffusionConfig:
    """``config`` with Diffusion Policy's EMA (diffusers' ``EMAModel``: power 0.75, cap 0.9999, every step
    from the first, the averaged weights evaluated); the rest of that recipe (one lr 1e-4, betas
    (0.95, 0.999), warm-up + cosine) is not an option here."""
    return replace(config, ema="power", ema_decay=0.9999, ema_power=0.75, ema_start=0, ema_every=1)


DIFFUSION_PROFILES: tuple[str, ...] = ("ci", "quick", "full", "classic", "paper")


def diffusion_config(profile: str) -> DiffusionConfig:
    """The training budget of a profile; everything else is Table I.

    - ``ci``: 1 epoch capped at 20 gradient steps (every code path, seconds).
    - ``quick``: 2 epochs capped at 400 steps.
    - ``full``: 10 epochs; the pipeline caps each method at its chosen budget (``Budget.method_steps``).
    - ``classic``: 10 epochs, the budget of the classic reproduction (every method 8,840 steps).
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
    if profile in ("full", "classic"):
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
