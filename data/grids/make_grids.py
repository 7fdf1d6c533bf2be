"""Write the three synthetic occupancy grids of data/grids/ and a witness plan for each.

    PYTHONPATH=. OMP_NUM_THREADS=1 .venv/bin/python data/grids/make_grids.py [--seed 0] [--out data/grids]

The grids mirror the three real-world scenarios of the paper (Sec. V, "Planning Case Study on Real-World
Parking Scenarios"; data/grids/README.md says how, and that they are synthetic, not LiDAR captures):

1. ``garage_bay``: a perpendicular slot in an underground garage, pillars and parked cars around it;
2. ``garage_turnaround``: the car starts facing the row of bays, against the slot's direction (the goal
   faces the aisle), in a dead-end aisle, so it must reorient first;
3. ``wall_protrusion``: a slot against a side wall with a column protruding into the aisle in front of it.

Grid k draws its noise from ``numpy.random.default_rng([seed, k])``: parked cars as imperfect blobs
(size, yaw and position jitter, rounded corners, mirrors seen or not, a bite missing where the sensor
saw no return), isolated false returns (speckle, kept off the slot and the start) and a missing wall
segment. Every grid is checked by ``drip_lite.grids.load_grid`` and searched with
``drip_lite.planners.search_plan`` (beam 48; beam 128 with steps 1, 0.5, 0.25 s_max if that fails); the
found plan, as the env's normalised actions, is stored under ``witness`` in the grid's JSON, and
tests/test_grids.py replays it.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from drip_lite.env import EnvConfig, ParkingCore, ParkingEnv
from drip_lite.grids import (
    PNG_FREE,
    PNG_UNKNOWN,
    GridCanvas,
    SlotSpec,
    load_grid,
    replay_actions,
    save_grid,
)
from drip_lite.planners import search_plan
from drip_lite.scenes import Scene
from drip_lite.vehicle import PAPER_SUV, wrap_angle

RESOLUTION = 0.1  # [m / cell]
L, W = PAPER_SUV.length, PAPER_SUV.width  # ego car [m]
BAY_DEPTH = 5.3  # [m], L + 0.8 as the generator's bays
WALL = 0.3  # [m]
SPECKLE = 15  # isolated false returns per grid
START2 = (10.4, -5.5, 0.25)  # scenario 2's start: x [m], y relative to the slot centre [m], heading [rad]
SLOT3 = {"width": 2.4, "column": (1.4, 2.0, 1.0), "start": [2.6, -1.5, -math.pi / 2]}
"""scenario 3: slot width [m]; the column's x range and reach from the wall [m]; the start pose"""
SEARCHES = ({"beam": 48, "step_fractions": (1.0,)}, {"beam": 128, "step_fractions": (1.0, 0.5, 0.25)})


def parked_car(canvas: GridCanvas, cx: float, cy: float, yaw: float, rng: np.random.Generator) -> None:
    """A parked car as a LiDAR grid shows it: a rounded blob of jittered size and yaw, mirrors seen or
    not, sometimes a bite missing from the far side (no return there)."""
    length, width = L * rng.uniform(0.95, 1.04), W * rng.uniform(0.96, 1.03)  # [m]
    yaw = yaw + rng.uniform(-0.02, 0.02)  # [rad]
    canvas.rounded_rectangle(cx, cy, length, width, yaw, corner_radius=rng.uniform(0.2, 0.35))
    c, s = math.cos(yaw), math.sin(yaw)
    for side in (-1.0, 1.0):
        if rng.uniform() < 0.4:  # a side mirror, 0.2 m beyond the body
            along, across = 0.2 * length, side * (width / 2 + 0.08)
            canvas.rounded_rectangle(
                cx + c * along - s * across, cy + s * along + c * across, 0.25, 0.18, yaw
            )
    if rng.uniform() < 0.4:  # a missing corner: the sensor saw no return there
        along = rng.choice([-1.0, 1.0]) * (length / 2 - 0.3)
        across = rng.choice([-1.0, 1.0]) * (width / 2 - 0.2)
        canvas.rounded_rectangle(
            cx + c * along - s * across, cy + s * along + c * across, 0.9, 0.5, yaw, 0.2, value=PNG_FREE
        )


def bay_car(canvas, x0, x1, y_back, facing_up, rng, side=1.0) -> None:
    """A car parked in the bay [x0, x1] whose back edge is at y_back (side = +1: the bay extends to
    +y from it, -1: to -y), nose out or in at random."""
    cx = 0.5 * (x0 + x1) + rng.uniform(-0.15, 0.15)
    cy = y_back + side * (rng.uniform(0.25, 0.5) + L / 2)
    parked_car(canvas, cx, cy, math.pi / 2 if facing_up else -math.pi / 2, rng)


def keep_out(slot: dict, start) -> list[np.ndarray]:
    """Polygons the speckle stays out of: the slot and the start footprint, each grown by 0.5 m."""
    grown = SlotSpec(tuple(slot["centre"]), slot["mouth_heading"], slot["width"] + 1.0, slot["depth"] + 1.0)
    return [grown.corners(), PAPER_SUV.footprint(np.asarray(start, dtype=float), margin=0.5)]


def garage_bay(rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Scenario 1: a perpendicular slot between a pillar and a parked car, in a two-row garage."""
    cv = GridCanvas(28.0, 17.7, RESOLUTION)
    for box in ((0, 0, 28, WALL), (0, 17.4, 28, 17.7), (0, 0, WALL, 17.7), (27.7, 0, 28, 17.7)):
        cv.box(*box)
    front_low, front_high = WALL + BAY_DEPTH, 17.4 - BAY_DEPTH  # bay fronts of the two rows [m]
    bay, group = 2.6, 3  # bay width [m], bays between pillars
    slot_x = (9.6, 12.2)
    for g in range(3):
        xg = 1.0 + g * (group * bay + 0.8)
        for row_back, side, pillar_y in ((WALL, 1.0, front_low - 0.4), (17.4, -1.0, front_high + 0.4)):
            if g < 2:  # a 0.6 m pillar between bay groups, 0.1 m behind the bay front
                px = xg + group * bay + 0.4
                cv.box(px - 0.3, pillar_y - 0.3, px + 0.3, pillar_y + 0.3)
            for i in range(group):
                x0, x1 = xg + i * bay, xg + (i + 1) * bay
                if side > 0 and abs(x0 - slot_x[0]) < 1e-9:
                    continue  # the target slot stays free
                neighbour = side > 0 and abs(x0 - slot_x[1]) < 1e-9
                if neighbour or rng.uniform() < 0.75:
                    bay_car(cv, x0, x1, row_back, rng.uniform() < 0.5, rng, side)
    cv.shadow(WALL, WALL, 27.7, front_low, "-y")  # seen from the aisle: the cars' far sides are occluded
    cv.shadow(WALL, front_high, 27.7, 17.4, "+y")
    cv.box(19.5, 17.4, 21.3, 17.7, PNG_FREE)  # a wall segment the sensor missed (a glass door)
    slot = {
        "centre": [10.9, WALL + BAY_DEPTH / 2],
        "mouth_heading": math.pi / 2,
        "width": 2.6,
        "depth": BAY_DEPTH,
    }
    start = [3.5, 8.85, 0.0]
    return cv, {
        "name": "garage_bay",
        "description": "Scenario 1 (paper Sec. V, real-world case study): a perpendicular slot in an "
        "underground garage, a pillar on its left, a parked car on its right; the car starts in the aisle.",
        "kind": "bay",
        "slot": slot,
        "start": start,
    }


def garage_turnaround(rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Scenario 2: a slot in the right-hand row of a dead-end aisle; the car starts facing that row, against
    the slot's direction, and must turn before it reverses in. The slot's mouth faces -x in the map."""
    cv = GridCanvas(20.0, 26.0, RESOLUTION)
    cv.box(0, 0, 2.8, 26, PNG_UNKNOWN)  # behind the left wall: never observed
    cv.box(2.8, 0, 3.1, 26)  # left wall
    cv.box(19.7, 0, 20, 26)  # right wall
    cv.box(2.8, 25.7, 20, 26)  # the aisle's dead end
    right_front, left_front = 19.7 - BAY_DEPTH, 3.1 + BAY_DEPTH  # bay fronts [m]
    bay = 2.5
    slot_j = 6
    for j in range(9):
        y0, y1 = 1.0 + j * bay, 1.0 + (j + 1) * bay
        if j != slot_j and (abs(j - slot_j) == 1 or rng.uniform() < 0.8):
            cy = 0.5 * (y0 + y1) + rng.uniform(-0.15, 0.15)
            cx = 19.7 - rng.uniform(0.25, 0.5) - L / 2
            parked_car(cv, cx, cy, 0.0 if rng.uniform() < 0.5 else math.pi, rng)
        if rng.uniform() < 0.75:
            cy = 0.5 * (y0 + y1) + rng.uniform(-0.15, 0.15)
            cx = 3.1 + rng.uniform(0.25, 0.5) + L / 2
            parked_car(cv, cx, cy, 0.0 if rng.uniform() < 0.5 else math.pi, rng)
        if j % 3 == 2:  # pillars on the left row's bay lines, at the bay front
            cv.box(left_front - 0.6, y1 - 0.25, left_front - 0.1, y1 + 0.25)
    cv.shadow(right_front, 0, 19.7, 25.7, "+x")  # seen from the aisle: the cars' far sides are occluded
    cv.shadow(3.1, 0, left_front, 25.7, "-x")
    cv.box(10.0, 25.7, 11.4, 26, PNG_FREE)  # a wall segment the sensor missed
    y_slot = 1.0 + (slot_j + 0.5) * bay
    slot = {
        "centre": [right_front + BAY_DEPTH / 2, y_slot],
        "mouth_heading": math.pi,
        "width": bay,
        "depth": BAY_DEPTH,
    }
    start = [START2[0], y_slot + START2[1], START2[2]]  # facing the right-hand row; the goal faces pi
    return cv, {
        "name": "garage_turnaround",
        "description": "Scenario 2 (paper Sec. V, real-world case study): the slot faces against the car's "
        "initial heading: the car starts facing the row of bays in a dead-end aisle and must reorient before "
        "it reverses in.",
        "kind": "bay",
        "slot": slot,
        "start": start,
    }


def wall_protrusion(rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Scenario 3: the last slot of a row, against a side wall, with a column protruding from that wall into
    the aisle in front of the slot. The slot's mouth faces +x; the map's origin is (-6, -12)."""
    ox, oy = -6.0, -12.0
    cv = GridCanvas(17.2, 20.0, RESOLUTION, origin=(ox, oy))
    cv.box(-6.0, -12.0, -5.7, 8.0)  # wall behind the slot's row
    cv.box(10.9, -12.0, 11.2, 8.0)  # far wall
    cv.box(-6.0, -12.0, 11.2, -11.7)  # side wall next to the slot
    cv.box(-6.0, 7.7, 11.2, 8.0)  # wall at the top ...
    cv.box(0.6, 7.7, 3.4, 8.0, PNG_FREE)  # ... with a segment the sensor missed
    mouth_x, far_front = -5.7 + BAY_DEPTH, 10.9 - BAY_DEPTH  # [m]
    slot_w = SLOT3["width"]
    c0, c1, reach = SLOT3["column"]
    cv.box(c0, -11.7, c1, -11.7 + reach)  # the column protruding from the side wall, in front of the mouth
    y = -11.7 + slot_w
    bay = 2.5
    first = True
    while y + bay <= 7.7:
        if first or rng.uniform() < 0.85:
            cy = y + bay / 2 + rng.uniform(-0.15, 0.15)
            parked_car(
                cv, -5.7 + rng.uniform(0.25, 0.5) + L / 2, cy, 0.0 if rng.uniform() < 0.5 else math.pi, rng
            )
        first = False
        y += bay
    y = -11.7
    while y + bay <= 7.7:
        if rng.uniform() < 0.75:
            cy = y + bay / 2 + rng.uniform(-0.15, 0.15)
            parked_car(
                cv, 10.9 - rng.uniform(0.25, 0.5) - L / 2, cy, 0.0 if rng.uniform() < 0.5 else math.pi, rng
            )
        y += bay
    for py in (-4.2, 3.3):  # pillars on the far row's bay lines
        cv.box(far_front + 0.1, py - 0.3, far_front + 0.7, py + 0.3)
    cv.shadow(-5.7, -11.7, mouth_x, 7.7, "-x")  # seen from the aisle: the cars' far sides are occluded
    cv.shadow(far_front, -11.7, 10.9, 7.7, "+x")
    slot = {
        "centre": [-5.7 + BAY_DEPTH / 2, -11.7 + slot_w / 2],
        "mouth_heading": 0.0,
        "width": slot_w,
        "depth": BAY_DEPTH,
    }
    start = SLOT3["start"]
    assert mouth_x < 0.8  # the column stands in front of the mouth, in the aisle
    return cv, {
        "name": "wall_protrusion",
        "description": "Scenario 3 (paper Sec. V, real-world case study): a slot against a side wall with a "
        "column protruding from that wall into the aisle in front of it; reversing in needs precise poses.",
        "kind": "bay",
        "slot": slot,
        "start": start,
        "origin": [ox, oy, 0.0],
    }


SCENARIOS = (garage_bay, garage_turnaround, wall_protrusion)


def _rounded(value):
    """Floats rounded to 1e-9 (so 2.9499999999999997 is written 2.95), lists element-wise."""
    if isinstance(value, list | tuple):
        return [_rounded(v) for v in value]
    return round(value, 9) if isinstance(value, float) else value


def build(seed: int = 0) -> list[tuple[np.ndarray, dict]]:
    """(image (H, W) uint8, metadata) of every scenario; scenario k draws from default_rng([seed, k])."""
    out = []
    for k, make in enumerate(SCENARIOS):
        rng = np.random.default_rng([seed, k])
        canvas, meta = make(rng)
        slot = meta["slot"]
        canvas.speckle(SPECKLE, rng, keep_out=keep_out(slot, meta["start"]))
        meta = {
            "name": meta["name"],
            "description": meta["description"],
            "image": f"{meta['name']}.png",
            "resolution": RESOLUTION,
            "origin": meta.get("origin", [0.0, 0.0, 0.0]),
            "unknown": "occupied",
            "kind": meta["kind"],
            "slot": {k: _rounded(v) for k, v in slot.items()},
            "start": _rounded(meta["start"]),
        }
        out.append((canvas.image, meta))
    return out


def plan_actions(scene: Scene, trajectory: np.ndarray, step_fractions) -> tuple[np.ndarray, dict]:
    """The search planner's discrete actions that drive ``trajectory`` (its poses after each step), found by
    trying each action from each pose; replayed in a ParkingEnv until the expansion parks. Returns the
    actions and the replay's episode info."""
    steer = np.linspace(-1.0, 1.0, 5)
    actions = np.array([[d * f, s] for f in step_fractions for d in (1.0, -1.0) for s in steer])
    core = ParkingCore([scene], len(actions), analytic_expansion=False)
    env = ParkingEnv(scenes=[scene])
    env.reset(options={"scene_index": 0})
    chosen, info = [], {}
    for j in range(len(trajectory) - 1):
        core.reset(np.arange(core.n), np.zeros(core.n, dtype=np.int64))
        core.pose[:] = trajectory[j]
        core.step(actions)
        err = np.hypot(*(core.pose[:, :2] - trajectory[j + 1, :2]).T) + np.abs(
            wrap_angle(core.pose[:, 2] - trajectory[j + 1, 2])
        )
        k = int(err.argmin())
        if err[k] > 1e-6:
            raise RuntimeError(
                f"step {j}: no planner action reproduces the planned pose (error {err[k]:.3g})"
            )
        chosen.append(actions[k])
        _, _, terminated, truncated, info = env.step(actions[k])
        if terminated or truncated:
            break
    return np.array(chosen), info


def witness(scene: Scene) -> dict:
    """Search for a plan (beam 48, then the wider search) and return it as a JSON-ready record."""
    for settings in SEARCHES:
        t0 = time.perf_counter()
        plan = search_plan(scene, seed=0, config=EnvConfig(), **settings)
        seconds = time.perf_counter() - t0
        if plan["success"]:
            actions, info = plan_actions(scene, plan["trajectory"], settings["step_fractions"])
            replayed, _ = replay_actions(scene, actions)
            assert replayed.get("success"), f"the replayed witness did not park: {replayed}"
            return {
                "planner": "drip_lite.planners.search_plan",
                "beam": settings["beam"],
                "step_fractions": list(settings["step_fractions"]),
                "seed": 0,
                "success": True,
                "steps": int(info["steps"]),
                "path_length": round(float(info["path_length"]), 3),
                "gear_shifts": int(info["gear_shifts"]),
                "search_seconds": round(seconds, 1),
                "actions": actions.tolist(),
            }
        print(f"  beam {settings['beam']}, steps {settings['step_fractions']}: no plan ({seconds:.0f} s)")
    return {"planner": "drip_lite.planners.search_plan", "success": False}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent))
    parser.add_argument("--no-witness", action="store_true", help="write the grids only, skip the search")
    args = parser.parse_args()
    out = Path(args.out)
    for image, meta in build(args.seed):
        path = out / f"{meta['name']}.json"
        meta["synthetic"] = (
            f"drawn by data/grids/make_grids.py --seed {args.seed}; "
            "not a LiDAR capture (data/grids/README.md)"
        )
        save_grid(path, image, meta)
        grid = load_grid(path)
        print(
            f"{meta['name']}: {image.shape[0]} x {image.shape[1]} cells, "
            f"{int(grid.occupied.sum())} occupied, {grid.n_cell_obstacles} obstacles, "
            f"level {grid.scene.level}"
        )
        if not args.no_witness:
            meta["witness"] = witness(grid.scene)
            w = meta["witness"]
            if w["success"]:
                print(
                    f"  witness (beam {w['beam']}, steps {w['step_fractions']}): {w['steps']} steps, "
                    f"{w['path_length']} m, {w['gear_shifts']} gear shifts, search {w['search_seconds']} s"
                )
            save_grid(path, image, meta)


if __name__ == "__main__":
    main()
