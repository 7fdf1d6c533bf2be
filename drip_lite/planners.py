"""Planners that see the map (issue 9): the beam-search planner used to calibrate the levels
(environment.md, "Levels") and the obstacle-aware Reeds-Shepp length of the case-study panel (b-1).

They drive the env's own :class:`~drip_lite.env.ParkingCore`, so a plan is checked by exactly the
collision test, expansion and success rule that score every policy.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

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
    shifts, the trajectory of the found plan (poses after each interaction step, start first, expansion
    chunks included) and its ``actions`` (K, 2) in [-1, 1]^2: replayed through a fresh
    :class:`ParkingCore` on the scene, the K-th action ends the episode by the env's own expansion (or
    the success rule) with the same steps and final pose (tests/test_planners.py). A failed search
    returns no actions.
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
            return {
                "success": True,
                "steps": int(core.steps[i]),
                "path_length": float(core.path_length[i]),
                "gear_shifts": int(core.gear_shifts[i]),
                "trajectory": np.array(trail),
                "actions": np.array(nodes["acts"][rep[i]] + [actions[i % A]]).reshape(-1, 2),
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
            "acts": [nodes["acts"][rep[i]] + [actions[i % A]] for i in fresh.tolist()],
        }
    return {
        "success": False,
        "steps": config.max_steps,
        "path_length": float("nan"),
        "gear_shifts": -1,
        "trajectory": np.array(nodes["trail"][0]) if len(nodes["pose"]) else scene.start[None],
        "actions": np.zeros((0, 2)),
    }


class PlanPolicy:
    """A planner as an evaluation policy (the ``Policy`` protocol of :mod:`drip_lite.evaluate`): it plans
    in :meth:`begin`, once per scene (the plan is deterministic given the planner's seed, so later trials
    of a scene reuse it), and :meth:`act` plays each row's plan one interaction step at a time. Run in
    the same :class:`ParkingCore` the plan was made in, the plan's last action ends the episode by the
    env's own analytic expansion (or the success rule), so a plan is scored by the same 50-step budget
    and success rule as every learned policy. A row whose scene has no plan, or whose plan is used up,
    gets the action (0, 0) (stand still) and ends as a timeout.

    Subclasses define :meth:`plan` (scene -> the dict of :func:`search_plan`). ``plans`` and
    ``plan_seconds`` hold, per scene, the plan and its wall-clock planning time [s].
    """

    name = "planner"

    def __init__(self) -> None:
        self.plans: dict[int, dict] = {}  # id(scene) -> plan
        self.plan_seconds: dict[int, float] = {}  # id(scene) -> planning time [s]
        self._keep: dict[int, Scene] = {}  # keeps each planned scene alive so that its id stays unique
        self._row_actions: dict[int, np.ndarray] = {}  # env row -> (K, 2) actions of its plan
        self._row_t = np.zeros(0, dtype=np.int64)  # env row -> actions already played

    def plan(self, scene: Scene) -> dict:
        raise NotImplementedError(f"{type(self).__name__} must define plan(scene) -> dict")

    def plan_for(self, scene: Scene) -> dict:
        """The (cached) plan of ``scene``."""
        key = id(scene)
        if key not in self.plans:
            t0 = time.perf_counter()
            self.plans[key] = self.plan(scene)
            self.plan_seconds[key] = time.perf_counter() - t0
            self._keep[key] = scene
        return self.plans[key]

    def begin(self, rows: np.ndarray, scenes: Sequence[Scene], scene_indices: np.ndarray) -> None:
        """New episodes start in env rows ``rows`` on ``scenes[scene_indices[j]]``: plan them (or reuse)."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        scene_indices = np.asarray(scene_indices, dtype=np.int64).reshape(-1)
        if rows.shape != scene_indices.shape:
            raise ValueError(
                f"begin: {rows.size} rows but {scene_indices.size} scene indices; expected one index per row"
            )
        if rows.size and rows.max() >= self._row_t.size:
            grown = np.zeros(int(rows.max()) + 1, dtype=np.int64)
            grown[: self._row_t.size] = self._row_t
            self._row_t = grown
        for row, i in zip(rows.tolist(), scene_indices.tolist(), strict=True):
            if not 0 <= i < len(scenes):
                raise ValueError(f"begin: scene index {i} for row {row}; expected 0 <= i < {len(scenes)}")
            self._row_actions[row] = self.plan_for(scenes[i])["actions"]
            self._row_t[row] = 0

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """(N, 2) actions: the next action of each row's plan ((0, 0) for rows without one)."""
        n = len(next(iter(obs.values())))
        out = np.zeros((n, 2))
        for row, acts in self._row_actions.items():
            t = int(self._row_t[row])
            if row < n and t < len(acts):
                out[row] = acts[t]
            self._row_t[row] = t + 1
        return out


class SearchPolicy(PlanPolicy):
    """:func:`search_plan` as an evaluation policy (``--policy search``)."""

    def __init__(
        self,
        beam: int = 48,
        step_fractions: tuple[float, ...] = (1.0, 0.4),
        seed: int = 0,
        vehicle: Vehicle = PAPER_SUV,
        config: EnvConfig | None = None,
    ) -> None:
        super().__init__()
        self.name = "search"
        self.beam, self.step_fractions, self.seed = beam, tuple(step_fractions), seed
        self.vehicle, self.config = vehicle, config

    def plan(self, scene: Scene) -> dict:
        return search_plan(
            scene, self.beam, self.seed, self.vehicle, self.config, step_fractions=self.step_fractions
        )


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
