"""PPO baseline: a few updates, bit-exact resumption, checkpoints of another kind refused, GAE on a case
worked by hand."""

import numpy as np
import pytest
import torch

from drip_lite.checkpoints import load_checkpoint, save_checkpoint
from drip_lite.nets import EncoderConfig, GaussianActorHead, ObservationEncoder, encoder_config_dict
from drip_lite.policies import load_policy
from drip_lite.ppo import PPOAgent, PPOPolicy, evenly_spaced, gae, load_or_train, ppo_config, train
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
    # the file holds the trained actor: its mean action is tanh(m) of the payload's networks, not fresh ones
    mean_policy = PPOPolicy.from_checkpoint(load_checkpoint(out), mode="mean")
    enc, actor = (
        ObservationEncoder(policy.encoder.config),
        GaussianActorHead(policy.encoder.config.latent_dim),
    )
    enc.load_state_dict(payload["encoder"])
    actor.load_state_dict(payload["actor"])
    rng = np.random.default_rng(0)
    obs = {
        "bev": np.zeros((3, 32, 32), np.float32),
        "lidar": rng.uniform(0.5, 10.0, (3, 36)).astype(np.float32),
        "target": rng.normal(size=(3, 6)).astype(np.float32),
    }
    with torch.no_grad():
        m, _ = actor(enc({k: torch.as_tensor(v) for k, v in obs.items()}))
    np.testing.assert_allclose(mean_policy.act(obs, rng), np.tanh(m.numpy()), atol=1e-6)
    torch.manual_seed(0)
    fresh = PPOAgent(_cfg(tiny).encoder).actor.state_dict()  # the weights training started from
    assert any(not torch.equal(v, fresh[k]) for k, v in payload["actor"].items()), "trained, not fresh"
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
    # wide: the continued SAC prior's env steps in all (its 1M-step source + 500k), on its splits
    from drip_lite.sac import sac_source_config

    wide, sac_wide = ppo_config("wide"), sac_config("wide")
    assert wide.total_env_steps == sac_source_config("wide").total_env_steps + sac_wide.total_env_steps
    assert wide.total_env_steps % wide.batch_size == 0 and wide.encoder == sac_wide.encoder
    assert (wide.train_scenes, wide.val_scenes) == (sac_wide.train_scenes, sac_wide.val_scenes)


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


# ---------------------------------------------------------------- one update against a hand computation
def _bare_ppo(**overrides):
    """A PPOTrainer with PPOTrainer.__init__'s agent and optimiser but no env (update() reads neither)."""
    from drip_lite.ppo import PPOAgent, PPOConfig, PPOTrainer

    cfg = PPOConfig(encoder=EncoderConfig(use_bev=False, latent_dim=16), **overrides)
    tr = PPOTrainer.__new__(PPOTrainer)
    tr.cfg, tr.device, tr.rng = cfg, torch.device("cpu"), np.random.default_rng(0)
    torch.manual_seed(0)
    tr.agent = PPOAgent(cfg.encoder)
    tr.opt = torch.optim.Adam(tr.agent.parameters(), lr=cfg.lr, eps=1e-5)
    tr.updates = tr.gradient_steps = 0
    return tr


def test_one_ppo_update_matches_the_clipped_surrogate_and_clipped_value_loss_by_hand():
    """One minibatch, one epoch: the returned losses are those of the networks before the step.
    Ratios r = pi / pi_old are planted on both sides of [1 - eps, 1 + eps] with advantages of both signs;
    by cases, the clipped objective takes min(r, 1 + eps) A for A >= 0 and max(r, 1 - eps) A for A < 0.
    Values are planted inside and outside V_old +- eps: the loss is the larger of the two squared errors."""
    from torch.distributions import Normal, TanhTransform, TransformedDistribution

    n, eps = 8, 0.2
    tr = _bare_ppo(
        num_envs=n,
        num_steps=1,
        num_minibatches=1,
        update_epochs=1,
        clip_coef=eps,
        ent_coef=0.01,
        vf_coef=0.5,
        anneal_lr=False,
    )
    rng = np.random.default_rng(3)
    obs = {
        "bev": np.zeros((n, 32, 32), np.float32),
        "lidar": rng.uniform(0.5, 10.0, (n, 36)).astype(np.float32),
        "target": rng.normal(size=(n, 6)).astype(np.float32),
    }
    u = rng.normal(size=(n, 2)).astype(np.float32)
    t_obs = {k: torch.as_tensor(v) for k, v in obs.items()}
    with torch.no_grad():
        m, log_s = tr.agent.actor(tr.agent.encoder(t_obs))
        dist = TransformedDistribution(Normal(m.double(), log_s.double().exp()), [TanhTransform()])
        logp_new = dist.log_prob(torch.tanh(torch.as_tensor(u)).double()).sum(-1).numpy()
        v_new = tr.agent.value(t_obs).numpy().astype(np.float64)
    ratio = np.array([0.5, 0.9, 1.1, 1.5, 0.5, 0.9, 1.1, 1.5])
    adv = np.array([1.0, 2.0, 0.5, 1.5, -1.0, -2.0, -0.5, -0.2])  # mean 0.1625: normalising moves them
    dv = np.array([-0.5, -0.1, 0.1, 0.5, -0.5, -0.1, 0.1, 0.5])  # V - V_old: half beyond eps
    ret = v_new + np.array([1.0, -1.0, 1.0, 0.0, 0.0, 1.0, -1.0, 1.0])
    batch = {
        **obs,
        "u": u,
        "logp": (logp_new - np.log(ratio)).astype(np.float32),
        "value": (v_new - dv).astype(np.float32),
        "adv": adv.astype(np.float32),
        "ret": ret.astype(np.float32),
    }
    out = tr.update(batch)

    a = (adv - adv.mean()) / adv.std(ddof=1)  # normalised per minibatch (torch's std is unbiased)
    objective = [
        min(r, 1 + eps) * x if x >= 0 else max(r, 1 - eps) * x for r, x in zip(ratio, a, strict=True)
    ]
    assert out["pg_loss"] == pytest.approx(-np.mean(objective), rel=1e-4)
    v_old = v_new - dv
    v_clip = v_old + np.clip(dv, -eps, eps)
    expect_v = 0.5 * np.mean(np.maximum((v_new - ret) ** 2, (v_clip - ret) ** 2))
    assert out["v_loss"] == pytest.approx(expect_v, rel=1e-4)
    # rows 3 and 4 moved 0.5 > eps onto R: the clipped value, 0.3 short of R, sets their error
    assert ((v_clip - ret)[[3, 4]] ** 2 > (v_new - ret)[[3, 4]] ** 2 + 0.08).all()
    entropy = Normal(m.double(), log_s.double().exp()).entropy().sum(-1).mean()
    assert out["entropy"] == pytest.approx(float(entropy), rel=1e-5)
    assert out["clip_frac"] == pytest.approx(0.5)  # |r - 1| > eps in 4 of the 8 rows
    assert out["approx_kl"] == pytest.approx(np.mean((ratio - 1) - np.log(ratio)), rel=1e-4)
    assert tr.updates == 1 and tr.gradient_steps == 1
    explained = 1 - np.var(batch["ret"] - batch["value"]) / np.var(batch["ret"])
    assert out["explained_var"] == pytest.approx(explained, rel=1e-5)


def test_without_value_clipping_the_value_loss_is_half_the_mean_squared_error():
    n = 4
    tr = _bare_ppo(
        num_envs=n,
        num_steps=1,
        num_minibatches=1,
        update_epochs=1,
        clip_vloss=False,
        norm_adv=False,
        anneal_lr=False,
    )
    rng = np.random.default_rng(0)
    obs = {
        "bev": np.zeros((n, 32, 32), np.float32),
        "lidar": rng.uniform(0.5, 10.0, (n, 36)).astype(np.float32),
        "target": rng.normal(size=(n, 6)).astype(np.float32),
    }
    with torch.no_grad():
        v = tr.agent.value({k: torch.as_tensor(x) for k, x in obs.items()}).numpy()
    ret = v + np.array([2.0, -2.0, 0.5, 0.0], np.float32)
    batch = {
        **obs,
        "u": np.zeros((n, 2), np.float32),
        "logp": np.zeros(n, np.float32),
        "value": v - 1.0,
        "adv": np.array([1.0, -1.0, 2.0, 0.0], np.float32),
        "ret": ret,
    }
    out = tr.update(batch)
    assert out["v_loss"] == pytest.approx(0.5 * np.mean([4.0, 4.0, 0.25, 0.0]), rel=1e-4)


def test_anneal_lr_decays_linearly_to_zero_over_the_budget():
    tr = _bare_ppo(num_envs=2, num_steps=2, num_minibatches=1, update_epochs=1, total_env_steps=16, lr=1e-3)
    rng = np.random.default_rng(0)
    batch = {
        "bev": np.zeros((4, 32, 32), np.float32),
        "lidar": rng.uniform(0.5, 10.0, (4, 36)).astype(np.float32),
        "target": rng.normal(size=(4, 6)).astype(np.float32),
        "u": np.zeros((4, 2), np.float32),
        "logp": np.zeros(4, np.float32),
        "value": np.zeros(4, np.float32),
        "adv": np.array([1.0, -1.0, 0.5, 0.0], np.float32),
        "ret": np.ones(4, np.float32),
    }
    lrs = []
    for _ in range(4):
        tr.update(batch)
        lrs.append(tr.opt.param_groups[0]["lr"])
    np.testing.assert_allclose(lrs, [1e-3, 0.75e-3, 0.5e-3, 0.25e-3], rtol=1e-12)


def test_rollout_bootstraps_a_timeout_from_its_last_observation_and_not_a_crash(tiny):
    """r_t += gamma V(o_final) for a truncation (the observation carries no clock), nothing for a
    termination; done = terminated or truncated (GAE flows nothing back across either)."""
    from drip_lite.ppo import PPOTrainer

    cfg = _cfg(tiny, num_envs=16, num_steps=6, train_max_steps=3, gamma=0.9)
    tr = PPOTrainer(cfg)
    seen = []
    real_step = tr.envs.step

    def step(a):
        out = real_step(a)
        seen.append(out)
        return out

    tr.envs.step = step
    batch = tr.rollout()
    n = cfg.num_envs
    boots = 0
    from drip_lite.nets import obs_to_tensor

    for t, (_, r, term, trunc, infos) in enumerate(seen):
        expect = r.astype(np.float64).copy()
        cut = trunc & ~term
        if cut.any():
            with torch.no_grad():
                final = {k: v[cut] for k, v in infos["final_obs"].items()}
                expect[cut] += 0.9 * tr.agent.value(obs_to_tensor(final)).numpy()
            boots += cut.sum()
        np.testing.assert_allclose(batch["reward"][t * n : (t + 1) * n], expect, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(batch["done"][t * n : (t + 1) * n], (term | trunc).astype(np.float32))
    assert boots > 0 and any(s[2].any() for s in seen), "the check needs timeouts and real ends"


def _ppo_batch(n, seed=0, bev_dtype=np.float32):
    rng = np.random.default_rng(seed)
    return {
        "bev": (rng.random((n, 32, 32)) < 0.2).astype(bev_dtype),
        "lidar": rng.uniform(0.5, 10.0, (n, 36)).astype(np.float32),
        "target": rng.normal(size=(n, 6)).astype(np.float32),
        "u": rng.normal(size=(n, 2)).astype(np.float32),
        "logp": rng.normal(-2.0, 0.3, n).astype(np.float32),
        "value": rng.normal(size=n).astype(np.float32),
        "adv": rng.normal(0.3, 1.0, n).astype(np.float32),
        "ret": rng.normal(size=n).astype(np.float32),
    }


def test_a_ppo_step_follows_the_gradient_of_clip_minus_entropy_plus_value_loss():
    """Plain SGD in place of Adam, so the step is -lr * the gradient of L = L_clip - c_H H + c_V L_V; the
    gradient comes from autograd on a copy of the networks with the loss written out here."""
    import copy

    n = 6
    tr = _bare_ppo(
        num_envs=n,
        num_steps=1,
        num_minibatches=1,
        update_epochs=1,
        anneal_lr=False,
        ent_coef=0.3,
        vf_coef=0.7,
        max_grad_norm=1e9,
    )
    tr.opt = torch.optim.SGD(tr.agent.parameters(), lr=0.05)
    batch = _ppo_batch(n, seed=1)
    ref = copy.deepcopy(tr.agent)
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    obs = {k: t[k] for k in ("bev", "lidar", "target")}
    logp, entropy, v = ref.evaluate(obs, t["u"])
    ratio = (logp - t["logp"]).exp()
    a = (t["adv"] - t["adv"].mean()) / t["adv"].std()
    pg = torch.maximum(-a * ratio, -a * ratio.clamp(0.8, 1.2)).mean()
    v_clip = t["value"] + (v - t["value"]).clamp(-0.2, 0.2)
    v_loss = 0.5 * torch.maximum((v - t["ret"]) ** 2, (v_clip - t["ret"]) ** 2).mean()
    (pg - 0.3 * entropy.mean() + 0.7 * v_loss).backward()
    tr.update(batch)
    for p, p0 in zip(tr.agent.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(p.detach(), (p0 - 0.05 * p0.grad).detach(), rtol=1e-4, atol=1e-6)


def test_minibatches_split_a_shuffled_rollout_and_every_epoch_takes_each_one_step():
    """Two minibatches, three epochs: six steps; with lr = 0 the networks stay put, so the losses returned
    (the last minibatch's) are those of the last half of the last epoch's permutation, computed here."""
    n = 8
    tr = _bare_ppo(num_envs=n, num_steps=1, num_minibatches=2, update_epochs=3, anneal_lr=False, lr=0.0)
    batch = _ppo_batch(n, seed=2)
    rng = np.random.default_rng(0)  # the trainer's
    orders = [rng.permutation(n) for _ in range(3)]
    out = tr.update(batch)
    assert tr.gradient_steps == 6
    rows = torch.as_tensor(orders[-1][4:])
    t = {k: torch.as_tensor(v)[rows] for k, v in batch.items()}
    with torch.no_grad():
        _, _, v = tr.agent.evaluate({k: t[k] for k in ("bev", "lidar", "target")}, t["u"])
        v_clip = t["value"] + (v - t["value"]).clamp(-0.2, 0.2)
        expect = 0.5 * torch.maximum((v - t["ret"]) ** 2, (v_clip - t["ret"]) ** 2).mean()
    assert out["v_loss"] == pytest.approx(float(expect), rel=1e-5)


def test_target_kl_stops_the_epochs_of_an_update_early():
    n = 8
    tr = _bare_ppo(
        num_envs=n, num_steps=1, num_minibatches=2, update_epochs=5, anneal_lr=False, target_kl=1e-12
    )
    out = tr.update(_ppo_batch(n, seed=3))  # the stored logp are not the policy's: KL > 0 at once
    assert tr.gradient_steps == 2 and out["approx_kl"] > 1e-12  # one epoch, then stop
    free = _bare_ppo(num_envs=n, num_steps=1, num_minibatches=2, update_epochs=5, anneal_lr=False)
    free.update(_ppo_batch(n, seed=3))
    assert free.gradient_steps == 10


def test_an_update_reads_a_uint8_bev_with_the_bev_encoder_and_a_constant_return_explains_nothing():
    from drip_lite.ppo import PPOAgent

    n = 4
    tr = _bare_ppo(num_envs=n, num_steps=1, num_minibatches=1, update_epochs=1, anneal_lr=False)
    tr.agent = PPOAgent(EncoderConfig(latent_dim=16))  # the BEV branch on
    tr.opt = torch.optim.Adam(tr.agent.parameters(), lr=1e-4)
    batch = _ppo_batch(n, seed=4, bev_dtype=np.uint8)  # as rollout() stores it
    batch["ret"][:] = 1.5
    out = tr.update(batch)
    assert np.isfinite(out["pg_loss"]) and np.isnan(out["explained_var"])


def test_gae_accumulates_in_float64_whatever_the_rollouts_dtype():
    r = np.full((3, 2), 0.1, np.float32)
    v = np.full((3, 2), 1e-3, np.float32)
    adv, ret = gae(r, v, np.zeros((3, 2), np.float32), np.full(2, 1e-3, np.float32), gamma=0.99, lam=0.95)
    assert adv.dtype == ret.dtype == np.float64
    expect = [[0.1 + 0.99 * 1e-3 - 1e-3] * 2] * 3
    delta = np.array(expect)
    a2 = delta[2]
    a1 = delta[1] + 0.99 * 0.95 * a2
    a0 = delta[0] + 0.99 * 0.95 * a1
    np.testing.assert_allclose(adv, np.stack([a0, a1, a2]), rtol=1e-6)
