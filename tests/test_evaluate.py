"""The evaluation harness: reproducible runs, the bootstrap CI, Table III metrics, the JSON document."""

import json
from pathlib import Path

import numpy as np
import pytest

from drip_lite.env import SUCCESS, ParkingCore
from drip_lite.evaluate import (
    bootstrap_ci,
    run_episodes,
    success_on_witnessed,
    summarize,
    trajectory_metrics,
)
from drip_lite.files import finite_or_null, read_result_json
from drip_lite.policies import load_policy
from drip_lite.policy import BasePolicy, ExpansionOnlyPolicy, RandomPolicy
from drip_lite.results import evaluate_policy
from drip_lite.scenes import generate_scenes, save_scenes


@pytest.fixture(scope="module")
def scenes():
    return generate_scenes(9, seed=5, split="test")


def test_random_policy_with_a_fixed_seed_is_reproducible(scenes):
    a = run_episodes(RandomPolicy(), scenes, trials=3, seed=7)
    b = run_episodes(RandomPolicy(), scenes, trials=3, seed=7)
    c = run_episodes(RandomPolicy(), scenes, trials=3, seed=8)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert any(not np.array_equal(a[k], c[k]) for k in ("steps", "path_length"))


def test_episodes_are_scene_major_and_each_runs_once(scenes):
    res = run_episodes(RandomPolicy(), scenes, trials=4, seed=0, wave=5)  # fewer rows than episodes
    np.testing.assert_array_equal(res["scene"], np.repeat(np.arange(len(scenes)), 4))
    np.testing.assert_array_equal(res["trial"], np.tile(np.arange(4), len(scenes)))
    assert (res["termination"] > 0).all()  # every episode finished with a real termination
    assert (res["steps"] >= 1).all()


def test_wave_size_does_not_change_the_results_of_a_deterministic_policy(scenes):
    a = run_episodes(ExpansionOnlyPolicy(), scenes, trials=2, wave=256)
    b = run_episodes(ExpansionOnlyPolicy(), scenes, trials=2, wave=3)
    for k in ("success", "steps", "path_length", "gear_shifts"):
        np.testing.assert_array_equal(a[k], b[k])


def test_expansion_only_parks_exactly_where_the_start_has_a_free_shortcut(scenes):
    res = run_episodes(ExpansionOnlyPolicy(), scenes, trials=1)
    core = ParkingCore(scenes, len(scenes))
    core.reset(np.arange(len(scenes)), np.arange(len(scenes)))
    found = core.expand(np.arange(len(scenes)))
    np.testing.assert_array_equal(res["success"], found >= 0)


def test_bootstrap_ci_matches_the_normal_approximation_on_a_large_sample():
    rng = np.random.default_rng(0)
    x = rng.binomial(1, 0.3, size=4000).astype(float)
    lo, hi = bootstrap_ci(x, n_boot=4000, seed=1)
    se = x.std() / np.sqrt(x.size)
    assert lo == pytest.approx(x.mean() - 1.96 * se, abs=0.004)
    assert hi == pytest.approx(x.mean() + 1.96 * se, abs=0.004)


def test_bootstrap_ci_of_a_constant_is_that_constant_and_empty_is_nan():
    assert bootstrap_ci(np.full(10, 0.5)) == (0.5, 0.5)
    assert all(np.isnan(bootstrap_ci(np.zeros(0))))


def test_trajectory_metrics_avg_and_avg_best_on_hand_made_results():
    res = {
        "scene": np.array([0, 0, 1, 1, 2]),
        "success": np.array([True, True, False, True, False]),
        "path_length": np.array([10.0, 6.0, 1.0, 8.0, 2.0]),
        "steps": np.array([12, 8, 3, 9, 50]),
        "gear_shifts": np.array([2, 3, 0, 1, 0]),
    }
    m = trajectory_metrics(res)
    assert m["path_length"]["avg"] == pytest.approx(8.0)  # (10 + 6 + 8) / 3, failures excluded
    assert m["path_length"]["avg_best"] == pytest.approx(7.0)  # (min(10, 6) + 8) / 2
    assert m["steps"]["avg_best"] == pytest.approx(8.5)
    assert m["gear_shifts"]["avg_best"] == pytest.approx(1.5)  # (2 + 1) / 2: best per metric


def test_gear_shifts_are_counted_on_a_hand_made_drive_expansion_included():
    from drip_lite.scenes import Scene, aabb

    # an empty 40 x 40 m map with a far goal: forward, forward, reverse, forward = 2 shifts
    goal = np.array([30.0, 2.0, np.pi / 2])
    scene = Scene(
        kind="bay",
        level="normal",
        start=np.array([5.0, 20.0, 0.0]),
        goal=goal,
        slot=aabb(28.5, 0.0, 31.5, 6.0),
        obstacles=np.zeros((0, 4, 2)),
        bounds=np.array([0.0, 0.0, 40.0, 40.0]),
    )
    core = ParkingCore([scene], 1, analytic_expansion=False)
    core.reset(np.array([0]), np.array([0]))
    for a in ([1.0, 0.0], [0.5, 0.2], [-1.0, 0.0], [0.0, 0.0], [1.0, -0.3]):
        core.step(np.array([a]))
    assert int(core.gear_shifts[0]) == 2  # the zero step keeps the gear
    # with the expansion: its reverse-in segments count against the last driven direction (forward)
    core = ParkingCore([scene], 1, analytic_expansion=True)
    core.reset(np.array([0]), np.array([0]))
    core.step(np.array([[1.0, 0.0]]))
    assert core.status[0] == SUCCESS
    _, segs, _ = core.expansion_paths[0]
    signs = [np.sign(s) for s in segs if abs(s) > 1e-9]
    expected = sum(1 for a, b in zip([1.0, *signs[:-1]], signs, strict=True) if a != b)
    assert int(core.gear_shifts[0]) == expected


class _Constant(BasePolicy):
    name = "constant"

    def act(self, obs, rng):
        return np.zeros((len(obs["target"]), 3))


def test_a_policy_returning_the_wrong_shape_is_refused(scenes):
    with pytest.raises(ValueError, match=r"actions of shape .*expected"):
        run_episodes(_Constant(), scenes, trials=1)


def test_unknown_policy_name_and_missing_file_are_refused_with_the_choices(tmp_path):
    with pytest.raises(FileNotFoundError, match="built-in policy"):
        load_policy(str(tmp_path / "nope.pt"))
    bad = tmp_path / "bad.pt"
    bad.write_text("not a checkpoint")
    with pytest.raises(ValueError, match="could not be read"):
        load_policy(str(bad))


def test_evaluate_json_follows_the_documented_schema(scenes, tmp_path):
    path = tmp_path / "scenes.json"
    save_scenes(scenes, path)
    out = tmp_path / "random.json"
    doc = evaluate_policy("random", str(path), trials=2, seed=3, json_out=str(out), progress=False)
    on_disk = json.loads(out.read_text())
    assert on_disk == json.loads(json.dumps(finite_or_null(doc)))  # NaN (no success) written as null
    for key in ("method", "scenes", "trials", "seed", "success_rate", "ci95", "path_length", "steps"):
        assert key in doc
    assert set(doc["success_rate"]) == {"normal", "medium", "hard", "overall"}
    for lvl, (lo, hi) in doc["ci95"].items():
        assert lo <= doc["success_rate"][lvl] <= hi
    assert set(doc["gear_shifts"]) == {"avg", "avg_best"}
    assert doc["ms_per_step"] > 0
    assert doc["scenes"] == len(scenes) and doc["trials"] == 2


def test_evaluate_with_the_mask_names_the_method_and_refuses_planners(scenes, tmp_path):
    path = tmp_path / "scenes.json"
    save_scenes(scenes, path)
    with pytest.raises(ValueError, match="learned policies"):
        evaluate_policy("search", str(path), trials=1, mask=True, progress=False)
    sac = Path(__file__).resolve().parent.parent / "data" / "checkpoints" / "sac.pt"
    doc = evaluate_policy(str(sac), str(path), trials=2, seed=3, mask=True, progress=False)
    assert doc["method"] == "sac+mask" and doc["scenes"] == len(scenes)


def test_summarize_overall_is_the_mean_over_scenes(scenes):
    res = run_episodes(RandomPolicy(), scenes, trials=2, seed=1)
    doc = summarize(res, scenes, "random", 2, 1)
    assert doc["success_rate"]["overall"] == pytest.approx(res["success"].mean())


def test_action_feasibility_is_inf_for_a_colliding_action_and_finite_for_a_free_one():
    from drip_lite.evaluate import action_feasibility
    from drip_lite.scenes import Scene, aabb

    wall = aabb(5.5, 10.0, 6.5, 30.0)  # a wall ~0.5 m behind the car's rear bumper
    scene = Scene(
        kind="bay",
        level="normal",
        start=np.array([8.0, 20.0, 0.0]),
        goal=np.array([30.0, 2.0, np.pi / 2]),
        slot=aabb(28.5, 0.0, 31.5, 6.0),
        obstacles=wall[None],
        bounds=np.array([0.0, 0.0, 40.0, 40.0]),
    )
    remaining, post = action_feasibility(scene, scene.start, np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]]))
    assert np.isinf(remaining[1])  # reverses into the wall
    assert np.isfinite(remaining[2]) and remaining[2] > 0
    np.testing.assert_allclose(post[2], scene.start)  # the zero action stays put


def test_load_or_evaluate_reuses_a_current_result_and_redoes_a_changed_one(tmp_path, monkeypatch):
    from drip_lite import evaluate as E
    from drip_lite import results

    calls = []

    def fake_evaluate(policy, scenes_file, trials=10, seed=0, **kw):
        calls.append((policy, trials))
        return {
            "version": E.RESULT_VERSION,
            "policy": results.repo_relative(policy),
            "scenes_file": results.repo_relative(scenes_file),
            "trials": trials,
            "seed": seed,
        }

    monkeypatch.setattr(results, "evaluate_policy", fake_evaluate)
    ck = tmp_path / "policy.pt"
    ck.write_bytes(b"weights v1")
    out = tmp_path / "result.json"
    scenes = str(tmp_path / "scenes.json")
    results.load_or_evaluate(out, str(ck), scenes, trials=2)
    results.load_or_evaluate(out, str(ck), scenes, trials=2)
    assert len(calls) == 1, "the second call reuses the current result"
    results.load_or_evaluate(out, str(ck), scenes, trials=3)
    assert len(calls) == 2, "other trials: evaluated again"
    ck.write_bytes(b"weights v2")  # a retrained checkpoint, whatever its file time
    results.load_or_evaluate(out, str(ck), scenes, trials=3)
    assert len(calls) == 3, "another checkpoint content: evaluated again"
    doc = json.loads(out.read_text())
    doc["version"] = 1
    out.write_text(json.dumps(doc))
    results.load_or_evaluate(out, str(ck), scenes, trials=3)
    assert len(calls) == 4, "an older result version: evaluated again"


def test_success_on_witnessed_counts_only_the_scenes_with_a_witness():
    levels = ["hard", "hard", "hard", "medium", "medium", "normal"]
    witness = [True, False, True, True, False, True]
    doc = {
        "scenes_file": "data/scenes/test.json",
        "complete": True,
        "entries": [
            {"index": i, "level": lv, "witness": w}
            for i, (lv, w) in enumerate(zip(levels, witness, strict=True))
        ],
    }
    per_scene = np.array([0.5, 0.2, 0.0, 1.0, 0.0, 0.8])  # scene 1: parked without a witness
    table = success_on_witnessed(per_scene, doc)
    assert table["hard"]["success"] == pytest.approx(0.25) and table["hard"]["witnessed"] == 2
    assert table["hard"]["scenes"] == 3 and table["hard"]["solved_unwitnessed"] == 1
    assert table["medium"]["success"] == 1.0 and table["medium"]["solved_unwitnessed"] == 0
    assert table["overall"]["success"] == pytest.approx((0.5 + 0.0 + 1.0 + 0.8) / 4)
    # the same numbers from run_episodes-style results (2 trials per scene) and from a result document
    results = {
        "scene": np.repeat(np.arange(6), 2),
        "success": np.array([1, 0, 1, 0, 0, 0, 1, 1, 0, 0, 1, 1]) > 0,
    }
    from_episodes = success_on_witnessed(results, doc)
    assert from_episodes["hard"]["success"] == pytest.approx(0.25)
    assert from_episodes["normal"]["success"] == 1.0
    result_doc = {"method": "m", "scenes_file": "data/scenes/test.json", "per_scene": per_scene.tolist()}
    assert success_on_witnessed(result_doc, doc) == table
    with pytest.raises(ValueError, match="expected the same scene file"):
        success_on_witnessed(result_doc | {"scenes_file": "data/scenes/val.json"}, doc)
    with pytest.raises(ValueError, match="no per-scene success"):
        success_on_witnessed({"method": "m", "success_rate": {}}, doc)
    with pytest.raises(ValueError, match=r"expected \(6,\)"):
        success_on_witnessed(per_scene[:5], doc)
    with pytest.raises(ValueError, match="not complete"):
        success_on_witnessed(per_scene, doc | {"complete": False})


def test_load_or_evaluate_tells_a_masked_result_from_an_unmasked_one(scenes, tmp_path):
    from drip_lite import results

    path = tmp_path / "scenes.json"
    save_scenes(scenes[:3], path)
    sac = str(Path(__file__).resolve().parent.parent / "data" / "checkpoints" / "sac.pt")
    out = tmp_path / "r.json"
    plain = results.load_or_evaluate(out, sac, str(path), trials=1, progress=False)
    masked = results.load_or_evaluate(out, sac, str(path), trials=1, progress=False, mask=True)
    assert plain["method"] == "sac" and masked["method"] == "sac+mask" and masked["mask"] is True
    again = results.load_or_evaluate(out, sac, str(path), trials=1, progress=False, mask=True)
    assert again == read_result_json(out)  # the file as readers see it (a non-finite metric is NaN)


def test_trials_far_beyond_memory_are_refused_before_anything_is_allocated(scenes, monkeypatch):
    import tracemalloc

    from drip_lite import episodes as E

    tracemalloc.start()
    with pytest.raises(
        ValueError, match=r"1000000000 trials on \d+ scenes are .* episodes; at most 20,000,000"
    ):
        run_episodes(RandomPolicy(), scenes, trials=1_000_000_000)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50e6  # refused up front (the old harness allocated 8 bytes x episodes per array first)
    monkeypatch.setattr(E, "MAX_EPISODES", 2 * len(scenes))  # the cap itself: its bound still runs
    assert len(run_episodes(RandomPolicy(), scenes, trials=2)["success"]) == 2 * len(scenes)
    with pytest.raises(ValueError, match="at most 2 trials here"):
        run_episodes(RandomPolicy(), scenes, trials=3)
