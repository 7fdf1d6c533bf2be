"""Batched 2-D geometry of the parking world: collision, lidar and the BEV raster (Sec. V-A).

The paper's observation (Sec. V-A, "Following the benchmark") has an ego-centred bird's-eye-view
occupancy raster (obstacles 1, drivable 0) and radial obstacle distances every 10 deg; an episode
ends on collision (Sec. III-A asks for collision-free trajectories). Everything here is numpy,
float64 (the lidar's ray-edge products run in float32, see :func:`cast_lidar`), batched over
environments, with no Python loop over environments, poses or obstacles; shapely is the reference
in tests (tests/test_geometry.py) and in benchmarks/geometry.py. :func:`cast_lidar`,
:func:`rasterize_bev` and :func:`poses_collide` also come as compiled loops (numba) with the same
results, used by default (``kernel="numba"``; section "compiled kernels" at the end of this file).

What is here
------------
- collision: :func:`quads_intersect` (pairs, broadcasting), :func:`footprints_collide` (car corners
  against a scene's obstacles), :func:`poses_collide` (the same from rear-axle poses, cheapest for
  many sample poses); :func:`points_in_quads`, :func:`quads_are_convex`;
- :func:`convex_overlap_area` (footprint vs. slot, for an overlap reward);
- observation: :func:`cast_lidar`, :func:`rasterize_bev` and its cell centres :func:`bev_cell_centres`.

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

Choices where the paper is silent
---------------------------------
- Lidar (:func:`cast_lidar`): 36 rays, ray 0 along the heading, counter-clockwise, every 10 deg as
  Sec. V-A says; range 10 m as in HOPE; distance from the sensor point (the env puts it at the car's
  centre) to the first obstacle point, clipped at the range; 0 when the sensor is inside an obstacle.
- BEV (:func:`rasterize_bev`): 64 x 64 cells of 0.25 m (16 m x 16 m), centred on the sensor point,
  heading up (row 0 farthest ahead), the car's left on the image's left (column 0); a cell is 1 when
  its centre lies in an obstacle, or with ``supersample=s`` when any of its s x s evenly spread sample
  points does (the env takes s = 3 at 0.5 m cells, so that 0.3 m walls are never missed). The car
  itself is not drawn: the raster holds the scene only.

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
from numba import njit

__all__ = [
    "BEV_RESOLUTION",
    "KERNELS",
    "BEV_SHAPE",
    "LIDAR_MAX_RANGE",
    "LIDAR_RAYS",
    "TOUCH_TOLERANCE",
    "bev_cell_centres",
    "cast_lidar",
    "convex_overlap_area",
    "cull_obstacles",
    "footprints_collide",
    "points_in_quads",
    "poses_collide",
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


_NEXT = [1, 2, 3, 0]
"""index of vertex k + 1 around a quad; one fancy index is cheaper than np.roll on small arrays"""
_NEXT_ARRAY = np.array(_NEXT)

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
    # a finite sum means every entry is finite (a NaN or inf would carry into it): one pass, no bool array
    if np.isfinite(obstacles.sum()):
        return obstacles, mask
    finite = np.isfinite(obstacles)
    if not finite.all():
        if not finite.reshape(*mask.shape, 8).all(-1)[mask].all():
            raise ValueError("obstacles holds NaN or inf in an entry that mask marks valid")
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
    ex = xs[_NEXT[:n_edges]] - xs[:n_edges]
    ey = ys[_NEXT[:n_edges]] - ys[:n_edges]
    length = np.sqrt(ex * ex + ey * ey)
    # A zero axis projects everything to 0: a gap of 0, never separating, so degenerate edges are harmless.
    length[length == 0] = 1.0
    return ey / length, -ex / length


def _shadows(axis_x: np.ndarray, axis_y: np.ndarray, xs: np.ndarray, ys: np.ndarray):
    """Lowest and highest projection (A, K) of the 4 vertices (4, K) on each unit axis (A, K)."""
    low = high = axis_x * xs[0] + axis_y * ys[0]
    for k in range(1, 4):  # 4 vertices: (A, K) operations beat an (A, 4, K) array and a reduction
        p = axis_x * xs[k] + axis_y * ys[k]
        low, high = np.minimum(low, p), np.maximum(high, p)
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


def _min4(values: np.ndarray) -> np.ndarray:
    """Minimum over a last axis of length 4; numpy's reduction over so short an axis is several times
    slower than three elementwise minimums."""
    return np.minimum(np.minimum(values[..., 0], values[..., 1]), np.minimum(values[..., 2], values[..., 3]))


def _max4(values: np.ndarray) -> np.ndarray:
    """Maximum over a last axis of length 4 (see :func:`_min4`)."""
    return np.maximum(np.maximum(values[..., 0], values[..., 1]), np.maximum(values[..., 2], values[..., 3]))


def _boxes(quads: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned bounding boxes (x_min, y_min, x_max, y_max), each (...), of quads (..., 4, 2)."""
    x, y = quads[..., 0], quads[..., 1]
    return _min4(x), _min4(y), _max4(x), _max4(y)


def _vertex_rows(quads: np.ndarray) -> np.ndarray:
    """(8, L) contiguous rows x0, y0, x1, y1, x2, y2, x3, y3 of quads (L, 4, 2): arithmetic on whole
    rows is several times faster than on strided columns."""
    return np.ascontiguousarray(quads.reshape(-1, 8).T)


def _rows_are_parallelograms(rows: np.ndarray) -> bool:
    """:func:`_is_parallelogram` on vertex rows (8, L)."""
    if rows.shape[1] == 0:
        return True
    gap = np.maximum(
        np.abs(rows[0] + rows[4] - rows[2] - rows[6]), np.abs(rows[1] + rows[5] - rows[3] - rows[7])
    )
    return bool(gap.max() <= 1e-12 * (1.0 + np.abs(rows).max()))


def _parallelogram_table(rows: np.ndarray) -> np.ndarray:
    """Per parallelogram, from its vertex rows (8, L), the fields (14, L) the pair test needs: centre
    (2), half edge vectors h1 = (v1 - v0) / 2 and h2 = (v3 - v0) / 2 (4), unit normals a1 of h1 and a2
    of h2 (4), and its own shadow on a1 and on a2 (4). One column per shape, so a gather by pair gives
    contiguous rows."""
    x0, y0, x1, y1, x2, y2, x3, y3 = rows
    cx, cy = (x0 + x2) / 2, (y0 + y2) / 2
    h1x, h1y = (x1 - x0) / 2, (y1 - y0) / 2
    h2x, h2y = (x3 - x0) / 2, (y3 - y0) / 2
    table = [cx, cy, h1x, h1y, h2x, h2y]
    shadows = []
    for ax_, ay_, ox, oy in ((h1x, h1y, h2x, h2y), (h2x, h2y, h1x, h1y)):
        length = np.sqrt(ax_ * ax_ + ay_ * ay_)
        length[length == 0] = 1.0
        nx, ny = ay_ / length, -ax_ / length
        reach, mid = np.abs(ox * nx + oy * ny), cx * nx + cy * ny
        table += [nx, ny]
        shadows += [mid - reach, mid + reach]
    return np.stack(table + shadows)


def _quad_table(rows: np.ndarray, n_axes: int) -> np.ndarray:
    """Per convex quad, from its vertex rows (8, L), the fields (8 + 4 n_axes, L) of the pair test:
    vertices xs (4) and ys (4), then for its first ``n_axes`` edge normals the unit normal (2) and
    the quad's own shadow on it (2)."""
    xs, ys = rows[0::2], rows[1::2]  # (4, L)
    nx, ny = _unit_edge_normals(xs, ys, n_axes)
    low, high = _shadows(nx, ny, xs, ys)
    return np.concatenate([xs, ys, nx, ny, low, high])


def _parallelograms_hit_quads(feet: np.ndarray, quads: np.ndarray, n_axes: int) -> np.ndarray:
    """Separating-axis test on gathered pairs: ``feet`` (14, K) from :func:`_parallelogram_table`,
    ``quads`` (8 + 4 n_axes, K) from :func:`_quad_table` -> bool (K,), touching included.

    A parallelogram's shadow on a unit axis n is centre.n +- (|h1.n| + |h2.n|), so on the quad's own
    axes only the footprint needs projecting, and on the footprint's two axes only the quad's vertices.
    """
    cx, cy, h1x, h1y, h2x, h2y, a1x, a1y, a2x, a2y, lo1, hi1, lo2, hi2 = feet
    xs, ys = quads[0:4], quads[4:8]
    nx, ny = quads[8 : 8 + n_axes], quads[8 + n_axes : 8 + 2 * n_axes]
    low, high = quads[8 + 2 * n_axes : 8 + 3 * n_axes], quads[8 + 3 * n_axes :]
    mid = cx * nx + cy * ny  # (n_axes, K)
    reach = np.abs(h1x * nx + h1y * ny) + np.abs(h2x * nx + h2y * ny)
    separated = ((mid - reach - high > TOUCH_TOLERANCE) | (low - mid - reach > TOUCH_TOLERANCE)).any(axis=0)
    for ax, ay, lo, hi in ((a1x, a1y, lo1, hi1), (a2x, a2y, lo2, hi2)):
        p = ax * xs + ay * ys  # (4, K) quad vertices on the footprint axis
        p_low = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
        p_high = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
        separated |= (p_low - hi > TOUCH_TOLERANCE) | (lo - p_high > TOUCH_TOLERANCE)
    return ~separated


def _rectangles_hit_quads(
    rects: np.ndarray, half_length: float, half_width: float, quads: np.ndarray, n_axes: int
):
    """Separating-axis test on gathered pairs of car rectangles and quads -> bool (K,), touching
    included. ``rects`` (4, K) = centre x, y and cos, sin of the heading; the half extents are the
    same for every rectangle; ``quads`` (8 + 4 n_axes, K) from :func:`_quad_table`. The rectangle's
    axes are its heading (c, s) and its normal (s, -c), on which its shadow is centre +- half extent."""
    cx, cy, cos, sin = rects
    xs, ys = quads[0:4], quads[4:8]
    nx, ny = quads[8 : 8 + n_axes], quads[8 + n_axes : 8 + 2 * n_axes]
    low, high = quads[8 + 2 * n_axes : 8 + 3 * n_axes], quads[8 + 3 * n_axes :]
    mid = cx * nx + cy * ny  # (n_axes, K) the rectangle on the quad's own axes
    reach = half_length * np.abs(cos * nx + sin * ny) + half_width * np.abs(cos * ny - sin * nx)
    separated = ((mid - reach - high > TOUCH_TOLERANCE) | (low - mid - reach > TOUCH_TOLERANCE)).any(axis=0)
    for ax, ay, half in ((cos, sin, half_length), (sin, -cos, half_width)):
        p = ax * xs + ay * ys  # (4, K) quad vertices on the rectangle's axis
        centre = ax * cx + ay * cy
        p_low = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
        p_high = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
        separated |= (p_low - centre - half > TOUCH_TOLERANCE) | (centre - half - p_high > TOUCH_TOLERANCE)
    return ~separated


def _pack_rows(keep: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``keep (N, E)``, the kept entries of ``values (N, E, ...)`` moved to the front and cut
    to the largest kept count E' in the batch: returns (packed (N, E', ...), mask (N, E')), padding
    zero and masked out."""
    rank = np.cumsum(keep, axis=1) - 1  # position of each kept entry in its row
    width = max(int(rank[:, -1].max(initial=-1)) + 1, 1)
    rows, cols = np.nonzero(keep)
    slots = rank[rows, cols]
    packed = np.zeros((keep.shape[0], width, *values.shape[2:]), dtype=values.dtype)
    packed[rows, slots] = values[rows, cols]
    packed_mask = np.zeros((keep.shape[0], width), dtype=bool)
    packed_mask[rows, slots] = True
    return packed, packed_mask


def cull_obstacles(
    points: np.ndarray, radius: float, obstacles: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per row n, the valid obstacles whose axis-aligned bounding box comes within ``radius`` [m] of
    ``points[n]`` (N, 2), packed to the front: returns (obstacles (N, M', 4, 2), mask (N, M')), M' the
    largest kept count in the batch (at least 1), padding zero and masked out.

    The box holds the quad, so every obstacle with a point within ``radius`` of ``points[n]`` is kept (a
    superset of them): an exact kernel run on the kept obstacles for a query that only reaches that far
    (a lidar of range r <= radius from the point, a raster or a footprint inside the disk) answers as on
    all of them, and none of the kernels depends on the obstacles' order. For big maps (occupancy grids,
    drip_lite.grids), where one scene holds hundreds of pieces and the car sees a few dozen."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points has shape {points.shape}; expected (N, 2) positions [m]")
    if not (np.isfinite(radius) and radius >= 0):
        raise ValueError(f"radius is {radius!r}; expected a non-negative distance [m]")
    obstacles, mask = _scene_obstacles(obstacles, mask, points.shape[0])
    x0, y0, x1, y1 = _boxes(obstacles)  # (N, M) each [m]
    px, py = points[:, :1], points[:, 1:]
    gap_x = np.maximum(np.maximum(x0 - px, px - x1), 0.0)  # distance from the point to the box, per axis
    gap_y = np.maximum(np.maximum(y0 - py, py - y1), 0.0)
    return _pack_rows(mask & (gap_x * gap_x + gap_y * gap_y <= radius * radius), obstacles)


def footprints_collide(footprints: np.ndarray, obstacles: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Does any valid obstacle of env n intersect footprint p? -> bool (N, P).

    ``footprints (N, P, 4, 2)`` are car rectangles (``Vehicle.footprint``; any convex quad works, a
    non-parallelogram takes a slower general path), ``obstacles (N, M, 4, 2)`` with ``mask (N, M)``
    the scenes' obstacles (module docstring). Touching counts, as in :func:`quads_intersect`.
    :func:`poses_collide` gives the same answer for car poses without building the corners.

    Pairs whose axis-aligned bounding boxes are apart cannot touch and are dropped first (boxes are
    tight on the axis-aligned walls and kerbs of a parking lot, where bounding circles of a long wall
    reach everything); with 8 or more poses per env the obstacles away from the box around all of
    an env's footprints go first. So the separating-axis test runs only on the few (footprint,
    obstacle) pairs near each other; that is what makes checking many sample poses of a Reeds-Shepp
    path per env affordable. An obstacle entirely inside the footprint, or a footprint entirely
    inside an obstacle, collides (no axis separates them).
    """
    footprints = _as_quads(footprints, "footprints", lead="N, P")
    if not np.isfinite(footprints).all():
        raise ValueError("footprints holds NaN or inf; expected finite corner coordinates [m]")
    n_envs, n_poses = footprints.shape[:2]
    rows = _vertex_rows(footprints)  # (8, N P)
    xs, ys = rows[0::2], rows[1::2]
    boxes = [
        np.minimum(np.minimum(xs[0], xs[1]), np.minimum(xs[2], xs[3])),
        np.minimum(np.minimum(ys[0], ys[1]), np.minimum(ys[2], ys[3])),
        np.maximum(np.maximum(xs[0], xs[1]), np.maximum(xs[2], xs[3])),
        np.maximum(np.maximum(ys[0], ys[1]), np.maximum(ys[2], ys[3])),
    ]
    pair_test = None  # general quads: the full separating-axis test
    if _rows_are_parallelograms(rows):
        table = _parallelogram_table(rows)

        def pair_test(foot_index, quads, n_axes):
            return _parallelograms_hit_quads(np.take(table, foot_index, axis=1), quads, n_axes)

    return _collide_core(
        n_poses, [b.reshape(n_envs, n_poses) for b in boxes], pair_test, footprints, obstacles, mask
    )


def poses_collide(
    poses: np.ndarray,
    vehicle,
    obstacles: np.ndarray,
    mask: np.ndarray,
    margin: float = 0.0,
    kernel: str = "numba",
) -> np.ndarray:
    """Does the car at rear-axle pose p of env n touch a valid obstacle of env n? -> bool (N, P).

    ``poses (N, P, 3)`` (x [m], y [m], theta [rad]); ``vehicle`` a :class:`drip_lite.vehicle.Vehicle`;
    ``margin`` [m] grows the body on every side (:meth:`Vehicle.footprint`). The same answer as
    ``footprints_collide(vehicle.footprint(poses, margin), obstacles, mask)`` (tests check it), but the
    rectangle's centre, half edges, axes and box come straight from the pose, which saves building and
    transposing the corners: the cheaper call for the many sample poses of a path.
    ``kernel``: "numba" (default, a compiled loop) or "numpy" (the array program); same answers.
    """
    _check_kernel(kernel)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3:
        raise ValueError(f"poses has shape {poses.shape}; expected (N, P, 3) = (x [m], y [m], theta [rad])")
    if not np.isfinite(poses).all():
        raise ValueError("poses holds NaN or inf; expected finite (x [m], y [m], theta [rad])")
    if not (np.isfinite(margin) and margin > -min(vehicle.width, vehicle.length) / 2):
        raise ValueError(f"margin is {margin!r}; expected a finite number above -width/2 [m]")
    n_envs, n_poses = poses.shape[:2]
    x, y, theta = np.moveaxis(poses, -1, 0).reshape(3, -1)
    cos, sin = np.cos(theta), np.sin(theta)
    half_length, half_width = vehicle.length / 2 + margin, vehicle.width / 2 + margin  # [m]
    if kernel == "numba":
        obstacles, mask = _scene_obstacles(obstacles, mask, n_envs)
        shape = (n_envs, n_poses)
        out = np.empty(shape, dtype=bool)
        _k_poses_collide(
            x.reshape(shape),
            y.reshape(shape),
            cos.reshape(shape),
            sin.reshape(shape),
            float(vehicle.centre_offset),
            float(half_length),
            float(half_width),
            obstacles,
            mask,
            out,
        )
        return out
    cx, cy = x + vehicle.centre_offset * cos, y + vehicle.centre_offset * sin  # rectangle centre
    reach_x = half_length * np.abs(cos) + half_width * np.abs(sin)  # half extents of the box [m]
    reach_y = half_length * np.abs(sin) + half_width * np.abs(cos)
    boxes = [cx - reach_x, cy - reach_y, cx + reach_x, cy + reach_y]
    rects = np.stack([cx, cy, cos, sin])  # (4, N P): all the pair test needs of each car

    def pair_test(foot_index, quads, n_axes):
        return _rectangles_hit_quads(
            np.take(rects, foot_index, axis=1), half_length, half_width, quads, n_axes
        )

    return _collide_core(
        n_poses, [b.reshape(n_envs, n_poses) for b in boxes], pair_test, None, obstacles, mask
    )


def _collide_core(n_poses, foot_boxes, pair_test, footprints, obstacles, mask) -> np.ndarray:
    """Shared body of :func:`footprints_collide` and :func:`poses_collide`: footprint boxes (4 arrays
    (N, P)) and ``pair_test(foot_index, quad_fields, n_axes) -> hit``, or None for the general
    separating-axis test on the quads ``footprints (N, P, 4, 2)``."""
    fx0, fy0, fx1, fy1 = foot_boxes
    n_envs = fx0.shape[0]
    obstacles, mask = _scene_obstacles(obstacles, mask, n_envs)
    n_obstacles = obstacles.shape[1]
    tol = TOUCH_TOLERANCE
    if n_poses >= 8 and n_envs * n_poses * n_obstacles >= 20_000:
        # Many poses per env (a sampled path): first drop, per env, the obstacles away from the box
        # around all its footprints, so the (env, pose, obstacle) grid below only spans the rest
        # (not worth its dozen numpy calls on a small batch).
        ox0, oy0, ox1, oy1 = _boxes(obstacles)
        near_path = mask & (ox0 <= fx1.max(1, keepdims=True) + tol) & (fx0.min(1, keepdims=True) <= ox1 + tol)
        near_path &= (oy0 <= fy1.max(1, keepdims=True) + tol) & (fy0.min(1, keepdims=True) <= oy1 + tol)
        if near_path.sum(1).max(initial=0) < n_obstacles:
            obstacles, mask = _pack_rows(near_path, obstacles)
            n_obstacles = obstacles.shape[1]
    ox0, oy0, ox1, oy1 = _boxes(obstacles)  # (N, M) each
    near = fx0[:, :, None] <= ox1[:, None, :] + tol
    near &= ox0[:, None, :] <= fx1[:, :, None] + tol
    near &= fy0[:, :, None] <= oy1[:, None, :] + tol
    near &= oy0[:, None, :] <= fy1[:, :, None] + tol
    near &= mask[:, None, :]
    env, pose, obstacle = np.nonzero(near)
    foot_index = env * n_poses + pose
    obstacle_index = env * n_obstacles + obstacle
    if pair_test is not None:
        obstacle_rows = _vertex_rows(obstacles)
        # Parallelogram obstacles need only 2 of their 4 axes; on a small batch the check costs more
        # than it saves.
        n_axes = (
            4
            if obstacle_rows.shape[1] < 1024 or not _rows_are_parallelograms(obstacle_rows[:, mask.ravel()])
            else 2
        )
        quads = np.take(_quad_table(obstacle_rows, n_axes), obstacle_index, axis=1)
        hit = pair_test(foot_index, quads, n_axes)
    else:
        flat_feet, flat_obstacles = footprints.reshape(-1, 4, 2), obstacles.reshape(-1, 4, 2)
        hit = _sat_intersect(flat_feet[foot_index], flat_obstacles[obstacle_index])
    collide = np.zeros(n_envs * n_poses, dtype=bool)
    collide[foot_index[hit]] = True
    return collide.reshape(n_envs, n_poses)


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
    """Signed area (...) [m^2] of quads (..., 4, 2), > 0 counter-clockwise: half the cross product of the
    diagonals, (v2 - v0) x (v3 - v1) / 2, which is the shoelace sum regrouped for four vertices."""
    d1 = quads[..., 2, :] - quads[..., 0, :]
    d2 = quads[..., 3, :] - quads[..., 1, :]
    return 0.5 * (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0])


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
    kernel: str = "numba",
) -> np.ndarray:
    """Radial obstacle distances (N, n_rays) float32 [m] (Sec. V-A, "every 10 deg" for 36 rays).

    Ray j leaves the sensor (``origin_offset`` [m] ahead of the rear axle; pass
    ``vehicle.centre_offset`` for the car's centre) at heading + 2 pi j / n_rays: ray 0 looks straight
    ahead, the rays go counter-clockwise (ray n_rays/4 looks left). Each reading is the distance from
    the sensor to the first obstacle point on the ray, or ``max_range`` when none is nearer; a sensor
    inside an obstacle (boundary included) reads 0 on every ray.

    No ray is tested against an edge it cannot hit. Seen from outside a convex obstacle, a ray first
    meets one of the edges facing the sensor, and a facing edge from p to q is met exactly by the rays
    whose direction lies in the angle (less than pi) that the edge subtends, from the direction of q
    counter-clockwise to that of p. So each facing edge of an obstacle within range yields the index
    range of the rays it meets, (edge, ray) pairs are enumerated from those ranges, and each pair's
    distance along the ray to the edge line, t = (p x e) / (d x e), is folded into the reading with
    a scatter-minimum. Neighbouring edges share the vertex angle, so no ray slips between them.
    ``kernel``: "numba" (default) runs this as a compiled loop over (env, obstacle, facing edge,
    ray), "numpy" as the array program; the readings are identical.
    """
    _check_kernel(kernel)
    poses = _as_poses(poses)
    if isinstance(n_rays, bool) or not isinstance(n_rays, int | np.integer) or n_rays < 1:
        raise ValueError(f"n_rays is {n_rays!r}; expected a positive integer")
    if not (np.isfinite(max_range) and max_range > 0):
        raise ValueError(f"max_range is {max_range!r}; expected a positive distance [m]")
    n_envs = poses.shape[0]
    obstacles, mask = _scene_obstacles(obstacles, mask, n_envs)
    origins = _sensor_origins(poses, origin_offset)  # (N, 2)

    x = obstacles[..., 0] - origins[:, 0, None, None]  # (N, M, 4) vertices relative to the sensor [m]
    y = obstacles[..., 1] - origins[:, 1, None, None]
    if kernel == "numba":
        ray_angles = 2 * np.pi / n_rays * np.arange(n_rays)
        out = np.empty((n_envs, n_rays))
        # numpy's arctan2 is not libm's to the last bit: the kernel takes these directions, of every
        # vertex (the kernel reads only those of obstacles in range). Every vertex, also on a big map:
        # numpy's vectorised arctan2 costs ~2.6 ns a vertex, less than a range test to skip far ones
        # (on 256 x 84 x 4 vertices: 0.23 ms plain, 0.56 ms masked with ``where=`` at 75 % kept, before
        # the test's own cost; environment.md "Big maps"), and the values are the same either way.
        directions = np.arctan2(y, x)
        _k_lidar(
            x,
            y,
            directions,
            poses[:, 2],
            np.cos(poses[:, 2]),
            np.sin(poses[:, 2]),
            obstacles,
            mask,
            np.cos(ray_angles),
            np.sin(ray_angles),
            float(max_range),
            out,
        )
        return out.astype(np.float32)
    x_next, y_next = x[..., _NEXT], y[..., _NEXT]
    # Orientation +1 counter-clockwise, -1 clockwise: multiplying by it makes every quad read as CCW.
    # A zero-area quad (a segment) counts as CCW: its edges run both ways, so one of them faces the sensor.
    area = _signed_area(obstacles)  # (N, M)
    orientation = np.where(area < 0, -1.0, 1.0)  # (N, M)
    # p x e = p x (q - p) = p x q for an edge p -> q relative to the sensor; < 0: the sensor is right of it
    start_x_edge = orientation[..., None] * (x * y_next - y * x_next)  # (N, M, 4), as if CCW
    # The sensor is inside a (CCW) convex quad when it is left of, or on, every edge line.
    left_of = start_x_edge >= 0
    inside = (left_of[..., 0] & left_of[..., 1] & left_of[..., 2] & left_of[..., 3] & (area != 0) & mask).any(
        -1
    )
    box_gap_x = np.maximum(np.maximum(_min4(x), -_max4(x)), 0.0)  # (N, M) box distance to the sensor
    box_gap_y = np.maximum(np.maximum(_min4(y), -_max4(y)), 0.0)
    in_range = box_gap_x**2 + box_gap_y**2 <= max_range**2
    # Facing: the sensor strictly right of the (CCW) edge line; an edge seen end-on adds nothing that
    # its neighbours do not.
    facing = (start_x_edge < 0) & (mask & in_range)[..., None]  # (N, M, 4)

    env, obstacle, edge = np.nonzero(facing)
    flat = np.flatnonzero(facing)
    ccw = orientation[env, obstacle] > 0
    # the facing edge as if counter-clockwise, from p to q
    px = np.where(ccw, x.ravel()[flat], x_next.ravel()[flat])
    py = np.where(ccw, y.ravel()[flat], y_next.ravel()[flat])
    qx = np.where(ccw, x_next.ravel()[flat], x.ravel()[flat])
    qy = np.where(ccw, y_next.ravel()[flat], y.ravel()[flat])
    step = 2 * np.pi / n_rays  # [rad] between rays
    angle_q = np.arctan2(qy, qx)
    from_q = np.mod(angle_q - poses[env, 2], 2 * np.pi) / step  # ray coordinate of q's direction
    span = np.mod(np.arctan2(py, px) - angle_q, 2 * np.pi) / step  # rays from q round to p, < n_rays / 2
    first = np.ceil(from_q - 1e-9)  # the 1e-9 ray-steps make neighbours share a ray through their vertex
    count = (np.floor(from_q + span + 1e-9) - first + 1).clip(min=0).astype(np.int64)
    # (edge, ray) pairs: ray index first + k for k < count, modulo n_rays
    pair = np.repeat(np.arange(env.size), count)
    ray = (first - (np.cumsum(count) - count))[pair] + np.arange(pair.size)
    slot = env[pair] * n_rays + ray.astype(np.int64) % n_rays  # (env, ray) reading it folds into
    # ray directions by the angle-sum formulas: two trig calls per env, a gather per pair
    ray_angles = step * np.arange(n_rays)
    cos_h, sin_h = np.cos(poses[:, 2, None]), np.sin(poses[:, 2, None])
    cos_d = (cos_h * np.cos(ray_angles) - sin_h * np.sin(ray_angles)).ravel()[slot]
    sin_d = (sin_h * np.cos(ray_angles) + cos_h * np.sin(ray_angles)).ravel()[slot]
    cross_d_e = cos_d * (qy - py)[pair] - sin_d * (qx - px)[pair]  # d x e < 0 on a facing edge
    t = start_x_edge.ravel()[flat][pair] / cross_d_e  # [m] along the ray to the edge line, >= 0
    distance = np.full(n_envs * n_rays, float(max_range))
    np.minimum.at(distance, slot, t)
    distance = distance.reshape(n_envs, n_rays)
    distance[inside] = 0.0
    return distance.astype(np.float32)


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
    kernel: str = "numba",
    supersample: int = 1,
) -> np.ndarray:
    """Ego-centred occupancy raster (N, H, W) uint8 (Sec. V-A): 1 where one of the cell's sample points
    lies inside a valid obstacle, else 0. Orientation as in :func:`bev_cell_centres`.

    ``supersample`` s: the sample points of a cell are the s x s points at ((i + 0.5) / s,
    (j + 0.5) / s) of the cell, i, j in 0 .. s - 1, spread evenly over it; s = 1 (the default) is the
    cell centre alone. With s > 1 a cell is 1 when the obstacles cover any of its points, an "any
    overlap" rule that sees thin obstacles: a band of width w always holds a point of a square lattice
    of spacing h = resolution / s when w >= h sqrt(2), so every obstacle at least
    ``resolution * sqrt(2) / s`` thick in every direction sets a cell whatever its yaw (the env uses
    s = 3 with 0.5 m cells: 0.236 m, below its 0.3 m walls). The sample points are the cell centres
    of the raster (s H, s W) at resolution / s, so that fine raster is filled as below and each s x s
    block of it is OR-reduced into one cell (cost about s times the columns crossed and s^2 times
    the running sums, no per-point test). A point exactly on an edge is decided by the half-open rule
    of scan-line filling (inside on the top and left edges as the raster is drawn, outside on the
    bottom and right ones), which differs from shapely's closed test only on that measure-zero set.

    Scan-line fill with winding numbers, no per-cell polygon test: in raster coordinates (row,
    column) every edge crosses the vertical lines through the cell centres of the columns it spans,
    once each. At each crossing it adds +1 (an edge on the quad's upper side) or -1 (lower side) to
    the first cell centre at or below the crossing, in a per-column difference array; the running sum
    down the column is then the number of obstacles covering the cell. Only edges with the columns
    they span are visited, so the work grows with the obstacles' extent in the raster, not with
    H x W x M; the running sum is one vector addition per raster row over all envs at once.
    ``kernel``: "numba" (default) runs the same fill as a compiled loop, "numpy" as the array
    program; the rasters are identical.
    """
    _check_kernel(kernel)
    poses = _as_poses(poses)
    height, width = _check_raster(shape, resolution)
    if isinstance(supersample, bool) or not (isinstance(supersample, int | np.integer) and supersample >= 1):
        raise ValueError(
            f"supersample is {supersample!r}; expected an integer >= 1 (sample points per cell side)"
        )
    s = int(supersample)
    n_envs = poses.shape[0]
    obstacles, mask = _scene_obstacles(obstacles, mask, n_envs)
    fine_resolution = float(resolution) / s  # [m] between sample points; exactly ``resolution`` at s = 1
    if kernel == "numba":
        if not np.isfinite(origin_offset):
            raise ValueError(f"origin_offset is {origin_offset!r}; expected a finite distance [m]")
        theta = poses[:, 2]
        raster = np.empty((n_envs, height, width), dtype=np.uint8)
        _k_bev(
            poses[:, 0],
            poses[:, 1],
            np.cos(theta),
            np.sin(theta),
            float(origin_offset),
            obstacles,
            mask,
            fine_resolution,
            s,
            raster,
        )
        return raster
    fine = _rasterize_bev_numpy(poses, obstacles, mask, height * s, width * s, fine_resolution, origin_offset)
    if s == 1:
        return fine
    rows = fine[:, 0::s].copy()  # OR over each cell's s fine rows, then its s columns (strided ORs
    for i in range(1, s):  # are ~100x faster than a max over axes (2, 4) of a reshaped view)
        rows |= fine[:, i::s]
    raster = rows[:, :, 0::s].copy()
    for j in range(1, s):
        raster |= rows[:, :, j::s]
    return raster


def _rasterize_bev_numpy(
    poses: np.ndarray,
    obstacles: np.ndarray,
    mask: np.ndarray,
    height: int,
    width: int,
    resolution: float,
    origin_offset: float,
) -> np.ndarray:
    """The array program of :func:`rasterize_bev` at one sample point per cell (its centre), (N, H, W)
    uint8; checked inputs. :func:`rasterize_bev` calls it on the fine raster of its sample points."""
    n_envs = poses.shape[0]
    n_obstacles = obstacles.shape[1]
    origins = _sensor_origins(poses, origin_offset)
    cos, sin = np.cos(poses[:, 2])[:, None, None], np.sin(poses[:, 2])[:, None, None]
    rel_x = obstacles[..., 0] - origins[:, 0, None, None]  # (N, M, 4) [m]
    rel_y = obstacles[..., 1] - origins[:, 1, None, None]
    # continuous raster coordinates of the vertices: cell centres sit at integers
    rows = (height - 1) / 2 - (rel_x * cos + rel_y * sin) / resolution  # forward is up
    cols = (width - 1) / 2 - (rel_y * cos - rel_x * sin) / resolution  # left is left
    # (row, column) = -(forward, left) / resolution + const is a half-turn of the world frame, so a
    # counter-clockwise obstacle stays counter-clockwise; its edges running leftwards (c1 < c0) are its
    # upper side: entering, +1. Clockwise obstacles swap the signs, zero-area ones add nothing.
    orientation = np.sign(_signed_area(obstacles))  # (N, M)
    in_view = (mask & (_max4(rows) >= 0) & (_min4(rows) <= height - 1)).repeat(
        4
    )  # above the view: +1 and -1 cancel
    r0, c0 = rows.reshape(-1), cols.reshape(-1)  # edge k of quad q starts at vertex 4 q + k
    r1 = rows[..., _NEXT].reshape(-1)
    c1 = cols[..., _NEXT].reshape(-1)
    # columns j with min(c0, c1) <= j < max(c0, c1): half-open, so a shared vertex is crossed once
    first = np.maximum(np.ceil(np.minimum(c0, c1)), 0)
    last = np.minimum(np.ceil(np.maximum(c0, c1)) - 1, width - 1)
    # An edge wholly below the raster would only mark the spare row H: skip it. (One wholly above still
    # counts: its +1 or -1 at row 0 carries its obstacle's cover into the view.)
    in_view &= np.minimum(r0, r1) <= height - 1
    count = np.where(in_view, last - first + 1, 0).clip(min=0).astype(np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (r1 - r0) / (c1 - c0)  # rows per column; only edges with c1 != c0 have entries
    live = np.flatnonzero(count)  # edges with at least one crossing
    count = count[live]
    env = live // (4 * n_obstacles)
    start = np.cumsum(count) - count  # running index of each edge's first entry
    # Per edge, what its entries need, repeated once per entry in one pass. Entry k of an edge (k a
    # running index over all entries, j = k - start its index along the edge) lies in column
    # first + j, crosses that column's centre line at row r_first + j slope, and lands in cell
    # row (N W) + (env W + first - start) + k of the (row, env, column) difference array with
    # weight +1 (upper edge) or -1 (lower edge). Counting rows from the edge's own first column keeps
    # the product small: j slope is bounded by the edge's row extent, even for a nearly vertical edge.
    weight = (-np.sign(c1 - c0) * orientation.repeat(4))[live]
    first, slope = first[live], slope[live]
    r_first = r0[live] + (first - c0[live]) * slope  # row of the crossing in the edge's first column
    table = np.stack([r_first, slope, start, env * width + first - start, weight], -1)
    r_first, slope, start, base, weight = np.repeat(table, count, axis=0).T
    k = np.arange(r_first.size, dtype=np.float64)
    cell = k - start  # in place from here: one T-sized buffer instead of a fresh one per operation
    cell *= slope
    cell += r_first
    np.ceil(cell, out=cell)
    np.clip(cell, 0, height, out=cell)  # first cell centre at or below the crossing
    cell *= n_envs * width
    cell += base
    cell += k
    marks = np.zeros((height + 1) * n_envs * width, dtype=np.int16)
    np.add.at(marks, cell.astype(np.int64), weight.astype(np.int16))
    marks = marks.reshape(height + 1, n_envs, width)
    if n_envs * width <= 2048:  # few envs: one cumulative sum beats a Python loop over the rows
        winding = np.cumsum(marks[:height], axis=0, dtype=np.int16)
        return np.ascontiguousarray((winding > 0).transpose(1, 0, 2)).view(np.uint8)
    raster = np.empty((n_envs, height, width), dtype=np.uint8)
    covered = raster.view(bool)
    winding = marks[0].copy()
    np.greater(winding, 0, out=covered[:, 0])
    for row_index in range(1, height):  # running sum down the columns: one (N, W) addition per row
        winding += marks[row_index]
        np.greater(winding, 0, out=covered[:, row_index])
    return raster


# --- compiled kernels (numba) ---------------------------------------------------------------------
#
# Why: at N = 1 the array programs above spend ~100-130 us each (lidar, raster, sub-step collision)
# in numpy's per-call overhead on arrays of a few dozen entries, and the single env must step in
# 0.5 ms (issue 4). The kernels are the same formulas evaluated in the same order, as scalar loops
# over (env, obstacle, edge) or (env, pose, obstacle), and they beat the array programs on a batch
# too (benchmarks/geometry.py prints both), so they serve every N. Trigonometry of the headings and
# ray angles comes from numpy in the callers, so that both versions see identical inputs: they agree
# bit for bit (tests/test_geometry.py compares them on random cases). ``kernel="numpy"`` selects the
# array programs. Compiled on first use and cached next to this file (``cache=True``).

KERNELS = ("numba", "numpy")
"""implementations of :func:`cast_lidar`, :func:`rasterize_bev`, :func:`poses_collide`"""


def _check_kernel(kernel: str) -> None:
    if kernel not in KERNELS:
        raise ValueError(f"kernel is {kernel!r}; expected one of {KERNELS}")


@njit(cache=True)
def _k_signed_area(q):
    """:func:`_signed_area` of one quad (4, 2)."""
    return 0.5 * ((q[2, 0] - q[0, 0]) * (q[3, 1] - q[1, 1]) - (q[2, 1] - q[0, 1]) * (q[3, 0] - q[1, 0]))


@njit(cache=True)
def _k_min4(a, b, c, d):
    return min(min(a, b), min(c, d))


@njit(cache=True)
def _k_max4(a, b, c, d):
    return max(max(a, b), max(c, d))


@njit(cache=True)
def _k_lidar(x, y, vertex_angle, theta, cos_h, sin_h, obstacles, mask, cos_r, sin_r, max_range, out):
    """:func:`cast_lidar`'s array program as loops over (env, obstacle, facing edge, ray): vertices
    (N, M, 4) relative to the sensor and their directions ``arctan2(y, x)``, headings theta (N,) with
    cos / sin, cos / sin of the ray angles (R,); writes the distances (N, R) float64 into ``out``."""
    n_envs, n_obstacles = mask.shape
    n_rays = cos_r.shape[0]
    step = 2 * np.pi / n_rays  # [rad] between rays
    two_pi = 2 * np.pi
    cross = np.empty(4)
    cos_d, sin_d = np.empty(n_rays), np.empty(n_rays)
    for n in range(n_envs):
        for j in range(n_rays):
            out[n, j] = max_range
            # ray directions by the angle-sum formulas, once per env (the same products as per pair)
            cos_d[j] = cos_h[n] * cos_r[j] - sin_h[n] * sin_r[j]
            sin_d[j] = sin_h[n] * cos_r[j] + cos_h[n] * sin_r[j]
        inside = False
        for m in range(n_obstacles):
            if not mask[n, m]:
                continue
            xs, ys = x[n, m], y[n, m]
            # out of range first: such an obstacle can neither hold the sensor (its box would be at
            # distance 0) nor meet a ray within range, so neither its edges nor its directions matter
            gap_x = max(max(_k_min4(xs[0], xs[1], xs[2], xs[3]), -_k_max4(xs[0], xs[1], xs[2], xs[3])), 0.0)
            gap_y = max(max(_k_min4(ys[0], ys[1], ys[2], ys[3]), -_k_max4(ys[0], ys[1], ys[2], ys[3])), 0.0)
            if not gap_x**2 + gap_y**2 <= max_range**2:
                continue
            area = _k_signed_area(obstacles[n, m])
            orientation = -1.0 if area < 0 else 1.0  # as if counter-clockwise
            left = True
            for k in range(4):
                k1 = (k + 1) % 4
                cross[k] = orientation * (xs[k] * ys[k1] - ys[k] * xs[k1])  # p x q
                left = left and cross[k] >= 0
            if left and area != 0:
                inside = True  # every reading is 0: the other obstacles cannot change that
                break
            for k in range(4):
                if not cross[k] < 0:  # facing: the sensor strictly right of the edge line
                    continue
                k1 = (k + 1) % 4
                a, b = (k, k1) if orientation > 0 else (k1, k)  # the edge from p = a to q = b
                angle_q = vertex_angle[n, m, b]
                from_q = np.mod(angle_q - theta[n], two_pi) / step
                span = np.mod(vertex_angle[n, m, a] - angle_q, two_pi) / step
                first = np.ceil(from_q - 1e-9)
                count = int(max(np.floor(from_q + span + 1e-9) - first + 1, 0.0))
                ex, ey = xs[b] - xs[a], ys[b] - ys[a]
                for i in range(count):
                    ray = int(first + i) % n_rays
                    t = cross[k] / (cos_d[ray] * ey - sin_d[ray] * ex)  # [m] along the ray to the edge line
                    if t < out[n, ray]:
                        out[n, ray] = t
        if inside:
            for j in range(n_rays):
                out[n, j] = 0.0


@njit(cache=True)
def _k_bev(x0, y0, cos_h, sin_h, offset, obstacles, mask, resolution, supersample, out):
    """:func:`_rasterize_bev_numpy` as loops (same vertex coordinates, crossings and winding sums) on
    the fine raster (s H, s W) of the sample points, ``resolution`` its spacing; writes the raster
    (N, H, W) uint8 into ``out``, each s x s block of the fine one OR-reduced into a cell. One
    per-column difference array per env. At s = 1 the running sum goes down each column; at s > 1 it
    goes row by row over all fine columns at once (vectorisable, measured 3x faster than per column
    there), the OR over a cell's s fine rows taken before the one over its s columns."""
    n_envs, n_obstacles = mask.shape
    s = supersample
    height, width = out.shape[1] * s, out.shape[2] * s  # the fine raster
    rows = np.empty(5)
    cols = np.empty(5)
    marks = np.zeros((height + 1, width), dtype=np.int16)
    winding = np.zeros(width, dtype=np.int16)
    covered = np.zeros(width, dtype=np.uint8)  # per fine column: a sample of the current cell row inside
    for n in range(n_envs):
        marks[:] = 0
        ox = x0[n] + offset * cos_h[n]
        oy = y0[n] + offset * sin_h[n]
        cos, sin = cos_h[n], sin_h[n]
        for m in range(n_obstacles):
            if not mask[n, m]:
                continue
            quad = obstacles[n, m]
            for k in range(4):
                rel_x, rel_y = quad[k, 0] - ox, quad[k, 1] - oy
                rows[k] = (height - 1) / 2 - (rel_x * cos + rel_y * sin) / resolution
                cols[k] = (width - 1) / 2 - (rel_y * cos - rel_x * sin) / resolution
            rows[4], cols[4] = rows[0], cols[0]
            if not (_k_max4(rows[0], rows[1], rows[2], rows[3]) >= 0):
                continue
            if not (_k_min4(rows[0], rows[1], rows[2], rows[3]) <= height - 1):
                continue
            orientation = np.sign(_k_signed_area(quad))
            for k in range(4):
                r0, c0, r1, c1 = rows[k], cols[k], rows[k + 1], cols[k + 1]
                if not (min(r0, r1) <= height - 1):
                    continue
                first = max(np.ceil(min(c0, c1)), 0.0)
                last = min(np.ceil(max(c0, c1)) - 1, width - 1)
                count = int(max(last - first + 1, 0.0))
                if count == 0:
                    continue
                slope = (r1 - r0) / (c1 - c0)  # rows per column
                weight = np.int16(-np.sign(c1 - c0) * orientation)
                r_first = r0 + (first - c0) * slope
                col = int(first)
                for j in range(count):
                    cell = min(max(np.ceil(j * slope + r_first), 0.0), float(height))
                    marks[int(cell), col + j] += weight
        if s == 1:  # the cells are the samples: one running sum down each column
            for c in range(width):
                running = np.int16(0)
                for r in range(height):
                    running += marks[r, c]
                    out[n, r, c] = 1 if running > 0 else 0
            continue
        winding[:] = 0
        for row in range(out.shape[1]):
            covered[:] = 0
            for i in range(row * s, row * s + s):
                for c in range(width):
                    winding[c] += marks[i, c]
                    covered[c] |= winding[c] > 0
            for column in range(out.shape[2]):
                hit = np.uint8(0)
                for c in range(column * s, column * s + s):
                    hit |= covered[c]
                out[n, row, column] = hit


@njit(cache=True)
def _k_poses_collide(x, y, cos_t, sin_t, centre_offset, half_length, half_width, obstacles, mask, out):
    """:func:`poses_collide` as loops: rear axles x, y (N, P) with heading cos / sin (N, P); the bounding
    test, then the rectangle-vs-quad separating-axis test of :func:`_rectangles_hit_quads` on the 4
    edge normals of each obstacle; writes bool (N, P) into ``out``. Per env, only the obstacles whose box
    meets the box around all its footprints are tabulated and visited (the others fail every pose's
    bounding test anyway), so a big map's far obstacles cost one box test per env, not one per pose."""
    n_envs, n_poses = x.shape
    n_obstacles = mask.shape[1]
    tol = TOUCH_TOLERANCE
    table = np.empty((n_obstacles, 20))  # per obstacle: box (4), normals x (4), y (4), low (4), high (4)
    near = np.empty(n_obstacles, dtype=np.int64)  # env n's obstacles that meet the box of all its poses
    for n in range(n_envs):
        # the box around all of env n's footprints: an obstacle outside it passes no pose's box test
        bx0, by0, bx1, by1 = np.inf, np.inf, -np.inf, -np.inf
        for i in range(n_poses):
            cos, sin = cos_t[n, i], sin_t[n, i]
            cx, cy = x[n, i] + centre_offset * cos, y[n, i] + centre_offset * sin
            reach_x = half_length * abs(cos) + half_width * abs(sin)
            reach_y = half_length * abs(sin) + half_width * abs(cos)
            bx0, by0 = min(bx0, cx - reach_x), min(by0, cy - reach_y)
            bx1, by1 = max(bx1, cx + reach_x), max(by1, cy + reach_y)
        n_near = 0
        for m in range(n_obstacles):
            if not mask[n, m]:
                continue
            q = obstacles[n, m]
            table[m, 0] = _k_min4(q[0, 0], q[1, 0], q[2, 0], q[3, 0])
            table[m, 1] = _k_min4(q[0, 1], q[1, 1], q[2, 1], q[3, 1])
            table[m, 2] = _k_max4(q[0, 0], q[1, 0], q[2, 0], q[3, 0])
            table[m, 3] = _k_max4(q[0, 1], q[1, 1], q[2, 1], q[3, 1])
            if not (
                bx0 <= table[m, 2] + tol
                and table[m, 0] <= bx1 + tol
                and by0 <= table[m, 3] + tol
                and table[m, 1] <= by1 + tol
            ):
                continue
            near[n_near] = m
            n_near += 1
            for k in range(4):
                ex = q[(k + 1) % 4, 0] - q[k, 0]
                ey = q[(k + 1) % 4, 1] - q[k, 1]
                length = np.sqrt(ex * ex + ey * ey)
                if length == 0:
                    length = 1.0
                nx, ny = ey / length, -ex / length
                low = high = nx * q[0, 0] + ny * q[0, 1]
                for v in range(1, 4):
                    p = nx * q[v, 0] + ny * q[v, 1]
                    low, high = min(low, p), max(high, p)
                table[m, 4 + k], table[m, 8 + k], table[m, 12 + k], table[m, 16 + k] = nx, ny, low, high
        for i in range(n_poses):
            cos, sin = cos_t[n, i], sin_t[n, i]
            cx, cy = x[n, i] + centre_offset * cos, y[n, i] + centre_offset * sin
            reach_x = half_length * abs(cos) + half_width * abs(sin)
            reach_y = half_length * abs(sin) + half_width * abs(cos)
            fx0, fy0, fx1, fy1 = cx - reach_x, cy - reach_y, cx + reach_x, cy + reach_y
            hit = False
            for j in range(n_near):
                m = near[j]
                if not (
                    fx0 <= table[m, 2] + tol
                    and table[m, 0] <= fx1 + tol
                    and fy0 <= table[m, 3] + tol
                    and table[m, 1] <= fy1 + tol
                ):
                    continue
                separated = False
                for k in range(4):  # the obstacle's own axes
                    nx, ny = table[m, 4 + k], table[m, 8 + k]
                    mid = cx * nx + cy * ny
                    reach = half_length * abs(cos * nx + sin * ny) + half_width * abs(cos * ny - sin * nx)
                    if mid - reach - table[m, 16 + k] > tol or table[m, 12 + k] - mid - reach > tol:
                        separated = True
                        break
                if separated:
                    continue
                q = obstacles[n, m]
                for axis in range(2):  # the car's heading and its normal
                    if axis == 0:
                        ax, ay, half = cos, sin, half_length
                    else:
                        ax, ay, half = sin, -cos, half_width
                    p0 = ax * q[0, 0] + ay * q[0, 1]
                    p1 = ax * q[1, 0] + ay * q[1, 1]
                    p2 = ax * q[2, 0] + ay * q[2, 1]
                    p3 = ax * q[3, 0] + ay * q[3, 1]
                    centre = ax * cx + ay * cy
                    if (
                        _k_min4(p0, p1, p2, p3) - centre - half > tol
                        or centre - half - _k_max4(p0, p1, p2, p3) > tol
                    ):
                        separated = True
                        break
                if not separated:
                    hit = True
                    break
            out[n, i] = hit
