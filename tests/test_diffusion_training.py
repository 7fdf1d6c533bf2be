"""diffusion/training.py: the training loop is its bare step plus data plumbing, nothing more (issue 22,
item 1: benchmarks/diffusion_train.py times the two side by side)."""

import copy
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from drip_lite import diffusion as D
from drip_lite.diffusion import training

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_diffusion import fake_sac, synthetic_data  # noqa: E402


@pytest.mark.parametrize(
    ("method", "options"),
    [("drip_il", None), ("drip_rl", None), ("dp", None), ("bc_gauss", None), ("drip_rl", "dql_recipe"),
     ("dql", "marked"), ("drip_il", "ema")],
)  # fmt: skip
def test_the_loop_logs_what_the_bare_step_computes_on_the_same_batch(method, options, monkeypatch):
    data, sac = synthetic_data(n=40), fake_sac()
    if options == "marked":
        data = dataclasses.replace(data, success=np.arange(40) % 4 != 0)
    captured = {}
    step = training._train_step

    def capture(
        model, opt, b, gen, config, alpha_bars, critic, critic_target, critic_opt, prior, chain, **kw
    ):
        if not captured:  # the first step: everything it depends on, before it changes anything
            captured.update(
                model=copy.deepcopy(model),
                b=b,
                gen=gen.get_state(),
                nets=[copy.deepcopy(x) for x in (critic, critic_target)],
                rest=(config, alpha_bars, prior, chain),
                kw=copy.deepcopy(kw),  # the averaged actor, before the step updates it
            )
        return step(
            model, opt, b, gen, config, alpha_bars, critic, critic_target, critic_opt, prior, chain, **kw
        )

    monkeypatch.setattr(training, "_train_step", capture)
    cfg = D.DiffusionConfig(max_steps=2, batch_size=8, hidden=32)
    if options == "dql_recipe":
        cfg = dataclasses.replace(D.diffusion_ql_recipe(cfg), ema_start=0)
    if options == "ema":
        cfg = D.diffusion_policy_ema(cfg)
    res = D.train(method, data, cfg, sac=None if method in ("dp", "dql") else sac, seed=4, progress=False)

    model = captured["model"]
    config, alpha_bars, prior, chain = captured["rest"]
    critic, critic_target = captured["nets"]
    opt = torch.optim.AdamW(model.parameters(), lr=config.head_lr)  # the step's loss precedes its update
    critic_opt = None  # fresh, as train's is at its first step: Adam's first update needs no history
    if critic is not None:
        critic_opt = torch.optim.AdamW(
            critic.parameters(), lr=config.critic_lr, weight_decay=config.weight_decay
        )
    gen = torch.Generator().set_state(captured["gen"])
    bare = step(
        model, opt, captured["b"], gen, config, alpha_bars, critic, critic_target, critic_opt, prior, chain,
        **captured["kw"],
    )  # fmt: skip
    spec = D.method_spec(method)
    assert set(bare) == ({"loss_nll"} if spec.head == "gaussian" else {"loss_dp"}) | (
        {"loss_q", "loss_critic", "q_mean"} if spec.offline_rl else set()
    )
    for key, value in bare.items():
        assert res.history[key][0] == pytest.approx(value, rel=1e-6), key
        assert np.isfinite(res.history[key]).all()


# ---------------------------------------------------------------- issue 22's options, off by default
PRE_ISSUE_22_FIELDS = {
    "schedule", "encoder", "epochs", "max_steps", "batch_size", "head_lr", "encoder_lr", "weight_decay",
    "hidden", "head_layers", "time_embedding_dim", "k_ratio", "prior_start", "clip_sample", "lam", "gamma",
    "critic_lr", "critic_hidden", "tau", "max_grad_norm",
}  # fmt: skip


def test_the_stored_config_of_a_default_run_has_exactly_the_fields_it_had_before_the_options():
    """Every shipped checkpoint and result stores asdict(config) of the pre-issue-22 dataclass; the later
    options sit at their defaults there and must be left out, or every shipped run would be retrained."""
    for profile in D.DIFFUSION_PROFILES:
        cfg = D.diffusion_config(profile)
        assert set(cfg.to_dict()) == PRE_ISSUE_22_FIELDS
        assert D.DiffusionConfig.from_dict(cfg.to_dict()) == cfg
    assert set(D.LATER_OPTIONS) == set(dataclasses.asdict(D.DiffusionConfig())) - PRE_ISSUE_22_FIELDS
    assert all(getattr(D.DiffusionConfig(), k) == v for k, v in D.LATER_OPTIONS.items())
    on = D.diffusion_ql_recipe(D.DiffusionConfig())
    assert {"ema", "ema_decay", "ema_start", "ema_every", "ema_eval", "ema_td_target"} <= set(on.to_dict())
    assert D.DiffusionConfig.from_dict(on.to_dict()) == on
    for bad in ({"ema": "linear"}, {"ema_every": 0}, {"ema_decay": 1.0}, {"ema_td_target": True}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            D.DiffusionConfig(**bad)


def test_the_power_schedule_is_diffusion_policys_warm_up_and_the_constant_one_starts_with_a_copy():
    # diffusers' EMAModel.get_decay with power 0.75, inv_gamma 1: 1 - (1 + step)^-0.75, capped
    assert D.ema_decay("power", 0, 0.9999) == 0.0  # the first update copies
    assert D.ema_decay("power", 1, 0.9999) == pytest.approx(1 - 2**-0.75)
    assert D.ema_decay("power", 10_000, 0.9999) == pytest.approx(1 - 10_001**-0.75)
    assert D.ema_decay("power", 10**9, 0.9999) == 0.9999  # the cap
    assert [D.ema_decay("constant", n, 0.995) for n in (0, 1, 7)] == [0.0, 0.995, 0.995]
    cfg = D.diffusion_ql_recipe(D.DiffusionConfig())  # Diffusion-QL: from step 1,000, every 5 steps
    due = [s for s in range(1012) if D.ema_due(cfg, s)]
    assert due == [1000, 1005, 1010]
    assert not any(D.ema_due(D.DiffusionConfig(), s) for s in range(10))


def test_the_averaged_actor_is_torchs_ema_of_the_weights_after_each_due_step():
    """Constant decay against torch's own EMA (``get_ema_multi_avg_fn``), an independent implementation."""
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    cfg = D.DiffusionConfig(ema="constant", ema_decay=0.9)
    ours, torchs = D.averaged_actor(net, cfg), AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(0.9))
    by_hand = None
    for _ in range(4):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(torch.randn_like(p))
        ours.update_parameters(net)
        torchs.update_parameters(net)
        w = net.weight.detach().clone()
        by_hand = w if by_hand is None else 0.9 * by_hand + 0.1 * w
    torch.testing.assert_close(ours.module.weight, torchs.module.weight)
    torch.testing.assert_close(ours.module.weight, by_hand)


def test_an_ema_runs_checkpoint_evaluates_its_ema_weights(tmp_path):
    from drip_lite.policies import load_policy

    data, sac = synthetic_data(n=40), fake_sac()
    cfg = D.diffusion_policy_ema(D.DiffusionConfig(max_steps=6, batch_size=8, hidden=32, head_lr=1e-2))
    res = D.train("drip_il", data, cfg, sac=sac, seed=1, progress=False)
    raw = res.other_weights["raw_weights"]
    assert res.info["ema_updates"] == 6
    # the average is not the last weights, and it is what the run evaluates
    assert not torch.equal(res.model.head.net[0].weight, raw.head.net[0].weight)
    path = tmp_path / "drip_il_ema.pt"
    res.save(path)
    loaded = load_policy(str(path))  # the project's policy loader, as `evaluate` uses it
    obs = {k: v[:6] for k, v in data.obs.items()}
    ema_acts = D.DiffusionPolicy(res.model, res.prior).act(obs, np.random.default_rng(0))
    raw_acts = D.DiffusionPolicy(raw, res.prior).act(obs, np.random.default_rng(0))
    np.testing.assert_array_equal(loaded.act(obs, np.random.default_rng(0)), ema_acts)
    assert not np.allclose(ema_acts, raw_acts)
    # the raw weights are in the file too, by name
    again, _ = D.model_from_checkpoint(torch.load(path, weights_only=False), weights="raw_weights")
    torch.testing.assert_close(again.head.state_dict(), raw.head.state_dict())
    # and with the average off, a run is what it was: no second weight set, no EMA entries in the config
    plain = D.train("drip_il", data, dataclasses.replace(cfg, ema=None), sac=sac, seed=1, progress=False)
    assert plain.other_weights == {} and "ema" not in plain.model.config.to_dict()


def test_diffusion_qls_averaged_actor_gives_the_td_targets_next_actions_and_the_raw_one_is_evaluated(
    monkeypatch,
):
    data, sac = synthetic_data(n=40), fake_sac()
    cfg = D.diffusion_ql_recipe(D.DiffusionConfig(max_steps=4, batch_size=8, hidden=32), n_candidates=None)
    cfg = dataclasses.replace(cfg, ema_start=2, ema_every=1)
    actors = []
    real = training._critic_step

    def spy(model, *args):
        actors.append((model, args[-1]))
        return real(model, *args)

    monkeypatch.setattr(training, "_critic_step", spy)
    res = D.train("drip_rl", data, cfg, sac=sac, progress=False)
    assert len(actors) == 4
    for model, td_actor in actors:
        assert td_actor is not model and isinstance(td_actor, D.DiffusionModel)  # the average's module
    assert res.info["ema_updates"] == 2  # steps 2 and 3
    averaged = res.other_weights["ema_weights"]
    assert _same_weights(averaged, actors[-1][1])  # the result holds a copy of the average, as it ended
    assert not torch.equal(averaged.head.net[0].weight, res.model.head.net[0].weight)
    # without ema_td_target the current actor gives them
    actors.clear()
    D.train("drip_rl", data, dataclasses.replace(cfg, ema_td_target=False), sac=sac, progress=False)
    assert all(td_actor is model for model, td_actor in actors)


def test_max_grad_norm_clips_the_actors_and_the_critics_steps():
    data = synthetic_data(n=40)
    calls = []
    real = torch.nn.utils.clip_grad_norm_

    def spy(params, max_norm, *a, **kw):
        params = list(params)
        calls.append((len(params), max_norm))
        return real(params, max_norm, *a, **kw)

    cfg = D.DiffusionConfig(max_steps=2, batch_size=8, hidden=32, max_grad_norm=0.5)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(torch.nn.utils, "clip_grad_norm_", spy)
        res = D.train("dql", data, cfg, sac=None, progress=False)
    n_critic = len(list(res.critic.parameters()))
    n_actor = len(list(res.model.parameters()))
    assert calls == [(n_critic, 0.5), (n_actor, 0.5)] * 2  # critic step first, then the actor's
    calls.clear()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(torch.nn.utils, "clip_grad_norm_", spy)
        D.train("dql", data, dataclasses.replace(cfg, max_grad_norm=None), sac=None, progress=False)
    assert calls == []


# ---------------------------------------------------------------- datasets with failed episodes
def marked(data: D.TransitionData, failed: np.ndarray, scramble: bool = False) -> D.TransitionData:
    """``data`` with the rows ``failed`` marked as from failed episodes (their actions scrambled if asked)."""
    success = np.ones(len(data), bool)
    success[failed] = False
    action = data.action.copy()
    if scramble:
        action[failed] = -np.clip(action[failed] * 0.3 + 0.5, -1, 1)
    return dataclasses.replace(data, action=action, success=success)


@pytest.mark.parametrize("method", ["dp", "dp_rlinit", "drip_il", "prior_init_only", "bc_gauss"])
def test_the_imitation_methods_refuse_a_dataset_with_failed_episodes(method):
    data = marked(synthetic_data(n=40), np.arange(5))
    with pytest.raises(ValueError, match=rf"'{method}' imitates.*5 of its 40 pairs.*failed"):
        D.train(method, data, D.DiffusionConfig(max_steps=1, hidden=32), sac=fake_sac(), progress=False)
    ok = data.only_successes()
    assert len(ok) == 35 and ok.failed_pairs == 0
    cfg = D.DiffusionConfig(max_steps=1, batch_size=8, hidden=32)
    D.train(method, ok, cfg, sac=fake_sac(), progress=False)


@pytest.mark.parametrize("method", ["dql", "drip_rl"])
def test_a_critic_method_learns_q_from_every_pair_and_imitates_the_successful_ones_only(method):
    """Two datasets that differ only in the actions of the failed pairs: the first step's L_DP is the same
    (the failures are outside the imitation term), the first TD loss is not (the critics see them)."""
    base, sac = synthetic_data(n=40), fake_sac()
    failed = np.arange(0, 40, 3)
    a, b = marked(base, failed), marked(base, failed, scramble=True)
    cfg = D.DiffusionConfig(max_steps=1, batch_size=40, hidden=32)
    ra = D.train(method, a, cfg, sac=sac, seed=2, progress=False)
    rb = D.train(method, b, cfg, sac=sac, seed=2, progress=False)
    assert ra.history["loss_dp"][0] == pytest.approx(rb.history["loss_dp"][0], rel=1e-6)
    assert ra.history["loss_critic"][0] != pytest.approx(rb.history["loss_critic"][0], rel=1e-3)
    assert ra.info["failed_pairs"] == len(failed)  # the checkpoint says it was trained on a marked file
    # the unmarked dataset with the same (scrambled) actions imitates them all: another L_DP
    rc = D.train(method, dataclasses.replace(b, success=None), cfg, sac=sac, seed=2, progress=False)
    assert rc.history["loss_dp"][0] != pytest.approx(rb.history["loss_dp"][0], rel=1e-3)
    assert "failed_pairs" not in rc.info


# ---------------------------------------------------------------- snapshots and resume (convergence sweep)
def _weights(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _same_weights(a, b) -> bool:
    wa, wb = _weights(a), _weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.parametrize(("method", "ema"), [("drip_il", False), ("drip_rl", True), ("bc_gauss", False)])
def test_a_snapshot_at_step_s_holds_what_a_run_of_s_steps_ends_with(method, ema):
    data, sac = synthetic_data(n=40), fake_sac()
    cfg = D.DiffusionConfig(max_steps=7, batch_size=8, hidden=32)  # 5 batches an epoch: s = 6 is in epoch 2
    if ema:
        cfg = dataclasses.replace(D.diffusion_ql_recipe(cfg), ema_start=1, ema_every=2)
    got = []
    full = D.train(
        method, data, cfg, sac=sac, seed=3, progress=False, snapshots=(2, 6), on_snapshot=got.append
    )
    assert [r.info["steps"] for r in got] == [2, 6]
    for snap in got:
        short = D.train(
            method,
            data,
            dataclasses.replace(cfg, max_steps=snap.info["steps"]),
            sac=sac,
            seed=3,
            progress=False,
        )
        assert _same_weights(snap.model, short.model)
        for name, other in short.other_weights.items():
            assert _same_weights(snap.other_weights[name], other)
        for key, h in short.history.items():
            np.testing.assert_array_equal(snap.history[key], h)
    assert not _same_weights(got[-1].model, full.model)  # the snapshot is a copy: training went on past it


def test_a_resumed_run_ends_where_the_uninterrupted_one_ends(tmp_path, monkeypatch):
    data, sac = synthetic_data(n=40), fake_sac()
    cfg = dataclasses.replace(
        D.diffusion_ql_recipe(D.DiffusionConfig(max_steps=9, batch_size=8, hidden=32)), ema_start=0
    )
    whole = D.train("drip_rl", data, cfg, sac=sac, seed=5, progress=False)
    resume = tmp_path / "run.resume"
    step, calls = training._train_step, {"n": 0}

    def crash_after_six(*args, **kwargs):
        if calls["n"] == 6:
            raise KeyboardInterrupt  # the machine going away mid-run
        calls["n"] += 1
        return step(*args, **kwargs)

    monkeypatch.setattr(training, "_train_step", crash_after_six)
    with pytest.raises(KeyboardInterrupt):  # the snapshot at 4 wrote the resume file
        D.train("drip_rl", data, cfg, sac=sac, seed=5, progress=False, snapshots=(4,), resume_file=resume)
    assert resume.exists()
    monkeypatch.setattr(training, "_train_step", step)
    torch.manual_seed(123)  # whatever the process did in between: the file restores the RNGs
    again = D.train("drip_rl", data, cfg, sac=sac, seed=5, progress=False, resume_file=resume)
    assert not resume.exists()  # complete: the file is gone
    assert _same_weights(again.model, whole.model) and _same_weights(again.critic, whole.critic)
    for key, h in whole.history.items():
        np.testing.assert_array_equal(again.history[key], h)


def test_a_resume_file_of_another_run_is_refused_naming_what_differs(tmp_path):
    data, sac = synthetic_data(n=40), fake_sac()
    cfg = D.DiffusionConfig(max_steps=6, batch_size=8, hidden=32)
    resume = tmp_path / "run.resume"
    with pytest.raises(KeyboardInterrupt):
        D.train(
            "drip_il", data, cfg, sac=sac, seed=1, progress=False, snapshots=(2,), resume_file=resume,
            on_snapshot=lambda r: (_ for _ in ()).throw(KeyboardInterrupt),
        )  # fmt: skip
    with pytest.raises(ValueError, match="another run.*seed"):
        D.train("drip_il", data, cfg, sac=sac, seed=2, progress=False, resume_file=resume)
    resume.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="cannot be used"):
        D.train("drip_il", data, cfg, sac=sac, seed=1, progress=False, resume_file=resume)


@pytest.mark.parametrize(
    ("snapshots", "match"), [((0,), "expected integers >= 1"), ((7,), "past the run's 6")]
)
def test_snapshots_outside_the_run_are_refused(snapshots, match):
    cfg = D.DiffusionConfig(max_steps=6, batch_size=8, hidden=32)
    with pytest.raises(ValueError, match=match):
        D.train("dp", synthetic_data(n=40), cfg, progress=False, snapshots=snapshots)
