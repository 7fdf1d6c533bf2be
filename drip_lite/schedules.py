"""Noise schedules and the prior-aligned forward process of DRIP (paper Sec. III-B and IV-B).

Conventions (ARCHITECTURE.md): the diffusion step k is 1-indexed as in the paper, so every schedule array
has K + 1 entries and index 0 means "no noise" (abar_0 = 1). Everything is numpy in, numpy out and
batched over leading axes; the one torch twin, :func:`prior_aligned_sample_torch`, reads the same
coefficient table as the numpy version so the two cannot drift apart.

The forward process of DRIP (Eq. (16) (modified forward)) is linear in the clean action a0, the prior
mean mu_RL and the noise eps, so it is stored as a table of four coefficients per k
(:func:`forward_coefficients`):

    a^(k) = A_k a0 + B_k mu_RL + C_k eps          (Eq. (16) (modified forward) with Eq. (26) (mu final))
    eps'  = eps + D_k (mu_RL - a0)                (the target inside Eq. (22) (new loss))

Standard diffusion (Eq. (8) (diffusion forward), the DP / DQL baselines) is the same table with w1 = 0.

Derived in notebooks/02_prior_aligned_diffusion.ipynb.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

ArrayLike = Any  # numpy array or anything np.asarray accepts


# --------------------------------------------------------------------------------------------
# beta / abar schedules
# --------------------------------------------------------------------------------------------
def _check_K(K: int) -> int:
    if isinstance(K, bool) or not isinstance(K, (int, np.integer)) or K < 1:
        raise ValueError(f"K is {K!r}; expected a positive integer number of diffusion steps")
    return int(K)


def cosine_alpha_bars(K: int, s: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
    """abar_k, k = 0..K, of the cosine schedule (Nichol & Dhariwal 2021, Eq. 17).

    f(t) = cos^2(((t / K) + s) / (1 + s) * pi / 2), abar_t = f(t) / f(0), and beta_t =
    1 - abar_t / abar_{t-1} clipped at ``max_beta``; abar is then rebuilt as prod(1 - beta) so the
    clip is honoured (this is what makes abar_K tiny but not exactly 0).
    """
    K = _check_K(K)
    if not (s >= 0 and np.isfinite(s)):
        raise ValueError(f"s is {s!r}; expected a finite offset >= 0")
    if not (0 < max_beta < 1):
        raise ValueError(f"max_beta is {max_beta!r}; expected a number in (0, 1)")
    t = np.arange(K + 1, dtype=np.float64)
    f = np.cos((t / K + s) / (1 + s) * np.pi / 2) ** 2
    abar_raw = f / f[0]
    betas = np.minimum(1.0 - abar_raw[1:] / abar_raw[:-1], max_beta)
    return alpha_bars_from_betas(betas)


def linear_alpha_bars(K: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> np.ndarray:
    """abar_k, k = 0..K, for betas spaced linearly from ``beta_start`` (k = 1) to ``beta_end`` (k = K).

    This is DDPM's schedule (Ho et al. 2020) and the "beta_k range [1e-4, 0.02]" of the paper's
    Table I. Note: with K = 100 (Table I) it ends at abar_K ~ 0.37, far from pure noise; DDPM used
    it with K = 1000. Notebook 02 shows this.
    """
    K = _check_K(K)
    if not (0 < beta_start <= beta_end < 1):
        raise ValueError(
            f"beta range is [{beta_start!r}, {beta_end!r}]; expected 0 < beta_start <= beta_end < 1"
        )
    return alpha_bars_from_betas(np.linspace(beta_start, beta_end, K))


def alpha_bars_from_betas(betas: ArrayLike) -> np.ndarray:
    """abar_k = prod_{i<=k} (1 - beta_i) with abar_0 = 1 prepended; (K,) -> (K + 1,)."""
    betas = np.asarray(betas, dtype=np.float64)
    if betas.ndim != 1 or betas.size == 0 or not np.all((betas > 0) & (betas < 1)):
        raise ValueError("betas must be a non-empty 1-D array with every entry in (0, 1)")
    return np.concatenate([[1.0], np.cumprod(1.0 - betas)])


def betas_from_alpha_bars(alpha_bars: ArrayLike) -> np.ndarray:
    """beta_k = 1 - abar_k / abar_{k-1}, k = 1..K; the inverse of :func:`alpha_bars_from_betas`."""
    ab = check_alpha_bars(alpha_bars)
    return 1.0 - ab[1:] / ab[:-1]


def check_alpha_bars(alpha_bars: ArrayLike) -> np.ndarray:
    """Validate an abar table: 1-D, abar_0 = 1, strictly decreasing, all in (0, 1] (k = 0..K)."""
    ab = np.asarray(alpha_bars, dtype=np.float64)
    if ab.ndim != 1 or ab.size < 2:
        raise ValueError(f"alpha_bars has shape {ab.shape}; expected (K + 1,) with K >= 1")
    if abs(ab[0] - 1.0) > 1e-12:
        raise ValueError(f"alpha_bars[0] is {ab[0]!r}; expected 1 (index 0 = no noise)")
    if not (np.all(np.diff(ab) < 0) and ab[-1] > 0):
        raise ValueError("alpha_bars must be strictly decreasing and stay > 0")
    return ab


# --------------------------------------------------------------------------------------------
# DDIM grid and the truncation step k*
# --------------------------------------------------------------------------------------------
def ddim_timesteps(K: int, n_steps: int, start: int | None = None) -> np.ndarray:
    """The DDIM inference grid as a decreasing int array ending in 0.

    The full grid visits k = K, K - c, ..., c, 0 with c = K / n_steps (so ``n_steps`` model calls,
    one per entry except the final 0). ``start`` = k* truncates it: the chain begins at k* and makes
    k* / c model calls; ``ddim_timesteps(100, 25, start=20)`` is [20, 16, 12, 8, 4, 0] (5 calls,
    the paper's "k* = 0.2 x 25 = 5"). ``start`` must lie on the grid.
    """
    K = _check_K(K)
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or not 1 <= n_steps <= K:
        raise ValueError(f"n_steps is {n_steps!r}; expected an integer in 1..{K}")
    if K % n_steps != 0:
        raise ValueError(f"K = {K} is not a multiple of n_steps = {n_steps}; the grid would be uneven")
    stride = K // n_steps
    grid = np.arange(K, -1, -stride, dtype=np.int64)
    if start is None:
        return grid
    start = _check_k_star(start, K)
    if start % stride != 0:
        raise ValueError(f"start k* = {start} is not on the DDIM grid (multiples of {stride} up to {K})")
    return grid[grid <= start]


def _check_k_star(k_star: int, K: int) -> int:
    if isinstance(k_star, bool) or not isinstance(k_star, (int, np.integer)) or not 1 <= k_star <= K:
        raise ValueError(f"k* is {k_star!r}; expected an integer in 1..K = 1..{K}")
    return int(k_star)


def select_k_star(sigma_rl: ArrayLike, alpha_bars: ArrayLike, candidates: ArrayLike | None = None) -> int:
    """k* = argmin_k | sigma_RL - sqrt(1 - abar_k) |, Eq. (17) (k selection).

    ``sigma_rl`` is the RL prior's std in the normalised action space. The paper treats it as one
    number; given an array (per action dimension and/or per observation) the mean std is matched.
    ``candidates`` restricts k (ARCHITECTURE.md: k* is chosen on the DDIM inference grid, e.g.
    ``ddim_timesteps(K, 25)[:-1]``); by default every k in 1..K. Ties go to the smaller k.
    """
    ab = check_alpha_bars(alpha_bars)
    K = ab.size - 1
    sigma = np.asarray(sigma_rl, dtype=np.float64)
    if sigma.size == 0 or not np.all(np.isfinite(sigma)) or not np.all(sigma > 0):
        raise ValueError(f"sigma_RL must be finite and positive; got {sigma_rl!r}")
    ks = np.arange(1, K + 1) if candidates is None else np.asarray(candidates, dtype=np.int64).ravel()
    if ks.size == 0 or np.any((ks < 1) | (ks > K)):
        raise ValueError(f"candidates must be non-empty integers in 1..{K}; got {candidates!r}")
    ks = np.unique(ks)
    gap = np.abs(sigma.mean() - np.sqrt(1.0 - ab[ks]))
    return int(ks[np.argmin(gap)])


# --------------------------------------------------------------------------------------------
# The prior-aligned mean: w1, w2 and mu(k)
# --------------------------------------------------------------------------------------------
def _k_index(k: ArrayLike, K: int, low: int = 0) -> np.ndarray:
    k_arr = np.asarray(k)
    if not np.issubdtype(k_arr.dtype, np.integer):
        if not np.all(np.isfinite(k_arr)) or np.any(k_arr != np.round(k_arr)):
            raise ValueError(f"k must hold integers; got {k!r}")
        k_arr = k_arr.astype(np.int64)
    if np.any((k_arr < low) | (k_arr > K)):
        raise ValueError(f"k must lie in {low}..{K}; got values from {k_arr.min()} to {k_arr.max()}")
    return k_arr


def mean_weights(k: ArrayLike, k_star: int, alpha_bars: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """w1(k), w2(k) of Eq. (25) (coeff schedule).

    The prior-aligned mean interpolates from a0 (k = 0) to mu_RL (k = k*) with the accumulated
    noise std: w1 = sqrt((1 - abar_k) / (1 - abar_k*)) and w2 = 1 - w1 for k <= k*; w1 = 1, w2 = 0
    beyond. Hence the endpoint conditions of Eq. (20) (coefficients) and the bound of Eq. (24) (upper bound),
    |w1| / sqrt(1 - abar_k) = |1 - w2| / sqrt(1 - abar_k) <= U = 1 / sqrt(1 - abar_k*).

    Derived in notebooks/02_prior_aligned_diffusion.ipynb, section "Selection of coefficients".
    """
    ab = check_alpha_bars(alpha_bars)
    K = ab.size - 1
    k_star = _check_k_star(k_star, K)
    k_arr = _k_index(k, K)
    ratio = np.sqrt((1.0 - ab[k_arr]) / (1.0 - ab[k_star]))
    w1 = np.where(k_arr <= k_star, ratio, 1.0)
    w2 = np.where(k_arr <= k_star, 1.0 - ratio, 0.0)
    return w1, w2


def _check_actions(a0: ArrayLike, mu_rl: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    a0 = np.asarray(a0, dtype=np.float64)
    mu_rl = np.asarray(mu_rl, dtype=np.float64)
    if a0.ndim == 0:
        raise ValueError("a0 must have a trailing action axis, shape (..., D)")
    try:
        np.broadcast_shapes(a0.shape, mu_rl.shape)
    except ValueError:
        raise ValueError(f"a0 has shape {a0.shape} and mu_RL {mu_rl.shape}; they do not broadcast") from None
    if not (np.all(np.isfinite(a0)) and np.all(np.isfinite(mu_rl))):
        raise ValueError("a0 and mu_RL must be finite")
    return a0, mu_rl


def _per_sample(values: np.ndarray, like: np.ndarray) -> np.ndarray:
    """Give a per-k coefficient a trailing action axis so that it scales whole action vectors."""
    values = np.asarray(values)
    try:
        np.broadcast_shapes(values.shape, like.shape[:-1])
    except ValueError:
        raise ValueError(
            f"k has shape {values.shape}; expected one k per action, i.e. a shape that broadcasts "
            f"with the leading axes {like.shape[:-1]} of the actions"
        ) from None
    return values[..., None]


def prior_aligned_mean(
    a0: ArrayLike, mu_rl: ArrayLike, k: ArrayLike, k_star: int, alpha_bars: ArrayLike
) -> np.ndarray:
    """mu(k) = w1(k) mu_RL + w2(k) a0, Eq. (19) (mu blend) with the weights of Eq. (25) (coeff schedule),
    i.e. Eq. (26) (mu final). Actions have shape (..., D); ``k`` broadcasts with the leading axes (...).
    """
    a0, mu_rl = _check_actions(a0, mu_rl)
    w1, w2 = mean_weights(k, k_star, alpha_bars)
    return _per_sample(w1, a0) * mu_rl + _per_sample(w2, a0) * a0


# --------------------------------------------------------------------------------------------
# The forward process as a coefficient table, and the training pair (a^(k), eps')
# --------------------------------------------------------------------------------------------
def forward_coefficients(alpha_bars: ArrayLike, k_star: int | None = None) -> np.ndarray:
    """Table (K + 1, 4) of (A_k, B_k, C_k, D_k) with

        a^(k) = A_k a0 + B_k mu_RL + C_k eps,    eps' = eps + D_k (mu_RL - a0).

    With ``k_star`` it is DRIP's prior-aligned process: A = sqrt(abar) w2, B = sqrt(abar) w1,
    C = sqrt(1 - abar) (Eq. (16) (modified forward) with Eq. (26) (mu final)) and
    D = sqrt(abar / (1 - abar)) w1 (Eq. (22) (new loss)). For k <= k*, D_k = sqrt(abar_k) * U with
    U = 1 / sqrt(1 - abar_k*): the bound of Eq. (24) (upper bound) is what lets D be computed without
    the 0/0 of sqrt(abar / (1 - abar)) at small k.
    With ``k_star=None`` it is standard diffusion, Eq. (8) (diffusion forward): A = sqrt(abar), B = D = 0.
    Row 0 is (1, 0, 0, 0): no noise.
    """
    ab = check_alpha_bars(alpha_bars)
    K = ab.size - 1
    table = np.zeros((K + 1, 4))
    table[:, 2] = np.sqrt(1.0 - ab)
    if k_star is None:
        table[:, 0] = np.sqrt(ab)
        return table
    k_star = _check_k_star(k_star, K)
    k = np.arange(K + 1)
    w1, w2 = mean_weights(k, k_star, ab)
    table[:, 0] = np.sqrt(ab) * w2
    table[:, 1] = np.sqrt(ab) * w1
    U = 1.0 / np.sqrt(1.0 - ab[k_star])
    below = k <= k_star
    table[below, 3] = np.sqrt(ab[below]) * U  # = sqrt(abar/(1-abar)) * w1, without dividing by ~0
    above = ~below
    table[above, 3] = np.sqrt(ab[above] / (1.0 - ab[above]))  # w1 = 1 here
    return table


def prior_aligned_sample(
    a0: ArrayLike,
    mu_rl: ArrayLike,
    k: ArrayLike,
    k_star: int,
    alpha_bars: ArrayLike,
    eps: ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    """(a^(k), eps') for DRIP training: Eq. (16) (modified forward) and the target of Eq. (22) (new loss).

    a^(k) = sqrt(abar_k) mu(k) + sqrt(1 - abar_k) eps and eps' = eps + sqrt(abar_k / (1 - abar_k))
    (mu(k) - a0), so that a^(k) = sqrt(abar_k) a0 + sqrt(1 - abar_k) eps' (the same identity as
    standard diffusion: a DDIM step with the oracle eps_theta = eps' recovers a0 exactly).
    ``k`` in 1..K (k = 0 has no noise to predict), broadcasting with the leading axes of ``a0``.
    Alg. 1 lines 7-8; derived in notebooks/02_prior_aligned_diffusion.ipynb.
    """
    a0, mu_rl = _check_actions(a0, mu_rl)
    eps = np.asarray(eps, dtype=np.float64)
    if eps.shape != np.broadcast_shapes(a0.shape, mu_rl.shape):
        raise ValueError(f"eps has shape {eps.shape}; expected the action shape {a0.shape}")
    table = forward_coefficients(alpha_bars, k_star)
    k_arr = _k_index(k, table.shape[0] - 1, low=1)
    A, B, C, D = (_per_sample(table[k_arr, j], a0) for j in range(4))
    a_k = A * a0 + B * mu_rl + C * eps
    eps_target = eps + D * (mu_rl - a0)
    return a_k, eps_target


def prior_aligned_sample_torch(a0, mu_rl, k, table, eps):
    """Torch twin of :func:`prior_aligned_sample` for training loops (tensors in, tensors out).

    ``table`` is ``torch.as_tensor(forward_coefficients(alpha_bars, k_star))`` (or with
    ``k_star=None`` for standard diffusion); ``k`` is a LongTensor of shape (B,) with values in 1..K;
    a0, mu_rl and eps have shape (B, D). Tests check that both versions agree.
    """
    coef = table[k]  # (B, 4)
    A, B, C, D = (coef[:, j : j + 1].to(a0.dtype) for j in range(4))
    a_k = A * a0 + B * mu_rl + C * eps
    eps_target = eps + D * (mu_rl - a0)
    return a_k, eps_target


# --------------------------------------------------------------------------------------------
# DDIM reverse process (Eqs. (12) (ddim 1), (13) (ddim 2)) on a possibly truncated grid
# --------------------------------------------------------------------------------------------
ClipBounds = Any  # None, a number c (for [-c, c]) or a (low, high) pair of numbers or per-dimension arrays


def _clip_bounds(clip: ClipBounds) -> tuple[Any, Any] | None:
    """Normalise ``clip`` to (low, high) or None, refusing bounds that are not finite and ordered."""
    if clip is None:
        return None
    try:
        if np.ndim(clip) == 0:
            low, high = -float(clip), float(clip)
        else:
            low, high = clip
        lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"clip is {clip!r}; expected None, a number c (bounds [-c, c]) or a pair (low, high)"
        ) from None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ValueError(
            f"clip bounds are low={low!r}, high={high!r}; expected finite numbers with low < high"
        )
    return low, high


def _clip_to(x, bounds: tuple[Any, Any]):
    """Clip numpy arrays and torch tensors alike to [low, high] (bounds broadcast over the last axis)."""
    low, high = bounds
    if type(x).__module__.startswith("torch"):
        import torch

        as_t = lambda b: b if np.ndim(b) == 0 else torch.as_tensor(b, dtype=x.dtype, device=x.device)  # noqa: E731
        return torch.clamp(x, as_t(low), as_t(high))
    return np.clip(x, low, high)


def ddim_step(a_k, eps_pred, k: int, k_prev: int, alpha_bars: ArrayLike, clip: ClipBounds = None):
    """One deterministic DDIM update from step k to k_prev < k (the paper writes k - 1; on a skipped
    grid it is the next grid entry).

    a0_hat = (a^(k) - sqrt(1 - abar_k) eps_theta) / sqrt(abar_k)               Eq. (12) (ddim 1)
    a^(k_prev) = sqrt(abar_k_prev) a0_hat + sqrt(1 - abar_k_prev) eps_theta      Eq. (13) (ddim 2)

    ``k`` and ``k_prev`` are shared by the batch, so the coefficients are plain floats and this works
    on numpy arrays and torch tensors alike (gradients flow through a torch step, clipped or not).

    ``clip`` bounds the predicted clean action a0_hat before it enters Eq. (13) (ddim 2): None (default)
    leaves it alone, so the oracle chain is exact; a number c clips to [-c, c]; a pair (low, high) of
    numbers or per-dimension arrays clips to [low, high]. ``clip=(-1, 1)`` keeps a0_hat in the action
    box [-1, 1]^D, as Diffusion Policy does (diffusers' ``clip_sample=True``). Eq. (13) (ddim 2) then reuses
    the model's eps_theta as is, like diffusers' DDIMScheduler with its default
    ``use_clipped_model_output=False``. Notebook 02, "What goes wrong at k = K", shows why it matters
    at the first step of a chain started at k = K.
    """
    ab = np.asarray(alpha_bars, dtype=np.float64)
    K = ab.size - 1
    if not (0 <= k_prev < k <= K):
        raise ValueError(f"DDIM step from k = {k} to k_prev = {k_prev}; expected 0 <= k_prev < k <= {K}")
    bounds = _clip_bounds(clip)
    abar_k, abar_prev = float(ab[k]), float(ab[k_prev])
    a0_hat = (a_k - (1.0 - abar_k) ** 0.5 * eps_pred) / abar_k**0.5
    if bounds is not None:
        a0_hat = _clip_to(a0_hat, bounds)
    return abar_prev**0.5 * a0_hat + (1.0 - abar_prev) ** 0.5 * eps_pred


def ddim_sample(
    eps_model: Callable[[Any, int], Any],
    a_start,
    timesteps: ArrayLike,
    alpha_bars: ArrayLike,
    clip: ClipBounds = None,
    return_chain: bool = False,
):
    """Run the DDIM chain over ``timesteps`` (decreasing, ending in 0; e.g. from
    :func:`ddim_timesteps`, truncated at k* for DRIP) from ``a_start`` = a^(timesteps[0]).

    ``eps_model(a, k)`` returns eps_theta for the batch at step k. Alg. 2 lines 3-6. ``clip`` is
    passed to every :func:`ddim_step` (None = off; ``(-1, 1)`` = the action box). With
    ``return_chain`` it also returns the list of intermediate actions (first = start, last = a0).
    """
    ts = np.asarray(timesteps, dtype=np.int64)
    if ts.ndim != 1 or ts.size < 2 or ts[-1] != 0 or np.any(np.diff(ts) >= 0):
        raise ValueError(f"timesteps must be a decreasing 1-D grid ending in 0; got {timesteps!r}")
    _clip_bounds(clip)  # refuse bad bounds before the first model call
    a = a_start
    chain = [a]
    for k, k_prev in zip(ts[:-1], ts[1:], strict=True):
        a = ddim_step(a, eps_model(a, int(k)), int(k), int(k_prev), alpha_bars, clip=clip)
        chain.append(a)
    return (a, chain) if return_chain else a


def aligned_start_moments(mu_rl: ArrayLike, k_star: int, alpha_bars: ArrayLike) -> tuple[np.ndarray, float]:
    """Mean and std of the prior-aligned marginal at k*: N(sqrt(abar_k*) mu_RL, (1 - abar_k*) I).

    Alg. 2 line 2 starts instead from N(mu_RL, sigma_RL^2); the two agree only if abar_k* ~ 1 and
    sigma_RL = sqrt(1 - abar_k*). Notebook 02 measures the gap; the code offers both starts.
    """
    ab = check_alpha_bars(alpha_bars)
    k_star = _check_k_star(k_star, ab.size - 1)
    return np.sqrt(ab[k_star]) * np.asarray(mu_rl, dtype=np.float64), float(np.sqrt(1.0 - ab[k_star]))
