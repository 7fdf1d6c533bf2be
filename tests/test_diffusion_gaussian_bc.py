"""diffusion/gaussian_bc.py: the "Gaussian BC" baseline (issue 22): the encoder with a clipped-Gaussian head,
trained through ``diffusion.train`` by the censored likelihood of the dataset's actions, evaluated through
the policy registry and the harness."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from drip_lite import diffusion as D
from drip_lite.policies import load_policy
from drip_lite.results import evaluate_policy
from drip_lite.scenes import generate_scenes, save_scenes

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_diffusion import fake_sac, synthetic_data  # noqa: E402


def test_the_likelihood_is_the_density_inside_the_box_and_the_clipped_mass_on_its_edges():
    torch.manual_seed(0)
    m, s = torch.rand(64, 2) * 2 - 1, torch.rand(64, 2) + 0.3  # |a - m| / s <= 6.7: double cdfs hold
    a = torch.rand(64, 2) * 2 - 1
    a[::4, 0], a[1::4, 1] = 1.0, -1.0  # clipped draws, exactly on the edge as the rollouts store them
    normal = torch.distributions.Normal(m.double(), s.double())  # float64: the tails' masses stay > 0
    a = a.double()
    log_p = torch.where(
        a >= 1.0,
        torch.log1p(-normal.cdf(torch.ones_like(a))),
        torch.where(a <= -1.0, normal.cdf(-torch.ones_like(a)).log(), normal.log_prob(a)),
    )
    assert D.clipped_gaussian_nll(m, s, a.float()).item() == pytest.approx(
        -log_p.sum(-1).mean().item(), rel=1e-5
    )


def test_bc_gauss_is_a_training_method_on_the_sac_encoder_and_fits_the_actions_mean():
    data, sac = synthetic_data(n=64), fake_sac()
    data.action[:] = np.array([0.4, -0.3])  # one action everywhere: the head's mean must find it
    assert "bc_gauss" in D.TRAIN_METHOD_NAMES and "bc_gauss" not in D.METHOD_NAMES
    cfg = D.DiffusionConfig(epochs=1e3, max_steps=300, batch_size=32, hidden=32, head_lr=3e-3)
    res = D.train("bc_gauss", data, cfg, sac=sac, progress=False)
    for k, v in res.model.encoder.state_dict().items():  # encoder lr 1e-5: still close to SAC's start
        torch.testing.assert_close(v, sac["encoder"][k], atol=0.05, rtol=0)
    assert res.history["loss_nll"][-20:].mean() < res.history["loss_nll"][:20].mean() - 1.0
    mean = res.policy(mode="mean").act({k: v[:8] for k, v in data.obs.items()}, np.random.default_rng(0))
    np.testing.assert_allclose(mean, np.tile([0.4, -0.3], (8, 1)), atol=0.1)
    with pytest.raises(ValueError, match="needs the SAC checkpoint"):
        D.train("bc_gauss", data, cfg, sac=None, progress=False)


def test_the_bc_head_round_trips_through_evaluate(tmp_path):
    data, sac = synthetic_data(n=40), fake_sac()
    res = D.train(
        "bc_gauss", data, D.DiffusionConfig(max_steps=3, batch_size=8, hidden=32), sac=sac, progress=False
    )
    path = tmp_path / "bc_gauss.pt"
    res.save(path)
    pol = load_policy(str(path))  # the registry, by the checkpoint's kind
    assert isinstance(pol, D.GaussianBCPolicy) and pol.name == "bc_gauss"
    obs = {k: v[:5] for k, v in data.obs.items()}
    np.testing.assert_array_equal(
        pol.act(obs, np.random.default_rng(3)), res.policy().act(obs, np.random.default_rng(3))
    )
    scenes = generate_scenes(2, seed=5, split="test")
    save_scenes(scenes, tmp_path / "two.json")
    doc = evaluate_policy(str(path), str(tmp_path / "two.json"), trials=2, seed=0, progress=False)
    assert doc["method"] == "bc_gauss" and doc["scenes"] == 2 and doc["trials"] == 2
    assert 0.0 <= doc["success_rate"]["overall"] <= 1.0 and "network_evals" not in doc
    again = evaluate_policy(str(path), str(tmp_path / "two.json"), trials=2, seed=0, progress=False)
    assert again["per_scene"] == doc["per_scene"]  # seeded: the same episodes
    assert load_policy(str(path), mode="mean").name == "bc_gauss@mean"
    with pytest.raises(ValueError, match="not a chain; it takes mode and device, not sigma_scale"):
        load_policy(str(path), sigma_scale=2.0)  # the width study's option names the problem
