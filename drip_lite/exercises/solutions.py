"""Reference solutions of the exercise notebooks (notebooks/exercises/).

Each function fills one blank, written the way a student would: plain numpy, the paper's formula
line by line. ``DRIP_SOLUTIONS=1`` makes the notebooks use these (:func:`drip_lite.exercises.fill_blank`);
the checkers use them for the expected values; tests/test_exercises.py checks them against the library.
Instructors: this file is the answer key; do not hand it out.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from drip_lite import schedules as S


# ---------------------------------------------------------------- ex01: w1, w2, mu(k) and U
def mean_weights(k, k_star: int, alpha_bars) -> tuple[np.ndarray, np.ndarray]:
    """w1(k), w2(k) of Eq. (25) (coeff schedule)."""
    ab = np.asarray(alpha_bars, dtype=np.float64)
    k = np.asarray(k)
    ratio = np.sqrt((1.0 - ab[k]) / (1.0 - ab[k_star]))
    w1 = np.where(k <= k_star, ratio, 1.0)
    w2 = np.where(k <= k_star, 1.0 - ratio, 0.0)
    return w1, w2


def prior_aligned_mean(a0, mu_rl, k, k_star: int, alpha_bars) -> np.ndarray:
    """mu(k) = w1(k) mu_RL + w2(k) a0, Eq. (26) (mu final); actions (..., D), k broadcasts with (...)."""
    w1, w2 = mean_weights(k, k_star, alpha_bars)
    return w1[..., None] * np.asarray(mu_rl) + w2[..., None] * np.asarray(a0)


def upper_bound(k_star: int, alpha_bars) -> float:
    """U = 1 / sqrt(1 - abar_k*), the bound of Eq. (24) (upper bound) under Eq. (25)."""
    return float(1.0 / np.sqrt(1.0 - np.asarray(alpha_bars)[k_star]))


# ---------------------------------------------------------------- ex02: eps' and the DDIM step
def eps_target(a0, mu_rl, eps, k, k_star: int, alpha_bars) -> np.ndarray:
    """eps' = eps + sqrt(abar_k / (1 - abar_k)) (mu(k) - a0), the target of Eq. (22) (new loss)."""
    ab = np.asarray(alpha_bars, dtype=np.float64)
    k = np.asarray(k)
    mu_k = prior_aligned_mean(a0, mu_rl, k, k_star, ab)
    factor = np.sqrt(ab[k] / (1.0 - ab[k]))[..., None]
    return np.asarray(eps) + factor * (mu_k - np.asarray(a0))


def ddim_step(a_k, eps_pred, k: int, k_prev: int, alpha_bars) -> np.ndarray:
    """Eq. (12) (ddim 1) then Eq. (13) (ddim 2), from step k to k_prev."""
    ab = np.asarray(alpha_bars, dtype=np.float64)
    a0_hat = (a_k - np.sqrt(1.0 - ab[k]) * eps_pred) / np.sqrt(ab[k])
    return np.sqrt(ab[k_prev]) * a0_hat + np.sqrt(1.0 - ab[k_prev]) * eps_pred


# ---------------------------------------------------------------- ex03: k* and the truncated grid
def select_k_star(sigma_rl: float, alpha_bars, candidates=None) -> int:
    """k* = argmin_k |sigma_RL - sqrt(1 - abar_k)| over ``candidates`` (default 1..K), Eq. (17)."""
    ab = np.asarray(alpha_bars, dtype=np.float64)
    ks = np.arange(1, ab.size) if candidates is None else np.sort(np.asarray(candidates))
    return int(ks[np.argmin(np.abs(sigma_rl - np.sqrt(1.0 - ab[ks])))])


def truncated_grid(K: int, n_steps: int, k_star: int) -> np.ndarray:
    """The DDIM grid K, K - c, ..., 0 (c = K / n_steps) cut to start at k* (Alg. 2)."""
    stride = K // n_steps
    if k_star % stride != 0:
        raise ValueError(f"k* = {k_star} is not on the DDIM grid (multiples of {stride})")
    return np.arange(k_star, -1, -stride)


# ---------------------------------------------------------------- ex04: the truncated DDIM loop
def truncated_ddim(
    eps_model: Callable[[Any, int], Any],
    a_start,
    k_star: int,
    alpha_bars,
    n_steps: int = 25,
    clip: tuple[float, float] | None = None,
):
    """Alg. 2 lines 3-6: DDIM from a^(k*) = a_start over the grid truncated at k*, a0_hat clipped."""
    ab = np.asarray(alpha_bars, dtype=np.float64)
    K = ab.size - 1
    grid = S.ddim_timesteps(K, n_steps, start=k_star)
    a = a_start
    for k, k_prev in zip(grid[:-1], grid[1:], strict=True):
        eps = eps_model(a, int(k))
        a0_hat = (a - math.sqrt(1.0 - ab[k]) * eps) / math.sqrt(ab[k])
        if clip is not None:
            a0_hat = np.clip(a0_hat, clip[0], clip[1])
        a = math.sqrt(ab[k_prev]) * a0_hat + math.sqrt(1.0 - ab[k_prev]) * eps
    return a


# ---------------------------------------------------------------- ex05: the CSC family of Reeds-Shepp
def _wrap(a: float) -> float:
    """Angle in [-pi, pi) [rad] (R&S's "mod 2 pi")."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def lsl(x: float, y: float, phi: float) -> tuple[float, float, float] | None:
    """L+S+L+ (R&S formula 8.1) to the goal (x, y, phi) in the start frame, unit radius."""
    xi, eta = x - math.sin(phi), y - 1.0 + math.cos(phi)  # centre of the last circle, the first is (0, 1)
    u, t = math.hypot(xi, eta), _wrap(math.atan2(eta, xi))  # (u, t) = polar(xi, eta)
    v = _wrap(phi - t)
    if t >= -1e-12 and v >= -1e-12:
        return max(t, 0.0), u, max(v, 0.0)
    return None


def lsr(x: float, y: float, phi: float) -> tuple[float, float, float] | None:
    """L+S+R+ (R&S formula 8.2) to the goal (x, y, phi) in the start frame, unit radius."""
    xi, eta = x + math.sin(phi), y - 1.0 - math.cos(phi)
    rho2 = xi * xi + eta * eta
    if rho2 < 4.0:
        return None
    u = math.sqrt(rho2 - 4.0)
    t = _wrap(math.atan2(eta, xi) + math.atan2(2.0, u))
    v = _wrap(t - phi)
    if t >= -1e-12 and v >= -1e-12:
        return max(t, 0.0), u, max(v, 0.0)
    return None


def csc_length(start, goal, radius: float, lsl_fn=None, lsr_fn=None) -> float:
    """Shortest CSC Reeds-Shepp length [m] from ``start`` to ``goal`` (poses (x, y, theta)): the
    words LSL and LSR under timeflip (reverse gear) and reflect (L <-> R); inf if none exists."""
    lsl_fn, lsr_fn = lsl_fn or lsl, lsr_fn or lsr
    x0, y0, th0 = (float(v) for v in start)
    dx, dy = float(goal[0]) - x0, float(goal[1]) - y0
    c, s = math.cos(th0), math.sin(th0)
    x, y = (c * dx + s * dy) / radius, (-s * dx + c * dy) / radius  # goal in the start frame / R
    phi = _wrap(float(goal[2]) - th0)
    best = math.inf
    for word in (lsl_fn, lsr_fn):
        for flip in (False, True):  # timeflip: (x, y, phi) -> (-x, y, -phi)
            for mirror in (False, True):  # reflect: (x, y, phi) -> (x, -y, -phi)
                xx, yy, pp = (-x if flip else x), (-y if mirror else y), (-phi if flip != mirror else phi)
                arcs = word(xx, yy, pp)
                if arcs is not None:
                    best = min(best, sum(abs(a) for a in arcs))
    return best * radius


# ---------------------------------------------------------------- ex06: Table III metrics
def trajectory_metrics(
    step_lengths: Sequence[float], expansion_segments: Sequence[tuple[str, float]] = ()
) -> tuple[float, int]:
    """(path length [m], gear shifts) of a trajectory: the signed step lengths [m] of its interaction
    steps, then the analytic expansion's Reeds-Shepp segments (kind, signed length [m]), if any."""
    moves = [float(s) for s in step_lengths] + [float(s) for _, s in expansion_segments]
    length = sum(abs(s) for s in moves)
    signs = [1 if s > 0 else -1 for s in moves if s != 0.0]
    shifts = sum(a != b for a, b in zip(signs, signs[1:], strict=False))
    return length, shifts


# ---------------------------------------------------------------- ex07: the training step of Alg. 1
def training_pair(a0, mu_rl, k, eps, k_star: int, alpha_bars):
    """(a^(k), eps') of Alg. 1 lines 7-8 on torch tensors: a0, mu_rl, eps (B, D), k (B,) in 1..K.

    a^(k) = sqrt(abar_k) mu(k) + sqrt(1 - abar_k) eps (Eq. (16) (modified forward), mu(k) of Eq. (26)
    (mu final)) and eps' = eps + sqrt(abar_k / (1 - abar_k)) (mu(k) - a0), the target of Eq. (22) (new loss).
    """
    import torch

    k_np = k.detach().cpu().numpy()
    ab = np.asarray(alpha_bars, dtype=np.float64)[k_np]  # abar_k per sample, (B,)
    w1, w2 = S.mean_weights(k_np, k_star, alpha_bars)  # Eq. (25) (coeff schedule)

    def column(x):  # (B,) numpy -> (B, 1) tensor like a0, to scale whole actions
        return torch.as_tensor(x, dtype=a0.dtype, device=a0.device)[:, None]

    mu_k = column(w1) * mu_rl + column(w2) * a0  # Eq. (26) (mu final)
    a_k = column(np.sqrt(ab)) * mu_k + column(np.sqrt(1.0 - ab)) * eps  # Eq. (16) (modified forward)
    eps_target = eps + column(np.sqrt(ab / (1.0 - ab))) * (mu_k - a0)  # Eq. (22) (new loss)
    return a_k, eps_target


def drip_loss(eps_theta: Callable, a0, mu_rl, k, eps, k_star: int, alpha_bars):
    """L_DP of Eq. (22) (new loss) for one batch (Alg. 1 lines 9-10): the mean over the batch and the
    action dimensions of (eps' - eps_theta(a^(k), k))^2, a 0-d tensor that keeps the graph."""
    a_k, eps_target = training_pair(a0, mu_rl, k, eps, k_star, alpha_bars)
    return ((eps_target - eps_theta(a_k, k)) ** 2).mean()


# ---------------------------------------------------------------- ex10: the squashed-Gaussian moments
def squashed_moments(m, log_s, n_nodes: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """(mu_RL, sigma_RL): the mean and std of tanh(u), u ~ N(m, exp(log_s)^2), entry by entry, by
    ``n_nodes``-point Gauss-Hermite quadrature (probabilists' nodes: E f(z), z ~ N(0, 1), is
    sum_i w_i f(x_i) / sum_i w_i). The Gaussian prior N(mu_RL, sigma_RL^2) of Eq. (15) (RL distribution)."""
    x, w = np.polynomial.hermite_e.hermegauss(n_nodes)
    w = w / w.sum()
    m, s = np.asarray(m, dtype=np.float64), np.exp(np.asarray(log_s, dtype=np.float64))
    t = np.tanh(m[..., None] + s[..., None] * x)  # tanh(u) at the nodes, (..., n_nodes)
    mu = (t * w).sum(-1)
    var = ((t - mu[..., None]) ** 2 * w).sum(-1)
    return mu, np.sqrt(var)


# ---------------------------------------------------------------- ex08: the DQL value term and TD target
def td_target(reward, done, q1_next, q2_next, gamma: float):
    """y = r + gamma (1 - done) min(Q'_1, Q'_2)(o', a'): the TD target of the twin critics (Diffusion-QL),
    a constant for their regression (no graph). Tensors of shape (B,); done is 1.0 where the episode ended."""
    import torch

    with torch.no_grad():
        return reward + gamma * (1.0 - done) * torch.min(q1_next, q2_next)


def value_term(q1, q2, lam: float):
    """The value term of Eq. (27) (dql), -lambda Q-tilde(o, a_hat0), with Q-tilde = min(Q_1, Q_2) and
    Diffusion-QL's scale: divided by the batch's mean |Q-tilde| (detached, at least 1e-8). A 0-d tensor."""
    import torch

    q = torch.min(q1, q2)
    return -lam * q.mean() / q.abs().mean().detach().clamp_min(1e-8)


# ---------------------------------------------------------------- ex09: the paired scene bootstrap
def paired_difference(success_a, success_b, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """(mean, lo, hi) of success(A) - success(B) with its 95 % percentile-bootstrap CI, paired by scene.

    ``success_a``: episode outcomes (1 = parked) of shape (seeds of A, scenes, trials); ``success_b`` the
    same scenes for B. A method's success is the mean over its seeds of the mean over scenes of each
    scene's success fraction. Each replicate draws, in this order with one generator, the scenes (the same
    draw for A and B: paired), A's seeds and B's seeds (independently), all with replacement."""
    a = np.asarray(success_a, dtype=np.float64).mean(-1)  # (seeds, scenes): each scene's success fraction
    b = np.asarray(success_b, dtype=np.float64).mean(-1)
    rng = np.random.default_rng(seed)
    n = a.shape[1]
    out = np.empty(n_boot)
    for i in range(n_boot):
        scenes = rng.integers(0, n, n)  # the units: scenes, one draw for both methods
        seeds_a = rng.integers(0, a.shape[0], a.shape[0])
        seeds_b = rng.integers(0, b.shape[0], b.shape[0])
        out[i] = a[seeds_a][:, scenes].mean() - b[seeds_b][:, scenes].mean()
    lo, hi = np.quantile(out, [0.025, 0.975])
    return float(a.mean() - b.mean()), float(lo), float(hi)
