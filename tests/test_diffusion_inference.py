"""diffusion/inference.py, N-candidate selection (issue 22, Diffusion-QL's ``sample_action``): N chains per
observation, one kept by a softmax over Q, for the critic methods only."""

import copy
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from drip_lite import diffusion as D
from drip_lite.policies import load_policy

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_diffusion import fake_sac, synthetic_data  # noqa: E402

SMALL = D.DiffusionConfig(max_steps=2, batch_size=8, hidden=32)


class StepLengthCritic(torch.nn.Module):
    """Q(o, a) = scale * a[0] (both twins): prefers the longest forward step."""

    def __init__(self, scale: float):
        super().__init__()
        self.scale = scale

    def forward(self, h, a):
        q = self.scale * a[:, 0]
        return q, q + 1.0  # the min is the first


@pytest.fixture(scope="module")
def trained():
    data, sac = synthetic_data(n=40), fake_sac()
    return data, D.train("drip_rl", data, SMALL, sac=sac, progress=False)


@pytest.mark.parametrize("scale", [1.0, 1000.0])
def test_the_pick_is_a_softmax_draw_over_q_among_the_chains_the_plain_policy_would_run(trained, scale):
    data, res = trained
    critic = copy.deepcopy(res.critic)
    critic.q = StepLengthCritic(scale)
    n, N = 6, 7
    obs = {k: v[:n] for k, v in data.obs.items()}
    pol = res.policy(n_candidates=N, critic=critic)
    assert pol.name == "drip_rl+q7" and pol.n_network_evals == len(res.policy().steps)
    _, chosen = pol.sample(obs, np.random.default_rng(5))
    # the same draws by hand: the plain chain on every observation repeated N times, then one uniform each
    rng = np.random.default_rng(5)
    rep = {k: np.repeat(v, N, axis=0) for k, v in obs.items()}
    cands = np.clip(res.policy().sample(rep, rng)[1], -1, 1).reshape(n, N, 2)
    q = scale * cands[..., 0]
    p = np.exp(q - q.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    u = rng.random((n, 1))
    pick = (p.cumsum(1) < u).sum(1)
    np.testing.assert_allclose(chosen, cands[np.arange(n), pick], atol=1e-6)
    if scale == 1000.0:  # a sharp softmax is the argmax
        np.testing.assert_allclose(chosen[:, 0], cands[..., 0].max(1), atol=1e-6)


def test_selection_needs_the_critics_and_a_checkpoint_carries_the_option(trained, tmp_path):
    data, res = trained
    il = D.train("drip_il", data, SMALL, sac=fake_sac(), progress=False)
    with pytest.raises(ValueError, match="needs the critics; 'drip_il' has none"):
        il.policy(n_candidates=50)
    il.save(tmp_path / "drip_il.pt")
    with pytest.raises(ValueError, match="stores no critics"):
        load_policy(str(tmp_path / "drip_il.pt"), n_candidates=50)
    with pytest.raises(ValueError, match="n_candidates is 0"):
        res.policy(n_candidates=0)
    # an option at evaluation on a plain checkpoint ...
    res.save(tmp_path / "drip_rl.pt")
    assert load_policy(str(tmp_path / "drip_rl.pt")).name == "drip_rl"
    assert load_policy(str(tmp_path / "drip_rl.pt"), n_candidates=50).name == "drip_rl+q50"
    # ... or the config's default, which 1 turns off
    cfg = dataclasses.replace(SMALL, n_candidates=4)
    withq = D.train("dql", data, cfg, sac=None, progress=False)
    withq.save(tmp_path / "dql.pt")
    pol = load_policy(str(tmp_path / "dql.pt"))
    assert pol.name == "dql+q4" and pol.n_candidates == 4
    obs = {k: v[:3] for k, v in data.obs.items()}
    np.testing.assert_array_equal(
        pol.act(obs, np.random.default_rng(0)), withq.policy().act(obs, np.random.default_rng(0))
    )
    assert load_policy(str(tmp_path / "dql.pt"), n_candidates=1).name == "dql"


def test_the_evaluate_command_takes_the_candidates_option(trained, tmp_path):
    from drip_lite.__main__ import main
    from drip_lite.scenes import generate_scenes, save_scenes

    _, res = trained
    res.save(tmp_path / "drip_rl.pt")
    save_scenes(generate_scenes(1, seed=2, split="test"), tmp_path / "one.json")
    argv = ["evaluate", "--policy", str(tmp_path / "drip_rl.pt"), "--scenes", str(tmp_path / "one.json")]
    out = tmp_path / "r.json"
    assert main([*argv, "--trials", "1", "--candidates", "3", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["method"] == "drip_rl+q3"
