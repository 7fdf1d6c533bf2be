"""Reeds-Shepp paths: the shortest way for a car that drives forwards and backwards.

Reeds & Shepp (1990), "Optimal paths for a car that goes both forwards and backwards",
Pacific J. Math. 145(2), show that a shortest path between two poses with a minimum turning
radius R is one of 48 *words* built from arcs C ∈ {L, R} of radius R and straight lines S,
with at most two gear changes ("|" marks a cusp). The DRIP paper uses them for the analytic
expansion (Sec. V-A) and for the one-gear-change test of the case-study figure (b-1).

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
Nine base formulas of R&S Sec. 8 give a base word; three symmetries of R&S Sec. 7 give the rest:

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

__all__ = ["Path", "all_paths", "sample", "shortest_length", "shortest_path"]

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
    if not np.all(np.isfinite(a)):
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


def shortest_length(start, goal, radius: float, max_gear_changes: int | None = None) -> np.ndarray:
    """Length [m] of the shortest Reeds-Shepp path from each start pose to each goal pose.

    start, goal: arrays (..., 3) of poses (x [m], y [m], θ [rad]), broadcast against each other.
    radius: the minimum turning radius R [m], one value for all poses.
    max_gear_changes: if given, the shortest among the words with at most this many gear
        changes (np.inf where none of the 48 words qualifies). The case-study figure of the
        paper asks for max_gear_changes=1.
    Returns an array of shape broadcast(start, goal)[:-1] (a 0-d array for single poses).
    """
    radius = _check_radius(radius)
    start, goal = _as_poses("start", start), _as_poses("goal", goal)
    shape = np.broadcast_shapes(start.shape, goal.shape)[:-1]
    start, goal = np.broadcast_to(start, shape + (3,)), np.broadcast_to(goal, shape + (3,))
    x, y, phi = (a.reshape(-1) for a in _normalise(start, goal, radius))
    segs, valid = _candidates_numpy(x, y, phi)
    total = np.abs(segs).sum(axis=-1)
    if max_gear_changes is not None:
        valid = valid & (_gear_changes(segs) <= max_gear_changes)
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
        """Number of cusps: sign changes between consecutive segments."""
        signs = [s > 0 for _, s in self.segments]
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
    return Path(
        segments=tuple(
            (KINDS[k], float(s * radius)) for k, s in zip(kinds, segs, strict=False) if abs(s) > EPS
        ),
        radius=radius,
    )


def all_paths(start, goal, radius: float) -> list[Path]:
    """Every valid Reeds-Shepp word from `start` to `goal` (one pose each), shortest first.

    Ties are broken by fewer gear changes, then fewer segments. Words that drive the same
    segments (e.g. L+S+L+ and L+S+R+ when the last arc has length 0) appear once.
    """
    radius = _check_radius(radius)
    start, goal = _single_pair(start, goal)
    x, y, phi = (np.atleast_1d(a) for a in _normalise(start, goal, radius))
    segs, valid = _candidates_numpy(x, y, phi)
    paths, seen = [], set()
    for j in np.flatnonzero(valid[0]):
        path = _to_path(segs[0, j], EVALUATIONS[j].kinds, radius)
        key = tuple((k, round(s / radius, 9)) for k, s in path.segments)
        if key not in seen:
            seen.add(key)
            paths.append(path)
    paths.sort(key=lambda p: (p.length, p.gear_changes, len(p.segments)))
    return paths


def shortest_path(start, goal, radius: float, max_gear_changes: int | None = None) -> Path | None:
    """The shortest Reeds-Shepp path from `start` to `goal` (one pose (3,) each).

    With max_gear_changes=n, the shortest word with at most n gear changes, or None when none of
    the 48 words qualifies (the case-study test of the paper uses n = 1).
    """
    for path in all_paths(start, goal, radius):
        if max_gear_changes is None or path.gear_changes <= max_gear_changes:
            return path
    return None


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
