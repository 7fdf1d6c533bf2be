"""Episodes: success fractions read off per-episode results, by hand, and the loop the checks use."""

import numpy as np

from drip_lite.episodes import per_scene_success, run_episodes, success_rates
from drip_lite.evaluate import summarize
from drip_lite.policy import RandomPolicy
from drip_lite.scenes import generate_scenes


def test_success_rates_weigh_every_scene_the_same_whatever_its_trials():
    scenes = generate_scenes(6, seed=11, split="test")  # two scenes per level, in level order
    levels = [s.level for s in scenes]
    # scene 0 runs 4 trials (1 parks), scene 1 runs 1 trial (it parks): per scene 0.25 and 1.0
    results = {
        "scene": np.array([0, 0, 0, 0, 1, 2, 3, 3, 4, 5]),
        "success": np.array([1, 0, 0, 0, 1, 0, 1, 1, 0, 0], dtype=bool),
    }
    frac = per_scene_success(results, len(scenes))
    np.testing.assert_allclose(frac, [0.25, 1.0, 0.0, 1.0, 0.0, 0.0])
    rates = success_rates(results, scenes)
    for level in ("normal", "medium", "hard"):
        sel = [i for i, lvl in enumerate(levels) if lvl == level]
        assert rates[level] == np.mean(frac[sel])
    assert rates["overall"] == np.mean(frac) != results["success"].mean()  # scenes, not episodes


def test_success_rates_are_nan_for_a_level_without_scenes():
    scenes = [s for s in generate_scenes(6, seed=11, split="test") if s.level != "hard"]
    results = {"scene": np.arange(len(scenes)), "success": np.ones(len(scenes), bool)}
    rates = success_rates(results, scenes)
    assert np.isnan(rates["hard"]) and rates["overall"] == 1.0


def test_the_training_checks_read_what_the_result_document_reports():
    scenes = generate_scenes(6, seed=11, split="val")
    res = run_episodes(RandomPolicy(), scenes, trials=3, seed=2)
    doc = summarize(res, scenes, "random", 3, 2)
    assert success_rates(res, scenes) == doc["success_rate"]
