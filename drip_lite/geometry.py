"""Batched 2-D geometry of the parking world: collision, lidar and the BEV raster (Sec. V-A).

The paper's observation (Sec. V-A, "Following the benchmark") has an ego-centred bird's-eye-view
occupancy raster (obstacles 1, drivable 0) and radial obstacle distances every 10 deg; an episode
ends on collision (Sec. III-A asks for collision-free trajectories). Everything here is numpy,
float64, batched over environments, with no Python loop over environments, poses or obstacles;
shapely is the reference in tests (tests/test_geometry.py) and in benchmarks/geometry.py.

Shapes and conventions
----------------------
- A *quad* is a convex quadrilateral ``(..., 4, 2)``; vertices go around it in order. The collision,
  lidar and raster functions accept either orientation; :func:`convex_overlap_area` too. Scenes store
  counter-clockwise vertices (what :meth:`drip_lite.vehicle.Vehicle.footprint` returns); a triangle
  (a repeated vertex) and a segment (zero width) are degenerate quads that still work.
- Obstacles of a batch of scenes: ``obstacles (N, M, 4, 2)`` with a validity mask ``mask (N, M)``;
  scenes with fewer than M obstacles pad with any values (NaN too) where ``mask`` is False.
- Poses are rear-axle poses ``(x [m], y [m], theta [rad])`` as in Sec. III-A. Lidar and raster are
  centred ``origin_offset`` [m] ahead of the pose along the heading; pass
  ``vehicle.centre_offset`` to centre them on the car's rectangle (what the env does).

Touching counts as collision
----------------------------
Two closed quads collide when they share at least one point: overlapping area, a shared edge or a
single shared vertex all count, which is shapely's ``intersects`` (not ``overlaps``, which is False
for containment, nor area > 0, which is False for touching). A car resting exactly against a wall has
no margin, so counting it as a collision is the safe reading. Floating point cannot decide exact
contact, so the test is conservative by ``TOUCH_TOLERANCE`` = 1e-9 m: a pair is reported free only
when a separating axis shows a gap larger than 1e-9 m, so every pair shapely finds intersecting is
reported as colliding, and a pair reported colliding is never more than 1e-9 m apart.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BEV_RESOLUTION",
    "BEV_SHAPE",
    "LIDAR_MAX_RANGE",
    "LIDAR_RAYS",
    "TOUCH_TOLERANCE",
    "bev_cell_centres",
    "cast_lidar",
    "convex_overlap_area",
    "footprints_collide",
    "points_in_quads",
    "quads_are_convex",
    "quads_intersect",
    "rasterize_bev",
]

TOUCH_TOLERANCE = 1e-9
"""[m] a separating gap at most this wide still counts as contact (module docstring)"""

LIDAR_RAYS = 36
"""radial distances per observation: one every 10 deg (Sec. V-A)"""
LIDAR_MAX_RANGE = 10.0
"""[m] farthest reported distance; HOPE's lidar reaches 10 m"""

BEV_SHAPE = (64, 64)
"""(rows, columns) of the BEV raster; rows run along the heading, 64 as in HOPE's image input"""
BEV_RESOLUTION = 0.25
"""[m] per cell side: 64 x 0.25 m = 16 m square, the car (4.5 m) and about two car lengths around"""


# --- input checks ---------------------------------------------------------------------------------


def _as_quads(quads: np.ndarray, name: str, lead: str = "...") -> np.ndarray:
    """``quads`` as float64 (..., 4, 2); ``lead`` names the leading axes required, e.g. "N, P"."""
    quads = np.asarray(quads, dtype=np.float64)
    ndim = None if lead == "..." else lead.count(",") + 3
    if quads.ndim < 2 or quads.shape[-2:] != (4, 2) or (ndim is not None and quads.ndim != ndim):
        raise ValueError(f"{name} has shape {quads.shape}; expected ({lead}, 4, 2) quad vertices [m]")
    return quads


def _scene_obstacles(obstacles: np.ndarray, mask: np.ndarray, n_envs: int) -> tuple[np.ndarray, np.ndarray]:
    """Checked ``(N, M, 4, 2)`` obstacles with padded entries replaced by a harmless far-away point,
    and the ``(N, M)`` mask as bool."""
    obstacles = np.asarray(obstacles, dtype=np.float64)
    if obstacles.ndim != 4 or obstacles.shape[-2:] != (4, 2) or obstacles.shape[0] != n_envs:
        raise ValueError(
            f"obstacles has shape {obstacles.shape}; expected ({n_envs}, M, 4, 2) vertices [m], "
            "one row per env"
        )
    mask = np.asarray(mask)
    if mask.shape != obstacles.shape[:2] or mask.dtype != np.bool_:
        raise ValueError(
            f"mask has shape {mask.shape} and dtype {mask.dtype}; expected bool {obstacles.shape[:2]} "
            "(True where the obstacle is real, False for padding)"
        )
    valid = obstacles[mask]
    if not np.isfinite(valid).all():
        raise ValueError("obstacles holds NaN or inf in an entry that mask marks valid")
    if not mask.all():
        # Padding may hold anything; a finite stand-in keeps NaN out of min/max reductions.
        obstacles = np.where(mask[..., None, None], obstacles, 0.0)
    return obstacles, mask


def _as_poses(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses has shape {poses.shape}; expected (N, 3) = (x [m], y [m], theta [rad])")
    if not np.isfinite(poses).all():
        raise ValueError("poses holds NaN or inf; expected finite (x [m], y [m], theta [rad])")
    return poses


def _sensor_origins(poses: np.ndarray, origin_offset: float) -> np.ndarray:
    """(N, 2) sensor position ``origin_offset`` [m] ahead of the rear axle along the heading."""
    if not np.isfinite(origin_offset):
        raise ValueError(f"origin_offset is {origin_offset!r}; expected a finite distance [m]")
    return poses[:, :2] + origin_offset * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=-1)


# --- polygons -------------------------------------------------------------------------------------


def _is_parallelogram(quads: np.ndarray) -> bool:
    """True when every quad (K, 4, 2) is a parallelogram (a rectangle in particular): v0 + v2 = v1 + v3.
    Its opposite edges then share normals, so 2 of its 4 axes suffice."""
    gap = quads[:, 0] + quads[:, 2] - quads[:, 1] - quads[:, 3]
    return bool(quads.shape[0] == 0 or np.abs(gap).max() <= 1e-12 * (1.0 + np.abs(quads).max()))


def _unit_edge_normals(xs: np.ndarray, ys: np.ndarray, n_edges: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (n_edges, K) of the first ``n_edges`` edges v_k -> v_{k+1} of quads given as
    vertex coordinates xs, ys (4, K); zero for a zero-length edge."""
    ex = np.roll(xs, -1, axis=0)[:n_edges] - xs[:n_edges]
    ey = np.roll(ys, -1, axis=0)[:n_edges] - ys[:n_edges]
    length = np.hypot(ex, ey)
    # A zero axis projects everything to 0: a gap of 0, never separating, so degenerate edges are harmless.
    length[length == 0] = 1.0
    return ey / length, -ex / length


def _shadows(axis_x: np.ndarray, axis_y: np.ndarray, xs: np.ndarray, ys: np.ndarray):
    """Lowest and highest projection (A, K) of the 4 vertices (4, K) on each unit axis (A, K)."""
    p = axis_x[:, None, :] * xs[None] + axis_y[:, None, :] * ys[None]  # (A, 4, K)
    # Explicit pairwise min/max: numpy reductions over a length-4 axis are several times slower.
    low = np.minimum(np.minimum(p[:, 0], p[:, 1]), np.minimum(p[:, 2], p[:, 3]))
    high = np.maximum(np.maximum(p[:, 0], p[:, 1]), np.maximum(p[:, 2], p[:, 3]))
    return low, high


def _sat_intersect(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test for pairs of convex quads a, b (K, 4, 2) -> bool (K,), touching included.

    Two convex polygons are disjoint exactly when one of their edge normals separates them, so the
    8 edge normals decide (4 when both are parallelograms); containment (one inside the other) has no
    separating axis and collides. Arrays are laid out (vertex, pair) so each operation runs over the
    long pair axis.
    """
    ax, ay = np.ascontiguousarray(a.transpose(2, 1, 0))  # (4, K) each
    bx, by = np.ascontiguousarray(b.transpose(2, 1, 0))
    a_nx, a_ny = _unit_edge_normals(ax, ay, 2 if _is_parallelogram(a) else 4)
    b_nx, b_ny = _unit_edge_normals(bx, by, 2 if _is_parallelogram(b) else 4)
    axis_x, axis_y = np.concatenate([a_nx, b_nx]), np.concatenate([a_ny, b_ny])
    a_low, a_high = _shadows(axis_x, axis_y, ax, ay)
    b_low, b_high = _shadows(axis_x, axis_y, bx, by)
    separated = (b_low - a_high > TOUCH_TOLERANCE) | (a_low - b_high > TOUCH_TOLERANCE)
    return ~separated.any(axis=0)


def quads_intersect(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Do convex quads ``a (..., 4, 2)`` and ``b (..., 4, 2)`` share a point? -> bool (...).

    Leading axes broadcast. Touching (shared edge or vertex) counts, within ``TOUCH_TOLERANCE``;
    this is shapely's ``intersects`` (module docstring).
    """
    a = _as_quads(a, "a")
    b = _as_quads(b, "b")
    shape = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, (*shape, 4, 2)).reshape(-1, 4, 2)
    b = np.broadcast_to(b, (*shape, 4, 2)).reshape(-1, 4, 2)
    return _sat_intersect(a, b).reshape(shape)


def _bounding_circles(quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (..., 2) = vertex mean and radius (...) = farthest vertex: a circle holding the quad."""
    centres = quads.mean(axis=-2)
    offsets = quads - centres[..., None, :]
    return centres, np.sqrt((offsets**2).sum(-1).max(-1))


def footprints_collide(footprints: np.ndarray, obstacles: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Does any valid obstacle of env n intersect footprint p? -> bool (N, P).

    ``footprints (N, P, 4, 2)`` are car rectangles (``Vehicle.footprint``; any convex quad works),
    ``obstacles (N, M, 4, 2)`` with ``mask (N, M)`` the scenes' obstacles (module docstring).

    Pairs whose bounding circles are apart cannot touch and are dropped first, so the separating-axis
    test runs only on the few (footprint, obstacle) pairs that are near each other; that is what makes
    checking many sample poses of a Reeds-Shepp path per env affordable. An obstacle entirely inside
    the footprint, or a footprint entirely inside an obstacle, collides (no axis separates them).
    """
    footprints = _as_quads(footprints, "footprints", lead="N, P")
    if not np.isfinite(footprints).all():
        raise ValueError("footprints holds NaN or inf; expected finite corner coordinates [m]")
    n_envs, n_poses = footprints.shape[:2]
    obstacles, mask = _scene_obstacles(obstacles, mask, n_envs)
    foot_centres, foot_radii = _bounding_circles(footprints)  # (N, P, 2), (N, P)
    obst_centres, obst_radii = _bounding_circles(obstacles)  # (N, M, 2), (N, M)
    dx = foot_centres[:, :, None, 0] - obst_centres[:, None, :, 0]  # (N, P, M) [m]
    dy = foot_centres[:, :, None, 1] - obst_centres[:, None, :, 1]
    reach = foot_radii[:, :, None] + obst_radii[:, None, :] + TOUCH_TOLERANCE
    near = (dx * dx + dy * dy <= reach * reach) & mask[:, None, :]
    env, pose, obstacle = np.nonzero(near)
    hit = _sat_intersect(footprints[env, pose], obstacles[env, obstacle])
    collide = np.zeros((n_envs, n_poses), dtype=bool)
    collide[env[hit], pose[hit]] = True
    return collide


def points_in_quads(points: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Is each point ``(..., 2)`` inside (boundary included) the convex quad ``(..., 4, 2)``? -> bool (...).

    Leading axes broadcast; either vertex orientation works (the point must lie on the same side of
    every edge line). A degenerate quad (segment, triangle) still answers correctly.
    """
    points = np.asarray(points, dtype=np.float64)
    quads = _as_quads(quads, "quads")
    if points.shape[-1:] != (2,):
        raise ValueError(f"points has shape {points.shape}; expected (..., 2) coordinates [m]")
    edges = np.roll(quads, -1, axis=-2) - quads
    rel = points[..., None, :] - quads
    side = edges[..., 0] * rel[..., 1] - edges[..., 1] * rel[..., 0]  # (..., 4) cross products
    return (side >= 0).all(-1) | (side <= 0).all(-1)


def quads_are_convex(quads: np.ndarray, ccw: bool = True) -> np.ndarray:
    """Is each quad ``(..., 4, 2)`` strictly convex, counter-clockwise (``ccw``) or clockwise? -> bool (...).

    For validating scene files: every turn between consecutive edges has the same sign and the
    vertices go around once (the turns sum to one full turn), so no bow-tie passes.
    """
    quads = _as_quads(quads, "quads")
    edges = np.roll(quads, -1, axis=-2) - quads
    nxt = np.roll(edges, -1, axis=-2)
    turn = edges[..., 0] * nxt[..., 1] - edges[..., 1] * nxt[..., 0]
    angles = np.arctan2(turn, (edges * nxt).sum(-1))
    sign = 1.0 if ccw else -1.0
    return (sign * turn > 0).all(-1) & (np.abs(angles.sum(-1) - sign * 2 * np.pi) < 1e-6)


def _signed_area(quads: np.ndarray) -> np.ndarray:
    x, y = quads[..., 0], quads[..., 1]
    return 0.5 * (x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y).sum(-1)


def convex_overlap_area(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Area (...) [m^2] of the intersection of convex quads ``a (..., 4, 2)`` and ``b (..., 4, 2)``.

    For HOPE's slot-overlap reward (footprint vs. slot). Batched Sutherland-Hodgman without variable
    length lists: a's boundary is kept as a fixed list of segments; each of b's 4 edge lines clips
    every segment to its inner half-plane and adds one closing segment from where the boundary leaves
    the half-plane to where it re-enters (a convex polygon crosses a line at most twice), so the list
    grows 4 -> 8 segments. The area is Green's theorem over the kept segments,
    0.5 * sum(x0 y1 - x1 y0), computed about a's first vertex to keep the sum well conditioned.
    """
    a = _as_quads(a, "a")
    b = _as_quads(b, "b")
    shape = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, (*shape, 4, 2)).reshape(-1, 4, 2)
    b = np.broadcast_to(b, (*shape, 4, 2)).reshape(-1, 4, 2)
    origin = a[:, :1, :]
    a = a - origin
    b = b - origin
    # Orient both counter-clockwise so that "inside b" is the left of each of b's edges.
    a = np.where((_signed_area(a) < 0)[:, None, None], a[:, ::-1], a)
    b = np.where((_signed_area(b) < 0)[:, None, None], b[:, ::-1], b)
    start, end = a, np.roll(a, -1, axis=-2)  # (K, S, 2) segments of a's boundary
    for k in range(4):
        p, q = b[:, k, None, :], b[:, (k + 1) % 4, None, :]  # (K, 1, 2) clip line p -> q
        edge = q - p

        edge_length = np.hypot(edge[..., 0], edge[..., 1])
        edge = edge / np.where(edge_length > 0, edge_length, 1.0)[..., None]

        def side(points, edge=edge, p=p):
            """signed distance [m] to the left of the clip line; within 1e-10 m of it counts as on it,
            so rounding cannot make a convex boundary cross one line more than twice."""
            dist = edge[..., 0] * (points[..., 1] - p[..., 1]) - edge[..., 1] * (points[..., 0] - p[..., 0])
            return np.where(np.abs(dist) < 1e-10, 0.0, dist)

        s_start, s_end = side(start), side(end)  # >= 0: inside (left of the edge)
        denom = s_start - s_end
        t = np.where(denom != 0, s_start / np.where(denom != 0, denom, 1.0), 0.0)[..., None]
        crossing = start + t * (end - start)
        leaving = (s_start >= 0) & (s_end < 0)
        entering = (s_start < 0) & (s_end >= 0)
        new_start = np.where(entering[..., None], crossing, start)
        new_end = np.where(leaving[..., None], crossing, end)
        outside = (s_start < 0) & (s_end < 0)
        new_start = np.where(outside[..., None], 0.0, new_start)  # a zero segment adds no area
        new_end = np.where(outside[..., None], 0.0, new_end)
        exit_point = (crossing * leaving[..., None]).sum(-2, keepdims=True)
        entry_point = (crossing * entering[..., None]).sum(-2, keepdims=True)
        start = np.concatenate([new_start, exit_point], axis=-2)
        end = np.concatenate([new_end, entry_point], axis=-2)
    area = 0.5 * (start[..., 0] * end[..., 1] - end[..., 0] * start[..., 1]).sum(-1)
    return np.maximum(area, 0.0).reshape(shape)


# --- lidar ----------------------------------------------------------------------------------------


def cast_lidar(
    poses: np.ndarray,
    obstacles: np.ndarray,
    mask: np.ndarray,
    n_rays: int = LIDAR_RAYS,
    max_range: float = LIDAR_MAX_RANGE,
    origin_offset: float = 0.0,
) -> np.ndarray:
    """Radial obstacle distances (N, n_rays) float32 [m] (Sec. V-A, "every 10 deg" for 36 rays).

    Ray j leaves the sensor (``origin_offset`` [m] ahead of the rear axle; pass
    ``vehicle.centre_offset`` for the car's centre) at heading + 2 pi j / n_rays: ray 0 looks straight
    ahead, the rays go counter-clockwise (ray n_rays/4 looks left). Each reading is the distance to the
    first obstacle edge on the ray, or ``max_range`` when none is nearer. A sensor inside an obstacle
    reads the distance to where each ray leaves it (that pose is a collision anyway).

    Every ray meets every edge in one pair of batched matrix products: with p an edge start relative
    to the sensor, e the edge vector and d the ray direction, o + t d = p + u e solves to
    t = (p x e) / (d x e), u = (p x d) / (d x e); a hit needs t >= 0 and 0 <= u <= 1.
    """
    poses = _as_poses(poses)
    if isinstance(n_rays, bool) or not isinstance(n_rays, int | np.integer) or n_rays < 1:
        raise ValueError(f"n_rays is {n_rays!r}; expected a positive integer")
    if not (np.isfinite(max_range) and max_range > 0):
        raise ValueError(f"max_range is {max_range!r}; expected a positive distance [m]")
    n_envs = poses.shape[0]
    obstacles, mask = _scene_obstacles(obstacles, mask, n_envs)
    origins = _sensor_origins(poses, origin_offset)  # (N, 2)
    angles = poses[:, 2, None] + (2 * np.pi / n_rays) * np.arange(n_rays)  # (N, R) [rad]
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (N, R, 2)

    starts = (obstacles - origins[:, None, None, :]).reshape(n_envs, -1, 2)  # (N, E, 2) relative [m]
    edges = (np.roll(obstacles, -1, axis=-2) - obstacles).reshape(n_envs, -1, 2)  # (N, E, 2)
    edge_valid = np.repeat(mask, 4, axis=1)  # (N, E)
    # Obstacles out of reach (bounding circle beyond max_range) can never be hit: mark their edges.
    centres, radii = _bounding_circles(obstacles)
    reachable = np.hypot(*(centres - origins[:, None, :]).transpose(2, 0, 1)) - radii <= max_range
    edge_valid &= np.repeat(reachable, 4, axis=1)

    # d x e = d_x e_y - d_y e_x and p x d = d . (-p_y, p_x), both as (N, R, 2) @ (N, 2, E).
    denom = directions @ np.stack([edges[..., 1], -edges[..., 0]], axis=1)  # (N, R, E)
    num_u = directions @ np.stack([-starts[..., 1], starts[..., 0]], axis=1)  # (N, R, E)
    num_t = (starts[..., 0] * edges[..., 1] - starts[..., 1] * edges[..., 0])[:, None, :]  # (N, 1, E)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / denom  # inf on rays parallel to an edge: u, t become inf/nan and fail the checks
        u = num_u * inv
        t = num_t * inv
    hit = (u >= 0) & (u <= 1) & (t >= 0) & edge_valid[:, None, :]
    distance = np.where(hit, t, np.inf).min(axis=-1, initial=np.inf)
    return np.minimum(distance, max_range).astype(np.float32)


# --- BEV raster -----------------------------------------------------------------------------------


def bev_cell_centres(
    poses: np.ndarray,
    shape: tuple[int, int] = BEV_SHAPE,
    resolution: float = BEV_RESOLUTION,
    origin_offset: float = 0.0,
) -> np.ndarray:
    """World coordinates (N, H, W, 2) [m] of the raster cell centres of :func:`rasterize_bev`.

    Ego-centred, heading up: row 0 is farthest ahead, column 0 farthest to the car's left (an image
    of the scene as seen from above with the car driving up the page). The sensor point
    (``origin_offset`` ahead of the rear axle) is the raster's centre, a cell corner when H, W are even.
    """
    poses = _as_poses(poses)
    height, width = _check_raster(shape, resolution)
    origins = _sensor_origins(poses, origin_offset)
    forward = ((height - 1) / 2 - np.arange(height)) * resolution  # [m] ahead of the sensor, per row
    left = ((width - 1) / 2 - np.arange(width)) * resolution  # [m] to the left, per column
    cos, sin = np.cos(poses[:, 2])[:, None, None], np.sin(poses[:, 2])[:, None, None]
    f, l = forward[None, :, None], left[None, None, :]
    x = origins[:, 0, None, None] + f * cos - l * sin
    y = origins[:, 1, None, None] + f * sin + l * cos
    return np.stack([x, y], axis=-1)


def _check_raster(shape: tuple[int, int], resolution: float) -> tuple[int, int]:
    if len(shape) != 2 or not all(isinstance(s, int | np.integer) and s > 0 for s in shape):
        raise ValueError(f"shape is {shape!r}; expected (rows, columns) of positive integers")
    if not (np.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution is {resolution!r}; expected a positive cell size [m]")
    return int(shape[0]), int(shape[1])


def rasterize_bev(
    poses: np.ndarray,
    obstacles: np.ndarray,
    mask: np.ndarray,
    shape: tuple[int, int] = BEV_SHAPE,
    resolution: float = BEV_RESOLUTION,
    origin_offset: float = 0.0,
) -> np.ndarray:
    """Ego-centred occupancy raster (N, H, W) uint8 (Sec. V-A): 1 where the cell centre lies inside
    (boundary included) a valid obstacle, else 0. Orientation as in :func:`bev_cell_centres`.

    Scan-line fill, no per-cell polygon test: in raster coordinates (row, column) each convex quad
    meets the line through a row's cell centres in one interval; the interval's ends are the crossings
    of its edges with that line. Only the rows an obstacle spans are visited, then each interval is
    written as +1/-1 into a difference array whose running sum along the row marks covered cells.
    """
    poses = _as_poses(poses)
    height, width = _check_raster(shape, resolution)
    n_envs = poses.shape[0]
    obstacles, mask = _scene_obstacles(obstacles, mask, n_envs)
    origins = _sensor_origins(poses, origin_offset)
    cos, sin = np.cos(poses[:, 2])[:, None, None], np.sin(poses[:, 2])[:, None, None]
    rel = obstacles - origins[:, None, None, :]  # (N, M, 4, 2) [m]
    forward = rel[..., 0] * cos + rel[..., 1] * sin  # ego frame [m]
    left = -rel[..., 0] * sin + rel[..., 1] * cos
    rows = (height - 1) / 2 - forward / resolution  # continuous raster coordinates: cell centres at integers
    cols = (width - 1) / 2 - left / resolution

    first_row = np.maximum(np.ceil(rows.min(-1)), 0).astype(np.int64)  # (N, M)
    last_row = np.minimum(np.floor(rows.max(-1)), height - 1).astype(np.int64)
    in_view = mask & (cols.max(-1) >= 0) & (cols.min(-1) <= width - 1)
    n_rows = np.where(in_view, last_row - first_row + 1, 0).clip(min=0).ravel()  # rows spanned per obstacle
    quad = np.repeat(np.arange(n_rows.size), n_rows)  # one entry per (obstacle, row) it spans
    row = first_row.ravel()[quad] + np.arange(quad.size) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows)

    r0 = rows.reshape(-1, 4)[quad]  # (T, 4) edge start rows
    c0 = cols.reshape(-1, 4)[quad]
    r1, c1 = np.roll(r0, -1, axis=-1), np.roll(c0, -1, axis=-1)
    line = row[:, None].astype(np.float64)
    crosses = (np.minimum(r0, r1) <= line) & (line <= np.maximum(r0, r1)) & (r0 != r1)
    with np.errstate(divide="ignore", invalid="ignore"):
        at = c0 + (line - r0) * (c1 - c0) / (r1 - r0)
    col_lo = np.where(crosses, at, np.inf).min(-1)
    col_hi = np.where(crosses, at, -np.inf).max(-1)
    # A row through a vertex only (or along a horizontal edge) has no crossing edge with r0 != r1 on
    # one side; the vertices on the line then give the interval.
    on_line = r0 == line
    col_lo = np.minimum(col_lo, np.where(on_line, c0, np.inf).min(-1))
    col_hi = np.maximum(col_hi, np.where(on_line, c0, -np.inf).max(-1))
    j_lo = np.maximum(np.ceil(col_lo), 0)
    j_hi = np.minimum(np.floor(col_hi), width - 1)
    filled = j_lo <= j_hi
    env = quad[filled] // obstacles.shape[1]
    base = (env * height + row[filled]) * (width + 1)
    size = n_envs * height * (width + 1)
    marks = np.bincount(base + j_lo[filled].astype(np.int64), minlength=size) - np.bincount(
        base + j_hi[filled].astype(np.int64) + 1, minlength=size
    )
    covered = np.cumsum(marks.reshape(n_envs, height, width + 1)[..., :width], axis=-1) > 0
    return covered.astype(np.uint8)
