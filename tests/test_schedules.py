"""Tests of drip_lite.schedules: each pins down one claim of the paper's Sec. III-B / IV-B."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from drip_lite import schedules as S

K = 100


@pytest.fixture(scope="module")
def abar() -> np.ndarray:
    return S.cosine_alpha_bars(K)


# ---------------------------------------------------------------- schedules
@pytest.mark.parametrize("make", [S.cosine_alpha_bars, S.linear_alpha_bars])
def test_alpha_bar_starts_at_one_and_strictly_decreases(make):
    ab = make(K)
    assert ab.shape == (K + 1,)
    assert ab[0] == 1.0
    assert np.all(np.diff(ab) < 0)
    assert ab[-1] > 0


def test_cosine_schedule_matches_nichol_dhariwal_closed_form():
    # Independent formulation: abar_t = f(t)/f(0) directly, valid wherever the beta clip is inactive.
    s = 0.008
    t = np.arange(K + 1)
    f = np.cos((t / K + s) / (1 + s) * math.pi / 2) ** 2
    expected = f / f[0]
    ab = S.cosine_alpha_bars(K, s=s, max_beta=0.999)
    betas = S.betas_from_alpha_bars(ab)
    assert betas.max() <= 0.999 + 1e-12
    unclipped = np.arange(1, K + 1)[betas < 0.999 - 1e-9]
    np.testing.assert_allclose(ab[unclipped], expected[unclipped], rtol=1e-10, atol=1e-15)
    # the last beta is the one the clip catches (f(K) = cos^2(pi/2) = 0 would make beta_K = 1)
    assert betas[-1] == pytest.approx(0.999)


def test_linear_schedule_has_the_table_one_beta_range_and_is_far_from_noise_at_k_100():
    ab = S.linear_alpha_bars(K, 1e-4, 0.02)
    betas = S.betas_from_alpha_bars(ab)
    assert betas[0] == pytest.approx(1e-4)
    assert betas[-1] == pytest.approx(0.02)
    np.testing.assert_allclose(np.diff(betas), (0.02 - 1e-4) / (K - 1), rtol=1e-9)
    # with only 100 steps this schedule never reaches pure noise: abar_K = exp(-sum beta) ~ 0.37
    assert ab[-1] == pytest.approx(np.prod(1 - np.linspace(1e-4, 0.02, K)))
    assert 0.3 < ab[-1] < 0.4


# ---------------------------------------------------------------- DDIM grid
def test_ddim_grid_of_25_steps_over_100():
    grid = S.ddim_timesteps(100, 25)
    np.testing.assert_array_equal(grid, np.arange(100, -1, -4))
    assert len(grid) - 1 == 25  # model calls


def test_ddim_grid_truncated_at_k_star_20_makes_five_model_calls():
    grid = S.ddim_timesteps(100, 25, start=20)
    np.testing.assert_array_equal(grid, [20, 16, 12, 8, 4, 0])
    assert len(grid) - 1 == 5


@pytest.mark.parametrize("start", [0, 101, -4, 18])
def test_ddim_grid_refuses_a_start_outside_the_grid(start):
    with pytest.raises(ValueError, match="k\\*|grid"):
        S.ddim_timesteps(100, 25, start=start)


def test_ddim_grid_refuses_an_uneven_stride():
    with pytest.raises(ValueError, match="multiple"):
        S.ddim_timesteps(100, 30)


# ---------------------------------------------------------------- k* (Eq. k selection)
def test_k_star_minimises_the_std_gap_over_every_candidate(abar):
    rng = np.random.default_rng(0)
    for sigma in rng.uniform(0.05, 0.99, size=50):
        k_star = S.select_k_star(sigma, abar)
        gaps = np.abs(sigma - np.sqrt(1 - abar[1:]))
        assert gaps[k_star - 1] == pytest.approx(gaps.min())


def test_k_star_on_the_ddim_grid_is_a_grid_point(abar):
    grid = S.ddim_timesteps(K, 25)[:-1]
    for sigma in (0.1, 0.3, 0.5, 0.9):
        assert S.select_k_star(sigma, abar, candidates=grid) in grid


def test_k_star_for_the_std_at_k_20_is_20(abar):
    sigma = math.sqrt(1 - abar[20])
    assert S.select_k_star(sigma, abar) == 20
    assert S.select_k_star(sigma, abar, candidates=S.ddim_timesteps(K, 25)[:-1]) == 20


def test_k_star_matches_the_mean_std_of_a_per_dimension_prior(abar):
    sigma = np.array([[0.2, 0.4], [0.3, 0.3]])
    assert S.select_k_star(sigma, abar) == S.select_k_star(0.3, abar)


@pytest.mark.parametrize("sigma", [0.0, -0.1, np.nan, np.inf, [0.2, -0.2]])
def test_k_star_refuses_a_sigma_that_is_not_positive(abar, sigma):
    with pytest.raises(ValueError, match="sigma"):
        S.select_k_star(sigma, abar)


# ---------------------------------------------------------------- w1, w2 (Eqs. coefficients, coeff schedule)
@pytest.mark.parametrize("k_star", [1, 5, 20, 40, 100])
def test_weights_meet_the_endpoint_conditions(abar, k_star):
    w1, w2 = S.mean_weights(np.array([0, k_star]), k_star, abar)
    np.testing.assert_allclose(w1, [0.0, 1.0], atol=1e-15)  # w1(0) = 0, w1(k*) = 1
    np.testing.assert_allclose(w2, [1.0, 0.0], atol=1e-15)  # w2(0) = 1, w2(k*) = 0


def test_weights_follow_the_accumulated_noise_std(abar):
    k_star = 20
    k = np.arange(K + 1)
    w1, w2 = S.mean_weights(k, k_star, abar)
    expected = np.sqrt((1 - abar[: k_star + 1]) / (1 - abar[k_star]))
    np.testing.assert_allclose(w1[: k_star + 1], expected, rtol=1e-12)
    np.testing.assert_allclose(w2[: k_star + 1], 1 - expected, rtol=1e-12)
    assert np.all(w1[k_star + 1 :] == 1.0) and np.all(w2[k_star + 1 :] == 0.0)
    assert np.all(np.diff(w1) >= 0) and np.all(np.diff(w2) <= 0)  # monotone in k


@pytest.mark.parametrize("k_star", [2, 10, 20, 50, 90])
def test_upper_bound_holds_with_U_equal_one_over_sqrt_one_minus_abar_k_star(abar, k_star):
    k = np.arange(1, K + 1)
    w1, w2 = S.mean_weights(k, k_star, abar)
    U = 1 / math.sqrt(1 - abar[k_star])
    r1 = np.abs(w1 / np.sqrt(1 - abar[k]))
    r2 = np.abs((1 - w2) / np.sqrt(1 - abar[k]))
    assert r1.max() <= U * (1 + 1e-12) and r2.max() <= U * (1 + 1e-12)
    # the bound is attained: for k <= k* the ratio equals U exactly, so no smaller U works
    np.testing.assert_allclose(r1[:k_star], U, rtol=1e-12)


def test_U_is_about_three_at_k_star_K_over_5_under_cosine_but_not_linear():
    k_star = K // 5
    U_cos = 1 / math.sqrt(1 - S.cosine_alpha_bars(K)[k_star])
    U_lin = 1 / math.sqrt(1 - S.linear_alpha_bars(K)[k_star])
    assert 2.7 < U_cos < 3.3, U_cos  # paper: "U ~ 3"
    assert U_lin > 4.5, U_lin  # the Table I beta range at K = 100 gives a much larger U


def test_weights_refuse_k_star_outside_one_to_K(abar):
    for bad in (0, K + 1, -3, 2.5):
        with pytest.raises(ValueError, match="k\\*"):
            S.mean_weights(np.arange(5), bad, abar)


# ---------------------------------------------------------------- mu(k) (Eq. mu final)
def test_prior_aligned_mean_hits_a0_at_zero_and_mu_rl_from_k_star_on(abar):
    rng = np.random.default_rng(1)
    a0 = rng.uniform(-1, 1, (7, 2))
    mu = rng.uniform(-1, 1, (7, 2))
    k_star = 20
    np.testing.assert_allclose(S.prior_aligned_mean(a0, mu, 0, k_star, abar), a0)
    for k in (k_star, k_star + 1, K):
        np.testing.assert_allclose(S.prior_aligned_mean(a0, mu, k, k_star, abar), mu)
    # Eq. (mean bcs): E[a^(k*)] = sqrt(abar_k*) mu(k*) = sqrt(abar_k*) mu_RL
    np.testing.assert_allclose(
        math.sqrt(abar[k_star]) * S.prior_aligned_mean(a0, mu, k_star, k_star, abar),
        math.sqrt(abar[k_star]) * mu,
    )


def test_prior_aligned_mean_is_the_w_blend_per_sample(abar):
    rng = np.random.default_rng(2)
    a0, mu = rng.normal(size=(50, 2)), rng.normal(size=(50, 2))
    k = rng.integers(0, K + 1, 50)
    w1, w2 = S.mean_weights(k, 20, abar)
    out = S.prior_aligned_mean(a0, mu, k, 20, abar)
    for i in range(50):
        np.testing.assert_allclose(out[i], w1[i] * mu[i] + w2[i] * a0[i], rtol=1e-12)


def test_mismatched_shapes_are_refused_with_a_message(abar):
    with pytest.raises(ValueError, match="broadcast"):
        S.prior_aligned_mean(np.zeros((4, 2)), np.zeros((3, 2)), 5, 20, abar)
    with pytest.raises(ValueError, match="k has shape"):
        S.prior_aligned_mean(np.zeros((4, 2)), np.zeros((4, 2)), np.arange(3), 20, abar)
    with pytest.raises(ValueError, match="eps has shape"):
        S.prior_aligned_sample(np.zeros((4, 2)), np.zeros((4, 2)), 5, 20, abar, np.zeros((4, 3)))


# ------------------------------------------------- (a^(k), eps') (Eqs. modified forward, new loss)
def test_noisy_action_equals_standard_form_with_the_shifted_noise_target(abar):
    rng = np.random.default_rng(3)
    n = 1000
    a0, mu, eps = rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, 2)), rng.normal(size=(n, 2))
    k = rng.integers(1, K + 1, n)
    a_k, eps_t = S.prior_aligned_sample(a0, mu, k, 20, abar, eps)
    sq = np.sqrt(abar[k])[:, None]
    sq1 = np.sqrt(1 - abar[k])[:, None]
    # a^(k) = sqrt(abar) a0 + sqrt(1 - abar) eps'
    np.testing.assert_allclose(a_k, sq * a0 + sq1 * eps_t, atol=1e-12)
    # and it is Eq. (modified forward) with mu(k) of Eq. (mu final)
    np.testing.assert_allclose(a_k, sq * S.prior_aligned_mean(a0, mu, k, 20, abar) + sq1 * eps, atol=1e-12)
    # eps' written as in Eq. (new loss)
    mu_k = S.prior_aligned_mean(a0, mu, k, 20, abar)
    np.testing.assert_allclose(
        eps_t, eps + np.sqrt(abar[k] / (1 - abar[k]))[:, None] * (mu_k - a0), atol=1e-9
    )


def test_noise_target_shift_is_bounded_by_U_times_the_action_gap(abar):
    k_star = 20
    U = 1 / math.sqrt(1 - abar[k_star])
    rng = np.random.default_rng(4)
    a0, mu = rng.uniform(-1, 1, (500, 2)), rng.uniform(-1, 1, (500, 2))
    k = rng.integers(1, k_star + 1, 500)
    _, eps_t = S.prior_aligned_sample(a0, mu, k, k_star, abar, np.zeros_like(a0))
    gap = np.linalg.norm(mu - a0, axis=-1)
    assert np.all(np.linalg.norm(eps_t, axis=-1) <= U * gap + 1e-12)


def test_marginal_at_k_star_has_mean_sqrt_abar_mu_rl_and_the_diffusion_std(abar):
    # Monte-Carlo: one a0 per sample drawn from a spread-out data set; at k* the aligned process forgets a0.
    k_star = 20
    rng = np.random.default_rng(5)
    n = 200_000
    a0 = rng.uniform(-1, 1, (n, 2))
    mu = np.array([0.3, -0.6])
    a_k, _ = S.prior_aligned_sample(a0, mu, np.full(n, k_star), k_star, abar, rng.normal(size=(n, 2)))
    se = math.sqrt(1 - abar[k_star]) / math.sqrt(n)
    np.testing.assert_allclose(a_k.mean(0), math.sqrt(abar[k_star]) * mu, atol=5 * se)
    np.testing.assert_allclose(a_k.std(0), math.sqrt(1 - abar[k_star]), rtol=0.01)
    # standard diffusion at the same k keeps a0's spread: std^2 = abar * Var(a0) + (1 - abar)
    std_forward = S.forward_coefficients(abar)
    s_k = std_forward[k_star, 0] * a0 + std_forward[k_star, 2] * rng.normal(size=(n, 2))
    assert s_k.std(0).min() > math.sqrt(1 - abar[k_star]) * 1.5


def test_sample_refuses_k_zero(abar):
    with pytest.raises(ValueError, match="k must lie in 1"):
        S.prior_aligned_sample(
            np.zeros((2, 2)), np.zeros((2, 2)), np.array([0, 3]), 20, abar, np.zeros((2, 2))
        )


def test_standard_table_is_the_plain_forward_process(abar):
    t = S.forward_coefficients(abar)
    np.testing.assert_allclose(t[:, 0], np.sqrt(abar))
    np.testing.assert_allclose(t[:, 2], np.sqrt(1 - abar))
    assert np.all(t[:, 1] == 0) and np.all(t[:, 3] == 0)


def test_torch_twin_agrees_with_numpy(abar):
    rng = np.random.default_rng(6)
    n = 256
    a0, mu, eps = rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, 2)), rng.normal(size=(n, 2))
    k = rng.integers(1, K + 1, n)
    for k_star in (20, None):
        table = S.forward_coefficients(abar, k_star)
        a_t, e_t = S.prior_aligned_sample_torch(
            torch.tensor(a0), torch.tensor(mu), torch.tensor(k), torch.tensor(table), torch.tensor(eps)
        )
        if k_star is None:
            a_np, e_np = np.sqrt(abar[k])[:, None] * a0 + np.sqrt(1 - abar[k])[:, None] * eps, eps
        else:
            a_np, e_np = S.prior_aligned_sample(a0, mu, k, k_star, abar, eps)
        np.testing.assert_allclose(a_t.numpy(), a_np, atol=1e-12)
        np.testing.assert_allclose(e_t.numpy(), e_np, atol=1e-12)


# ---------------------------------------------------------------- DDIM (Eqs. ddim 1, ddim 2)
@pytest.mark.parametrize("k_star", [4, 20, 40])
def test_truncated_ddim_chain_with_the_oracle_noise_returns_a0_exactly(abar, k_star):
    rng = np.random.default_rng(7)
    a0, mu = rng.uniform(-1, 1, (64, 2)), rng.uniform(-1, 1, (64, 2))
    eps = rng.normal(size=(64, 2))
    a_start, _ = S.prior_aligned_sample(a0, mu, np.full(64, k_star), k_star, abar, eps)

    def oracle(
        a, k
    ):  # eps' for the current a^(k) and the known a0: a^(k) = sqrt(abar) a0 + sqrt(1-abar) eps'
        return (a - math.sqrt(abar[k]) * a0) / math.sqrt(1 - abar[k])

    out = S.ddim_sample(oracle, a_start, S.ddim_timesteps(K, 25, start=k_star), abar)
    np.testing.assert_allclose(out, a0, atol=1e-10)


def test_ddim_step_is_eq_ddim_1_then_ddim_2(abar):
    a, e = np.array([[0.3, -0.2]]), np.array([[0.5, 1.5]])
    k, kp = 20, 16
    a0_hat = (a - math.sqrt(1 - abar[k]) * e) / math.sqrt(abar[k])
    expected = math.sqrt(abar[kp]) * a0_hat + math.sqrt(1 - abar[kp]) * e
    np.testing.assert_allclose(S.ddim_step(a, e, k, kp, abar), expected, rtol=1e-12)


def test_ddim_step_works_on_torch_tensors(abar):
    a, e = np.random.default_rng(8).normal(size=(2, 5, 2))
    out_t = S.ddim_step(torch.tensor(a), torch.tensor(e), 20, 16, abar)
    np.testing.assert_allclose(out_t.numpy(), S.ddim_step(a, e, 20, 16, abar), atol=1e-12)


def test_ddim_step_refuses_a_step_that_does_not_go_down(abar):
    with pytest.raises(ValueError, match="k_prev"):
        S.ddim_step(np.zeros(2), np.zeros(2), 16, 20, abar)


def test_aligned_start_differs_from_the_alg2_start(abar):
    mean, std = S.aligned_start_moments(np.array([0.5, -0.5]), 20, abar)
    np.testing.assert_allclose(mean, math.sqrt(abar[20]) * np.array([0.5, -0.5]))
    assert std == pytest.approx(math.sqrt(1 - abar[20]))
    assert not np.allclose(mean, [0.5, -0.5])


# ---------------------------------------------------------------- DDIM with a0_hat clipped to a box
def test_ddim_step_clip_bounds_the_predicted_a0_before_eq_ddim_2(abar):
    a, e = np.array([[0.3, -0.2], [0.1, 0.0]]), np.array([[5.0, -5.0], [0.0, 0.0]])
    k, kp = 40, 36
    a0_hat = (a - math.sqrt(1 - abar[k]) * e) / math.sqrt(abar[k])
    assert np.abs(a0_hat[0]).min() > 1  # the first row leaves the box, the second stays inside
    expected = math.sqrt(abar[kp]) * np.clip(a0_hat, -1, 1) + math.sqrt(1 - abar[kp]) * e
    for clip in (1.0, (-1.0, 1.0), (np.array([-1.0, -1.0]), np.array([1.0, 1.0]))):
        np.testing.assert_allclose(S.ddim_step(a, e, k, kp, abar, clip=clip), expected, rtol=1e-12)
    # the row whose a0_hat lies inside the box is untouched by the clip
    np.testing.assert_allclose(S.ddim_step(a, e, k, kp, abar, clip=1.0)[1], S.ddim_step(a, e, k, kp, abar)[1])


def test_ddim_step_clip_takes_per_dimension_bounds(abar):
    a, e = np.array([[0.0, 0.0]]), np.array([[-3.0, -3.0]])  # a0_hat far positive in both dims
    out = S.ddim_step(a, e, 20, 0, abar, clip=(np.array([-1.0, -0.5]), np.array([1.0, 0.25])))
    np.testing.assert_allclose(out, [[1.0, 0.25]])  # at k_prev = 0 the step returns a0_hat itself


def test_ddim_clip_is_off_by_default_and_the_clipped_chain_ends_in_the_box(abar):
    rng = np.random.default_rng(9)
    a_start = rng.normal(size=(256, 2))

    def wild(a, k):  # a poor eps_theta whose a0_hat leaves the box at k = K
        return 0.3 * np.ones_like(a)

    grid = S.ddim_timesteps(K, 25)
    free = S.ddim_sample(wild, a_start, grid, abar)
    clipped = S.ddim_sample(wild, a_start, grid, abar, clip=(-1, 1))
    assert np.abs(free).max() > 1
    assert np.abs(clipped).max() <= 1
    np.testing.assert_allclose(free, S.ddim_sample(wild, a_start, grid, abar, clip=None))


def test_ddim_clip_on_torch_matches_numpy_and_passes_gradients(abar):
    a, e = np.random.default_rng(10).normal(scale=3.0, size=(2, 7, 2))
    bounds = (np.array([-1.0, -0.5]), np.array([1.0, 0.5]))
    a_t, e_t = torch.tensor(a), torch.tensor(e, requires_grad=True)
    out_t = S.ddim_step(a_t, e_t, 60, 56, abar, clip=bounds)
    np.testing.assert_allclose(
        out_t.detach().numpy(), S.ddim_step(a, e, 60, 56, abar, clip=bounds), atol=1e-12
    )
    out_t.sum().backward()
    assert e_t.grad is not None and torch.isfinite(e_t.grad).all()
    out_s = S.ddim_step(a_t, e_t, 60, 56, abar, clip=1.0)
    np.testing.assert_allclose(out_s.detach().numpy(), S.ddim_step(a, e, 60, 56, abar, clip=1.0), atol=1e-12)


@pytest.mark.parametrize("clip", [(1.0, -1.0), (0.0, 0.0), float("nan"), (1.0, 2.0, 3.0), "box"])
def test_ddim_refuses_clip_bounds_that_are_not_an_ordered_pair(abar, clip):
    with pytest.raises(ValueError, match="clip"):
        S.ddim_step(np.zeros((1, 2)), np.zeros((1, 2)), 20, 16, abar, clip=clip)
    with pytest.raises(ValueError, match="clip"):
        S.ddim_sample(lambda a, k: a, np.zeros((1, 2)), S.ddim_timesteps(K, 25, start=20), abar, clip=clip)
