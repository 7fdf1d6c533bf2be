"""Planners that see the map (drip_lite.planners, issue 9)."""

from __future__ import annotations

import numpy as np
import pytest

from drip_lite.env import SUCCESS, ParkingCore
from drip_lite.planners import SearchPolicy, search_plan
from drip_lite.scenes import generate_scenes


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


def test_search_plan_gives_the_same_results_as_before_the_move_to_planners(scenes):
    """The expected list was computed on these scenes (generate_scenes(6, seed=91, split='test')) with
    beam=16, seed=0, step_fractions=(1.0,) by running search_plan from git commit 9cab807's
    drip_lite/planners.py (the code as moved out of env.py, before `actions` was added), and frozen
    here as a literal: (success, steps, path length [m] rounded to 1e-6)."""
    expected = [
        (True, 43, 52.716725),
        (False, 50, None),
        (True, 13, 16.249536),
        (True, 19, 22.389124),
        (True, 12, 13.985764),
        (True, 9, 9.535258),
    ]
    got = []
    for scene in scenes:
        r = search_plan(scene, beam=16, seed=0, step_fractions=(1.0,))
        got.append((r["success"], r["steps"], round(r["path_length"], 6) if r["success"] else None))
    assert got == expected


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
