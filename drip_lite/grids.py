"""Scenes from 2-D occupancy grids: the paper's real-world case study (Sec. V, "Planning Case Study on
Real-World Parking Scenarios"), on maps that did not come from the generator.

The paper projects LiDAR point clouds "into a two-dimensional occupancy grid as the planner input" and
plans on three underground-garage scenarios (Table V in the PDF, label tab:real_world_scenarios). This
module turns such a grid into a :class:`drip_lite.scenes.Scene` that the env's collision test, lidar and
BEV understand, and back: :func:`load_grid` reads one metadata file (``data/grids/NAME.json``, format
below), :func:`grid_to_scene` does the same from arrays, :func:`draw_grid` draws results in the map's own
frame. data/grids/README.md describes the three shipped grids (synthetic, not LiDAR captures);
notebooks/09_grid_maps.ipynb plans on them (the paper's real-world table,
:func:`drip_lite.results.evaluate_on_grids`). This module loads maps; it runs no episodes.

Grid conventions (after ROS ``map_server``, so that a map saved by a ROS stack loads as it is):

* the grid is an image: row 0 is the *top* of the map (largest y), column 0 its left edge (smallest x);
  cell (r, c) covers grid-local x in [c, c + 1] * resolution, y in [H - 1 - r, H - r] * resolution [m].
  A ``nav_msgs/OccupancyGrid``'s ``data`` reshaped to (height, width) has row 0 at the bottom: flip it
  (``np.flipud``) before saving it as ``.npy``;
* ``origin = (x, y, yaw)`` is the map-frame pose of the grid's lower-left corner [m, m, rad];
* a PNG pixel of luminance p in [0, 1] (the mean of R, G, B; alpha ignored) has occupancy 1 - p (or p
  with ``negate``): occupied above ``occupied_thresh`` (0.65), free below ``free_thresh`` (0.196), unknown
  in between; ROS's ``map_saver`` writes 0 (occupied), 254 (free), 205 (unknown). A ``.npy`` array is
  bool (True = occupied) or integers in OccupancyGrid's range: -1 unknown, 0..100 occupancy percent,
  thresholded the same way;
* unknown cells count as occupied (``unknown: "occupied"``, the safe reading of a cell nobody has seen)
  or as free (``unknown: "free"``).

Obstacles. Every occupied cell must be an obstacle, and the env's cost grows with the number of
obstacles near the car (the kernels cull far ones by bounding boxes, and on a big map each env row keeps
only the obstacles within reach, ``EnvConfig.obstacle_window``; benchmarks/grids.py measures it), so
cells are merged into few axis-aligned rectangles by :func:`merge_cells`: a greedy cover whose
rectangles may overlap (their union is exactly the occupied cells), which needs fewer pieces than the
row-run partition merged vertically (benchmarks/grids.py prints both counts).

Frames. The env requires the scene frame of environment.md ("The scene frame": the slot is
[x0, x1] x [0, depth] with its mouth towards +y). A map whose slot is rotated is moved rigidly into that
frame (:class:`GridTransform`, kept on the :class:`GridScene`): the midpoint of the slot's back edge
becomes the origin and the slot's mouth direction becomes +y. When the grid's axes end up at an angle
that is not a multiple of 90 deg in the scene frame, the scene's map rectangle is the bounding box of the
rotated grid and four border walls (``GridScene.scene.obstacles[n_cell_obstacles:]``) fill what lies
outside the grid: leaving the grid then ends an episode as a collision rather than ``out_of_bounds``. A
mouth heading or origin yaw within :data:`QUARTER_TURN_SNAP` of a multiple of 90 deg is taken as exactly
that multiple, so a file's 1.5708 keeps an axis-aligned map axis-aligned.

Metadata file (JSON; numbers must be JSON numbers; unknown fields are refused so that a typo is seen)::

    {"grid_schema_version": 1,
     "name": "garage_bay",                        # optional, default: the file's stem
     "image": "garage_bay.png",                    # .png or .npy, relative to this file
     "resolution": 0.1,                            # [m / cell]
     "origin": [0.0, 0.0, 0.0],                    # optional: map pose of the lower-left corner
     "negate": false, "occupied_thresh": 0.65, "free_thresh": 0.196,   # optional (ROS defaults)
     "unknown": "occupied",                        # optional: "occupied" | "free"
     "kind": "bay",                                # "bay" | "parallel"
     "level": "medium",                            # optional: default from the slot's narrowness
     "slot": {"centre": [10.9, 2.95],              # map frame [m]
              "mouth_heading": 1.5708,             # [rad] direction out of the slot into the aisle
              "width": 2.6,                        # [m] along the mouth (a parallel slot's length)
              "depth": 5.3},                       # [m] mouth to back edge
     "start": [3.5, 8.6, 0.0],                     # rear-axle pose in the map frame [m, m, rad]
     "description": "...", "synthetic": "...",     # optional free text
     "witness": {...}}                             # optional: a recorded plan that parks

The goal is the car centred in the slot with the kind's heading (``scenes.GOAL_HEADINGS``: a bay is
reversed into, so the car ends facing the mouth; a parallel car faces along the kerb, +x of the scene
frame, i.e. mouth_heading - 90 deg in the map frame).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drip_lite import geometry
from drip_lite.env import ParkingEnv
from drip_lite.files import atomic_write
from drip_lite.scenes import GOAL_HEADINGS, KINDS, LEVEL_NAMES, LEVELS, Scene, goal_in_slot
from drip_lite.vehicle import PAPER_SUV, Vehicle, wrap_angle

GRID_SCHEMA_VERSION = 1
"""version of the metadata layout; :func:`load_grid` refuses any other"""

OCCUPIED_THRESH = 0.65
"""occupancy above this is occupied (ROS map_server's default)"""
FREE_THRESH = 0.196
"""occupancy below this is free (ROS map_server's default); in between is unknown"""

PNG_OCCUPIED, PNG_UNKNOWN, PNG_FREE = 0, 205, 254
"""grey values ROS's map_saver writes, and :func:`save_grid` too"""

QUARTER_TURN_SNAP = 1e-4
"""[rad] a mouth heading or origin yaw this close to a multiple of 90 deg is taken as exactly that
multiple (so that 1.5708 in a file means pi/2 and an axis-aligned map stays axis-aligned; at 40 m from
the pivot the difference is 4 mm)"""

BORDER_THICKNESS = 50.0
"""[m] of the border walls around a grid that sits at an angle in the scene frame (module docstring)"""

_FIELDS = {
    "grid_schema_version",
    "name",
    "image",
    "resolution",
    "origin",
    "negate",
    "occupied_thresh",
    "free_thresh",
    "unknown",
    "kind",
    "level",
    "slot",
    "start",
    "description",
    "witness",
    "synthetic",
}
_SLOT_FIELDS = ("centre", "mouth_heading", "width", "depth")


# ------------------------------------------------------------------------------------------- occupancy


def occupancy_from_image(
    values: np.ndarray,
    negate: bool = False,
    occupied_thresh: float = OCCUPIED_THRESH,
    free_thresh: float = FREE_THRESH,
    unknown: str = "occupied",
    source: str = "image",
) -> np.ndarray:
    """(H, W) bool occupied cells of an image as ``matplotlib.image.imread`` returns it: (H, W) grey or
    (H, W, 3 | 4) colour in [0, 1] (the mean of R, G, B; alpha ignored). Occupancy is 1 - value (value
    with ``negate``), thresholded as ROS map_server does (module docstring)."""
    a = np.asarray(values)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[..., :3].mean(axis=2)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(
            f"{source} has shape {np.shape(values)}; expected a 2-D grey image (rows, columns) or a colour "
            "image (rows, columns, 3 or 4)"
        )
    if a.dtype.kind not in "fu":
        raise ValueError(
            f"{source} has dtype {a.dtype}; expected grey values (float in [0, 1] or unsigned integers)"
        )
    a = a / float(np.iinfo(a.dtype).max) if a.dtype.kind == "u" else a.astype(np.float64)  # 8 or 16 bit
    if not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 1:
        raise ValueError(f"{source}: grey values outside [0, 1]; expected an image as imread returns it")
    occupancy = a if negate else 1.0 - a
    return _threshold(occupancy, occupied_thresh, free_thresh, unknown, source)


def occupancy_from_array(
    a: np.ndarray, source: str = "occupancy", unknown: str = "occupied", **thresh
) -> np.ndarray:
    """(H, W) bool occupied cells of an array: bool (True = occupied) or integers in
    ``nav_msgs/OccupancyGrid``'s range (-1 unknown, 0..100 occupancy percent), thresholded like a PNG
    (``occupied_thresh``, ``free_thresh``). Anything else raises a ValueError saying what was expected."""
    a = np.asarray(a)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(
            f"{source} has shape {a.shape}; expected a 2-D array (rows, columns) with at least one cell"
        )
    if a.dtype == np.bool_:
        return a.copy()
    if a.dtype.kind not in "iu":
        raise ValueError(
            f"{source} has dtype {a.dtype}; expected bool (True = occupied) or integers -1 (unknown) and "
            "0..100 (occupancy percent, as nav_msgs/OccupancyGrid); save a grey image as PNG instead"
        )
    bad = (a < -1) | (a > 100)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(
            f"{source}: {int(bad.sum())} cells outside -1..100, e.g. row {r}, column {c} = {a[r, c]}; "
            "expected -1 (unknown) or 0..100 (occupancy percent)"
        )
    occupancy = np.where(a < 0, np.nan, a / 100.0)
    return _threshold(occupancy, unknown=unknown, source=source, **thresh)


def _threshold(
    occupancy: np.ndarray,
    occupied_thresh: float = OCCUPIED_THRESH,
    free_thresh: float = FREE_THRESH,
    unknown: str = "occupied",
    source: str = "grid",
) -> np.ndarray:
    """occupied (> occupied_thresh), free (< free_thresh), unknown (between, or NaN) -> bool occupied."""
    if not (0.0 <= free_thresh <= occupied_thresh <= 1.0):
        raise ValueError(
            f"{source}: free_thresh {free_thresh!r} and occupied_thresh {occupied_thresh!r}; expected "
            "0 <= free_thresh <= occupied_thresh <= 1"
        )
    if unknown not in ("occupied", "free"):
        raise ValueError(f"{source}: field 'unknown' is {unknown!r}; expected 'occupied' or 'free'")
    with np.errstate(invalid="ignore"):
        occupied = occupancy > occupied_thresh
        free = occupancy < free_thresh
    return occupied | (~free & ~occupied) if unknown == "occupied" else occupied


def read_occupancy(path: str | os.PathLike, **kwargs) -> np.ndarray:
    """(H, W) bool occupied cells of a ``.png`` (``matplotlib.image.imread``, :func:`occupancy_from_image`)
    or ``.npy`` file (:func:`occupancy_from_array`); kwargs: negate, occupied_thresh, free_thresh, unknown."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"grid image {path} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".png":
        import matplotlib.image

        try:
            image = matplotlib.image.imread(path)
        except (OSError, SyntaxError, ValueError) as e:  # PIL: truncated (OSError), not a PNG (SyntaxError)
            raise ValueError(f"grid image {path}: not a readable PNG file ({e})") from None
        return occupancy_from_image(image, source=str(path), **kwargs)
    if suffix == ".npy":
        kwargs.pop("negate", None)
        return occupancy_from_array(np.load(path, allow_pickle=False), source=str(path), **kwargs)
    raise ValueError(f"grid image {path}: suffix {path.suffix!r}; expected .png or .npy")


# ------------------------------------------------------------------------------------------- merging


def merge_cells(occupied: np.ndarray, method: str = "cover") -> np.ndarray:
    """Axis-aligned rectangles (K, 4) int64 ``(row0, col0, row1, col1)``, half-open cell ranges, whose
    union is exactly the occupied cells of ``occupied`` (H, W) bool.

    ``method="cover"`` (default): greedy cover. The first uncovered cell in raster order seeds a
    rectangle that grows right / down / left / up (and, as a second try, down / right / up / left) while
    every cell it spans is occupied, through already covered cells too; the try that covers more new
    cells is kept. Rectangles that others cover entirely are dropped at the end, smallest first.
    Rectangles may overlap. ``method="runs"``: the classic partition, each row cut into runs of
    occupied cells and equal runs of consecutive rows merged vertically (no overlaps, more pieces).
    """
    occ = np.asarray(occupied, dtype=bool)
    if occ.ndim != 2:
        raise ValueError(f"occupied has shape {occ.shape}; expected (rows, columns) bool")
    if method == "runs":
        return _row_run_rectangles(occ)
    if method != "cover":
        raise ValueError(f"method is {method!r}; expected 'cover' or 'runs'")
    H, W = occ.shape
    cols, rows = np.arange(W), np.arange(H)[:, None]
    # per cell, the half-open extent of its run of occupied cells along the row and along the column
    right_end = np.minimum.accumulate(np.where(occ, W, cols)[:, ::-1], axis=1)[:, ::-1]
    left_start = np.maximum.accumulate(np.where(occ, -1, cols), axis=1) + 1
    down_end = np.minimum.accumulate(np.where(occ, H, rows)[::-1], axis=0)[::-1]
    up_start = np.maximum.accumulate(np.where(occ, -1, rows), axis=0) + 1

    def grow(r: int, c: int, order: str) -> tuple[int, int, int, int]:
        r0, c0, r1, c1 = r, c, r + 1, c + 1
        changed = True
        while changed:
            before = (r0, c0, r1, c1)
            for d in order:
                if d == "R":
                    c1 = int(right_end[r0:r1, c0].min())
                elif d == "L":
                    c0 = int(left_start[r0:r1, c1 - 1].max())
                elif d == "D":
                    r1 = int(down_end[r0, c0:c1].min())
                else:
                    r0 = int(up_start[r1 - 1, c0:c1].max())
            changed = (r0, c0, r1, c1) != before
        return r0, c0, r1, c1

    uncovered = occ.copy()
    flat = uncovered.reshape(-1)  # a view: clearing a rectangle of ``uncovered`` clears it here
    rects: list[tuple[int, int, int, int]] = []
    p = 0
    while p < flat.size:
        p += int(flat[p:].argmax())
        if not flat[p]:
            break
        r, c = divmod(p, W)
        best, best_gain = None, -1
        for order in ("RDLU", "DRUL"):
            r0, c0, r1, c1 = grow(r, c, order)
            gain = int(uncovered[r0:r1, c0:c1].sum())
            if gain > best_gain:
                best, best_gain = (r0, c0, r1, c1), gain
        r0, c0, r1, c1 = best
        uncovered[r0:r1, c0:c1] = False
        rects.append(best)
    if not rects:
        return np.zeros((0, 4), dtype=np.int64)
    out = np.array(rects, dtype=np.int64)
    # drop rectangles that the others cover entirely, smallest first
    count = np.zeros((H, W), dtype=np.int32)
    for r0, c0, r1, c1 in out:
        count[r0:r1, c0:c1] += 1
    keep = np.ones(len(out), dtype=bool)
    area = (out[:, 2] - out[:, 0]) * (out[:, 3] - out[:, 1])
    for i in np.argsort(area, kind="stable"):
        r0, c0, r1, c1 = out[i]
        if count[r0:r1, c0:c1].min() >= 2:
            count[r0:r1, c0:c1] -= 1
            keep[i] = False
    return out[keep]


def _row_run_rectangles(occ: np.ndarray) -> np.ndarray:
    """The row-run partition of :func:`merge_cells` (``method="runs"``)."""
    H, W = occ.shape
    padded = np.zeros((H, W + 2), dtype=np.int8)
    padded[:, 1:-1] = occ
    edges = np.diff(padded, axis=1)
    rects: list[list[int]] = []
    open_: dict[tuple[int, int], int] = {}  # (col0, col1) -> index into rects of the rectangle still growing
    for r in range(H):
        starts = np.flatnonzero(edges[r] == 1)
        ends = np.flatnonzero(edges[r] == -1)
        now: dict[tuple[int, int], int] = {}
        for c0, c1 in zip(starts.tolist(), ends.tolist(), strict=True):
            i = open_.get((c0, c1))
            if i is None:
                rects.append([r, c0, r + 1, c1])
                i = len(rects) - 1
            else:
                rects[i][2] = r + 1
            now[(c0, c1)] = i
        open_ = now
    return np.array(rects, dtype=np.int64).reshape(-1, 4)


# ------------------------------------------------------------------------------------------- frames


def _rotation(angle: float) -> np.ndarray:
    """2 x 2 rotation matrix; exact 0 / +-1 entries when ``angle`` is a multiple of pi/2 (within 1e-12),
    so an axis-aligned map stays exactly axis-aligned."""
    quarter = angle / (math.pi / 2)
    k = round(quarter)
    if abs(quarter - k) < 1e-12:
        c, s = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[k % 4]
    else:
        c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _snap_quarter_turn(angle: float) -> float:
    """``angle`` [rad], or the multiple of pi/2 within :data:`QUARTER_TURN_SNAP` of it."""
    k = round(angle / (math.pi / 2))
    return k * (math.pi / 2) if abs(angle - k * (math.pi / 2)) <= QUARTER_TURN_SNAP else angle


def _is_quarter_turn(angle: float) -> bool:
    quarter = angle / (math.pi / 2)
    return abs(quarter - round(quarter)) < 1e-12


@dataclass(frozen=True)
class GridTransform:
    """The rigid motion from a grid's map frame to the env's scene frame (module docstring, "Frames"):
    ``p_scene = R(rotation) (p_map - pivot)``, headings ``theta_scene = theta_map + rotation``.

    ``pivot`` is the midpoint of the slot's back edge in the map frame [m]; ``rotation`` = pi/2 minus the
    slot's mouth heading [rad]. Every method takes arrays with any leading axes."""

    rotation: float
    """[rad] map frame -> scene frame"""
    pivot: tuple[float, float]
    """[m] map-frame point that becomes the scene origin"""

    def points_to_scene(self, points: np.ndarray) -> np.ndarray:
        """Map-frame points (..., 2) [m] in the scene frame."""
        p = np.asarray(points, dtype=np.float64) - np.asarray(self.pivot)
        return p @ _rotation(self.rotation).T

    def points_to_map(self, points: np.ndarray) -> np.ndarray:
        """Scene-frame points (..., 2) [m] in the map frame."""
        p = np.asarray(points, dtype=np.float64)
        return p @ _rotation(self.rotation) + np.asarray(self.pivot)

    def poses_to_scene(self, poses: np.ndarray) -> np.ndarray:
        """Map-frame rear-axle poses (..., 3) (x [m], y [m], theta [rad]) in the scene frame."""
        poses = np.asarray(poses, dtype=np.float64)
        xy = self.points_to_scene(poses[..., :2])
        return np.concatenate([xy, wrap_angle(poses[..., 2:3] + self.rotation)], axis=-1)

    def poses_to_map(self, poses: np.ndarray) -> np.ndarray:
        """Scene-frame poses (..., 3) (a trajectory, a start, a goal) back in the map frame."""
        poses = np.asarray(poses, dtype=np.float64)
        xy = self.points_to_map(poses[..., :2])
        return np.concatenate([xy, wrap_angle(poses[..., 2:3] - self.rotation)], axis=-1)


@dataclass(frozen=True)
class SlotSpec:
    """A slot in a grid's map frame: a ``width`` x ``depth`` rectangle centred on ``centre`` whose mouth
    (the edge into the aisle) faces ``mouth_heading``."""

    centre: tuple[float, float]
    """[m] map frame"""
    mouth_heading: float
    """[rad] direction from the slot out into the aisle, map frame"""
    width: float
    """[m] along the mouth edge (a parallel slot's length along the kerb)"""
    depth: float
    """[m] from the mouth to the back edge"""

    def corners(self) -> np.ndarray:
        """(4, 2) map-frame corners, counter-clockwise [m]."""
        u = np.array([math.cos(self.mouth_heading), math.sin(self.mouth_heading)])  # out of the slot
        v = np.array([u[1], -u[0]])  # along the mouth, to the right when looking out
        c = np.asarray(self.centre, dtype=np.float64)
        hw, hd = self.width / 2, self.depth / 2
        # back-left, back-right, mouth-right, mouth-left: counter-clockwise
        return np.array([c - hd * u - hw * v, c - hd * u + hw * v, c + hd * u + hw * v, c + hd * u - hw * v])


@dataclass(frozen=True, eq=False)
class GridScene:
    """A grid, the :class:`~drip_lite.scenes.Scene` built from it and the transform between their frames."""

    name: str
    scene: Scene
    """the env's scene (scene frame); ``obstacles[:n_cell_obstacles]`` cover the occupied cells"""
    transform: GridTransform
    """map frame <-> scene frame"""
    occupied: np.ndarray
    """(H, W) bool, row 0 at the top of the map (unknown cells resolved by the ``unknown`` rule)"""
    resolution: float
    """[m / cell]"""
    origin: tuple[float, float, float]
    """map-frame pose of the grid's lower-left corner [m, m, rad]"""
    slot: SlotSpec
    """the slot in the map frame"""
    rects: np.ndarray
    """(K, 4) int cell rectangles (row0, col0, row1, col1) of :func:`merge_cells`, one per cell obstacle"""
    meta: dict = field(default_factory=dict)
    """the metadata file's fields (empty for :func:`grid_to_scene` without one)"""

    @property
    def n_cell_obstacles(self) -> int:
        """obstacles that cover cells; the rest (0 or 4) are border walls (module docstring, "Frames")"""
        return len(self.rects)

    def cell_corners_local(self, rects: np.ndarray | None = None) -> np.ndarray:
        """(K, 4, 2) CCW corners of cell rectangles (default :attr:`rects`) in grid-local metres (origin
        the grid's lower-left corner, x along the columns, y up the image)."""
        rects = self.rects if rects is None else np.asarray(rects)
        return _rect_corners(rects, self.occupied.shape[0], self.resolution)

    def local_to_map(self, points: np.ndarray) -> np.ndarray:
        """Grid-local points (..., 2) [m] in the map frame (through :attr:`origin`)."""
        ox, oy, yaw = self.origin
        return np.asarray(points, dtype=np.float64) @ _rotation(yaw).T + np.array([ox, oy])

    def map_to_local(self, points: np.ndarray) -> np.ndarray:
        """Map-frame points (..., 2) [m] in grid-local metres."""
        ox, oy, yaw = self.origin
        return (np.asarray(points, dtype=np.float64) - np.array([ox, oy])) @ _rotation(yaw)


def _rect_corners(rects: np.ndarray, height: int, resolution: float) -> np.ndarray:
    """(K, 4, 2) CCW grid-local corners [m] of half-open cell rectangles (row0, col0, row1, col1)."""
    r0, c0, r1, c1 = (rects[:, i].astype(np.float64) for i in range(4))
    x0, x1 = c0 * resolution, c1 * resolution
    y0, y1 = (height - r1) * resolution, (height - r0) * resolution
    return np.stack(
        [np.stack([x0, y0], -1), np.stack([x1, y0], -1), np.stack([x1, y1], -1), np.stack([x0, y1], -1)], 1
    )


def level_of_slot(kind: str, width: float, vehicle: Vehicle = PAPER_SUV) -> str:
    """The level whose narrowness (``scenes.LEVELS``) a slot of ``width`` [m] along its mouth has: the
    free space beyond the car (width - W for a bay, width - L for a parallel slot) below hard's upper
    end is hard, below medium's upper end medium, anything wider normal."""
    extra = width - (vehicle.width if kind == "bay" else vehicle.length)
    for level in ("hard", "medium"):
        if extra < LEVELS[kind][level].slot_extra[1]:
            return level
    return "normal"


# ------------------------------------------------------------------------------------------- grid -> scene


def grid_to_scene(
    occupied: np.ndarray,
    resolution: float,
    kind: str,
    slot: SlotSpec,
    start: Sequence[float],
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    level: str | None = None,
    name: str = "grid",
    vehicle: Vehicle = PAPER_SUV,
    meta: dict | None = None,
) -> GridScene:
    """Build the env's scene from an occupancy grid (module docstring): ``occupied`` (H, W) as for
    :func:`occupancy_from_array` (bool, or OccupancyGrid integers), ``resolution`` [m / cell], the slot
    (:class:`SlotSpec`, map frame), the ``start`` rear-axle pose (map frame), the grid's ``origin``.

    Raises ValueError naming the grid, the problem and what was expected for: a wrong shape or dtype,
    resolution <= 0, an unknown kind or level, a slot too small for the car, a slot outside the map, a
    slot over occupied cells, a start footprint over occupied cells or outside the map, and anything
    :meth:`Scene.from_dict` refuses (the env's scene frame, footprints; drip_lite.scenes).
    """
    where = f"grid {name}"
    occ = occupancy_from_array(occupied, source=f"{where}: occupancy")
    resolution = _positive_number(resolution, f"{where}: resolution", "metres per cell")
    origin = _numbers(
        origin, f"{where}: origin", (2, 3), "[x, y] or [x, y, yaw] of the grid's lower-left corner"
    )
    origin = (origin[0], origin[1], _snap_quarter_turn(origin[2]) if len(origin) == 3 else 0.0)
    start = np.array(_numbers(start, f"{where}: start", (3,), "a rear-axle pose [x, y, theta]"))
    if kind not in KINDS:
        raise ValueError(f"{where}: kind is {kind!r}; expected one of {', '.join(KINDS)}")
    if not isinstance(slot, SlotSpec):
        raise TypeError(f"{where}: slot is a {type(slot).__name__}; expected a SlotSpec")
    cx, cy = _numbers(slot.centre, f"{where}: slot.centre", (2,), "[x, y] in the map frame")
    (mouth,) = _numbers([slot.mouth_heading], f"{where}: slot.mouth_heading", (1,), "an angle [rad]")
    mouth = _snap_quarter_turn(mouth)
    width = _positive_number(slot.width, f"{where}: slot.width", "metres")
    depth = _positive_number(slot.depth, f"{where}: slot.depth", "metres")
    slot = SlotSpec((cx, cy), mouth, width, depth)
    across, along = (vehicle.width, vehicle.length) if kind == "bay" else (vehicle.length, vehicle.width)
    if not (width > across and depth > along):
        raise ValueError(
            f"{where}: slot is {width:g} m wide and {depth:g} m deep; a {kind} slot for this car must be "
            f"wider than {across:g} m and deeper than {along:g} m"
        )
    level = level_of_slot(kind, width, vehicle) if level is None else level
    if level not in LEVEL_NAMES:
        raise ValueError(f"{where}: level is {level!r}; expected one of {', '.join(LEVEL_NAMES)}")

    H, W = occ.shape
    extent = (W * resolution, H * resolution)  # grid-local size [m]
    local_of = lambda pts: (np.asarray(pts) - np.array(origin[:2])) @ _rotation(origin[2])  # noqa: E731
    map_desc = (
        f"the grid spans x 0..{extent[0]:g} m, y 0..{extent[1]:g} m from its origin "
        f"{[round(v, 6) for v in origin]} ({H} x {W} cells of {resolution:g} m)"
    )
    # 1. the slot lies inside the map and over free cells
    slot_local = local_of(slot.corners())
    outside = _outside_extent(slot_local, extent)
    if outside is not None:
        x, y = slot.corners()[outside]
        raise ValueError(
            f"{where}: slot (centre [{cx:g}, {cy:g}], {width:g} x {depth:g} m) reaches outside the map: its "
            f"corner ({x:.3f}, {y:.3f}) m in the map frame lies outside; {map_desc}"
        )
    hit = _cells_hit(occ, resolution, _shrink(slot_local, 1e-6))
    if len(hit):
        raise ValueError(
            f"{where}: slot (centre [{cx:g}, {cy:g}], {width:g} x {depth:g} m) overlaps {len(hit)} occupied "
            f"cells, e.g. {_cell_names(hit, H, resolution, origin)}; expected free cells inside the slot"
        )
    # 2. the start footprint lies inside the map and touches no occupied cell (touching counts, as in
    #    the env's collision test)
    foot_local = local_of(vehicle.footprint(start))
    outside = _outside_extent(foot_local, extent)
    if outside is not None:
        raise ValueError(
            f"{where}: start pose {start.tolist()} (map frame): the car's footprint leaves the map; "
            f"{map_desc}"
        )
    hit = _cells_hit(occ, resolution, foot_local)
    if len(hit):
        raise ValueError(
            f"{where}: start pose {start.tolist()} (map frame) is in collision: the car's footprint touches "
            f"{len(hit)} occupied cells, e.g. {_cell_names(hit, H, resolution, origin)}; expected a start in "
            "free space"
        )
    # 3. the rigid motion into the scene frame: back-edge midpoint -> origin, mouth -> +y
    u = np.array([math.cos(mouth), math.sin(mouth)])
    transform = GridTransform(
        rotation=float(math.pi / 2 - mouth), pivot=tuple((np.array([cx, cy]) - depth / 2 * u).tolist())
    )
    alpha = transform.rotation + origin[2]  # grid-local axes -> scene axes [rad]
    rot = _rotation(alpha)
    shift = transform.points_to_scene(np.array(origin[:2]))  # grid-local origin in the scene frame [m]
    to_scene = lambda pts: pts @ rot.T + shift  # noqa: E731
    rects = merge_cells(occ)
    obstacles = to_scene(_rect_corners(rects, H, resolution))
    grid_corners = to_scene(
        np.array([[0.0, 0.0], [extent[0], 0.0], [extent[0], extent[1]], [0.0, extent[1]]])
    )
    lo, hi = grid_corners.min(axis=0), grid_corners.max(axis=0)
    bounds = np.array([lo[0], lo[1], hi[0], hi[1]])
    if not _is_quarter_turn(alpha):
        obstacles = np.concatenate([obstacles, _border_walls(grid_corners, BORDER_THICKNESS)])
    goal = goal_in_slot((0.0, depth / 2), GOAL_HEADINGS[kind], vehicle)
    slot_scene = np.array([[-width / 2, 0.0], [width / 2, 0.0], [width / 2, depth], [-width / 2, depth]])
    d = {
        "kind": kind,
        "level": level,
        "start": transform.poses_to_scene(start).tolist(),
        "goal": goal.tolist(),
        "slot": slot_scene.tolist(),
        "obstacles": obstacles.tolist(),
        "bounds": bounds.tolist(),
    }
    try:  # the env's own checks: scene frame, convex CCW quads, footprints (drip_lite.scenes)
        scene = Scene.from_dict(d, vehicle=vehicle)
    except ValueError as e:
        raise ValueError(f"{where}: the scene built from it is invalid: {e}") from None
    return GridScene(name, scene, transform, occ, resolution, origin, slot, rects, dict(meta or {}))


def _outside_extent(points: np.ndarray, extent: tuple[float, float], tol: float = 1e-9) -> int | None:
    """Index of the first grid-local point outside [0, w] x [0, h] (within ``tol`` [m]), or None."""
    bad = (
        (points[:, 0] < -tol)
        | (points[:, 1] < -tol)
        | (points[:, 0] > extent[0] + tol)
        | (points[:, 1] > extent[1] + tol)
    )
    return int(np.flatnonzero(bad)[0]) if bad.any() else None


def _shrink(quad: np.ndarray, by: float) -> np.ndarray:
    """A rectangle's corners (4, 2, in order) with each edge pulled ``by`` [m] inwards, so that cells
    merely touching its edges do not count as overlapping it."""
    e1 = quad[1] - quad[0]
    e2 = quad[3] - quad[0]
    a = by * e1 / np.linalg.norm(e1)
    b = by * e2 / np.linalg.norm(e2)
    return quad + np.array([a + b, -a + b, -a - b, a - b])


def _cells_hit(occ: np.ndarray, resolution: float, quad_local: np.ndarray) -> np.ndarray:
    """(K, 2) (row, column) of the occupied cells whose closed squares touch the convex quad (grid-local
    metres), by the separating-axis test of :func:`drip_lite.geometry.quads_intersect`."""
    H, W = occ.shape
    lo, hi = quad_local.min(axis=0) / resolution, quad_local.max(axis=0) / resolution
    c0, c1 = max(int(math.floor(lo[0])) - 1, 0), min(int(math.ceil(hi[0])) + 1, W)
    r0, r1 = max(H - int(math.ceil(hi[1])) - 1, 0), min(H - int(math.floor(lo[1])) + 1, H)
    if c0 >= c1 or r0 >= r1:
        return np.zeros((0, 2), dtype=np.int64)
    cells = np.argwhere(occ[r0:r1, c0:c1]) + np.array([r0, c0])
    if not len(cells):
        return cells
    squares = _rect_corners(np.concatenate([cells, cells + 1], axis=1), H, resolution)
    return cells[geometry.quads_intersect(squares, quad_local[None])]


def _cell_names(cells: np.ndarray, height: int, resolution: float, origin: tuple) -> str:
    """'row r, column c (map x, y m)' of up to three cells."""
    centres = (np.stack([cells[:, 1] + 0.5, height - cells[:, 0] - 0.5], -1) * resolution) @ _rotation(
        origin[2]
    ).T + np.array(origin[:2])
    return ", ".join(
        f"row {r}, column {c} (map {x:.2f}, {y:.2f} m)"
        for (r, c), (x, y) in zip(cells[:3].tolist(), centres[:3].tolist(), strict=True)
    )


def _border_walls(corners: np.ndarray, thickness: float) -> np.ndarray:
    """(4, 4, 2) CCW rectangles outside each edge of the CCW rectangle ``corners`` (4, 2), ``thickness``
    [m] deep and reaching ``thickness`` beyond both ends: together they cover every point of the plane
    within ``thickness`` of the rectangle that is not inside it."""
    walls = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        t = (b - a) / np.linalg.norm(b - a)
        n = np.array([t[1], -t[0]])  # outward normal of a CCW polygon's edge
        p0, p1 = a - thickness * t, b + thickness * t
        walls.append([p0, p0 + thickness * n, p1 + thickness * n, p1])  # counter-clockwise
    walls = np.array(walls)
    area = 0.5 * np.sum(
        walls[..., 0] * np.roll(walls[..., 1], -1, axis=1)
        - np.roll(walls[..., 0], -1, axis=1) * walls[..., 1],
        axis=1,
    )
    return np.where((area < 0)[:, None, None], walls[:, ::-1], walls)


def _positive_number(value: Any, what: str, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{what} is {value!r}; expected a positive number of {unit}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{what} is {value!r}; expected a positive number of {unit}")
    return value


def _numbers(value: Any, what: str, lengths: tuple[int, ...], expected: str) -> list[float]:
    """A list of finite numbers of one of ``lengths`` (bool and str are not numbers), or a ValueError."""
    items = list(value) if isinstance(value, list | tuple | np.ndarray) else None
    if items is None or len(items) not in lengths:
        raise ValueError(f"{what} is {value!r}; expected {expected}")
    for v in items:
        if isinstance(v, bool | np.bool_) or not isinstance(v, int | float | np.integer | np.floating):
            raise ValueError(f"{what} is {value!r}: {v!r} is not a number; expected {expected}")
        if not math.isfinite(float(v)):
            raise ValueError(f"{what} contains NaN or infinity; expected {expected}")
    return [float(v) for v in items]


# ------------------------------------------------------------------------------------------- files


def load_grid(path: str | os.PathLike, vehicle: Vehicle = PAPER_SUV) -> GridScene:
    """Read a grid's metadata file (module docstring) and its image, and build the scene
    (:func:`grid_to_scene`); ``load_grid(path).scene`` is what the env takes, ``.transform`` maps its
    poses back to the map frame. Malformed metadata raises a ValueError naming the file and the field."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"grid file {path} does not exist")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"grid file {path}: not valid JSON ({e})") from None
    except RecursionError:  # json's decoder recurses once per level of nesting
        raise ValueError(f"grid file {path}: JSON nested too deeply to be a grid file") from None
    where = f"grid file {path}"
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: expected a JSON object with fields image, resolution, kind, slot, start")
    version = doc.get("grid_schema_version")
    if type(version) is not int or version != GRID_SCHEMA_VERSION:
        raise ValueError(
            f"{where}: field 'grid_schema_version' is {version!r}; this drip_lite reads version "
            f"{GRID_SCHEMA_VERSION} (an integer)"
        )
    unknown = sorted(set(doc) - _FIELDS)
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; expected only {sorted(_FIELDS)}")
    for f in ("image", "resolution", "kind", "slot", "start"):
        if f not in doc:
            raise ValueError(f"{where}: field '{f}' is missing")
    if not isinstance(doc["image"], str) or not doc["image"]:
        raise ValueError(f"{where}: field 'image' is {doc['image']!r}; expected a file name (.png or .npy)")
    s = doc["slot"]
    if not isinstance(s, dict) or sorted(s) != sorted(_SLOT_FIELDS):
        raise ValueError(
            f"{where}: field 'slot' is {s!r}; expected an object with exactly {', '.join(_SLOT_FIELDS)}"
        )
    negate = doc.get("negate", False)
    if not isinstance(negate, bool):
        raise ValueError(f"{where}: field 'negate' is {negate!r}; expected true or false")
    thresh = {}
    for f, default in (("occupied_thresh", OCCUPIED_THRESH), ("free_thresh", FREE_THRESH)):
        (thresh[f],) = _numbers([doc.get(f, default)], f"{where}: field '{f}'", (1,), "a number in [0, 1]")
    occupied = read_occupancy(
        path.parent / doc["image"], negate=negate, unknown=doc.get("unknown", "occupied"), **thresh
    )
    (mouth,) = _numbers([s["mouth_heading"]], f"{where}: field 'slot.mouth_heading'", (1,), "an angle [rad]")
    slot = SlotSpec(s["centre"], mouth, s["width"], s["depth"])
    name = doc.get("name", path.stem)
    return grid_to_scene(
        occupied,
        doc["resolution"],
        doc["kind"],
        slot,
        doc["start"],
        origin=doc.get("origin", (0.0, 0.0, 0.0)),
        level=doc.get("level"),
        name=str(name),
        vehicle=vehicle,
        meta=doc,
    )


def save_grid(path: str | os.PathLike, image: np.ndarray, meta: dict) -> None:
    """Write ``image`` (H, W) uint8 grey values (:data:`PNG_OCCUPIED` / ``_UNKNOWN`` / ``_FREE``) as an
    8-bit grey PNG next to the metadata file ``path`` (``meta["image"]``) and ``meta`` as JSON; each file
    is written to a temporary name, then renamed."""
    from PIL import Image

    path = Path(path)
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f"image has shape {image.shape} and dtype {image.dtype}; expected (H, W) uint8")
    doc = {"grid_schema_version": GRID_SCHEMA_VERSION, **meta}
    png = path.parent / doc["image"]
    atomic_write(png, lambda tmp: Image.fromarray(image, mode="L").save(tmp, format="PNG", optimize=True))
    text = "{\n" + ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in doc.items()) + "\n}\n"
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


# ------------------------------------------------------------------------------------------- pictures


def map_frame_scene(grid: GridScene) -> Scene:
    """The grid's scene moved back into the map frame (cell obstacles only, no border walls; bounds = the
    grid's bounding box there), for drawing with :func:`drip_lite.plots.draw_scene`. Not an env scene:
    the env needs the scene frame (module docstring, "Frames")."""
    t, s = grid.transform, grid.scene
    H, W = grid.occupied.shape
    extent = np.array([[0.0, 0.0], [W, 0.0], [W, H], [0.0, H]]) * grid.resolution
    corners = grid.local_to_map(extent)
    bounds = np.concatenate([corners.min(axis=0), corners.max(axis=0)])
    obstacles = t.points_to_map(s.obstacles[: grid.n_cell_obstacles])
    return Scene(
        s.kind,
        s.level,
        t.poses_to_map(s.start),
        t.poses_to_map(s.goal),
        grid.slot.corners(),
        obstacles,
        bounds,
    )


def draw_grid(
    grid: GridScene,
    trajectories: Sequence[np.ndarray] | None = None,
    successes: Sequence[bool] | None = None,
    ax=None,
    **draw_kwargs,
):
    """Draw ``grid`` in its own map frame with ``trajectories`` given in the *scene* frame (what the env
    returns), mapped back through ``grid.transform``: :func:`drip_lite.plots.draw_scene` on
    :func:`map_frame_scene` (occupied cells grey, slot green, successful runs yellow, failed red).
    ``draw_kwargs``: vehicle, show_start, footprint_every, title. Returns the axes."""
    # start-up time: plots imports matplotlib, which only drawing needs
    from drip_lite.plots import draw_scene

    back = [grid.transform.poses_to_map(np.asarray(t)) for t in trajectories or []]
    draw_kwargs.setdefault("title", f"{grid.name} ({grid.scene.kind} / {grid.scene.level}), map frame")
    ax = draw_scene(map_frame_scene(grid), back, successes, ax=ax, **draw_kwargs)
    ax.set_xlabel("map x [m]")
    ax.set_ylabel("map y [m]")
    return ax


# ------------------------------------------------------------------------------------------- drawing maps


class GridCanvas:
    """An occupancy image drawn in map-frame metres (origin = the grid's lower-left corner, yaw 0), for
    writing a grid by code: boxes, rotated rounded rectangles (parked cars, pillars), speckle. Values are
    the PNG grey levels :data:`PNG_OCCUPIED`, :data:`PNG_UNKNOWN`, :data:`PNG_FREE`; a cell takes a shape's
    value when its centre lies inside the shape."""

    def __init__(
        self, width: float, height: float, resolution: float, origin: tuple[float, float] = (0.0, 0.0)
    ):
        self.resolution = _positive_number(resolution, "resolution", "metres per cell")
        self.origin = (float(origin[0]), float(origin[1]))
        cols, rows = int(round(width / resolution)), int(round(height / resolution))
        self.image = np.full((rows, cols), PNG_FREE, dtype=np.uint8)
        self.x = self.origin[0] + (np.arange(cols) + 0.5) * resolution  # cell-centre x of each column [m]
        self.y = self.origin[1] + (rows - np.arange(rows) - 0.5) * resolution  # cell-centre y of each row [m]

    def box(self, x0: float, y0: float, x1: float, y1: float, value: int = PNG_OCCUPIED) -> None:
        """Axis-aligned box [x0, x1] x [y0, y1] [m]."""
        cols = (self.x >= x0) & (self.x <= x1)
        rows = (self.y >= y0) & (self.y <= y1)
        self.image[np.ix_(rows, cols)] = value

    def rounded_rectangle(
        self,
        cx: float,
        cy: float,
        length: float,
        width: float,
        yaw: float,
        corner_radius: float = 0.0,
        value: int = PNG_OCCUPIED,
    ) -> None:
        """A ``length`` x ``width`` rectangle centred at (cx, cy), long side along ``yaw`` [rad], corners
        rounded with ``corner_radius`` [m]."""
        reach = 0.5 * math.hypot(length, width) + self.resolution
        cols = np.flatnonzero(np.abs(self.x - cx) <= reach)
        rows = np.flatnonzero(np.abs(self.y - cy) <= reach)
        if not len(cols) or not len(rows):
            return
        gx, gy = np.meshgrid(self.x[cols] - cx, self.y[rows] - cy)
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = np.abs(c * gx + s * gy), np.abs(-s * gx + c * gy)  # body frame, folded [m]
        r = min(corner_radius, length / 2, width / 2)
        dx, dy = np.maximum(lx - (length / 2 - r), 0.0), np.maximum(ly - (width / 2 - r), 0.0)
        inside = (lx <= length / 2) & (ly <= width / 2) & (dx**2 + dy**2 <= r**2 + 1e-12)
        sub = self.image[np.ix_(rows, cols)]
        sub[inside] = value
        self.image[np.ix_(rows, cols)] = sub

    def shadow(self, x0: float, y0: float, x1: float, y1: float, direction: str) -> None:
        """Occlusion in the box [x0, x1] x [y0, y1] [m] as seen by a sensor far away on the side opposite
        to ``direction`` ("+x", "-x", "+y" or "-y"): along each line of cells in ``direction``, the free
        cells behind the first occupied one become unknown (a LiDAR sees a parked car's near side only)."""
        if direction not in ("+x", "-x", "+y", "-y"):
            raise ValueError(f"direction is {direction!r}; expected '+x', '-x', '+y' or '-y'")
        cols = np.flatnonzero((self.x >= x0) & (self.x <= x1))
        rows = np.flatnonzero((self.y >= y0) & (self.y <= y1))
        sub = self.image[np.ix_(rows, cols)]
        axis = 1 if direction[1] == "x" else 0
        forward = (direction[0] == "+") == (axis == 1)  # rows run towards -y, columns towards +x
        occ = sub == PNG_OCCUPIED
        if not forward:
            occ = np.flip(occ, axis=axis)
        behind = np.maximum.accumulate(occ, axis=axis)
        if not forward:
            behind = np.flip(behind, axis=axis)
        sub[behind & (sub == PNG_FREE)] = PNG_UNKNOWN
        self.image[np.ix_(rows, cols)] = sub

    def speckle(
        self, n: int, rng: np.random.Generator, keep_out: Sequence[np.ndarray] = (), value: int = PNG_OCCUPIED
    ) -> int:
        """Set ``n`` random free cells to ``value`` (isolated false returns), none inside the convex
        polygons ``keep_out`` (map frame, (K, 2) corners CCW); returns how many were set."""
        rows, cols = np.nonzero(self.image == PNG_FREE)
        order = rng.permutation(len(rows))
        done = 0
        for i in order:
            if done >= n:
                break
            p = np.array([self.x[cols[i]], self.y[rows[i]]])
            if any(_inside_convex(p, poly) for poly in keep_out):
                continue
            self.image[rows[i], cols[i]] = value
            done += 1
        return done


def _inside_convex(point: np.ndarray, poly: np.ndarray) -> bool:
    """``point`` (2,) inside or on the CCW convex polygon ``poly`` (K, 2)."""
    edge = np.roll(poly, -1, axis=0) - poly
    rel = point - poly
    return bool(np.all(edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0] >= 0))


# ------------------------------------------------------------------------------------------- witnesses


def replay_actions(
    scene: Scene, actions: np.ndarray, vehicle: Vehicle = PAPER_SUV, **env_kwargs
) -> tuple[dict, np.ndarray]:
    """Drive ``actions`` (T, 2) (normalised (step length, steering), Sec. V-A) in a
    :class:`~drip_lite.env.ParkingEnv` on ``scene`` with the analytic expansion, stopping when the episode
    ends. Returns the episode's info (empty dict when the actions ran out first) and its trajectory
    (scene frame). Used to re-check the witness plans stored with the shipped grids."""

    env = ParkingEnv(scenes=[scene], vehicle=vehicle, **env_kwargs)
    env.reset(options={"scene_index": 0})
    info: dict = {}
    for a in np.asarray(actions, dtype=np.float64).reshape(-1, 2):
        _, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    return info, env.trajectory()
