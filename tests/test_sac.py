"""SAC pretraining: a few updates, bit-exact resumption, checkpoints refused when they do not fit, the
Gaussian reading of the squashed policy, demonstrations replayed."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from drip_lite.checkpoints import load_checkpoint, save_checkpoint
from drip_lite.nets import EncoderConfig, GaussianActorHead, ObservationEncoder, squashed_moments
from drip_lite.policies import load_policy
from drip_lite.sac import SACPolicy, replay_plans, sac_config, train
from drip_lite.scenes import generate_scenes, save_scenes


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 12-scene training set, 6 validation scenes and planner demonstrations of three of them (the plans
    are the fixture's cost; three give every demonstration code path)."""
    from drip_lite.planners import search_plan

    root = tmp_path_factory.mktemp("sac")
    (root / "data" / "scenes").mkdir(parents=True)
    train_scenes = generate_scenes(12, seed=11, split="test")
    save_scenes(train_scenes, root / "data" / "scenes" / "train.json")
    save_scenes(generate_scenes(6, seed=12, split="test"), root / "data" / "scenes" / "val.json")
    plans = {}
    for i, s in enumerate(train_scenes):
        if s.level == "normal" and len(plans) < 3:
            p = search_plan(s, seed=i)
            if p["success"]:
                plans[str(i)] = p["actions"].tolist()
    (root / "demos.json").write_text(json.dumps({"plans": plans}))
    return root, train_scenes, plans


def _cfg(root, **kw):
    return sac_config(
        "ci",
        train_scenes=str(root / "data/scenes/train.json"),
        val_scenes=str(root / "data/scenes/val.json"),
        demo_file=str(root / "demos.json"),
        num_envs=8,
        total_env_steps=640,
        learning_starts=64,
        batch_size=32,
        buffer_size=2000,
        bc_pretrain_steps=5,
        **kw,
    )


def test_sac_trains_a_few_updates_and_writes_a_loadable_checkpoint(tiny, tmp_path):
    root, _, _ = tiny
    out = tmp_path / "sac.pt"
    payload = train(_cfg(root), out, progress=False, resume=tmp_path / "r.resume")
    assert payload["updates"] == 640 // 8 and payload["env_steps"] == 640
    ck = load_checkpoint(out, kinds=("sac",))
    policy = SACPolicy.from_checkpoint(ck, mode="mean")
    assert not (tmp_path / "r.resume").exists()  # a finished run leaves no resume file
    _assert_acts_as_the_payloads_networks(policy, payload)


def _assert_acts_as_the_payloads_networks(policy, payload):
    """The loaded policy's mean action is tanh(m) of networks rebuilt here from the payload's state dicts
    (written and read back: the file holds the trained weights, not fresh ones)."""
    from drip_lite.nets import encoder_config_from_dict

    cfg = encoder_config_from_dict(payload["encoder_config"])
    enc, actor = ObservationEncoder(cfg), GaussianActorHead(cfg.latent_dim)
    enc.load_state_dict(payload["encoder"])
    actor.load_state_dict(payload["actor"])
    rng = np.random.default_rng(0)
    obs = {
        "bev": (rng.random((5, 32, 32)) < 0.2).astype(np.float32),
        "lidar": rng.uniform(0.5, 10.0, (5, 36)).astype(np.float32),
        "target": rng.normal(size=(5, 6)).astype(np.float32),
    }
    with torch.no_grad():
        m, _ = actor(enc({k: torch.as_tensor(v) for k, v in obs.items()}))
    np.testing.assert_allclose(policy.act(obs, rng), np.tanh(m.numpy()), atol=1e-6)
    fresh = GaussianActorHead(cfg.latent_dim)
    assert any(not torch.equal(v, fresh.state_dict()[k]) for k, v in payload["actor"].items())


def test_a_killed_run_resumes_bit_exactly(tiny, tmp_path):
    root, _, _ = tiny
    cfg = _cfg(root)
    full = train(cfg, tmp_path / "a.pt", progress=False, resume=tmp_path / "a.resume")
    part = train(cfg, tmp_path / "b.pt", progress=False, stop_after_updates=30, resume=tmp_path / "b.resume")
    assert part["updates"] < full["updates"] and (tmp_path / "b.resume").exists()
    rest = train(cfg, tmp_path / "b.pt", progress=False, resume=tmp_path / "b.resume")
    assert rest["updates"] == full["updates"]
    for part_name in ("encoder", "actor", "critic"):
        for k, v in full[part_name].items():
            torch.testing.assert_close(rest[part_name][k], v, rtol=0, atol=0)


def test_resume_with_another_config_is_refused(tiny, tmp_path):
    root, _, _ = tiny
    train(_cfg(root), tmp_path / "c.pt", progress=False, stop_after_updates=5, resume=tmp_path / "c.resume")
    with pytest.raises(ValueError, match="another SACConfig"):
        train(_cfg(root, gamma=0.9), tmp_path / "c.pt", progress=False, resume=tmp_path / "c.resume")


def test_checkpoint_of_another_kind_or_shape_is_refused(tmp_path):
    enc = ObservationEncoder(EncoderConfig(latent_dim=64))
    actor = GaussianActorHead(64)
    from drip_lite.nets import encoder_config_dict

    good = {
        "encoder_config": encoder_config_dict(EncoderConfig(latent_dim=64)),
        "encoder": enc.state_dict(),
        "actor": actor.state_dict(),
    }
    save_checkpoint(tmp_path / "dp.pt", "dp_like", good)
    with pytest.raises(ValueError, match="'dp_like'.*expected one of \\['sac'\\]"):
        load_checkpoint(tmp_path / "dp.pt", kinds=("sac",))
    # weights of a 64-D encoder under a config that claims 128-D: both shapes in the message
    bad = dict(good, encoder_config=encoder_config_dict(EncoderConfig(latent_dim=128)))
    save_checkpoint(tmp_path / "bad.pt", "sac", bad)
    with pytest.raises(ValueError, match=r"file \(64.*model \(128"):
        load_policy(str(tmp_path / "bad.pt"))
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a drip_lite checkpoint"):
        load_policy(str(tmp_path / "foreign.pt"))
    # a SAC checkpoint without its actor (a truncated or hand-edited save): the missing entry is named
    save_checkpoint(tmp_path / "no_actor.pt", "sac", {k: v for k, v in good.items() if k != "actor"})
    with pytest.raises(ValueError, match="SAC checkpoint lacks 'actor'"):
        load_policy(str(tmp_path / "no_actor.pt"))
    (tmp_path / "cut.pt").write_bytes((tmp_path / "dp.pt").read_bytes()[:200])  # a save cut short
    with pytest.raises(ValueError, match="could not be read as a torch file"):
        load_policy(str(tmp_path / "cut.pt"))


def test_collect_refuses_a_checkpoint_that_is_not_a_sac_prior_by_name(tmp_path, capsys):
    from drip_lite.__main__ import main

    enc = ObservationEncoder(EncoderConfig(latent_dim=64))
    from drip_lite.nets import encoder_config_dict

    entries = {
        "encoder_config": encoder_config_dict(EncoderConfig(latent_dim=64)),
        "encoder": enc.state_dict(),
    }
    save_checkpoint(tmp_path / "dp.pt", "dp", entries)
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    save_checkpoint(tmp_path / "sac.pt", "sac", entries)  # no actor
    for name, message in (
        ("dp.pt", "holds a 'dp' model; expected one of ['sac']"),
        ("foreign.pt", "not a drip_lite checkpoint"),
        ("sac.pt", "SAC checkpoint lacks 'actor'"),
    ):
        argv = ["collect", "--policy", str(tmp_path / name), "--out", str(tmp_path / "r.npz")]
        assert main(argv) == 2, name
        assert message in capsys.readouterr().err, name
    assert not (tmp_path / "r.npz").exists()


def test_squashed_moments_match_monte_carlo_of_the_tanh_gaussian():
    rng = np.random.default_rng(0)
    m = rng.uniform(-3, 3, size=(50, 2))
    log_s = rng.uniform(-4, 1, size=(50, 2))
    mu, sigma = squashed_moments(m, log_s)
    u = m[..., None] + np.exp(log_s)[..., None] * rng.standard_normal((50, 2, 200_000))
    x = np.tanh(u)
    np.testing.assert_allclose(mu, x.mean(-1), atol=4e-3)
    np.testing.assert_allclose(sigma, x.std(-1), rtol=1e-2, atol=1e-3)
    mt, st = squashed_moments(torch.tensor(m), torch.tensor(log_s))
    np.testing.assert_allclose(mt.numpy(), mu, atol=1e-9)
    np.testing.assert_allclose(st.numpy(), sigma, atol=1e-9)


def test_policy_modes_sample_mean_and_prior_behave_as_documented():
    enc, actor = ObservationEncoder(), GaussianActorHead(128)
    obs = {"bev": np.zeros((4, 32, 32)), "lidar": np.full((4, 36), 5.0), "target": np.ones((4, 6))}
    m, log_s = SACPolicy(enc, actor).distribution(obs)
    rng = np.random.default_rng(0)
    np.testing.assert_allclose(SACPolicy(enc, actor, mode="mean").act(obs, rng), np.tanh(m), atol=1e-12)
    # prior: N(mu_RL, sigma_RL^2) per row, clipped to the box; its moments against numpy draws of the same
    one = {k: np.repeat(v[:1], 4000, axis=0) for k, v in obs.items()}
    mu, sigma = SACPolicy(enc, actor).prior(one)
    a = SACPolicy(enc, actor, mode="prior").act(one, rng)
    ref = np.clip(mu[0] + sigma[0] * np.random.default_rng(1).standard_normal((4000, 2)), -1.0, 1.0)
    assert np.all(np.abs(a.mean(0) - ref.mean(0)) <= 4 * sigma[0] / np.sqrt(4000) + 1e-3)
    np.testing.assert_allclose(a.std(0), ref.std(0), rtol=0.08)
    assert len(np.unique(a[:, 0])) > 3000  # draws, not one repeated action
    with pytest.raises(ValueError, match="mode"):
        SACPolicy(enc, actor, mode="greedy")
    # a result document says which reading it evaluated; the class keeps the checkpoint kind
    names = [SACPolicy(enc, actor, mode=m).name for m in ("sample", "mean", "prior")]
    assert names == ["sac", "sac@mean", "sac@prior"] and SACPolicy.name == "sac"
    assert SACPolicy(enc, actor, mode="prior", sigma_scale=2.0).name == "sac@priorx2sigma"


def test_the_gaussian_reading_widened_by_sigma_scale_draws_mu_plus_tau_sigma_z_clipped():
    torch.manual_seed(0)
    enc = ObservationEncoder(EncoderConfig(use_bev=False))
    actor = GaussianActorHead(enc.latent_dim)
    rng = np.random.default_rng(0)
    obs = {
        "bev": np.zeros((5, *enc.config.bev_shape), np.float32),
        "lidar": rng.uniform(0, 10, (5, enc.config.lidar_rays)).astype(np.float32),
        "target": rng.normal(size=(5, enc.config.target_dim)).astype(np.float32),
    }
    plain = SACPolicy(enc, actor, mode="prior")
    mu, sigma = plain.prior(obs)
    z = np.random.default_rng(3).standard_normal(mu.shape)
    wide = SACPolicy(enc, actor, mode="prior", sigma_scale=2.5).act(obs, np.random.default_rng(3))
    np.testing.assert_allclose(wide, np.clip(mu + 2.5 * sigma * z, -1, 1), atol=1e-9)
    with pytest.raises(ValueError, match="'prior'"):
        SACPolicy(enc, actor, mode="sample", sigma_scale=2.0)
    with pytest.raises(ValueError, match="positive"):
        SACPolicy(enc, actor, mode="prior", sigma_scale=0.0)


def test_replayed_demonstrations_park_and_end_with_done(tiny):
    _, scenes, plans = tiny
    assert plans, "the fixture found no plan to replay"
    demos = replay_plans(plans, scenes)
    assert demos["parked"][0] == demos["parked"][1] == len(plans)
    assert demos["done"].sum() == len(plans)  # exactly one terminal transition per plan
    assert len(demos["action"]) == sum(len(v) for v in plans.values())
    assert demos["bev"].dtype == np.uint8 and set(np.unique(demos["bev"])) <= {0, 1}


def test_a_checkpoint_written_before_a_config_field_existed_counts_it_as_default():
    from drip_lite.sac import SACConfig, _config_dict, same_config

    stored = _config_dict(SACConfig())
    del stored["mc_lower_bound"]  # as in a checkpoint written before the field was added
    assert same_config(stored, SACConfig())
    assert not same_config(stored, SACConfig(mc_lower_bound=True))
    assert not same_config(_config_dict(SACConfig(gamma=0.9)), SACConfig())


def test_training_through_the_action_mask_stores_the_played_lidar_safe_actions(tiny, tmp_path):
    from drip_lite.action_mask import safe_fraction
    from drip_lite.sac import SACTrainer

    root, _, _ = tiny
    tr = SACTrainer(_cfg(root, action_mask=True, mask_proposals=4))
    tr.bc_steps = 1  # act with the actor, not the uniform warm-up
    obs = {k: v.copy() for k, v in tr.obs.items()}
    tr.env_step()
    played = tr.buffer.data["action"][: tr.cfg.num_envs].astype(np.float64)
    f = safe_fraction(played, obs["lidar"])
    # every played step is lidar-safe over its whole (possibly shortened) length; a shortened step is
    # re-checked at its own sub-step spacing, so allow one sub-step of slack
    assert (f >= 1.0 - 0.1).all()
    unmasked = SACTrainer(_cfg(root))
    unmasked.bc_steps = 1
    unmasked.env_step()
    assert not np.array_equal(played, unmasked.buffer.data["action"][: tr.cfg.num_envs])


def test_outputs_of_the_same_name_in_different_folders_keep_separate_resume_files(tmp_path):
    from drip_lite.sac import resume_path

    a, b = tmp_path / "x" / "sac.pt", tmp_path / "y" / "sac.pt"
    assert resume_path(a) != resume_path(b)
    assert resume_path(a) == resume_path(tmp_path / "x" / ".." / "x" / "sac.pt")  # same file, same place
    assert resume_path(a).name.startswith("sac.pt.")


def test_train_sac_cli_overrides_budget_episode_length_update_ratio_and_crash_reward(monkeypatch, tmp_path):
    from drip_lite import sac as sac_module
    from drip_lite.__main__ import main

    seen = {}

    def fake_train(cfg, out):
        seen["cfg"], seen["out"] = cfg, out
        return {"env_steps": cfg.total_env_steps, "updates": 0, "wall_s": 0.0, "log": []}

    monkeypatch.setattr(sac_module, "train", fake_train)
    out = str(tmp_path / "s.pt")
    assert main(["train-sac", "--profile", "ci", "--out", out]) == 0
    default = seen["cfg"]
    assert default == sac_config("ci")
    argv = ["train-sac", "--profile", "ci", "--env-steps", "1234", "--train-max-steps", "80", "--out", out]
    assert main(argv) == 0
    assert seen["cfg"] == replace(default, total_env_steps=1234, train_max_steps=80)
    assert main(["train-sac", "--profile", "ci", "--collision-reward", "-10", "--out", out]) == 0
    assert seen["cfg"] == replace(default, collision_reward=-10.0)
    assert main(["train-sac", "--profile", "ci", "--env-steps-per-update", "16", "--out", out]) == 0
    assert seen["cfg"] == replace(default, env_steps_per_update=16)
    assert main(["train-sac", "--profile", "ci", "--lidar-near", "0.5", "--out", out]) == 0
    assert seen["cfg"] == replace(default, encoder=replace(default.encoder, lidar_near_m=0.5))
    # 0 switches the channel off: the base configuration, now that the full profile reads it
    assert main(["train-sac", "--profile", "ci", "--lidar-near", "0", "--out", out]) == 0
    assert seen["cfg"] == replace(default, encoder=replace(default.encoder, lidar_near_m=0.0))
    assert main(["train-sac", "--profile", "ci", "--keep-best-val", "--eval-trials", "3", "--out", out]) == 0
    assert seen["cfg"] == replace(default, keep_best_val=True, eval_trials=3)
    assert main(["train-sac", "--profile", "ci", "--eval-every-steps", "64000", "--out", out]) == 0
    assert seen["cfg"] == replace(default, eval_every_steps=64000)
    # a flag left out keeps the profile's value: the command trains the shipped prior's configuration
    assert main(["train-sac", "--profile", "full", "--out", out]) == 0
    assert seen["cfg"] == sac_config("full")
    assert (seen["cfg"].seed, seen["cfg"].keep_best_val) == (1, True)
    assert main(["train-sac", "--profile", "full", "--seed", "0", "--no-keep-best-val", "--out", out]) == 0
    assert seen["cfg"] == replace(sac_config("full"), seed=0, keep_best_val=False)
    assert main(["train-sac", "--profile", "ci", "--action-mask", "--out", out]) == 0
    assert seen["cfg"] == replace(default, action_mask=True)
    assert main(["train-sac", "--profile", "ci", "--timeout-reward", "-5", "--out", out]) == 0
    assert seen["cfg"] == replace(default, timeout_reward=-5.0)
    assert main(["train-sac", "--profile", "ci", "--target-entropy", "-1", "--out", out]) == 0
    assert seen["cfg"] == replace(default, target_entropy=-1.0)
    assert main(["train-sac", "--profile", "ci", "--n-step", "3", "--out", out]) == 0
    assert seen["cfg"] == replace(default, n_step=3)
    assert main(["train-sac", "--profile", "ci", "--threads", "2", "--out", out]) == 0
    assert seen["cfg"] == replace(default, threads=2)
    assert main(["train-sac", "--profile", "ci", "--lr-final", "0", "--out", out]) == 0
    assert seen["cfg"] == replace(default, lr_final=0.0)
    assert main(["train-sac", "--profile", "ci", "--hidden-dtype", "bfloat16", "--out", out]) == 0
    assert seen["cfg"] == replace(default, hidden_dtype="bfloat16")
    assert main(["train-sac", "--profile", "ci", "--batch-size", "128", "--out", out]) == 0
    assert seen["cfg"] == replace(default, batch_size=128)
    for bad in (
        ["--eval-trials", "0"],
        ["--eval-every-steps", "0"],
        ["--env-steps", "0"],
        ["--train-max-steps", "-3"],
        ["--env-steps", "many"],
        ["--collision-reward", "2"],
        ["--collision-reward", "nan"],
        ["--env-steps-per-update", "0"],
        ["--lidar-near", "-0.5"],
        ["--lidar-near", "inf"],
        ["--timeout-reward", "1"],
        ["--target-entropy", "nan"],
        ["--n-step", "0"],
        ["--threads", "0"],
        ["--lr-final", "-1e-4"],
        ["--lr-final", "nan"],
        ["--hidden-dtype", "float16"],
        ["--batch-size", "0"],
    ):
        with pytest.raises(SystemExit):
            main(["train-sac", "--profile", "ci", "--out", out, *bad])


def test_timeout_reward_sets_the_training_envs_timeout_reward_and_nothing_else():
    from drip_lite.env import EnvConfig
    from drip_lite.sac import _config_dict, same_config, training_env_config

    env = training_env_config(sac_config("ci", timeout_reward=-5.0))
    assert env.reward.timeout == -5.0
    assert replace(env.reward, timeout=0.0) == EnvConfig().reward
    # a checkpoint written before the field existed reads as trained with a timeout at 0
    stored = _config_dict(sac_config("ci"))
    del stored["timeout_reward"]
    assert same_config(stored, sac_config("ci"))
    assert not same_config(stored, sac_config("ci", timeout_reward=-5.0))


def test_collision_reward_sets_the_training_envs_crash_and_exit_rewards_and_nothing_else(plain_root):
    from drip_lite.env import EnvConfig
    from drip_lite.sac import SACTrainer, _config_dict, same_config, training_env_config

    assert training_env_config(sac_config("ci")) == EnvConfig()  # the default trains in the env as it is
    crash = training_env_config(sac_config("ci", collision_reward=-10.0))
    assert crash.reward.collision == crash.reward.out_of_bounds == -10.0
    assert replace(crash, reward=EnvConfig().reward) == EnvConfig()
    assert replace(crash.reward, collision=-5.0, out_of_bounds=-5.0) == EnvConfig().reward
    # the trainer's env pays it (8 small scenes, no demonstrations: the shipped 1,400 and their replayed
    # plans cost a minute here and change nothing about where the reward goes)
    files = {k: str(plain_root / f"data/scenes/{k}.json") for k in ("train", "val")}
    tr = SACTrainer(
        sac_config(
            "ci",
            collision_reward=-10.0,
            train_scenes=files["train"],
            val_scenes=files["val"],
            demo_file=None,
            num_envs=2,
        )
    )
    assert tr.envs.config.reward.collision == tr.envs.config.reward.out_of_bounds == -10.0
    # a checkpoint written before the field existed reads as trained with the old -5
    stored = _config_dict(sac_config("ci"))
    del stored["collision_reward"]
    assert same_config(stored, sac_config("ci"))
    assert not same_config(stored, sac_config("ci", collision_reward=-10.0))


def test_lidar_near_field_channel_is_exp_of_the_body_clearance_and_off_by_default():
    from drip_lite.vehicle import PAPER_SUV, body_ray_lengths

    plain = ObservationEncoder(EncoderConfig(use_bev=False))
    assert plain.lidar[0].in_features == 36 and "body" not in dict(plain.named_buffers())
    rng = np.random.default_rng(3)
    lidar = torch.as_tensor(rng.uniform(0.0, 10.0, size=(5, 36)), dtype=torch.float32)
    torch.testing.assert_close(plain.lidar_features(lidar), lidar / 10.0)
    enc = ObservationEncoder(EncoderConfig(use_bev=False, lidar_near_m=0.5))
    assert enc.lidar[0].in_features == 72
    body = body_ray_lengths(PAPER_SUV, 36)  # [m] sensor to body edge: 2.26 ahead, 0.93 to the side
    feats = enc.lidar_features(lidar).numpy()
    np.testing.assert_allclose(feats[:, :36], lidar.numpy() / 10.0, rtol=1e-6)
    clearance = np.maximum(lidar.numpy() - body, 0.0)
    np.testing.assert_allclose(feats[:, 36:], np.exp(-clearance / 0.5), rtol=1e-5)
    # a hit on the body edge reads 1, one 1 m out along the ray exp(-2)
    touching = torch.as_tensor(body[None], dtype=torch.float32)
    np.testing.assert_allclose(enc.lidar_features(touching)[0, 36:].numpy(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(enc.lidar_features(touching + 1.0)[0, 36:].numpy(), np.exp(-2.0), rtol=1e-5)
    # the body is rebuilt from the config, so a checkpoint's state dict has the same keys either way
    assert set(enc.state_dict()) == set(plain.state_dict())
    for bad in (-0.5, float("nan")):
        with pytest.raises(ValueError, match="lidar_near_m"):
            ObservationEncoder(EncoderConfig(use_bev=False, lidar_near_m=bad))


def test_a_prior_trained_with_the_near_field_channel_saves_and_loads_with_it(tiny, tmp_path):
    root, _, _ = tiny
    cfg = _cfg(root)
    cfg = replace(cfg, total_env_steps=160, encoder=replace(cfg.encoder, lidar_near_m=0.5))
    train(cfg, tmp_path / "near.pt", progress=False, resume=tmp_path / "near.resume")
    policy = load_policy(str(tmp_path / "near.pt"), mode="mean")
    assert policy.encoder.config.lidar_near_m == 0.5 and policy.encoder.lidar[0].in_features == 72
    _assert_acts_as_the_payloads_networks(policy, load_checkpoint(tmp_path / "near.pt"))


def test_shipped_prior_is_the_full_profile_so_the_pipeline_reuses_it():
    """`make reproduce` retrains the prior (and so every diffusion run) when the shipped checkpoint's config
    is not the full profile's; the shipped one reads the near-field lidar channel."""
    from pathlib import Path

    from drip_lite.sac import same_config

    ck = load_checkpoint(Path(__file__).resolve().parent.parent / "data/checkpoints/sac.pt", kinds=("sac",))
    assert same_config(ck["config"], sac_config("full"))
    assert ck["encoder_config"]["lidar_near_m"] == 0.5
    assert ck["env_steps"] == sac_config("full").total_env_steps


def _scripted_validation(monkeypatch, seen: list):
    """Replace SACTrainer.validate by a score that depends only on the update count (so a resumed run
    is scored as the uninterrupted one), recording the actor's weights at every check."""
    from drip_lite.sac import SACTrainer

    def validate(self, seed=0):
        seen.append((self.updates, {k: v.clone() for k, v in self.agent.actor.state_dict().items()}))
        score = 0.9 if self.updates == 20 else 0.1 + 0.01 * (self.updates % 7)
        return {"normal": score, "medium": score, "hard": score, "overall": score}

    monkeypatch.setattr(SACTrainer, "validate", validate)


def test_keep_best_val_writes_the_networks_of_the_best_validation_check(tiny, tmp_path, monkeypatch):
    root, _, _ = tiny
    seen: list = []
    _scripted_validation(monkeypatch, seen)
    cfg = _cfg(root, keep_best_val=True, eval_every_s=0.0)  # a check after every vector step
    payload = train(cfg, tmp_path / "best.pt", progress=False, resume=tmp_path / "best.resume")
    assert payload["selected"]["updates"] == 20 and payload["selected"]["val"]["overall"] == 0.9
    at_20 = next(w for u, w in seen if u == 20)
    for k, v in at_20.items():
        torch.testing.assert_close(payload["actor"][k], v, rtol=0, atol=0)
    stored = load_checkpoint(tmp_path / "best.pt", kinds=("sac",))
    for k, v in at_20.items():
        torch.testing.assert_close(stored["actor"][k], v, rtol=0, atol=0)
    assert payload["updates"] == 640 // 8  # the counters stay the whole run's
    last = seen[-1][1]
    assert any(not torch.equal(payload["actor"][k], last[k]) for k in last)  # not the last networks
    # without the option the last networks are written and nothing is "selected"
    plain_cfg = replace(cfg, keep_best_val=False)
    plain = train(plain_cfg, tmp_path / "last.pt", progress=False, resume=tmp_path / "last.resume")
    assert "selected" not in plain
    for k, v in seen[-1][1].items():
        torch.testing.assert_close(plain["actor"][k], v, rtol=0, atol=0)


def test_a_killed_keep_best_val_run_resumes_with_its_best_check(tiny, tmp_path, monkeypatch):
    root, _, _ = tiny
    _scripted_validation(monkeypatch, [])
    cfg = _cfg(root, keep_best_val=True, eval_every_s=0.0)
    full = train(cfg, tmp_path / "a.pt", progress=False, resume=tmp_path / "a.resume")
    # killed after the best check (20 updates): the resumed run must still ship that check's networks
    train(cfg, tmp_path / "b.pt", progress=False, stop_after_updates=40, resume=tmp_path / "b.resume")
    rest = train(cfg, tmp_path / "b.pt", progress=False, resume=tmp_path / "b.resume")
    assert rest["selected"]["updates"] == 20 and rest["selected"]["val"] == full["selected"]["val"]
    for part_name in ("encoder", "actor", "critic"):
        for k, v in full[part_name].items():
            torch.testing.assert_close(rest[part_name][k], v, rtol=0, atol=0)


def test_eval_every_steps_checks_at_the_same_env_steps_whatever_the_wall_clock(tiny, tmp_path, monkeypatch):
    root, _, _ = tiny
    _scripted_validation(monkeypatch, [])
    # eval_every_s=0 would check after every vector step; eval_every_steps must override it
    cfg = _cfg(root, keep_best_val=True, eval_every_s=0.0, eval_every_steps=200)
    payload = train(cfg, tmp_path / "s.pt", progress=False, resume=tmp_path / "s.resume")
    checks = [row["env_steps"] for row in payload["log"] if "val" in row]
    # 8 envs: the step count crosses 200, 400, 600 at 200, 400, 600; then the final check at 640
    assert checks == [200, 400, 600, 640]
    # a run killed between two checks and resumed checks at the same steps
    train(cfg, tmp_path / "k.pt", progress=False, stop_after_updates=30, resume=tmp_path / "k.resume")
    rest = train(cfg, tmp_path / "k.pt", progress=False, resume=tmp_path / "k.resume")
    assert [row["env_steps"] for row in rest["log"] if "val" in row] == checks
    same = ("env_steps", "updates", "val")  # wall_s is the clock's
    assert {k: rest["selected"][k] for k in same} == {k: payload["selected"][k] for k in same}


class _Killed(Exception):
    """Stands for SIGKILL in the middle of a training run."""


def _kill_after_updates(monkeypatch, n: int):
    """Make SACTrainer.update raise _Killed at its n-th call (mid-step, between two resume saves)."""
    from drip_lite.sac import SACTrainer

    real, calls = SACTrainer.update, [0]

    def update(self):
        calls[0] += 1
        if calls[0] == n:
            raise _Killed
        return real(self)

    monkeypatch.setattr(SACTrainer, "update", update)


def test_a_killed_train_leaves_the_file_at_out_unchanged(tiny, tmp_path, monkeypatch):
    root, _, _ = tiny
    out = tmp_path / "sac.pt"
    out.write_bytes(b"the shipped prior")
    _kill_after_updates(monkeypatch, 30)
    cfg = _cfg(root, checkpoint_every_s=0.0)  # a resume file after every vector step
    with pytest.raises(_Killed):
        train(cfg, out, progress=False, resume=tmp_path / "r.resume")
    assert out.read_bytes() == b"the shipped prior"
    assert (tmp_path / "r.resume").exists()  # the state lives elsewhere until the run ends


def test_a_kill_during_load_or_train_then_a_restart_resumes_and_finishes(tiny, tmp_path, monkeypatch):
    import drip_lite.sac as sac
    from drip_lite.sac import load_or_train

    root, _, _ = tiny
    monkeypatch.setattr(sac, "resume_path", lambda out: tmp_path / (Path(out).name + ".resume"))
    cfg = _cfg(root, checkpoint_every_s=0.0)
    full = train(cfg, tmp_path / "a.pt", progress=False, resume=tmp_path / "a.resume")
    with monkeypatch.context() as m:
        _kill_after_updates(m, 30)
        with pytest.raises(_Killed):
            load_or_train(tmp_path / "b.pt", cfg, progress=False)
    assert not (tmp_path / "b.pt").exists() and (tmp_path / "b.pt.resume").exists()
    ck = load_or_train(tmp_path / "b.pt", cfg, progress=False)  # the restart
    assert ck["complete"] is True and ck["env_steps"] == cfg.total_env_steps
    assert ck["updates"] == full["updates"] and not (tmp_path / "b.pt.resume").exists()
    for part_name in ("encoder", "actor", "critic"):
        for k, v in full[part_name].items():
            torch.testing.assert_close(ck[part_name][k], v, rtol=0, atol=0)


def test_load_or_train_does_not_take_a_snapshot_of_a_killed_run_for_a_finished_prior(
    tiny, tmp_path, monkeypatch
):
    """Before issue 26 a run wrote its unfinished networks to ``out`` every checkpoint_every_s (no
    ``complete`` entry); such a file is trained on (from its resume file), not returned as done."""
    import drip_lite.sac as sac
    from drip_lite.sac import finished_training, load_or_train

    root, _, _ = tiny
    monkeypatch.setattr(sac, "resume_path", lambda out: tmp_path / (Path(out).name + ".resume"))
    cfg = _cfg(root)
    part = train(cfg, tmp_path / "p.pt", progress=False, stop_after_updates=30)
    save_checkpoint(tmp_path / "p.pt", "sac", part)  # what the old periodic write left
    assert not finished_training(load_checkpoint(tmp_path / "p.pt"), cfg)
    ck = load_or_train(tmp_path / "p.pt", cfg, progress=False)
    assert ck["complete"] is True and ck["env_steps"] == cfg.total_env_steps and ck["updates"] == 80
    assert finished_training(ck, cfg)
    assert not finished_training({**ck, "complete": False}, cfg)


def test_shipped_priors_without_a_complete_entry_count_as_finished_by_their_budget():
    from drip_lite.ppo import ppo_config
    from drip_lite.sac import finished_training

    root = Path(__file__).resolve().parent.parent / "data/checkpoints"
    sac_ck = load_checkpoint(root / "sac.pt", kinds=("sac",))
    ppo_ck = load_checkpoint(root / "ppo.pt", kinds=("ppo",))
    assert "complete" not in sac_ck and "complete" not in ppo_ck  # written before the entry existed
    assert finished_training(sac_ck, sac_config("full"))
    assert finished_training(ppo_ck, ppo_config("full"))
    assert not finished_training({**sac_ck, "env_steps": 544}, sac_config("full"))


def test_a_resume_file_holds_plain_data_and_only_the_filled_rows_of_the_replay_buffer(tiny, tmp_path):
    from drip_lite.checkpoints import NUMPY_ARRAY_GLOBALS

    root, _, _ = tiny
    cfg = replace(_cfg(root), buffer_size=100_000)  # preallocated: 100k rows of ~2.4 kB, ~240 MB
    train(cfg, tmp_path / "b.pt", progress=False, stop_after_updates=10, resume=tmp_path / "b.resume")
    assert (tmp_path / "b.resume").stat().st_size < 20e6  # networks + optimisers: ~5 MB
    with torch.serialization.safe_globals(NUMPY_ARRAY_GLOBALS):  # tensors, numpy arrays, plain data only
        state = torch.load(tmp_path / "b.resume", weights_only=True)["state"]
    buf = state["buffer"]
    assert buf["size"] == buf["ptr"] and 0 < buf["size"] < 1000
    assert all(len(v) == buf["size"] for v in buf["data"].values())


def test_a_corrupt_resume_file_is_set_aside_with_a_message_naming_it_and_the_run_starts_over(tiny, tmp_path):
    root, _, _ = tiny
    cfg = _cfg(root)
    resume = tmp_path / "r.resume"
    resume.write_bytes(b"PK\x03\x04 cut short")
    with pytest.warns(
        UserWarning, match=r"resume file .*r\.resume.* cannot be used.*moved it to .*r\.resume\.unreadable"
    ):
        payload = train(cfg, tmp_path / "sac.pt", progress=False, resume=resume)
    assert payload["complete"] is True and payload["env_steps"] == cfg.total_env_steps
    assert (tmp_path / "r.resume.unreadable").read_bytes() == b"PK\x03\x04 cut short"  # kept, not deleted
    assert not resume.exists()


# ---------------------------------------------------------------- one update against a hand computation
def _bare_trainer(**overrides):
    """A SACTrainer with SACTrainer.__init__'s networks and optimisers but no env or scenes (update() reads
    neither): a small lidar + target encoder, batches handed in by ``_sample``."""
    from drip_lite.sac import SACAgent, SACConfig, SACTrainer

    cfg = SACConfig(encoder=EncoderConfig(use_bev=False, latent_dim=16), **overrides)
    tr = SACTrainer.__new__(SACTrainer)
    tr.cfg, tr.device, tr.rng = cfg, torch.device("cpu"), np.random.default_rng(0)
    torch.manual_seed(0)
    tr.agent = SACAgent(cfg.encoder)
    tr.opt_actor = torch.optim.Adam(tr.agent.actor.parameters(), lr=cfg.lr)
    tr.opt_critic = torch.optim.Adam(
        [*tr.agent.critic.parameters(), *tr.agent.encoder.parameters()], lr=cfg.lr
    )
    tr.log_alpha = torch.tensor(np.log(cfg.init_alpha), dtype=torch.float32, requires_grad=True)
    tr.opt_alpha = torch.optim.Adam([tr.log_alpha], lr=cfg.lr)
    tr.demos, tr.updates = None, 0
    return tr


def _hand_batch(n: int = 6, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)

    def obs():
        return {
            "bev": np.zeros((n, 32, 32), np.uint8),
            "lidar": rng.uniform(0.5, 10.0, (n, 36)).astype(np.float32),
            "target": rng.normal(size=(n, 6)).astype(np.float32),
        }

    o, o2 = obs(), obs()
    return {
        **o,
        **{"next_" + k: v for k, v in o2.items()},
        "action": rng.uniform(-0.9, 0.9, (n, 2)).astype(np.float32),
        "reward": np.array([1.0, -0.5, 10.0, 0.2, -5.0, 0.0][:n], np.float32),
        "done": np.array([0, 0, 1, 0, 1, 0][:n], np.float32),
        "mc": np.array([-np.inf, 50.0, -np.inf, -np.inf, -np.inf, -100.0][:n], np.float32),
    }


def _squashed_logp(u, m, log_s):
    from torch.distributions import Normal, TanhTransform, TransformedDistribution

    dist = TransformedDistribution(Normal(m.double(), log_s.double().exp()), [TanhTransform()])
    return dist.log_prob(torch.tanh(u.double())).sum(-1).float()


@pytest.mark.parametrize("mc_lower_bound, n_step", [(False, 1), (True, 1), (False, 3)])
def test_one_sac_update_matches_the_td_target_actor_alpha_and_polyak_steps_by_hand(mc_lower_bound, n_step):
    """y = r + gamma (1 - d) (min Q'(h'_targ, a') - alpha log pi(a' | o')), bounded below by the observed
    return with mc_lower_bound; L_Q = mean (Q_1 - y)^2 + mean (Q_2 - y)^2; L_pi = mean(alpha log pi - min Q)
    with the critic after its step; log alpha moves by lr against the sign of its gradient (Adam's first
    step); targets <- (1 - tau) targets + tau online; the critic's weight gradients are L_Q's alone. All
    from copies of the networks taken before. An n-step batch's rows carry their own gamma^m (``discount``),
    which then takes gamma's place."""
    import copy

    tr = _bare_trainer(mc_lower_bound=mc_lower_bound, gamma=0.9, tau=0.1, target_entropy=-2.0, n_step=n_step)
    batch = _hand_batch()
    gamma = torch.full((6,), 0.9)
    if n_step > 1:
        batch["discount"] = np.array([0.9, 0.81, 0.729, 0.9, 0.81, 0.729], np.float32)
        gamma = torch.as_tensor(batch["discount"])
    tr._sample = _serve(batch)
    tr.cfg.batch_size = len(batch["action"])
    before = copy.deepcopy(tr.agent)
    alpha = float(tr.log_alpha.detach().exp())
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    obs = {k: t[k].float() for k in ("bev", "lidar", "target")}
    nxt = {k: t["next_" + k].float() for k in ("bev", "lidar", "target")}
    torch.manual_seed(7)
    noise_next, noise_pi = torch.randn(6, 2), torch.randn(6, 2)  # the two draws update() makes, in order
    torch.manual_seed(7)
    out = tr.update()

    with torch.no_grad():
        m2, log_s2 = before.actor(before.encoder(nxt))
        u2 = m2 + log_s2.exp() * noise_next
        logp2 = _squashed_logp(u2, m2, log_s2)
        q1t, q2t = before.target_critic(before.target_encoder(nxt), torch.tanh(u2))
        y = t["reward"] + gamma * (1 - t["done"]) * (torch.minimum(q1t, q2t) - alpha * logp2)
        if mc_lower_bound:
            y = torch.where(t["mc"] > y, t["mc"], y)
        h = before.encoder(obs)
        q1, q2 = before.critic(h, t["action"])
        critic_loss = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
    assert out["critic"] == pytest.approx(float(critic_loss), rel=1e-5)
    # the critic's gradients are those of L_Q alone: the actor's step reaches dQ/da, not the critic's weights
    q1b, q2b = before.critic(before.encoder(obs), t["action"])
    grads = torch.autograd.grad(
        ((q1b - y) ** 2).mean() + ((q2b - y) ** 2).mean(), [*before.critic.parameters()]
    )
    for p, g in zip(tr.agent.critic.parameters(), grads, strict=True):
        torch.testing.assert_close(p.grad, g, rtol=1e-5, atol=1e-7)
    assert all(p.requires_grad for p in tr.agent.critic.parameters())  # trainable again for the next step
    if mc_lower_bound:  # the bound binds on row 1 (return 50 observed), never below the TD target
        assert float(y[1]) == 50.0 and float(y[5]) > -100.0
    assert out["alpha"] == pytest.approx(alpha, rel=1e-6)

    with torch.no_grad():
        m, log_s = before.actor(h)
        u = m + log_s.exp() * noise_pi
        logp = _squashed_logp(u, m, log_s)
        q_pi = torch.minimum(*tr.agent.critic(h, torch.tanh(u)))  # the critic after its step
        actor_loss = (alpha * logp - q_pi).mean()
    assert out["actor"] == pytest.approx(float(actor_loss), rel=1e-4, abs=1e-5)
    step = tr.cfg.lr * np.sign(float(logp.mean()) + tr.cfg.target_entropy)
    assert float(tr.log_alpha.detach()) == pytest.approx(np.log(tr.cfg.init_alpha) + step, abs=1e-7)
    with torch.no_grad():
        for online, old_target, new_target in (
            (tr.agent.critic, before.target_critic, tr.agent.target_critic),
            (tr.agent.encoder, before.target_encoder, tr.agent.target_encoder),
        ):
            params = zip(online.parameters(), old_target.parameters(), new_target.parameters(), strict=True)
            for p, pt0, pt in params:
                torch.testing.assert_close(pt, 0.9 * pt0 + 0.1 * p, rtol=1e-6, atol=1e-7)
    assert tr.updates == 1


def test_a_terminal_transition_targets_its_reward_alone():
    """(1 - done): with done = 1 everywhere y = r, whatever the critics say; the critic loss is then
    mean (Q_1 - r)^2 + mean (Q_2 - r)^2."""
    import copy

    tr = _bare_trainer()
    batch = _hand_batch()
    batch["done"][:] = 1.0
    tr._sample = _serve(batch)
    tr.cfg.batch_size = 6
    before = copy.deepcopy(tr.agent)
    out = tr.update()
    with torch.no_grad():
        obs = {k: torch.as_tensor(batch[k]).float() for k in ("bev", "lidar", "target")}
        q1, q2 = before.critic(before.encoder(obs), torch.as_tensor(batch["action"]))
        r = torch.as_tensor(batch["reward"])
        expect = ((q1 - r) ** 2).mean() + ((q2 - r) ** 2).mean()
    assert out["critic"] == pytest.approx(float(expect), rel=1e-5)


def test_log_alpha_is_floored_at_min_log_alpha():
    # H_target = -50: log pi + H_target < 0, so the alpha step lowers log alpha by lr = 0.1, past the floor
    tr = _bare_trainer(init_alpha=float(np.exp(-6.95)), min_log_alpha=-7.0, lr=0.1, target_entropy=-50.0)
    batch = _hand_batch()
    tr._sample = _serve(batch)
    tr.cfg.batch_size = 6
    tr.update()
    assert float(tr.log_alpha.detach()) == pytest.approx(-7.0, abs=1e-6)


def test_discounted_returns_restart_at_every_episode_end():
    r = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    done = np.array([0.0, 1.0, 0.0, 0.0, 1.0])
    from drip_lite.sac import discounted_returns

    g = discounted_returns(r, done, 0.5)
    # episode 1: G_1 = 2, G_0 = 1 + 0.5 * 2; episode 2: G_4 = 5, G_3 = 4 + 2.5, G_2 = 3 + 0.5 * 6.5
    np.testing.assert_allclose(g, [2.0, 2.0, 6.25, 6.5, 5.0], rtol=0, atol=1e-12)
    # a trailing episode that has not ended is summed to the end of the array
    np.testing.assert_allclose(discounted_returns(np.ones(3), np.zeros(3), 0.9), [2.71, 1.9, 1.0])


def test_n_step_returns_sum_discounted_rewards_until_an_end_or_the_last_stored_successor():
    from drip_lite.sac import n_step_returns

    # two episodes in one table: rows 0 -> 1 -> 2 (2 ends: done) and 3 -> 4 (4 has no successor yet)
    reward = np.array([1.0, 2.0, 4.0, 8.0, 16.0], np.float32)
    done = np.array([0, 0, 1, 0, 0], np.float32)
    succ = np.array([1, 2, -1, 4, -1])
    ret, d, last, disc = n_step_returns(reward, done, succ.__getitem__, np.array([0, 1, 2, 3, 4]), 3, 0.5)
    # row 0: 1 + 0.5 * 2 + 0.25 * 4, ended at row 2; row 1: 2 + 0.5 * 4, ended; row 3: 8 + 0.5 * 16, open
    np.testing.assert_allclose(ret, [3.0, 4.0, 4.0, 16.0, 16.0])
    np.testing.assert_array_equal(d, [1, 1, 1, 0, 0])
    np.testing.assert_array_equal(last, [2, 2, 2, 4, 4])
    np.testing.assert_allclose(disc, [0.125, 0.25, 0.5, 0.25, 0.5])
    # n = 2 stops after one successor; n = 1 is the one-step target
    ret2, d2, last2, disc2 = n_step_returns(reward, done, succ.__getitem__, np.array([0, 3]), 2, 0.5)
    np.testing.assert_allclose(ret2, [2.0, 16.0])
    np.testing.assert_array_equal(last2, [1, 4])
    np.testing.assert_array_equal(d2, [0, 0])
    np.testing.assert_allclose(disc2, [0.25, 0.25])
    ret1, d1, last1, disc1 = n_step_returns(reward, done, succ.__getitem__, np.arange(5), 1, 0.5)
    np.testing.assert_array_equal(ret1, reward)
    np.testing.assert_array_equal(last1, np.arange(5))
    np.testing.assert_allclose(disc1, 0.5)
    with pytest.raises(ValueError, match="n_step is 0"):
        n_step_returns(reward, done, succ.__getitem__, np.arange(5), 0, 0.5)


def test_demonstration_successors_follow_each_plan_in_time_and_stop_at_its_end():
    from drip_lite.sac import demo_successors

    # two plans stored in lockstep (time-major, as replay_plans stores them): scene 7 three steps, 3 two
    scene = np.array([7, 3, 7, 3, 7])
    done = np.array([0, 0, 0, 1, 1], np.float32)
    np.testing.assert_array_equal(demo_successors(scene, done), [2, 3, 4, -1, -1])


def test_replay_buffer_successor_is_the_same_envs_next_row_of_the_same_episode_only(tiny):
    """On a trainer's own buffer (4 envs, 60 vector steps, episodes of at most 6 steps, so it wraps and
    resets often): the successor of each stored row is the row its env wrote next, unless its episode
    ended there (crash, parking, timeout) or nothing newer of that env is stored."""
    from drip_lite.sac import SACTrainer

    root, _, _ = tiny
    cfg = replace(
        _cfg(root, train_max_steps=6), num_envs=4, buffer_size=100, demo_file=None, bc_pretrain_steps=0
    )
    tr = SACTrainer(cfg, root=root)
    written, ended = [], []
    step = tr.envs.step

    def recording_step(a):
        out = step(a)
        ended.append(out[2] | out[3])
        return out

    add = tr.buffer.add

    def recording_add(*args):
        idx = add(*args)
        written.append(idx.copy())
        return idx

    tr.envs.step, tr.buffer.add = recording_step, recording_add
    for _ in range(60):
        tr.env_step()
    truth = np.full(100, -1)
    for t in range(60 - 25, 59):  # the last 25 vector steps are the 100 stored rows
        for i in range(4):
            if not ended[t][i]:
                truth[written[t][i]] = written[t + 1][i]
    assert (truth >= 0).sum() > 50 and np.concatenate(ended[35:]).sum() > 10  # both kinds occur
    np.testing.assert_array_equal(tr.buffer.successor(np.arange(100), 4), truth)


def test_an_n_step_batch_sums_the_stored_episode_and_bootstraps_from_its_last_row(tiny):
    from drip_lite.sac import SACTrainer

    root, _, _ = tiny
    cfg = replace(_cfg(root, n_step=3, demo_ratio=0.25), num_envs=4, buffer_size=400, batch_size=64)
    tr = SACTrainer(cfg, root=root)
    for _ in range(40):
        tr.env_step()
    batch = tr._sample(64)
    assert all(len(v) == 64 for v in batch.values())
    assert set(batch) == {*tr.buffer.data, "discount"}
    gamma = cfg.gamma
    # every row's reward is r_t + gamma r_{t+1} + ... over m = log_gamma(discount) rows of one episode, and
    # its next observation is the m-th row's; recomputed here from the tables by following the successors
    m = np.round(np.log(batch["discount"]) / np.log(gamma)).astype(int)
    assert set(m) <= {1, 2, 3} and (m == 3).any()
    own, demo = slice(0, 48), slice(48, 64)  # the demonstration rows sit at the end
    for part, table, follow in (
        (own, tr.buffer.data, lambda r: int(tr.buffer.successor(np.array([r]), 4)[0])),
        (demo, tr.demos, lambda r: int(tr.demo_next[r])),
    ):
        for j in range(part.start, part.stop):
            match = np.flatnonzero(
                (table["lidar"] == batch["lidar"][j]).all(1) & (table["action"] == batch["action"][j]).all(1)
            )
            r = int(match[0])
            total = 0.0
            for k in range(m[j]):
                total += gamma**k * table["reward"][r]
                if k < m[j] - 1:
                    r = follow(r)
            assert batch["reward"][j] == pytest.approx(total, rel=1e-5, abs=1e-6)
            np.testing.assert_array_equal(batch["next_lidar"][j], table["next_lidar"][r])
            assert batch["done"][j] == table["done"][r]
            assert m[j] == 3 or table["done"][r] == 1 or follow(r) < 0  # short only at an end


def test_n_step_training_runs_and_one_step_is_the_default(tiny, tmp_path):
    from drip_lite.sac import SACConfig, SACTrainer

    assert SACConfig().n_step == 1 and sac_config("full").n_step == 1
    root, _, _ = tiny
    payload = train(_cfg(root, n_step=3), tmp_path / "n3.pt")
    assert payload["config"]["n_step"] == 3 and payload["updates"] > 0
    with pytest.raises(ValueError, match="n_step is 0"):
        SACTrainer(_cfg(root, n_step=0), root=root)


def test_the_learning_rate_anneals_linearly_with_env_steps_to_lr_final_and_is_constant_by_default():
    tr = _bare_trainer(total_env_steps=1000, lr=3e-4, lr_final=1e-4, batch_size=6)
    for steps, rate in ((0, 3e-4), (250, 2.5e-4), (500, 2e-4), (1000, 1e-4), (4000, 1e-4)):
        tr.env_steps = steps
        assert tr.learning_rate() == pytest.approx(rate, rel=1e-12)
    tr.env_steps = 500
    tr._sample = _serve(_hand_batch())
    tr.update()  # the rate is set before the step, in every optimiser
    for opt in (tr.opt_critic, tr.opt_actor, tr.opt_alpha):
        assert [g["lr"] for g in opt.param_groups] == [pytest.approx(2e-4, rel=1e-12)] * len(opt.param_groups)
    plain = _bare_trainer(total_env_steps=1000)
    plain.env_steps = 500
    assert plain.cfg.lr_final is None and plain.learning_rate() == plain.cfg.lr
    assert sac_config("full").lr_final is None


def test_an_anneal_to_lr_itself_trains_the_same_networks_as_a_constant_rate():
    def trained(**kw):
        tr = _bare_trainer(total_env_steps=1000, batch_size=6, **kw)
        for i in range(4):
            tr.env_steps = 100 * i
            tr._sample = _serve(_hand_batch(seed=i))
            tr.update()
        nets = {"actor": tr.agent.actor, "critic": tr.agent.critic, "encoder": tr.agent.encoder}
        return {(name, k): v for name, net in nets.items() for k, v in net.state_dict().items()}

    constant, annealed, halved = trained(), trained(lr_final=3e-4), trained(lr_final=1.5e-4)
    assert all(torch.equal(constant[k], annealed[k]) for k in constant)
    assert not all(torch.equal(constant[k], halved[k]) for k in constant)  # the rate reaches the steps


def test_a_learning_rate_anneal_outside_zero_to_lr_is_refused(tiny):
    from drip_lite.sac import SACTrainer

    root, _, _ = tiny
    for bad in (-1e-5, 1e-3, float("nan")):
        with pytest.raises(ValueError, match="lr_final is"):
            SACTrainer(_cfg(root, lr_final=bad), root=root)


def test_bfloat16_hidden_layers_train_float32_weights_close_to_the_float32_steps():
    def trained(**kw):
        tr = _bare_trainer(total_env_steps=1000, batch_size=6, **kw)
        start = {k: v.clone() for k, v in tr.agent.state_dict().items()}
        for i in range(3):
            tr._sample = _serve(_hand_batch(seed=i))
            losses = tr.update()
        assert all(np.isfinite(v) for v in losses.values())
        return {k: v - start[k] for k, v in tr.agent.state_dict().items() if v.is_floating_point()}, tr

    step32, _ = trained()
    step16, tr = trained(hidden_dtype="bfloat16")
    assert all(p.dtype == torch.float32 for p in tr.agent.parameters())  # weights and Adam stay float32
    assert all(s.dtype == torch.float32 for st in tr.opt_critic.state.values() for s in st.values())
    a, b = (torch.cat([v.flatten() for v in step.values()]) for step in (step32, step16))
    assert not torch.equal(a, b)  # the autocast block reaches the gradient steps
    assert torch.dot(a, b) / (a.norm() * b.norm()) > 0.9  # and the steps point the same way
    assert {sac_config(p).hidden_dtype for p in ("ci", "quick", "full", "wide")} == {"float32"}


def test_bfloat16_on_a_cpu_without_bfloat16_matmuls_warns_that_float32_is_faster(tiny, monkeypatch):
    import warnings

    from drip_lite import sac as S

    root, _, _ = tiny
    monkeypatch.setattr(S, "cpu_has_native_bfloat16", lambda: False)
    with pytest.warns(UserWarning, match="without bfloat16 matmuls.*0.12x"):
        S.SACTrainer(_cfg(root, hidden_dtype="bfloat16"), root=root)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        S.SACTrainer(_cfg(root), root=root)  # float32 is not emulated anywhere
        monkeypatch.setattr(S, "cpu_has_native_bfloat16", lambda: True)
        S.SACTrainer(_cfg(root, hidden_dtype="bfloat16"), root=root)


def test_an_unknown_hidden_dtype_is_refused(tiny):
    from drip_lite.sac import SACTrainer

    root, _, _ = tiny
    with pytest.raises(ValueError, match="hidden_dtype is 'float16'"):
        SACTrainer(_cfg(root, hidden_dtype="float16"), root=root)


def test_replay_buffer_wraps_around_and_samples_only_stored_rows():
    from drip_lite.sac import ReplayBuffer

    buf = ReplayBuffer(5, lidar_rays=2, target_dim=1, bev_shape=(1, 1))

    def rows(start, n):
        v = np.arange(start, start + n, dtype=np.float32)
        o = {"bev": np.zeros((n, 1, 1)), "lidar": np.stack([v, v], 1), "target": v[:, None]}
        nx = {"bev": np.ones((n, 1, 1)), "lidar": np.stack([v, v], 1) + 0.5, "target": v[:, None] + 0.5}
        return o, np.stack([v, -v], 1) / 100, v, nx, (v % 2 == 0).astype(np.float32)

    idx = buf.add(*rows(0, 3))
    np.testing.assert_array_equal(idx, [0, 1, 2])
    assert (buf.size, buf.ptr) == (3, 3)
    sample = buf.sample(200, np.random.default_rng(0))
    assert set(sample["reward"].tolist()) == {0.0, 1.0, 2.0}  # never an empty row
    idx = buf.add(*rows(3, 4))  # rows 3, 4 fill the end, 5, 6 overwrite 0, 1
    np.testing.assert_array_equal(idx, [3, 4, 0, 1])
    assert (buf.size, buf.ptr) == (5, 2)
    np.testing.assert_array_equal(buf.data["reward"], [5.0, 6.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(buf.data["next_target"][:, 0], [5.5, 6.5, 2.5, 3.5, 4.5])
    np.testing.assert_array_equal(buf.data["done"], [0.0, 1.0, 1.0, 0.0, 1.0])
    np.testing.assert_array_equal(buf.data["action"][:, 1], -buf.data["reward"] / 100)
    assert np.isneginf(buf.data["mc"]).all()  # a fresh row's return is unknown
    s = buf.sample(300, np.random.default_rng(1))
    assert set(s["reward"].tolist()) == {2.0, 3.0, 4.0, 5.0, 6.0}
    np.testing.assert_array_equal(s["next_lidar"][:, 0], s["reward"] + 0.5)  # rows stay whole


@pytest.fixture(scope="module")
def plain_root(tmp_path_factory):
    """Scene files only (no demonstrations): a trainer that builds in well under a second."""
    root = tmp_path_factory.mktemp("sac_plain")
    (root / "data" / "scenes").mkdir(parents=True)
    save_scenes(generate_scenes(8, seed=21, split="test"), root / "data" / "scenes" / "train.json")
    save_scenes(generate_scenes(2, seed=22, split="test"), root / "data" / "scenes" / "val.json")
    return root


@pytest.mark.parametrize("mc_lower_bound", [False, True])
def test_env_step_stores_the_terminal_observation_done_only_for_real_ends_and_exact_returns(
    plain_root, mc_lower_bound
):
    """An episode's last transition stores infos['final_obs'] as its next observation (not the next
    episode's first, which the vector env returns); done = terminated (a timeout is not an end of the MDP);
    with mc_lower_bound an episode that ended by itself gets its discounted return-to-go, a timed-out one
    keeps -inf."""
    from drip_lite.sac import SACTrainer, discounted_returns

    cfg = sac_config(
        "ci",
        train_scenes=str(plain_root / "data/scenes/train.json"),
        val_scenes=str(plain_root / "data/scenes/val.json"),
        demo_file=None,
        num_envs=16,
        train_max_steps=4,
        learning_starts=10_000,  # uniform random actions: crashes and timeouts both happen
        buffer_size=1000,
        mc_lower_bound=mc_lower_bound,
        gamma=0.9,
    )
    tr = SACTrainer(cfg)
    seen = []
    real_step = tr.envs.step

    def step(a):
        out = real_step(a)
        seen.append(out)
        return out

    tr.envs.step = step
    obs0 = []
    for _ in range(8):
        obs0.append({k: v.copy() for k, v in tr.obs.items()})
        tr.env_step()
    n = cfg.num_envs
    terms = truncs = 0
    for t, (nxt, r, term, trunc, infos) in enumerate(seen):
        rows = slice(t * n, (t + 1) * n)
        ended = term | trunc
        expect_next = {
            k: np.where(ended.reshape(-1, *[1] * (v.ndim - 1)), infos["final_obs"][k], v)
            if ended.any()
            else v
            for k, v in nxt.items()
        }
        for k in ("lidar", "target"):
            np.testing.assert_array_equal(tr.buffer.data["next_" + k][rows], expect_next[k])
            np.testing.assert_array_equal(tr.buffer.data[k][rows], obs0[t][k])
        if ended.any():  # the returned observation of an ended row is another episode's
            assert not np.array_equal(nxt["target"][ended], infos["final_obs"]["target"][ended])
        np.testing.assert_array_equal(tr.buffer.data["done"][rows], term.astype(np.float32))
        np.testing.assert_array_equal(tr.buffer.data["reward"][rows], r.astype(np.float32))
        terms, truncs = terms + term.sum(), truncs + trunc.sum()
    assert terms > 0 and truncs > 0, "the check needs both kinds of ends"
    assert tr.episodes == terms + truncs and tr.env_steps == 8 * n
    # per env: the buffer rows of each finished episode, and the mc entries they got
    mc = tr.buffer.data["mc"]
    for i in range(n):
        start = 0
        for t, (_, _, term, trunc, _) in enumerate(seen):
            if not (term[i] or trunc[i]):
                continue
            idx = np.arange(start, t + 1) * n + i
            if mc_lower_bound and term[i]:
                rew = np.array([seen[s][1][i] for s in range(start, t + 1)])
                expect = [sum(0.9**j * rew[s + j] for j in range(len(rew) - s)) for s in range(len(rew))]
                np.testing.assert_allclose(mc[idx], expect, rtol=1e-5)
                np.testing.assert_allclose(
                    mc[idx], discounted_returns(rew, np.r_[np.zeros(len(rew) - 1), 1.0], 0.9), rtol=1e-5
                )
            else:
                assert np.isneginf(mc[idx]).all()
            start = t + 1
        running = np.arange(start, len(seen)) * n + i  # the episode still running keeps -inf
        assert np.isneginf(mc[running]).all()


def _serve(batch):
    """A _sample that hands out ``batch`` and checks that update() asks for a whole batch."""

    def sample(n):
        assert n == len(batch["action"]), n
        return batch

    return sample


def test_the_decaying_bc_term_adds_minus_w_log_pi_of_the_demonstration_rows_to_the_actor_loss():
    """With demonstrations, the actor loss gains -w_bc mean log pi(clip(a_demo, +-0.97) | o_demo) over the
    batch's last round(B * demo_ratio) rows, w_bc = bc_weight max(0, 1 - updates / bc_decay_steps)."""
    import copy

    from torch.distributions import Normal, TanhTransform, TransformedDistribution

    batch = _hand_batch()
    batch["action"][-1] = [1.0, -1.0]  # a demonstrated full-lock step: read at +-0.97

    def run(updates, decay, demos=True):
        tr = _bare_trainer(bc_weight=0.5, bc_decay_steps=decay, demo_ratio=1 / 3)  # 2 demonstration rows
        tr.demos = {"action": np.zeros((1, 2))} if demos else None
        tr.updates, tr._sample, tr.cfg.batch_size = updates, _serve(batch), 6
        before = copy.deepcopy(tr.agent)
        torch.manual_seed(3)
        out = tr.update()
        return tr, before, out

    alpha = 0.1
    obs = {k: torch.as_tensor(batch[k]).float() for k in ("bev", "lidar", "target")}
    torch.manual_seed(3)
    _, noise_pi = torch.randn(6, 2), torch.randn(6, 2)
    for updates, decay, demos, w in (
        (2, 10, True, 0.4),
        (1, 1, True, 0.0),
        (2, 10, False, 0.0),
        (30, 10, True, 0.0),
    ):
        tr, before, out = run(updates, decay, demos)
        with torch.no_grad():
            h = before.encoder(obs)
            m, log_s = before.actor(h)
            u = m + log_s.exp() * noise_pi
            logp = _squashed_logp(u, m, log_s)
            q_pi = torch.minimum(*tr.agent.critic(h, torch.tanh(u)))
            a_demo = torch.as_tensor(batch["action"][-2:]).clamp(-0.97, 0.97).double()
            dist = TransformedDistribution(
                Normal(m[-2:].double(), log_s[-2:].double().exp()), [TanhTransform()]
            )
            bc = dist.log_prob(a_demo).sum(-1).mean()
            expect = (alpha * logp - q_pi).mean() - w * bc
        assert out["actor"] == pytest.approx(float(expect), rel=1e-4, abs=1e-5), (updates, decay, demos)
        assert tr.updates == updates + 1


def test_the_alpha_loss_gradient_is_minus_the_mean_of_log_pi_plus_the_target_entropy():
    """With plain SGD in place of Adam the step shows the gradient itself: d L_alpha / d log alpha =
    -(mean log pi(a~ | o) + H_target)."""
    tr = _bare_trainer(target_entropy=-2.0)
    tr.opt_alpha = torch.optim.SGD([tr.log_alpha], lr=0.01)
    batch = _hand_batch()
    tr._sample, tr.cfg.batch_size = _serve(batch), 6
    obs = {k: torch.as_tensor(batch[k]).float() for k in ("bev", "lidar", "target")}
    with torch.no_grad():
        m, log_s = tr.agent.actor(tr.agent.encoder(obs))
    torch.manual_seed(4)
    _, noise_pi = torch.randn(6, 2), torch.randn(6, 2)
    log_alpha0 = float(tr.log_alpha.detach())
    torch.manual_seed(4)
    tr.update()
    logp = _squashed_logp(m + log_s.exp() * noise_pi, m, log_s)
    grad = -(float(logp.mean()) - 2.0)
    assert float(tr.log_alpha.detach()) == pytest.approx(log_alpha0 - 0.01 * grad, abs=1e-6)


def test_a_run_continued_from_a_checkpoint_starts_from_its_kept_networks_and_temperature(
    tiny, tmp_path, monkeypatch
):
    from drip_lite.files import file_sha256
    from drip_lite.sac import SACTrainer

    root, _, _ = tiny
    _scripted_validation(monkeypatch, [])
    source_cfg = _cfg(root, keep_best_val=True, eval_every_s=0.0)
    source = train(source_cfg, tmp_path / "src.pt", progress=False, resume=tmp_path / "src.resume")
    kept = source["selected"]["env_steps"]
    logged = [r for r in source["log"] if "alpha" in r]  # every 400 steps here; the check was at 160
    alpha_at_kept = min(logged, key=lambda r: abs(r["env_steps"] - kept))["alpha"]

    seen: list = []

    def validate(self, seed=0):  # the starting networks score best, so the rule must keep them
        seen.append((self.updates, {k: v.clone() for k, v in self.agent.actor.state_dict().items()}))
        score = 0.9 if self.updates == 0 else 0.5
        return {"normal": score, "medium": score, "hard": score, "overall": score}

    monkeypatch.setattr(SACTrainer, "validate", validate)
    cfg = replace(source_cfg, init_from=str(tmp_path / "src.pt"), eval_every_s=1e9, total_env_steps=320)
    tr = SACTrainer(cfg)
    assert float(tr.log_alpha.detach().exp()) == pytest.approx(alpha_at_kept, rel=1e-6)
    # the first env step already plays the actor (no uniform warm-up): the same draw as the actor's own
    np.testing.assert_array_equal(tr.act(tr.obs), SACTrainer(cfg)._draw(tr.obs))
    cold = SACTrainer(replace(cfg, init_from=None))
    assert not np.allclose(cold.act(cold.obs), SACTrainer(replace(cfg, init_from=None))._draw(cold.obs))
    for k, v in source["encoder"].items():
        torch.testing.assert_close(tr.agent.target_encoder.state_dict()[k], v, rtol=0, atol=0)
    out = train(cfg, tmp_path / "cont.pt", progress=False, resume=tmp_path / "cont.resume")
    assert seen[0][0] == 0 and len(seen) == 2  # the start, then the final check
    for k, v in source["actor"].items():
        torch.testing.assert_close(seen[0][1][k], v, rtol=0, atol=0)  # started from the kept networks
        torch.testing.assert_close(out["actor"][k], v, rtol=0, atol=0)  # and the rule kept them
    assert out["updates"] == 320 // 8  # learning from the first batch on: no random warm-up
    assert any(not torch.equal(seen[1][1][k], source["actor"][k]) for k in source["actor"])  # it learned
    assert out["init_from"] == {
        "path": str(tmp_path / "src.pt"),
        "sha256": file_sha256(tmp_path / "src.pt"),
        "env_steps": kept,
        "alpha": pytest.approx(alpha_at_kept),
    }
    other = replace(cfg, encoder=replace(cfg.encoder, lidar_near_m=0.25))
    with pytest.raises(ValueError, match="encoder"):
        SACTrainer(other)


def test_a_killed_continued_run_resumes_with_the_record_of_what_it_started_from(tiny, tmp_path, monkeypatch):
    root, _, _ = tiny
    _scripted_validation(monkeypatch, [])
    source = tmp_path / "src.pt"
    train(_cfg(root, keep_best_val=True), source, progress=False, resume=tmp_path / "src.resume")
    cfg = replace(_cfg(root, keep_best_val=True, init_from=str(source)), total_env_steps=320)
    full = train(cfg, tmp_path / "a.pt", progress=False, resume=tmp_path / "a.resume")
    train(cfg, tmp_path / "b.pt", progress=False, stop_after_updates=16, resume=tmp_path / "b.resume")
    source.write_bytes(b"replaced meanwhile")  # the resumed run must not re-read its start from this file
    rest = train(cfg, tmp_path / "b.pt", progress=False, resume=tmp_path / "b.resume")
    assert rest["init_from"] == full["init_from"]
    for k, v in full["actor"].items():
        torch.testing.assert_close(rest["actor"][k], v, rtol=0, atol=0)


def test_wide_next_is_wides_prior_continued_with_the_rate_annealed_to_zero_and_its_chain_counts_2m_steps():
    from drip_lite.sac import (
        WIDE_NEXT_PRIOR,
        WIDE_PRIOR,
        sac_chain_env_steps,
        sac_source_config,
        same_config,
    )

    nxt = sac_config("wide_next")
    assert nxt == replace(sac_config("wide"), init_from=WIDE_PRIOR, lr_final=0.0)
    assert sac_source_config("wide_next") == sac_config("wide"), "its source is another profile's prior"
    shipped = load_checkpoint(Path(__file__).resolve().parent.parent / WIDE_NEXT_PRIOR, kinds=("sac",))
    assert same_config(shipped["config"], nxt)
    assert sac_chain_env_steps("full") == 500_000
    assert sac_chain_env_steps("wide") == 1_000_000 + 500_000
    assert sac_chain_env_steps("wide_next") == 1_000_000 + 500_000 + 500_000
