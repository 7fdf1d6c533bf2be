"""The diffusion family of Sec. IV: DP, DQL and DRIP (paper Algs. 1 and 2), seven methods in one module.

Every method is one eps_theta(a^(k), k, h) head (:class:`EpsHead`) on h = f_phi(o) from the reused
encoder (:class:`~drip_lite.nets.ObservationEncoder`), trained by one function, :func:`train`, and used by
one policy, :class:`DiffusionPolicy`. What tells the methods apart is four switches (:data:`METHODS`):

===================  ===============================  ====================  ==============  ============
method               training pair (Alg. 1)           inference (Alg. 2)    Q term          encoder
===================  ===============================  ====================  ==============  ============
``dp``               Eq. (14) (dp loss)               25 steps from N(0,I)  no              from scratch
``dp_rlinit``        Eq. (14) (dp loss)               25 steps from N(0,I)  no              from SAC
``drip_il``          Eq. (22) (new loss) at k*        k* from the prior     no              from SAC
``prior_init_only``  Eq. (14) (dp loss)               k* from the prior     no              from SAC
``dql``              Eq. (14) (dp loss)               25 steps from N(0,I)  Eq. (27) (dql)  from scratch
``dql_rlinit``       Eq. (14) (dp loss)               25 steps from N(0,I)  Eq. (27) (dql)  from SAC
``drip_rl``          Eq. (22) (new loss) at k*        k* from the prior     Eq. (27) (dql)  from SAC
===================  ===============================  ====================  ==============  ============

``prior_init_only`` is DRIP without the alignment (the ablation row), so it shares DRIP's SAC encoder
and differs from ``drip_il`` in the training table only. Any checkpoint can also be *evaluated* from the
prior at any k*/K (``DiffusionPolicy(start_from_prior=True, k_ratio=...)``): a ``dql`` checkpoint started
that way is the ablation's "prior init only" row of the RL paradigm.

Choices where the paper is silent (each one is a field of :class:`DiffusionConfig`):

- **Timestep embedding.** k enters through a sinusoidal embedding followed by a small MLP (DDPM, and
  Diffusion-QL's ``SinusoidalPosEmb``): the noise level is a smooth but strongly non-linear function of k
  (abar_k drops from 1 to 2e-7 over K = 100, fastest at both ends), and multi-frequency sin/cos features of
  the integer k let a plain MLP tell neighbouring steps apart (k = 4 from k = 8, where the loss scale
  changes most) while sharing what it learns across steps; a learned table would train each of the 100
  rows on 1 % of the pairs, and a raw scalar k / K makes the MLP learn the non-linearity from scratch.
- **Loss scale.** L_DP is the mean over batch *and* action dimensions (``F.mse_loss``), as in Diffusion
  Policy and Diffusion-QL, whose lambda = 1 (Table I) is calibrated against that scale.
- **Q normalisation.** The actor's value term is ``-lambda * Q(o, a_hat0).mean() / mean|Q|`` with the
  denominator detached, Q = min of the twin critics (Eq. (27) (dql) allows the min); Diffusion-QL divides
  by the mean |Q| of the other critic, which keeps the term O(lambda) whatever the reward scale.
- **Critics** (offline RL): twin MLP critics (:class:`~drip_lite.nets.TwinCritic`) on their own copy of the
  encoder (initialised like the actor's: from SAC or fresh), trained by TD on the dataset with Polyak-
  averaged target networks (Diffusion-QL: lr 3e-4, tau = 0.005); the next action of the TD target comes
  from the *current* diffusion policy's chain on o' (no gradient), started like inference (N(0, I) for DQL,
  the prior at o' for DRIP-RL), gamma = 0.98 (Table I, "RL discount"). The critic step comes first, then
  the actor step (Diffusion-QL's order).
- **The Q term's chain.** a_hat0 comes from the deterministic DDIM chain (Eqs. (12) (ddim 1), (13)
  (ddim 2)) with gradients through every step: the full 25-step grid from N(0, I) for DQL, the truncated
  grid from the prior N(mu_RL, sigma_RL^2) (the dataset's stored moments) for DRIP-RL (Alg. 1 lines 11-15).
- **Clipping.** Every chain (inference, the Q term's chain and the TD target's) clips the predicted
  a_hat0 of Eq. (12) (ddim 1) to the action box [-1, 1]^2, for all methods alike (Diffusion Policy and
  diffusers' ``clip_sample``); ``clip_sample=False`` is the ablation's unclipped sampler. The action the
  policy returns is clipped to the box either way (the env clips it too, environment.md "Action").
- **Prior starts.** ``prior_start="paper"`` is Alg. 2 line 2, a^(k*) ~ N(mu_RL, sigma_RL^2);
  ``"marginal"`` is the aligned forward marginal N(sqrt(abar_k*) mu_RL, (1 - abar_k*) I) of notebook 02
  (:func:`drip_lite.schedules.aligned_start_moments`). The default is the paper's.
- **k*.** Eq. (17) (k selection) on the mean of the dataset's sigma_RL over the DDIM inference grid
  (ARCHITECTURE.md), unless ``k_ratio`` = k*/K is given. A ratio off the grid (0.1 x 100 = 10 with stride 4)
  starts the chain at exactly k* and continues on the grid below it: [10, 8, 4, 0] (3 network calls).
- **Where the prior lives at inference.** A diffusion checkpoint embeds the SAC encoder + actor state dicts
  it was trained with (``prior`` entry, ~200k weights), so it is self-contained and cannot silently pair
  with a retrained ``sac.pt``. The prior is N(mu_RL, sigma_RL^2) with the moments of the tanh-squashed SAC
  policy (:func:`drip_lite.nets.squashed_moments`, Gauss-Hermite moment matching).
- **Optimiser.** AdamW (Table I) with head lr 1e-4 and encoder lr 1e-5 (Table I) for every method, weight
  decay 1e-6 (Diffusion Policy's; Table I gives none).

Derived in notebooks/02_prior_aligned_diffusion.ipynb (the schedules and the toy); notebooks 04 and 05 (to
come) walk through Algs. 1 and 2 with this module.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from drip_lite import schedules as S
from drip_lite.checkpoints import load_checkpoint, load_state_checked, require_entries, save_checkpoint
from drip_lite.config import DiffusionScheduleConfig
from drip_lite.policy import BasePolicy
from drip_lite.nets import (
    EncoderConfig,
    GaussianActorHead,
    ObservationEncoder,
    TwinCritic,
    encoder_config_dict,
    encoder_config_from_dict,
    obs_to_tensor,
    squashed_moments,
)

ACTION_DIM = 2
"""(step length, steering), normalised to [-1, 1]^2 (ARCHITECTURE.md)"""


# --------------------------------------------------------------------------------------------
# The seven methods
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MethodSpec:
    """The four switches that make a method (module docstring, table)."""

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
    """size of the sinusoidal embedding of k (module docstring, "Timestep embedding")"""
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

    Sizing (one thread, batch 64, two measurements while other jobs loaded the 2 cores to a load average
    of 5-10, so an idle machine is faster): an IL step (one f_phi and one eps_theta forward + backward) took
    30-70 ms; a DQL step 140-540 ms (the value term's 25-step chain with gradients, the TD target's 25-step
    chain and three more encoder passes); a DRIP-RL step 70-280 ms (5-step chains). An epoch is
    ceil(N / 64) steps, so 20k pairs x 10 epochs = 3,130 steps: 2-4 minutes per IL run, 7-28 per DQL run.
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


# --------------------------------------------------------------------------------------------
# k*, the inference grid and the torch DDIM chain (Eqs. (12) (ddim 1), (13) (ddim 2), Alg. 2)
# --------------------------------------------------------------------------------------------
def k_from_ratio(k_ratio: float, K: int) -> int:
    """k* = k_ratio * K, which must be an integer step in 1..K (0.2 x 100 = 20)."""
    x = float(k_ratio) * K
    k = round(x) if np.isfinite(x) else 0
    if not (1 <= k <= K and abs(k - x) < 1e-6):
        raise ValueError(
            f"k_ratio is {k_ratio!r}; expected k*/K with k* = k_ratio * {K} an integer in 1..{K}"
        )
    return int(k)


def select_k_star_on_grid(sigma_rl: np.ndarray, alpha_bars: np.ndarray, n_steps: int) -> int:
    """Eq. (17) (k selection) on the DDIM inference grid (ARCHITECTURE.md): k* = argmin_k |sigma_RL -
    sqrt(1 - abar_k)| over the grid's steps k > 0, sigma_RL = the mean of the dataset's per-dimension stds."""
    K = len(alpha_bars) - 1
    return S.select_k_star(sigma_rl, alpha_bars, candidates=S.ddim_timesteps(K, n_steps)[:-1])


def inference_grid(K: int, n_steps: int, start: int | None = None) -> np.ndarray:
    """The DDIM grid from ``start`` (None = K) down to 0: :func:`drip_lite.schedules.ddim_timesteps`, and for
    a start off the grid (k* = 10 with stride 4) [start, then the grid entries below it]: [10, 8, 4, 0]."""
    full = S.ddim_timesteps(K, n_steps)
    if start is None or start == K:
        return full
    if start in full:
        return S.ddim_timesteps(K, n_steps, start=int(start))
    if not 1 <= start <= K:
        raise ValueError(f"start is {start!r}; expected a step in 1..{K}")
    return np.concatenate([[int(start)], full[full < start]]).astype(np.int64)


@dataclass(frozen=True)
class ChainStep:
    """The floats one DDIM step from k to k_prev needs (read from the abar table once)."""

    k: int
    k_prev: int
    inv_sqrt_abar: float
    """1 / sqrt(abar_k)"""
    sqrt_one_minus_abar: float
    """sqrt(1 - abar_k)"""
    sqrt_abar_prev: float
    """sqrt(abar_k_prev)"""
    sqrt_one_minus_abar_prev: float
    """sqrt(1 - abar_k_prev)"""


def chain_steps(timesteps: Sequence[int], alpha_bars: np.ndarray) -> list[ChainStep]:
    """The DDIM steps of a decreasing grid ending in 0, with their coefficients from ``alpha_bars``."""
    ts = np.asarray(timesteps, dtype=np.int64)
    if ts.ndim != 1 or ts.size < 2 or ts[-1] != 0 or np.any(np.diff(ts) >= 0):
        raise ValueError(f"timesteps must be a decreasing 1-D grid ending in 0; got {timesteps!r}")
    ab = S.check_alpha_bars(alpha_bars)
    if ts[0] > ab.size - 1:
        raise ValueError(f"timesteps start at {ts[0]}; the schedule has K = {ab.size - 1}")
    return [
        ChainStep(
            int(k),
            int(kp),
            float(1.0 / np.sqrt(ab[k])),
            float(np.sqrt(1.0 - ab[k])),
            float(np.sqrt(ab[kp])),
            float(np.sqrt(1.0 - ab[kp])),
        )
        for k, kp in zip(ts[:-1], ts[1:], strict=True)
    ]


def ddim_chain(
    eps_fn: Callable[[torch.Tensor, int], torch.Tensor],
    a_start: torch.Tensor,
    steps: Sequence[ChainStep],
    clip: bool = True,
    return_chain: bool = False,
):
    """Deterministic DDIM from a_start = a^(steps[0].k) to a^(0), differentiable end to end (torch).

    a_hat0 = (a^(k) - sqrt(1 - abar_k) eps_theta) / sqrt(abar_k), clipped to [-1, 1]^2 when ``clip``
    (Eq. (12) (ddim 1)); a^(k_prev) = sqrt(abar_k_prev) a_hat0 + sqrt(1 - abar_k_prev) eps_theta
    (Eq. (13) (ddim 2)).
    ``eps_fn(a, k)`` is called once per step (Alg. 2 lines 3-6). The same update as
    :func:`drip_lite.schedules.ddim_step` (a test compares them), kept here so that clipping and gradients
    (the Q term of Eq. (27) (dql)) live in one place.
    """
    a = a_start
    chain = [a]
    for st in steps:
        eps = eps_fn(a, st.k)
        a0_hat = (a - st.sqrt_one_minus_abar * eps) * st.inv_sqrt_abar
        if clip:
            a0_hat = a0_hat.clamp(-1.0, 1.0)
        a = st.sqrt_abar_prev * a0_hat + st.sqrt_one_minus_abar_prev * eps
        chain.append(a)
    return (a, chain) if return_chain else a


def chain_start(
    z: torch.Tensor,
    from_prior: bool,
    mu_rl: torch.Tensor | None,
    sigma_rl: torch.Tensor | None,
    k_start: int,
    alpha_bars: np.ndarray,
    prior_start: PriorStart = "paper",
) -> torch.Tensor:
    """a^(k_start) from standard normal draws ``z``: z itself (N(0, I), DP / DQL at k = K), or from the prior:
    mu_RL + sigma_RL z (``"paper"``, Alg. 2 line 2) or sqrt(abar_k*) mu_RL + sqrt(1 - abar_k*) z
    (``"marginal"``, the aligned marginal at k*, notebook 02)."""
    if not from_prior:
        return z
    if mu_rl is None or sigma_rl is None:
        raise ValueError("a prior start needs mu_RL and sigma_RL; got None")
    if prior_start == "paper":
        return mu_rl + sigma_rl * z
    if prior_start == "marginal":
        _, std = S.aligned_start_moments(np.zeros(ACTION_DIM), k_start, alpha_bars)
        return float(np.sqrt(alpha_bars[k_start])) * mu_rl + std * z
    raise ValueError(f"prior_start is {prior_start!r}; expected one of {', '.join(PRIOR_STARTS)}")


# --------------------------------------------------------------------------------------------
# Networks: eps_theta, the model (f_phi + eps_theta + tables), the prior, the critics
# --------------------------------------------------------------------------------------------
class SinusoidalEmbedding(nn.Module):
    """[sin(k w_i), cos(k w_i)] with w_i = 10000^(-i / (dim/2 - 1)) (Transformer / DDPM positional code) of
    the integer step k."""

    def __init__(self, dim: int):
        super().__init__()
        if dim < 4 or dim % 2:
            raise ValueError(f"time embedding dim is {dim!r}; expected an even integer >= 4")
        half = dim // 2
        self.register_buffer("freqs", torch.exp(-math.log(10000.0) * torch.arange(half) / (half - 1)))

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        x = k.to(self.freqs.dtype)[:, None] * self.freqs[None, :]
        return torch.cat([torch.sin(x), torch.cos(x)], dim=-1)


class EpsHead(nn.Module):
    """eps_theta(a^(k), k, h): an MLP (Mish) over [a^(k), MLP(sinusoidal(k)), h] (Diffusion-QL's head with the
    observation replaced by h = f_phi(o), Sec. IV-A)."""

    def __init__(
        self,
        latent_dim: int,
        action_dim: int = ACTION_DIM,
        hidden: int = 256,
        layers: int = 3,
        t_dim: int = 32,
    ):
        super().__init__()
        self.time = nn.Sequential(
            SinusoidalEmbedding(t_dim), nn.Linear(t_dim, 2 * t_dim), nn.Mish(), nn.Linear(2 * t_dim, t_dim)
        )
        mods: list[nn.Module] = []
        for i in range(layers):
            mods += [nn.Linear(action_dim + t_dim + latent_dim if i == 0 else hidden, hidden), nn.Mish()]
        mods.append(nn.Linear(hidden, action_dim))
        self.net = nn.Sequential(*mods)

    def embed(self, k: torch.Tensor) -> torch.Tensor:
        """The time features of steps ``k`` (B,) (cacheable at inference: they depend on k only)."""
        return self.time(k)

    def forward(self, a_k: torch.Tensor, t_emb: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([a_k, t_emb.expand(a_k.shape[0], -1), h], dim=-1))


class ConditionedEps:
    """eps_theta for inference chains, the same function as :meth:`EpsHead.forward` (a test compares them)
    with the work that does not change along a chain done once: the first layer's input is [a^(k), t_k, h],
    so its h term W_h h + b is computed once per observation (:meth:`bind`) and its k term W_t t_k once per
    grid step (here), and each step runs plain ``F.linear`` / ``F.mish`` calls (half the time of the module
    call at batch 1 on a CPU). Inference only: the weights are read when this object is made."""

    def __init__(self, head: EpsHead, ks: Sequence[int]):
        first = head.net[0]
        t_dim = head.time[-1].out_features
        self.w_a = first.weight[:, :ACTION_DIM].detach()
        self.w_h = first.weight[:, ACTION_DIM + t_dim :].detach()
        self.b = first.bias.detach()
        self.layers = [(m.weight.detach(), m.bias.detach()) for m in head.net[2::2]]
        with torch.inference_mode():
            kt = torch.as_tensor(np.asarray(ks), dtype=torch.long, device=first.weight.device)
            t_terms = F.linear(head.embed(kt), first.weight[:, ACTION_DIM : ACTION_DIM + t_dim])
        self.t_terms = {int(k): t_terms[i : i + 1].clone() for i, k in enumerate(ks)}

    def bind(self, h: torch.Tensor) -> torch.Tensor:
        """W_h h + b: the first layer's observation term for a batch of latents h (B, latent)."""
        return F.linear(h, self.w_h, self.b)

    def __call__(self, a_k: torch.Tensor, k: int, base: torch.Tensor) -> torch.Tensor:
        """eps_theta(a^(k), k, h) with ``base`` = :meth:`bind` (h); ``k`` one of the grid's steps."""
        x = F.mish(F.linear(a_k, self.w_a) + base + self.t_terms[k])
        for w, b in self.layers[:-1]:
            x = F.mish(F.linear(x, w, b))
        return F.linear(x, *self.layers[-1])


class DiffusionModel(nn.Module):
    """f_phi + eps_theta of one method, with its schedule, k* and the training table of Alg. 1.

    ``train_table`` is :func:`drip_lite.schedules.forward_coefficients` with k* for the aligned methods
    (Eq. (16) (modified forward), Eq. (22) (new loss)) and without it for the standard ones (Eq. (8)
    (diffusion forward), Eq. (14) (dp loss)); :func:`dp_loss` reads it.
    """

    def __init__(self, method: str, config: DiffusionConfig, encoder_config: EncoderConfig, k_star: int):
        super().__init__()
        self.method = method
        self.spec = method_spec(method)
        self.config = config
        self.alpha_bars = alpha_bars_of(config.schedule)
        self.K = len(self.alpha_bars) - 1
        if isinstance(k_star, bool) or not isinstance(k_star, (int, np.integer)) or not 1 <= k_star <= self.K:
            raise ValueError(f"k* is {k_star!r}; expected an integer step in 1..K = 1..{self.K}")
        self.k_star = int(k_star)
        self.encoder = ObservationEncoder(encoder_config)
        self.head = EpsHead(
            encoder_config.latent_dim,
            ACTION_DIM,
            config.hidden,
            config.head_layers,
            config.time_embedding_dim,
        )
        table = S.forward_coefficients(self.alpha_bars, self.k_star if self.spec.aligned else None)
        self.register_buffer("train_table", torch.as_tensor(table, dtype=torch.float32), persistent=False)

    @property
    def encoder_config(self) -> EncoderConfig:
        return self.encoder.config

    def eps(self, a_k: torch.Tensor, k: torch.Tensor | int, h: torch.Tensor) -> torch.Tensor:
        """eps_theta(a^(k), k, h) for a batch; ``k`` a LongTensor (B,) or one int for the whole batch."""
        if isinstance(k, int):
            k = torch.full((1,), k, dtype=torch.long, device=a_k.device)
        return self.head(a_k, self.head.embed(k), h)

    def train_steps(self, from_prior: bool | None = None, k_start: int | None = None) -> list[ChainStep]:
        """The DDIM steps of a chain: truncated at k* (or ``k_start``) when it starts from the prior, else
        the full grid from K (Alg. 2; Alg. 1 lines 11-15 use the same chain)."""
        from_prior = self.spec.prior_start if from_prior is None else from_prior
        start = (self.k_star if k_start is None else k_start) if from_prior else None
        grid = inference_grid(self.K, self.config.schedule.inference_steps, start)
        return chain_steps(grid, self.alpha_bars)


class RLPrior(nn.Module):
    """The frozen SAC prior: o -> (mu_RL, sigma_RL) of N(mu_RL, sigma_RL^2) in the normalised action space
    (Eq. (15) (RL distribution)), the moments of the tanh-squashed Gaussian
    (:func:`drip_lite.nets.squashed_moments`)."""

    def __init__(self, encoder_config: EncoderConfig, hidden: int = 256):
        super().__init__()
        self.encoder = ObservationEncoder(encoder_config)
        self.actor = GaussianActorHead(encoder_config.latent_dim, ACTION_DIM, hidden)
        self.requires_grad_(False)
        self.eval()

    @classmethod
    def from_state(cls, state: Mapping[str, Any], what: str = "SAC prior") -> RLPrior:
        """From a SAC checkpoint dict (or the ``prior`` entry of a diffusion checkpoint): ``encoder_config``
        (dict), ``encoder`` and ``actor`` state dicts."""
        missing = [k for k in ("encoder_config", "encoder", "actor") if k not in state]
        if missing:
            raise ValueError(f"{what}: entries {missing} missing; expected encoder_config, encoder and actor")
        cfg = encoder_config_from_dict(dict(state["encoder_config"]))
        hidden = int(state["actor"]["net.0.weight"].shape[0])
        prior = cls(cfg, hidden)
        load_state_checked(prior.encoder, state["encoder"], f"{what} encoder")
        load_state_checked(prior.actor, state["actor"], f"{what} actor")
        return prior

    def state(self) -> dict[str, Any]:
        """What a diffusion checkpoint embeds (``prior`` entry)."""
        return {
            "encoder_config": encoder_config_dict(self.encoder.config),
            "encoder": self.encoder.state_dict(),
            "actor": self.actor.state_dict(),
        }

    @torch.no_grad()
    def moments(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu_RL, sigma_RL), each (B, 2), at observations ``obs`` (Alg. 2 line 1)."""
        m, log_s = self.actor(self.encoder(obs))
        return squashed_moments(m, log_s)


class Critic(nn.Module):
    """Q_1, Q_2 (Eq. (27) (dql)'s Q-tilde = their min) on their own encoder: Q(o, a) = TwinCritic(f(o), a)."""

    def __init__(self, encoder_config: EncoderConfig, hidden: int = 256):
        super().__init__()
        self.encoder = ObservationEncoder(encoder_config)
        self.q = TwinCritic(encoder_config.latent_dim, ACTION_DIM, hidden)

    def forward(self, obs: dict[str, torch.Tensor], a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q(self.encoder(obs), a)


# --------------------------------------------------------------------------------------------
# The dataset interface
# --------------------------------------------------------------------------------------------
OBS_KEYS = ("bev", "lidar", "target")


@dataclass
class TransitionData:
    """The rollout dataset as :func:`train` reads it: N successful-episode steps of the RL prior (Sec. IV-A).

    - ``obs``: dict of ``bev`` (N, H, W) uint8 0/1, ``lidar`` (N, 36) float32 [m], ``target`` (N, 6)
      float32 (the env's observation, batched);
    - ``action`` (N, 2): the executed action a^(0), normalised to [-1, 1]^2;
    - ``mu_rl``, ``sigma_rl`` (N, 2): the prior's moments at o in the same space;
    - ``reward`` (N,), ``next_obs`` (like ``obs``), ``done`` (N,) (1 where the episode ended at this step):
      needed by the offline-RL methods only;
    - ``next_mu_rl``, ``next_sigma_rl`` (N, 2): the prior at o' (optional; DRIP-RL's TD target computes
      them with the SAC prior when absent);
    - ``from_expansion`` (N,): carried, not used by training.

    :meth:`from_arrays` builds it from flat arrays (an ``np.load`` of an .npz with keys ``bev``, ``lidar``,
    ``target``, ``action``, ``mu_rl``, ``sigma_rl``, ``reward``, ``next_bev``, ``next_lidar``,
    ``next_target``, ``done`` and optionally ``next_mu_rl``, ``next_sigma_rl``, ``from_expansion``).
    """

    obs: dict[str, np.ndarray]
    action: np.ndarray
    mu_rl: np.ndarray
    sigma_rl: np.ndarray
    reward: np.ndarray | None = None
    next_obs: dict[str, np.ndarray] | None = None
    done: np.ndarray | None = None
    next_mu_rl: np.ndarray | None = None
    next_sigma_rl: np.ndarray | None = None
    from_expansion: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.action)
        if n == 0:
            raise ValueError("the dataset is empty; expected at least one (o, a) pair")
        self.obs = _check_obs(self.obs, n, "obs")
        self.action = _check_array(self.action, (n, ACTION_DIM), "action")
        if np.abs(self.action).max() > 1.0 + 1e-6:
            raise ValueError(
                f"action holds values up to {np.abs(self.action).max():.3g} in magnitude; expected "
                "normalised actions in [-1, 1]^2"
            )
        self.mu_rl = _check_array(self.mu_rl, (n, ACTION_DIM), "mu_rl")
        self.sigma_rl = _check_array(self.sigma_rl, (n, ACTION_DIM), "sigma_rl")
        if not np.all(self.sigma_rl > 0):
            raise ValueError("sigma_rl must be positive everywhere (the prior's std in the normalised space)")
        if self.reward is not None:
            self.reward = _check_array(self.reward, (n,), "reward")
        if self.done is not None:
            self.done = _check_array(self.done, (n,), "done")
        if self.next_obs is not None:
            self.next_obs = _check_obs(self.next_obs, n, "next_obs")
        for name in ("next_mu_rl", "next_sigma_rl"):
            if getattr(self, name) is not None:
                setattr(self, name, _check_array(getattr(self, name), (n, ACTION_DIM), name))
        if (self.next_mu_rl is None) != (self.next_sigma_rl is None):
            raise ValueError("next_mu_rl and next_sigma_rl come together; got only one of them")

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> TransitionData:
        """From flat arrays (class docstring); keys beyond those named are ignored."""
        need = [*OBS_KEYS, "action", "mu_rl", "sigma_rl"]
        missing = [k for k in need if k not in arrays]
        if missing:
            raise ValueError(f"dataset arrays lack {missing}; expected at least {need}")
        has_next = all(f"next_{k}" in arrays for k in OBS_KEYS)

        def get(k):
            return np.asarray(arrays[k]) if k in arrays else None

        return cls(
            obs={k: np.asarray(arrays[k]) for k in OBS_KEYS},
            action=get("action"),
            mu_rl=get("mu_rl"),
            sigma_rl=get("sigma_rl"),
            reward=get("reward"),
            next_obs={k: np.asarray(arrays[f"next_{k}"]) for k in OBS_KEYS} if has_next else None,
            done=get("done"),
            next_mu_rl=get("next_mu_rl"),
            next_sigma_rl=get("next_sigma_rl"),
            from_expansion=get("from_expansion"),
        )

    def __len__(self) -> int:
        return len(self.action)

    @property
    def has_transitions(self) -> bool:
        """Whether reward, next_obs and done are there (the offline-RL methods need them)."""
        return self.reward is not None and self.next_obs is not None and self.done is not None

    def batch(self, idx: np.ndarray, device: str | torch.device = "cpu") -> dict[str, Any]:
        """Rows ``idx`` as float32 tensors on ``device``: obs, action, mu_rl, sigma_rl (+ the RL entries)."""

        def t(x):
            return torch.as_tensor(x[idx], dtype=torch.float32, device=device)

        b: dict[str, Any] = {
            "obs": obs_to_tensor({k: v[idx] for k, v in self.obs.items()}, device),
            "action": t(self.action),
            "mu_rl": t(self.mu_rl),
            "sigma_rl": t(self.sigma_rl),
        }
        if self.has_transitions:
            b["reward"], b["done"] = t(self.reward), t(self.done)
            b["next_obs"] = obs_to_tensor({k: v[idx] for k, v in self.next_obs.items()}, device)
        if self.next_mu_rl is not None:
            b["next_mu_rl"], b["next_sigma_rl"] = t(self.next_mu_rl), t(self.next_sigma_rl)
        return b


def _check_array(x: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.shape != shape:
        raise ValueError(f"dataset field {name!r} has shape {a.shape}; expected {shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"dataset field {name!r} holds NaN or infinity; expected finite numbers")
    return a


def _check_obs(obs: Mapping[str, np.ndarray], n: int, name: str) -> dict[str, np.ndarray]:
    missing = [k for k in OBS_KEYS if k not in obs]
    if missing:
        raise ValueError(f"dataset field {name!r} lacks {missing}; expected the keys {list(OBS_KEYS)}")
    out = {}
    for k in OBS_KEYS:
        a = np.asarray(obs[k])
        if a.ndim < 2 or a.shape[0] != n:
            raise ValueError(f"dataset field {name}[{k!r}] has shape {a.shape}; expected ({n}, ...)")
        out[k] = a
    return out


# --------------------------------------------------------------------------------------------
# Losses of Alg. 1
# --------------------------------------------------------------------------------------------
def dp_loss(
    model: DiffusionModel,
    h: torch.Tensor,
    a0: torch.Tensor,
    mu_rl: torch.Tensor,
    k: torch.Tensor,
    eps: torch.Tensor,
) -> torch.Tensor:
    """L_DP: mean || eps_target - eps_theta(a^(k), k, h) ||^2 (Alg. 1 lines 7-10).

    With the aligned table (DRIP) a^(k) = sqrt(abar_k) mu(k) + sqrt(1 - abar_k) eps (Eq. (16)
    (modified forward), mu(k) of Eq. (26) (mu final)) and eps_target = eps + sqrt(abar_k / (1 - abar_k))
    (mu(k) - a0) (Eq. (22) (new loss)); with the standard table a^(k) = sqrt(abar_k) a0 +
    sqrt(1 - abar_k) eps and eps_target = eps (Eq. (14) (dp loss)).
    """
    a_k, eps_target = S.prior_aligned_sample_torch(a0, mu_rl, k, model.train_table, eps)
    return F.mse_loss(model.eps(a_k, k, h), eps_target)


def q_value_term(
    model: DiffusionModel,
    critic: Critic,
    h_critic: torch.Tensor,
    h: torch.Tensor,
    a_start: torch.Tensor,
    steps: Sequence[ChainStep],
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """-lambda Q-tilde(o, a_hat0) / mean |Q-tilde| with a_hat0 from the deterministic DDIM chain from
    ``a_start`` over ``steps``, gradients through every step (Eq. (27) (dql), Alg. 1 lines 11-15).
    Q-tilde = min(Q_1, Q_2); the normalisation (detached) is Diffusion-QL's. ``h_critic`` = the critics'
    encoding of o (no gradient is needed there: only eps_theta and f_phi learn from this term). Returns
    (term, a_hat0)."""
    a0_hat = ddim_chain(lambda a, k: model.eps(a, k, h), a_start, steps, clip=model.config.clip_sample)
    critic.q.requires_grad_(False)  # the gradient flows into a_hat0 only, not into the critics' weights
    try:
        q1, q2 = critic.q(h_critic, a0_hat)
    finally:
        critic.q.requires_grad_(True)
    q = torch.min(q1, q2)
    return -lam * q.mean() / q.abs().mean().detach().clamp_min(1e-8), a0_hat


# --------------------------------------------------------------------------------------------
# Training (Alg. 1)
# --------------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What :func:`train` returns: the model, the prior it was trained with, the critics (offline RL), the
    per-step loss history and ``info`` (seed, steps, pairs, mean sigma_RL, device, seconds); :meth:`save`
    writes the checkpoint."""

    model: DiffusionModel
    prior: RLPrior | None
    critic: Critic | None
    history: dict[str, np.ndarray]
    info: dict[str, Any]

    @property
    def method(self) -> str:
        return self.model.method

    def policy(self, **kwargs) -> DiffusionPolicy:
        """The evaluation policy (:class:`DiffusionPolicy`; keyword arguments are its options)."""
        return DiffusionPolicy(self.model, self.prior, **kwargs)

    def save(self, path: str | Path) -> None:
        """Write the checkpoint (kind = method name), atomically."""
        save_diffusion_checkpoint(path, self.model, self.prior, self.critic, self.history, self.info)


def _load_sac(sac: str | Path | Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    if sac is None or isinstance(sac, Mapping):
        return sac
    return load_checkpoint(sac, kinds=("sac",))


def _resolve_encoder_config(config: DiffusionConfig, sac: Mapping[str, Any] | None) -> EncoderConfig:
    sac_cfg = encoder_config_from_dict(dict(sac["encoder_config"])) if sac is not None else None
    if config.encoder is None:
        return sac_cfg or EncoderConfig()
    if sac_cfg is not None and config.encoder != sac_cfg:
        raise ValueError(
            f"config.encoder is {config.encoder}, but the SAC checkpoint's encoder is {sac_cfg}; every "
            "method uses the prior's encoder shape (leave config.encoder None)"
        )
    return config.encoder


def resolve_k_star(config: DiffusionConfig, sigma_rl: np.ndarray, alpha_bars: np.ndarray) -> int:
    """k* of a run: from ``config.k_ratio`` when set, else Eq. (17) (k selection) on the dataset's sigma_RL
    over the inference grid (Alg. 1 line 3)."""
    K = len(alpha_bars) - 1
    if config.k_ratio is not None:
        return k_from_ratio(config.k_ratio, K)
    return select_k_star_on_grid(sigma_rl, alpha_bars, config.schedule.inference_steps)


def n_train_steps(config: DiffusionConfig, n_data: int) -> int:
    """Gradient steps of a run: ``epochs`` passes of ceil(N / batch) steps, capped at ``max_steps``."""
    if config.epochs <= 0 or config.batch_size < 1:
        raise ValueError(
            f"epochs = {config.epochs!r}, batch_size = {config.batch_size!r}; expected both positive"
        )
    steps = max(1, math.ceil(config.epochs * math.ceil(n_data / config.batch_size)))
    if config.max_steps is not None:
        if config.max_steps < 1:
            raise ValueError(f"max_steps is {config.max_steps!r}; expected a positive integer or None")
        steps = min(steps, config.max_steps)
    return steps


def _batches(n: int, batch_size: int, rng: np.random.Generator) -> Iterator[np.ndarray]:
    """Minibatch indices forever: a fresh permutation each epoch, in consecutive slices."""
    while True:
        perm = rng.permutation(n)
        for i in range(0, n, batch_size):
            yield perm[i : i + batch_size]


def _adamw_step(opt: torch.optim.Optimizer, loss: torch.Tensor, params, max_norm: float | None) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if max_norm is not None:
        nn.utils.clip_grad_norm_(params, max_norm)
    opt.step()


def train(
    method: str,
    data: TransitionData,
    config: DiffusionConfig | None = None,
    sac: str | Path | Mapping[str, Any] | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> TrainResult:
    """Alg. 1 for every method of :data:`METHODS` (IL and offline RL).

    Each step: sample (o, a^(0), mu_RL, sigma_RL) from ``data`` (line 5; the prior's moments are the dataset's
    stored ones, line 6), k ~ U{1..K}, eps ~ N(0, I); the pair (a^(k), eps_target) from the method's table
    (lines 7-8: Eq. (22) (new loss) for DRIP, Eq. (14) (dp loss) otherwise); L_DP (lines 9-10). Offline RL
    adds, first, a TD step of the twin critics towards r + gamma (1 - done) min Q_target(o', a') with a' from
    the current policy's chain at o', then the value term of Eq. (27) (dql) on a_hat0 from the deterministic
    DDIM chain (lines 11-15), truncated at k* from the prior for DRIP-RL.

    ``sac``: the SAC checkpoint (path or dict with ``encoder``, ``encoder_config``, ``actor``); needed by
    every method except ``dp`` and ``dql`` (encoder initialisation, the prior at inference).
    ``device``: "cpu", or "cuda" where a user has one. The same seed gives the same weights (on one device).
    """
    from tqdm import tqdm

    t_start = time.perf_counter()
    spec = method_spec(method)
    config = config or DiffusionConfig()
    if config.prior_start not in PRIOR_STARTS:
        raise ValueError(f"prior_start is {config.prior_start!r}; expected one of {', '.join(PRIOR_STARTS)}")
    if not isinstance(data, TransitionData):
        raise TypeError(f"data is a {type(data).__name__}; expected a TransitionData (see its docstring)")
    if spec.offline_rl and not data.has_transitions:
        raise ValueError(
            f"method {method!r} is offline RL and needs reward, next_obs and done in the dataset"
        )
    sac_ck = _load_sac(sac)
    if sac_ck is None and (spec.rl_init or spec.prior_start):
        raise ValueError(
            f"method {method!r} needs the SAC checkpoint (encoder initialisation and the prior); got sac=None"
        )
    enc_cfg = _resolve_encoder_config(config, sac_ck)
    device = torch.device(device)
    prior = RLPrior.from_state(sac_ck).to(device) if sac_ck is not None else None
    alpha_bars = alpha_bars_of(config.schedule)
    k_star = resolve_k_star(config, data.sigma_rl, alpha_bars)

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    gen = torch.Generator(device=device).manual_seed(seed)
    model = DiffusionModel(method, config, enc_cfg, k_star)
    if spec.rl_init:
        load_state_checked(model.encoder, sac_ck["encoder"], f"SAC encoder for {method!r}")
    model.to(device).train()
    opt = torch.optim.AdamW(
        [
            {"params": model.head.parameters(), "lr": config.head_lr},
            {"params": model.encoder.parameters(), "lr": config.encoder_lr},
        ],
        weight_decay=config.weight_decay,
    )
    critic = critic_target = critic_opt = None
    steps_chain: list[ChainStep] = []
    if spec.offline_rl:
        critic = Critic(enc_cfg, config.critic_hidden).to(device)
        critic.encoder.load_state_dict(model.encoder.state_dict())  # same start as the actor's f_phi
        critic_target = copy.deepcopy(critic).requires_grad_(False)
        critic_opt = torch.optim.AdamW(
            critic.parameters(), lr=config.critic_lr, weight_decay=config.weight_decay
        )
        steps_chain = model.train_steps()
        if spec.prior_start and data.next_mu_rl is None and prior is None:
            raise ValueError(f"method {method!r}: the TD target needs the prior at o' (next_mu_rl or SAC)")

    K = model.K
    n_steps = n_train_steps(config, len(data))
    hist = {k: np.full(n_steps, np.nan) for k in ("loss_dp", "loss_q", "loss_critic", "q_mean")}
    batches = _batches(len(data), config.batch_size, rng)
    bar = tqdm(range(n_steps), desc=f"train {method}", unit="step", disable=not progress)
    for step in bar:
        b = data.batch(next(batches), device)
        a0, mu, sigma = b["action"], b["mu_rl"], b["sigma_rl"]
        B = a0.shape[0]
        if spec.offline_rl:
            hist["loss_critic"][step], hist["q_mean"][step] = _critic_step(
                model, critic, critic_target, critic_opt, prior, b, steps_chain, gen, config
            )
        h = model.encoder(b["obs"])
        k = torch.randint(1, K + 1, (B,), generator=gen, device=device)  # Alg. 1 line 5
        eps = torch.randn(B, ACTION_DIM, generator=gen, device=device)
        loss = l_dp = dp_loss(model, h, a0, mu, k, eps)  # lines 7-10
        if spec.offline_rl:
            z = torch.randn(B, ACTION_DIM, generator=gen, device=device)
            start = chain_start(
                z, spec.prior_start, mu, sigma, steps_chain[0].k, alpha_bars, config.prior_start
            )
            with torch.no_grad():
                h_critic = critic.encoder(b["obs"])
            l_q, _ = q_value_term(model, critic, h_critic, h, start, steps_chain, config.lam)  # lines 11-15
            loss = l_dp + l_q
            hist["loss_q"][step] = l_q.item()
        _adamw_step(opt, loss, model.parameters(), config.max_grad_norm)  # line 19
        hist["loss_dp"][step] = l_dp.item()
        if step % 20 == 0:
            bar.set_postfix(loss_dp=f"{hist['loss_dp'][step]:.4f}")
    bar.close()
    model.eval()
    if critic is not None:
        critic.eval()
    info = {
        "seed": int(seed),
        "steps": n_steps,
        "n_pairs": len(data),
        "sigma_rl_mean": float(data.sigma_rl.mean()),
        "k_star": int(k_star),
        "device": str(device),
        "seconds": round(time.perf_counter() - t_start, 2),
    }
    return TrainResult(model, prior, critic, hist, info)


def _critic_step(
    model: DiffusionModel,
    critic: Critic,
    critic_target: Critic,
    opt: torch.optim.Optimizer,
    prior: RLPrior | None,
    b: dict[str, Any],
    steps_chain: Sequence[ChainStep],
    gen: torch.Generator,
    config: DiffusionConfig,
) -> tuple[float, float]:
    """One TD step of the twin critics with target networks (Diffusion-QL): y = r + gamma (1 - done)
    min(Q'_1, Q'_2)(o', a'), a' = the current diffusion policy's chain at o' (no gradient); then Polyak.
    Returns (TD loss, mean Q on the batch)."""
    spec = model.spec
    with torch.no_grad():
        o2 = b["next_obs"]
        h2 = model.encoder(o2)
        mu2 = sigma2 = None
        if spec.prior_start:
            if "next_mu_rl" in b:
                mu2, sigma2 = b["next_mu_rl"], b["next_sigma_rl"]
            else:
                mu2, sigma2 = prior.moments(o2)
        z = torch.randn(h2.shape[0], ACTION_DIM, generator=gen, device=h2.device)
        start = chain_start(
            z, spec.prior_start, mu2, sigma2, steps_chain[0].k, model.alpha_bars, config.prior_start
        )
        a2 = ddim_chain(lambda a, k: model.eps(a, k, h2), start, steps_chain, clip=config.clip_sample)
        q1t, q2t = critic_target(o2, a2)
        y = b["reward"] + config.gamma * (1.0 - b["done"]) * torch.min(q1t, q2t)
    q1, q2 = critic(b["obs"], b["action"])
    loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
    _adamw_step(opt, loss, critic.parameters(), config.max_grad_norm)
    with torch.no_grad():
        for p, pt in zip(critic.parameters(), critic_target.parameters(), strict=True):
            pt.lerp_(p, config.tau)
    return loss.item(), 0.5 * (q1 + q2).mean().item()


# --------------------------------------------------------------------------------------------
# Inference (Alg. 2) as an evaluation policy
# --------------------------------------------------------------------------------------------
class DiffusionPolicy(BasePolicy):
    """Alg. 2 behind the evaluation harness's :class:`~drip_lite.evaluate.Policy` protocol.

    ``act(obs, rng)``: h = f_phi(o); the start a^(k_start) from standard normal draws of the harness's numpy
    ``rng`` (so the same seed gives the same actions): N(0, I) at k = K for DP / DQL, the prior at k* for
    DRIP and prior init only (Alg. 2 lines 1-2); the deterministic DDIM chain (lines 3-6) with a_hat0 clipped
    to [-1, 1]^2 (``clip``); the final action, clipped to the box.

    Options (None = the checkpoint's setting): ``k_ratio`` (k*/K, overrides the trained k*; needs a prior
    start), ``prior_start`` ("paper" | "marginal"), ``clip`` (bool), ``start_from_prior`` (override the
    method's start: True on a DP / DQL model is the "prior init only" ablation at any k*/K).
    """

    def __init__(
        self,
        model: DiffusionModel,
        prior: RLPrior | None = None,
        k_ratio: float | None = None,
        prior_start: PriorStart | None = None,
        clip: bool | None = None,
        start_from_prior: bool | None = None,
        device: str | torch.device = "cpu",
    ):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.prior = prior.to(self.device) if prior is not None else None
        self.method = model.method
        self.start_from_prior = model.spec.prior_start if start_from_prior is None else bool(start_from_prior)
        self.prior_start = model.config.prior_start if prior_start is None else prior_start
        if self.prior_start not in PRIOR_STARTS:
            raise ValueError(
                f"prior_start is {self.prior_start!r}; expected one of {', '.join(PRIOR_STARTS)}"
            )
        self.clip = model.config.clip_sample if clip is None else bool(clip)
        if self.start_from_prior and self.prior is None:
            raise ValueError(f"{self.method!r} starts from the RL prior but no prior (SAC weights) was given")
        if not self.start_from_prior and k_ratio not in (None, 1.0):
            raise ValueError(
                f"k_ratio = {k_ratio!r} < 1 starts the chain at k* < K, which needs a prior start; "
                f"{self.method!r} starts from N(0, I) at K (pass start_from_prior=True for the "
                "prior-init-only ablation)"
            )
        if self.start_from_prior:
            self.k_start = model.k_star if k_ratio is None else k_from_ratio(k_ratio, model.K)
        else:
            self.k_start = model.K
        self.timesteps = inference_grid(
            model.K, model.config.schedule.inference_steps, self.k_start if self.start_from_prior else None
        )
        self.steps = chain_steps(self.timesteps, model.alpha_bars)
        self.name = self.method if k_ratio is None else f"{self.method}@{k_ratio:g}"
        self.eps = ConditionedEps(model.head, self.timesteps[:-1])

    @property
    def n_network_evals(self) -> int:
        """Calls of eps_theta per planning step (the chain's length; Alg. 2 lines 3-6)."""
        return len(self.steps)

    @property
    def n_encoder_evals(self) -> int:
        """Encoder passes per planning step: f_phi, plus the SAC prior's encoder for a prior start."""
        return 1 + int(self.start_from_prior)

    @torch.inference_mode()
    def sample(
        self, obs: dict[str, np.ndarray], rng: np.random.Generator, return_chain: bool = False
    ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, list[np.ndarray]]:
        """(a^(k_start), a^(0)) for the batched observation ``obs``, or (start, chain) with the whole chain
        (first = start, last = final action before the box clip) for the denoising pictures."""
        o = obs_to_tensor(obs, self.device)
        n = o["target"].shape[0]
        z = torch.as_tensor(rng.standard_normal((n, ACTION_DIM)), dtype=torch.float32, device=self.device)
        mu = sigma = None
        if self.start_from_prior:
            mu, sigma = self.prior.moments(o)
        start = chain_start(
            z, self.start_from_prior, mu, sigma, self.k_start, self.model.alpha_bars, self.prior_start
        )
        base = self.eps.bind(self.model.encoder(o))
        final, chain = ddim_chain(
            lambda a, k: self.eps(a, k, base), start, self.steps, self.clip, return_chain=True
        )
        if return_chain:
            return start.cpu().numpy().astype(np.float64), [c.cpu().numpy().astype(np.float64) for c in chain]
        return start.cpu().numpy().astype(np.float64), final.cpu().numpy().astype(np.float64)

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """(N, 2) actions in [-1, 1]^2 (Alg. 2 line 7)."""
        return np.clip(self.sample(obs, rng)[1], -1.0, 1.0)


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------
def save_diffusion_checkpoint(
    path: str | Path,
    model: DiffusionModel,
    prior: RLPrior | None = None,
    critic: Critic | None = None,
    history: Mapping[str, np.ndarray] | None = None,
    info: Mapping[str, Any] | None = None,
) -> None:
    """Write ``path`` (kind = the method name) with the config, the encoder config, f_phi, eps_theta, k*, the
    embedded SAC prior, the critics (offline RL), the loss history and the run's ``info``; atomically."""
    save_checkpoint(
        path,
        model.method,
        {
            "config": asdict(model.config),
            "encoder_config": encoder_config_dict(model.encoder_config),
            "encoder": model.encoder.state_dict(),
            "head": model.head.state_dict(),
            "k_star": int(model.k_star),
            "prior": prior.state() if prior is not None else None,
            "critic": critic.state_dict() if critic is not None else None,
            "history": {k: np.asarray(v) for k, v in (history or {}).items()},
            "info": dict(info or {}),
        },
    )


def model_from_checkpoint(
    ck: Mapping[str, Any], method: str | None = None, encoder_config: EncoderConfig | None = None
) -> tuple[DiffusionModel, RLPrior | None]:
    """The (model, prior) of a diffusion checkpoint dict. ``method`` / ``encoder_config``: what the caller
    expects; a checkpoint of another method or encoder shape is refused with a message naming both."""
    kind = ck.get("kind")
    if kind not in METHODS:
        raise ValueError(
            f"checkpoint holds a {kind!r} model; expected a diffusion method ({', '.join(METHOD_NAMES)})"
        )
    if method is not None:
        method_spec(method)
        if method != kind:
            raise ValueError(f"checkpoint holds a {kind!r} model; expected {method!r}")
    require_entries(ck, ("encoder_config", "config", "k_star", "encoder", "head"), repr(kind))
    enc_cfg = encoder_config_from_dict(dict(ck["encoder_config"]))
    if encoder_config is not None and encoder_config != enc_cfg:
        raise ValueError(f"checkpoint's {kind!r} encoder has shape {enc_cfg}; expected {encoder_config}")
    config = DiffusionConfig.from_dict(ck["config"])
    model = DiffusionModel(kind, config, enc_cfg, int(ck["k_star"]))
    load_state_checked(model.encoder, ck["encoder"], f"{kind!r} encoder")
    load_state_checked(model.head, ck["head"], f"{kind!r} eps_theta head")
    prior = RLPrior.from_state(ck["prior"], f"{kind!r} embedded SAC prior") if ck.get("prior") else None
    return model.eval(), prior


def policy_from_checkpoint(
    ck: Mapping[str, Any],
    method: str | None = None,
    encoder_config: EncoderConfig | None = None,
    **kwargs,
) -> DiffusionPolicy:
    """The :class:`DiffusionPolicy` of a checkpoint dict (``checkpoints.load_checkpoint_policy`` calls this);
    ``kwargs`` are the policy's options (k_ratio, prior_start, clip, start_from_prior, device)."""
    model, prior = model_from_checkpoint(ck, method, encoder_config)
    return DiffusionPolicy(model, prior, **kwargs)


def load_diffusion_policy(
    path: str | Path, method: str | None = None, encoder_config: EncoderConfig | None = None, **kwargs
) -> DiffusionPolicy:
    """Read ``path`` and build its policy (see :func:`policy_from_checkpoint`)."""
    return policy_from_checkpoint(load_checkpoint(path), method, encoder_config, **kwargs)


def untrained(
    method: str,
    sac: Mapping[str, Any] | None = None,
    config: DiffusionConfig | None = None,
    k_star: int | None = None,
    seed: int = 0,
) -> tuple[DiffusionModel, RLPrior | None]:
    """A freshly initialised (model, prior) of ``method`` without data (benchmarks time these; k* defaults to
    the Table I ratio 0.2)."""
    config = config or DiffusionConfig()
    torch.manual_seed(seed)
    enc_cfg = _resolve_encoder_config(config, sac)
    K = config.schedule.K
    model = DiffusionModel(method, config, enc_cfg, k_from_ratio(0.2, K) if k_star is None else k_star)
    if sac is not None and method_spec(method).rl_init:
        load_state_checked(model.encoder, sac["encoder"], "SAC encoder")
    prior = RLPrior.from_state(sac) if sac is not None else None
    return model.eval(), prior


# --------------------------------------------------------------------------------------------
# Plumbing for the pipeline: file names, reuse, the dataset file
# --------------------------------------------------------------------------------------------
def checkpoint_name(method: str, k_ratio: float | None = None, seed: int = 0) -> str:
    """File name of a method's checkpoint under ``data/checkpoints/``: ``drip_il.pt``; a k*/K sweep run that
    retrains (``k_ratio`` set) ``drip_il_k0.1.pt``; training seeds beyond 0 ``drip_il_s1.pt``."""
    method_spec(method)
    name = method if k_ratio is None else f"{method}_k{k_ratio:g}"
    return f"{name}.pt" if seed == 0 else f"{name}_s{seed}.pt"


def checkpoint_is_current(
    path: str | Path, method: str, config: DiffusionConfig, seed: int = 0, n_pairs: int | None = None
) -> bool:
    """Whether ``path`` holds ``method`` trained with exactly ``config`` and ``seed`` (and, if given, on a
    dataset of ``n_pairs`` pairs): the pipeline reuses such a file and retrains when anything changed."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        ck = load_checkpoint(path)
    except ValueError:
        return False
    info = ck.get("info", {})
    return (
        ck["kind"] == method
        and ck.get("config") == asdict(config)
        and info.get("seed") == seed
        and (n_pairs is None or info.get("n_pairs") == n_pairs)
    )


def load_transitions(path: str | Path) -> TransitionData:
    """The rollout dataset from an ``.npz`` with the flat keys of :meth:`TransitionData.from_arrays`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset {str(path)!r} does not exist")
    with np.load(path) as f:
        return TransitionData.from_arrays({k: f[k] for k in f.files})
