"""Planners that see the map (issue 9): the beam-search planner used to calibrate the levels
(environment.md, "Levels") and the obstacle-aware Reeds-Shepp length of the case-study panel (b-1).

They drive the env's own :class:`~drip_lite.env.ParkingCore`, so a plan is checked by exactly the
collision test, expansion and success rule that score every policy.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numba import njit

from drip_lite import reeds_shepp
from drip_lite.env import (
    COLLISION,
    RUNNING,
    SUCCESS,
    EnvConfig,
    ParkingCore,
    gear_changes_of,
    poses_hit,
    poses_outside_bounds,
    reaches_goal,
    rs_candidates,
)
from drip_lite.scenes import Scene
from drip_lite.vehicle import PAPER_SUV, Vehicle, arc_poses, substeps_for, wrap_angle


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
    returns no actions. ``expansions``: the nodes whose children were stepped.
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
    expansions = 0  # nodes whose children were stepped
    while len(nodes["pose"]):
        k = len(nodes["pose"])
        expansions += k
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
                "expansions": expansions,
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
        "expansions": expansions,
    }


# ------------------------------------------------------------------------------------------- Hybrid A*


@dataclass(frozen=True)
class HybridAStarConfig:
    """Hybrid A* (Dolgov, Thrun, Montemerlo & Diebel 2010, "Path planning for autonomous vehicles in
    unknown semi-structured environments"), fitted to the env: every number of the search in one place.

    A node is a continuous pose; the search keeps at most one open node per cell of a grid over
    (x, y, theta) (Dolgov's "hybrid" state), ranks nodes by f = g + w h and expands a node by the env's
    own interaction step with each motion primitive (so a plan is a list of actions the env replays).
    The cost g of a primitive of signed length s [m] is |s| (times ``reverse_cost`` when s < 0)
    + ``gear_change_cost`` when it reverses the direction of travel + ``steer_cost`` * |a_1| |s| +
    ``step_cost`` (every interaction step spends one of the episode's 50). The expansion's path joins
    the plan at its Reeds-Shepp length.

    Choices where Dolgov et al. leave freedom were made on data/scenes/val.json (24 scenes, every 6th
    from index 1, at most 5 s wall clock per scene on a machine shared with a training run, so some
    failures are that limit; solved normal / medium / hard): w = 1 with expansion from popped nodes
    6/7, 2/10, 0/7; w = 2 7/7, 5/10, 1/7; w = 5 7/7, 9/10, 2/7; expansion from the children at
    w = 5 6/7, 10/10, 1/7 and at w = 10 6/7, 10/10, 4/7 (the defaults). Grid 0.5 m x 10 deg at w = 2
    was no better (6/7, 5/10, 1/7), 0.5 m x 15 deg worse (3/7, 2/10, 0/7): coarse cells close the
    narrow passages of the tight slots.
    """

    xy_resolution: float = 0.3
    """cell size in x and y [m] of the closed / open grid"""
    yaw_resolution: float = math.radians(7.5)
    """cell size in heading [rad]"""
    step_fractions: tuple[float, ...] = (1.0, 0.4)
    """primitive lengths as fractions of s_max = EnvConfig.max_step_length (1.25 m and 0.5 m)"""
    n_steer: int = 5
    """steering commands evenly spread over [-1, 1] (both locks and straight ahead included)"""
    reverse_cost: float = 1.2
    """multiplies the length of a reverse primitive (Dolgov: reversing costs more)"""
    gear_change_cost: float = 2.0
    """added per change of travel direction [m-equivalent]"""
    steer_cost: float = 0.05
    """added per metre driven at full lock, proportionally to |a_1| [m-equivalent per m]"""
    step_cost: float = 0.5
    """added per interaction step [m-equivalent]; with it a path of length l costs at least
    l (1 + step_cost / s_max), which scales the heuristic below and keeps it admissible"""
    heuristic_weight: float = 10.0
    """w of f = g + w h on top of that admissible scaling (1 = A*; > 1 = weighted A*, fewer nodes; 10
    makes the search nearly greedy in h, g breaking ties). See the class docstring for the choice."""
    holonomic: bool = True
    """use max(Reeds-Shepp length, holonomic-with-obstacles distance) as heuristic; False = RS only"""
    holonomic_resolution: float = 0.25
    """cell size [m] of the 2-D grid of the holonomic-with-obstacles distance"""
    expand_children: bool = True
    """try the analytic expansion from every stepped child (inside its core.step, as search_plan does
    and as the env does after every step) instead of only from each popped node (Dolgov); either way
    every pose of a returned plan had it tried, as the env will when it replays the plan. From the
    children it costs ~3 ms per node instead of ~1.5 ms (20 expansions batched against one) but the
    search needs fewer nodes"""
    batched: bool = True
    """step a node's children as rows of one ParkingCore.step (True) or one core.step each (False,
    the per-node variant that benchmarks/planners.py puts beside it)"""
    max_expansions: int = 20_000
    """budget: node expansions per scene"""
    max_seconds: float = 30.0
    """budget: CPU seconds per scene (``time.process_time``, checked before each expansion)"""


PAPER_LIKE_BUDGET = HybridAStarConfig(max_expansions=150, max_seconds=0.5)
"""A time-limited Hybrid A*: 0.5 s per scene (a real-time planner's budget; Dolgov et al. report
50-300 ms per plan in C++ on the car) and at most 150 node expansions, about what 0.5 s allows on an
unloaded core at ~3 ms per expansion, so that the limit does not depend on the machine's load where
the node count binds first. Chosen before looking at the test set and not tuned to the paper's HA*
row; the paper's weak hard row suggests a limit of this kind but does not state its own."""

GENEROUS_BUDGET = HybridAStarConfig(max_expansions=5_000, max_seconds=60.0)
"""A generous budget for the upper HA* row and the solvability witnesses: 5 000 node expansions
(100 000 collision-checked interaction steps, each with the analytic expansion tried; ~15 s on an
unloaded core) or 60 s per scene. benchmarks/witnesses.py drops the seconds limit, so that a
witness does not depend on the machine's load."""


HYBRID_ASTAR_POLICIES = {"hybrid_astar": PAPER_LIKE_BUDGET, "hybrid_astar_generous": GENEROUS_BUDGET}
"""The Hybrid A* built-in policies of ``evaluate --policy NAME``: ``hybrid_astar`` is the paper-like
(time-limited) planner of Table II's HA* row, ``hybrid_astar_generous`` the upper row at the generous
budget (its seconds limit kept, unlike the witnesses)."""


def holonomic_distance_grid(
    scene: Scene, resolution: float = 0.25, vehicle: Vehicle = PAPER_SUV
) -> tuple[np.ndarray, np.ndarray]:
    """Dolgov's holonomic-with-obstacles heuristic: the shortest 8-connected grid distance [m] from each
    cell to the goal's rear-axle position, for a point robot that must stay ``r`` = min(width / 2,
    rear_overhang) clear of obstacles and map edge (the rear-axle centre of any collision-free pose
    is). A cell is blocked when its centre is closer than r - resolution / sqrt(2) (so the cell nearest
    to any collision-free rear axle is free, and the cells a collision-free motion passes form an
    8-connected free chain). Returns (distance (H, W) [m], inf = unreachable, origin (2,) of cell
    [0, 0]'s centre [m]). Cell (i, j) has centre origin + resolution * (j, i)."""
    x0, y0, x1, y1 = (float(b) for b in scene.bounds)
    xs = np.arange(x0 + resolution / 2, x1, resolution)
    ys = np.arange(y0 + resolution / 2, y1, resolution)
    gx, gy = np.meshgrid(xs, ys)  # (H, W) cell centres [m]
    clear = min(vehicle.width / 2, vehicle.rear_overhang) - resolution / math.sqrt(2)  # [m]
    edge = np.minimum.reduce([gx - x0, x1 - gx, gy - y0, y1 - gy])  # [m] to the map edge
    free = edge >= clear
    if len(scene.obstacles):
        obstacles = shapely.union_all(shapely.polygons(scene.obstacles))
        free &= shapely.distance(shapely.points(gx, gy), obstacles) >= clear
    gi = int(np.clip(round((scene.goal[1] - ys[0]) / resolution), 0, len(ys) - 1))
    gj = int(np.clip(round((scene.goal[0] - xs[0]) / resolution), 0, len(xs) - 1))
    return _k_grid_dijkstra(free, gi, gj, resolution), np.array([xs[0], ys[0]])


@njit(cache=True)
def _k_grid_dijkstra(free, gi, gj, resolution):
    """8-connected Dijkstra over the free cells (H, W) from cell (gi, gj); distances [m] (inf = not
    reached). Heap entries (distance, i, j)."""
    H, W = free.shape
    dist = np.full((H, W), np.inf)
    if not free[gi, gj]:
        return dist
    dist[gi, gj] = 0.0
    heap = [(0.0, gi, gj)]
    diag = resolution * math.sqrt(2.0)
    while heap:
        d, i, j = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for di in range(-1, 2):
            for dj in range(-1, 2):
                ni, nj = i + di, j + dj
                if (di == 0 and dj == 0) or ni < 0 or nj < 0 or ni >= H or nj >= W or not free[ni, nj]:
                    continue
                nd = d + (diag if di != 0 and dj != 0 else resolution)
                if nd < dist[ni, nj]:
                    dist[ni, nj] = nd
                    heapq.heappush(heap, (nd, ni, nj))
    return dist


def hybrid_astar_plan(
    scene: Scene,
    budget: HybridAStarConfig = GENEROUS_BUDGET,
    vehicle: Vehicle = PAPER_SUV,
    config: EnvConfig | None = None,
) -> dict:
    """Hybrid A* (Dolgov et al. 2010; :class:`HybridAStarConfig`) over the env's own interaction steps.

    Each popped node is expanded by all primitives (forward / reverse x ``n_steer`` steering commands x
    ``step_fractions`` of s_max) at once: the core's rows are set to the node and stepped together
    (``budget.batched``), which checks every child's arc for collision and map edge and, with
    ``budget.expand_children`` (default), tries the env's analytic expansion (Reeds-Shepp paths to the
    goal through the env's collision check) from every child exactly as a rollout would; without it,
    the expansion is tried from each popped node (Dolgov). The search ends at the first pose that
    parks (by the expansion or the env's success rule). A child is kept only if its whole swept arc is
    free (checked on samples <= 0.02 m of point travel apart with the footprint grown by 0.01 m, as
    the expansion's deciding pass), so the plan replays in any batch. The heuristic is
    h = (1 + step_cost / s_max) * max(RS length ignoring obstacles, holonomic-with-obstacles distance
    (:func:`holonomic_distance_grid`, scaled down by the 8-connected grid's worst overestimate 1.0824
    and one cell diagonal so that it stays a lower bound)); a child is dropped when even h's lower
    bound on the remaining steps, ceil(max(...) / s_max), no longer fits in the 50-step episode (a
    bound for plans that end by the expansion, which parks exactly on the goal; one that would end by
    the success rule's 0.25 m / 0.1 rad tolerance a little earlier is not counted on).

    Returns the keys of :func:`search_plan` (success, steps, path_length, gear_shifts, trajectory,
    actions) and: ``expansions`` (nodes expanded), ``generated`` (children stepped), ``seconds`` (CPU
    time of this process, ``time.process_time``: the time on one core, which other processes sharing
    the machine do not inflate; the budget's ``max_seconds`` counts the same), ``stop`` ('found' |
    'exhausted' | 'max_expansions' | 'max_seconds'), ``expanded_poses``
    (E, 3) the poses of the expanded nodes in order (for drawing the search), and ``time`` [s] split
    into 'step' (the env step: arcs, collision checks, success rule), 'expansion' (its analytic
    expansion, part of the step), 'heuristic' (RS lengths, holonomic look-up; the grid's Dijkstra
    included), 'queue' (everything else: cells, heap, bookkeeping).
    """
    t_start = time.process_time()
    config = config or EnvConfig()
    s_max, T = config.max_step_length, config.max_steps
    steer = np.linspace(-1.0, 1.0, budget.n_steer)
    actions = np.array([[d * f, st] for f in budget.step_fractions for d in (1.0, -1.0) for st in steer])
    A = len(actions)
    length_a = np.abs(actions[:, 0]) * s_max  # [m] per primitive
    dir_a = np.sign(actions[:, 0]).astype(np.int64)
    prim_cost = (
        length_a * np.where(dir_a < 0, budget.reverse_cost, 1.0)
        + budget.steer_cost * np.abs(actions[:, 1]) * length_a
        + budget.step_cost
    )
    h_scale = budget.heuristic_weight * (1.0 + budget.step_cost / s_max)
    timing = {"step": 0.0, "expansion": 0.0, "heuristic": 0.0, "queue": 0.0}

    rows = A if budget.batched else 1
    # children are stepped without the expansion; it is tried when a node is popped (Dolgov), in a
    # 1-row core, or, with ``expand_children``, inside the children's own step (as search_plan does)
    core = ParkingCore([scene], rows, vehicle, config, analytic_expansion=budget.expand_children)
    core.reset(np.arange(rows), np.zeros(rows, dtype=np.int64))
    pop_core = ParkingCore([scene], 1, vehicle, config, analytic_expansion=True)
    pop_core.reset(np.array([0]), np.array([0]))

    def timed(fn):
        def run(envs):
            t = time.process_time()
            out = fn(envs)
            timing["expansion"] += time.process_time() - t
            return out

        return run

    core.expand = timed(core.expand)  # the core's step calls its expansion through this attribute
    pop_expand = timed(pop_core.expand)
    goal = scene.goal
    t = time.process_time()
    if budget.holonomic:
        holo, holo_origin = holonomic_distance_grid(scene, budget.holonomic_resolution, vehicle)
        holo = np.maximum(holo / 1.0824 - budget.holonomic_resolution * math.sqrt(2), 0.0)
    timing["heuristic"] += time.process_time() - t

    def lower_bound_length(poses: np.ndarray) -> np.ndarray:
        """(K,) lower bound [m] on the length of any path from poses (K, 3) to the goal."""
        h = reeds_shepp.shortest_length(poses, goal[None], core.radius)
        if budget.holonomic:
            res = budget.holonomic_resolution
            j = np.clip(np.round((poses[:, 0] - holo_origin[0]) / res).astype(np.int64), 0, holo.shape[1] - 1)
            i = np.clip(np.round((poses[:, 1] - holo_origin[1]) / res).astype(np.int64), 0, holo.shape[0] - 1)
            h = np.maximum(h, holo[i, j])
        return h

    step_m = actions[:, 0] * s_max  # [m] signed
    steer_rad = actions[:, 1] * vehicle.max_steer  # [rad]
    sweep_travel = config.expansion_check_steps[-1]  # [m] largest travel of a footprint point between samples
    n_sweep = int(substeps_for(step_m, steer_rad, vehicle, sweep_travel).max())
    scene0 = np.zeros(1, dtype=np.int64)

    def swept_free(parent: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(K,) bool: the arcs of primitives idx (K,) from pose parent (3,) never touch an obstacle or
        leave the map, checked on n_sweep samples with the footprint grown by sweep_travel / 2."""
        sub = arc_poses(
            np.broadcast_to(parent, (1, 3)), step_m[idx][None], steer_rad[idx][None], vehicle, n_sweep
        )
        sub = sub.reshape(1, -1, 3)  # (1, K * n_sweep, 3)
        kernel, margin = config.geometry_kernel, sweep_travel / 2
        bad = poses_outside_bounds(sub, vehicle, core.scene_bounds[scene0], kernel, margin)
        bad |= poses_hit(sub, vehicle, core.scene_obstacles[scene0], core.scene_mask[scene0], kernel, margin)
        return ~bad.reshape(len(idx), n_sweep).any(axis=1)

    n_yaw = int(round(2 * np.pi / budget.yaw_resolution))

    def cells(poses: np.ndarray) -> list[int]:
        ix = np.round(poses[:, 0] / budget.xy_resolution).astype(np.int64) + 100_000
        iy = np.round(poses[:, 1] / budget.xy_resolution).astype(np.int64) + 100_000
        it = np.round(poses[:, 2] / budget.yaw_resolution).astype(np.int64) % n_yaw
        return ((ix * 200_003 + iy) * n_yaw + it).tolist()

    # node store: pose, steps, path length, gear shifts, last direction, g, parent, action index
    pose_of = [scene.start.copy()]
    state_of = [(0, 0.0, 0, 0)]  # (steps, path length [m], gear shifts, last direction)
    g_of = [0.0]
    parent_of = [-1]
    action_of = [-1]
    best_g = {cells(scene.start[None])[0]: 0.0}
    closed: set[int] = set()
    heap = [(0.0, 0, 0)]  # (f, tie-break counter, node)
    expanded_poses = []
    expansions = generated = 0
    stop, found = "exhausted", None
    while heap:
        if expansions >= budget.max_expansions:
            stop = "max_expansions"
            break
        if time.process_time() - t_start >= budget.max_seconds:
            stop = "max_seconds"
            break
        _, _, node = heapq.heappop(heap)
        key = cells(pose_of[node][None])[0]
        if key in closed:
            continue
        closed.add(key)
        expansions += 1
        expanded_poses.append(pose_of[node])
        steps, length, gears, last_dir = state_of[node]
        if node > 0 and not budget.expand_children:  # the env expands after every step, not at the start
            pop_core.pose[0], pop_core.steps[0], pop_core.path_length[0] = pose_of[node], steps, length
            pop_core.gear_shifts[0], pop_core.last_dir[0] = gears, last_dir
            t = time.process_time()
            if pop_expand(np.array([0]))[0] >= 0:
                timing["step"] += time.process_time() - t
                tail = pop_core.trajectory(0)[steps + 1 :]
                found = (parent_of[node], action_of[node], tail, pop_core.steps[0])
                found += (pop_core.path_length[0], pop_core.gear_shifts[0], node)
                stop = "found"
                break
            timing["step"] += time.process_time() - t
        t = time.process_time()
        if budget.batched:
            core.pose[:] = pose_of[node]
            core.steps[:], core.path_length[:] = steps, length
            core.gear_shifts[:], core.last_dir[:] = gears, last_dir
            core.status[:] = RUNNING
            core.step(actions)
            child_pose, status = core.pose.copy(), core.status.copy()
            child_steps, child_len = core.steps.copy(), core.path_length.copy()
            child_gears, child_dir = core.gear_shifts.copy(), core.last_dir.copy()
            won = np.flatnonzero(status == SUCCESS)
            win_traj = {int(i): core.trajectory(int(i))[steps + 1 :] for i in won}
        else:  # the per-node variant: one core.step per child
            out = []
            win_traj = {}
            for a in range(A):
                core.pose[:] = pose_of[node]
                core.steps[:], core.path_length[:] = steps, length
                core.gear_shifts[:], core.last_dir[:] = gears, last_dir
                core.status[:] = RUNNING
                core.step(actions[a : a + 1])
                out.append(
                    (core.pose[0].copy(), core.status[0], core.steps[0], core.path_length[0])
                    + (core.gear_shifts[0], core.last_dir[0])
                )
                if core.status[0] == SUCCESS:
                    win_traj[a] = core.trajectory(0)[steps + 1 :]
            child_pose = np.array([o[0] for o in out])
            status, child_steps, child_len, child_gears, child_dir = (
                np.array([o[k] for o in out]) for k in range(1, 6)
            )
            won = np.flatnonzero(status == SUCCESS)
        # the env checks an arc on sampled sub-poses whose spacing depends on the batch (the max over its
        # rows), so a graze between samples may pass one replay and not another; keep only children
        # whose whole swept arc is free: samples <= sweep_travel apart for every footprint point and the
        # footprint grown by half of it (the argument of the expansion's deciding pass)
        kept = np.flatnonzero((status == RUNNING) | (status == SUCCESS))
        if kept.size:
            status[kept[~swept_free(pose_of[node], kept)]] = COLLISION
        won = np.flatnonzero(status == SUCCESS)
        timing["step"] += time.process_time() - t
        generated += A
        if won.size:  # the fewest steps, then the cheapest primitive
            i = int(won[np.lexsort((prim_cost[won], child_steps[won]))[0]])
            found = (node, i, win_traj[i], child_steps[i], child_len[i], child_gears[i], None)
            stop = "found"
            break
        t = time.process_time()
        alive = np.flatnonzero(status == RUNNING)
        lb = lower_bound_length(child_pose[alive]) if alive.size else np.zeros(0)
        timing["heuristic"] += time.process_time() - t
        fits = child_steps[alive] + np.ceil(lb / s_max - 1e-9) <= T
        alive, lb = alive[fits], lb[fits]
        g_node = g_of[node]
        gear_change = (dir_a != 0) & (last_dir != 0) & (dir_a != last_dir)
        g_child = g_node + prim_cost + budget.gear_change_cost * gear_change
        for i, key, h in zip(alive.tolist(), cells(child_pose[alive]), lb.tolist(), strict=True):
            g = float(g_child[i])
            if key in closed or best_g.get(key, np.inf) <= g:
                continue
            best_g[key] = g
            pose_of.append(child_pose[i])
            state_of.append(
                (int(child_steps[i]), float(child_len[i]), int(child_gears[i]), int(child_dir[i]))
            )
            g_of.append(g)
            parent_of.append(node)
            action_of.append(i)
            heapq.heappush(heap, (g + h_scale * h, len(pose_of) - 1, len(pose_of) - 1))
    seconds = time.process_time() - t_start
    timing["queue"] = seconds - timing["step"] - timing["heuristic"]
    timing["step"] -= timing["expansion"]  # 'step' = the step without its expansion
    result = {
        "expansions": expansions,
        "generated": generated,
        "seconds": seconds,
        "stop": stop,
        "expanded_poses": np.array(expanded_poses).reshape(-1, 3),
        "time": timing,
    }
    if found is None:
        return result | {
            "success": False,
            "steps": T,
            "path_length": float("nan"),
            "gear_shifts": -1,
            "trajectory": scene.start[None].copy(),
            "actions": np.zeros((0, 2)),
        }
    # found: (parent, action index, poses after the parent's steps, steps, length, gears, node or None)
    node, i, tail, steps, length, gears, _ = found
    chain, acts = [], [actions[i]]
    while node > 0:
        chain.append(pose_of[node])
        acts.append(actions[action_of[node]])
        node = parent_of[node]
    trajectory = [scene.start] + chain[::-1] + ([] if found[-1] is None else [pose_of[found[-1]]])
    trajectory += list(tail)
    return result | {
        "success": True,
        "steps": int(steps),
        "path_length": float(length),
        "gear_shifts": int(gears),
        "trajectory": np.array(trajectory),
        "actions": np.array(acts[::-1]),
    }


class PlanPolicy:
    """A planner as an evaluation policy (the ``Policy`` protocol of :mod:`drip_lite.evaluate`): it plans
    in :meth:`begin`, once per scene (the plan is deterministic given the planner's seed, so later trials
    of a scene reuse it), and :meth:`act` plays each row's plan one interaction step at a time. Run in
    the same :class:`ParkingCore` the plan was made in, the plan's last action ends the episode by the
    env's own analytic expansion (or the success rule), so a plan is scored by the same 50-step budget
    and success rule as every learned policy. A row whose scene has no plan, or whose plan is used up,
    gets the action (0, 0) (stand still) and ends as a timeout.

    One caveat of replaying in a shared core: a core.step checks every row's arc on as many sub-poses as
    the batch's longest-travelling row needs (``substeps_for``, the max over rows), so the sub-poses a
    row is checked on depend on the other rows' actions. A plan made with other neighbours may, in
    principle, touch an obstacle at a sub-pose its planner never sampled (both checks bound the travel
    between sub-poses by ``EnvConfig.substep_travel``, so only a graze shallower than that can differ).
    :func:`hybrid_astar_plan` rules this out by checking each primitive's whole swept arc itself;
    :func:`search_plan` (kept as calibrated) does not, and 3 of 210 Hybrid A* plans on the test scenes
    did collide in a fresh replay before that check was added.

    Subclasses define :meth:`plan` (scene -> the dict of :func:`search_plan`). ``plans`` and
    ``plan_seconds`` hold, per scene (keyed by ``id(scene)``), the plan and its planning time [s] (CPU
    time of this process, ``time.process_time``).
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
            t0 = time.process_time()
            self.plans[key] = self.plan(scene)
            self.plan_seconds[key] = time.process_time() - t0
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


class HybridAStarPolicy(PlanPolicy):
    """:func:`hybrid_astar_plan` as an evaluation policy at a budget (:data:`PAPER_LIKE_BUDGET`,
    :data:`GENEROUS_BUDGET` or any :class:`HybridAStarConfig`; ``evaluate --policy hybrid_astar`` and
    ``--policy hybrid_astar_generous`` name the first two, :data:`HYBRID_ASTAR_POLICIES`)."""

    def __init__(
        self,
        budget: HybridAStarConfig = GENEROUS_BUDGET,
        vehicle: Vehicle = PAPER_SUV,
        config: EnvConfig | None = None,
        name: str = "hybrid_astar",
    ) -> None:
        super().__init__()
        self.name = name
        self.budget, self.vehicle, self.config = budget, vehicle, config

    def plan(self, scene: Scene) -> dict:
        return hybrid_astar_plan(scene, self.budget, self.vehicle, self.config)


WIDE_SEARCH = {"beam": 128, "step_fractions": (1.0, 0.5, 0.25)}
"""The wider search planner of the solvability witnesses (issue 9)."""


def solvability_witness(
    scene: Scene,
    budget: HybridAStarConfig = GENEROUS_BUDGET,
    vehicle: Vehicle = PAPER_SUV,
    config: EnvConfig | None = None,
) -> dict:
    """A collision-free parking of ``scene`` found by a planner that sees the map, or evidence that none
    was found (issue 9, "solvability witnesses"): Hybrid A* at ``budget``, then, where it finds
    nothing, the wider search planner (:data:`WIDE_SEARCH`). A found plan is replayed through a fresh
    :class:`ParkingCore` and counts only when the env parks with it in the same steps (``verified``).

    Returns witness (bool), found_by ('hybrid_astar' | 'search' | None), per planner a summary
    (success, steps, seconds, and for Hybrid A* expansions and stop), and for a witness its actions
    (K, 2), poses (T + 1, 3) after each interaction step (start first) and steps, path_length [m],
    gear_shifts."""
    out: dict = {"witness": False, "found_by": None, "search": None}
    t0 = time.process_time()
    plan = hybrid_astar_plan(scene, budget, vehicle, config)
    out["hybrid_astar"] = {
        "success": plan["success"],
        "steps": plan["steps"],
        "expansions": plan["expansions"],
        "stop": plan["stop"],
        "seconds": plan["seconds"],
    }
    found_by = "hybrid_astar" if plan["success"] else None
    if not plan["success"]:
        t1 = time.process_time()
        plan = search_plan(scene, seed=0, vehicle=vehicle, config=config, **WIDE_SEARCH)
        out["search"] = {
            "success": plan["success"],
            "steps": plan["steps"],
            "seconds": time.process_time() - t1,
        }
        found_by = "search" if plan["success"] else None
    out["seconds"] = time.process_time() - t0
    if found_by is None:
        return out
    core = ParkingCore([scene], 1, vehicle, config)
    core.reset(np.array([0]), np.array([0]))
    for a in plan["actions"]:
        if core.status[0] != RUNNING:
            break
        core.step(np.asarray(a)[None])
    verified = bool(core.status[0] == SUCCESS and int(core.steps[0]) == plan["steps"])
    return out | {
        "witness": verified,
        "found_by": found_by,
        "verified": verified,
        "actions": plan["actions"],
        "poses": plan["trajectory"],
        "steps": plan["steps"],
        "path_length": plan["path_length"],
        "gear_shifts": plan["gear_shifts"],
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
