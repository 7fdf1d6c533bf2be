"""Tests of drip_lite.diffusion: Algs. 1 and 2 for the seven methods, on small synthetic datasets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from drip_lite import diffusion as D
from drip_lite import schedules as S
from drip_lite.checkpoints import save_checkpoint
from drip_lite.nets import (
    EncoderConfig,
    GaussianActorHead,
    ObservationEncoder,
    encoder_config_dict,
    obs_to_tensor,
)
from drip_lite.policies import load_checkpoint_policy

RL_METHODS = [m for m, s in D.METHODS.items() if s.offline_rl]
PRIOR_METHODS = [m for m, s in D.METHODS.items() if s.prior_start]


def fake_sac(seed: int = 123, config: EncoderConfig | None = None) -> dict:
    """A SAC checkpoint dict with random weights (sac.py's layout: encoder, encoder_config, actor)."""
    torch.manual_seed(seed)
    config = config or EncoderConfig()
    return {
        "kind": "sac",
        "encoder": ObservationEncoder(config).state_dict(),
        "encoder_config": encoder_config_dict(config),
        "actor": GaussianActorHead(config.latent_dim).state_dict(),
    }


def random_obs(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "bev": (rng.random((n, 32, 32)) < 0.2).astype(np.uint8),
        "lidar": rng.uniform(0.0, 10.0, (n, 36)).astype(np.float32),
        "target": rng.normal(size=(n, 6)).astype(np.float32),
    }


def synthetic_data(n: int = 48, seed: int = 0, sigma: float = 0.3) -> D.TransitionData:
    rng = np.random.default_rng(seed)
    return D.TransitionData(
        obs=random_obs(n, rng),
        action=rng.uniform(-1.0, 1.0, (n, 2)),
        mu_rl=rng.uniform(-0.5, 0.5, (n, 2)),
        sigma_rl=np.full((n, 2), sigma),
        reward=rng.normal(size=n),
        next_obs=random_obs(n, rng),
        done=(rng.random(n) < 0.2).astype(np.float64),
    )


SMALL = D.DiffusionConfig(max_steps=3, batch_size=16, hidden=64)


@pytest.fixture(scope="module")
def sac() -> dict:
    return fake_sac()


@pytest.fixture(scope="module")
def data() -> D.TransitionData:
    return synthetic_data()


def first_obs(data: D.TransitionData, n: int) -> dict[str, np.ndarray]:
    return {k: v[:n] for k, v in data.obs.items()}


# ---------------------------------------------------------------- smoke: Alg. 1 then Alg. 2, every method
@pytest.mark.parametrize("method", D.METHOD_NAMES)
def test_every_method_trains_a_few_steps_and_plans_a_batch(method, data, sac):
    torch.manual_seed(0)
    fresh = D.DiffusionModel(method, SMALL, EncoderConfig(), 20).head  # same seed, same initial weights
    before = {k: p.detach().clone() for k, p in fresh.named_parameters()}
    res = D.train(method, data, SMALL, sac=sac, seed=0, progress=False)
    assert res.info["steps"] == 3 and res.info["n_pairs"] == len(data)
    assert np.isfinite(res.history["loss_dp"]).all()
    if D.METHODS[method].offline_rl:
        assert np.isfinite(res.history["loss_q"]).all() and np.isfinite(res.history["loss_critic"]).all()
    else:
        assert np.isnan(res.history["loss_q"]).all()
    changed = [not torch.equal(before[k], p) for k, p in res.model.head.named_parameters()]
    assert all(changed), "every eps_theta tensor moves in three AdamW steps"
    actions = res.policy().act(first_obs(data, 5), np.random.default_rng(0))
    assert actions.shape == (5, 2) and np.isfinite(actions).all()
    # the chain's start is drawn from the rng: the same seed plans the same batch, another seed another
    np.testing.assert_array_equal(actions, res.policy().act(first_obs(data, 5), np.random.default_rng(0)))
    assert not np.allclose(actions, res.policy().act(first_obs(data, 5), np.random.default_rng(1)))


@pytest.mark.parametrize("method", ["dp", "drip_il"])
def test_a_few_hundred_steps_learn_an_action_that_depends_on_the_observation(method):
    """Alg. 1 then Alg. 2 end to end on a task with a known answer: a^(0) = 0.8 tanh(target[:2]), the prior's
    moments are the (random) SAC prior's at o, as in the rollouts. The refined actions of held-out
    observations must land at least twice as close to a^(0) as the prior's mean (a small lidar + target
    encoder and lr 1e-3 keep it to seconds)."""
    enc = EncoderConfig(use_bev=False, latent_dim=32)
    sac = fake_sac(config=enc)
    prior = D.RLPrior.from_state(sac)

    def task(n, seed):
        obs = random_obs(n, np.random.default_rng(seed))
        mu, sigma = (x.numpy() for x in prior.moments(obs_to_tensor(obs)))
        return D.TransitionData(obs=obs, action=0.8 * np.tanh(obs["target"][:, :2]), mu_rl=mu, sigma_rl=sigma)

    train_set, held_out = task(2048, 0), task(256, 1)
    cfg = D.DiffusionConfig(epochs=100, max_steps=400, hidden=64, head_lr=1e-3, encoder_lr=1e-3)
    policy = D.train(method, train_set, cfg, sac=sac, seed=0, progress=False).policy()
    error = np.abs(policy.act(held_out.obs, np.random.default_rng(0)) - held_out.action).mean()
    prior_error = np.abs(held_out.mu_rl - held_out.action).mean()
    assert error < 0.5 * prior_error


def test_rl_init_encoder_starts_from_sac_and_dp_from_scratch(data, sac):
    frozen = dataclasses.replace(SMALL, encoder_lr=0.0, max_steps=1)
    rl = D.train("dp_rlinit", data, frozen, sac=sac, progress=False).model.encoder.state_dict()
    scratch = D.train("dp", data, frozen, sac=sac, progress=False).model.encoder.state_dict()
    assert all(torch.equal(rl[k], v) for k, v in sac["encoder"].items())
    assert not all(torch.equal(scratch[k], v) for k, v in sac["encoder"].items())


@pytest.mark.parametrize("method", ["dp_rlinit", "drip_rl"])
def test_an_encoder_lr_of_zero_freezes_the_sac_encoder_and_trains_the_head(data, sac, method):
    cfg = dataclasses.replace(SMALL, encoder_lr=0.0, max_steps=3)
    model = D.train(method, data, cfg, sac=sac, progress=False).model
    assert all(torch.equal(model.encoder.state_dict()[k], v) for k, v in sac["encoder"].items())
    assert not any(p.requires_grad or p.grad is not None for p in model.encoder.parameters())
    untrained, _ = D.untrained(method, sac, cfg)
    heads = zip(model.head.parameters(), untrained.head.parameters(), strict=True)
    assert not all(torch.equal(p, q) for p, q in heads)


# ---------------------------------------------------------------- Alg. 1: the training pair of each method
def reference_loss(model, h, a0, mu, k, eps, aligned: bool) -> torch.Tensor:
    """L_DP from the numpy reference: Eq. (22) (new loss) via schedules.prior_aligned_sample, or Eq. (14)
    (dp loss) written out (a^(k) = sqrt(abar) a0 + sqrt(1 - abar) eps, target eps)."""
    ab = model.alpha_bars
    a0n, mun, epsn = (x.detach().numpy().astype(np.float64) for x in (a0, mu, eps))
    kn = k.numpy()
    if aligned:
        a_k, target = S.prior_aligned_sample(a0n, mun, kn, model.k_star, ab, epsn)
    else:
        a_k, target = np.sqrt(ab[kn])[:, None] * a0n + np.sqrt(1 - ab[kn])[:, None] * epsn, epsn
    with torch.no_grad():
        pred = model.eps(torch.as_tensor(a_k, dtype=torch.float32), k, h)
    return ((pred - torch.as_tensor(target, dtype=torch.float32)) ** 2).mean()


@pytest.mark.parametrize("method", D.METHOD_NAMES)
def test_drip_trains_on_the_aligned_pair_and_the_others_on_the_standard_one(method, data, sac, monkeypatch):
    seen = []
    real = D.dp_loss

    def spy(model, h, a0, mu, k, eps, mask=None):
        assert mask is None, "an unmarked dataset's imitation term has no mask"
        loss = real(model, h, a0, mu, k, eps)
        args = (model, h.detach(), a0, mu, k, eps)
        seen.append((loss.item(), reference_loss(*args, aligned=True), reference_loss(*args, aligned=False)))
        return loss

    monkeypatch.setattr(D.training, "dp_loss", spy)  # the module whose train() looks dp_loss up
    D.train(method, data, dataclasses.replace(SMALL, max_steps=2), sac=sac, progress=False)
    assert len(seen) == 2
    aligned = D.METHODS[method].aligned
    assert aligned == (method in ("drip_il", "drip_rl"))
    for loss, ref_aligned, ref_standard in seen:
        right, wrong = (ref_aligned, ref_standard) if aligned else (ref_standard, ref_aligned)
        assert loss == pytest.approx(right.item(), rel=1e-4)
        assert abs(loss - wrong.item()) > 1e-3 * loss, "the swapped table gives another loss"


def test_k_star_follows_eq_k_selection_on_the_inference_grid(sac):
    ab = S.cosine_alpha_bars(100)
    grid = S.ddim_timesteps(100, 25)[:-1]
    for sigma in (0.15, 0.3, 0.6):
        one_step = dataclasses.replace(SMALL, max_steps=1)
        res = D.train("drip_il", synthetic_data(sigma=sigma), one_step, sac=sac, progress=False)
        brute = grid[np.argmin(np.abs(sigma - np.sqrt(1 - ab[grid])))]
        assert res.model.k_star == brute
        if sigma == 0.3:
            assert res.model.k_star == 20  # notebook 02: sigma_RL = 0.3 gives k* = K / 5


def test_k_ratio_sets_k_star_and_an_off_grid_start_continues_on_the_grid():
    assert D.k_from_ratio(0.2, 100) == 20
    np.testing.assert_array_equal(D.inference_grid(100, 25, 20), [20, 16, 12, 8, 4, 0])
    np.testing.assert_array_equal(D.inference_grid(100, 25, 10), [10, 8, 4, 0])
    np.testing.assert_array_equal(D.inference_grid(100, 25), np.arange(100, -1, -4))
    with pytest.raises(ValueError, match="k_ratio is 0.123"):
        D.k_from_ratio(0.123, 100)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="k_ratio"):
            D.k_from_ratio(bad, 100)


# ---------------------------------------------------------------- Alg. 2: the chain and its starts
def record_eps_calls(policy: D.DiffusionPolicy, obs, rng) -> list[int]:
    """Run one planning step and return the steps k at which eps_theta was called, in order."""
    calls: list[int] = []
    real = policy.eps

    class Counting:
        def bind(self, h):
            return real.bind(h)

        def __call__(self, a, k, base):
            calls.append(k)
            return real(a, k, base)

    policy.eps = Counting()
    try:
        policy.act(obs, rng)
    finally:
        policy.eps = real
    return calls


@pytest.mark.parametrize(
    ("method", "k_ratio", "grid"),
    [
        ("drip_il", None, [20, 16, 12, 8, 4, 0]),  # the paper's k* = 0.2 x 25 = 5 calls
        ("drip_rl", 0.1, [10, 8, 4, 0]),
        ("prior_init_only", 0.4, [40, 36, 32, 28, 24, 20, 16, 12, 8, 4, 0]),
        ("dp", None, list(range(100, -1, -4))),
        ("dql", None, list(range(100, -1, -4))),
    ],
)
def test_the_chain_calls_eps_theta_exactly_as_often_as_its_grid_says(method, k_ratio, grid, data, sac):
    model, prior = D.untrained(method, sac, dataclasses.replace(SMALL), k_star=20)
    policy = D.DiffusionPolicy(model, prior, k_ratio=k_ratio)
    np.testing.assert_array_equal(policy.timesteps, grid)
    calls = record_eps_calls(policy, first_obs(data, 3), np.random.default_rng(0))
    assert calls == grid[:-1]  # one call per grid step, at the grid's steps, in order
    assert policy.n_network_evals == len(grid) - 1


def test_the_inference_eps_is_the_heads_forward(data, sac):
    model, _ = D.untrained("dp", sac, SMALL)
    grid = D.inference_grid(100, 25)
    fast = D.ConditionedEps(model.head, grid[:-1])
    with torch.no_grad():
        h = model.encoder(data.batch(np.arange(7))["obs"])
        a = torch.randn(7, 2)
        base = fast.bind(h)
        for k in grid[:-1]:
            torch.testing.assert_close(fast(a, int(k), base), model.eps(a, int(k), h), rtol=1e-5, atol=1e-6)


def test_ddim_chain_is_the_schedules_ddim_update_and_clips_a0_hat_when_asked():
    ab = S.cosine_alpha_bars(100)
    grid = D.inference_grid(100, 25, 20)
    w = torch.tensor([[0.7, -0.4], [0.2, 0.9]])

    def eps_fn(a, k):
        return torch.tanh(a @ w.to(a.dtype)) * (1 + k / 100)

    a = torch.tensor([[0.3, -1.5], [2.0, 0.1], [-0.2, 0.4]])
    ours = D.ddim_chain(eps_fn, a, D.chain_steps(grid, ab), clip=False)
    ref = S.ddim_sample(eps_fn, a.double(), grid, ab)
    torch.testing.assert_close(ours, ref.float(), rtol=1e-5, atol=1e-5)
    # clipped, against a plain loop of Eqs. (12) (ddim 1), (13) (ddim 2) with the clip written out
    x = a.double()
    for k, kp in zip(grid[:-1], grid[1:], strict=True):
        e = eps_fn(x, int(k))
        a0 = ((x - np.sqrt(1 - ab[k]) * e) / np.sqrt(ab[k])).clamp(-1, 1)
        x = np.sqrt(ab[kp]) * a0 + np.sqrt(1 - ab[kp]) * e
    torch.testing.assert_close(D.ddim_chain(eps_fn, a, D.chain_steps(grid, ab), clip=True), x.float())


def test_clip_flag_keeps_every_a0_hat_in_the_box_and_off_lets_dp_leave_it(data, sac):
    model, prior = D.untrained("dp", sac, SMALL)
    obs = {k: np.repeat(v[:1], 200, axis=0) for k, v in data.obs.items()}
    _, clipped = D.DiffusionPolicy(model, prior, clip=True).sample(obs, np.random.default_rng(0))
    _, free = D.DiffusionPolicy(model, prior, clip=False).sample(obs, np.random.default_rng(0))
    assert np.abs(clipped).max() <= 1.0 + 1e-6
    # the first step divides by sqrt(abar_100) ~ 5e-4: unclipped, the untrained model's errors explode
    assert (np.abs(free) > 1.0).mean() > 0.5


@pytest.mark.parametrize("prior_start", D.PRIOR_STARTS)
def test_prior_start_is_the_papers_prior_or_the_aligned_marginal(prior_start, data, sac):
    model, prior = D.untrained("drip_il", sac, SMALL, k_star=20)
    policy = D.DiffusionPolicy(model, prior, prior_start=prior_start)
    n = 4000
    obs = {k: np.repeat(v[:1], n, axis=0) for k, v in data.obs.items()}
    start, _ = policy.sample(obs, np.random.default_rng(1))
    mu, sigma = (x[0].numpy() for x in prior.moments(obs_to_tensor(first_obs(data, 1))))
    abar = S.cosine_alpha_bars(100)[20]
    mean, std = (mu, sigma) if prior_start == "paper" else (np.sqrt(abar) * mu, np.full(2, np.sqrt(1 - abar)))
    np.testing.assert_allclose(start.mean(0), mean, atol=4 * std.max() / np.sqrt(n))
    np.testing.assert_allclose(start.std(0), std, rtol=0.05)


@pytest.mark.parametrize("tau", [0.5, 2.0, 3.0])
def test_sigma_scale_widens_the_prior_start_by_tau_about_the_same_mean(tau, data, sac):
    model, prior = D.untrained("drip_il", sac, SMALL, k_star=20)
    obs = {k: np.repeat(v[:1], 8, axis=0) for k, v in data.obs.items()}
    plain, _ = D.DiffusionPolicy(model, prior).sample(obs, np.random.default_rng(1))
    wide_policy = D.DiffusionPolicy(model, prior, sigma_scale=tau, k_ratio=0.4)
    wide, _ = wide_policy.sample(obs, np.random.default_rng(1))  # the same normal draws
    mu = prior.moments(obs_to_tensor(first_obs(data, 1)))[0][0].numpy()
    np.testing.assert_allclose(wide - mu, tau * (plain - mu), rtol=1e-5, atol=1e-6)
    assert wide_policy.k_start == 40 and wide_policy.name == f"drip_il@0.4x{tau:g}sigma"


def test_sigma_scale_is_refused_where_there_is_no_prior_start_or_it_is_not_positive(sac):
    model, prior = D.untrained("dp_rlinit", sac, SMALL)
    with pytest.raises(ValueError, match="start_from_prior=True"):
        D.DiffusionPolicy(model, prior, sigma_scale=2.0)
    assert D.DiffusionPolicy(model, prior, sigma_scale=2.0, start_from_prior=True).sigma_scale == 2.0
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="positive"):
            D.DiffusionPolicy(model, prior, sigma_scale=bad, start_from_prior=True)
    assert (
        D.DiffusionPolicy(model, prior, sigma_scale=np.float32(2), start_from_prior=True).sigma_scale == 2.0
    )
    with pytest.raises(ValueError, match="does not read sigma_RL"):  # the marginal start has no sigma_RL
        D.DiffusionPolicy(model, prior, sigma_scale=2.0, start_from_prior=True, prior_start="marginal")


def test_same_seed_gives_the_same_actions_and_another_seed_other_ones(data, sac):
    policy = D.train("drip_il", data, SMALL, sac=sac, progress=False).policy()
    obs = first_obs(data, 6)
    a = policy.act(obs, np.random.default_rng(5))
    np.testing.assert_array_equal(a, policy.act(obs, np.random.default_rng(5)))
    assert not np.allclose(a, policy.act(obs, np.random.default_rng(6)))


def test_same_seed_gives_the_same_trained_weights(data, sac):
    w = [
        D.train("dql", data, SMALL, sac=sac, seed=3, progress=False).model.head.state_dict() for _ in range(2)
    ]
    assert all(torch.equal(w[0][k], w[1][k]) for k in w[0])


def test_k_ratio_below_one_on_a_noise_started_method_needs_the_prior_start_override(sac):
    model, prior = D.untrained("dql", sac, SMALL)
    with pytest.raises(ValueError, match="start_from_prior=True"):
        D.DiffusionPolicy(model, prior, k_ratio=0.2)
    ablation = D.DiffusionPolicy(model, prior, k_ratio=0.2, start_from_prior=True)
    assert ablation.n_network_evals == 5 and ablation.name == "dql@0.2"


# ---------------------------------------------------------------- Eq. (27) (dql): the value term
@pytest.mark.parametrize(("method", "n_calls"), [("dql", 25), ("drip_rl", 5)])
def test_q_terms_gradient_reaches_eps_theta_through_every_step_of_the_chain(method, n_calls, data, sac):
    model, _ = D.untrained(method, sac, SMALL, k_star=20)
    critic = D.Critic(model.encoder_config, 32)
    b = data.batch(np.arange(8))
    h = model.encoder(b["obs"])
    outputs: list[torch.Tensor] = []
    real_eps = model.eps

    def eps_kept(a, k, hh):
        out = real_eps(a, k, hh)
        out.retain_grad()
        outputs.append(out)
        return out

    model.eps = eps_kept
    steps = model.train_steps()
    z = torch.randn(8, 2)
    start = D.chain_start(z, model.spec.prior_start, b["mu_rl"], b["sigma_rl"], steps[0].k, model.alpha_bars)
    with torch.no_grad():
        h_critic = critic.encoder(b["obs"])
    term, _ = D.q_value_term(model, critic, h_critic, h, start, steps, lam=1.0)
    term.backward()
    assert len(outputs) == n_calls
    assert all(o.grad is not None and o.grad.abs().sum() > 0 for o in outputs), "every step gets a gradient"
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.head.parameters())
    assert all(p.grad is None for p in critic.parameters()), "the actor's term does not train the critics"


# ---------------------------------------------------------------- checkpoints
def test_checkpoint_round_trip_gives_the_same_actions(tmp_path, data, sac):
    res = D.train("drip_rl", data, SMALL, sac=sac, progress=False)
    path = tmp_path / "drip_rl.pt"
    res.save(path)
    obs = first_obs(data, 4)
    loaded = load_checkpoint_policy(path)  # the evaluate harness's entry point
    assert isinstance(loaded, D.DiffusionPolicy) and loaded.method == "drip_rl"
    assert loaded.k_start == res.model.k_star
    np.testing.assert_array_equal(
        loaded.act(obs, np.random.default_rng(0)), res.policy().act(obs, np.random.default_rng(0))
    )
    assert load_checkpoint_policy(path, k_ratio=0.4).n_network_evals == 10


def test_loading_as_another_method_or_encoder_shape_is_refused_naming_both(tmp_path, data, sac):
    path = tmp_path / "dp.pt"
    D.train("dp", data, SMALL, sac=sac, progress=False).save(path)
    with pytest.raises(ValueError, match=r"'dp' model; expected 'drip_il'"):
        D.load_diffusion_policy(path, method="drip_il")
    with pytest.raises(ValueError, match=r"latent_dim=128.*expected.*latent_dim=64"):
        D.load_diffusion_policy(path, encoder_config=EncoderConfig(latent_dim=64))
    with pytest.raises(ValueError, match="expected a diffusion method"):
        D.policy_from_checkpoint({"kind": "sac"})
    # a file whose weights do not fit its stated encoder shape: both shapes are named
    ck = torch.load(path, weights_only=False)
    ck["encoder_config"]["latent_dim"] = 64
    save_checkpoint(tmp_path / "bad.pt", "dp", {k: v for k, v in ck.items() if k not in ("format", "kind")})
    with pytest.raises(ValueError, match=r"file \(128, 704\) vs model \(64, 704\)"):
        D.load_diffusion_policy(tmp_path / "bad.pt")


def test_a_checkpoint_is_current_only_for_its_method_config_seed_and_data(tmp_path, data, sac):
    path = tmp_path / D.checkpoint_name("drip_il")
    D.train("drip_il", data, SMALL, sac=sac, seed=0, progress=False).save(path)
    assert D.checkpoint_is_current(path, "drip_il", SMALL, seed=0, n_pairs=len(data))
    assert not D.checkpoint_is_current(path, "prior_init_only", SMALL)
    assert not D.checkpoint_is_current(path, "drip_il", dataclasses.replace(SMALL, k_ratio=0.4))
    assert not D.checkpoint_is_current(path, "drip_il", SMALL, seed=1)
    assert not D.checkpoint_is_current(path, "drip_il", SMALL, n_pairs=len(data) + 1)
    assert not D.checkpoint_is_current(tmp_path / "missing.pt", "drip_il", SMALL)
    assert D.checkpoint_name("drip_rl", k_ratio=0.1, seed=2) == "drip_rl_k0.1_s2.pt"
    with pytest.raises(ValueError, match="expected one of"):
        D.checkpoint_name("drip")


def test_training_refuses_a_sac_encoder_of_another_shape_than_the_config(data, sac):
    cfg = dataclasses.replace(SMALL, encoder=EncoderConfig(latent_dim=64))
    with pytest.raises(ValueError, match="latent_dim=64.*latent_dim=128"):
        D.train("drip_il", data, cfg, sac=sac, progress=False)


# ---------------------------------------------------------------- dataset interface and configs
def test_dataset_from_flat_arrays_matches_and_bad_fields_are_refused(tmp_path, data):
    flat = {**data.obs, **{f"next_{k}": v for k, v in data.next_obs.items()}}
    flat.update(
        action=data.action, mu_rl=data.mu_rl, sigma_rl=data.sigma_rl, reward=data.reward, done=data.done
    )
    np.savez(tmp_path / "d.npz", **flat)
    again = D.load_transitions(tmp_path / "d.npz")
    assert len(again) == len(data) and again.has_transitions
    np.testing.assert_array_equal(again.obs["bev"], data.obs["bev"])
    with pytest.raises(ValueError, match="lack \\['mu_rl'\\]"):
        D.TransitionData.from_arrays({k: v for k, v in flat.items() if k != "mu_rl"})
    with pytest.raises(ValueError, match="'action' has shape \\(48, 3\\); expected \\(48, 2\\)"):
        D.TransitionData.from_arrays({**flat, "action": np.zeros((48, 3))})
    with pytest.raises(ValueError, match="normalised actions"):
        D.TransitionData.from_arrays({**flat, "action": np.full((48, 2), 2.0)})
    with pytest.raises(ValueError, match="sigma_rl must be positive"):
        D.TransitionData.from_arrays({**flat, "sigma_rl": np.zeros((48, 2))})
    il_only = D.TransitionData(data.obs, data.action, data.mu_rl, data.sigma_rl)
    with pytest.raises(ValueError, match="'dql' is offline RL and needs reward, next_obs and done"):
        D.train("dql", il_only, SMALL, progress=False)
    with pytest.raises(ValueError, match="needs the SAC checkpoint"):
        D.train("drip_il", il_only, SMALL, progress=False)
    with pytest.raises(ValueError, match="expected one of dp, dp_rlinit"):
        D.train("ddpm", il_only, SMALL, progress=False)


def test_paper_profile_holds_table_one_and_trains_on_the_requested_device(data, sac, monkeypatch):
    cfg = D.diffusion_config("paper")
    # Table I's schedule as the chains see it: abar of the cosine schedule (Nichol & Dhariwal, s = 0.008)
    # over K = 100 steps with betas capped at 0.999, and a 25-step DDIM grid from K down to 0
    k = np.arange(101)
    f = np.cos((k / 100 + 0.008) / 1.008 * np.pi / 2) ** 2
    betas = np.minimum(1 - f[1:] / f[:-1], 0.999)
    expect = np.concatenate([[1.0], np.cumprod(1 - betas)])
    np.testing.assert_allclose(D.alpha_bars_of(cfg.schedule), expect, rtol=1e-6, atol=1e-12)
    grid = D.inference_grid(100, cfg.schedule.inference_steps)
    assert len(grid) == 26 and grid[0] == 100 and grid[-1] == 0
    assert cfg.clip_sample and cfg.prior_start == "paper" and cfg.k_ratio is None
    assert D.n_train_steps(cfg, 158_706) == 60 * 2480  # the paper's 158,706 pairs
    for p in ("ci", "quick", "full"):
        assert dataclasses.replace(D.diffusion_config(p), epochs=60, max_steps=None) == cfg
    optimisers = []
    real = torch.optim.AdamW

    def spy(*args, **kwargs):
        optimisers.append(args[0])
        return real(*args, **kwargs)

    monkeypatch.setattr(torch.optim, "AdamW", spy)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    res = D.train(
        "drip_rl", data, dataclasses.replace(cfg, max_steps=1), sac=sac, device=device, progress=False
    )
    assert next(res.model.parameters()).device.type == device
    assert [g["lr"] for g in optimisers[0]] == [1e-4, 1e-5]  # head, encoder (Table I)
    assert len(optimisers) == 2  # + the critics'
    with pytest.raises(ValueError, match="expected one of ci, quick, full, classic, paper"):
        D.diffusion_config("huge")


def test_config_survives_the_checkpoint_dict():
    cfg = dataclasses.replace(D.diffusion_config("full"), k_ratio=0.4, encoder=EncoderConfig(latent_dim=64))
    assert D.DiffusionConfig.from_dict(dataclasses.asdict(cfg)) == cfg
    with pytest.raises(ValueError, match="unknown fields \\['foo'\\]"):
        D.DiffusionConfig.from_dict({**dataclasses.asdict(cfg), "foo": 1})


# ---------------------------------------------------------------- the DQL critic step and value term by hand
TINY_ENC = EncoderConfig(use_bev=False, latent_dim=16)


def _ddim_by_hand(model, h, a, grid, clip=True):
    """Deterministic DDIM over ``grid`` (decreasing, ending in 0) with the coefficients read from
    model.alpha_bars here: a_hat0 = (a - sqrt(1 - abar_k) eps) / sqrt(abar_k), clipped to [-1, 1] when
    ``clip``, then a <- sqrt(abar_prev) a_hat0 + sqrt(1 - abar_prev) eps (Eqs. (12), (13))."""
    ab = model.alpha_bars
    for k, kp in zip(grid[:-1], grid[1:], strict=True):
        eps = model.eps(a, int(k), h)
        a0 = (a - np.sqrt(1 - ab[k]) * eps) / np.sqrt(ab[k])
        if clip:
            a0 = a0.clamp(-1.0, 1.0)
        a = np.sqrt(ab[kp]) * a0 + np.sqrt(1 - ab[kp]) * eps
    return a


@pytest.mark.parametrize(
    ("method", "clip", "prior_start", "stored_moments"),
    [
        ("dql", True, "paper", False),
        ("dql", False, "paper", False),
        ("drip_rl", True, "paper", True),
        ("drip_rl", True, "marginal", False),
    ],
)
def test_critic_step_regresses_on_the_td_target_of_the_policys_chain_and_polyak_averages(
    method, clip, prior_start, stored_moments
):
    """y = r + gamma (1 - done) min(Q'_1, Q'_2)(o', a'), a' = the DDIM chain at o' (from N(0, I) at K for DQL,
    from the prior at k* for DRIP-RL: N(mu_RL(o'), sigma_RL(o')^2), or the aligned marginal
    N(sqrt(abar_k*) mu_RL, 1 - abar_k*) with prior_start="marginal"; the moments stored with the batch, or
    the prior's at o'); loss = MSE(Q_1, y) + MSE(Q_2, y) with the critics before the step; then
    Q' <- Q' + tau (Q - Q')."""
    import copy

    config = dataclasses.replace(
        SMALL, gamma=0.8, tau=0.25, encoder=TINY_ENC, clip_sample=clip, prior_start=prior_start
    )
    model, _ = D.untrained(method, None, config, k_star=20)
    torch.manual_seed(11)
    prior = D.RLPrior(TINY_ENC)
    critic = D.Critic(TINY_ENC, 32)
    target = copy.deepcopy(critic).requires_grad_(False)
    with torch.no_grad():  # a target that differs from the online critics, so Polyak has work to do
        for p in target.parameters():
            p.add_(0.05 * torch.randn_like(p))
        if method == "dql":  # a head large enough for the clip to bite (DRIP-RL's start must still matter)
            for p in model.head.parameters():
                p.mul_(4.0)
    opt = torch.optim.AdamW(critic.parameters(), lr=1e-2)
    data = synthetic_data(8, seed=4)
    b = data.batch(np.arange(8))
    b["done"] = torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    if stored_moments:
        b["next_mu_rl"] = torch.full((8, 2), 0.3)
        b["next_sigma_rl"] = torch.full((8, 2), 0.1)
    steps = model.train_steps()
    grid = [st.k for st in steps] + [0]
    assert grid[0] == (20 if method == "drip_rl" else model.K)
    critic0, target0 = copy.deepcopy(critic), copy.deepcopy(target)
    with torch.no_grad():
        z = torch.randn(8, 2, generator=torch.Generator().manual_seed(5))
        if method == "dql":
            start = z
        else:
            mu, sigma = (
                (b["next_mu_rl"], b["next_sigma_rl"]) if stored_moments else prior.moments(b["next_obs"])
            )
            abar = float(model.alpha_bars[20])
            start = mu + sigma * z if prior_start == "paper" else np.sqrt(abar) * mu + np.sqrt(1 - abar) * z
        h2 = model.encoder(b["next_obs"])
        a2 = _ddim_by_hand(model, h2, start, grid, clip)
        q1t, q2t = target0(b["next_obs"], a2)
        y = b["reward"] + 0.8 * (1 - b["done"]) * torch.minimum(q1t, q2t)
        q1, q2 = critic0(b["obs"], b["action"])
        expect_loss = float(((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean())
    loss, q_mean = D._critic_step(
        model, critic, target, opt, prior, b, steps, torch.Generator().manual_seed(5), config
    )
    assert loss == pytest.approx(expect_loss, rel=1e-5)
    assert q_mean == pytest.approx(float(0.5 * (q1 + q2).mean()), rel=1e-5, abs=1e-7)
    moved = False
    params = zip(
        critic.parameters(), target.parameters(), target0.parameters(), critic0.parameters(), strict=True
    )
    for p, pt, pt0, p0 in params:
        torch.testing.assert_close(pt, pt0 + 0.25 * (p - pt0), rtol=1e-5, atol=1e-6)
        moved |= not torch.equal(p, p0)
    assert moved, "the online critics took their optimiser step"
    if method == "drip_rl":  # the start reaches the end of the chain: a start one grid step off moves a'
        with torch.no_grad():
            assert not torch.allclose(_ddim_by_hand(model, h2, 0.9 * start, grid, clip), a2)
    if not clip:  # the unclipped chain leaves the box somewhere: the clip was not a no-op here
        assert (_ddim_by_hand(model, h2, start, grid, True) != a2).any()


def test_critic_step_clips_the_gradients_global_norm_at_max_grad_norm():
    """With max_grad_norm set, the critics' step follows the gradient scaled to that global norm: with plain
    SGD (lr 1) in place of AdamW the parameters move by exactly the clipped gradient, the unclipped step's
    direction at length max_grad_norm."""
    import copy

    config = dataclasses.replace(SMALL, encoder=TINY_ENC)
    model, _ = D.untrained("dql", None, config)
    torch.manual_seed(12)
    critic = D.Critic(TINY_ENC, 32)
    b = synthetic_data(8, seed=6).batch(np.arange(8))

    def step(max_grad_norm):
        c, t = copy.deepcopy(critic), copy.deepcopy(critic).requires_grad_(False)
        opt = torch.optim.SGD(c.parameters(), lr=1.0)
        cfg = dataclasses.replace(config, max_grad_norm=max_grad_norm)
        D._critic_step(model, c, t, opt, None, b, model.train_steps(), torch.Generator().manual_seed(5), cfg)
        with torch.no_grad():
            moves = [(p - p0).flatten() for p, p0 in zip(c.parameters(), critic.parameters(), strict=True)]
        return torch.cat(moves).double()

    free = step(None)
    assert float(free.norm()) > 0.5  # the gradient is far longer than the clip below
    clipped = step(0.05)
    expect = free * (0.05 / free.norm())
    # float32 parameters of size ~0.1 carry the differences to ~1e-8 per entry
    assert float((clipped - expect).norm()) < 1e-3 * 0.05


@pytest.mark.parametrize("clip", [True, False])
def test_q_value_term_is_minus_lambda_min_q_over_its_mean_magnitude_at_the_chains_end(clip):
    config = dataclasses.replace(SMALL, encoder=TINY_ENC, clip_sample=clip)
    model, _ = D.untrained("dql", None, config, k_star=20)
    critic = D.Critic(TINY_ENC, 32)
    torch.manual_seed(1)
    data = synthetic_data(6, seed=2)
    b = data.batch(np.arange(6))
    h = model.encoder(b["obs"])
    steps = model.train_steps()
    start = torch.randn(6, 2)
    with torch.no_grad():
        h_critic = critic.encoder(b["obs"])
        for p in model.head.parameters():  # a head large enough for the clip to bite
            p.mul_(4.0)
        a_ref = _ddim_by_hand(model, h, start, [st.k for st in steps] + [0], clip)
        shift = torch.minimum(*critic.q(h_critic, a_ref)).median()
        for q in (critic.q.q1, critic.q.q2):  # Q of both signs across the rows: mean Q and mean |Q| differ
            q[-1].bias.sub_(shift)
        q = torch.minimum(*critic.q(h_critic, a_ref))
    term, a0_hat = D.q_value_term(model, critic, h_critic, h, start, steps, lam=2.5)
    torch.testing.assert_close(a0_hat.detach(), a_ref, rtol=1e-5, atol=1e-6)  # the chain, by hand
    assert (q > 0).any() and (q < 0).any()
    with torch.no_grad():  # the term's formula, on the chain's own end (Q's mean is near 0 here by design)
        q_end = torch.minimum(*critic.q(h_critic, a0_hat))
    assert float(term.detach()) == pytest.approx(float(-2.5 * q_end.mean() / q_end.abs().mean()), rel=1e-5)
    assert all(p.requires_grad for p in critic.q.parameters()), "the critics learn again after the term"


def test_concatenated_datasets_hold_every_pair_in_order_and_a_repeated_part_counts_twice():
    a, b = synthetic_data(n=10, seed=1), synthetic_data(n=4, seed=2)
    mix = D.TransitionData.concatenate([a, b, b])
    assert len(mix) == 18
    np.testing.assert_array_equal(mix.action, np.concatenate([a.action, b.action, b.action]))
    np.testing.assert_array_equal(mix.obs["bev"][10:14], b.obs["bev"])
    np.testing.assert_array_equal(mix.next_obs["lidar"][14:], b.next_obs["lidar"])
    assert mix.success is None and mix.failed_pairs == 0
    marked = dataclasses.replace(b, success=np.array([1, 0, 1, 1]))
    flags = D.TransitionData.concatenate([a, marked]).success
    assert flags.tolist() == [True] * 10 + [True, False, True, True]  # an unmarked part parked throughout
    bare = D.TransitionData(obs=b.obs, action=b.action, mu_rl=b.mu_rl, sigma_rl=b.sigma_rl)
    with pytest.raises(ValueError, match="disagree on 'reward'"):
        D.TransitionData.concatenate([a, bare])
    with pytest.raises(ValueError, match="at least one"):
        D.TransitionData.concatenate([])


def test_a_checkpoint_stores_its_history_in_float32_without_the_series_an_imitation_run_never_fills(
    tmp_path, data, sac
):
    from drip_lite.checkpoints import load_checkpoint, save_checkpoint

    il = D.train("drip_il", data, SMALL, sac=sac, seed=0, progress=False)
    il.save(tmp_path / "il.pt")
    stored = load_checkpoint(tmp_path / "il.pt")["history"]
    assert set(stored) == {"loss_dp"} and stored["loss_dp"].dtype == np.float32  # loss_q etc. were all NaN
    np.testing.assert_allclose(stored["loss_dp"], il.history["loss_dp"], rtol=1e-6)
    rl = D.train("drip_rl", data, SMALL, sac=sac, seed=0, progress=False)
    rl.save(tmp_path / "rl.pt")
    assert set(load_checkpoint(tmp_path / "rl.pt")["history"]) == set(rl.history)  # every series filled
    # a file written before: rewritten with the same weights, config and info, and still a policy
    old = load_checkpoint(tmp_path / "il.pt")
    kind = old.pop("kind")
    old.pop("format")
    old["history"] = {k: np.asarray(v, dtype=np.float64) for k, v in il.history.items()}
    save_checkpoint(tmp_path / "old.pt", kind, old)
    assert D.compact_checkpoint_history(tmp_path / "old.pt") > 0
    again = load_checkpoint(tmp_path / "old.pt")
    assert set(again["history"]) == {"loss_dp"} and again["info"] == old["info"]
    assert all(torch.equal(again["head"][k], old["head"][k]) for k in old["head"])
    obs = first_obs(data, 3)
    policy = D.policy_from_checkpoint(again, "drip_il")
    np.testing.assert_array_equal(
        policy.act(obs, np.random.default_rng(0)), il.policy().act(obs, np.random.default_rng(0))
    )
