"""PPO baseline: a few updates, bit-exact resumption, checkpoints of another kind refused, GAE on a case
worked by hand."""

import numpy as np
import pytest
import torch

from drip_lite.checkpoints import load_checkpoint, save_checkpoint
from drip_lite.evaluate import run_episodes
from drip_lite.nets import EncoderConfig, GaussianActorHead, ObservationEncoder, encoder_config_dict
from drip_lite.policies import load_policy
from drip_lite.ppo import PPOPolicy, evenly_spaced, gae, load_or_train, ppo_config, train
from drip_lite.scenes import generate_scenes, save_scenes


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 6-scene training set and 3 validation scenes."""
    root = tmp_path_factory.mktemp("ppo")
    (root / "data" / "scenes").mkdir(parents=True)
    save_scenes(generate_scenes(6, seed=11, split="test"), root / "data" / "scenes" / "train.json")
    save_scenes(generate_scenes(3, seed=12, split="test"), root / "data" / "scenes" / "val.json")
    return root


def _cfg(root, **kw):
    tiny = dict(num_envs=4, num_steps=6, total_env_steps=72, train_max_steps=10, update_epochs=2)
    return ppo_config(
        "ci",
        train_scenes=str(root / "data/scenes/train.json"),
        val_scenes=str(root / "data/scenes/val.json"),
        eval_scenes=3,
        **{**tiny, "num_minibatches": 4, **kw},
    )


def test_gae_matches_a_case_worked_by_hand():
    # gamma = lambda = 0.5; env 0 runs on, env 1's episode ends at t = 1 (nothing flows back across it)
    rewards = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    values = np.array([[0.5, 0.5], [1.0, 1.0], [1.5, 1.5]])
    dones = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    adv, ret = gae(rewards, values, dones, np.array([2.0, 2.0]), gamma=0.5, lam=0.5)
    # env 0: delta = (1.0, 1.75, 2.5); A_2 = 2.5, A_1 = 1.75 + 0.25 * 2.5, A_0 = 1 + 0.25 * A_1
    # env 1: delta = (1.0, 1.0, 2.5);  A_2 = 2.5, A_1 = 1.0 (episode end), A_0 = 1 + 0.25 * 1
    np.testing.assert_allclose(adv, [[1.59375, 1.25], [2.375, 1.0], [2.5, 2.5]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ret, adv + values, rtol=0, atol=1e-12)


def test_gae_with_lambda_one_is_the_bootstrapped_discounted_return():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    last = rng.normal(size=3)
    _, ret = gae(r, v, np.zeros((7, 3)), last, gamma=0.9, lam=1.0)
    expect = sum(0.9**k * r[k] for k in range(7)) + 0.9**7 * last
    np.testing.assert_allclose(ret[0], expect, atol=1e-12)
    adv0, _ = gae(r, v, np.zeros((7, 3)), last, gamma=0.9, lam=0.0)  # lambda = 0: the TD residual
    np.testing.assert_allclose(adv0[:-1], r[:-1] + 0.9 * v[1:] - v[:-1], atol=1e-12)


def test_ppo_trains_a_few_updates_and_writes_a_loadable_checkpoint(tiny, tmp_path):
    out = tmp_path / "ppo.pt"
    payload = train(_cfg(tiny), out, progress=False, resume=tmp_path / "r.resume")
    assert payload["env_steps"] == 72 and payload["updates"] == 72 // 24
    assert payload["gradient_steps"] == 3 * 2 * 4
    assert not (tmp_path / "r.resume").exists()  # a finished run leaves no resume file
    assert "val" in payload["log"][-1] and set(payload["log"][-1]["val"]) >= {"normal", "medium", "hard"}
    policy = load_policy(str(out))  # dispatch on the kind
    assert isinstance(policy, PPOPolicy) and policy.name == "ppo" and policy.mode == "sample"
    res = run_episodes(policy, generate_scenes(2, seed=2), trials=1)
    assert len(res["success"]) == 2
    mu, sigma = policy.prior(
        {"bev": np.zeros((2, 32, 32)), "lidar": np.full((2, 36), 5.0), "target": np.ones((2, 6))}
    )
    assert mu.shape == sigma.shape == (2, 2) and np.all(sigma > 0)


def test_a_killed_run_resumes_bit_exactly(tiny, tmp_path):
    cfg = _cfg(tiny)
    full = train(cfg, tmp_path / "a.pt", progress=False, resume=tmp_path / "a.resume")
    part = train(cfg, tmp_path / "b.pt", progress=False, stop_after_updates=1, resume=tmp_path / "b.resume")
    assert part["updates"] == 1 and (tmp_path / "b.resume").exists()
    rest = train(cfg, tmp_path / "b.pt", progress=False, resume=tmp_path / "b.resume")
    assert rest["updates"] == full["updates"] and rest["env_steps"] == full["env_steps"]
    for part_name in ("encoder", "actor", "critic_encoder", "critic"):
        for k, v in full[part_name].items():
            torch.testing.assert_close(rest[part_name][k], v, rtol=0, atol=0)
    assert [r.get("train_success") for r in rest["log"]] == [r.get("train_success") for r in full["log"]]


def test_resume_with_another_config_is_refused(tiny, tmp_path):
    train(_cfg(tiny), tmp_path / "c.pt", progress=False, stop_after_updates=1, resume=tmp_path / "c.resume")
    with pytest.raises(ValueError, match="another PPOConfig"):
        train(_cfg(tiny, gamma=0.9), tmp_path / "c.pt", progress=False, resume=tmp_path / "c.resume")


def test_checkpoint_of_another_kind_is_refused(tmp_path):
    enc, actor = ObservationEncoder(), GaussianActorHead(128)
    sac_like = {
        "config": {},
        "encoder_config": encoder_config_dict(EncoderConfig()),
        "encoder": enc.state_dict(),
        "actor": actor.state_dict(),
    }
    save_checkpoint(tmp_path / "sac.pt", "sac", sac_like)
    with pytest.raises(ValueError, match="'sac'.*expected 'ppo'"):
        PPOPolicy.from_checkpoint(load_checkpoint(tmp_path / "sac.pt"))
    with pytest.raises(ValueError, match="'sac' model; expected one of \\['ppo'\\]"):
        load_or_train(tmp_path / "sac.pt", ppo_config("ci"))
    assert not isinstance(load_policy(str(tmp_path / "sac.pt")), PPOPolicy)


def test_uneven_minibatches_are_refused(tiny, tmp_path):
    with pytest.raises(ValueError, match="not divisible by num_minibatches = 5"):
        train(_cfg(tiny, num_minibatches=5), tmp_path / "d.pt", progress=False)


def test_profiles_match_the_sac_env_step_budget():
    from drip_lite.sac import sac_config

    for profile in ("ci", "quick", "full"):
        cfg = ppo_config(profile)
        assert cfg.total_env_steps == sac_config(profile).total_env_steps
        assert cfg.total_env_steps % cfg.batch_size == 0  # whole updates, no overshoot
        assert cfg.gamma == sac_config(profile).gamma == 0.98
        assert cfg.encoder == sac_config(profile).encoder
    with pytest.raises(ValueError, match="profile is 'paper'"):
        ppo_config("paper")


def test_validation_subset_keeps_the_mix_of_levels_of_a_sorted_file():
    levels = ["hard"] * 40 + ["medium"] * 60 + ["normal"] * 40  # data/scenes/val.json's order
    sub = evenly_spaced(levels, 40)
    counts = {lvl: sub.count(lvl) for lvl in set(sub)}
    assert len(sub) == 40 and counts == {"hard": 12, "medium": 16, "normal": 12}  # 0, 3.56, 7.13, ... 139
    assert evenly_spaced(levels[:3], 8) == levels[:3]


def test_shipped_ppo_is_the_full_profile_with_the_priors_encoder():
    """The shipped PPO row is reused only while its config is the full profile's, whose encoder is the SAC
    prior's (the comparison of the two RL rows is at the same encoder)."""
    from pathlib import Path

    from drip_lite.ppo import _config_dict

    root = Path(__file__).resolve().parent.parent / "data/checkpoints"
    ppo = load_checkpoint(root / "ppo.pt", kinds=("ppo",))
    sac = load_checkpoint(root / "sac.pt", kinds=("sac",))
    assert ppo["config"] == _config_dict(ppo_config("full"))
    assert ppo["encoder_config"] == sac["encoder_config"]


def test_train_ppo_cli_keeps_the_profiles_seed_unless_one_is_given(monkeypatch, tmp_path):
    from dataclasses import replace

    from drip_lite import ppo as ppo_module
    from drip_lite.__main__ import main

    seen = {}

    def fake_train(cfg, out):
        seen["cfg"] = cfg
        return {"env_steps": 0, "updates": 0, "gradient_steps": 0, "wall_s": 0.0, "log": []}

    monkeypatch.setattr(ppo_module, "train", fake_train)
    out = str(tmp_path / "p.pt")
    assert main(["train-ppo", "--profile", "full", "--out", out]) == 0
    assert seen["cfg"] == ppo_config("full")
    assert main(["train-ppo", "--profile", "full", "--seed", "3", "--out", out]) == 0
    assert seen["cfg"] == replace(ppo_config("full"), seed=3)


def test_a_killed_ppo_run_leaves_out_unchanged_and_load_or_train_resumes_it(tiny, tmp_path, monkeypatch):
    import drip_lite.ppo as ppo
    from drip_lite.ppo import PPOTrainer

    class Killed(Exception):
        pass

    monkeypatch.setattr(ppo, "resume_path", lambda out: tmp_path / "k.resume")
    cfg = _cfg(tiny, checkpoint_every_s=0.0)  # a resume file after every update
    full = train(cfg, tmp_path / "a.pt", progress=False, resume=tmp_path / "a.resume")
    out = tmp_path / "ppo.pt"
    out.write_bytes(b"the shipped baseline")
    real, calls = PPOTrainer.update, [0]

    def update(self, batch):
        calls[0] += 1
        if calls[0] == 2:
            raise Killed
        return real(self, batch)

    with monkeypatch.context() as m:
        m.setattr(PPOTrainer, "update", update)
        with pytest.raises(Killed):
            train(cfg, out, progress=False)
    assert out.read_bytes() == b"the shipped baseline" and (tmp_path / "k.resume").exists()
    out.unlink()
    ck = load_or_train(out, cfg, progress=False)
    assert ck["complete"] is True and ck["updates"] == full["updates"]
    for k, v in full["actor"].items():
        torch.testing.assert_close(ck["actor"][k], v, rtol=0, atol=0)
