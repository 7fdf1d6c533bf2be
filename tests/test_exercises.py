"""Tests of drip_lite.exercises: every checker accepts the reference solution and rejects plausible
wrong answers with a message that names the case; the reference solutions agree with the library."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from drip_lite import exercises as E
from drip_lite import reeds_shepp as RS
from drip_lite import schedules as S
from drip_lite.exercises import checkers as C
from drip_lite.exercises import solutions as R

AB = S.cosine_alpha_bars(100)


def rejects(check, *fns, case: str | None = None) -> str:
    """Run ``check(*fns)``, expect ExerciseFailed, and return its message."""
    with pytest.raises(C.ExerciseFailed) as info:
        check(*fns)
    msg = str(info.value)
    for part in ("input:", "expected:", "got:", "hint:"):
        assert part in msg, msg
    if case is not None:
        assert case in msg, msg
    return msg


# ---------------------------------------------------------------- the reference passes every checker
@pytest.mark.parametrize(
    "check, fns",
    [
        (C.check_mean_weights, (R.mean_weights, R.prior_aligned_mean, R.upper_bound)),
        (C.check_eps_target_and_ddim_step, (R.eps_target, R.ddim_step)),
        (C.check_k_star_and_grid, (R.select_k_star, R.truncated_grid)),
        (C.check_truncated_ddim, (R.truncated_ddim,)),
        (C.check_csc_words, (R.lsl, R.lsr, R.csc_length)),
        (C.check_trajectory_metrics, (R.trajectory_metrics,)),
        (C.check_prior_aligned_training_step, (R.training_pair, R.drip_loss)),
        (C.check_dql_value_term, (R.td_target, R.value_term)),
        (C.check_paired_difference, (R.paired_difference,)),
        (C.check_squashed_moments, (R.squashed_moments,)),
    ],
)
def test_every_checker_accepts_the_reference_and_says_what_it_verified(check, fns, capsys):
    assert check(*fns) is True
    out = capsys.readouterr().out
    assert "checks passed. Verified:" in out and "✗" not in out


def test_a_blank_is_reported_as_a_blank_not_as_a_library_traceback(capsys):
    def mean_weights(k, k_star, alpha_bars):
        raise NotImplementedError("exercise: w1, w2 of Eq. (25) (coeff schedule)")

    with pytest.raises(C.ExerciseFailed, match="still a blank") as info:
        C.check_mean_weights(mean_weights)
    assert info.value.__cause__ is None and info.value.__suppress_context__
    assert "Eq. (25)" in str(info.value) and capsys.readouterr().out == ""


# ---------------------------------------------------------------- how a failure is reported
def test_a_failure_is_shown_once_by_the_exception_and_not_printed_as_well(capsys):
    """A notebook shows stdout and then the traceback: the message must appear in one of them only."""
    with pytest.raises(C.ExerciseFailed) as info:
        C.check_mean_weights(_w_no_sqrt)
    out = capsys.readouterr().out
    assert out == "" and str(info.value).count("✗") == 1 and str(info.value).count("hint:") == 1


def test_the_hint_names_the_mistake_detected_not_a_list_of_candidates():
    msg = rejects(C.check_k_star_and_grid, _k_variance, case="sigma between two grid points")
    assert "matches variances" in msg and "position" not in msg and "candidates you are given" not in msg
    msg = rejects(C.check_k_star_and_grid, _k_index, case="sigma equal to the noise std at k = 20")
    assert "position of k*" in msg and "variances" not in msg
    msg = rejects(C.check_mean_weights, _w_no_sqrt, case="every k, w1")
    assert "square root is missing" in msg and "upside down" not in msg
    # above k* swapped weights and the standard table give the same pair; the checker tells them apart
    msg = rejects(C.check_prior_aligned_training_step, _pair_weights_swapped, case="k above k*: a^(k)")
    assert "swapped" in msg and "standard" not in msg and " -- or: " not in msg, msg
    msg = rejects(C.check_prior_aligned_training_step, _pair_standard_table, case="k above k*: a^(k)")
    assert "standard" in msg and "swapped" not in msg, msg


def test_integer_arrays_are_shown_as_integers():
    msg = rejects(C.check_k_star_and_grid, R.select_k_star, lambda K, n, ks: np.arange(ks, -1, -1))
    assert "expected: [20 16 12  8  4  0] (shape (6,))" in msg, msg
    assert "got:      [20 19 18 ...  2  1  0] (shape (21,))" in msg, msg
    assert C._show(np.array([3, 4])) == "[3 4] (shape (2,))" and C._show(np.int64(7)) == "7"
    assert C._show(np.array([0.5, 2.0])) == "[0.5 2. ] (shape (2,))"


def test_a_crash_in_the_students_code_names_the_case_and_keeps_the_cause():
    def mean_weights(k, k_star, alpha_bars):
        return np.asarray(k) + "x", None  # a TypeError inside the student's function

    with pytest.raises(C.ExerciseFailed, match="endpoint k = 0") as info:
        C.check_mean_weights(mean_weights)
    assert isinstance(info.value.__cause__, TypeError)


@pytest.mark.parametrize(
    "name",
    [
        "mean_weights",
        "eps_target",
        "truncated_ddim",
        "csc_length",
        "lsr",
        "training_pair",
        "drip_loss",
        "td_target",
        "value_term",
        "paired_difference",
        "squashed_moments",
    ],
)
def test_feedback_never_prints_the_solution_code(name, capsys):
    def wrong(*args, **kwargs):
        return 0.123

    wrong.__name__ = name
    check = {
        "mean_weights": C.check_mean_weights,
        "eps_target": C.check_eps_target_and_ddim_step,
        "truncated_ddim": C.check_truncated_ddim,
        "csc_length": lambda f: C.check_csc_words(R.lsl, R.lsr, f),
        "lsr": lambda f: C.check_csc_words(R.lsl, f),
        "training_pair": C.check_prior_aligned_training_step,
        "drip_loss": lambda f: C.check_prior_aligned_training_step(R.training_pair, f),
        "td_target": C.check_dql_value_term,
        "value_term": lambda f: C.check_dql_value_term(R.td_target, f),
        "paired_difference": C.check_paired_difference,
        "squashed_moments": C.check_squashed_moments,
    }[name]
    with pytest.raises(C.ExerciseFailed) as info:
        check(wrong)
    out = capsys.readouterr().out + str(info.value)  # what a notebook shows: stdout, then the message
    body = [ln.strip() for ln in inspect.getsource(getattr(R, name)).splitlines()[1:]]
    code_lines = [ln for ln in body if len(ln) > 25 and not ln.startswith(('"', "#"))]
    assert code_lines and not any(ln in out for ln in code_lines)


# ---------------------------------------------------------------- ex01: plausible wrong answers
def _w_swapped(k, ks, ab):
    w1, w2 = R.mean_weights(k, ks, ab)
    return w2, w1


def _w_no_sqrt(k, ks, ab):
    k = np.asarray(k)
    r = (1 - ab[k]) / (1 - ab[ks])
    return np.where(k <= ks, r, 1.0), np.where(k <= ks, 1 - r, 0.0)


def _w_off_by_one(k, ks, ab):
    k = np.asarray(k)
    r = np.sqrt((1 - ab[np.maximum(k - 1, 0)]) / (1 - ab[ks]))
    return np.where(k <= ks, r, 1.0), np.where(k <= ks, 1 - r, 0.0)


def _w_no_branch(k, ks, ab):
    r = np.sqrt((1 - ab[np.asarray(k)]) / (1 - ab[ks]))
    return r, 1 - r


def _w_scalar_only(k, ks, ab):
    if np.ndim(k) > 1:
        return R.mean_weights(np.ravel(k), ks, ab)  # loses the shape
    return R.mean_weights(k, ks, ab)


@pytest.mark.parametrize(
    "wrong, case",
    [
        (_w_swapped, "endpoint k = 0"),
        (_w_off_by_one, "endpoint k = k*"),
        (_w_no_branch, "just above k*"),
        (_w_no_sqrt, "every k"),
        (_w_scalar_only, "broadcasting"),
    ],
)
def test_mean_weights_checker_rejects_plausible_wrong_answers(wrong, case):
    rejects(C.check_mean_weights, wrong, case=case)


def test_mean_weights_checker_rejects_a_swapped_mu_and_a_wrong_bound():
    def mu_swapped(a0, mu, k, ks, ab):
        w1, w2 = R.mean_weights(k, ks, ab)
        return w2[..., None] * mu + w1[..., None] * a0

    rejects(C.check_mean_weights, R.mean_weights, mu_swapped, None, case="mu(0) = a0")
    rejects(C.check_mean_weights, R.mean_weights, None, lambda ks, ab: 1 / (1 - ab[ks]), case="U")
    rejects(C.check_mean_weights, R.mean_weights, None, lambda ks, ab: math.sqrt(1 - ab[ks]), case="U")


# ---------------------------------------------------------------- ex02
def _eps_no_sqrt(a0, mu, eps, k, ks, ab):
    mu_k = R.prior_aligned_mean(a0, mu, k, ks, ab)
    return eps + (ab[k] / (1 - ab[k]))[:, None] * (mu_k - a0)


def _eps_mu_rl(a0, mu, eps, k, ks, ab):  # forgets the time-variant mean
    return eps + np.sqrt(ab[k] / (1 - ab[k]))[:, None] * (mu - a0)


def _eps_sign(a0, mu, eps, k, ks, ab):
    mu_k = R.prior_aligned_mean(a0, mu, k, ks, ab)
    return eps + np.sqrt(ab[k] / (1 - ab[k]))[:, None] * (a0 - mu_k)


@pytest.mark.parametrize(
    "wrong, case", [(_eps_no_sqrt, "k above k*"), (_eps_mu_rl, "k = 1"), (_eps_sign, "k above k*")]
)
def test_eps_target_checker_rejects_plausible_wrong_answers(wrong, case):
    rejects(C.check_eps_target_and_ddim_step, wrong, case=case)


def _ddim_off_by_one(a, e, k, kp, ab):  # steps to k - 1 whatever the grid says
    return R.ddim_step(a, e, k, k - 1, ab)


def _ddim_no_sqrt(a, e, k, kp, ab):
    a0 = (a - (1 - ab[k]) * e) / ab[k]
    return ab[kp] * a0 + (1 - ab[kp]) * e


@pytest.mark.parametrize(
    "wrong, case", [(_ddim_off_by_one, "one grid step"), (_ddim_no_sqrt, "one grid step")]
)
def test_ddim_step_checker_rejects_plausible_wrong_answers(wrong, case):
    rejects(C.check_eps_target_and_ddim_step, R.eps_target, wrong, case=case)


# ---------------------------------------------------------------- ex03
def _k_index(sigma, ab, cand=None):  # returns the position in candidates, not k
    ks = np.arange(1, ab.size) if cand is None else np.sort(np.asarray(cand))
    return int(np.argmin(np.abs(sigma - np.sqrt(1 - ab[ks]))))


def _k_variance(sigma, ab, cand=None):
    ks = np.arange(1, ab.size) if cand is None else np.sort(np.asarray(cand))
    return int(ks[np.argmin(np.abs(sigma**2 - (1 - ab[ks])))])


def _k_ignores_candidates(sigma, ab, cand=None):
    return R.select_k_star(sigma, ab, None)


def _k_off_by_one(sigma, ab, cand=None):
    return R.select_k_star(sigma, ab, cand) - 1


@pytest.mark.parametrize(
    "wrong, case",
    [
        (_k_index, "sigma equal to the noise std at k = 20"),
        (_k_variance, "sigma between two grid points"),
        (_k_ignores_candidates, "the toy prior, sigma = 0.3"),
        (_k_off_by_one, "sigma equal to the noise std at k = 20"),
    ],
)
def test_k_star_checker_rejects_plausible_wrong_answers(wrong, case):
    rejects(C.check_k_star_and_grid, wrong, case=case)


@pytest.mark.parametrize(
    "wrong, case, says",
    [
        (lambda K, n, ks: np.arange(K, -1, -(K // n)), "the paper's k* = 20", "full grid"),  # not truncated
        (lambda K, n, ks: np.arange(ks, -1, -1), "the paper's k* = 20", "every k"),
        (lambda K, n, ks: np.arange(ks, 0, -(K // n)), "the paper's k* = 20", "ends at 0"),  # no final 0
        (
            lambda K, n, ks: np.arange(ks - K // n, -1, -(K // n)),
            "the paper's k* = 20",
            "starts at k* itself",
        ),
        (
            lambda K, n, ks: np.arange(ks, -1, -(K // n)),
            "k* off the grid",
            "raise ValueError",
        ),  # no ValueError
    ],
)
def test_truncated_grid_checker_rejects_plausible_wrong_answers(wrong, case, says):
    msg = rejects(C.check_k_star_and_grid, R.select_k_star, wrong, case=case)
    assert says in msg, msg


# ---------------------------------------------------------------- ex04
def _loop(eps_model, a, k_star, ab, n_steps=25, clip=None, *, grid=None, use_prev=False, clip_output=False):
    K = ab.size - 1
    grid = S.ddim_timesteps(K, n_steps, start=k_star) if grid is None else grid
    for k, kp in zip(grid[:-1], grid[1:], strict=True):
        e = eps_model(a, int(kp if use_prev and kp > 0 else k))
        a0 = (a - math.sqrt(1 - ab[k]) * e) / math.sqrt(ab[k])
        if clip is not None and not clip_output:
            a0 = np.clip(a0, *clip)
        a = math.sqrt(ab[kp]) * a0 + math.sqrt(1 - ab[kp]) * e
        if clip is not None and clip_output:
            a = np.clip(a, *clip)
    return a


@pytest.mark.parametrize(
    "wrong, case",
    [
        (
            lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, n, clip, grid=S.ddim_timesteps(100, n)),
            "k* = 20",
        ),
        (lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, n, None), "k* = K with the clip"),
        (lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, n, clip, use_prev=True), "model calls"),
        (
            lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, n, clip, clip_output=True),
            "with the clip",
        ),
        (lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, 25, clip), "50-step grid"),
    ],
)
def test_truncated_ddim_checker_rejects_plausible_wrong_answers(wrong, case):
    rejects(C.check_truncated_ddim, wrong, case=case)


# ---------------------------------------------------------------- ex05
def _lsl_no_wrap(x, y, phi):
    xi, eta = x - math.sin(phi), y - 1 + math.cos(phi)
    t = math.atan2(eta, xi)
    v = phi - t  # not wrapped
    return (t, math.hypot(xi, eta), v) if t >= 0 and v >= 0 else None


def _lsr_wrong_sign(x, y, phi):
    xi, eta = x + math.sin(phi), y - 1 - math.cos(phi)
    rho2 = xi * xi + eta * eta
    u = math.sqrt(rho2 + 4)  # outer instead of inner tangent
    t = R._wrap(math.atan2(eta, xi) + math.atan2(2, u))
    v = R._wrap(t - phi)
    return (t, u, v) if t >= 0 and v >= 0 else None


def _csc_forward_only(start, goal, radius):
    x0, y0, th = start
    dx, dy = goal[0] - x0, goal[1] - y0
    x, y = (math.cos(th) * dx + math.sin(th) * dy) / radius, (-math.sin(th) * dx + math.cos(th) * dy) / radius
    phi = R._wrap(goal[2] - th)
    best = math.inf
    for word in (R.lsl, R.lsr):
        for mirror in (False, True):
            arcs = word(x, -y if mirror else y, -phi if mirror else phi)
            if arcs is not None:
                best = min(best, sum(arcs))
    return best * radius


def _csc_unscaled(start, goal, radius):
    return R.csc_length(start, goal, 1.0) * 1.0


@pytest.mark.parametrize(
    "fns, case",
    [
        ((_lsl_no_wrap,), "lsl: "),
        ((R.lsl, _lsr_wrong_sign), "lsr: "),
        ((R.lsl, R.lsr, _csc_forward_only), "pose pair"),
        ((R.lsl, R.lsr, _csc_unscaled), "pose pair"),
    ],
)
def test_csc_checker_rejects_plausible_wrong_answers(fns, case):
    rejects(C.check_csc_words, *fns, case=case)


# ---------------------------------------------------------------- ex06
def _metrics_zero_is_a_gear(steps, expansion=()):
    moves = list(steps) + [s for _, s in expansion]
    signs = np.sign(moves)
    return float(np.abs(moves).sum()), int(np.sum(signs[1:] != signs[:-1]))


def _metrics_no_expansion(steps, expansion=()):
    return R.trajectory_metrics(steps, ())


def _metrics_signed_length(steps, expansion=()):
    length, shifts = R.trajectory_metrics(steps, expansion)
    return float(sum(steps) + sum(s for _, s in expansion)), shifts


def _metrics_separately(steps, expansion=()):  # misses the shift between the last step and the expansion
    la, sa = R.trajectory_metrics(steps, ())
    lb, sb = R.trajectory_metrics((), expansion)
    return la + lb, sa + sb


@pytest.mark.parametrize(
    "wrong, case",
    [
        (_metrics_zero_is_a_gear, "standing still"),
        (_metrics_no_expansion, "expansion only"),
        (_metrics_signed_length, "one reversal"),
        (_metrics_separately, "steps then expansion"),
    ],
)
def test_trajectory_metrics_checker_rejects_plausible_wrong_answers(wrong, case):
    rejects(C.check_trajectory_metrics, wrong, case=case)


# ---------------------------------------------------------------- ex07
def _col(x, like):
    return torch.as_tensor(x, dtype=like.dtype)[:, None]


def _pair_from_table(a0, mu, k, eps, ks, ab, aligned=True):
    table = torch.as_tensor(S.forward_coefficients(ab, ks if aligned else None), dtype=torch.float32)
    return S.prior_aligned_sample_torch(a0, mu, k, table, eps)


def _pair_standard_table(a0, mu, k, eps, ks, ab):  # the library's table built without k*
    return _pair_from_table(a0, mu, k, eps, ks, ab, aligned=False)


def _pair_weights_swapped(a0, mu, k, eps, ks, ab):
    w1, w2 = S.mean_weights(k.numpy(), ks, ab)
    abk = ab[k.numpy()]
    mu_k = _col(w2, a0) * mu + _col(w1, a0) * a0
    a_k = _col(np.sqrt(abk), a0) * mu_k + _col(np.sqrt(1 - abk), a0) * eps
    return a_k, eps + _col(np.sqrt(abk / (1 - abk)), a0) * (mu_k - a0)


def _pair_target_eps(a0, mu, k, eps, ks, ab):
    a_k, _ = R.training_pair(a0, mu, k, eps, ks, ab)
    return a_k, eps


def _pair_off_by_one(a0, mu, k, eps, ks, ab):  # abar and the weights read at k - 1
    return R.training_pair(a0, mu, k - 1, eps, ks, ab)


def _pair_float64(a0, mu, k, eps, ks, ab):  # float64 coefficients promote the result
    abk = torch.as_tensor(ab[k.numpy()])[:, None]
    w1, w2 = (torch.as_tensor(w)[:, None] for w in S.mean_weights(k.numpy(), ks, ab))
    mu_k = w1 * mu + w2 * a0
    return abk.sqrt() * mu_k + (1 - abk).sqrt() * eps, eps + (abk / (1 - abk)).sqrt() * (mu_k - a0)


def _pair_in_place(a0, mu, k, eps, ks, ab):
    a_k, eps_target = R.training_pair(a0, mu, k, eps, ks, ab)
    eps += 0.0 * eps_target + 1.0  # writes into the caller's noise
    return a_k, eps_target


@pytest.mark.parametrize(
    "wrong, case, says",
    [
        (_pair_standard_table, "k above k*: a^(k)", "standard"),
        (_pair_weights_swapped, "k above k*: a^(k)", "swapped"),
        (_pair_target_eps, "k above k*: eps'", "the target is eps"),
        (_pair_off_by_one, "k above k*: a^(k)", "step k - 1"),
        (_pair_float64, "k above k*", "dtype"),
        (_pair_in_place, "k above k*", "in place"),
    ],
)
def test_training_pair_checker_rejects_plausible_wrong_answers_and_names_the_mistake(wrong, case, says):
    msg = rejects(C.check_prior_aligned_training_step, wrong, case=case)
    assert says in msg, msg


def test_training_pair_checker_catches_swapped_weights_below_k_star_too():
    """Above k* and at k* swapped weights give the standard pair; below k* the checker names the swap."""

    def swapped_below_only(a0, mu, k, eps, ks, ab):
        right, wrong = R.training_pair(a0, mu, k, eps, ks, ab), _pair_weights_swapped(a0, mu, k, eps, ks, ab)
        below = (k < ks)[:, None]
        return tuple(torch.where(below, w, r) for r, w in zip(right, wrong, strict=True))

    msg = rejects(C.check_prior_aligned_training_step, swapped_below_only, case="k below k*: a^(k)")
    assert "swapped" in msg and "standard" not in msg, msg


def _loss_standard_pair(eps_theta, a0, mu, k, eps, ks, ab):
    a_k, target = _pair_standard_table(a0, mu, k, eps, ks, ab)
    return F.mse_loss(eps_theta(a_k, k), target)


def _loss_target_eps(eps_theta, a0, mu, k, eps, ks, ab):
    a_k, _ = R.training_pair(a0, mu, k, eps, ks, ab)
    return F.mse_loss(eps_theta(a_k, k), eps)


def _loss_summed_over_dims(eps_theta, a0, mu, k, eps, ks, ab):
    a_k, target = R.training_pair(a0, mu, k, eps, ks, ab)
    return ((target - eps_theta(a_k, k)) ** 2).sum(-1).mean()


def _loss_detached(eps_theta, a0, mu, k, eps, ks, ab):
    return torch.tensor(R.drip_loss(eps_theta, a0, mu, k, eps, ks, ab).item())


def _loss_k_off_by_one(eps_theta, a0, mu, k, eps, ks, ab):
    a_k, target = R.training_pair(a0, mu, k, eps, ks, ab)
    return F.mse_loss(eps_theta(a_k, k - 1), target)


@pytest.mark.parametrize(
    "wrong, case, says",
    [
        (_loss_standard_pair, "L_DP on a batch of 64, mixed k", "standard pair"),
        (_loss_target_eps, "L_DP on a batch of 64, mixed k", "not eps"),
        (_loss_summed_over_dims, "L_DP on a batch of 64, mixed k", "not their sum"),
        (_loss_detached, "the loss keeps the graph", "no .item()"),
        (_loss_k_off_by_one, "eps_theta's k", "the k you built"),
    ],
)
def test_drip_loss_checker_rejects_plausible_wrong_answers_and_names_the_mistake(wrong, case, says):
    msg = rejects(C.check_prior_aligned_training_step, R.training_pair, wrong, case=case)
    assert says in msg, msg


# ---------------------------------------------------------------- ex08
def _y_no_done(r, d, q1, q2, gamma):
    return r + gamma * torch.min(q1, q2)


def _y_done_not_inverted(r, d, q1, q2, gamma):
    return r + gamma * d * torch.min(q1, q2)


def _y_no_discount(r, d, q1, q2, gamma):
    return r + (1 - d) * torch.min(q1, q2)


def _y_max(r, d, q1, q2, gamma):
    return r + gamma * (1 - d) * torch.max(q1, q2)


def _y_mean(r, d, q1, q2, gamma):
    return r + gamma * (1 - d) * (q1 + q2) / 2


def _y_with_graph(r, d, q1, q2, gamma):  # right values, but the target keeps the target critics' graph
    return r + gamma * (1 - d) * torch.min(q1, q2)


@pytest.mark.parametrize(
    "wrong, case, says",
    [
        (_y_no_done, "a terminal transition", "(1 - done)"),
        (_y_done_not_inverted, "a non-terminal transition", "the mask is (1 - done)"),
        (_y_no_discount, "a non-terminal transition", "discount the next value"),
        (_y_max, "the twin critics disagree", "take their min"),
        (_y_mean, "the twin critics disagree", "not their mean"),
        (_y_with_graph, "the target is a constant", "torch.no_grad()"),
    ],
)
def test_td_target_checker_rejects_plausible_wrong_answers_and_names_the_mistake(wrong, case, says):
    msg = rejects(C.check_dql_value_term, wrong, case=case)
    assert says in msg, msg


def _v_unnormalised(q1, q2, lam):
    return -lam * torch.min(q1, q2).mean()


def _v_sign(q1, q2, lam):
    return -R.value_term(q1, q2, lam)


def _v_not_detached(q1, q2, lam):
    q = torch.min(q1, q2)
    return -lam * q.mean() / q.abs().mean().clamp_min(1e-8)


def _v_not_clamped(q1, q2, lam):
    q = torch.min(q1, q2)
    return -lam * q.mean() / q.abs().mean().detach()


def _v_abs_of_mean(q1, q2, lam):
    q = torch.min(q1, q2)
    return -lam * q.mean() / q.mean().abs().detach()


def _v_mean_of_twins(q1, q2, lam):
    return R.value_term((q1 + q2) / 2, (q1 + q2) / 2, lam)


def _v_item(q1, q2, lam):
    return torch.tensor(R.value_term(q1, q2, lam).item())


@pytest.mark.parametrize(
    "wrong, case, says",
    [
        (_v_unnormalised, "one transition", "mean |Q-tilde|"),
        (_v_sign, "one transition", "not +lambda Q"),
        (_v_not_detached, "one transition: the gradient with respect to the action", ".detach() it"),
        (_v_not_clamped, "every Q is zero", "clamp the normaliser"),
        (_v_abs_of_mean, "the twin critics disagree", "not by |mean Q|"),
        (_v_mean_of_twins, "one transition: the gradient with respect to the action", "not their mean"),
        (_v_item, "one transition: the term keeps the graph", "no .item()"),
    ],
)
def test_value_term_checker_rejects_plausible_wrong_answers_and_names_the_mistake(wrong, case, says):
    msg = rejects(C.check_dql_value_term, R.td_target, wrong, case=case)
    assert says in msg, msg


# ---------------------------------------------------------------- ex09
def _bootstrap(success_a, success_b, n_boot=2000, seed=0, *, unit="scene", paired=True, seeds=True, q=None):
    """A paired-difference bootstrap with one choice made wrongly (the library's order of draws otherwise)."""
    a, b = np.asarray(success_a, float), np.asarray(success_b, float)
    if unit == "scene":
        a, b = a.mean(-1), b.mean(-1)
    else:  # episodes: scenes and trials flattened
        a, b = a.reshape(len(a), -1), b.reshape(len(b), -1)
    rng = np.random.default_rng(seed)
    n = a.shape[1]
    out = np.empty(n_boot)
    for i in range(n_boot):
        ca = rng.integers(0, n, n)
        cb = ca if paired else rng.integers(0, n, n)
        sa = rng.integers(0, len(a), len(a)) if seeds else np.arange(len(a))
        sb = rng.integers(0, len(b), len(b)) if seeds else np.arange(len(b))
        out[i] = a[sa][:, ca].mean() - b[sb][:, cb].mean()
    lo, hi = np.quantile(out, [0.025, 0.975] if q is None else q)
    return float(a.mean() - b.mean()), float(lo), float(hi)


def _bootstrap_vectorised(success_a, success_b, n_boot=2000, seed=0):  # right, but the draws in another order
    a, b = np.asarray(success_a, float).mean(-1), np.asarray(success_b, float).mean(-1)
    rng = np.random.default_rng(seed)
    c = rng.integers(0, a.shape[1], (n_boot, a.shape[1]))
    sa, sb = rng.integers(0, len(a), (n_boot, len(a))), rng.integers(0, len(b), (n_boot, len(b)))
    out = [a[i][:, j].mean() - b[k][:, j].mean() for i, j, k in zip(sa, c, sb, strict=True)]
    return float(a.mean() - b.mean()), *(float(x) for x in np.quantile(out, [0.025, 0.975]))


@pytest.mark.parametrize(
    "wrong, case, says",
    [
        (
            lambda a, b, n_boot=2000, seed=0: _bootstrap(a, b, n_boot, seed, paired=False),
            "one method against itself",
            "paired",
        ),
        (
            lambda a, b, n_boot=2000, seed=0: _bootstrap(a, b, n_boot, seed, unit="episode"),
            "a constant gap on every scene",
            "resamples episodes",
        ),
        (
            lambda a, b, n_boot=2000, seed=0: _bootstrap(a, b, n_boot, seed, seeds=False),
            "seeds that disagree, scenes alike",
            "seeds are not resampled",
        ),
        (
            lambda a, b, n_boot=2000, seed=0: _bootstrap(a, b, n_boot, seed, q=[0.05, 0.95]),
            "seeds that disagree, scenes alike",
            "90 % interval",
        ),
        (
            lambda a, b, n_boot=2000, seed=0: _bootstrap(a, b, n_boot, seed, q=[0.00025, 0.00975]),
            "seeds that disagree, scenes alike",
            "np.percentile takes percents",
        ),
        (
            lambda a, b, n_boot=2000, seed=0: R.paired_difference(a, b),
            "another seed and n_boot",
            "you are given",
        ),
        (_bootstrap_vectorised, "3 seeds against 3, 60 scenes", "up to Monte-Carlo error"),
    ],
)
def test_paired_difference_checker_rejects_plausible_wrong_answers_and_names_the_mistake(wrong, case, says):
    msg = rejects(C.check_paired_difference, wrong, case=case)
    assert says in msg, msg


# ---------------------------------------------------------------- ex10
def _moments_tanh_of_mean(m, log_s):
    return np.tanh(m), R.squashed_moments(m, log_s)[1]


def _moments_sigma_is_s(m, log_s):
    return R.squashed_moments(m, log_s)[0], np.exp(log_s)


def _moments_delta_method(m, log_s):
    return R.squashed_moments(m, log_s)[0], np.exp(log_s) * (1 - np.tanh(m) ** 2)


def _moments_physicists_nodes(m, log_s):  # hermgauss used as if it were for N(0, 1)
    x, w = np.polynomial.hermite.hermgauss(32)
    t = np.tanh(np.asarray(m)[..., None] + np.exp(log_s)[..., None] * x)
    mu = (t * w).sum(-1) / w.sum()
    return mu, np.sqrt(((t - mu[..., None]) ** 2 * w).sum(-1) / w.sum())


def _moments_variance(m, log_s):
    mu, sigma = R.squashed_moments(m, log_s)
    return mu, sigma**2


def _moments_eight_nodes(m, log_s):
    return R.squashed_moments(m, log_s, n_nodes=8)


def _moments_sampled(m, log_s):
    z = np.random.default_rng(0).standard_normal(20_000)
    t = np.tanh(np.asarray(m)[..., None] + np.exp(log_s)[..., None] * z)
    return t.mean(-1), t.std(-1)


@pytest.mark.parametrize(
    "wrong, case, says",
    [
        (_moments_tanh_of_mean, "unit width, off centre: mu_RL", "not tanh of the mean"),
        (_moments_sigma_is_s, "unit width, at the centre: sigma_RL", "not s"),
        (_moments_delta_method, "unit width, at the centre: sigma_RL", "delta method"),
        (_moments_physicists_nodes, "narrow, at the centre: sigma_RL", "hermgauss"),
        (_moments_variance, "narrow, at the centre: sigma_RL", "variance"),
        (_moments_eight_nodes, "unit width, at the centre: sigma_RL", "too few quadrature nodes"),
        (_moments_sampled, "narrow, at the centre: mu_RL", "Monte Carlo"),
    ],
)
def test_squashed_moments_checker_rejects_plausible_wrong_answers_and_names_the_mistake(wrong, case, says):
    msg = rejects(C.check_squashed_moments, wrong, case=case)
    assert says in msg, msg


def test_squashed_moments_checker_accepts_a_finer_quadrature_than_the_librarys():
    assert C.check_squashed_moments(lambda m, log_s: R.squashed_moments(m, log_s, n_nodes=150))


# ------------------------------------------------ the reference solutions agree with the library
def test_reference_weights_mean_and_target_equal_the_library():
    rng = np.random.default_rng(0)
    k = rng.integers(1, 101, 300)
    a0, mu, eps = rng.uniform(-1, 1, (300, 2)), rng.uniform(-1, 1, 2), rng.normal(size=(300, 2))
    for ks in (4, 20, 60):
        for got, want in zip(R.mean_weights(k, ks, AB), S.mean_weights(k, ks, AB), strict=True):
            np.testing.assert_allclose(got, want, atol=1e-14)
        np.testing.assert_allclose(
            R.prior_aligned_mean(a0, mu, k, ks, AB), S.prior_aligned_mean(a0, mu, k, ks, AB), atol=1e-14
        )
        _, eps_lib = S.prior_aligned_sample(a0, mu, k, ks, AB, eps)
        np.testing.assert_allclose(R.eps_target(a0, mu, eps, k, ks, AB), eps_lib, atol=1e-9)
        table = S.forward_coefficients(AB, ks)
        assert R.upper_bound(ks, AB) == pytest.approx(
            table[1 : ks + 1, 3].max() / math.sqrt(AB[1]), rel=1e-12
        )


def test_reference_grid_k_star_and_loop_equal_the_library():
    grid = S.ddim_timesteps(100, 25)[:-1]
    for sigma in (0.05, 0.2, 0.3, 0.77):
        assert R.select_k_star(sigma, AB, grid) == S.select_k_star(sigma, AB, grid)
        assert R.select_k_star(sigma, AB) == S.select_k_star(sigma, AB)
    for ks in (4, 20, 100):
        np.testing.assert_array_equal(R.truncated_grid(100, 25, ks), S.ddim_timesteps(100, 25, start=ks))
    a = np.random.default_rng(1).normal(size=(32, 2))

    def eps_model(x, k):
        return np.sin(3 * x + k / 50)

    for clip in (None, (-1.0, 1.0)):
        got = R.truncated_ddim(eps_model, a, 100, AB, 25, clip)
        want = S.ddim_sample(eps_model, a, S.ddim_timesteps(100, 25), AB, clip=clip)
        np.testing.assert_allclose(got, want, atol=1e-12)
    a_k, e = np.random.default_rng(2).normal(size=(2, 8, 2))
    np.testing.assert_allclose(R.ddim_step(a_k, e, 20, 8, AB), S.ddim_step(a_k, e, 20, 8, AB), atol=1e-14)


def test_reference_csc_length_is_the_librarys_shortest_csc_word():
    rng = np.random.default_rng(5)
    starts = np.column_stack([rng.uniform(-5, 5, 200), rng.uniform(-5, 5, 200), rng.uniform(-3, 3, 200)])
    goals = np.column_stack([rng.uniform(-15, 15, 200), rng.uniform(-15, 15, 200), rng.uniform(-3, 3, 200)])
    radius = 4.81
    segs, kinds, valid = RS.candidates(starts, goals, radius)
    s_idx = RS.KINDS.index("S")
    csc = np.array(
        [k[1] == s_idx and k[0] != s_idx and k[2] != s_idx and k[3] == k[4] == s_idx for k in kinds]
    )
    assert csc.sum() == 8  # LSL, LSR, RSR, RSL, each forward and in reverse
    lengths = np.where(valid & csc, np.abs(segs).sum(-1), np.inf).min(-1)
    got = np.array([R.csc_length(s, g, radius) for s, g in zip(starts, goals, strict=True)])
    np.testing.assert_allclose(got, lengths, rtol=1e-9, atol=1e-9)


def test_reference_metrics_match_the_environment_count_on_a_planned_episode():
    from drip_lite.env import gear_changes_of

    steps = np.array([1.0, -0.4, 0.0, -1.2])
    segs = np.array([[-2.0, 0.0, 3.0, 0.0, 0.0]])
    length, shifts = R.trajectory_metrics(steps, [("L", -2.0), ("S", 0.0), ("R", 3.0)])
    assert length == pytest.approx(np.abs(steps).sum() + 5.0)
    assert shifts == 1 + int(gear_changes_of(segs, -1)[0])  # 1.0 -> -0.4, then -1.2 -> +3.0


def test_reference_training_pair_and_loss_equal_the_library():
    from drip_lite import diffusion as D
    from drip_lite.nets import EncoderConfig

    gen = torch.Generator().manual_seed(0)
    B, ks = 256, 20
    a0, mu, eps = (torch.randn(B, 2, generator=gen) for _ in range(3))
    k = torch.randint(1, 101, (B,), generator=gen)
    a_k, target = R.training_pair(a0, mu, k, eps, ks, AB)
    a_np, t_np = S.prior_aligned_sample(
        a0.double().numpy(), mu.double().numpy(), k.numpy(), ks, AB, eps.double()
    )
    np.testing.assert_allclose(a_k.double().numpy(), a_np, atol=1e-5)
    np.testing.assert_allclose(target.double().numpy(), t_np, atol=1e-5)
    torch.manual_seed(0)
    config = D.DiffusionConfig(hidden=32, head_layers=2, time_embedding_dim=8)
    model = D.DiffusionModel("drip_il", config, EncoderConfig(use_bev=False, latent_dim=16), ks)
    h = torch.randn(B, 16, generator=gen)
    got = R.drip_loss(lambda a, kk: model.eps(a, kk, h), a0, mu, k, eps, ks, AB)
    assert got.item() == pytest.approx(D.dp_loss(model, h, a0, mu, k, eps).item(), rel=1e-5)


# ---------------------------------------------------------------- DRIP_SOLUTIONS
def test_fill_blank_swaps_in_the_reference_only_with_drip_solutions_1(monkeypatch, capsys):
    def mean_weights(k, k_star, alpha_bars):
        raise NotImplementedError("exercise: ...")

    monkeypatch.delenv("DRIP_SOLUTIONS", raising=False)
    assert E.fill_blank(mean_weights) is mean_weights
    monkeypatch.setenv("DRIP_SOLUTIONS", "1")
    assert E.fill_blank(mean_weights) is R.mean_weights
    assert "reference solution" in capsys.readouterr().out
    monkeypatch.setenv("DRIP_SOLUTIONS", "yes")
    with pytest.raises(ValueError, match="DRIP_SOLUTIONS"):
        E.fill_blank(mean_weights)


def test_fill_blank_refuses_a_function_without_a_reference(monkeypatch):
    monkeypatch.setenv("DRIP_SOLUTIONS", "1")

    def my_helper():
        pass

    with pytest.raises(ValueError, match="my_helper"):
        E.fill_blank(my_helper)


def test_reference_squashed_moments_equal_the_library_and_an_independent_integration():
    from drip_lite.nets import squashed_moments

    rng = np.random.default_rng(3)
    m, log_s = rng.uniform(-4, 4, (200, 2)), rng.uniform(-5, 1, (200, 2))
    for got, want in zip(R.squashed_moments(m, log_s), squashed_moments(m, log_s), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-6)  # the library's floor: sigma >= 1e-6
    got_t = squashed_moments(torch.as_tensor(m), torch.as_tensor(log_s))
    np.testing.assert_allclose(got_t[0].numpy(), R.squashed_moments(m, log_s)[0], atol=1e-12)
    for mm, ls in ((0.3, -1.0), (1.0, 0.0), (2.0, -3.0)):  # where 32 nodes are exact (log_s <= 0)
        want = C._tanh_moments_on_a_grid(mm, math.exp(ls))
        np.testing.assert_allclose(
            np.ravel(R.squashed_moments(np.array([mm]), np.array([ls]))), want, atol=2e-5
        )


def test_reference_value_term_equals_the_librarys_on_its_networks_and_chain():
    from drip_lite import diffusion as D
    from drip_lite.nets import EncoderConfig

    torch.manual_seed(0)
    enc = EncoderConfig(use_bev=False, latent_dim=16)
    config = D.DiffusionConfig(hidden=32, head_layers=2, time_embedding_dim=8)
    model = D.DiffusionModel("drip_rl", config, enc, 20)
    critic = D.Critic(enc, hidden=32)
    h, h_critic, a_start = torch.randn(64, 16), torch.randn(64, 16), torch.randn(64, 2)
    steps = D.chain_steps(S.ddim_timesteps(100, 25, start=20), model.alpha_bars)
    term, a0_hat = D.q_value_term(model, critic, h_critic, h, a_start, steps, lam=2.5)
    assert R.value_term(*critic.q(h_critic, a0_hat), 2.5).item() == pytest.approx(term.item(), rel=1e-6)


def test_reference_td_target_is_the_target_of_the_librarys_critic_step():
    gen = torch.Generator().manual_seed(1)
    r, q1, q2 = (torch.randn(128, generator=gen) for _ in range(3))
    d = (torch.rand(128, generator=gen) < 0.2).float()
    y = R.td_target(r, d, q1, q2, 0.98)
    np.testing.assert_allclose(y.numpy(), C._library_td_target(r, d, q1, q2, 0.98).numpy(), atol=1e-5)
    np.testing.assert_allclose(y[d == 1].numpy(), r[d == 1].numpy())


def test_reference_paired_difference_equals_the_library_on_the_shipped_results():
    from drip_lite import report
    from drip_lite.files import REPO_ROOT

    docs, refs = report.load_results(REPO_ROOT / "data" / "results")
    drip_il, sac = report.by_run(docs, "headline", "drip_il"), report.reference_rows(refs)["SAC"]
    assert len(drip_il) == 3

    def outcomes(ds):
        frac = np.array([d["per_scene"] for d in ds])
        return C._outcomes(frac, ds[0]["trials"])

    got = R.paired_difference(outcomes(drip_il), outcomes(sac), n_boot=500, seed=4)
    assert got == report.paired_difference(drip_il, sac, "overall", n_boot=500, seed=4)


# ---------------------------------------------------------------- one hint, for the mistake made
@pytest.mark.parametrize(
    "check, fns, case, says",
    [
        (C.check_eps_target_and_ddim_step, (_eps_no_sqrt,), "k above k*", "the square root is missing"),
        (C.check_eps_target_and_ddim_step, (_eps_sign,), "k above k*", "the sign is flipped"),
        (C.check_eps_target_and_ddim_step, (_eps_mu_rl,), "k = 1", "not mu_RL"),
        (
            C.check_eps_target_and_ddim_step,
            (R.eps_target, _ddim_off_by_one),
            "one grid step",
            "steps to k - 1",
        ),
        (C.check_eps_target_and_ddim_step, (R.eps_target, _ddim_no_sqrt), "one grid step", "square roots"),
        (
            C.check_truncated_ddim,
            (
                lambda m, a, ks, ab, n=25, clip=None: _loop(
                    m, a, ks, ab, n, clip, grid=S.ddim_timesteps(100, n)
                ),
            ),
            "model calls",
            "not at K",
        ),
        (
            C.check_truncated_ddim,
            (lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, n, clip, use_prev=True),),
            "model calls",
            "not at k_prev",
        ),
        (
            C.check_truncated_ddim,
            (lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, 25, clip),),
            "50-step grid: model calls",
            "do not hard-code 4",
        ),
        (
            C.check_truncated_ddim,
            (lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, n, None),),
            "k* = K with the clip",
            "the clip is missing",
        ),
        (
            C.check_truncated_ddim,
            (lambda m, a, ks, ab, n=25, clip=None: _loop(m, a, ks, ab, n, clip, clip_output=True),),
            "k* = K with the clip",
            "this clips a^(k_prev)",
        ),
        (C.check_csc_words, (R.lsl, R.lsr, _csc_forward_only), "pose pair", "try the timeflip too"),
        (C.check_csc_words, (R.lsl, R.lsr, _csc_unscaled), "pose pair", "multiply the length by R"),
    ],
)
def test_the_hint_names_the_slip_of_ex02_ex04_and_ex05(check, fns, case, says):
    msg = rejects(check, *fns, case=case)
    assert says in msg, msg
