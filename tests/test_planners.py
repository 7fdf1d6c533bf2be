"""Planners that see the map (drip_lite.planners, issue 9)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from drip_lite.env import SUCCESS, ParkingCore
from drip_lite.planners import (
    PAPER_LIKE_BUDGET,
    HybridAStarPolicy,
    SearchPolicy,
    holonomic_distance_grid,
    hybrid_astar_plan,
    search_plan,
    solvability_witness,
)
from drip_lite.scenes import Scene, aabb, generate_scenes, goal_in_slot, validate_scene
from drip_lite.vehicle import PAPER_SUV

BAY = aabb(-1.3, 0.0, 1.3, 5.3)  # a 2.6 m x 5.3 m bay slot [m]
BOUNDS = np.array([-12.0, -0.3, 12.0, 16.0])  # map rectangle [m]
START = np.array([-6.0, 9.0, 0.0])  # in the aisle, facing +x


def bay_scene(obstacles: np.ndarray) -> Scene:
    """A bay scene with the given obstacles (M, 4, 2), valid by scenes.validate_scene."""
    goal = goal_in_slot((0.0, 2.65), np.pi / 2, PAPER_SUV)
    scene = Scene("bay", "normal", START, goal, BAY, obstacles, BOUNDS)
    assert validate_scene(scene) == []
    return scene


EMPTY = bay_scene(np.zeros((0, 4, 2)))
# the slot walled off on three sides (0.3 m walls clear of the goal footprint); its back is the map edge
# planning tests count node expansions, not seconds, so that a busy machine cannot change their outcome
NODE_BUDGET = replace(PAPER_LIKE_BUDGET, max_seconds=float("inf"))
WALLED = bay_scene(
    np.stack([aabb(-1.6, -0.3, -1.3, 5.7), aabb(1.3, -0.3, 1.6, 5.7), aabb(-1.3, 5.4, 1.3, 5.7)])
)


@pytest.fixture(scope="module")
def scenes():
    """6 test-split scenes (hard, medium, normal x bay, parallel), generated with a fixed seed."""
    return generate_scenes(6, seed=91, split="test")


def replay(scene, actions):
    """Drive ``actions`` (K, 2) through a fresh single-row core on ``scene``; return the core after the
    episode ended (or after the actions ran out)."""
    core = ParkingCore([scene], 1)
    core.reset(np.array([0]), np.array([0]))
    for a in actions:
        assert core.status[0] == 0, "the episode ended before the plan's last action"
        core.step(np.asarray(a)[None])
    return core


def test_search_plan_actions_replay_to_the_same_success_steps_and_final_pose(scenes):
    for scene in scenes[2:]:  # medium and normal: found within a second each
        plan = search_plan(scene, beam=48, step_fractions=(1.0, 0.4))
        assert plan["success"]
        assert plan["actions"].shape[1] == 2 and np.all(np.abs(plan["actions"]) <= 1.0)
        core = replay(scene, plan["actions"])
        assert core.status[0] == SUCCESS
        assert int(core.steps[0]) == plan["steps"]
        np.testing.assert_allclose(core.pose[0], plan["trajectory"][-1], atol=1e-9)
        np.testing.assert_allclose(core.trajectory(0), plan["trajectory"], atol=1e-9)
        assert int(core.gear_shifts[0]) == plan["gear_shifts"]


def test_search_plans_park_collision_free_by_shapely_and_failures_use_the_whole_budget(scenes):
    """Properties instead of frozen numbers (beam 16, one step fraction): every plan that claims success
    replays to a parked car whose every pose along the way, expansion path included, is clear of every
    obstacle by shapely, and whose path length is what the env measured; a failed plan used all 50 steps.
    The normal scenes (the last two) are parked (environment.md: the planner parks all normal test scenes)."""
    from drip_lite.episodes import episode_trajectory

    for i, scene in enumerate(scenes):
        r = search_plan(scene, beam=16, seed=0, step_fractions=(1.0,))
        if i >= 4:
            assert r["success"], f"normal scene {i} not parked"
        if not r["success"]:
            assert r["steps"] == 50
            continue
        core = replay(scene, r["actions"])
        assert core.status[0] == SUCCESS and int(core.steps[0]) == r["steps"] <= 50
        assert core.path_length[0] == pytest.approx(r["path_length"], abs=1e-9)
        obstacles = shapely.union_all([shapely.Polygon(q) for q in scene.obstacles])
        poses = episode_trajectory(core, 0)  # policy steps, then the expansion path every 0.1 m
        for pose in poses:
            assert not shapely.Polygon(PAPER_SUV.footprint(pose[None])[0]).intersects(obstacles), (i, pose)
        slot = shapely.Polygon(scene.slot).buffer(1e-6)
        assert slot.contains(shapely.Polygon(PAPER_SUV.footprint(core.pose[:1])[0])), "parked in the slot"


def test_search_policy_plays_its_plans_in_a_shared_core_and_reuses_them_per_scene(scenes):
    picked = [scenes[4], scenes[5]]
    policy = SearchPolicy()
    core = ParkingCore(picked, 3)
    idx = np.array([0, 1, 0])
    core.reset(np.arange(3), idx)
    policy.begin(np.arange(3), picked, idx)
    assert len(policy.plans) == 2  # rows 0 and 2 share scene 0's plan
    ended = np.full(3, -1)
    rng = np.random.default_rng(0)
    for t in range(60):
        core.step(policy.act(core.observe(), rng))
        for r in np.flatnonzero((core.status != 0) & (ended < 0)):
            ended[r] = t
            assert core.status[r] == SUCCESS
            assert int(core.steps[r]) == policy.plan_for(picked[idx[r]])["steps"]
        if (ended >= 0).all():
            break
    assert (ended >= 0).all()


def shapely_free(scene: Scene, poses: np.ndarray) -> np.ndarray:
    """(K,) bool: the car at each pose lies inside the map and touches no obstacle (shapely, as
    scenes.validate_scene checks start and goal)."""
    feet = shapely.polygons(PAPER_SUV.footprint(poses))
    inside = shapely.contains(box(*scene.bounds), feet)
    if not len(scene.obstacles):
        return inside
    return inside & ~shapely.intersects(feet, shapely.union_all(shapely.polygons(scene.obstacles)))


def test_hybrid_astar_parks_in_an_empty_scene_and_the_env_replays_it():
    plan = hybrid_astar_plan(EMPTY, NODE_BUDGET)
    assert plan["success"] and plan["stop"] == "found"
    assert plan["expansions"] <= NODE_BUDGET.max_expansions
    core = replay(EMPTY, plan["actions"])
    assert core.status[0] == SUCCESS and int(core.steps[0]) == plan["steps"]
    np.testing.assert_allclose(core.pose[0], EMPTY.goal, atol=1e-9)
    np.testing.assert_allclose(core.trajectory(0), plan["trajectory"], atol=1e-9)


def test_hybrid_astar_refuses_a_walled_off_slot_within_its_budget():
    # the holonomic heuristic sees that no rear-axle path reaches the goal: every child is dropped
    plan = hybrid_astar_plan(WALLED, NODE_BUDGET)
    assert not plan["success"] and plan["stop"] == "exhausted" and len(plan["actions"]) == 0
    assert plan["expansions"] == 1
    # without it the search runs into its node budget and still finds nothing
    budget = replace(NODE_BUDGET, holonomic=False, max_expansions=12)
    plan = hybrid_astar_plan(WALLED, budget)
    assert not plan["success"] and plan["stop"] == "max_expansions" and plan["expansions"] == 12


def test_holonomic_distance_is_unreachable_behind_walls_and_euclidean_in_the_open():
    dist, origin = holonomic_distance_grid(EMPTY, 0.25)
    res = 0.25
    at = lambda x, y: dist[round((y - origin[1]) / res), round((x - origin[0]) / res)]  # noqa: E731
    goal = EMPTY.goal
    # in the open the 8-connected distance is within its worst-case 8.24 % (+ a cell) of the straight line
    d = np.hypot(START[0] - goal[0], START[1] - goal[1])
    assert d - 0.5 <= at(START[0], START[1]) <= 1.0824 * d + 0.5
    walled, origin = holonomic_distance_grid(WALLED, 0.25)
    i, j = round((START[1] - origin[1]) / res), round((START[0] - origin[0]) / res)
    assert np.isinf(walled[i, j])


def test_hybrid_astar_plans_are_collision_free_by_shapely_and_replay_through_the_env(scenes):
    for scene in (scenes[4], scenes[5]):  # normal bay and normal parallel
        plan = hybrid_astar_plan(scene, NODE_BUDGET)
        assert plan["success"], (scene.kind, plan["stop"], plan["expansions"])
        assert 1 <= len(plan["actions"]) <= plan["steps"]
        core = replay(scene, plan["actions"])
        assert core.status[0] == SUCCESS and int(core.steps[0]) == plan["steps"]
        np.testing.assert_allclose(core.trajectory(0), plan["trajectory"], atol=1e-9)
        assert shapely_free(scene, plan["trajectory"]).all()
        # the dense expansion path the env drove at the end, every 0.02 m
        assert shapely_free(scene, core.expansion_poses[0]).all()


def test_hybrid_astar_policy_plays_its_plan_through_the_env(scenes):
    scene = scenes[4]
    policy = HybridAStarPolicy(NODE_BUDGET)
    core = ParkingCore([scene], 2)
    core.reset(np.arange(2), np.zeros(2, dtype=np.int64))
    policy.begin(np.arange(2), [scene], np.zeros(2, dtype=np.int64))
    assert len(policy.plans) == 1
    rng = np.random.default_rng(0)
    for _ in range(len(policy.plan_for(scene)["actions"])):
        core.step(policy.act(core.observe(), rng))
    assert (core.status == SUCCESS).all()
    assert policy.name == "hybrid_astar"


def test_a_solvability_witness_is_a_verified_env_parking():
    w = solvability_witness(EMPTY, NODE_BUDGET)
    assert w["witness"] and w["verified"] and w["found_by"] == "hybrid_astar" and w["search"] is None
    core = replay(EMPTY, w["actions"])
    assert core.status[0] == SUCCESS and int(core.steps[0]) == w["steps"] == len(w["poses"]) - 1


def test_evaluate_names_choose_the_hybrid_astar_budget_and_the_result_lists_each_plan(scenes, tmp_path):
    from drip_lite.policies import load_policy
    from drip_lite.results import evaluate_policy
    from drip_lite.scenes import save_scenes

    paper, generous = load_policy("hybrid_astar"), load_policy("hybrid_astar_generous")
    assert (paper.name, generous.name) == ("hybrid_astar", "hybrid_astar_generous")
    # the names pick budgets that behave differently: the paper-like one gives up on the walled-off slot
    # within its 150 expansions; the generous one may search 5 000 (not run here: ~15 s)
    walled = tmp_path / "walled.json"
    save_scenes([WALLED], walled)
    doc = evaluate_policy("hybrid_astar", str(walled), trials=1, progress=False)
    assert doc["plans"]["found"] == [False] and 0 < doc["plans"]["expansions"][0] <= 150
    assert generous.budget.max_expansions > 150 and generous.budget.max_seconds > paper.budget.max_seconds
    # a walled-off slot and an empty one: one plan fails, one parks, and the document says which
    path = tmp_path / "two.json"
    save_scenes([WALLED, EMPTY], path)
    doc = evaluate_policy("hybrid_astar", str(path), trials=2, progress=False, budget=NODE_BUDGET)
    assert doc["plans"]["found"] == [False, True]
    assert doc["success_rate"]["normal"] == 0.5
    assert len(doc["plans"]["seconds"]) == len(doc["plans"]["expansions"]) == 2
    assert doc["plans"]["expansions"][0] <= NODE_BUDGET.max_expansions
    by = doc["plan_seconds"]["by_level"]["normal"]
    assert by["median"] == pytest.approx(np.median(doc["plans"]["seconds"]), abs=1e-3)
