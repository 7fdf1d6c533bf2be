"""The parking environment of Sec. V-A: gymnasium ``ParkingEnv`` and a batched ``make_vector_env``.

One numpy core (:class:`ParkingCore`) steps N cars at once; the single env is its N = 1 case and the
vector env hands it whole batches, so there is no Python loop over environments in the hot path. Lidar,
BEV, sub-step collision, the map-edge tests and the overlap term run as numba kernels inside that core
(``EnvConfig.geometry_kernel``; "numpy" gives the array programs, with identical episodes), which is
what brings the N = 1 step under 0.5 ms (environment.md, "Throughput").

Per interaction step (environment.md has the full spec):

1. The action ``a in [-1, 1]^2`` (Sec. V-A, "a path increment (step length) and a steering command")
   becomes a signed step ``s = a_0 * s_max`` [m] and a steering angle ``delta = a_1 * max_steer`` [rad];
   NaN / inf raises ValueError, anything else is clipped to [-1, 1].
2. The car drives the exact constant-curvature arc of Eq. (2) (:func:`drip_lite.vehicle.step_poses`),
   collision-checked on sub-poses spaced so that no footprint point moves more than
   ``EnvConfig.substep_travel`` between checks (:func:`drip_lite.vehicle.substeps_for`).
   Touching an obstacle ends the episode as ``collision``, a corner outside the map as
   ``out_of_bounds``; the car stops at the first offending sub-pose.
3. Analytic expansion (on by default, Sec. V-A "all methods enable analytic expansions"): from the
   new pose the Reeds-Shepp paths to the goal are tried in length order (the two shortest and all up
   to 1.6x the shortest, as HOPE does), checked every 2 m, 0.5 m and 0.1 m on the survivors, with
   the full footprint, then decided by a pass that bounds the travel of every footprint point by 0.02 m
   and inflates the footprint by 0.01 m, so a driven path never touches an obstacle. The first free one
   that fits in the remaining step budget is driven in chunks of <= s_max (one interaction step each,
   split at cusps); the episode ends as ``success``.
4. Otherwise success is the rear-axle pose within ``success_position_tol`` [m] and
   ``success_heading_tol`` [rad] of the goal with the whole footprint inside the slot. After
   ``max_steps`` steps (50, Sec. V-A) it is ``timeout``.

Observation (Sec. V-A): ``bev`` ego-centred occupancy raster (a cell is 1 when any of its 3 x 3 sample
points lies in an obstacle or outside the map, ``EnvConfig.bev_supersample``, so thin walls are never
missed), ``lidar`` 36 obstacle distances every 10 deg, ``target`` the slot's configuration in the ego
frame. All float32.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import gymnasium
import numpy as np
from gymnasium import spaces
from numba import njit

from drip_lite import geometry, reeds_shepp
from drip_lite.files import generator_from_state
from drip_lite.scenes import Scene, generate_scenes, load_scenes, scene_arrays
from drip_lite.vehicle import (
    PAPER_SUV,
    Vehicle,
    point_travel_per_metre,
    row_substep_poses,
    wrap_angle,
)

DEFAULT_SCENES = Path(__file__).resolve().parent.parent / "data" / "scenes" / "train.json"
TERMINATIONS: tuple[str, ...] = ("running", "success", "collision", "out_of_bounds", "timeout")
RUNNING, SUCCESS, COLLISION, OUT_OF_BOUNDS, TIMEOUT = range(5)


@dataclass
class RewardConfig:
    """HOPE-like shaped reward (Jiang et al. 2025; environment.md, "Reward"). Per step:

    r = -time_penalty * (interaction steps used) + progress * (d_prev - d) / max(d_0, 1 m)
        + overlap * max(0, overlap - best overlap so far) + terminal bonus,

    d = |p - p_goal| + heading_weight * |theta - theta_goal| (rear axle; [m]), overlap = fraction of
    the footprint inside the goal footprint.
    """

    time_penalty: float = 0.05
    """per interaction step (expansion chunks included)"""
    progress: float = 2.0
    """weight of the normalised decrease of the pose distance d"""
    heading_weight: float = 1.0
    """metres per radian of heading error in d [m/rad]"""
    overlap: float = 2.0
    """weight of a new best footprint overlap with the goal footprint (HOPE's box-union gain)"""
    success: float = 10.0
    collision: float = -5.0
    out_of_bounds: float = -5.0
    timeout: float = 0.0


@dataclass
class EnvConfig:
    """Every number of the environment in one place (environment.md explains each)."""

    max_steps: int = 50
    """interaction steps per episode (Sec. V-A: "each episode is limited to 50 interaction steps")"""
    max_step_length: float = 1.25
    """s_max: |step length| at |a_0| = 1 [m] (HOPE moves at most 1.25 m a step)"""
    substep_travel: float = 0.1
    """largest travel of any footprint point between collision-checked sub-poses [m]"""
    success_position_tol: float = 0.25
    """rear-axle distance to the goal for success without expansion [m]"""
    success_heading_tol: float = 0.1
    """heading error for success without expansion [rad] (5.7 deg)"""
    bev_shape: tuple[int, int] = (32, 32)
    """BEV raster rows x columns; row 0 is ahead of the car, column 0 on its left"""
    bev_resolution: float = 0.5
    """BEV cell size [m] (32 x 0.5 = a 16 m square around the car's centre)"""
    bev_supersample: int = 3
    """s: a BEV cell is 1 when any of its s x s evenly spread sample points lies in an obstacle
    (``geometry.rasterize_bev``; 1 = the cell centre only). 3 makes every obstacle at least
    bev_resolution * sqrt(2) / 3 = 0.236 m thick in every direction set a cell at any yaw; the
    scenes' walls and extra obstacles are 0.3 m thick, and at the centre rule some fell between cell
    centres (48 of 905 on the test scenes' start views set no cell; environment.md, "Observation")"""
    lidar_rays: int = 36
    """radial distances, one every 360 / 36 = 10 deg from the heading, counter-clockwise (Sec. V-A)"""
    lidar_range: float = 10.0
    """lidar distances are clipped here [m]"""
    expansion_check_steps: tuple[float, ...] = (2.0, 0.5, 0.1, 0.02)
    """sample spacing [m] of the expansion's collision passes, coarse to fine; each pass checks only the
    paths that survived the previous one (issue 4: at most 0.1 m). The last one decides and is stricter
    than its number: it spaces samples so that no footprint point (rotation included) moves more than
    this between two of them (0.014 m of rear-axle arc at full lock) and inflates the footprint by half of
    it, so a path it passes never touches an obstacle between samples either; it refuses paths that pass
    closer than 0.01 m (a 0.1 m deciding pass would refuse closer than 0.05 m, which in the tight
    parallel slots cost the search planner a third of its hard parkings)"""
    expansion_length_ratio: float = 1.6
    """try the RS paths up to this multiple of the shortest (HOPE)"""
    expansion_min_paths: int = 2
    """but always at least this many (the shortest ones)"""
    expansion_max_paths: int = 8
    """and at most this many"""
    geometry_kernel: str = "numba"
    """implementation of lidar, BEV, pose collision, the map-edge tests and the overlap term
    (``geometry.KERNELS``): "numba" compiled loops, or "numpy" array programs; identical episodes, the
    numpy ones slower (benchmarks/env.py prints both)"""
    obstacle_window: float | None = 2.5
    """[m] slack D of the per-row obstacle window, the culling that keeps big maps fast (occupancy grids,
    drip_lite.grids; benchmarks/grids.py): each row keeps only the obstacles whose bounding box lies
    within reach of its car's centre (the lidar's range, the BEV's corners, the footprint swept by one
    step) plus D and a 0.5 m guard (``geometry.cull_obstacles``), and culls again once the centre has
    moved more than D or the row changed scene (an expansion path, which runs from the car to the slot,
    is left to the collision kernel's own cull by the box around its poses). The answers of every kernel
    are unchanged, so the episodes are identical to None (every obstacle every step; tests/test_grids.py
    compares them)"""
    window_min_obstacles: int = 32
    """the window applies only when the scenes hold more than this many obstacles (a generated scene
    holds about 20; below this, culling costs more than it saves)"""
    window_max_cover: float = 0.5
    """and only when its disc covers at most this fraction of the largest map's area: on a smaller map
    it keeps most obstacles and costs more than it saves (benchmarks/grids.py: the shipped 17-28 m grids
    ran 5-15 % slower with it, the 40 m x 40 m map 1.8x faster)"""
    reward: RewardConfig = field(default_factory=RewardConfig)


# ------------------------------------------------------------------------------------------- collisions


def footprints_hit(footprints: np.ndarray, obstacles: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(B, P) bool: footprint p of batch row b touches one of that row's obstacles (B, M, 4, 2), mask (B, M).

    :func:`drip_lite.geometry.footprints_collide`: far pairs are dropped by a bounding test before the
    exact separating-axis test, which also counts an obstacle lying inside the footprint (the "drop far
    obstacles first" lesson of issue 4; it measured ~15 % faster than our own box-pruned variant)."""
    return geometry.footprints_collide(footprints, obstacles, mask)


def poses_hit(
    poses: np.ndarray,
    vehicle: Vehicle,
    obstacles: np.ndarray,
    mask: np.ndarray,
    kernel: str = "numba",
    margin: float = 0.0,
) -> np.ndarray:
    """(B, P) bool: the car at rear-axle poses (B, P, 3), its body grown by ``margin`` [m], touches one of
    its row's obstacles (:func:`drip_lite.geometry.poses_collide`: the same test as :func:`footprints_hit`
    on ``vehicle.footprint(poses, margin)``, built from the poses directly, cheaper for many path samples)."""
    return geometry.poses_collide(poses, vehicle, obstacles, mask, margin=margin, kernel=kernel)


def poses_outside_bounds(
    poses: np.ndarray, vehicle: Vehicle, bounds: np.ndarray, kernel: str = "numba", margin: float = 0.0
) -> np.ndarray:
    """(B, P) bool: the car at poses (B, P, 3), its body grown by ``margin`` [m] on every side, leaves the
    map rectangle bounds (B, 4). A convex footprint lies inside an axis-aligned rectangle exactly when its
    bounding box does. ``kernel``: "numba" (a compiled loop, :func:`_k_outside_bounds`) or "numpy"; the
    same answers."""
    cos, sin = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    hl, hw = vehicle.length / 2 + margin, vehicle.width / 2 + margin  # half extents of the body [m]
    if kernel == "numba":
        out = np.empty(poses.shape[:-1], dtype=bool)
        _k_outside_bounds(poses, cos, sin, float(vehicle.centre_offset), float(hl), float(hw), bounds, out)
        return out
    cx = poses[..., 0] + vehicle.centre_offset * cos  # rectangle centre [m]
    cy = poses[..., 1] + vehicle.centre_offset * sin
    reach_x = hl * np.abs(cos) + hw * np.abs(sin)  # half extents of the footprint's box [m]
    reach_y = hl * np.abs(sin) + hw * np.abs(cos)
    b = bounds[:, None, :]
    return (
        (cx - reach_x < b[..., 0])
        | (cy - reach_y < b[..., 1])
        | (cx + reach_x > b[..., 2])
        | (cy + reach_y > b[..., 3])
    )


@njit(cache=True)
def _k_outside_bounds(poses, cos_t, sin_t, centre_offset, hl, hw, bounds, out):
    """:func:`poses_outside_bounds` as a loop over (B, P), the same formulas; cos / sin of the headings
    come from numpy (module docstring of drip_lite.geometry, "compiled kernels")."""
    for b in range(poses.shape[0]):
        x0, y0, x1, y1 = bounds[b, 0], bounds[b, 1], bounds[b, 2], bounds[b, 3]
        for p in range(poses.shape[1]):
            cos, sin = cos_t[b, p], sin_t[b, p]
            cx = poses[b, p, 0] + centre_offset * cos
            cy = poses[b, p, 1] + centre_offset * sin
            reach_x = hl * abs(cos) + hw * abs(sin)
            reach_y = hl * abs(sin) + hw * abs(cos)
            out[b, p] = cx - reach_x < x0 or cy - reach_y < y0 or cx + reach_x > x1 or cy + reach_y > y1


@njit(cache=True)
def _k_map_edge(x, y, cos_h, sin_h, offset, dx, dy, bounds, out):
    """:meth:`ParkingCore._map_edge_distance` as a loop: rear axles x, y (K,) with heading cos / sin,
    ray directions dx, dy (K, R), map rectangles (K, 4); writes (K, R) [m] into ``out``. Minimum and
    maximum are numpy's (the first argument on ties), so even a -0.0 comes out the same."""
    for n in range(x.shape[0]):
        sx, sy = x[n] + offset * cos_h[n], y[n] + offset * sin_h[n]  # sensor [m]
        for j in range(dx.shape[1]):
            cx, cy = dx[n, j], dy[n, j]
            tx = (bounds[n, 2] - sx) / cx if cx > 0 else ((bounds[n, 0] - sx) / cx if cx < 0 else np.inf)
            ty = (bounds[n, 3] - sy) / cy if cy > 0 else ((bounds[n, 1] - sy) / cy if cy < 0 else np.inf)
            t = tx if tx <= ty else ty
            out[n, j] = t if t >= 0.0 else 0.0


@njit(cache=True)
def _k_overlap(x, y, cos_p, sin_p, gx, gy, cos_g, sin_g, bx, by, x_low, x_high, half_width, out):
    """:meth:`ParkingCore._overlap` as a loop over (K, samples), the same formulas; writes (K,)."""
    for n in range(x.shape[0]):
        c, s, gc, gs = cos_p[n], sin_p[n], cos_g[n], sin_g[n]
        count = 0
        for k in range(bx.shape[0]):
            rx = x[n] + c * bx[k] - s * by[k] - gx[n]
            ry = y[n] + s * bx[k] + c * by[k] - gy[n]
            lx, ly = gc * rx + gs * ry, -gs * rx + gc * ry
            count += lx >= x_low and lx <= x_high and abs(ly) <= half_width
        out[n] = count / bx.shape[0]


def outside_bounds(footprints: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """(B, P) bool: a corner of footprint (B, P, 4, 2) lies outside the map rectangle bounds (B, 4)."""
    x, y = footprints[..., 0], footprints[..., 1]
    bx = bounds[:, None, None, :]
    return ((x < bx[..., 0]) | (y < bx[..., 1]) | (x > bx[..., 2]) | (y > bx[..., 3])).any(axis=-1)


# ------------------------------------------------------------------------------------------- Reeds-Shepp


def rs_candidates(
    start: np.ndarray, goal: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All Reeds-Shepp candidates from start (B, 3) to goal (B, 3), batched (:func:`reeds_shepp.candidates`).

    Returns segment lengths (B, 44, 5) [m] signed (negative = reverse), kinds (44, 5) int in
    ``reeds_shepp.KINDS`` order, valid (B, 44).
    """
    return reeds_shepp.candidates(start, goal, radius)


def reaches_goal(
    start: np.ndarray, goal: np.ndarray, segs: np.ndarray, kinds: np.ndarray, radius: float, tol: float = 1e-6
) -> np.ndarray:
    """(B, C) bool: driving candidate segs (B, C, 5) with kinds (C, 5) from start (B, 3) ends within ``tol``
    [m, rad] of goal (B, 3). The expansion puts the car exactly on the goal, so it only trusts paths that
    get there; a disagreement would be a Reeds-Shepp bug, and this keeps it from becoming a fake success."""
    pose = np.broadcast_to(start[:, None, :], segs.shape[:-1] + (3,))
    kinds = np.broadcast_to(kinds, segs.shape)
    for k in range(segs.shape[-1]):
        pose = _advance(pose, kinds[..., k], segs[..., k], radius)
    err = np.hypot(pose[..., 0] - goal[:, None, 0], pose[..., 1] - goal[:, None, 1])
    return (err <= tol) & (np.abs(wrap_angle(pose[..., 2] - goal[:, None, 2])) <= tol)


def _segment_sign(s: np.ndarray) -> np.ndarray:
    return np.where(s > 1e-9, 1, np.where(s < -1e-9, -1, 0))


def chunk_counts(segs: np.ndarray, s_max: float) -> np.ndarray:
    """Interaction steps (...,) to drive RS paths segs (..., 5) [m] in chunks of <= s_max [m]:
    each same-direction stretch between cusps is cut into ceil(length / s_max) chunks."""
    n = np.zeros(segs.shape[:-1], dtype=np.int64)
    run = np.zeros(segs.shape[:-1])
    run_sign = np.zeros(segs.shape[:-1], dtype=np.int64)
    for k in range(segs.shape[-1]):
        sign = _segment_sign(segs[..., k])
        cusp = (sign != 0) & (run_sign != 0) & (sign != run_sign)
        n += np.where(cusp, np.ceil(run / s_max - 1e-9).astype(np.int64), 0)
        run = np.where(cusp, 0.0, run) + np.abs(segs[..., k]) * (sign != 0)
        run_sign = np.where(sign != 0, sign, run_sign)
    return n + np.ceil(run / s_max - 1e-9).astype(np.int64)


def gear_changes_of(segs: np.ndarray, first_sign: np.ndarray | int = 0) -> np.ndarray:
    """Gear changes (...,) along segs (..., 5), counting one more if the path's first direction
    differs from ``first_sign`` (the direction the car last drove; 0 = none yet)."""
    last = np.broadcast_to(np.asarray(first_sign, dtype=np.int64), segs.shape[:-1]).copy()
    n = np.zeros(segs.shape[:-1], dtype=np.int64)
    for k in range(segs.shape[-1]):
        sign = _segment_sign(segs[..., k])
        n += (sign != 0) & (last != 0) & (sign != last)
        last = np.where(sign != 0, sign, last)
    return n


def sample_paths(
    start: np.ndarray, segs: np.ndarray, kinds: np.ndarray, radius: float, step: float
) -> np.ndarray:
    """Poses (B, n, 3) along RS paths, batched: start (B, 3), segs (B, 5) [m], kinds (B, 5).

    Samples are uniform in arc length, at most ``step`` [m] apart, the first after the start and the
    last at the path's end (shorter paths repeat their end pose to fill n)."""
    total = np.abs(segs).sum(axis=-1)  # (B,) [m]
    n = max(int(np.ceil(total.max() / step - 1e-9)), 1) if total.size else 1
    # segment start poses by driving the segments one after another
    starts = np.empty(segs.shape + (3,))
    pose = start.copy()
    for k in range(segs.shape[-1]):
        starts[:, k] = pose
        pose = _advance(pose, kinds[:, k], segs[:, k], radius)
    per_path = np.maximum(np.ceil(total / step - 1e-9), 1)  # samples of each path
    frac = np.minimum(np.arange(1, n + 1)[None, :] / per_path[:, None], 1.0)
    arc = frac * total[:, None]  # (B, n) [m] travelled so far
    ends = np.cumsum(np.abs(segs), axis=-1)  # (B, 5)
    seg = np.minimum((arc[..., None] > ends[:, None, :] - 1e-12).sum(-1), segs.shape[-1] - 1)  # (B, n)
    begin = np.concatenate([np.zeros((len(segs), 1)), ends[:, :-1]], axis=-1)
    into = arc - np.take_along_axis(begin, seg, axis=1)  # [m] into the segment
    s_seg = np.take_along_axis(segs, seg, axis=1)
    signed = np.sign(s_seg) * np.minimum(into, np.abs(s_seg))
    pose0 = np.take_along_axis(starts, seg[..., None], axis=1)  # (B, n, 3)
    return _advance(pose0, np.take_along_axis(kinds, seg, axis=1), signed, radius)


_KIND_L, _KIND_R = reeds_shepp.KINDS.index("L"), reeds_shepp.KINDS.index("R")


def _advance(pose: np.ndarray, kind: np.ndarray, s: np.ndarray, radius: float) -> np.ndarray:
    """Poses after signed arc length s [m] of segment kind (0 L, 1 R, 2 S; reeds_shepp.KINDS)."""
    x, y, th = pose[..., 0], pose[..., 1], pose[..., 2]
    turn = np.where(kind == _KIND_L, 1.0, np.where(kind == _KIND_R, -1.0, 0.0))
    straight = turn == 0.0
    th1 = th + turn * s / radius
    safe = np.where(straight, 1.0, turn)
    x1 = np.where(straight, x + s * np.cos(th), x + safe * radius * (np.sin(th1) - np.sin(th)))
    y1 = np.where(straight, y + s * np.sin(th), y - safe * radius * (np.cos(th1) - np.cos(th)))
    return np.stack([x1, y1, th1], axis=-1)


def _with_max_steps(config: EnvConfig | None, max_steps: int | None) -> EnvConfig:
    """``config`` (default :class:`EnvConfig`) with ``max_steps`` replaced when one is given."""
    config = config or EnvConfig()
    if max_steps is None:
        return config
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"max_steps is {max_steps!r}; expected a positive integer number of steps")
    return replace(config, max_steps=int(max_steps))


# ------------------------------------------------------------------------------------------- the core

WINDOW_GUARD = 0.5
"""[m] the obstacle window's radius exceeds every reach it serves by this much (rounding, touching)"""


class ParkingCore:
    """N parking episodes stepped together in numpy (the env's hot path)."""

    def __init__(
        self,
        scenes: Sequence[Scene],
        num_envs: int,
        vehicle: Vehicle = PAPER_SUV,
        config: EnvConfig | None = None,
        analytic_expansion: bool = True,
    ):
        if not scenes:
            raise ValueError("scenes is empty; expected at least one Scene")
        self.scenes = list(scenes)
        self.vehicle, self.config = vehicle, config or EnvConfig()
        kernel = self.config.geometry_kernel
        if kernel not in geometry.KERNELS:
            raise ValueError(f"EnvConfig.geometry_kernel is {kernel!r}; expected one of {geometry.KERNELS}")
        s = self.config.bev_supersample
        if isinstance(s, bool) or not (isinstance(s, int | np.integer) and s >= 1):
            raise ValueError(
                f"EnvConfig.bev_supersample is {s!r}; expected an integer >= 1 (sample points per cell side)"
            )
        self.analytic_expansion = bool(analytic_expansion)
        self.radius = vehicle.min_turning_radius  # RS turning radius of the rear-axle centre [m]
        arrays = scene_arrays(self.scenes)
        self.scene_obstacles, self.scene_mask = arrays["obstacles"], arrays["mask"]
        self.scene_start, self.scene_goal = arrays["start"], arrays["goal"]
        self.scene_bounds = arrays["bounds"]
        self.scene_slot = arrays["slot"]  # (S, 4, 2) [m]
        self.scene_view_obstacles, self.scene_view_mask = _with_outside(
            arrays["obstacles"], arrays["mask"], arrays["bounds"]
        )
        # overlap samples: a 7 x 3 grid over the body [m, body frame]
        gx = np.linspace(-vehicle.rear_overhang, vehicle.length - vehicle.rear_overhang, 9)[1:-1]
        gy = np.linspace(-vehicle.width / 2, vehicle.width / 2, 5)[1:-1]
        self.body_samples = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
        self.n = int(num_envs)
        n, T = self.n, self.config.max_steps
        self.scene = np.zeros(n, dtype=np.int64)
        self.pose = np.zeros((n, 3))
        self.steps = np.zeros(n, dtype=np.int64)
        self.path_length = np.zeros(n)
        self.gear_shifts = np.zeros(n, dtype=np.int64)
        self.last_dir = np.zeros(n, dtype=np.int64)
        self.used_expansion = np.zeros(n, dtype=bool)
        self.d0 = np.ones(n)
        self.prev_dist = np.zeros(n)
        self.best_overlap = np.zeros(n)
        self.status = np.zeros(n, dtype=np.int64)
        self.history = np.zeros((n, T + 1, 3))  # pose after each interaction step (expansion chunks too)
        self._rows = np.arange(n)
        # dense RS path (poses every 0.1 m) of each env whose current episode ended by the expansion
        self.expansion_poses: dict[int, np.ndarray] = {}
        # the driven RS path itself: (start (3,), segments (5,) [m], kinds (5,)) per env, for checks
        self.expansion_paths: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # each row's scene obstacles, gathered once per episode (at its first use after a reset) instead of
        # per call: on a grid scene of ~80 pieces a gather copies ~1.4 MB per call at N = 256
        self._row_scene = np.full(n, -1)  # the scene each row's copies hold; -1: none yet
        self._row_obstacles = np.zeros((n, *self.scene_obstacles.shape[1:]))
        self._row_mask = np.zeros((n, self.scene_mask.shape[1]), dtype=bool)
        self._row_view_obstacles = np.zeros((n, *self.scene_view_obstacles.shape[1:]))
        self._row_view_mask = np.zeros((n, self.scene_view_mask.shape[1]), dtype=bool)
        self._init_window()

    def _scene_rows(self, envs=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(obstacles, mask, view obstacles, view mask) of ``envs`` (default all; no copy then): the rows of
        ``scene_obstacles`` / ``scene_view_obstacles`` of each env's scene, as read at its last reset."""
        stale = np.flatnonzero(self._row_scene != self.scene)
        if stale.size:
            idx = self.scene[stale]
            self._row_obstacles[stale] = self.scene_obstacles[idx]
            self._row_mask[stale] = self.scene_mask[idx]
            self._row_view_obstacles[stale] = self.scene_view_obstacles[idx]
            self._row_view_mask[stale] = self.scene_view_mask[idx]
            self._row_scene[stale] = idx
        arrays = (self._row_obstacles, self._row_mask, self._row_view_obstacles, self._row_view_mask)
        return arrays if envs is None else tuple(a[envs] for a in arrays)

    # -------------------------------------------------------------------------------- obstacle window
    def _init_window(self) -> None:
        """The per-row obstacle window of ``EnvConfig.obstacle_window`` (None when it does not apply).
        Its radius [m] around the car's centre at the last cull: the farthest reach of one step's
        queries from the centre (the lidar's range and the BEV's corner from the sensor at the centre;
        the footprint's half diagonal plus the farthest any footprint point travels in a step of s_max)
        plus the slack D the centre may move before the next cull, plus a guard for rounding."""
        c, v = self.config, self.vehicle
        self._win_centre = None
        if c.obstacle_window is None or self.scene_obstacles.shape[1] <= c.window_min_obstacles:
            return
        slack = c.obstacle_window
        if isinstance(slack, bool) or not (isinstance(slack, int | float) and 0 <= slack < math.inf):
            raise ValueError(f"EnvConfig.obstacle_window is {slack!r}; expected None or a distance >= 0 [m]")
        height, width = c.bev_shape
        view = max(c.lidar_range, math.hypot(height * c.bev_resolution, width * c.bev_resolution) / 2)
        travel = float(point_travel_per_metre(v.max_steer, v))  # [m] per metre of rear-axle arc
        body = math.hypot(v.length / 2, v.width / 2) + c.max_step_length * travel
        radius = max(view, body) + float(slack) + WINDOW_GUARD  # [m]
        b = self.scene_bounds
        largest = float(((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])).max())  # [m^2]
        if math.pi * radius**2 > c.window_max_cover * largest:
            return
        self._win_slack, self._win_radius = float(slack), radius
        self._win_centre = np.full((self.n, 2), np.inf)  # [m] where each row was culled; inf: never
        self._win_scene = np.full(self.n, -1)
        self._win_obstacles = np.zeros((self.n, 1, 4, 2))
        self._win_mask = np.zeros((self.n, 1), dtype=bool)

    def _centres(self, pose: np.ndarray) -> np.ndarray:
        """(..., 2) [m] centre of the car's rectangle at rear-axle poses (..., 3)."""
        off = self.vehicle.centre_offset
        return pose[..., :2] + off * np.stack([np.cos(pose[..., 2]), np.sin(pose[..., 2])], axis=-1)

    def _obstacles_of(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Obstacles (K, M', 4, 2) and mask (K, M') to test rows (K,) against at their current poses: the
        scene's own, or the window's (``EnvConfig.obstacle_window``), culled again where it is stale."""
        if self._win_centre is None:
            obstacles, mask = self._scene_rows(None if rows is self._rows else rows)[:2]
            return obstacles, mask
        centre = self._centres(self.pose[rows])
        moved = np.hypot(*(centre - self._win_centre[rows]).T)  # [m]
        stale = ~(moved <= self._win_slack) | (self._win_scene[rows] != self.scene[rows])
        if stale.any():
            r = rows[stale]
            idx = self.scene[r]
            packed, packed_mask = geometry.cull_obstacles(
                centre[stale], self._win_radius, self.scene_obstacles[idx], self.scene_mask[idx]
            )
            grow = packed.shape[1] - self._win_mask.shape[1]
            if grow > 0:
                self._win_obstacles = np.pad(self._win_obstacles, ((0, 0), (0, grow), (0, 0), (0, 0)))
                self._win_mask = np.pad(self._win_mask, ((0, 0), (0, grow)))
            self._win_mask[r] = False
            self._win_obstacles[r, : packed.shape[1]] = packed
            self._win_mask[r, : packed.shape[1]] = packed_mask
            self._win_centre[r], self._win_scene[r] = centre[stale], idx
        return self._win_obstacles[rows], self._win_mask[rows]

    # -------------------------------------------------------------------------------- reset / observe
    def reset(self, envs: np.ndarray, scene_indices: np.ndarray) -> None:
        envs = np.asarray(envs, dtype=np.int64)
        self.scene[envs] = scene_indices
        self._row_scene[envs] = -1  # read the scene's obstacles afresh at the next use
        self.pose[envs] = self.scene_start[scene_indices]
        for arr in (
            self.steps,
            self.path_length,
            self.gear_shifts,
            self.last_dir,
            self.best_overlap,
            self.status,
        ):
            arr[envs] = 0
        self.used_expansion[envs] = False
        self.history[envs] = 0.0
        self.history[envs, 0] = self.pose[envs]
        d = self._distance(self.pose[envs], self.scene_goal[scene_indices])
        self.d0[envs] = np.maximum(d, 1.0)
        self.prev_dist[envs] = d
        self.best_overlap[envs] = self._overlap(self.pose[envs], self.scene_goal[scene_indices])
        for i in self.expansion_poses.keys() & set(envs.tolist()):  # only the few that hold a path
            del self.expansion_poses[i]

    def observe(self, envs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Observation (Sec. V-A) of ``envs`` (default all): bev (K, H, W), lidar (K, 36), target (K, 6),
        float32. BEV and lidar are centred on the car's centre (``vehicle.centre_offset`` ahead of the
        rear axle), heading up / ray 0 straight ahead; a BEV cell is 1 when any of its
        ``bev_supersample``^2 sample points lies in an obstacle or outside the map."""
        c = self.config
        rows = envs
        envs = slice(None) if envs is None else envs
        idx, pose = self.scene[envs], self.pose[envs]
        off = self.vehicle.centre_offset
        if self._win_centre is None:
            obstacles, mask, view_obstacles, view_mask = self._scene_rows(rows)
        else:  # the window's obstacles, and the four quads outside the map (the last four view entries)
            obstacles, mask = self._obstacles_of(self._rows[envs])
            view_obstacles = np.concatenate([obstacles, self.scene_view_obstacles[idx, -4:]], axis=1)
            view_mask = np.concatenate([mask, self.scene_view_mask[idx, -4:]], axis=1)
        bev = geometry.rasterize_bev(
            pose,
            view_obstacles,
            view_mask,
            shape=c.bev_shape,
            resolution=c.bev_resolution,
            origin_offset=off,
            kernel=c.geometry_kernel,
            supersample=c.bev_supersample,
        )
        # lidar: the obstacles from geometry.cast_lidar, the map edge analytically (four quads fewer)
        lidar = geometry.cast_lidar(
            pose,
            obstacles,
            mask,
            n_rays=c.lidar_rays,
            max_range=c.lidar_range,
            origin_offset=off,
            kernel=c.geometry_kernel,
        )
        lidar = np.minimum(lidar, self._map_edge_distance(idx, pose, off))
        return {
            "bev": bev.astype(np.float32),
            "lidar": lidar.astype(np.float32),
            "target": self.target(pose, self.scene_goal[idx]),
        }

    def _map_edge_distance(self, idx: np.ndarray, pose: np.ndarray, offset: float) -> np.ndarray:
        """(K, rays) distance [m] along each lidar ray from the sensor to the map rectangle's edge
        (0 when the sensor is outside the map)."""
        c = self.config
        angles = pose[:, 2:3] + (2 * np.pi / c.lidar_rays) * np.arange(c.lidar_rays)
        b = self.scene_bounds[idx]
        if c.geometry_kernel == "numba":
            out = np.empty(angles.shape)
            heading = pose[:, 2]
            _k_map_edge(
                pose[:, 0],
                pose[:, 1],
                np.cos(heading),
                np.sin(heading),
                offset,
                np.cos(angles),
                np.sin(angles),
                b,
                out,
            )
            return out
        sensor = pose[:, :2] + offset * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            dx, dy = np.cos(angles), np.sin(angles)
            tx = np.where(
                dx > 0,
                (b[:, 2:3] - sensor[:, :1]) / dx,
                np.where(dx < 0, (b[:, 0:1] - sensor[:, :1]) / dx, np.inf),
            )
            ty = np.where(
                dy > 0,
                (b[:, 3:4] - sensor[:, 1:]) / dy,
                np.where(dy < 0, (b[:, 1:2] - sensor[:, 1:]) / dy, np.inf),
            )
        return np.maximum(np.minimum(tx, ty), 0.0)

    @staticmethod
    def target(pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """(N, 6) float32: goal rear-axle position in the ego frame (dx forward, dy left) [m], cos / sin
        of the goal heading relative to the ego heading, cos / sin of the slot's mouth direction
        (the direction out of the slot into the aisle, world +y for every scene) in the ego frame."""
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        dx, dy = goal[:, 0] - pose[:, 0], goal[:, 1] - pose[:, 1]
        rel = goal[:, 2] - pose[:, 2]
        mouth = np.pi / 2 - pose[:, 2]
        return np.stack(
            [c * dx + s * dy, -s * dx + c * dy, np.cos(rel), np.sin(rel), np.cos(mouth), np.sin(mouth)],
            axis=-1,
        ).astype(np.float32)

    def _distance(self, pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
        w = self.config.reward.heading_weight
        return np.hypot(*(pose[:, :2] - goal[:, :2]).T) + w * np.abs(wrap_angle(pose[:, 2] - goal[:, 2]))

    def _overlap(self, pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Fraction of body sample points of the car at pose that lie inside the goal footprint."""
        v = self.vehicle
        if self.config.geometry_kernel == "numba":
            out = np.empty(len(pose))
            p, g = pose[:, 2], goal[:, 2]
            _k_overlap(
                pose[:, 0],
                pose[:, 1],
                np.cos(p),
                np.sin(p),
                goal[:, 0],
                goal[:, 1],
                np.cos(g),
                np.sin(g),
                self.body_samples[:, 0],
                self.body_samples[:, 1],
                -v.rear_overhang,
                v.length - v.rear_overhang,
                v.width / 2,
                out,
            )
            return out
        c, s = np.cos(pose[:, 2:3]), np.sin(pose[:, 2:3])
        bx, by = self.body_samples[:, 0], self.body_samples[:, 1]
        wx, wy = pose[:, 0:1] + c * bx - s * by, pose[:, 1:2] + s * bx + c * by
        gc, gs = np.cos(goal[:, 2:3]), np.sin(goal[:, 2:3])
        rx, ry = wx - goal[:, 0:1], wy - goal[:, 1:2]
        lx, ly = gc * rx + gs * ry, -gs * rx + gc * ry
        inside = (lx >= -v.rear_overhang) & (lx <= v.length - v.rear_overhang) & (np.abs(ly) <= v.width / 2)
        return inside.mean(axis=-1)

    # -------------------------------------------------------------------------------- step
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance every env by one interaction step. Returns reward (N,), terminated (N,), truncated (N,);
        ``self.status`` holds the termination code (index into TERMINATIONS)."""
        c, v = self.config, self.vehicle
        a = np.asarray(actions, dtype=np.float64).reshape(self.n, 2)
        if not np.all(np.isfinite(a)):
            raise ValueError(
                f"action contains NaN or infinity: {a[~np.isfinite(a).all(axis=1)][:4].tolist()}; "
                "expected finite (step length, steering) in [-1, 1]"
            )
        a = np.clip(a, -1.0, 1.0)
        step_length = a[:, 0] * c.max_step_length  # [m], signed: negative = reverse
        steer = a[:, 1] * v.max_steer  # [rad]
        idx = self.scene
        goal = self.scene_goal[idx]
        # 2. drive the arc, checking sub-poses
        # each row's sub-poses at its own spacing (rows with fewer sub-steps repeat their end pose), so an
        # episode's collision checks do not depend on which other episodes share the batch
        sub, frac = row_substep_poses(self.pose, step_length, steer, v, c.substep_travel)  # (N, S, 3)
        n_sub = sub.shape[1]
        oob = poses_outside_bounds(sub, v, self.scene_bounds[idx], c.geometry_kernel)
        hit = poses_hit(
            sub, v, *self._obstacles_of(self._rows), c.geometry_kernel
        )  # window at the start pose
        bad = oob | hit
        any_bad = bad.any(axis=1)
        first = np.where(any_bad, bad.argmax(axis=1), n_sub - 1)
        rows = self._rows
        self.pose = sub[rows, first]
        self.pose[:, 2] = wrap_angle(self.pose[:, 2])
        self.path_length += np.abs(step_length) * frac[rows, first]
        direction = np.sign(step_length).astype(np.int64) * (np.abs(step_length) > 1e-9)
        self.gear_shifts += (direction != 0) & (self.last_dir != 0) & (direction != self.last_dir)
        self.last_dir = np.where(direction != 0, direction, self.last_dir)
        self.steps += 1
        self.history[rows, np.minimum(self.steps, c.max_steps)] = self.pose
        status = np.where(any_bad, np.where(hit[rows, first], COLLISION, OUT_OF_BOUNDS), RUNNING)
        pos_err = np.hypot(*(self.pose[:, :2] - goal[:, :2]).T)
        head_err = np.abs(wrap_angle(self.pose[:, 2] - goal[:, 2]))
        near = (status == RUNNING) & (pos_err <= c.success_position_tol) & (head_err <= c.success_heading_tol)
        if near.any():  # ... and parked means inside the slot: every footprint corner within the slot quad
            e = np.flatnonzero(near)
            corners = v.footprint(self.pose[e])  # (K, 4, 2) [m]
            inside = geometry.points_in_quads(corners, self.scene_slot[idx[e]][:, None]).all(axis=-1)
            status[e[inside]] = SUCCESS
        steps_used = np.ones(self.n, dtype=np.int64)
        # 3. analytic expansion from the post-action pose
        if self.analytic_expansion:
            todo = np.flatnonzero((status == RUNNING) & (self.steps < c.max_steps))
            if todo.size:
                found = self.expand(todo)
                ok = todo[found >= 0]
                if ok.size:
                    status[ok] = SUCCESS
                    steps_used[ok] += self._extra_steps
                    self.used_expansion[ok] = True
        status[(status == RUNNING) & (self.steps >= c.max_steps)] = TIMEOUT
        self.status = status
        # 4. reward
        r = c.reward
        dist = self._distance(self.pose, goal)
        overlap = self._overlap(self.pose, goal)
        reward = (
            -r.time_penalty * steps_used
            + r.progress * (self.prev_dist - dist) / self.d0
            + r.overlap * np.maximum(overlap - self.best_overlap, 0.0)
        )
        terminal = np.array([0.0, r.success, r.collision, r.out_of_bounds, r.timeout])  # by TERMINATIONS
        reward += terminal[status]
        self.prev_dist = dist
        self.best_overlap = np.maximum(self.best_overlap, overlap)
        terminated = (status >= SUCCESS) & (status <= OUT_OF_BOUNDS)
        truncated = status == TIMEOUT
        return reward, terminated, truncated

    def expand(self, envs: np.ndarray) -> np.ndarray:
        """Analytic expansion for ``envs`` (K,): returns the chosen candidate per env (-1 = none free) and,
        for the successful ones, drives the path (pose = goal, steps, path length, gear shifts).

        Candidates in length order (the ``expansion_min_paths`` shortest and all within
        ``expansion_length_ratio`` of the shortest, at most ``expansion_max_paths``) that fit in the
        remaining step budget; checked coarse to fine (``expansion_check_steps``, each pass only on the
        survivors of the previous one); the first free one in length order wins."""
        c = self.config
        idx = self.scene[envs]
        start, goal = self.pose[envs], self.scene_goal[idx]
        segs, kinds, valid = rs_candidates(start, goal, self.radius)  # (K, 44, 5), (44, 5), (K, 44)
        valid &= reaches_goal(start, goal, segs, kinds, self.radius)  # a guard: the car must end on the goal
        length = np.where(valid, np.abs(segs).sum(-1), np.inf)
        order = np.argsort(length, axis=1, kind="stable")
        length = np.take_along_axis(length, order, 1)
        segs = np.take_along_axis(segs, order[..., None], 1)
        kinds = kinds[order]  # (K, 44, 5)
        # drop repeated words (the same driven segments reached by two evaluations)
        key = np.where(np.abs(segs) > 1e-9, segs + 1000.0 * kinds, 0.0)
        dup = np.zeros_like(length, dtype=bool)
        dup[:, 1:] = np.all(np.abs(key[:, 1:] - key[:, :-1]) < 1e-7, axis=-1)
        rank = np.cumsum(~dup & np.isfinite(length), axis=1) - 1
        chunks = chunk_counts(segs, c.max_step_length)
        wanted = (
            np.isfinite(length)
            & ~dup
            & (rank < c.expansion_max_paths)
            & ((rank < c.expansion_min_paths) | (length <= c.expansion_length_ratio * length[:, :1]))
        )
        fits = wanted & (chunks <= (c.max_steps - self.steps[envs])[:, None])
        k, j = np.nonzero(fits)  # candidate list, each row one (env, path)
        choice = np.full(len(envs), -1)
        self._extra_steps = np.zeros(0, dtype=np.int64)
        if k.size == 0:
            return choice
        free = np.ones(k.size, dtype=bool)
        for p, step in enumerate(c.expansion_check_steps):
            cand = np.flatnonzero(free)
            if cand.size == 0:
                break
            free[cand] = self._path_free(
                idx[k[cand]],
                start[k[cand]],
                segs[k[cand], j[cand]],
                kinds[k[cand], j[cand]],
                step,
                final=p == len(c.expansion_check_steps) - 1,
            )
        # first free candidate per env in length order (k is sorted, j ascending within each k)
        fk, fj = k[free], j[free]
        first = np.unique(fk, return_index=True)[1]
        choice[fk[first]] = fj[first]
        won = np.flatnonzero(choice >= 0)
        if won.size:
            e, sg, kd = envs[won], segs[won, choice[won]], kinds[won, choice[won]]
            n_chunks = chunks[won, choice[won]]
            self.path_length[e] += np.abs(sg).sum(-1)
            self.gear_shifts[e] += gear_changes_of(sg, self.last_dir[e])
            self._record_expansion(e, start[won], sg, kd, n_chunks)
            self.steps[e] += n_chunks
            self.pose[e] = goal[won]
            self._extra_steps = n_chunks
        return choice

    def _path_free(self, scene_idx, start, segs, kinds, step, final: bool = False) -> np.ndarray:
        """(Q,) bool: RS path q (start (Q, 3), segs (Q, 5) [m], kinds (Q, 5)) stays clear of obstacles
        and inside the map, checked on samples ``step`` [m] of rear-axle arc apart.

        ``final``: the deciding pass. Its samples are spaced so that no footprint point moves more than
        ``step`` between two of them (the farthest corner at full lock travels ``point_travel_per_metre``
        ~ 1.42 m per metre of rear-axle arc) and the footprint is inflated by ``step / 2``: every point
        the body sweeps between two samples then lies inside one of the inflated footprints, so the
        continuous path is free whenever the check passes (the ``vehicle.substeps_for`` argument).
        Without it, 0.1 m samples let a corner cut up to ~4 cm into an obstacle unseen."""
        margin = 0.0
        if final:
            travel = float(point_travel_per_metre(self.vehicle.max_steer, self.vehicle))
            step, margin = step / travel, step / 2
        poses = sample_paths(start, segs, kinds, self.radius, step)  # (Q, n, 3)
        bad = poses_outside_bounds(
            poses, self.vehicle, self.scene_bounds[scene_idx], self.config.geometry_kernel, margin
        )
        bad |= poses_hit(
            poses,
            self.vehicle,
            self.scene_obstacles[scene_idx],
            self.scene_mask[scene_idx],
            self.config.geometry_kernel,
            margin,
        )
        return ~bad.any(axis=1)

    def _record_expansion(self, envs, start, segs, kinds, n_chunks) -> None:
        """History entries at each chunk's end and the dense path, for plots (successes only)."""
        T = self.config.max_steps
        for row, e in enumerate(envs.tolist()):
            dense = sample_paths(
                start[row : row + 1],
                segs[row : row + 1],
                kinds[row : row + 1],
                self.radius,
                self.config.expansion_check_steps[-1],
            )[0]
            path = np.concatenate([start[row : row + 1], dense])
            path[:, 2] = wrap_angle(path[:, 2])  # headings in (-pi, pi] like every other pose
            self.expansion_poses[e] = path
            self.expansion_paths[e] = (start[row].copy(), segs[row].copy(), kinds[row].copy())
            # chunk ends: same-direction stretches cut into equal pieces of <= s_max
            ends, travelled, run, run_sign = [], 0.0, 0.0, 0
            for s in segs[row]:
                sign = int(_segment_sign(s))
                if sign and run_sign and sign != run_sign:
                    ends += _cut(travelled - run, run, self.config.max_step_length)
                    run = 0.0
                if sign:
                    run, run_sign = run + abs(s), sign
                travelled += abs(s)
            ends += _cut(travelled - run, run, self.config.max_step_length)
            arc = np.cumsum(np.abs(segs[row]))
            poses = [_pose_at(start[row], segs[row], kinds[row], arc, t, self.radius) for t in ends]
            base = int(self.steps[e])
            for i, p in enumerate(poses[: int(n_chunks[row])]):
                self.history[e, min(base + 1 + i, T)] = (p[0], p[1], wrap_angle(p[2]))

    # -------------------------------------------------------------------------------- save / restore
    def _state_arrays(self) -> dict[str, np.ndarray]:
        """The arrays that change while episodes run (pose, counters, history, and the per-row obstacle
        caches), not those fixed by the scenes and the config (``scene_*``, ``body_samples``, ``_rows``)."""
        fixed = ("body_samples", "_rows", "_extra_steps")  # _extra_steps: a scratch value inside step()
        return {
            k: v
            for k, v in vars(self).items()
            if isinstance(v, np.ndarray) and not k.startswith("scene_") and k not in fixed
        }

    def state_dict(self) -> dict:
        """The state of every row as plain arrays and numbers (no Python objects: a resume file stores it
        and reads it back with ``torch.load(weights_only=True)``); :meth:`load_state_dict` restores it on a
        core built from the same scenes and config, which then steps exactly as this one would."""
        return {
            "arrays": {k: v.copy() for k, v in self._state_arrays().items()},
            "expansion_poses": {int(k): v.copy() for k, v in self.expansion_poses.items()},
            "expansion_paths": {int(k): [a.copy() for a in v] for k, v in self.expansion_paths.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; refuse one of another number of rows, another set of arrays (another
        config or version) or other dtypes, naming the first difference."""
        own, arrays = self._state_arrays(), state["arrays"]
        if set(arrays) != set(own):
            raise ValueError(
                f"env state holds arrays {sorted(arrays)}; expected {sorted(own)} (another env config?)"
            )
        for k, v in arrays.items():
            if not isinstance(v, np.ndarray) or v.dtype != own[k].dtype or v.shape[:1] != own[k].shape[:1]:
                got = f"{v.dtype} {v.shape}" if isinstance(v, np.ndarray) else type(v).__name__
                raise ValueError(
                    f"env state array {k!r} is {got}; expected {own[k].dtype} with {own[k].shape[0]} rows"
                )
        for k, v in arrays.items():
            setattr(self, k, v.copy())
        self.expansion_poses = {int(k): np.asarray(v) for k, v in state["expansion_poses"].items()}
        self.expansion_paths = {
            int(k): tuple(np.asarray(a) for a in v) for k, v in state["expansion_paths"].items()
        }

    def info(self, env: int) -> dict:
        """Episode summary of env ``env`` (ARCHITECTURE.md: success, termination, path_length [m], steps,
        gear_shifts, used_expansion)."""
        return {
            "success": bool(self.status[env] == SUCCESS),
            "termination": TERMINATIONS[int(self.status[env])],
            "path_length": float(self.path_length[env]),
            "steps": int(self.steps[env]),
            "gear_shifts": int(self.gear_shifts[env]),
            "used_expansion": bool(self.used_expansion[env]),
            "scene_index": int(self.scene[env]),
        }

    def trajectory(self, env: int) -> np.ndarray:
        """Poses (T + 1, 3) after each interaction step of env's current episode, start first."""
        return self.history[env, : min(int(self.steps[env]), self.config.max_steps) + 1].copy()


def _cut(begin: float, length: float, s_max: float) -> list[float]:
    n = max(int(math.ceil(length / s_max - 1e-9)), 1)
    return [begin + length * (i + 1) / n for i in range(n)]


def _pose_at(start, segs, kinds, arc_ends, t, radius) -> np.ndarray:
    pose = start.copy()
    begin = 0.0
    for s, kd, end in zip(segs, kinds, arc_ends, strict=True):
        if t <= begin + 1e-12:
            break
        part = min(t, end) - begin
        pose = _advance(pose, np.array(kd), np.sign(s) * part, radius)
        begin = end
    return pose


def _with_outside(
    obstacles: np.ndarray, mask: np.ndarray, bounds: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Append four 50 m thick quads around each map so that lidar and BEV see the map edge as occupied."""
    t = 50.0  # [m]
    x0, y0, x1, y1 = (bounds[:, i] for i in range(4))
    boxes = [
        (x0 - t, y0 - t, x1 + t, y0),
        (x0 - t, y1, x1 + t, y1 + t),
        (x0 - t, y0, x0, y1),
        (x1, y0, x1 + t, y1),
    ]
    outside = np.stack(
        [
            np.stack(
                [np.stack([a, b], -1), np.stack([c, b], -1), np.stack([c, d], -1), np.stack([a, d], -1)],
                axis=1,
            )
            for a, b, c, d in boxes
        ],
        axis=1,
    )
    return (
        np.concatenate([obstacles, outside], axis=1),
        np.concatenate([mask, np.ones(mask.shape[:1] + (4,), dtype=bool)], axis=1),
    )


# ------------------------------------------------------------------------------------------- gymnasium


def resolve_scenes(scenes: None | str | os.PathLike | Sequence[Scene]) -> list[Scene]:
    """``scenes`` as a list: None -> data/scenes/train.json if present, else 64 generated scenes
    (seed 0); a path -> :func:`drip_lite.scenes.load_scenes`; a list of Scene as is."""
    if scenes is None:
        return load_scenes(DEFAULT_SCENES) if DEFAULT_SCENES.exists() else generate_scenes(64, seed=0)
    if isinstance(scenes, str | os.PathLike):
        return load_scenes(scenes)
    scenes = list(scenes)
    for i, s in enumerate(scenes):
        if not isinstance(s, Scene):
            raise TypeError(f"scenes[{i}] is a {type(s).__name__}; expected drip_lite.scenes.Scene")
    return scenes


def observation_space(config: EnvConfig) -> spaces.Dict:
    """Sec. V-A observation: bev (H, W) in {0, 1}, lidar (36,) in [0, range] m, target (6,)."""
    big = 1000.0  # [m] bound of the target's position entries (maps are ~30 m wide)
    return spaces.Dict(
        {
            "bev": spaces.Box(0.0, 1.0, shape=tuple(config.bev_shape), dtype=np.float32),
            "lidar": spaces.Box(0.0, config.lidar_range, shape=(config.lidar_rays,), dtype=np.float32),
            "target": spaces.Box(
                np.array([-big, -big, -1, -1, -1, -1], dtype=np.float32),
                np.array([big, big, 1, 1, 1, 1], dtype=np.float32),
                dtype=np.float32,
            ),
        }
    )


ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


class ParkingEnv(gymnasium.Env):
    """Single parking env (Sec. V-A), the N = 1 case of :class:`ParkingCore`.

    ``reset(seed=..., options={"scene_index": i})`` picks scene i; otherwise a scene uniformly at random
    from the env's seeded generator. ``info`` carries the episode summary when an episode ends.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenes=None,
        analytic_expansion: bool = True,
        max_steps: int | None = None,
        render_mode: str | None = None,
        vehicle: Vehicle = PAPER_SUV,
        config: EnvConfig | None = None,
    ):
        config = _with_max_steps(config, max_steps)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode is {render_mode!r}; expected None or 'rgb_array'")
        self.render_mode = render_mode
        self.core = ParkingCore(resolve_scenes(scenes), 1, vehicle, config, analytic_expansion)
        self.config, self.vehicle = config, vehicle
        self.observation_space = observation_space(config)
        self.action_space = ACTION_SPACE
        self._running = False  # an episode is under way: reset() called and it has not ended since

    @property
    def scenes(self) -> list[Scene]:
        return self.core.scenes

    def _obs(self) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in self.core.observe().items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = _checked_options(options, ("scene_index",))
        if "scene_index" in options:
            i = options["scene_index"]
            n = len(self.scenes)
            if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < n:
                raise ValueError(f"options['scene_index'] is {i!r}; expected an integer 0 <= i < {n}")
            i = int(i)
        else:
            i = int(self.np_random.integers(len(self.scenes)))
        self.core.reset(np.array([0]), np.array([i]))
        self._running = True
        return self._obs(), {"scene_index": i}

    def step(self, action):
        if not self._running:
            raise RuntimeError(
                "step() called without an episode under way (before reset(), or after the episode "
                "terminated or was truncated); call reset() first"
            )
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(
                f"action has shape {a.shape}; expected (2,) = (step length, steering) in [-1, 1]"
            )
        reward, terminated, truncated = self.core.step(a[None])
        info = self.core.info(0) if (terminated[0] or truncated[0]) else {}
        self._running = not (terminated[0] or truncated[0])
        return self._obs(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def trajectory(self) -> np.ndarray:
        """Poses after each interaction step of the current episode (start first)."""
        return self.core.trajectory(0)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        # start-up time: plots imports matplotlib, which only rendering needs
        from drip_lite.plots import render_frame

        status = TERMINATIONS[int(self.core.status[0])]
        return render_frame(
            self.scenes[int(self.core.scene[0])],
            self.core.pose[0],
            self.trajectory(),
            self.vehicle,
            status=f"step {int(self.core.steps[0])}: {status}",
        )


class ParkingVectorEnv(gymnasium.vector.VectorEnv):
    """N parking envs stepped together by one :class:`ParkingCore`, with same-step autoreset.

    When env i ends, the returned observation of i is already the first of its next episode; the last
    observation of the finished episode is in ``infos["final_obs"]`` (a dict of (N, ...) arrays, rows of
    unfinished envs equal to the returned observation) and its summary in ``infos`` under the keys of
    :meth:`ParkingCore.info`, each with a ``"_" + key`` mask of the envs that ended (gymnasium's vector
    info convention).
    """

    metadata = {"render_modes": [], "autoreset_mode": gymnasium.vector.AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int,
        scenes=None,
        analytic_expansion: bool = True,
        max_steps: int | None = None,
        vehicle: Vehicle = PAPER_SUV,
        config: EnvConfig | None = None,
        seed: int | None = None,
    ):
        config = _with_max_steps(config, max_steps)
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs is {num_envs!r}; expected an integer >= 1")
        self.num_envs = int(num_envs)
        self.core = ParkingCore(resolve_scenes(scenes), self.num_envs, vehicle, config, analytic_expansion)
        self.config = config
        self.single_observation_space = observation_space(config)
        self.single_action_space = ACTION_SPACE
        self.observation_space = gymnasium.vector.utils.batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._rng = np.random.default_rng(seed)
        self.render_mode = None
        self._started = False  # reset() called (afterwards every env autoresets: always running)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = _checked_options(options, ("scene_indices",))
        if "scene_indices" in options:
            picks = np.asarray(options["scene_indices"])
            n_scenes = len(self.core.scenes)
            if (
                picks.shape != (self.num_envs,)
                or not np.issubdtype(picks.dtype, np.integer)
                or np.any((picks < 0) | (picks >= n_scenes))
            ):
                raise ValueError(
                    f"options['scene_indices'] is {options['scene_indices']!r}; expected {self.num_envs} "
                    f"integers in 0..{n_scenes - 1}"
                )
            picks = picks.astype(np.int64)
        else:
            picks = self._rng.integers(len(self.core.scenes), size=self.num_envs)
        self.core.reset(np.arange(self.num_envs), picks)
        self._started = True
        return self.core.observe(), {"scene_index": picks.copy()}

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() called before reset(); call reset() first")
        n = self.num_envs
        shape = np.shape(actions)
        if shape not in ((n, 2), (2 * n,)):  # a (2, N) array would hand each env another's numbers
            raise ValueError(
                f"actions have shape {shape}; expected ({n}, 2) = one (step length, steering) row per env, "
                f"or those rows flattened, ({2 * n},)"
            )
        reward, terminated, truncated = self.core.step(actions)
        done = terminated | truncated
        infos: dict = {}
        if done.any():
            ended = np.flatnonzero(done)
            final_obs = self.core.observe()
            infos = _episode_infos(self.core, ended, self.num_envs)
            self.core.reset(ended, self._rng.integers(len(self.core.scenes), size=ended.size))
            fresh = self.core.observe(ended)  # only the reset rows change
            obs = {k: v.copy() for k, v in final_obs.items()}
            for k in obs:
                obs[k][ended] = fresh[k]
            infos["final_obs"] = final_obs
            infos["_final_obs"] = done.copy()
        else:
            obs = self.core.observe()
        return obs, reward.astype(np.float64), terminated, truncated, infos

    def state_dict(self) -> dict:
        """The envs' state (:meth:`ParkingCore.state_dict`) and the autoreset generator's, as plain data."""
        return {"core": self.core.state_dict(), "rng": self._rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` on envs built with the same scenes, config and ``num_envs``."""
        self.core.load_state_dict(state["core"])
        self._rng = generator_from_state(state["rng"])


def _checked_options(options: dict | None, known: tuple[str, ...]) -> dict:
    """``reset``'s options, refusing keys the env does not read (they would be ignored silently)."""
    options = {} if options is None else options
    if not isinstance(options, dict):
        raise TypeError(
            f"options is a {type(options).__name__}; expected a dict with keys from {list(known)}"
        )
    unknown = sorted(set(options) - set(known), key=str)
    if unknown:
        raise ValueError(f"options has unknown keys {unknown}; expected keys from {list(known)}")
    return options


def _episode_infos(core: ParkingCore, ended: np.ndarray, n: int) -> dict:
    done = np.zeros(n, dtype=bool)
    done[ended] = True
    term = np.full(n, "", dtype=object)
    term[ended] = [TERMINATIONS[s] for s in core.status[ended]]
    infos = {
        "success": core.status == SUCCESS,
        "termination": term,
        "path_length": core.path_length.copy(),
        "steps": core.steps.copy(),
        "gear_shifts": core.gear_shifts.copy(),
        "used_expansion": core.used_expansion.copy(),
        "scene_index": core.scene.copy(),
        "final_pose": core.pose.copy(),
    }
    for key in list(infos):
        infos["_" + key] = done.copy()
    return infos


def make_vector_env(num_envs: int, scenes=None, seed: int | None = None, **kwargs) -> ParkingVectorEnv:
    """``num_envs`` parking envs stepped together in numpy, with same-step autoreset (ARCHITECTURE.md).

    kwargs: analytic_expansion=True, max_steps=50, vehicle, config (:class:`EnvConfig`)."""
    return ParkingVectorEnv(num_envs, scenes=scenes, seed=seed, **kwargs)
