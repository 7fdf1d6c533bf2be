"""The evaluation harness: reproducible runs, the bootstrap CI, Table III metrics, the JSON document."""

import json
from pathlib import Path

import numpy as np
import pytest

from drip_lite.env import SUCCESS, ParkingCore
from drip_lite.evaluate import (
    bootstrap_ci,
    per_scene_success,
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


def test_expansion_only_parks_by_a_collision_free_path_or_stands_still_until_the_timeout(scenes):
    """Judged without the env's own expansion: an open bay is parked and a slot walled in on all four sides
    is not; every parked episode drove a path no shorter than the Reeds-Shepp shortest from the start, in
    one step plus its chunks, clear of every obstacle by shapely, ending on the goal; every other episode
    never moved and timed out at 50 steps."""
    import shapely

    from drip_lite import reeds_shepp
    from drip_lite.env import TIMEOUT
    from drip_lite.scenes import Scene, aabb, goal_in_slot
    from drip_lite.vehicle import PAPER_SUV

    goal = goal_in_slot((0.0, 2.65), np.pi / 2, PAPER_SUV)
    bounds, start = np.array([-12.0, -0.3, 12.0, 16.0]), np.array([-6.0, 9.0, 0.0])
    walls = np.stack([aabb(-1.6, -0.3, -1.3, 5.7), aabb(1.3, -0.3, 1.6, 5.7), aabb(-1.6, 5.4, 1.6, 5.7)])
    far = aabb(10.0, 14.0, 11.0, 15.0)[None]  # one obstacle far from the path
    open_bay = Scene("bay", "normal", start, goal, aabb(-1.3, 0, 1.3, 5.3), far, bounds)
    closed = Scene("bay", "normal", start, goal, aabb(-1.3, 0, 1.3, 5.3), walls, bounds)
    cases = [open_bay, closed, *scenes]
    res = run_episodes(ExpansionOnlyPolicy(), cases, trials=1, keep_trajectories=True)
    assert res["success"][0] and not res["success"][1]
    radius = PAPER_SUV.min_turning_radius
    for i, scene in enumerate(cases):
        if not res["success"][i]:
            assert res["termination"][i] == TIMEOUT and res["steps"][i] == 50 and res["path_length"][i] == 0
            continue
        assert res["used_expansion"][i] and res["steps"][i] >= 2
        shortest = float(reeds_shepp.shortest_length(scene.start[None], scene.goal[None], radius)[0])
        assert res["path_length"][i] >= shortest - 1e-6
        obstacles = shapely.union_all([shapely.Polygon(q) for q in scene.obstacles])
        traj = res["trajectories"][i]
        np.testing.assert_allclose(traj[-1], scene.goal, atol=1e-6)
        for pose in traj:
            assert not shapely.Polygon(PAPER_SUV.footprint(pose[None])[0]).intersects(obstacles), (i, pose)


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
    assert "policy_options" not in json.loads(out.read_text()), "no options: the document as before"
    results.load_or_evaluate(out, str(ck), scenes, trials=3, k_ratio=0.4)
    assert len(calls) == 5, "another policy option: evaluated again"
    assert json.loads(out.read_text())["policy_options"] == {"k_ratio": 0.4}
    results.load_or_evaluate(out, str(ck), scenes, trials=3, k_ratio=0.4)
    assert len(calls) == 5, "the same option: reused"
    results.load_or_evaluate(out, str(ck), scenes, trials=3)
    assert len(calls) == 6, "the option dropped: evaluated again"
    doc = results.load_or_evaluate(out, str(ck), scenes, trials=3, labels={"refine": {"step": 8}})
    assert len(calls) == 6, "labels alone do not make a result stale"
    assert doc["refine"] == {"step": 8} and json.loads(out.read_text())["refine"] == {"step": 8}
    results.load_or_evaluate(out, str(ck), scenes, trials=3, labels={"refine": {"step": 16}})
    assert len(calls) == 6 and json.loads(out.read_text())["refine"] == {"step": 16}, "relabelled, not rerun"
    ck.write_bytes(b"weights v3")
    results.load_or_evaluate(out, str(ck), scenes, trials=3, labels={"refine": {"step": 32}})
    assert len(calls) == 7 and json.loads(out.read_text())["refine"] == {"step": 32}, "fresh, labelled"
    ck.write_bytes(b"weights v4")
    with pytest.raises(ValueError, match="overwrite"):
        results.load_or_evaluate(out, str(ck), scenes, trials=3, labels={"trials": 5})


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


# ---------------------------------------------------------------- summarize against brute force
def _hand_results():
    """6 scenes x 3 trials, made by hand: scene kinds and levels, per-episode outcomes and metrics."""
    from types import SimpleNamespace

    from drip_lite.env import TERMINATIONS

    scenes = [
        SimpleNamespace(kind=k, level=lvl)
        for k, lvl in [
            ("bay", "normal"),
            ("bay", "normal"),
            ("parallel", "normal"),
            ("bay", "medium"),
            ("parallel", "hard"),
            ("parallel", "hard"),
        ]
    ]
    term = {name: i for i, name in enumerate(TERMINATIONS)}
    outcome = [  # three trials per scene
        ["success", "success", "success"],
        ["success", "collision", "timeout"],
        ["collision", "collision", "out_of_bounds"],
        ["success", "success", "timeout"],
        ["success", "collision", "collision"],
        ["timeout", "timeout", "timeout"],
    ]
    termination = np.array([term[o] for row in outcome for o in row])
    rng = np.random.default_rng(0)
    res = {
        "scene": np.repeat(np.arange(6), 3),
        "trial": np.tile(np.arange(3), 6),
        "termination": termination,
        "success": termination == term["success"],
        "steps": rng.integers(3, 50, 18),
        "path_length": rng.uniform(5.0, 30.0, 18),
        "gear_shifts": rng.integers(0, 9, 18),
        "used_expansion": rng.random(18) < 0.5,
    }
    return res, scenes


def _scene_fraction(res, scene):
    ep = [i for i in range(len(res["scene"])) if res["scene"][i] == scene]
    return sum(bool(res["success"][i]) for i in ep) / len(ep)


def test_summarize_ci_is_a_percentile_bootstrap_over_scenes_by_brute_force():
    """Each bootstrap draw takes S scenes with replacement (numpy's default_rng(seed), one draw of S
    indices per replicate, as bootstrap_ci does) and averages each drawn scene's own success fraction over
    its trials, computed here from the episode rows."""
    res, scenes = _hand_results()
    doc = summarize(res, scenes, "hand", trials=3, seed=4)
    for level in ("normal", "medium", "hard", "overall"):
        members = [i for i, s in enumerate(scenes) if level == "overall" or s.level == level]
        rng = np.random.default_rng(4)
        means = []
        for _ in range(2000):
            draw = rng.integers(0, len(members), size=len(members))
            means.append(sum(_scene_fraction(res, members[j]) for j in draw) / len(members))
        expect = [np.quantile(means, 0.025), np.quantile(means, 0.975)]
        np.testing.assert_allclose(doc["ci95"][level], expect, rtol=0, atol=1e-12, err_msg=level)
        rate = sum(_scene_fraction(res, i) for i in members) / len(members)
        assert doc["success_rate"][level] == pytest.approx(rate, abs=1e-12)
    assert doc["per_scene"] == pytest.approx([1.0, 1 / 3, 0.0, 2 / 3, 1 / 3, 0.0])
    assert doc["levels"] == ["normal", "normal", "normal", "medium", "hard", "hard"]


def test_summarize_ci_widens_with_the_trials_of_a_scene_that_agree_with_each_other():
    """Scenes that either always or never park: the scene bootstrap's CI is about sqrt(trials) wider than
    one over episodes (which would count the 10 correlated trials as 10 independent draws)."""
    from types import SimpleNamespace

    n_scenes, trials = 400, 10
    parks = np.random.default_rng(1).random(n_scenes) < 0.5
    res = {
        "scene": np.repeat(np.arange(n_scenes), trials),
        "success": np.repeat(parks, trials),
        "termination": np.where(np.repeat(parks, trials), SUCCESS, 2),
        **{k: np.ones(n_scenes * trials) for k in ("steps", "path_length", "gear_shifts")},
    }
    scenes = [SimpleNamespace(kind="bay", level="normal")] * n_scenes
    lo, hi = summarize(res, scenes, "clustered", trials, 0)["ci95"]["overall"]
    p = parks.mean()
    half = 1.96 * np.sqrt(p * (1 - p) / n_scenes)  # the normal approximation over scenes
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.1)
    assert (hi - lo) / 2 > 2.5 * 1.96 * np.sqrt(p * (1 - p) / (n_scenes * trials))
    # the document's seed is the bootstrap's: another seed, other draws
    other = summarize(res, scenes, "clustered", trials, 3)["ci95"]["overall"]
    assert other != [lo, hi] and other == list(bootstrap_ci(np.where(parks, 1.0, 0.0), seed=3))


def test_per_scene_success_divides_by_each_scenes_own_trials_and_keeps_scenes_without_episodes():
    res = {"scene": np.array([0, 1, 1, 2, 2, 2]), "success": np.array([True, True, False, True, True, False])}
    np.testing.assert_allclose(per_scene_success(res, 5), [1.0, 0.5, 2 / 3, 0.0, 0.0])


def test_summarize_terminations_by_kind_and_by_level_on_hand_made_results():
    res, scenes = _hand_results()
    doc = summarize(res, scenes, "hand", trials=3, seed=0)
    assert doc["terminations"] == pytest.approx(
        {"success": 7 / 18, "collision": 5 / 18, "out_of_bounds": 1 / 18, "timeout": 5 / 18}
    )
    assert "running" not in doc["terminations"]
    # by kind and level: the mean of the member scenes' fractions; combinations without a scene are left out
    assert doc["by_kind"] == pytest.approx(
        {"bay/normal": (1 + 1 / 3) / 2, "bay/medium": 2 / 3, "parallel/normal": 0.0, "parallel/hard": 1 / 6}
    )
    for level, rows in (("normal", range(0, 9)), ("medium", range(9, 12)), ("hard", range(12, 18))):
        rows = np.array(rows)
        ok = rows[res["success"][rows]]
        for key in ("path_length", "steps", "gear_shifts"):
            got = doc["by_level"][level][key]
            if not ok.size:
                assert np.isnan(got["avg"]) and np.isnan(got["avg_best"])
                continue
            best = [
                min(res[key][i] for i in ok if res["scene"][i] == s) for s in sorted(set(res["scene"][ok]))
            ]
            assert got["avg"] == pytest.approx(np.mean(res[key][ok]), abs=1e-12), (level, key)
            assert got["avg_best"] == pytest.approx(np.mean(best), abs=1e-12), (level, key)
    # the overall metrics are those of every successful episode
    ok = np.flatnonzero(res["success"])
    assert doc["path_length"]["avg"] == pytest.approx(res["path_length"][ok].mean())
    assert (doc["scenes"], doc["trials"], doc["seed"], doc["method"]) == (6, 3, 0, "hand")
    from drip_lite.evaluate import RESULT_VERSION

    assert doc["version"] == RESULT_VERSION and np.isnan(doc["ms_per_step"])
    assert summarize(res, scenes, "hand", 3, 0, ms_per_step=2.5)["ms_per_step"] == 2.5
    # a level without scenes: nan success and CI, and no by_level entry
    only_normal = summarize({k: v[:9] for k, v in res.items()}, scenes[:3], "hand", 3, 0)
    assert np.isnan(only_normal["success_rate"]["hard"]) and all(np.isnan(only_normal["ci95"]["hard"]))
    assert set(only_normal["by_level"]) == {"normal"} and set(only_normal["by_kind"]) == {
        "bay/normal",
        "parallel/normal",
    }


def test_trajectory_metrics_of_runs_that_never_parked_are_nan():
    res = {
        "scene": np.array([0, 0, 1]),
        "success": np.zeros(3, bool),
        "path_length": np.array([3.0, 4.0, 5.0]),
        "steps": np.array([50, 50, 50]),
        "gear_shifts": np.array([1, 2, 3]),
    }
    table = trajectory_metrics(res)
    assert set(table) == {"path_length", "steps", "gear_shifts"}
    assert all(np.isnan(v["avg"]) and np.isnan(v["avg_best"]) for v in table.values())


def test_bootstrap_ci_defaults_to_2000_draws_from_seed_0_and_the_central_95_percent():
    x = np.random.default_rng(5).uniform(0, 1, 30)  # continuous: every quantile moves with the draws
    rng = np.random.default_rng(0)
    means = [x[rng.integers(0, 30, size=30)].mean() for _ in range(2000)]
    expect = (np.quantile(means, 0.025), np.quantile(means, 0.975))
    np.testing.assert_allclose(bootstrap_ci(x), expect, rtol=0, atol=1e-12)
    lo90, hi90 = bootstrap_ci(x, level=0.9)
    assert expect[0] < lo90 < hi90 < expect[1]


def test_summarize_ci_is_drawn_from_the_documents_seed_and_nothing_else():
    """Scenes with 1 to 12 trials: their success fractions take many values, so a CI drawn from any other
    stream than default_rng(seed) would move."""
    from types import SimpleNamespace

    rng = np.random.default_rng(2)
    counts = np.arange(60) % 12 + 1
    scene = np.repeat(np.arange(60), counts)
    res = {
        "scene": scene,
        "success": rng.random(scene.size) < 0.6,
        **{k: np.ones(scene.size) for k in ("steps", "path_length", "gear_shifts")},
    }
    res["termination"] = np.where(res["success"], SUCCESS, 2)
    scenes = [SimpleNamespace(kind="bay", level="normal")] * 60
    doc = summarize(res, scenes, "varied", 12, 7)
    frac = [res["success"][scene == s].mean() for s in range(60)]
    assert doc["ci95"]["overall"] == list(bootstrap_ci(np.array(frac), seed=7))
    assert doc["ci95"]["normal"] == doc["ci95"]["overall"]  # one level: the same scenes, the same draws
