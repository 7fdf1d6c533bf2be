"""k*, the DDIM inference grid and the torch DDIM chain: :func:`k_from_ratio`, Eq. (17) (k selection) on
the grid (:func:`select_k_star_on_grid`), :func:`inference_grid`, the per-step coefficients
(:class:`ChainStep`), the deterministic, differentiable chain of Eqs. (12) (ddim 1) and (13) (ddim 2)
(:func:`ddim_chain`, Alg. 2 lines 3-6) and its start a^(k_start) (:func:`chain_start`, Alg. 2 line 2).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from drip_lite import schedules as S
from drip_lite.diffusion.config import ACTION_DIM, PRIOR_STARTS, PriorStart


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
