"""Parking scenes: bay (vertical) and parallel slots at three narrowness levels, and their JSON files.

The paper evaluates on HOPE's benchmark with scenes "categorized into three difficulty levels,
normal, medium and hard, according to spatial narrowness following ISO 20900" (Sec. V-A). This
module rebuilds that benchmark after HOPE's generator figures (issue 4): a level fixes the slot's free
space beyond the car, the aisle width and the number of random extra obstacles (table :data:`LEVELS`).
Bays use HOPE's figures; parallel slots are longer than HOPE's (:data:`HOPE_LEVELS`) because our goal
sits nearer the kerb (0.25 m; HOPE's 0.1-0.9 m), and were calibrated for the paper's car (rear-axle radius
4.81 m) so that each level is solvable but not given away. environment.md documents every number, the
measurements behind the choice (on our re-creation of HOPE's figures and on HOPE's own scenes) and how
often a random policy parks per level; notebooks/01_parking_world.ipynb draws them.

Conventions (shared with :mod:`drip_lite.env`):

* world frame in metres, poses ``(x, y, theta)`` of the rear-axle centre (Sec. III-A), theta [rad];
* every obstacle (parked car, wall, extra obstacle) is a convex quadrilateral, corners CCW, so the
  batched separating-axis test of :mod:`drip_lite.geometry` applies to all of them;
* the map is the axis-aligned rectangle ``bounds = (xmin, ymin, xmax, ymax)``; a footprint corner
  outside it ends an episode as ``out_of_bounds``;
* the slot lies on the line y = 0 with its mouth towards +y (the aisle); the goal pose is the car
  centred in the slot: reversed in for a bay (heading +y, so the car backs in), along the kerb for a
  parallel slot (heading +x). The env relies on this frame (its ``target`` observation takes the
  mouth direction to be world +y), so loading refuses any other (:class:`Scene`).

shapely builds and validates generated scenes (:func:`validate_scene`: start and goal footprints free
and inside the map, the goal footprint inside the slot, every polygon convex and CCW). Loading runs the
same checks batched in numpy with :mod:`drip_lite.geometry` (:func:`scene_problems`), so a file that
:func:`validate_scene` would reject never reaches the env.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon, box

from drip_lite import geometry
from drip_lite.vehicle import PAPER_SUV, Vehicle

SCHEMA_VERSION = 1
"""version of the scene-file layout; :func:`load_scenes` refuses any other"""

KINDS: tuple[str, ...] = ("bay", "parallel")
LEVEL_NAMES: tuple[str, ...] = ("normal", "medium", "hard")

COORD_DECIMALS = 3
"""the generator rounds coordinates to mm (3 decimals) and headings to 4 decimals [rad]
(:meth:`Scene.rounded`) before it validates a scene; files store whatever a scene holds, exactly"""
HEADING_DECIMALS = 4

GOAL_HEADINGS: dict[str, float] = {"bay": math.pi / 2, "parallel": 0.0}
"""goal heading [rad] of each kind in the scene frame (:class:`Scene`): a bay is reversed into (the car
faces +y, out of the slot), a parallel slot is entered along the kerb (the car faces +x)"""
HEADING_TOLERANCE = 1e-3
"""[rad] how far a goal heading may sit from :data:`GOAL_HEADINGS` (generated ones are rounded to 1e-4 rad)"""
FRAME_TOLERANCE = 1e-6
"""[m] how far a slot edge may sit from the axis-aligned frame of :class:`Scene` (the generator's slot
corners are exact on its mm grid)"""


@dataclass(frozen=True)
class LevelSpec:
    """Narrowness of one level (Sec. V-A: "according to spatial narrowness following ISO 20900").

    ``slot_extra`` is the free space beyond the car: along the slot for a parallel slot (slot length
    = L + extra), across it for a bay (slot width = W + extra). HOPE's figures (issue 4) are quoted
    where they exist; the rest is our choice, documented in environment.md.
    """

    slot_extra: tuple[float, float]
    """range of slot length - L (parallel) or slot width - W (bay) [m]"""
    aisle: float
    """aisle (bay) or driving-lane (parallel) width in front of the slot [m]"""
    n_extra: int
    """random extra obstacles (HOPE: 3 / 5 / 8)"""
    mouth_clearance: float
    """no extra obstacle comes closer than this to the slot mouth [m]"""


HOPE_LEVELS: dict[str, dict[str, LevelSpec]] = {
    # HOPE's generator figures as quoted in issue 4, with L, W the car's length and width (L = 4.52 m):
    # parallel slot 1.25L..1.25L+0.5 (normal), L+0.9..1.25L (complex), L+0.6..L+0.9 (extreme);
    # bay width W+0.85..W+1.2 (normal), W+0.4..W+0.85 (complex); aisle 7.0 / 6.0 (bay), 4.5 / 4.0 / 3.5 m.
    "bay": {
        "normal": LevelSpec((0.85, 1.20), 7.0, 3, 3.0),
        "medium": LevelSpec((0.40, 0.85), 6.0, 5, 2.0),
    },
    "parallel": {
        "normal": LevelSpec((0.25 * 4.52, 0.25 * 4.52 + 0.5), 4.5, 3, 3.0),
        "medium": LevelSpec((0.90, 0.25 * 4.52), 4.0, 5, 2.0),
        "hard": LevelSpec((0.60, 0.90), 3.5, 8, 1.0),
    },
}
"""HOPE's figures for the paper's car, built in our layout with our goal (0.25 m off the kerb): the
re-creation environment.md compares with HOPE's own scenes ("How our levels relate to HOPE's")."""

LEVELS: dict[str, dict[str, LevelSpec]] = {
    "bay": {
        # HOPE's bay figures (W+0.85..W+1.2 normal, W+0.4..W+0.85 complex; aisle 7.0 / 6.0 m).
        "normal": LevelSpec((0.85, 1.20), 7.0, 3, 3.0),
        "medium": LevelSpec((0.40, 0.85), 6.0, 5, 2.0),
        # HOPE has no third bay level; ours narrows the slot and the aisle once more.
        "hard": LevelSpec((0.25, 0.40), 5.5, 8, 1.0),
    },
    "parallel": {
        # HOPE's slots (L+0.6..L+1.63) were made for a car turning on 3.0 m at the rear axle; with the
        # paper's 4.81 m and our goal 0.25 m off the kerb no pose in the lane has a free Reeds-Shepp path
        # into a slot shorter than about L + 1.3 m. Our levels sit around that frontier: normal above it,
        # medium at it, hard below it (in-slot manoeuvres); the planner parks about as many of them as of
        # HOPE's own Complex / Extrem scenes, whose goals sit further out (environment.md).
        "normal": LevelSpec((1.50, 1.85), 4.5, 3, 3.0),
        "medium": LevelSpec((1.30, 1.50), 4.0, 5, 2.0),
        "hard": LevelSpec((1.05, 1.30), 3.5, 8, 1.0),
    },
}
"""The shipped levels (environment.md, "Levels"): slot_extra in metres beyond L (parallel) or W (bay)."""

STYLES: tuple[str, ...] = ("classic", "wide", "hope")
"""Scene generators (environment.md, "Scene styles"): ``classic`` the shipped splits' layout
(:data:`LEVELS`); ``wide`` the training distribution of issue 23, which covers HOPE's slots as well as
ours (:data:`WIDE_LEVELS`, HOPE's kerb gaps, open layouts); ``hope`` our own implementation of HOPE's
generation rules (:func:`generate_hope_scene`), for a held-out test set that is never trained on."""

WIDE_LEVELS: dict[str, dict[str, LevelSpec]] = {
    # bays: the shipped figures (HOPE's two levels and our hard one); the wide style adds open layouts
    "bay": LEVELS["bay"],
    "parallel": {
        # each range is the union of HOPE's level (HOPE_LEVELS) and ours (LEVELS):
        # normal 1.25L .. L + 1.85, medium L + 0.90 .. L + 1.50, hard L + 0.60 .. L + 1.30 [m]
        "normal": LevelSpec((0.25 * 4.52, 1.85), 4.5, 3, 3.0),
        "medium": LevelSpec((0.90, 1.50), 4.0, 5, 2.0),
        "hard": LevelSpec((0.60, 1.30), 3.5, 8, 1.0),
    },
}
"""The ``wide`` style's levels: parallel slot lengths that cover HOPE's and ours at every level (still
ordered by narrowness: both ends of the range shrink from normal to hard)."""

HOPE_MIN_CLEARANCE = 0.1
"""HOPE's ``MIN_DIST_TO_OBST`` [m]: the least gap its generator leaves between the goal car and the kerb,
the wall behind a bay or a neighbour"""
HOPE_GAP_MEAN, HOPE_GAP_STD, HOPE_GAP_SPAN = 0.4, 0.2, 0.8
"""HOPE's goal depth: the car's kerb side (parallel) or back bumper (bay) sits
``HOPE_MIN_CLEARANCE + clip(N(0.4, 0.2), 0, 0.8)`` [m] off the kerb or wall (0.1 .. 0.9 m, median 0.5 m)"""
WIDE_PARALLEL_DEPTH_EXTRA = 1.0
"""[m] the ``wide`` style's parallel slot depth beyond W: holds HOPE's deepest goal (0.9 m off the kerb)
with 0.1 m to the slot mouth"""
OPEN_LAYOUT_PROB = 0.5
"""share of ``wide`` scenes built in HOPE's open layout (no far row; the extra obstacles beyond the aisle;
the start nearer the row and roughly along it) rather than our closed aisle"""
HOPE_BAND_DEPTH = 8.0
"""[m] depth of the band beyond the aisle where HOPE places its extra obstacles"""
HOPE_WALL_PROB = 0.2
"""HOPE's chance that the far side of the aisle is one thin wall instead of scattered obstacles"""
HOPE_SLOT_MARGIN = 0.3
"""[m] HOPE has no slot polygon (a car has arrived when it covers 95 % of the goal box); our success rule
needs one: the ``hope`` style's slot is the goal footprint grown by this much on every side"""
HOPE_LEVEL_NAMES = {"normal": "Normal", "medium": "Complex", "hard": "Extrem"}
"""our level names for HOPE's (HOPE has no hard bay: its Extrem level is parallel only)"""
HOPE_SPECS: dict[str, dict[str, tuple[tuple[float, float], float, int]]] = {
    # (slot length - L or slot width - W range [m], aisle / lane from the outermost neighbour [m],
    #  extra obstacles): HOPE's configs.py with L, W this car's (L = 4.52 m, W = 1.86 m)
    "bay": {"normal": ((0.85, 1.20), 7.0, 3), "medium": ((0.40, 0.85), 6.0, 5)},
    "parallel": {
        "normal": ((0.25 * 4.52, 0.25 * 4.52 + 0.5), 4.5, 3),
        "medium": ((0.90, 0.25 * 4.52), 4.0, 5),
        "hard": ((0.60, 0.90), 3.5, 8),
    },
}
"""HOPE's generator figures by kind and level (issue 23), the ``hope`` style's only parameters"""
HOPE_CELLS: tuple[tuple[str, str], ...] = (
    ("bay", "normal"),
    ("bay", "medium"),
    ("parallel", "normal"),
    ("parallel", "medium"),
    ("parallel", "hard"),
)
"""the (kind, level) cells HOPE's generator has; :func:`generate_hope_scenes` deals scenes over them evenly"""


def level_spec(kind: str, level: str, vehicle: Vehicle = PAPER_SUV, style: str = "classic") -> LevelSpec:
    """The :class:`LevelSpec` of ``kind`` / ``level`` (:data:`LEVELS`; :data:`WIDE_LEVELS` for the
    ``wide`` style; the ``hope`` style has no LevelSpec, see :data:`HOPE_SPECS`)."""
    table = {"classic": LEVELS, "wide": WIDE_LEVELS}
    if _check_choice("style", style, STYLES) == "hope":
        raise ValueError("the 'hope' style has no LevelSpec; its figures are HOPE_SPECS")
    return table[style][_check_choice("kind", kind, KINDS)][_check_choice("level", level, LEVEL_NAMES)]


@dataclass(frozen=True, eq=False)
class Scene:
    """One parking task: a map, obstacles, a start pose and a slot with its goal pose (Sec. V-A).

    Arrays are float64; poses are rear-axle ``(x [m], y [m], theta [rad])`` (Sec. III-A).

    The scene frame (what :func:`generate_scene` builds and what :func:`load_scenes` / :meth:`from_dict`
    enforce, because :class:`drip_lite.env.ParkingEnv` takes the slot's mouth direction to be world +y
    in its ``target`` observation):

    * the slot is an axis-aligned rectangle ``[x0, x1] x [0, depth]``: its back edge on y = 0 (kerb or
      wall behind it), its mouth the edge y = depth, opening towards +y into the aisle, and the map
      reaches further beyond the mouth than behind the back edge;
    * the goal heading is :data:`GOAL_HEADINGS` of the kind: pi/2 for a bay (reversed in, facing +y),
      0 for a parallel slot (along the kerb, facing +x), within :data:`HEADING_TOLERANCE`;
    * obstacles and the slot are strictly convex quadrilaterals with counter-clockwise corners (the
      separating-axis test of :mod:`drip_lite.geometry` assumes convex obstacles);
    * the start and goal footprints lie inside the map and touch no obstacle, and the goal footprint
      lies inside the slot (:func:`scene_problems`, the same checks as :func:`validate_scene`).

    A rotated or mirrored scene is refused with a message rather than loaded with a wrong observation.
    """

    kind: str
    """'bay' (vertical) or 'parallel'"""
    level: str
    """'normal', 'medium' or 'hard'"""
    start: np.ndarray
    """(3,) start pose"""
    goal: np.ndarray
    """(3,) goal pose: the car centred in the slot"""
    slot: np.ndarray
    """(4, 2) slot polygon, CCW [m]"""
    obstacles: np.ndarray
    """(M, 4, 2) convex quadrilaterals, CCW [m]: parked cars, walls, extra obstacles"""
    bounds: np.ndarray
    """(4,) map rectangle (xmin, ymin, xmax, ymax) [m]"""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict holding every float exactly, so ``Scene.from_dict(s.to_dict())`` is ``s``
        bit for bit (JSON writes a float as the shortest decimal that reads back as the same float64).

        Why exact and not rounded: a file must load whenever the scene it was written from would. The
        loader's checks sit on thin boundaries: the goal footprint inside the slot to 1e-6 m, the start
        and goal footprints not touching any obstacle, the slot axis-aligned to 1e-6 m. Rounding on
        write moves points by up to 0.5 mm and a heading by up to 5e-5 rad (0.19 mm at the car's front
        corners), which can carry a scene across any of them: a goal flush with a slot edge leaves the
        slot, a start 0.2 mm clear of an obstacle touches it. A writer that nudged the goal back inside
        would repair one of these checks and leave the others; the check allowing for the rounding would
        accept goals that stick out of the slot. Writing floats exactly leaves nothing to argue: every
        check sees the same numbers after a save and a load as before.

        Files stay compact because the generator rounds each scene itself (:meth:`rounded`, mm and
        1e-4 rad) *before* it validates it, so what it validated is what is stored, in short decimals.
        """
        return {
            "kind": self.kind,
            "level": self.level,
            "start": [float(v) for v in self.start],
            "goal": [float(v) for v in self.goal],
            "slot": np.asarray(self.slot, dtype=np.float64).tolist(),
            "obstacles": np.asarray(self.obstacles, dtype=np.float64).tolist(),
            "bounds": [float(v) for v in self.bounds],
        }

    def rounded(self) -> Scene:
        """This scene with coordinates rounded to mm and headings to 1e-4 rad (:data:`COORD_DECIMALS`,
        :data:`HEADING_DECIMALS`), the grid of generated scenes and of the shipped files. Not validated:
        rounding can move a footprint across a boundary (:meth:`to_dict`), so validate the result."""

        def r(a: np.ndarray) -> np.ndarray:
            return np.round(np.asarray(a, dtype=np.float64), COORD_DECIMALS)

        def pose(p: np.ndarray) -> np.ndarray:
            return np.array([*r(p[:2]), round(float(p[2]), HEADING_DECIMALS)])

        return Scene(
            self.kind,
            self.level,
            pose(self.start),
            pose(self.goal),
            r(self.slot),
            r(self.obstacles),
            r(self.bounds),
        )

    @classmethod
    def from_dict(cls, d: Any, index: int = 0, vehicle: Vehicle = PAPER_SUV) -> Scene:
        """Parse and validate one scene; anything malformed or invalid raises a ValueError naming
        ``scene {index}`` and the field or problem (the checks of :class:`Scene`, with ``vehicle``'s
        footprint). :func:`load_scenes` runs the same checks batched over a file."""
        scene = _parse_scene(d, index)
        problems = scene_problems([scene], vehicle)[0]
        if problems:
            raise ValueError(f"scene {index}: {'; '.join(problems)}")
        return scene


def _parse_scene(d: Any, index: int) -> Scene:
    """One scene from its dict: fields, strict JSON-number types, shapes, finiteness, convex CCW quads
    and the scene frame (:class:`Scene`); the footprint checks are :func:`scene_problems`."""
    if not isinstance(d, dict):
        raise ValueError(
            f"scene {index}: expected an object with fields kind, level, start, goal, "
            f"slot, obstacles, bounds; got {type(d).__name__}"
        )
    for field in SCENE_FIELDS:
        if field not in d:
            raise ValueError(f"scene {index}: field '{field}' is missing")
    unknown = sorted(set(d) - set(SCENE_FIELDS))
    if unknown:
        raise ValueError(f"scene {index}: unknown fields {unknown}; a scene has {list(SCENE_FIELDS)}")
    kind, level = d["kind"], d["level"]
    if not isinstance(kind, str) or kind not in KINDS:
        raise ValueError(f"scene {index}: field 'kind' is {kind!r}; expected one of {', '.join(KINDS)}")
    if not isinstance(level, str) or level not in LEVEL_NAMES:
        raise ValueError(
            f"scene {index}: field 'level' is {level!r}; expected one of {', '.join(LEVEL_NAMES)}"
        )
    start = _array_field(d, "start", (3,), index, "a pose [x, y, theta]")
    goal = _array_field(d, "goal", (3,), index, "a pose [x, y, theta]")
    slot = _array_field(d, "slot", (4, 2), index, "4 corners [[x, y], ...]")
    obstacles = _array_field(d, "obstacles", (None, 4, 2), index, "a list of 4-corner polygons")
    bounds = _array_field(d, "bounds", (4,), index, "[xmin, ymin, xmax, ymax]")
    if not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
        raise ValueError(
            f"scene {index}: field 'bounds' is {bounds.tolist()}; expected xmin < xmax and ymin < ymax"
        )
    if _signed_area(slot) <= 0:
        raise ValueError(f"scene {index}: field 'slot' is not a counter-clockwise polygon of positive area")
    if not geometry.quads_are_convex(slot):
        raise ValueError(f"scene {index}: field 'slot' is not a convex quadrilateral")
    obstacles = obstacles.reshape(-1, 4, 2)
    areas = _signed_area(obstacles)
    if np.any(areas <= 0):
        bad = int(np.flatnonzero(areas <= 0)[0])
        raise ValueError(
            f"scene {index}: field 'obstacles[{bad}]' is not a counter-clockwise polygon of positive area"
        )
    convex = geometry.quads_are_convex(obstacles)
    if not convex.all():
        bad = int(np.flatnonzero(~convex)[0])
        raise ValueError(
            f"scene {index}: field 'obstacles[{bad}]' is not a convex quadrilateral "
            f"(corners {obstacles[bad].tolist()}); the collision test assumes convex obstacles"
        )
    problem = _frame_problem(kind, slot, goal, bounds)
    if problem:
        raise ValueError(f"scene {index}: {problem}")
    return Scene(kind, level, start, goal, slot, obstacles, bounds)


def _frame_problem(kind: str, slot: np.ndarray, goal: np.ndarray, bounds: np.ndarray) -> str | None:
    """Why a scene is not in the frame of :class:`Scene` (axis-aligned slot on y = 0 with its mouth
    towards +y, the kind's goal heading), or None."""
    edges = np.roll(slot, -1, axis=0) - slot
    if not np.all(np.min(np.abs(edges), axis=1) <= FRAME_TOLERANCE):
        return (
            f"field 'slot' is {slot.tolist()}; expected an axis-aligned rectangle (a rotated scene "
            "would give the env a wrong mouth direction: its mouth must face +y)"
        )
    y0, y1 = slot[:, 1].min(), slot[:, 1].max()
    if abs(y0) > FRAME_TOLERANCE:
        return (
            f"field 'slot' spans y = {y0:g} .. {y1:g}; expected its back edge on y = 0 "
            "and its mouth towards +y"
        )
    if bounds[3] - y1 <= 0.0 - bounds[1]:
        return (
            f"field 'bounds' is {bounds.tolist()}: the map reaches further behind the slot (y < 0) than "
            f"beyond its mouth (y > {y1:g}); expected the aisle on the +y side of the slot"
        )
    want = GOAL_HEADINGS[kind]
    off = abs(math.remainder(float(goal[2]) - want, 2 * math.pi))
    if off > HEADING_TOLERANCE:
        return (
            f"field 'goal' has heading {float(goal[2]):.4f} rad; a {kind} goal faces {want:.4f} rad "
            f"({'reversed in, facing the mouth (+y)' if kind == 'bay' else 'along the kerb (+x)'})"
        )
    return None


def _first_non_number(value: Any) -> tuple[bool, Any]:
    """(True, leaf) for the first leaf of nested lists that is not a JSON number, else (False, None).

    bool (a JSON true / false) and str ("3.95") are not numbers, though numpy would convert both."""
    stack = [value]
    while stack:
        v = stack.pop()
        t = type(v)
        if t is float or t is int:
            continue
        if t is list or t is tuple:
            stack.extend(v)
        elif isinstance(v, np.ndarray):
            if v.dtype.kind not in "iuf":
                return True, v
        elif isinstance(v, bool | np.bool_) or not isinstance(v, int | float | np.integer | np.floating):
            return True, v
    return False, None


def _array_field(d: dict, field: str, shape: tuple, index: int, what: str) -> np.ndarray:
    """``d[field]`` as a finite float64 array of ``shape`` (None = any length), or a ValueError.

    Only JSON numbers count: a string such as "3.95" or a boolean is refused, not converted."""
    bad, leaf = _first_non_number(d[field])
    if bad:
        shown = (
            f"array of {leaf.dtype}" if isinstance(leaf, np.ndarray) else f"{leaf!r} ({type(leaf).__name__})"
        )
        raise ValueError(
            f"scene {index}: field '{field}' is not numeric: it holds {shown}; expected {what} of numbers"
        )
    try:
        a = np.asarray(d[field], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"scene {index}: field '{field}' is not a regular array; expected {what}") from None
    if field == "obstacles" and a.size == 0:
        a = a.reshape(0, 4, 2)
    ok = a.ndim == len(shape) and all(s is None or s == n for s, n in zip(shape, a.shape, strict=True))
    if not ok:
        raise ValueError(f"scene {index}: field '{field}' has shape {a.shape}; expected {what}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"scene {index}: field '{field}' contains NaN or infinity")
    return a


def _signed_area(poly: np.ndarray) -> np.ndarray:
    """Shoelace area of (..., K, 2) polygons; positive when the corners run counter-clockwise."""
    x, y = poly[..., 0], poly[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


def _check_choice(name: str, value: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"{name} is {value!r}; expected one of {', '.join(choices)}")
    return value


# ----------------------------------------------------------------------------------------------- files


def save_scenes(
    scenes: Sequence[Scene], path: str | os.PathLike, vehicle: Vehicle = PAPER_SUV, meta: dict | None = None
) -> None:
    """Write ``scenes`` as compact JSON with the schema version.

    The file appears whole or not at all: the JSON goes to a uniquely named temporary file next to
    ``path`` (so concurrent writers never share one), which then replaces ``path`` atomically; on any
    failure the temporary file is removed and an existing ``path`` is left as it was.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; expected the path of a scene file to write")
    doc = {
        "schema_version": SCHEMA_VERSION,
        "vehicle": {"length": vehicle.length, "width": vehicle.width},
        "meta": meta or {},
        "scenes": [s.to_dict() for s in scenes],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tempfile.NamedTemporaryFile(
        "w", dir=path.parent, prefix=f".{path.name}.", suffix=".tmp", delete=False
    )
    try:
        with tmp as f:
            json.dump(doc, f, separators=(",", ":"))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp.name, 0o666 & ~umask)  # the mode open() would give, not mkstemp's 0600
        os.replace(tmp.name, path)
    except BaseException:
        Path(tmp.name).unlink(missing_ok=True)
        raise


def load_scenes(path: str | os.PathLike, vehicle: Vehicle = PAPER_SUV) -> list[Scene]:
    """Read and validate a scene file written by :func:`save_scenes`.

    Malformed or invalid content raises a ValueError that names the scene index and the field or the
    problem (``scene 3: field 'slot' has shape (3, 2)``, ``scene 3: start footprint overlaps an
    obstacle``): every check of :class:`Scene`, footprints with ``vehicle``'s body. The footprint
    checks run batched over the whole file (:func:`scene_problems`), about 0.1 s for the 1,400
    training scenes, so there is no switch to skip them.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"scene file {path} does not exist")
    try:
        with open(path) as f:
            doc = json.load(f, object_pairs_hook=_refuse_duplicate_keys)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    except RecursionError:  # json's decoder recurses once per level of nesting
        raise ValueError(f"{path}: JSON nested too deeply to be a scene file") from None
    except _DuplicateKey as e:
        raise ValueError(f"{path}: {e}") from None
    return scenes_from_document(doc, source=str(path), vehicle=vehicle)


class _DuplicateKey(Exception):
    pass


def _refuse_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict:
    """``json`` hook: an object naming a field twice (JSON keeps the last one silently) is refused."""
    doc: dict = {}
    for key, value in pairs:
        if key in doc:
            raise _DuplicateKey(f"field {key!r} appears twice in one object; expected each field once")
        doc[key] = value
    return doc


FILE_FIELDS = ("schema_version", "vehicle", "meta", "scenes")
"""the fields of a scene file (``meta`` is free-form: what wrote it)"""
SCENE_FIELDS = ("kind", "level", "start", "goal", "slot", "obstacles", "bounds")
"""the fields of one scene"""


def _vehicle_problem(block: Any, vehicle: Vehicle) -> str | None:
    """Why a file's ``vehicle`` block does not name ``vehicle`` (the car whose footprints the loader
    checks and the env drives), or None. The scenes were generated and checked for that car: a file for
    another one is refused, not loaded as the paper's SUV."""
    if not isinstance(block, dict) or set(block) != {"length", "width"}:
        return f"field 'vehicle' is {block!r}; expected {{'length': ..., 'width': ...}} [m]"
    given = (block["length"], block["width"])
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in given):
        return f"field 'vehicle' is {block!r}; expected numbers [m]"
    if any(abs(float(g) - w) > 1e-9 for g, w in zip(given, (vehicle.length, vehicle.width), strict=True)):
        return (
            f"field 'vehicle' is a {given[0]:g} x {given[1]:g} m car; this loader checks and drives the "
            f"{vehicle.length:g} x {vehicle.width:g} m one (scenes are sized for their car)"
        )
    return None


def scenes_from_document(doc: Any, source: str = "scene file", vehicle: Vehicle = PAPER_SUV) -> list[Scene]:
    """Parse and validate the JSON document of a scene file (see :func:`load_scenes`)."""
    if not isinstance(doc, dict) or "scenes" not in doc:
        raise ValueError(f"{source}: expected an object with 'schema_version' and 'scenes'")
    unknown = sorted(set(doc) - set(FILE_FIELDS))
    if unknown:
        raise ValueError(f"{source}: unknown fields {unknown}; a scene file has {list(FILE_FIELDS)}")
    version = doc.get("schema_version")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise ValueError(
            f"{source}: field 'schema_version' is {version!r}; this drip_lite reads version {SCHEMA_VERSION} "
            "(an integer)"
        )
    if not isinstance(doc["scenes"], list):
        raise ValueError(f"{source}: field 'scenes' must be a list")
    if "vehicle" in doc:  # files written by save_scenes name their car; hand-written ones may not
        problem = _vehicle_problem(doc["vehicle"], vehicle)
        if problem:
            raise ValueError(f"{source}: {problem}")
    scenes = []
    for i, d in enumerate(doc["scenes"]):
        try:
            scenes.append(_parse_scene(d, index=i))
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None
    bad = [(i, p) for i, p in enumerate(scene_problems(scenes, vehicle)) if p]
    if bad:
        i, problems = bad[0]
        more = f" (and {len(bad) - 1} more invalid scenes)" if len(bad) > 1 else ""
        raise ValueError(f"{source}: scene {i}: {'; '.join(problems)}{more}")
    return scenes


def scene_problems(scenes: Sequence[Scene], vehicle: Vehicle = PAPER_SUV) -> list[list[str]]:
    """Problems of each scene (empty list = valid): the checks of :func:`validate_scene`, batched in
    numpy with :mod:`drip_lite.geometry` instead of shapely, in the same words.

    Checks: the slot and every obstacle are strictly convex CCW quadrilaterals; the scene frame of
    :class:`Scene`; the goal footprint lies inside the slot (within 1e-6 m, as :func:`validate_scene`)
    and the map and touches no obstacle; the start footprint lies inside the map and touches no
    obstacle. Touching counts as overlap, as in shapely's ``intersects`` (geometry's module docstring).
    """
    problems: list[list[str]] = [[] for _ in scenes]
    if not scenes:
        return problems
    arrays = scene_arrays(scenes, max_obstacles=max(1, max(len(s.obstacles) for s in scenes)))
    obstacles, mask = arrays["obstacles"], arrays["mask"]
    slot_ok = geometry.quads_are_convex(arrays["slot"])
    obstacle_ok = geometry.quads_are_convex(obstacles) | ~mask
    poses = np.stack([arrays["goal"], arrays["start"]], axis=1)  # (S, 2, 3): goal, start
    feet = vehicle.footprint(poses)  # (S, 2, 4, 2) [m]
    b = arrays["bounds"][:, None, None, :]
    inside_map = (
        (feet[..., 0] >= b[..., 0])
        & (feet[..., 1] >= b[..., 1])
        & (feet[..., 0] <= b[..., 2])
        & (feet[..., 1] <= b[..., 3])
    ).all(-1)  # (S, 2); the map is a rectangle and a footprint convex, so its corners decide
    overlaps = geometry.footprints_collide(feet, obstacles, mask)  # (S, 2)
    slot = arrays["slot"]
    edge = np.roll(slot, -1, axis=1) - slot  # (S, 4, 2)
    rel = feet[:, 0, :, None, :] - slot[:, None, :, :]  # (S, corner, edge, 2) goal corners vs slot edges
    left = (edge[:, None, :, 0] * rel[..., 1] - edge[:, None, :, 1] * rel[..., 0]) / np.hypot(
        edge[..., 0], edge[..., 1]
    )[:, None, :]  # signed distance [m] to the left of each edge, i.e. inside a CCW slot
    goal_in_slot = (left >= -1e-6).all(axis=(1, 2))
    for i, scene in enumerate(scenes):
        p = problems[i]
        if not slot_ok[i]:
            p.append("slot is not a convex CCW quadrilateral")
        p.extend(f"obstacles[{k}] is not a convex CCW quadrilateral" for k in np.flatnonzero(~obstacle_ok[i]))
        for j, name in ((0, "goal"), (1, "start")):
            if not inside_map[i, j]:
                p.append(f"{name} footprint leaves the map")
            if overlaps[i, j]:
                p.append(f"{name} footprint overlaps an obstacle")
        if not goal_in_slot[i]:
            p.append("goal footprint is not inside the slot")
        frame = _frame_problem(scene.kind, scene.slot, scene.goal, scene.bounds)
        if frame:
            p.append(frame)
    return problems


# ----------------------------------------------------------------------------------------------- shapes


def rectangle(cx: float, cy: float, length: float, width: float, yaw: float = 0.0) -> np.ndarray:
    """(4, 2) CCW corners of a length x width rectangle centred at (cx, cy), long side along yaw."""
    hx, hy = 0.5 * length, 0.5 * width
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def aabb(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """(4, 2) CCW corners of the axis-aligned box [x0, x1] x [y0, y1]."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def goal_in_slot(slot_centre: tuple[float, float], heading: float, vehicle: Vehicle) -> np.ndarray:
    """Rear-axle pose that centres the car's body on ``slot_centre`` with the given heading."""
    back_to_axle = vehicle.rear_overhang
    centre_offset = 0.5 * vehicle.length - back_to_axle  # body centre ahead of the rear axle [m]
    x = slot_centre[0] - centre_offset * math.cos(heading)
    y = slot_centre[1] - centre_offset * math.sin(heading)
    return np.array([x, y, heading])


# ----------------------------------------------------------------------------------------------- generators

WALL = 0.3  # wall thickness [m]
BAY_DEPTH_EXTRA = 0.8  # bay depth beyond the car length [m] (a 5.3 m bay for the paper's SUV)
PARALLEL_DEPTH_EXTRA = 0.5  # parallel slot depth beyond the car width [m]
PARKED_SCALE = (0.95, 1.05)  # parked cars' size relative to the ego car


class _Builder:
    """Collects obstacles for one scene and rejects overlaps with shapely."""

    def __init__(self, rng: np.random.Generator, vehicle: Vehicle):
        self.rng, self.vehicle = rng, vehicle
        self.obstacles: list[np.ndarray] = []

    def add(self, quad: np.ndarray) -> None:
        self.obstacles.append(np.asarray(quad, dtype=np.float64))

    def parked_car(self, cx: float, cy: float, yaw: float, slot_room: float = 0.0) -> None:
        """A car of ego-like size at (cx, cy); ``slot_room`` [m] of lateral jitter around the centre."""
        scale = self.rng.uniform(*PARKED_SCALE)
        length, width = self.vehicle.length * scale, self.vehicle.width * min(scale, 1.0)
        lateral = self.rng.uniform(-0.5, 0.5) * max(slot_room, 0.0)
        yaw_jitter = self.rng.uniform(-0.04, 0.04)  # [rad], parked cars are not perfectly aligned
        ox, oy = -math.sin(yaw) * lateral, math.cos(yaw) * lateral
        self.add(rectangle(cx + ox, cy + oy, length, width, yaw + yaw_jitter))

    def union(self) -> Polygon:
        return shapely.union_all([Polygon(q) for q in self.obstacles])


def _free_of(geom, polys: Iterable[Polygon], clearance: float) -> bool:
    return all(geom.distance(p) >= clearance for p in polys)


def generate_scene(
    kind: str,
    level: str,
    rng: np.random.Generator,
    vehicle: Vehicle = PAPER_SUV,
    max_tries: int = 200,
    spec: LevelSpec | None = None,
    style: str = "classic",
) -> Scene:
    """One random scene of ``kind`` ('bay' | 'parallel') at ``level`` (Sec. V-A, after HOPE).

    Layout (environment.md, "Scenes"): the slot on y = 0 with a wall behind it, neighbours left and
    right (bay) or behind and ahead (parallel) that are parked cars or walls, an aisle of the level's
    width, the far side of the aisle (a row of parked cars for bays, a wall for a street), and
    ``n_extra`` random rectangular obstacles kept ``mouth_clearance`` away from the slot mouth.
    The start pose is uniform in the aisle (heading uniform for bays, within 25 deg of the lane
    direction for parallel slots) and rejected until its footprint is 0.3 m clear of everything.
    ``spec`` overrides the level's :class:`LevelSpec` (e.g. ``HOPE_LEVELS["parallel"]["hard"]``).

    ``style`` (:data:`STYLES`): ``classic`` is the layout above, the shipped splits'; ``wide`` draws the
    parallel slot from :data:`WIDE_LEVELS`, puts the parallel goal HOPE's 0.1 .. 0.9 m off the kerb in a
    W + 1.0 m deep slot, and builds half the scenes of both kinds in HOPE's open layout (no far row or far
    wall: HOPE's extra obstacles in a band beyond the aisle, or one wall; the start 1 m clear of the row
    and of the band, heading N(0, 30 deg) along the row); ``hope`` is :func:`generate_hope_scene`. A
    ``classic`` scene draws exactly the random numbers it drew before the styles existed.
    """
    if _check_choice("style", style, STYLES) == "hope":
        if spec is not None:
            raise ValueError("the 'hope' style takes HOPE's figures (HOPE_SPECS), not a LevelSpec")
        return generate_hope_scene(kind, level, rng, vehicle, max_tries)
    spec = level_spec(kind, level, vehicle, style) if spec is None else spec
    for _ in range(max_tries):
        scene = (_bay if kind == "bay" else _parallel)(spec, rng, vehicle, level, style == "wide")
        if scene is not None:
            return scene
    raise RuntimeError(f"could not generate a valid {kind}/{level} scene in {max_tries} tries")


def _hope_gap(rng: np.random.Generator) -> float:
    """HOPE's goal depth [m]: kerb (or wall) to the car's near side, 0.1 .. 0.9 m (:data:`HOPE_GAP_MEAN`)."""
    return HOPE_MIN_CLEARANCE + _clipped_normal(rng, HOPE_GAP_MEAN, HOPE_GAP_STD, 0.0, HOPE_GAP_SPAN)


def _clipped_normal(rng: np.random.Generator, mean: float, std: float, low: float, high: float) -> float:
    """HOPE's ``random_gaussian_num``: N(mean, std^2) clipped to [low, high] (not truncated: the ends
    carry the clipped mass)."""
    return float(np.clip(rng.normal(mean, std), low, high))


def _along_row_heading(rng: np.random.Generator, both_ways: bool) -> float:
    """HOPE's start heading [rad]: N(0, (pi/6)^2) clipped to +-pi/2, turned round with probability 0.5
    when ``both_ways`` (bays; a parallel scene is mirrored instead, so its start faces +x)."""
    heading = _clipped_normal(rng, 0.0, math.pi / 6, -math.pi / 2, math.pi / 2)
    if both_ways and rng.uniform() < 0.5:
        heading = math.remainder(heading + math.pi, 2 * math.pi)
    return heading


def _band_obstacles(
    rng: np.random.Generator, vehicle: Vehicle, half_x: float, y0: float, n: int
) -> list[np.ndarray]:
    """HOPE's extra obstacles beyond the aisle: ``n`` tries at a car-sized box at a uniform pose in
    ``[-half_x + 2, half_x - 2] x [y0 + 2, y0 + 6]``, any yaw, each corner moved by U(0, 0.5) m in x and y;
    a box that crosses the band ``[-half_x, half_x] x [y0, y0 + 8]``'s edge or touches an earlier one is
    dropped (so a band holds up to ``n``), as HOPE's generator does."""
    edge = box(-half_x, y0, half_x, y0 + HOPE_BAND_DEPTH).exterior
    out: list[np.ndarray] = []
    for _ in range(n):
        pose = np.array(
            [
                rng.uniform(-half_x + 2.0, half_x - 2.0),
                rng.uniform(y0 + 2.0, y0 + 6.0),
                rng.uniform(0.0, 2 * math.pi),
            ]
        )
        quad = vehicle.footprint(pose) + 0.5 * rng.uniform(size=(4, 2))
        poly = Polygon(quad)
        if poly.intersects(edge) or any(poly.intersects(Polygon(q)) for q in out):
            continue
        out.append(quad)
    return out


def _bay(
    spec: LevelSpec, rng: np.random.Generator, vehicle: Vehicle, level: str, wide: bool = False
) -> Scene | None:
    L, W = vehicle.length, vehicle.width
    slot_w = W + rng.uniform(*spec.slot_extra)  # [m]
    depth = L + BAY_DEPTH_EXTRA  # [m]
    aisle = spec.aisle
    half_x = 12.0  # map half-width [m]
    far_row = depth + aisle  # y of the far row's front line [m]
    open_layout = wide and rng.uniform() < OPEN_LAYOUT_PROB
    bounds = np.array([-half_x, -WALL, half_x, far_row + depth + WALL])
    b = _Builder(rng, vehicle)
    b.add(aabb(-half_x, -WALL, half_x, 0.0))  # wall behind the own row
    if not open_layout:
        b.add(aabb(-half_x, far_row + depth, half_x, far_row + depth + WALL))  # wall behind the far row
    # own row: neighbours next to the slot, then cars further out; the neighbours use the same width
    for side in (-1, 1):
        if rng.uniform() < 0.15:  # a wall (pillar line) right at the slot's side instead of a car
            x_in = side * slot_w / 2
            b.add(aabb(min(x_in, x_in + side * WALL), 0.0, max(x_in, x_in + side * WALL), depth))
            continue
        for k in range(1, 4):
            if k > 1 and rng.uniform() < 0.3:
                continue  # an empty bay further out
            cx = side * (slot_w / 2 + (k - 0.5) * slot_w)
            yaw = math.pi / 2 if rng.uniform() < 0.5 else -math.pi / 2
            b.parked_car(cx, depth / 2, yaw, slot_room=slot_w - W)
    slot = aabb(-slot_w / 2, 0.0, slot_w / 2, depth)
    goal = goal_in_slot((0.0, depth / 2), math.pi / 2, vehicle)  # reversed in: heading out of the slot
    mouth = shapely.LineString([(-slot_w / 2, depth), (slot_w / 2, depth)])
    if open_layout:  # HOPE's: the aisle's far side is a band of obstacles (or a wall), the start near the row
        return _finish_open(
            "bay", level, spec, rng, vehicle, b, slot, goal, mouth, half_x, far_row, 7.5, depth
        )
    # far row of bays facing the aisle
    x = -half_x + rng.uniform(0.0, 2.0)
    while x + 2.6 < half_x:
        far_w = rng.uniform(2.4, 3.0)
        if rng.uniform() < 0.75:
            yaw = math.pi / 2 if rng.uniform() < 0.5 else -math.pi / 2
            b.parked_car(x + far_w / 2, far_row + depth / 2, yaw, slot_room=far_w - W)
        x += far_w
    start_box = (-9.0, depth + 0.6, 9.0, far_row - 0.6)  # rear-axle sampling box [m]
    extra_box = (-half_x, depth - 1.0, half_x, far_row + 1.0)
    return _finish(
        "bay",
        level,
        spec,
        rng,
        vehicle,
        b,
        slot,
        goal,
        bounds,
        start_box,
        (-math.pi, math.pi),
        mouth,
        extra_box,
    )


def _finish_open(
    kind: str,
    level: str,
    spec: LevelSpec,
    rng: np.random.Generator,
    vehicle: Vehicle,
    b: _Builder,
    slot: np.ndarray,
    goal: np.ndarray,
    mouth,
    half_x: float,
    y0: float,
    start_half_x: float,
    row_top: float,
) -> Scene | None:
    """:func:`_finish` for HOPE's open layout (the ``wide`` style): the aisle's far side from y = ``y0`` is
    one wall with probability :data:`HOPE_WALL_PROB`, else :func:`_band_obstacles` (the level's ``n_extra``
    tries, instead of our extras in the aisle); the map ends with the band; the start lies within
    ``start_half_x`` [m] of the slot along the row, 1 m clear of the row (its front at ``row_top``) and of
    the far side, heading :func:`_along_row_heading` (either way for a bay; a parallel start faces +x)."""
    if rng.uniform() < HOPE_WALL_PROB:
        b.add(aabb(-half_x, y0, half_x, y0 + WALL))
    else:
        for quad in _band_obstacles(rng, vehicle, half_x, y0, spec.n_extra):
            b.add(quad)
    bay = kind == "bay"
    return _finish(
        kind,
        level,
        replace(spec, n_extra=0),
        rng,
        vehicle,
        b,
        slot,
        goal,
        np.array([-half_x, -WALL, half_x, y0 + HOPE_BAND_DEPTH]),
        (-start_half_x, row_top + 1.0, start_half_x, y0 - 1.0),
        (-math.pi, math.pi) if bay else (-math.pi / 2, math.pi / 2),
        mouth,
        (0.0, 0.0, 0.0, 0.0),  # no extras in the aisle (n_extra = 0 above)
        draw_heading=lambda r: _along_row_heading(r, both_ways=bay),
    )


def _parallel(
    spec: LevelSpec, rng: np.random.Generator, vehicle: Vehicle, level: str, wide: bool = False
) -> Scene | None:
    L, W = vehicle.length, vehicle.width
    slot_len = L + rng.uniform(*spec.slot_extra)  # [m]
    depth = W + (WIDE_PARALLEL_DEPTH_EXTRA if wide else PARALLEL_DEPTH_EXTRA)  # kerb to lane [m]
    lane = spec.aisle
    half_x = 15.0
    top = depth + lane
    open_layout = wide and rng.uniform() < OPEN_LAYOUT_PROB
    kerb_gap = _hope_gap(rng) if wide else PARALLEL_DEPTH_EXTRA / 2  # kerb to the car's side [m]
    bounds = np.array([-half_x, -WALL, half_x, top + WALL])
    b = _Builder(rng, vehicle)
    b.add(aabb(-half_x, -WALL, half_x, 0.0))  # kerb wall
    if not open_layout:
        b.add(aabb(-half_x, top, half_x, top + WALL))  # far side of the street
    for side in (-1, 1):  # -1: the neighbour behind the slot, +1: ahead of it
        if rng.uniform() < 0.15:  # a wall (e.g. a driveway edge) right at the slot's end
            x_in = side * slot_len / 2
            b.add(aabb(min(x_in, x_in + side * WALL), 0.0, max(x_in, x_in + side * WALL), depth))
            continue
        edge = side * slot_len / 2  # the neighbour's near bumper touches the slot's end
        for k in range(3):
            scale = rng.uniform(*PARKED_SCALE)
            length = L * scale
            cx = edge + side * length / 2
            if k == 0 or rng.uniform() < 0.7:
                lateral = rng.uniform(0.0, depth - W * min(scale, 1.0) - 0.05)
                width = W * min(scale, 1.0)
                b.add(
                    rectangle(cx, 0.05 + lateral * 0.5 + width / 2, length, width, rng.uniform(-0.03, 0.03))
                )
            edge = edge + side * (length + rng.uniform(0.8, 2.5))
    slot = aabb(-slot_len / 2, 0.0, slot_len / 2, depth)
    goal = goal_in_slot((0.0, kerb_gap + W / 2), 0.0, vehicle)  # classic: kerb_gap + W / 2 = depth / 2
    mouth = shapely.LineString([(-slot_len / 2, depth), (slot_len / 2, depth)])
    if open_layout:  # HOPE's: no far wall, obstacles beyond the lane (or a wall), the start along the lane
        return _finish_open(
            "parallel", level, spec, rng, vehicle, b, slot, goal, mouth, half_x, top, 9.0, depth
        )
    start_box = (-12.0, depth + 0.9, 5.0, top - 0.9)
    extra_box = (-half_x, depth - 0.5, half_x, top)
    return _finish(
        "parallel",
        level,
        spec,
        rng,
        vehicle,
        b,
        slot,
        goal,
        bounds,
        start_box,
        (-math.radians(25), math.radians(25)),
        mouth,
        extra_box,
        # a street must stay passable: extras leave a through lane W + 0.6 m wide along its middle
        keep_free=box(-half_x, depth + lane / 2 - (W + 0.6) / 2, half_x, depth + lane / 2 + (W + 0.6) / 2),
    )


def _finish(
    kind,
    level,
    spec,
    rng,
    vehicle,
    b,
    slot,
    goal,
    bounds,
    start_box,
    heading_range,
    mouth,
    extra_box,
    keep_free: Polygon | None = None,
    draw_heading=None,
) -> Scene | None:
    """Add extra obstacles and a start pose, round, validate; None when this draw is rejected.
    ``draw_heading(rng)`` draws the start heading [rad] (default uniform in ``heading_range``)."""
    slot_poly = Polygon(slot)
    goal_poly = Polygon(vehicle.footprint(goal))
    map_poly = box(*bounds)
    # a neighbour placed with jitter must leave the goal footprint free; otherwise redraw the scene
    if not _free_of(goal_poly, (Polygon(q) for q in b.obstacles), 0.05):
        return None
    # random extra obstacles (pillars, bins, kerb stones): HOPE's 3 / 5 / 8
    placed, attempts = 0, 0
    while placed < spec.n_extra and attempts < 400:
        attempts += 1
        size = rng.uniform([0.3, 0.3], [1.5, 1.0])
        c = rng.uniform(extra_box[:2], extra_box[2:])
        quad = rectangle(c[0], c[1], size[0], size[1], rng.uniform(-math.pi, math.pi))
        poly = Polygon(quad)
        if not map_poly.contains(poly) or poly.distance(mouth) < spec.mouth_clearance:
            continue
        if keep_free is not None and poly.intersects(keep_free):
            continue
        if poly.distance(slot_poly) < 0.3 or any(poly.distance(Polygon(q)) < 0.2 for q in b.obstacles):
            continue
        b.add(quad)
        placed += 1
    if placed < spec.n_extra:
        return None
    obstacles_union = b.union()
    for _ in range(200):
        xy = rng.uniform(start_box[:2], start_box[2:])
        heading = rng.uniform(*heading_range) if draw_heading is None else draw_heading(rng)
        start = np.array([xy[0], xy[1], heading])
        start_poly = Polygon(vehicle.footprint(start))
        if (
            map_poly.contains(start_poly.buffer(0.3))
            and start_poly.distance(obstacles_union) >= 0.3
            and np.hypot(*(start[:2] - goal[:2])) >= 4.0
        ):
            break
    else:
        return None
    scene = Scene(kind, level, start, goal, slot, np.stack(b.obstacles), bounds)
    try:  # round to the files' grid, then validate what is stored: as load_scenes will, and with shapely
        scene = Scene.from_dict(scene.rounded().to_dict(), vehicle=vehicle)
    except ValueError:
        return None
    problems = validate_scene(scene, vehicle)
    return None if problems else scene


def generate_hope_scene(
    kind: str, level: str, rng: np.random.Generator, vehicle: Vehicle = PAPER_SUV, max_tries: int = 200
) -> Scene:
    """One scene by HOPE's generation rules (the ``hope`` style; environment.md, "Scene styles").

    Written afresh from the facts of HOPE's ``parking_map_normal.py`` and ``configs.py`` (GPL; read, not
    copied), with this car's size and :data:`HOPE_SPECS`' figures:

    * a wall behind the slot row (its front on y = 0); the goal car (rear-axle pose) 0.1 .. 0.9 m off it
      (:func:`_hope_gap` after HOPE's rule, measured from the nearer corner), its heading
      N(goal, (pi/36)^2) clipped to +-pi/12 of the kind's goal heading;
    * on each side (left first) with probability 0.5 a block reaching the map's end, whose near edge
      runs between two points drawn around the goal's near corners (angle N about the outward direction,
      clipped to +-15 deg; distance N about the middle of its range, clipped), else a parked car at a
      uniform gap with a heading and kerb gap drawn like the goal's, and beyond it 3 (bay) or 2 (parallel)
      more cars, each kept with probability 0.7; the draw is repeated unless the two gaps beside the goal
      sum to the level's slot range and each is >= 0.1 m, and nothing touches the goal;
    * beyond the aisle (the level's width from the outermost obstacle + 0.1 m): one wall with probability
      0.2, else HOPE's band of car-sized obstacles (:func:`_band_obstacles`);
    * the start uniform in x within half the row's length and in y from 1 m off the row to 1 m before the
      aisle's far side, its heading :func:`_along_row_heading`, redrawn until it touches neither an
      obstacle nor the goal box; a parallel goal is turned round to face the way the start does;
    * the map: the rectangle 10 m beyond the start and goal rear axles (HOPE's bounds).

    Then converted rigidly into the frame of :class:`Scene`: a parallel scene whose goal faces -x is
    mirrored, the whole scene is rotated about the goal so that the goal heading is exact, and the slot
    (which HOPE does not have; its success is 95 % overlap with the goal box) is the goal footprint grown
    by :data:`HOPE_SLOT_MARGIN`, its back edge on y = 0. Levels: normal / medium / hard are HOPE's Normal /
    Complex / Extrem; HOPE has no hard bay (ValueError).
    """
    _check_choice("kind", kind, KINDS)
    _check_choice("level", level, LEVEL_NAMES)
    if level not in HOPE_SPECS[kind]:
        raise ValueError(
            f"HOPE has no {level} ({HOPE_LEVEL_NAMES[level]}) {kind} level; its cells are {list(HOPE_CELLS)}"
        )
    for _ in range(max_tries):
        scene = _hope_draw(kind, level, rng, vehicle)
        if scene is not None:
            return scene
    raise RuntimeError(f"could not generate a valid hope-style {kind}/{level} scene in {max_tries} tries")


def _hope_point(rng: np.random.Generator, origin, angle: tuple[float, float], radius: tuple[float, float]):
    """HOPE's ``get_rand_pos``: a point at a clipped-normal angle [rad] and distance [m] from ``origin``."""
    a = _clipped_normal(rng, sum(angle) / 2, (angle[1] - angle[0]) / 4, *angle)
    r = _clipped_normal(rng, sum(radius) / 2, (radius[1] - radius[0]) / 4, *radius)
    return (float(origin[0]) + math.cos(a) * r, float(origin[1]) + math.sin(a) * r)


def _hope_car(rng: np.random.Generator, vehicle: Vehicle, x: float, kind: str) -> np.ndarray:
    """A HOPE neighbour car at rear-axle x [m] (bay: its centre line; parallel: its rear axle): heading
    and kerb gap drawn as the goal's; returns its rear-axle pose."""
    yaw = _hope_heading(rng, kind)
    near = vehicle.footprint(np.array([x, 0.0, yaw]))[[0, 3] if kind == "bay" else [0, 1], 1]
    low = -near.min() + HOPE_MIN_CLEARANCE
    y = _clipped_normal(rng, low + HOPE_GAP_MEAN, HOPE_GAP_STD, low, low + HOPE_GAP_SPAN)
    return np.array([x, y, yaw])


def _hope_heading(rng: np.random.Generator, kind: str) -> float:
    """HOPE's heading of a parked car or the goal [rad]: N(pi/2 | 0, (pi/36)^2) clipped to +-pi/12."""
    mean = GOAL_HEADINGS[kind]
    return _clipped_normal(rng, mean, math.pi / 36, mean - math.pi / 12, mean + math.pi / 12)


def _hope_draw(kind: str, level: str, rng: np.random.Generator, vehicle: Vehicle) -> Scene | None:
    """One draw of :func:`generate_hope_scene`; None when HOPE's generator would redraw, or when the
    converted scene fails the checks of :class:`Scene`."""
    bay = kind == "bay"
    L, W = vehicle.length, vehicle.width
    extra, aisle, n_obst = HOPE_SPECS[kind][level]
    half = 15.0 if bay else 18.0  # half length of the row [m]
    car_size = W if bay else L  # the neighbours' pitch along the row, beyond their gap [m]
    obstacles: list[np.ndarray] = [aabb(-half, -1.0, half, 0.0)]  # the wall or kerb behind the row
    goal = _hope_car(rng, vehicle, 0.0, kind)
    goal_fp = vehicle.footprint(goal)  # rear right, front right, front left, rear left [m]
    goal_poly = Polygon(goal_fp)
    # the corners facing each neighbour: bay left = -x side (left of a car facing +y), parallel left = behind
    left_pts, right_pts = ((2, 3), (1, 0)) if bay else ((3, 0), (2, 1))
    # left side
    r_max = extra[1] * 4 / 5
    r_min = (extra[1] if bay else extra[0]) / 5
    if rng.uniform() < 0.5:  # a block to the row's end
        p = _hope_point(rng, goal_fp[left_pts[0]], (math.pi * 11 / 12, math.pi * 13 / 12), (r_min, r_max))
        q = _hope_point(rng, goal_fp[left_pts[1]], (math.pi * 11 / 12, math.pi * 13 / 12), (r_min, r_max))
        left = np.array((p, q, (-half, 0.0), (-half, p[1])))
        cars = []
    else:
        x = -(car_size + rng.uniform(r_min, r_max))
        pose = _hope_car(rng, vehicle, x, kind)
        left = vehicle.footprint(pose)
        cars = _hope_row(rng, vehicle, kind, pose, -1.0, car_size, (r_min, r_max), 3 if bay else 2)
    obstacles.append(left)
    obstacles.extend(cars)
    d_left = goal_poly.distance(Polygon(_ccw(left)))
    # right side: its gap range is what the left gap leaves of the slot range
    r_min = max(extra[0] - d_left, 0.0) + HOPE_MIN_CLEARANCE
    r_max = max(extra[1] - d_left, 0.0) + HOPE_MIN_CLEARANCE
    if rng.uniform() < 0.5:
        p = _hope_point(rng, goal_fp[right_pts[0]], (-math.pi / 12, math.pi / 12), (r_min, r_max))
        q = _hope_point(rng, goal_fp[right_pts[1]], (-math.pi / 12, math.pi / 12), (r_min, r_max))
        right = np.array(((half, p[1]), (half, 0.0), q, p))
        cars = []
    else:
        x = car_size + rng.uniform(r_min, r_max)
        pose = _hope_car(rng, vehicle, x, kind)
        right = vehicle.footprint(pose)
        cars = _hope_row(rng, vehicle, kind, pose, 1.0, car_size, (r_min, r_max), 3 if bay else 2)
    obstacles.append(right)
    obstacles.extend(cars)
    d_right = goal_poly.distance(Polygon(_ccw(right)))
    if not (extra[0] <= d_left + d_right <= extra[1]) or min(d_left, d_right) < HOPE_MIN_CLEARANCE:
        return None
    polys = [Polygon(_ccw(q)) for q in obstacles]
    if any(poly.intersects(goal_poly) for poly in polys):
        return None
    # beyond the aisle
    row_top = max(float(q[:, 1].max()) for q in obstacles) + HOPE_MIN_CLEARANCE  # [m]
    far = aisle + row_top
    if rng.uniform() < HOPE_WALL_PROB:
        far_side = [aabb(-half, far + HOPE_MIN_CLEARANCE, half, far + 2 * HOPE_MIN_CLEARANCE)]
    else:
        far_side = _band_obstacles(rng, vehicle, half, far, n_obst)
    obstacles.extend(far_side)
    polys.extend(Polygon(_ccw(q)) for q in far_side)
    # the start
    for _ in range(200):
        start = np.array(
            [
                rng.uniform(-half / 2, half / 2),
                rng.uniform(row_top + 1.0, far - 1.0),
                _along_row_heading(rng, both_ways=True),
            ]
        )
        start_poly = Polygon(vehicle.footprint(start))
        if not start_poly.intersects(goal_poly) and not any(start_poly.intersects(p) for p in polys):
            break
    else:
        return None
    return _hope_to_frame(kind, level, start, goal, obstacles, vehicle)


def _hope_row(
    rng: np.random.Generator,
    vehicle: Vehicle,
    kind: str,
    pose: np.ndarray,
    side: float,
    car_size: float,
    gap: tuple[float, float],
    n: int,
) -> list[np.ndarray]:
    """HOPE's cars beyond a neighbour car: ``n`` more places along the row (pitch car size + 0.1 m + a
    uniform gap, kerb gap walking by N(0, 0.05^2) clipped to +-0.1 m), each occupied with probability 0.7."""
    x, y = float(pose[0]), float(pose[1])
    cars = []
    for _ in range(n):
        x += side * (car_size + HOPE_MIN_CLEARANCE + rng.uniform(*gap))
        y += _clipped_normal(rng, 0.0, 0.05, -0.1, 0.1)
        yaw = _hope_heading(rng, kind)
        car = vehicle.footprint(np.array([x, y, yaw]))
        if rng.uniform() < 0.7:
            cars.append(car)
    return cars


def _ccw(quad: np.ndarray) -> np.ndarray:
    """``quad`` with counter-clockwise corners (reversed if they run clockwise)."""
    quad = np.asarray(quad, dtype=np.float64)
    return quad if _signed_area(quad) > 0 else quad[::-1].copy()


def _hope_to_frame(
    kind: str,
    level: str,
    start: np.ndarray,
    goal: np.ndarray,
    obstacles: list[np.ndarray],
    vehicle: Vehicle,
) -> Scene | None:
    """A HOPE-rule draw moved rigidly into the frame of :class:`Scene` (:func:`generate_hope_scene`)."""
    start, goal = start.astype(np.float64).copy(), goal.astype(np.float64).copy()
    quads = np.stack([_ccw(q) for q in obstacles])  # (M, 4, 2)
    if kind == "parallel" and math.cos(float(start[2])) < 0:
        # HOPE turns the goal round to face the start's way; the mirror x -> -x does that in our frame
        # (the goal box stays where it is: the rear axle moves to the other end of the body)
        centre = vehicle.centres(goal)
        goal = np.array([2 * centre[0] - goal[0], 2 * centre[1] - goal[1], goal[2] + math.pi])
        mirror = np.array([-1.0, 1.0])
        quads = quads * mirror
        quads = quads[:, ::-1].copy()  # a mirror reverses the corner order
        start = np.array([-start[0], start[1], math.pi - start[2]])
        goal = np.array([-goal[0], goal[1], math.pi - goal[2]])
    turn = GOAL_HEADINGS[kind] - float(goal[2])  # rotate about the goal's rear axle [rad]
    c, s_ = math.cos(turn), math.sin(turn)
    rot = np.array([[c, -s_], [s_, c]])

    def move(points: np.ndarray) -> np.ndarray:
        return (points - goal[:2]) @ rot.T + goal[:2]

    quads = move(quads)
    start = np.array([*move(start[:2]), math.remainder(float(start[2]) + turn, 2 * math.pi)])
    goal = np.array([goal[0], goal[1], GOAL_HEADINGS[kind]])
    fp = vehicle.footprint(goal)
    m = HOPE_SLOT_MARGIN
    lo, hi = fp.min(axis=0) - m, fp.max(axis=0) + m
    shift = np.array([-goal[0], -lo[1]])  # goal on x = 0, the slot's back edge on y = 0
    quads, start[:2], goal[:2] = quads + shift, start[:2] + shift, goal[:2] + shift
    slot = aabb(lo[0] + shift[0], 0.0, hi[0] + shift[0], hi[1] + shift[1])
    xy = np.stack([start[:2], goal[:2]])
    bounds = np.array([*np.floor(xy.min(axis=0) - 10.0), *np.ceil(xy.max(axis=0) + 10.0)])
    if not geometry.quads_are_convex(quads).all():
        return None
    scene = Scene(kind, level, start, goal, slot, quads, bounds)
    try:  # round to the files' grid, then validate what is stored (as generate_scene does)
        scene = Scene.from_dict(scene.rounded().to_dict(), vehicle=vehicle)
    except ValueError:
        return None
    return None if validate_scene(scene, vehicle) else scene


def generate_hope_scenes(
    n: int, seed: int, vehicle: Vehicle = PAPER_SUV, progress: bool = False
) -> list[Scene]:
    """``n`` hope-style scenes dealt over :data:`HOPE_CELLS` in turn (scene i is cell i mod 5), scene i
    drawn from ``numpy.random.default_rng([seed, i])``."""
    it = range(n)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="scenes hope-style", unit="scene")
    cells = HOPE_CELLS
    return [
        generate_hope_scene(*cells[i % len(cells)], np.random.default_rng([seed, i]), vehicle) for i in it
    ]


def validate_scene(scene: Scene, vehicle: Vehicle = PAPER_SUV) -> list[str]:
    """Problems of ``scene`` found with shapely (empty list = valid).

    Checks: every obstacle and the slot are convex CCW quadrilaterals of positive area; the goal
    footprint lies inside the slot and the map and touches no obstacle; the start footprint lies
    inside the map and touches no obstacle; the scene frame of :class:`Scene`. The reference for
    :func:`scene_problems`, which :func:`load_scenes` runs.
    """
    problems = []
    for name, quad in [("slot", scene.slot)] + [
        (f"obstacles[{i}]", q) for i, q in enumerate(scene.obstacles)
    ]:
        poly = Polygon(quad)
        if _signed_area(quad) <= 0 or not poly.is_valid or abs(poly.convex_hull.area - poly.area) > 1e-9:
            problems.append(f"{name} is not a convex CCW quadrilateral")
    map_poly = box(*scene.bounds)
    obstacles = shapely.union_all([Polygon(q) for q in scene.obstacles])
    for name, pose in (("goal", scene.goal), ("start", scene.start)):
        fp = Polygon(vehicle.footprint(pose))
        if not map_poly.contains(fp):
            problems.append(f"{name} footprint leaves the map")
        if fp.intersects(obstacles):
            problems.append(f"{name} footprint overlaps an obstacle")
    if not Polygon(scene.slot).buffer(1e-6).contains(Polygon(vehicle.footprint(scene.goal))):
        problems.append("goal footprint is not inside the slot")
    frame = _frame_problem(scene.kind, scene.slot, scene.goal, scene.bounds)
    if frame:
        problems.append(frame)
    return problems


def split_levels(split: str, n: int) -> list[str]:
    """Levels of an ``n``-scene split: 'test' has equal thirds; other splits the paper's 2:3:2
    (hard : medium : normal, Sec. V-A), largest remainders first. Returned in order hard, medium, normal."""
    weights = np.array([1, 1, 1]) if split == "test" else np.array([2, 3, 2])
    exact = n * weights / weights.sum()
    counts = np.floor(exact).astype(int)
    for i in np.argsort(-(exact - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    return [lvl for lvl, c in zip(("hard", "medium", "normal"), counts, strict=True) for _ in range(c)]


def generate_scenes(
    n: int,
    seed: int,
    split: str = "train",
    vehicle: Vehicle = PAPER_SUV,
    progress: bool = False,
    style: str = "classic",
) -> list[Scene]:
    """``n`` scenes of a split (levels by :func:`split_levels`, kinds alternating bay / parallel) in
    ``style`` (:data:`STYLES`; ``hope`` deals its five cells in turn instead, :func:`generate_hope_scenes`).

    Scene i draws from ``numpy.random.default_rng([seed, i])``, so a scene does not depend on how
    many scenes come before it.
    """
    if _check_choice("style", style, STYLES) == "hope":
        return generate_hope_scenes(n, seed, vehicle, progress)
    levels = split_levels(split, n)
    it = range(n)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc=f"scenes {split}", unit="scene")
    return [
        generate_scene(KINDS[i % 2], levels[i], np.random.default_rng([seed, i]), vehicle, style=style)
        for i in it
    ]


def scene_arrays(scenes: Sequence[Scene], max_obstacles: int | None = None) -> dict[str, np.ndarray]:
    """Stack scenes into padded arrays for the batched env: ``obstacles (S, M, 4, 2)``, ``mask (S, M)``,
    ``start, goal (S, 3)``, ``slot (S, 4, 2)``, ``bounds (S, 4)``, ``kind_is_bay (S,)`` bool, ``level (S,)``
    int index into :data:`LEVEL_NAMES`. Padding obstacles are far-away unit squares with mask False."""
    m = max(len(s.obstacles) for s in scenes) if max_obstacles is None else max_obstacles
    S = len(scenes)
    obstacles = np.tile(aabb(1e6, 1e6, 1e6 + 1, 1e6 + 1), (S, m, 1, 1))
    mask = np.zeros((S, m), dtype=bool)
    for i, s in enumerate(scenes):
        k = len(s.obstacles)
        if k > m:
            raise ValueError(f"scene {i}: {k} obstacles; more than max_obstacles={m}")
        obstacles[i, :k] = s.obstacles
        mask[i, :k] = True
    return {
        "obstacles": obstacles,
        "mask": mask,
        "start": np.stack([s.start for s in scenes]),
        "goal": np.stack([s.goal for s in scenes]),
        "slot": np.stack([s.slot for s in scenes]),
        "bounds": np.stack([s.bounds for s in scenes]),
        "kind_is_bay": np.array([s.kind == "bay" for s in scenes]),
        "level": np.array([LEVEL_NAMES.index(s.level) for s in scenes]),
    }
