"""Tests of drip_lite.toy, the 2-D band experiment of notebook 02."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from drip_lite import schedules as S
from drip_lite import toy


def test_band_samples_lie_inside_the_band_and_cover_its_angular_extent():
    band = toy.CurvedBand()
    a = band.sample(20_000, np.random.default_rng(0))
    assert band.contains(a).all()
    phi = np.arctan2(a[:, 1] - band.centre[1], a[:, 0] - band.centre[0])
    assert phi.min() == pytest.approx(band.angles[0], abs=0.01)
    assert phi.max() == pytest.approx(band.angles[1], abs=0.01)


def test_band_rejects_points_just_off_its_radius_or_angle():
    band = toy.CurvedBand()
    cx, cy = band.centre
    mid = 0.5 * (band.angles[0] + band.angles[1])

    def at(r, phi):
        return np.array([cx + r * math.cos(phi), cy + r * math.sin(phi)])

    assert band.contains(at(band.radius, mid))
    assert not band.contains(at(band.radius + 1.01 * band.half_width, mid))
    assert not band.contains(at(band.radius - 1.01 * band.half_width, mid))
    assert not band.contains(at(band.radius, band.angles[1] + 0.01))


def test_toy_prior_maps_to_k_star_20_of_100():
    assert toy.toy_k_star(toy.ToyConfig()) == 20


def test_same_seed_gives_the_same_trained_weights():
    cfg = toy.ToyConfig(budgets=(5,), hidden=16)
    a = toy.train_snapshots(cfg, aligned=True, seed=3, k_star=20)[5]
    b = toy.train_snapshots(cfg, aligned=True, seed=3, k_star=20)[5]
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_aligned_start_has_the_aligned_marginal_moments():
    cfg = toy.ToyConfig()
    a = toy.start_samples("drip_aligned_start", cfg, 20, 100_000, np.random.default_rng(1))
    ab = S.cosine_alpha_bars(cfg.K)
    np.testing.assert_allclose(a.mean(0), math.sqrt(ab[20]) * np.asarray(cfg.prior.mean), atol=0.005)
    np.testing.assert_allclose(a.std(0), math.sqrt(1 - ab[20]), rtol=0.01)


def test_unknown_method_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="drip_aligned_start"):
        toy.start_samples("ddpm", toy.ToyConfig(), 20, 4, np.random.default_rng(0))


def test_drip_denoising_moves_prior_samples_into_the_band_after_brief_training():
    cfg = toy.ToyConfig(budgets=(400,), seeds=(0,), n_eval=2000)
    result = toy.run_toy_experiment(cfg, progress=False)
    frac = {m: v[0, 0] for m, v in result["in_band"].items()}
    assert set(frac) == set(toy.METHODS)
    assert all(0.0 <= f <= 1.0 for f in frac.values())
    # the refinement must concentrate the prior: an untrained or mis-wired eps_theta would not
    assert frac["drip"] > 2 * frac["prior"], frac
    start, final = result["samples"]["drip"]
    assert start.shape == final.shape == (2000, 2)


def test_finer_sampling_grid_keeps_the_start_step_and_needs_it_on_the_grid():
    cfg = toy.ToyConfig(hidden=16)
    models = {"standard": toy.EpsMLP(cfg.K, 16), "aligned": toy.EpsMLP(cfg.K, 16)}
    rng = np.random.default_rng(0)
    start, final = toy.sample_method("drip", models, cfg, 20, 8, rng, inference_steps=100)
    assert start.shape == final.shape == (8, 2)
    with pytest.raises(ValueError, match="not on the DDIM grid"):
        toy.sample_method("drip", models, cfg, 18, 8, rng)  # 18 is not a multiple of 100 / 25


def test_every_method_clips_a0_hat_to_the_action_box_by_default_and_the_flag_turns_it_off():
    cfg = toy.ToyConfig(hidden=16)
    assert cfg.clip_sample is True
    torch.manual_seed(0)
    models = {"standard": toy.EpsMLP(cfg.K, 16), "aligned": toy.EpsMLP(cfg.K, 16)}  # untrained: wild a0_hat
    for m in ("dp", "prior_init_only", "drip", "drip_aligned_start"):
        _, clipped = toy.sample_method(m, models, cfg, 20, 256, np.random.default_rng(1))
        _, free = toy.sample_method(m, models, cfg, 20, 256, np.random.default_rng(1), clip_sample=False)
        assert np.abs(clipped).max() <= 1.0 + 1e-6, m  # the last step returns the clipped a0_hat
        assert not np.allclose(clipped, free), m  # the flag really switches the sampler
    off = toy.ToyConfig(hidden=16, clip_sample=False)
    _, via_cfg = toy.sample_method("dp", models, off, 20, 256, np.random.default_rng(1))
    _, via_arg = toy.sample_method("dp", models, cfg, 20, 256, np.random.default_rng(1), clip_sample=False)
    np.testing.assert_array_equal(via_cfg, via_arg)


def test_denoise_with_the_box_matches_the_schedules_ddim_loop_with_clip():
    cfg = toy.ToyConfig(hidden=16)
    torch.manual_seed(2)
    model = toy.EpsMLP(cfg.K, 16)
    ab = S.cosine_alpha_bars(cfg.K)
    grid = S.ddim_timesteps(cfg.K, 25, start=20)
    a = np.random.default_rng(3).normal(size=(64, 2))
    out, chain = toy.denoise(model, a, grid, ab, clip=toy.ACTION_BOX, return_chain=True)
    x = torch.as_tensor(a, dtype=torch.float32)
    with torch.no_grad():
        for k, kp in zip(grid[:-1], grid[1:], strict=True):
            x = S.ddim_step(x, model(x, torch.full((64,), int(k))), int(k), int(kp), ab, clip=(-1.0, 1.0))
    np.testing.assert_allclose(out, x.numpy(), atol=1e-6)
    assert len(chain) == len(grid)


def test_compare_clip_denoises_the_same_snapshots_both_ways():
    cfg = toy.ToyConfig(budgets=(30,), seeds=(0,), n_eval=500, hidden=16)
    result = toy.run_toy_experiment(cfg, progress=False, compare_clip=True)
    assert result["clip_sample"] is True
    other = result["in_band_other_clip"]
    # the undenoised prior does not depend on the sampler; the denoised methods are re-run unclipped
    assert other["prior"][0, 0] == result["in_band"]["prior"][0, 0]
    redo = toy.run_toy_experiment(
        toy.ToyConfig(budgets=(30,), seeds=(0,), n_eval=500, hidden=16, clip_sample=False), progress=False
    )
    for m in toy.METHODS:
        assert other[m][0, 0] == redo["in_band"][m][0, 0], m


def test_k_star_override_trains_and_starts_at_the_given_step():
    """The aligned start is the marginal N(sqrt(abar_k*) mu_RL, (1 - abar_k*) I) of the k* given, computed
    here from the cosine schedule's closed form."""
    cfg = toy.ToyConfig(budgets=(5,), seeds=(0,), n_eval=4000, hidden=16)
    k = np.arange(cfg.K + 1)
    f = np.cos((k / cfg.K + 0.008) / 1.008 * np.pi / 2) ** 2
    abar = f / f[0]
    for k_star in (8, 20):
        out = toy.run_toy_experiment(cfg, progress=False, k_star=k_star)
        start = out["samples"]["drip_aligned_start"][0]
        np.testing.assert_allclose(start.std(0), np.sqrt(1 - abar[k_star]), rtol=0.05)
        np.testing.assert_allclose(
            start.mean(0), np.sqrt(abar[k_star]) * np.asarray(cfg.prior.mean), atol=4 / np.sqrt(4000)
        )
    with pytest.raises(ValueError, match="not on the DDIM grid"):
        toy.run_toy_experiment(cfg, progress=False, k_star=10)


def test_loss_curves_are_recorded_per_seed_and_iteration_and_fall_with_training():
    cfg = toy.ToyConfig(budgets=(200,), seeds=(0, 1), n_eval=100, hidden=32)
    losses = toy.run_toy_experiment(cfg, progress=False)["losses"]
    for kind in ("standard", "aligned"):
        assert losses[kind].shape == (2, 200)
        assert losses[kind][:, -50:].mean() < losses[kind][:, :10].mean(), kind
    # the aligned target eps' = eps + D (mu_RL - a0) has more variance than eps: its loss starts higher
    assert losses["aligned"][:, :10].mean() > losses["standard"][:, :10].mean()


def _tiny_cfg(**kw) -> toy.ToyConfig:
    return toy.ToyConfig(budgets=(5, 10), seeds=(0,), n_eval=200, hidden=16, **kw)


def test_cached_toy_result_round_trips_and_is_read_back_instead_of_rerun(tmp_path, monkeypatch):
    path = tmp_path / "toy.pt"
    first = toy.cached_toy_experiment(path, _tiny_cfg(), compare_clip=True, progress=False)
    assert path.exists()

    def refuse(*a, **k):
        raise AssertionError("the cache should have been read, not rerun and rewritten")

    # (not run_toy_experiment: the key covers the source of the computing code, so patching it reruns)
    monkeypatch.setattr(toy, "save_toy_result", refuse)
    again = toy.cached_toy_experiment(path, _tiny_cfg(), compare_clip=True, progress=False)
    assert again["k_star"] == first["k_star"] and again["budgets"] == first["budgets"]
    for group in ("in_band", "in_band_other_clip", "losses"):
        for name, v in first[group].items():
            np.testing.assert_array_equal(again[group][name], v)
    for m, (start, final) in first["samples"].items():
        np.testing.assert_array_equal(again["samples"][m][0], start)
        np.testing.assert_array_equal(again["samples"][m][1], final)
    a_k, k = torch.randn(7, 2), torch.randint(1, 101, (7,))
    for name, model in first["models"].items():  # the read-back networks compute what the trained ones did
        torch.testing.assert_close(again["models"][name](a_k, k), model(a_k, k), rtol=0, atol=0)


def test_a_changed_config_or_argument_reruns_the_toy_and_rewrites_the_cache(tmp_path):
    path = tmp_path / "toy.pt"
    toy.cached_toy_experiment(path, _tiny_cfg(), progress=False)
    _, args0, key0 = toy.load_toy_result(path)
    out = toy.cached_toy_experiment(path, _tiny_cfg(lr=2e-3), progress=False)
    _, args1, key1 = toy.load_toy_result(path)
    assert key1 != key0 and "0.002" in args1
    assert "in_band_other_clip" not in out
    out = toy.cached_toy_experiment(path, _tiny_cfg(lr=2e-3), compare_clip=True, progress=False)
    assert "in_band_other_clip" in out and toy.load_toy_result(path)[2] != key1


def test_cache_key_changes_with_the_code_that_computes_the_toy_and_with_schedules(tmp_path, monkeypatch):
    args = toy.toy_cache_args(_tiny_cfg())
    key = toy.toy_cache_key(args)
    assert toy.toy_cache_key(toy.toy_cache_args(_tiny_cfg(lr=2e-3))) != key

    def denoise(*a, **k):  # an edited sampler
        return None

    with monkeypatch.context() as m:
        m.setattr(toy, "denoise", denoise)
        assert toy.toy_cache_key(args) != key
    assert toy.toy_cache_key(args) == key
    edited = tmp_path / "schedules.py"
    edited.write_bytes(open(S.__file__, "rb").read() + b"\n# an edit\n")
    monkeypatch.setattr(S, "__file__", str(edited))
    assert toy.toy_cache_key(args) != key


def test_no_cache_path_runs_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = toy.cached_toy_experiment(None, _tiny_cfg(), progress=False)
    assert out["in_band"]["drip"].shape == (1, 2) and list(tmp_path.iterdir()) == []


def test_shipped_toy_results_are_current_with_the_source():
    """Notebook 02 reads these under full and quick; an edit to the toy's computing code or to schedules.py
    makes them stale (rerun notebook 02 under full, which rewrites them)."""
    shipped = sorted(toy.SHIPPED_TOY_DIR.glob("*.pt"))
    assert shipped, f"no toy results in {toy.SHIPPED_TOY_DIR}: run notebooks/02 under full"
    for path in shipped:
        _, args, key = toy.load_toy_result(path)
        assert key == toy.toy_cache_key(args), f"{path.name} is stale: rerun notebooks/02 under full"
