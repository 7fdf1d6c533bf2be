"""Reeds-Shepp paths: the shortest way for a car that drives forwards and backwards.

Reeds & Shepp (1990), "Optimal paths for a car that goes both forwards and backwards",
Pacific J. Math. 145(2), show that a shortest path between two poses with a minimum turning
radius R is one of 48 *words* built from arcs C ∈ {L, R} of radius R and straight lines S,
with at most two gear changes ("|" marks a cusp). The DRIP paper uses them for the analytic
expansion (Sec. V-A) and for the one-gear-change test of the case-study figure (b-1).

API
---
- ``shortest_length(start, goal, R, max_gear_changes=None)``: batched lengths [m] over (..., 3)
  poses, one compiled loop (numba); ``np.inf`` where no word meets a gear-change limit.
- ``shortest_path(start, goal, R, max_gear_changes=None)``: one ``Path`` (or None under a limit
  that no word meets; the case-study figure of the paper uses ``max_gear_changes=1``).
- ``all_paths(start, goal, R)``: every valid word as a ``Path``, shortest first.
- ``candidates(start, goal, R)``: the batched, array form of all_paths (segments, kinds, valid).
- ``sample(path, start, step)``: poses (N, 3) along a path, at most ``step`` metres apart.
- ``Path(segments, radius)``: ``.length`` [m], ``.gear_changes``, ``.word``, ``.end(start)``.

Choices the paper leaves open
-----------------------------
- A gear-change limit selects among the 48 words with R&S's arc ranges, not among all paths
  with that many cusps. Cusps per word: CSC 0; CC|C, C|CC, CCu|CuC, C|C(π/2)SC, CSC(π/2)|C 1;
  C|C|C, C|CuCu|C, C|C(π/2)SC(π/2)|C 2 (fewer where a reversing arc has length 0). So with
  ``max_gear_changes=0`` only CSC words qualify (a forward-only Dubins CCC path is not an R&S
  word) and some poses have no answer.
- Segments shorter than EPS·R are dropped from a Path; words that then drive the same segments
  are listed once by all_paths. Ties in length go to fewer gear changes, then fewer segments.
- ``sample`` cuts each segment into equal pieces, so joints and cusps are always samples.

Conventions (used everywhere in this module)
--------------------------------------------
- A pose is ``(x, y, θ)`` in metres and radians, θ measured counter-clockwise from +x.
- A path is a sequence of segments ``(kind, s)``: kind ``'L'`` (turn left), ``'R'`` (turn
  right) or ``'S'`` (straight) and a *signed* arc length ``s`` in metres, ``s < 0`` meaning the
  segment is driven in reverse. Over an ``L`` segment the heading changes by ``+s/R``, over an
  ``R`` segment by ``-s/R``.
- Internally the goal is expressed in the frame of the start and divided by R (Sec. 8 of
  R&S): ``(x, y, φ)`` with unit turning radius; segment lengths are then in units of R.

The 48 words and where they come from
-------------------------------------
The formulas 8.1-8.4 and 8.7-8.11 of R&S Sec. 8 (eight functions below; 8.3 and 8.4 share one)
give a base word each; three symmetries of R&S Sec. 7 give the rest:

- *timeflip* ``(x, y, φ) -> (-x, y, -φ)``: drive the word in the opposite gear (all signs flip),
- *reflect* ``(x, y, φ) -> (x, -y, -φ)``: mirror the word (L <-> R),
- *backwards* ``(x, y, φ) -> (x cos φ + y sin φ, x sin φ - y cos φ, φ)``: the segments in the
  reverse order (needed only where the reversed word is a different word).

==========  =================================  ======  =============  =====
family      base word (formula)                 sym.    evaluations    words
==========  =================================  ======  =============  =====
CSC         L+S+L+ (8.1), L+S+R+ (8.2)          t, r    2 x 4 = 8       8
CCC         L+R-L± (8.3, 8.4)                   t, r, b 1 x 8 = 8      12
CCCC        L+R+u L-u R- (8.7),                 t, r    2 x 4 = 8       8
            L+R-u L-u R+ (8.8)
CCSC        L+R-(π/2) S- L- (8.9),              t, r, b 2 x 8 = 16     16
            L+R-(π/2) S- R- (8.10)
CCSCC       L+R-(π/2) S- L-(π/2) R+ (8.11)      t, r    1 x 4 = 4       4
==========  =================================  ======  =============  =====

The CCC formula returns the sign of its last arc freely, so its 8 evaluations cover the 12
words C|C|C, C|CC and CC|C (4 each). In all, 44 evaluations cover the 48 words.

Known typos of the 1990 paper: the printed formulas 8.3/8.4 (CCC) and 8.11 (CCSCC) are known
to be wrong as printed (OMPL's ReedsSheppStateSpace.cpp flags both "TYPO IN PAPER"), so they are
not transcribed here: each formula below is re-derived from the circle geometry given in its
docstring, and every one of the 44 evaluations is checked in ``tests/test_reeds_shepp.py`` by
driving its segments from the start and landing on the goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["Path", "all_paths", "candidates", "sample", "shortest_length", "shortest_path"]

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi

EPS = 1e-12
"""Tolerance in units of R: a signed length within EPS of the admissible sign is accepted, and
a segment shorter than EPS·R is dropped from a Path (it moves the car by under a picometre)."""

KINDS = ("L", "R", "S")
_L, _R, _S = 0, 1, 2
_SWAP_LR = (_R, _L, _S)


# ---------------------------------------------------------------------------------------------
# angle helpers (work on numpy arrays)


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to [-π, π) [rad] (R&S's "mod 2π" of an arc)."""
    a = a - TWO_PI * np.floor((a + PI) / TWO_PI)
    # a - 2πk rounds, and may land one ulp outside the interval
    return np.where(a >= PI, a - TWO_PI, np.where(a < -PI, a + TWO_PI, a))


def _wrap_nonneg(a: np.ndarray) -> np.ndarray:
    """Wrapped angle for an arc that must be >= 0: -π and π are the same direction, and an arc
    of exactly π must not be lost to rounding on the wrong side of the cut."""
    a = _wrap(a)
    return np.where(a < -PI + EPS, a + TWO_PI, a)


def _wrap_nonpos(a: np.ndarray) -> np.ndarray:
    """Wrapped angle for an arc that must be <= 0 (see `_wrap_nonneg`)."""
    a = _wrap(a)
    return np.where(a > PI - EPS, a - TWO_PI, a)


def _polar(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ρ, θ) of the point (x, y): ρ = |(x, y)|, θ = atan2(y, x)."""
    return np.hypot(x, y), np.arctan2(y, x)


# ---------------------------------------------------------------------------------------------
# base formulas of R&S Sec. 8 (unit radius, goal (x, y, φ) in the start frame).
# Each returns (segments (..., k) in units of R, valid (...,) bool). A formula's segments reach
# the goal whenever its existence condition holds (the ρ test); the sign tests pick the word.


def _lsl(x, y, phi):
    """L+S+L+, formula 8.1. Both arcs are circles of radius 1 whose centres, (0, 1) and
    (x - sin φ, y + cos φ), are joined by the straight segment: (u, t) = polar(xi, eta)."""
    xi, eta = x - np.sin(phi), y - 1.0 + np.cos(phi)
    u, t = _polar(xi, eta)
    t = _wrap_nonneg(t)
    v = _wrap_nonneg(phi - t)
    valid = (t >= -EPS) & (v >= -EPS)
    return np.stack([t, u, v], axis=-1), valid


def _lsr(x, y, phi):
    """L+S+R+, formula 8.2. Centres (0, 1) and (x + sin φ, y - cos φ) at distance ρ are joined
    by an inner tangent: u² = ρ² - 4, and the tangent leaves at t = θ + atan2(2, u)."""
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho2 = xi * xi + eta * eta
    exists = rho2 >= 4.0
    u = np.sqrt(np.maximum(rho2 - 4.0, 0.0))
    t = _wrap_nonneg(np.arctan2(eta, xi) + np.arctan2(2.0, u))
    v = _wrap_nonneg(t - phi)
    valid = exists & (t >= -EPS) & (v >= -EPS)
    return np.stack([t, u, v], axis=-1), valid


def _lrl(x, y, phi):
    """L+R-L±, formulas 8.3/8.4 (C|C|C and C|CC; CC|C comes from `backwards`).

    The first and last L circles have centres (0, 1) and (x - sin φ, y + cos φ) at distance ρ,
    and the R circle touches both, so ρ = 4 sin(|u|/2): u = -2 asin(ρ/4) <= 0. The direction
    between the outer centres is θ = t - u/2 + π, so t = θ + u/2 + π; the heading closes with
    v = φ - t + u.
    """
    xi, eta = x - np.sin(phi), y - 1.0 + np.cos(phi)
    rho, theta = _polar(xi, eta)
    exists = rho <= 4.0
    u = -2.0 * np.arcsin(np.minimum(0.25 * rho, 1.0))
    t = _wrap_nonneg(theta + 0.5 * u + PI)
    v = _wrap(phi - t + u)
    valid = exists & (t >= -EPS)
    return np.stack([t, u, v], axis=-1), valid


def _tau_omega(u, v, xi, eta, phi):
    """Arcs (τ, ω) before and after the two middle arcs (u, v) of a CCCC word (R&S Sec. 8.7-8.8).

    The middle arcs move the car by a known chord; τ is the heading at which that chord fits
    between the first and last circles, ω closes the heading. Of the two solutions of the
    tangency equation, the sign of t2 = 2(cos δ - cos v - cos u) + 3 picks the one that lands.
    """
    delta = _wrap(u - v)
    a = np.sin(u) - np.sin(delta)
    b = np.cos(u) - np.cos(delta) - 1.0
    t1 = np.arctan2(eta * a - xi * b, xi * a + eta * b)
    t2 = 2.0 * (np.cos(delta) - np.cos(v) - np.cos(u)) + 3.0
    tau = np.where(t2 < 0.0, _wrap(t1 + PI), _wrap(t1))
    omega = _wrap(tau - u + v - phi)
    return tau, omega


def _lrlr_cu(x, y, phi):
    """L+R+u L-u R-, formula 8.7 (CCu|CuC): middle arcs of equal length u, ρ = (2 + |c|)/4 = cos u."""
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho = 0.25 * (2.0 + np.hypot(xi, eta))
    exists = rho <= 1.0
    u = np.arccos(np.minimum(rho, 1.0))
    t, v = _tau_omega(u, -u, xi, eta, phi)
    t, v = _wrap_nonneg(t), _wrap_nonpos(v)
    valid = exists & (t >= -EPS) & (v <= EPS)
    return np.stack([t, u, -u, v], axis=-1), valid


def _lrlr_cuu(x, y, phi):
    """L+R-u L-u R+, formula 8.8 (C|CuCu|C): ρ = (20 - |c|²)/16 = cos u with -π/2 <= u <= 0."""
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho = (20.0 - xi * xi - eta * eta) / 16.0
    exists = (rho >= 0.0) & (rho <= 1.0)
    u = -np.arccos(np.clip(rho, 0.0, 1.0))
    t, v = _tau_omega(u, u, xi, eta, phi)
    t, v = _wrap_nonneg(t), _wrap_nonneg(v)
    valid = exists & (u >= -HALF_PI - EPS) & (t >= -EPS) & (v >= -EPS)
    return np.stack([t, u, u, v], axis=-1), valid


def _lrsl(x, y, phi):
    """L+R-(π/2) S- L-, formula 8.9 (C|C(π/2)SC). Centres (0, 1) and (x - sin φ, y + cos φ):
    after the quarter turn the straight line is offset by 2 from the first centre, so
    |S| = sqrt(ρ² - 4) - 2 and t = θ + atan2(sqrt(ρ² - 4), -2)."""
    xi, eta = x - np.sin(phi), y - 1.0 + np.cos(phi)
    rho, theta = _polar(xi, eta)
    exists = rho >= 2.0
    r = np.sqrt(np.maximum(rho * rho - 4.0, 0.0))
    u = 2.0 - r
    t = _wrap_nonneg(theta + np.arctan2(r, -2.0))
    v = _wrap_nonpos(phi - HALF_PI - t)
    valid = exists & (t >= -EPS) & (u <= EPS) & (v <= EPS)
    return np.stack([t, np.full_like(t, -HALF_PI), u, v], axis=-1), valid


def _lrsr(x, y, phi):
    """L+R-(π/2) S- R-, formula 8.10. Centres (0, 1) and (x + sin φ, y - cos φ): the quarter turn
    puts the line through the last centre, so |S| = ρ - 2 and t = θ + π/2."""
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho, theta = _polar(xi, eta)
    exists = rho >= 2.0
    t = _wrap_nonneg(theta + HALF_PI)
    u = 2.0 - rho
    v = _wrap_nonpos(t + HALF_PI - phi)  # heading t + π/2 - v = φ
    valid = exists & (t >= -EPS) & (u <= EPS) & (v <= EPS)
    return np.stack([t, np.full_like(t, -HALF_PI), u, v], axis=-1), valid


def _lrslr(x, y, phi):
    """L+R-(π/2) S- L-(π/2) R+, formula 8.11 (C|C(π/2)SC(π/2)|C). Centres (0, 1) and
    (x + sin φ, y - cos φ) at distance ρ: the two quarter turns offset the line by 2 on either
    side, so (4 - u)² + 4 = ρ² gives u = 4 - sqrt(ρ² - 4) (the S arc, <= 0), and the first arc
    is t = atan2((4 - u) xi - 2 eta, -2 xi + (u - 4) eta)."""
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho2 = xi * xi + eta * eta
    exists = rho2 >= 4.0
    u = 4.0 - np.sqrt(np.maximum(rho2 - 4.0, 0.0))
    t = _wrap_nonneg(np.arctan2((4.0 - u) * xi - 2.0 * eta, -2.0 * xi + (u - 4.0) * eta))
    v = _wrap_nonneg(t - phi)
    valid = exists & (u <= EPS) & (t >= -EPS) & (v >= -EPS)
    q = np.full_like(t, -HALF_PI)
    return np.stack([t, q, u, q, v], axis=-1), valid


# (formula, base kinds, whether the backwards symmetry gives new words)
_BASE = (
    (_lsl, (_L, _S, _L), False),
    (_lsr, (_L, _S, _R), False),
    (_lrl, (_L, _R, _L), True),
    (_lrlr_cu, (_L, _R, _L, _R), False),
    (_lrlr_cuu, (_L, _R, _L, _R), False),
    (_lrsl, (_L, _R, _S, _L), True),
    (_lrsr, (_L, _R, _S, _R), True),
    (_lrslr, (_L, _R, _S, _L, _R), False),
)


@dataclass(frozen=True)
class _Evaluation:
    """One of the 44 evaluations: a base formula under a choice of symmetries."""

    formula: object
    kinds: tuple[int, ...]  # kinds of the resulting word, in driving order
    timeflip: bool
    reflect: bool
    backwards: bool


def _evaluations() -> tuple[_Evaluation, ...]:
    out = []
    for formula, base_kinds, has_backwards in _BASE:
        for backwards in (False, True) if has_backwards else (False,):
            for timeflip in (False, True):
                for reflect in (False, True):
                    kinds = tuple(_SWAP_LR[k] for k in base_kinds) if reflect else base_kinds
                    kinds = kinds[::-1] if backwards else kinds
                    out.append(_Evaluation(formula, kinds, timeflip, reflect, backwards))
    return tuple(out)


EVALUATIONS = _evaluations()
assert len(EVALUATIONS) == 44
MAX_SEGMENTS = 5


def _candidates_numpy(x: np.ndarray, y: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All 44 evaluations on normalised goals (x, y, φ) of shape (N,).

    Returns segments (N, 44, 5) in units of R, padded with 0, in driving order, and valid (N, 44).
    Straight numpy: every formula on every pose; kept as the readable version of the kernel.
    """
    n = x.shape[0]
    segs = np.zeros((n, len(EVALUATIONS), MAX_SEGMENTS))
    valid = np.zeros((n, len(EVALUATIONS)), dtype=bool)
    sphi, cphi = np.sin(phi), np.cos(phi)
    xb, yb = x * cphi + y * sphi, x * sphi - y * cphi  # backwards symmetry [R]
    for j, ev in enumerate(EVALUATIONS):
        xx, yy, pp = (xb, yb, phi) if ev.backwards else (x, y, phi)
        if ev.timeflip:
            xx, pp = -xx, -pp
        if ev.reflect:
            yy, pp = -yy, -pp
        s, ok = ev.formula(xx, yy, pp)
        if ev.timeflip:
            s = -s
        if ev.backwards:
            s = s[:, ::-1]
        segs[:, j, : s.shape[1]] = s
        valid[:, j] = ok
    return segs, valid


# ---------------------------------------------------------------------------------------------
# the compiled kernel (numba): the same formulas, organised so that the expensive parts are
# computed once and only where a word can still beat the best one found so far.
#
# Why numba: the numpy version above runs every formula on every pose (44 evaluations, ~20 array
# passes each, most of them atan2/asin/acos); it reaches ~0.1M poses/s, far from the 1M/s the
# environment needs, and a single query costs ~1 ms of numpy call overhead (numbers from
# benchmarks/reeds_shepp.py, which prints both versions). A scalar loop can skip work per pose,
# which array code cannot:
#
# 1. Shared polar coordinates. Every formula sees the goal through one of two circle-centre
#    differences, "minus" (x - sin φ, y - 1 + cos φ) and "plus" (x + sin φ, y - 1 - cos φ). Under
#    timeflip the vector (xi, eta) becomes (-xi, eta): same ρ, polar angle π - θ. Under reflect it
#    becomes the other class's vector with φ -> -φ. Under backwards it is a rotated mirror image:
#    in complex numbers w_b = e^{iφ} conj(w) for "minus" and p_b = e^{±iφ} p' for "plus" (p' the
#    reflected vector), so ρ is unchanged and θ_b = φ - θ, θ ± φ. Four (ρ, θ) pairs per pose
#    serve all 44 evaluations (4 atan2 instead of ~60).
# 2. Offsets shared by variants. After ρ, each formula adds an angle that depends on ρ only
#    (atan2(2, u) in 8.2, asin in 8.3, atan2(r, -2) in 8.9, ...): computed once per ρ.
# 3. Lower bounds. Every word has a length >= its fixed part plus the smallest heading change
#    its sign pattern allows (e.g. L+S+L+: u + (φ mod 2π), C|C|C: |u| + |wrap(φ + u)|); a
#    variant whose bound is not below the best length so far is skipped before any atan2.
#
# `rec` switches the kernel to recording mode (all_paths): no pruning, every valid evaluation
# written as (valid, base segments...) into its slot. An empty `rec` means "lengths only".
# The per-word functions are inlined by numba: called, each would pay for passing `rec`
# (reference counting of an array argument), which made the kernel ~1.5x slower.


@njit(cache=True)
def _k_wrap(a):
    """Angle to [-π, π) [rad] for angles within a few turns (cheaper than floor for a kernel)."""
    while a >= PI:
        a -= TWO_PI
    while a < -PI:
        a += TWO_PI
    return a


@njit(cache=True)
def _k_nonneg(a):
    a = _k_wrap(a)
    return a + TWO_PI if a < -PI + EPS else a


@njit(cache=True)
def _k_nonpos(a):
    a = _k_wrap(a)
    return a - TWO_PI if a > PI - EPS else a


@njit(cache=True)
def _k_gears(a, b, c, d, e):
    """Gear changes of a base word (signs are invariant under the symmetries, so the base counts)."""
    n, last = 0, 0
    for s in (a, b, c, d, e):
        g = 1 if s > EPS else (-1 if s < -EPS else 0)
        if g != 0:
            if last != 0 and g != last:
                n += 1
            last = g
    return n


@njit(cache=True, inline="always")
def _k_offer(total, best, mg, rec, slot, a, b, c, d, e):
    """Record a valid evaluation, or keep it as the best if shorter and within the gear limit."""
    if rec.shape[0] > 0:
        rec[slot, 0] = 1.0
        rec[slot, 1], rec[slot, 2], rec[slot, 3], rec[slot, 4], rec[slot, 5] = a, b, c, d, e
        rec[slot, 6], rec[slot, 7] = _k_gears(a, b, c, d, e), total
        return best
    if total < best and (mg >= 2 or _k_gears(a, b, c, d, e) <= mg):
        return total
    return best


# Each _k_<word> takes one centre difference (ρ, θ) and its variants: polar angles th[k] and
# headings ph[k] (k = 0 plain, 1 timeflip, 2 backwards, 3 backwards + timeflip; CSC, CCCC and
# CCSCC use k < 2), and returns the best length. `slot` is the row of variant 0 in `rec`.


@njit(cache=True, inline="always")
def _k_lsl(rho, th, ph, best, mg, rec, slot):
    """L+S+L+ (8.1): u = ρ, t = θ, v = φ - t; length u + (φ mod 2π)."""
    record = rec.shape[0] > 0
    for k in range(2):
        phi = ph[k]
        # t + v = φ mod 2π in [0, 2π), except that t, v may be -EPS: a φ just below 0 may
        # still give t + v ~ 0, so it gets no credit
        if not record and rho + (max(phi, 0.0) if phi > -1e-9 else phi + TWO_PI) >= best:
            continue
        t = _k_nonneg(th[k])
        v = _k_nonneg(phi - t)
        if t >= -EPS and v >= -EPS:
            best = _k_offer(t + rho + v, best, mg, rec, slot + k, t, rho, v, 0.0, 0.0)
    return best


@njit(cache=True, inline="always")
def _k_lsr(rho, th, ph, best, mg, rec, slot):
    """L+S+R+ (8.2): u = sqrt(ρ² - 4), t = θ + atan2(2, u), v = t - φ."""
    if rho < 2.0:
        return best
    record = rec.shape[0] > 0
    u = math.sqrt(rho * rho - 4.0)
    alpha = math.inf
    for k in range(2):
        phi = ph[k]
        if not record and u + abs(phi) >= best:
            continue
        if alpha == math.inf:
            alpha = math.atan2(2.0, u)
        t = _k_nonneg(th[k] + alpha)
        v = _k_nonneg(t - phi)
        if t >= -EPS and v >= -EPS:
            best = _k_offer(t + u + v, best, mg, rec, slot + k, t, u, v, 0.0, 0.0)
    return best


@njit(cache=True, inline="always")
def _k_lrl(rho, th, ph, best, mg, rec, slot):
    """L+R-L± (8.3/8.4): u = -2 asin(ρ/4), t = θ + u/2 + π, v = φ - t + u."""
    record = rec.shape[0] > 0
    if rho > 4.0 or (not record and 0.5 * rho >= best):  # |u| >= ρ/2
        return best
    u = -2.0 * math.asin(0.25 * rho)
    for k in range(4):
        phi = ph[k]
        if not record and -u + abs(_k_wrap(phi + u)) >= best:
            continue
        t = _k_nonneg(th[k] + 0.5 * u + PI)
        if t >= -EPS:
            v = _k_wrap(phi - t + u)
            best = _k_offer(t - u + abs(v), best, mg, rec, slot + k, t, u, v, 0.0, 0.0)
    return best


@njit(cache=True, inline="always")
def _k_lrlr_cu(rho, th, ph, best, mg, rec, slot):
    """L+R+u L-u R- (8.7): cos u = (2 + ρ)/4; τ, ω of `_tau_omega` with v = -u (δ = 2u)."""
    cu = 0.25 * (2.0 + rho)
    if cu > 1.0:
        return best
    record = rec.shape[0] > 0
    u = math.acos(cu)
    su = math.sqrt(max(1.0 - cu * cu, 0.0))  # sin u >= 0
    sd, cd = 2.0 * su * cu, 2.0 * cu * cu - 1.0  # sin δ, cos δ
    a, b = su - sd, cu - cd - 1.0
    flip = 2.0 * (cd - 2.0 * cu) + 3.0 < 0.0  # t2 < 0: the other root
    alpha = math.inf
    for k in range(2):
        phi = ph[k]
        if not record and 2.0 * u + abs(_k_wrap(phi + 2.0 * u)) >= best:
            continue
        if alpha == math.inf:
            alpha = math.atan2(-b, a)  # t1 = θ + atan2(-b, a)
        t = _k_nonneg(th[k] + alpha + (PI if flip else 0.0))
        v = _k_nonpos(t - 2.0 * u - phi)
        if t >= -EPS and v <= EPS:
            best = _k_offer(t + 2.0 * u - v, best, mg, rec, slot + k, t, u, -u, v, 0.0)
    return best


@njit(cache=True, inline="always")
def _k_lrlr_cuu(rho, th, ph, best, mg, rec, slot):
    """L+R-u L-u R+ (8.8): cos u = (20 - ρ²)/16, -π/2 <= u <= 0; `_tau_omega` with v = u (δ = 0)."""
    cu = (20.0 - rho * rho) / 16.0
    if cu < 0.0 or cu > 1.0:
        return best
    record = rec.shape[0] > 0
    u = -math.acos(cu)
    su = -math.sqrt(max(1.0 - cu * cu, 0.0))  # sin u <= 0
    a, b = su, cu - 2.0
    flip = 2.0 * (1.0 - 2.0 * cu) + 3.0 < 0.0
    alpha = math.inf
    for k in range(2):
        phi = ph[k]
        if not record and -2.0 * u + abs(phi) >= best:
            continue
        if alpha == math.inf:
            alpha = math.atan2(-b, a)
        t = _k_nonneg(th[k] + alpha + (PI if flip else 0.0))
        v = _k_nonneg(t - phi)
        if t >= -EPS and v >= -EPS:
            best = _k_offer(t - 2.0 * u + v, best, mg, rec, slot + k, t, u, u, v, 0.0)
    return best


@njit(cache=True, inline="always")
def _k_lrsl(rho, th, ph, best, mg, rec, slot):
    """L+R-(π/2) S- L- (8.9): u = 2 - sqrt(ρ² - 4), t = θ + atan2(sqrt(ρ² - 4), -2)."""
    if rho < 2.0:
        return best
    record = rec.shape[0] > 0
    r = math.sqrt(rho * rho - 4.0)
    u = 2.0 - r
    if u > EPS:
        return best
    alpha = math.inf
    for k in range(4):
        phi = ph[k]
        if not record and HALF_PI - u + abs(_k_wrap(phi - HALF_PI)) >= best:
            continue
        if alpha == math.inf:
            alpha = math.atan2(r, -2.0)
        t = _k_nonneg(th[k] + alpha)
        v = _k_nonpos(phi - HALF_PI - t)
        if t >= -EPS and v <= EPS:
            best = _k_offer(t + HALF_PI - u - v, best, mg, rec, slot + k, t, -HALF_PI, u, v, 0.0)
    return best


@njit(cache=True, inline="always")
def _k_lrsr(rho, th, ph, best, mg, rec, slot):
    """L+R-(π/2) S- R- (8.10): u = 2 - ρ, t = θ + π/2, v = t + π/2 - φ."""
    u = 2.0 - rho
    if u > EPS:
        return best
    record = rec.shape[0] > 0
    for k in range(4):
        phi = ph[k]
        if not record and HALF_PI - u + abs(_k_wrap(phi - HALF_PI)) >= best:
            continue
        t = _k_nonneg(th[k] + HALF_PI)
        v = _k_nonpos(t + HALF_PI - phi)
        if t >= -EPS and v <= EPS:
            best = _k_offer(t + HALF_PI - u - v, best, mg, rec, slot + k, t, -HALF_PI, u, v, 0.0)
    return best


@njit(cache=True, inline="always")
def _k_lrslr(rho, th, ph, best, mg, rec, slot):
    """L+R-(π/2) S- L-(π/2) R+ (8.11): u = 4 - sqrt(ρ² - 4), t = θ + atan2(4 - u, -2), v = t - φ."""
    if rho < 2.0:
        return best
    record = rec.shape[0] > 0
    u = 4.0 - math.sqrt(rho * rho - 4.0)
    if u > EPS:
        return best
    alpha = math.inf
    for k in range(2):
        phi = ph[k]
        if not record and PI - u + abs(phi) >= best:
            continue
        if alpha == math.inf:
            alpha = math.atan2(4.0 - u, -2.0)  # (4 - u) xi - 2 eta, ... = (xi + i eta)(-2 + i(4 - u))
        t = _k_nonneg(th[k] + alpha)
        v = _k_nonneg(t - phi)
        if t >= -EPS and v >= -EPS:
            best = _k_offer(t + PI - u + v, best, mg, rec, slot + k, t, -HALF_PI, u, -HALF_PI, v)
    return best


@njit(cache=True)
def _k_polar(a, b):
    """(ρ, θ) of (a, b); sqrt rather than hypot, whose overflow care costs and is not needed."""
    return math.sqrt(a * a + b * b), math.atan2(b, a)


@njit(cache=True)
def _k_pose(x, y, phi, mg, rec):
    """Best length (units of R) of all 44 evaluations for one normalised goal (x, y, φ)."""
    s, c = math.sin(phi), math.cos(phi)
    a, b, cc, d = x - s, y + c, x + s, y - c
    # "minus" centre difference, plain (m0) and reflected (m1); "plus" likewise (p0, p1)
    m0r, m0a = _k_polar(a, b - 1.0)
    m1r, m1a = _k_polar(cc, -d - 1.0)
    p0r, p0a = _k_polar(cc, d - 1.0)
    p1r, p1a = _k_polar(a, -b - 1.0)
    # variants (plain, timeflip, backwards, backwards + timeflip): polar angle and heading
    m0t, m0p = (m0a, PI - m0a, phi - m0a, PI - phi + m0a), (phi, -phi, phi, -phi)
    m1t, m1p = (m1a, PI - m1a, -phi - m1a, PI + phi + m1a), (-phi, phi, -phi, phi)
    p0t, p0p = (p0a, PI - p0a, p0a - phi, PI - p0a + phi), (phi, -phi, -phi, phi)
    p1t, p1p = (p1a, PI - p1a, p1a + phi, PI - p1a - phi), (-phi, phi, phi, -phi)
    best = math.inf
    # cheap and often optimal words first, so that the bounds prune the rest
    best = _k_lsl(m0r, m0t, m0p, best, mg, rec, 0)
    best = _k_lsl(m1r, m1t, m1p, best, mg, rec, 2)
    best = _k_lsr(p0r, p0t, p0p, best, mg, rec, 4)
    best = _k_lsr(p1r, p1t, p1p, best, mg, rec, 6)
    best = _k_lrl(m0r, m0t, m0p, best, mg, rec, 8)
    best = _k_lrl(m1r, m1t, m1p, best, mg, rec, 12)
    best = _k_lrsl(m0r, m0t, m0p, best, mg, rec, 16)
    best = _k_lrsl(m1r, m1t, m1p, best, mg, rec, 20)
    best = _k_lrsr(p0r, p0t, p0p, best, mg, rec, 24)
    best = _k_lrsr(p1r, p1t, p1p, best, mg, rec, 28)
    best = _k_lrlr_cu(p0r, p0t, p0p, best, mg, rec, 32)
    best = _k_lrlr_cu(p1r, p1t, p1p, best, mg, rec, 34)
    best = _k_lrlr_cuu(p0r, p0t, p0p, best, mg, rec, 36)
    best = _k_lrlr_cuu(p1r, p1t, p1p, best, mg, rec, 38)
    best = _k_lrslr(p0r, p0t, p0p, best, mg, rec, 40)
    best = _k_lrslr(p1r, p1t, p1p, best, mg, rec, 42)
    return best


@njit(cache=True)
def _k_normalise(sx, sy, sth, gx, gy, gth, inv_radius):
    """(x, y, φ) of the goal in the start frame, in units of R (see `_normalise`)."""
    dx, dy = gx - sx, gy - sy  # [m]
    c0, s0 = math.cos(sth), math.sin(sth)
    x = (c0 * dx + s0 * dy) * inv_radius
    y = (-s0 * dx + c0 * dy) * inv_radius
    phi = gth - sth
    if phi >= 4.0 * PI or phi < -4.0 * PI:  # unusual input headings: reduce them once
        phi -= TWO_PI * math.floor((phi + PI) / TWO_PI)
    return x, y, _k_wrap(phi)


@njit(cache=True)
def _k_shortest_lengths(start, goal, radius, mg, out):
    """out[i] = shortest length [m] from start[i] to goal[i] (arrays (N, 3), C-contiguous)."""
    no_record = np.empty((0, 8))
    inv_radius = 1.0 / radius
    for i in range(start.shape[0]):
        x, y, phi = _k_normalise(
            start[i, 0], start[i, 1], start[i, 2], goal[i, 0], goal[i, 1], goal[i, 2], inv_radius
        )
        out[i] = _k_pose(x, y, phi, mg, no_record) * radius
    return out


@njit(cache=True)
def _k_record(start, goal, radius, order, sign, segs, valid, gears, length):
    """Every evaluation from start[i] to goal[i] (arrays (N, 3)), unpruned, in final form:
    segs[i, j] (5,) signed lengths [m] in driving order (those under EPS·R set to 0), valid[i, j],
    gears[i, j] and length[i, j] [m]. order/sign (44, 5) map base segments to driving order."""
    rec = np.empty((44, 8))
    inv_radius = 1.0 / radius
    for i in range(start.shape[0]):
        rec[:] = 0.0
        x, y, phi = _k_normalise(
            start[i, 0], start[i, 1], start[i, 2], goal[i, 0], goal[i, 1], goal[i, 2], inv_radius
        )
        _k_pose(x, y, phi, 2, rec)
        for j in range(44):
            valid[i, j] = rec[j, 0] > 0.0
            gears[i, j] = int(rec[j, 6])
            length[i, j] = rec[j, 7] * radius
            for m in range(5):
                q = rec[j, 1 + order[j, m]] * sign[j, m]
                segs[i, j, m] = q * radius if abs(q) > EPS else 0.0


def _kernel_slots() -> tuple[_Evaluation, ...]:
    """The evaluation behind each of the 44 rows of `_k_record`, in the order `_k_pose` fills them."""
    by_name = {f.__name__: (f, kinds, bw) for f, kinds, bw in _BASE}
    groups = [  # (formula, vector reflected?, number of variants); vectors as in _k_pose
        ("_lsl", False, 2), ("_lsl", True, 2), ("_lsr", False, 2), ("_lsr", True, 2),
        ("_lrl", False, 4), ("_lrl", True, 4), ("_lrsl", False, 4), ("_lrsl", True, 4),
        ("_lrsr", False, 4), ("_lrsr", True, 4), ("_lrlr_cu", False, 2), ("_lrlr_cu", True, 2),
        ("_lrlr_cuu", False, 2), ("_lrlr_cuu", True, 2), ("_lrslr", False, 2), ("_lrslr", True, 2),
    ]  # fmt: skip
    out = []
    for name, reflected, n in groups:
        formula, base_kinds, _ = by_name[name]
        plus = name in ("_lsr", "_lrsr", "_lrlr_cu", "_lrlr_cuu", "_lrslr")
        for k in range(n):
            backwards, timeflip = k >= 2, k % 2 == 1
            # the backwards "plus" vectors swap roles: p_b = e^{±iφ} p', see the notes above
            reflect = reflected != (backwards and plus)
            kinds = tuple(_SWAP_LR[q] for q in base_kinds) if reflect else base_kinds
            kinds = kinds[::-1] if backwards else kinds
            out.append(_Evaluation(formula, kinds, timeflip, reflect, backwards))
    return tuple(out)


KERNEL_SLOTS = _kernel_slots()
assert len(KERNEL_SLOTS) == 44


def _slot_transforms() -> tuple[np.ndarray, np.ndarray]:
    """Per kernel slot: index of each driven segment among the base segments, and its sign."""
    order = np.zeros((44, MAX_SEGMENTS), dtype=np.int64)
    sign = np.zeros((44, MAX_SEGMENTS))
    for j, ev in enumerate(KERNEL_SLOTS):
        n = len(ev.kinds)
        order[j, :n] = np.arange(n)[::-1] if ev.backwards else np.arange(n)
        sign[j, :n] = -1.0 if ev.timeflip else 1.0
    return order, sign


_SLOT_ORDER, _SLOT_SIGN = _slot_transforms()
_SLOT_KINDS = tuple(ev.kinds for ev in KERNEL_SLOTS)


def _records(start: np.ndarray, goal: np.ndarray, radius: float):
    """Segments (N, 44, 5) [m] in driving order, valid (N, 44), gear changes (N, 44) and lengths
    (N, 44) [m] of every evaluation, for checked (N, 3) pose arrays (see `_k_record`)."""
    n = start.shape[0]
    segs, valid = np.empty((n, 44, MAX_SEGMENTS)), np.empty((n, 44), dtype=np.bool_)
    gears, length = np.empty((n, 44), dtype=np.int64), np.empty((n, 44))
    _k_record(start, goal, radius, _SLOT_ORDER, _SLOT_SIGN, segs, valid, gears, length)
    return segs, valid, gears, length


def _record(start: np.ndarray, goal: np.ndarray, radius: float):
    """`_records` of one pose pair (3,), without the batch axis."""
    segs, valid, gears, length = _records(start.reshape(1, 3), goal.reshape(1, 3), radius)
    return segs[0], valid[0], gears[0], length[0]


# ---------------------------------------------------------------------------------------------
# input checking and normalisation


def _check_radius(radius: float) -> float:
    r = float(radius)
    if not math.isfinite(r) or r <= 0.0:
        raise ValueError(f"radius is {radius!r}; expected a finite positive turning radius in metres")
    return r


def _as_poses(name: str, poses) -> np.ndarray:
    a = np.asarray(poses, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name} has shape {a.shape}; expected (..., 3) poses (x [m], y [m], theta [rad])")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(
            f"{name} has a non-finite value {a[tuple(bad)]!r} at index {tuple(int(i) for i in bad)}"
        )
    return a


def _normalise(start: np.ndarray, goal: np.ndarray, radius: float):
    """Goal in the frame of the start, divided by R: (x, y, φ) with φ in [-π, π) (R&S Sec. 8)."""
    dx, dy = goal[..., 0] - start[..., 0], goal[..., 1] - start[..., 1]  # [m]
    c, s = np.cos(start[..., 2]), np.sin(start[..., 2])
    x = (c * dx + s * dy) / radius
    y = (-s * dx + c * dy) / radius
    phi = _wrap(goal[..., 2] - start[..., 2])  # [rad]
    return x, y, phi


def _gear_changes(segs: np.ndarray) -> np.ndarray:
    """Number of sign changes between consecutive segments longer than EPS, along the last axis."""
    changes = np.zeros(segs.shape[:-1], dtype=np.int64)
    last = np.zeros(segs.shape[:-1])  # sign of the last non-negligible segment, 0 = none yet
    for k in range(segs.shape[-1]):
        s = segs[..., k]
        sign = np.where(s > EPS, 1.0, np.where(s < -EPS, -1.0, 0.0))
        changes += (sign != 0.0) & (last != 0.0) & (sign != last)
        last = np.where(sign != 0.0, sign, last)
    return changes


# ---------------------------------------------------------------------------------------------
# public API


def _check_max_gear_changes(n: int | None) -> int:
    if n is None:
        return 2  # every Reeds-Shepp word has at most two cusps
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"max_gear_changes is {n!r}; expected None or a non-negative integer")
    return int(n)


def _broadcast_poses(start, goal) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """Checked poses as writable C-contiguous (N, 3) arrays (one compiled signature for every
    caller), and the broadcast batch shape."""
    start, goal = _as_poses("start", start), _as_poses("goal", goal)
    if start.shape != goal.shape:  # np.broadcast_* cost ~10 us each: only when needed
        start, goal = np.broadcast_arrays(start, goal)
    shape = start.shape[:-1]
    flat = []
    for a in (start, goal):
        a = a.reshape(-1, 3)
        if not (a.flags.c_contiguous and a.flags.writeable):
            a = np.array(a, order="C")
        flat.append(a)
    return flat[0], flat[1], shape


def shortest_length(start, goal, radius: float, max_gear_changes: int | None = None) -> np.ndarray:
    """Length [m] of the shortest Reeds-Shepp path from each start pose to each goal pose.

    start, goal: arrays (..., 3) of poses (x [m], y [m], θ [rad]), broadcast against each other.
    radius: the minimum turning radius R [m], one value for all poses.
    max_gear_changes: if given, the shortest among the words with at most this many gear
        changes (np.inf where none of the 48 words qualifies). The case-study figure of the
        paper asks for max_gear_changes=1.
    Returns an array of shape broadcast(start, goal)[:-1] (a 0-d array for single poses).
    One compiled loop over the poses (see the kernel notes above); no Python loop.
    """
    radius = _check_radius(radius)
    mg = _check_max_gear_changes(max_gear_changes)
    start, goal, shape = _broadcast_poses(start, goal)
    out = np.empty(start.shape[0])
    _k_shortest_lengths(start, goal, radius, mg, out)
    return out.reshape(shape)


def _shortest_length_numpy(start, goal, radius: float, max_gear_changes: int | None = None) -> np.ndarray:
    """`shortest_length` by the straightforward numpy version (every formula on every pose).

    Kept as an independent check of the kernel's pruning and as the benchmark's numpy baseline.
    """
    radius = _check_radius(radius)
    mg = _check_max_gear_changes(max_gear_changes)
    start, goal, shape = _broadcast_poses(start, goal)
    x, y, phi = _normalise(start, goal, radius)
    segs, valid = _candidates_numpy(x, y, phi)
    total = np.abs(segs).sum(axis=-1)
    valid = valid & (_gear_changes(segs) <= mg)
    best = np.where(valid, total, np.inf).min(axis=-1)
    return (best * radius).reshape(shape)


@dataclass(frozen=True)
class Path:
    """A Reeds-Shepp path: segments driven in order from a start pose.

    segments: tuple of (kind, signed length [m]); kind 'L' | 'S' | 'R', negative = reverse.
    radius: turning radius R [m] of the arcs.
    """

    segments: tuple[tuple[str, float], ...]
    radius: float

    @property
    def length(self) -> float:
        """Total arc length [m]: sum of |s| over the segments."""
        return float(sum(abs(s) for _, s in self.segments))

    @property
    def gear_changes(self) -> int:
        """Number of cusps: sign changes between consecutive segments (zero-length ones skipped)."""
        signs = [s > 0 for _, s in self.segments if s != 0.0]
        return sum(a != b for a, b in zip(signs, signs[1:], strict=False))

    @property
    def word(self) -> str:
        """The R&S word, e.g. 'L+R-L-' (zero-length segments are not part of a Path)."""
        return "".join(f"{k}{'+' if s > 0 else '-'}" for k, s in self.segments)

    def end(self, start) -> np.ndarray:
        """Pose (3,) reached by driving the path from `start`."""
        return _drive(np.asarray(start, dtype=np.float64), self.segments, self.radius)


def _advance(pose: np.ndarray, kind: str, s: np.ndarray, radius: float) -> np.ndarray:
    """Poses (n, 3) after driving signed arc lengths s (n,) [m] of one segment from `pose`."""
    x, y, th = pose
    if kind == "S":
        return np.stack([x + s * np.cos(th), y + s * np.sin(th), np.full_like(s, th)], axis=-1)
    turn = 1.0 if kind == "L" else -1.0  # sign of the curvature
    th1 = th + turn * s / radius  # [rad]
    # exact arc: the centre sits at distance R on the turning side
    x1 = x + turn * radius * (np.sin(th1) - np.sin(th))
    y1 = y - turn * radius * (np.cos(th1) - np.cos(th))
    return np.stack([x1, y1, th1], axis=-1)


def _drive(start: np.ndarray, segments, radius: float) -> np.ndarray:
    pose = start.copy()
    for kind, s in segments:
        pose = _advance(pose, kind, np.array([s]), radius)[0]
    pose[2] = _wrap_closed(pose[2])
    return pose


def _wrap_closed(a):
    """Angle wrapped to (-π, π] [rad]."""
    return -_wrap(-np.asarray(a, dtype=np.float64))


def _single_pair(start, goal) -> tuple[np.ndarray, np.ndarray]:
    start, goal = _as_poses("start", start), _as_poses("goal", goal)
    if start.shape != (3,) or goal.shape != (3,):
        raise ValueError(
            f"start has shape {start.shape} and goal {goal.shape}; expected one pose (3,) each "
            "(use shortest_length for batches)"
        )
    return start, goal


def _to_path(segs: np.ndarray, kinds: tuple[int, ...], radius: float) -> Path:
    """Path of one evaluation: segments [m] in driving order, zero-length ones left out."""
    return Path(
        segments=tuple((KINDS[k], s) for k, s in zip(kinds, segs.tolist(), strict=False) if s != 0.0),
        radius=radius,
    )


def _words(start, goal, radius: float):
    """Every evaluation of one pose pair: segments (44, 5) [m], valid (44,), gear changes (44,),
    lengths (44,) [m], and the checked radius [m]."""
    radius = _check_radius(radius)
    start, goal = _single_pair(start, goal)
    return (*_record(start, goal, radius), radius)


def _rank(path: Path) -> tuple[float, int, int]:
    return path.length, path.gear_changes, len(path.segments)


KERNEL_KINDS = np.array([list(k) + [_S] * (MAX_SEGMENTS - len(k)) for k in _SLOT_KINDS])
"""Kinds (44, 5) of the words that `candidates` returns, indices into KINDS (padding: 'S')."""


def candidates(start, goal, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every one of the 44 evaluations (all 48 words) for batches of pose pairs, unpruned.

    start, goal: arrays (..., 3) of poses, broadcast against each other; radius R [m].
    Returns (segments (..., 44, 5) signed lengths [m] in driving order, 0-padded; kinds (44, 5)
    = KERNEL_KINDS; valid (..., 44)). Segments shorter than EPS·R are 0. The batched form of `all_paths`
    for vectorised callers (the environment's analytic expansion), one compiled loop.
    """
    radius = _check_radius(radius)
    start, goal, shape = _broadcast_poses(start, goal)
    segs, valid, _, _ = _records(start, goal, radius)
    return segs.reshape(shape + (44, MAX_SEGMENTS)), KERNEL_KINDS, valid.reshape(shape + (44,))


def all_paths(start, goal, radius: float) -> list[Path]:
    """Every valid Reeds-Shepp word from `start` to `goal` (one pose (3,) each), shortest first.

    Ties are broken by fewer gear changes, then fewer segments. Segments shorter than EPS·R are
    dropped, and words that then drive the same segments (e.g. L+S+L+ and L+S+R+ when the last
    arc has length 0) appear once.
    """
    segs, valid, _, _, radius = _words(start, goal, radius)
    paths = sorted((_to_path(segs[j], _SLOT_KINDS[j], radius) for j in np.flatnonzero(valid)), key=_rank)
    unique, seen = [], set()
    for path in paths:
        key = tuple((k, round(s / radius, 9)) for k, s in path.segments)  # same motion, same key
        if key not in seen:
            seen.add(key)
            unique.append(path)
    return unique


def shortest_path(start, goal, radius: float, max_gear_changes: int | None = None) -> Path | None:
    """The shortest Reeds-Shepp path from `start` to `goal` (one pose (3,) each): all_paths()[0].

    With max_gear_changes=n, the shortest word with at most n gear changes, or None when none of
    the 48 words qualifies (the case-study test of the paper uses n = 1). Without it, a path is
    always found.
    """
    mg = _check_max_gear_changes(max_gear_changes)
    segs, valid, gears, length, radius = _words(start, goal, radius)
    ok = valid & (gears <= mg)
    if not ok.any():
        return None
    # build only the near-ties, then break them exactly as all_paths does
    near = np.flatnonzero(ok & (length <= length[ok].min() + 1e-9))
    return min((_to_path(segs[j], _SLOT_KINDS[j], radius) for j in near), key=_rank)


def sample(path: Path, start, step: float) -> np.ndarray:
    """Poses (N, 3) along `path` driven from `start`, at most `step` metres of arc apart.

    Every segment is cut into equal pieces no longer than `step`, so the cusps and the joints
    between segments are samples too; the first pose is `start`, the last is the end of the path.
    Headings are wrapped to (-π, π].
    """
    step = float(step)
    if not math.isfinite(step) or step <= 0.0:
        raise ValueError(f"step is {step!r}; expected a finite positive arc length in metres")
    start = _as_poses("start", start)
    if start.shape != (3,):
        raise ValueError(f"start has shape {start.shape}; expected one pose (3,)")
    out, pose = [start[None, :]], start
    for kind, s in path.segments:
        n = max(1, math.ceil(abs(s) / step))
        arcs = s * np.arange(1, n + 1) / n  # [m], the last is exactly s
        poses = _advance(pose, kind, arcs, path.radius)
        out.append(poses)
        pose = poses[-1]
    poses = np.concatenate(out, axis=0)
    poses[:, 2] = _wrap_closed(poses[:, 2])
    return poses
