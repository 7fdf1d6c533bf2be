"""The case-study and visualisation figures: the panels they promise, shares computed from the data."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from drip_lite import diffusion as D
from drip_lite import figures as FG
from drip_lite.nets import (
    EncoderConfig,
    GaussianActorHead,
    ObservationEncoder,
    encoder_config_dict,
    obs_to_tensor,
)
from drip_lite.policy import ExpansionOnlyPolicy, RandomPolicy
from drip_lite.scenes import generate_scenes

N_ACTIONS = 24


@pytest.fixture(scope="module")
def scenes():
    return generate_scenes(12, seed=3, split="test")


@pytest.fixture(scope="module")
def policies():
    """Untrained DP and DRIP policies on a random SAC prior (the figures need no trained weights)."""
    torch.manual_seed(0)
    cfg = EncoderConfig()
    sac = {
        "kind": "sac",
        "encoder": ObservationEncoder(cfg).state_dict(),
        "encoder_config": encoder_config_dict(cfg),
        "actor": GaussianActorHead(cfg.latent_dim).state_dict(),
    }
    small = D.DiffusionConfig(hidden=32)
    dp = D.DiffusionPolicy(*D.untrained("dp", sac, small, seed=1))
    drip = D.DiffusionPolicy(*D.untrained("drip_il", sac, small, seed=2))
    return dp, drip


@pytest.fixture(scope="module")
def case(scenes, policies):
    scene = next(s for s in scenes if s.kind == "bay")
    return FG.case_study(scene, scene.start, *policies, n_actions=N_ACTIONS, seed=0)


def _percent(title: str) -> float:
    m = re.search(r"(\d+)% infeasible", title)
    assert m, title
    return int(m.group(1)) / 100


def test_case_study_figure_has_the_scene_and_six_titled_action_panels(case):
    fig = FG.draw_case_study(case)
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert titles[0].startswith("(a)")
    assert [t.split(")")[0][1:] for t in titles[1:]] == list(FG.CASE_STUDY_PANELS)
    assert all(len(case.panels[k].actions) == N_ACTIONS for k in FG.CASE_STUDY_PANELS)


def test_case_study_titles_print_the_share_of_actions_without_a_free_path_judged_by_shapely(case):
    """Checked without action_feasibility: an action whose arc hits an obstacle (shapely, on sub-poses every
    2 cm) has no remaining length, a free one's remaining Reeds-Shepp length is at least the straight
    distance to the goal; the title prints the share of actions without one."""
    import shapely

    from drip_lite.vehicle import PAPER_SUV, arc_poses

    obstacles = shapely.union_all([shapely.Polygon(q) for q in case.scene.obstacles])
    fig = FG.draw_case_study(case)
    by_key = {t.split(")")[0][1:]: t for t in (ax.get_title() for ax in fig.axes) if "infeasible" in t}
    for key in FG.CASE_STUDY_PANELS:
        panel = case.panels[key]
        a = np.clip(panel.actions, -1, 1)
        step, steer = a[:, 0] * 1.25, a[:, 1] * PAPER_SUV.max_steer  # EnvConfig's s_max [m], full lock [rad]
        sub = arc_poses(np.repeat(case.pose[None], len(a), 0), step, steer, PAPER_SUV, 64)
        for i in range(len(a)):
            hits = any(shapely.Polygon(PAPER_SUV.footprint(p[None])[0]).intersects(obstacles) for p in sub[i])
            if hits:
                assert not np.isfinite(panel.remaining[i]), (key, i)
            elif np.isfinite(panel.remaining[i]):
                straight = np.hypot(*(sub[i, -1, :2] - case.scene.goal[:2]))
                assert panel.remaining[i] >= straight - 1e-6, (key, i)
        share = np.mean([not np.isfinite(r) for r in panel.remaining])
        assert _percent(by_key[key]) == pytest.approx(round(share, 2), abs=0.006)


def test_case_study_panels_come_from_each_methods_start(case, policies):
    _, drip = policies
    noise = case.panels["c-1"].actions  # DP starts from N(0, I) at K
    assert abs(noise.mean()) < 0.5 and 0.6 < noise.std() < 1.4
    assert np.all(np.abs(case.panels["b-1"].actions) <= 1)
    obs = FG.observation_at(case.scene, case.pose, 1)
    mu, sigma = drip.prior.moments(obs_to_tensor(obs))
    start = case.panels["d-1"].actions  # DRIP starts from N(mu_RL, sigma_RL^2) at k*
    tol = 5 * sigma.numpy()[0] / np.sqrt(N_ACTIONS) + 1e-3
    assert np.all(np.abs(start.mean(0) - mu.numpy()[0]) < tol)
    assert case.k_star == drip.k_start


def test_case_study_with_the_same_seed_gives_the_same_panels(case, policies):
    again = FG.case_study(case.scene, case.pose, *policies, n_actions=N_ACTIONS, seed=0)
    for key in FG.CASE_STUDY_PANELS:
        np.testing.assert_array_equal(case.panels[key].actions, again.panels[key].actions)


def test_case_study_without_a_prior_is_refused(scenes, policies):
    dp, _ = policies
    no_prior = D.DiffusionPolicy(dp.model, None)  # a DP model loaded without SAC weights
    with pytest.raises(ValueError, match="prior"):
        FG.case_study(scenes[0], scenes[0].start, dp, no_prior, n_actions=4)


def test_visualisation_scenes_are_the_first_of_each_kind_and_level(scenes):
    picks = FG.visualisation_scenes(scenes)
    assert [(s.kind, s.level) for s in picks] == list(FG.VISUALISATION_SCENES)
    for s, (kind, level) in zip(picks, FG.VISUALISATION_SCENES, strict=True):
        first = next(i for i, t in enumerate(scenes) if t.kind == kind and t.level == level)
        assert s is scenes[first]


def test_visualisation_scenes_refuses_a_set_without_a_hard_parallel_scene(scenes):
    without = [s for s in scenes if not (s.kind == "parallel" and s.level == "hard")]
    with pytest.raises(ValueError, match="hard parallel"):
        FG.visualisation_scenes(without)


def test_trajectories_figure_has_a_row_per_policy_and_success_counts_in_titles(scenes):
    picks = FG.visualisation_scenes(scenes)
    policies = {"random": RandomPolicy(), "standing still": ExpansionOnlyPolicy()}
    results = FG.visualisation_trials(policies, picks, trials=2, seed=0)
    fig = FG.draw_trajectories(picks, results)
    assert len(fig.axes) == 2 * len(picks)
    for i, ax in enumerate(fig.axes):
        label = list(policies)[i // len(picks)]
        res, c = results[label], i % len(picks)
        parked = int(res["success"][res["scene"] == c].sum())
        assert ax.get_title().startswith(label) and ax.get_title().endswith(f"{parked}/2 parked")
        assert len(ax.lines) >= 2  # one line per trial (plus the start arrow's patch, not a line)


def test_save_figure_leaves_only_the_final_file(tmp_path, case):
    path = FG.save_figure(FG.draw_case_study(case), tmp_path / "sub" / "case.png")
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["case.png"]
    assert path.endswith("case.png")


def test_a_widened_start_widens_the_prior_panel_by_the_same_tau(scenes, policies):
    dp, drip = policies
    wide = D.DiffusionPolicy(drip.model, drip.prior, sigma_scale=3.0)
    scene = next(s for s in scenes if s.kind == "bay")
    plain = FG.case_study(scene, scene.start, dp, drip, n_actions=N_ACTIONS, seed=0)
    widened = FG.case_study(scene, scene.start, dp, wide, n_actions=N_ACTIONS, seed=0)
    obs = FG.observation_at(scene, scene.start, 1)
    mu, _ = drip.prior.moments(obs_to_tensor(obs))
    mu = mu.numpy()[0]
    a, b = plain.panels["b-2"].actions, widened.panels["b-2"].actions
    inside = (np.abs(a) < 1).all(1) & (np.abs(b) < 1).all(1)  # the same draws z, unclipped in both
    np.testing.assert_allclose(b[inside] - mu, 3.0 * (a[inside] - mu), atol=1e-6)
    assert "sigma x 3" in widened.panels["b-2"].label and "sigma x" not in plain.panels["b-2"].label
