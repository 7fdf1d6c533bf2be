"""Planners that see the map (issue 9): the beam-search planner used to calibrate the levels
(environment.md, "Levels") and the obstacle-aware Reeds-Shepp length of the case-study panel (b-1).

They drive the env's own :class:`~drip_lite.env.ParkingCore`, so a plan is checked by exactly the
collision test, expansion and success rule that score every policy.
"""

from __future__ import annotations

import numpy as np

from drip_lite import reeds_shepp
from drip_lite.env import (
    RUNNING,
    SUCCESS,
    EnvConfig,
    ParkingCore,
    gear_changes_of,
    reaches_goal,
    rs_candidates,
)
from drip_lite.scenes import Scene
from drip_lite.vehicle import PAPER_SUV, Vehicle, wrap_angle


def search_plan(
    scene: Scene,
    beam: int = 48,
    seed: int = 0,
    vehicle: Vehicle = PAPER_SUV,
    config: EnvConfig | None = None,
    step_fractions: tuple[float, ...] = (1.0,),
    heuristic: str = "rs",
) -> dict:
    """A simple planner for calibrating the levels (environment.md, "Levels"): beam search over discrete
    actions (forward / reverse x 5 steering angles x ``step_fractions`` of s_max), with the env's analytic
    expansion tried at every node.

    Nodes are de-duplicated on a 0.4 m x 0.4 m x 15 deg grid and ranked by ``heuristic``: 'rs' = the
    Reeds-Shepp length to the goal ignoring obstacles, anything else = the reward's pose distance d; the
    ``beam`` best survive each depth. The search ends at the first node from which the expansion parks, or
    when no node is left within ``max_steps`` interaction steps. Returns success, steps, path length, gear
    shifts, the trajectory of the found plan (poses after each step) and its discrete ``actions`` (P, 2)
    in [-1, 1]^2, which replayed through a ParkingCore on the scene reproduce the plan.
    """
    config = config or EnvConfig()
    rng = np.random.default_rng(seed)
    steer = np.linspace(-1.0, 1.0, 5)
    actions = np.array([[d * f, s] for f in step_fractions for d in (1.0, -1.0) for s in steer])  # (A, 2)
    A = len(actions)
    core = ParkingCore([scene], beam * A, vehicle, config, analytic_expansion=True)
    nodes = {
        "pose": scene.start[None].copy(),
        "steps": np.zeros(1, dtype=np.int64),
        "length": np.zeros(1),
        "gears": np.zeros(1, dtype=np.int64),
        "dir": np.zeros(1, dtype=np.int64),
        "trail": [[scene.start.copy()]],
        "acts": [[]],
    }
    seen: set = set()
    goal = scene.goal
    while len(nodes["pose"]):
        k = len(nodes["pose"])
        n = k * A
        core.reset(np.arange(core.n), np.zeros(core.n, dtype=np.int64))
        rep = np.repeat(np.arange(k), A)
        core.pose[:n] = nodes["pose"][rep]
        core.steps[:n] = nodes["steps"][rep]
        core.path_length[:n] = nodes["length"][rep]
        core.gear_shifts[:n] = nodes["gears"][rep]
        core.last_dir[:n] = nodes["dir"][rep]
        core.pose[n:] = scene.goal  # idle rows
        core.steps[n:] = config.max_steps
        acts = np.zeros((core.n, 2))
        acts[:n] = np.tile(actions, (k, 1))
        core.step(acts)
        status = core.status[:n]
        won = np.flatnonzero(status == SUCCESS)
        if won.size:
            i = int(won[np.argmin(core.steps[won])])
            trail = nodes["trail"][rep[i]] + [
                p for p in core.trajectory(i)[int(nodes["steps"][rep[i]]) + 1 :]
            ]
            plan_actions = nodes["acts"][rep[i]] + [actions[i % A].copy()]
            return {
                "success": True,
                "actions": np.array(plan_actions).reshape(-1, 2),
                "steps": int(core.steps[i]),
                "path_length": float(core.path_length[i]),
                "gear_shifts": int(core.gear_shifts[i]),
                "trajectory": np.array(trail),
            }
        alive = np.flatnonzero(status == RUNNING)
        keys = np.stack(
            [
                np.round(core.pose[alive, 0] / 0.4),
                np.round(core.pose[alive, 1] / 0.4),
                np.round(wrap_angle(core.pose[alive, 2]) / (np.pi / 12)),
            ],
            -1,
        ).astype(np.int64)
        fresh = []
        for row, key in zip(alive.tolist(), map(tuple, keys), strict=True):
            if key not in seen:
                seen.add(key)
                fresh.append(row)
        if not fresh:
            break
        fresh = np.array(fresh)
        if heuristic == "rs":
            score = reeds_shepp.shortest_length(core.pose[fresh], goal[None], core.radius)
        else:
            score = core._distance(core.pose[fresh], np.broadcast_to(goal, (len(fresh), 3)))
        score = score + 1e-3 * rng.uniform(size=score.shape)
        fresh = fresh[np.argsort(score)[:beam]]
        nodes = {
            "pose": core.pose[fresh].copy(),
            "steps": core.steps[fresh].copy(),
            "length": core.path_length[fresh].copy(),
            "gears": core.gear_shifts[fresh].copy(),
            "dir": core.last_dir[fresh].copy(),
            "trail": [nodes["trail"][rep[i]] + [core.pose[i].copy()] for i in fresh.tolist()],
            "acts": [nodes["acts"][rep[i]] + [actions[i % A].copy()] for i in fresh.tolist()],
        }
    return {
        "success": False,
        "actions": np.zeros((0, 2)),
        "steps": config.max_steps,
        "path_length": float("nan"),
        "gear_shifts": -1,
        "trajectory": np.array(nodes["trail"][0]) if len(nodes["pose"]) else scene.start[None],
    }


def remaining_rs_length(
    scene: Scene,
    poses: np.ndarray,
    max_gear_changes: int | None = 1,
    vehicle: Vehicle = PAPER_SUV,
    config: EnvConfig | None = None,
) -> np.ndarray:
    """Length [m] (K,) of the shortest collision-free Reeds-Shepp path from each pose (K, 3) to the goal
    with at most ``max_gear_changes`` gear changes along the path (inf where none is free), checked like
    the expansion (coarse to fine, full footprint, map edge). The paper's case-study panel (b-1) colours
    400 sampled actions by this quantity at the post-action pose with max_gear_changes = 1.
    """
    config = config or EnvConfig()
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    core = ParkingCore([scene], 1, vehicle, config, analytic_expansion=False)
    goal = np.broadcast_to(scene.goal, poses.shape)
    segs, kinds, valid = rs_candidates(poses, goal, core.radius)
    valid &= reaches_goal(poses, goal, segs, kinds, core.radius)
    if max_gear_changes is not None:
        valid &= gear_changes_of(segs) <= max_gear_changes
    length = np.where(valid, np.abs(segs).sum(-1), np.inf)
    best = np.full(len(poses), np.inf)
    todo = np.isfinite(length)
    # test candidates shortest first; an env drops out as soon as one of its paths is free
    while todo.any():
        j = np.where(todo, length, np.inf).argmin(axis=1)
        rows = np.flatnonzero(todo.any(axis=1))
        free = np.ones(rows.size, dtype=bool)
        for p, step in enumerate(config.expansion_check_steps):
            cand = np.flatnonzero(free)
            if cand.size == 0:
                break
            r = rows[cand]
            free[cand] = core._path_free(
                np.zeros(r.size, dtype=np.int64),
                poses[r],
                segs[r, j[r]],
                kinds[j[r]],
                step,
                final=p == len(config.expansion_check_steps) - 1,
            )
        best[rows[free]] = length[rows[free], j[rows[free]]]
        todo[rows[free]] = False
        todo[rows, j[rows]] = False
    return best
