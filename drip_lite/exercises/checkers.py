"""Checkers of the exercise notebooks, one function per exercise (notebooks/exercises/README.md).

Each checker calls the student's functions on the cases that matter (endpoints, k above k*,
broadcasting, skipped grids, reverse gear, ...), in an order where the simplest failure shows first.
On the first failing case it raises :class:`ExerciseFailed` whose message (shown once, by the traceback,
never also printed) names the case, its input, the expected and the obtained value and one hint: the
hint of the mistake it recognised when the answer equals a known wrong answer (``known=`` of
:meth:`_Checker.expect`), else the case's own. Integer arrays are shown as integers. The solution code
itself is never shown. On success it prints what it verified and returns True. Expected values come from
:mod:`drip_lite.exercises.solutions`, which tests/test_exercises.py checks against the library.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from drip_lite import reeds_shepp as RS
from drip_lite import schedules as S
from drip_lite.env import gear_changes_of
from drip_lite.exercises import solutions as ref


class ExerciseFailed(AssertionError):
    """A checker found a case where the student's function is wrong; the message names the case."""


def _show(x: Any) -> str:
    """A short printable form of a value (arrays summarised, floats to 6 significant digits, integer and
    boolean arrays as integers and booleans)."""
    if isinstance(x, np.ndarray) or (isinstance(x, (list, tuple)) and x and not isinstance(x[0], str)):
        try:
            arr = np.asarray(x)
            if arr.dtype.kind not in "biu":
                arr = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            return repr(x)
        body = np.array2string(arr, precision=6, threshold=12, edgeitems=3, max_line_width=100)
        return f"{body} (shape {arr.shape})" if arr.ndim else body
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    if isinstance(x, np.integer):
        return str(int(x))
    return repr(x)


def _entry(x: Any) -> str:
    """One array entry as text: an integer as an integer, anything else to 6 significant digits."""
    return str(int(x)) if isinstance(x, (int, np.integer)) else f"{float(x):.6g}"


def _mismatch(got: Any, expected: Any, atol: float = 1e-9, rtol: float = 1e-7) -> str | None:
    """None if ``got`` matches ``expected`` (shape and values), else what differs, in words."""
    try:
        g = np.asarray(got, dtype=np.float64)
    except (TypeError, ValueError):
        return f"got {got!r}, which is not a number or an array of numbers"
    e = np.asarray(expected, dtype=np.float64)
    if g.shape != e.shape:
        return f"shape {g.shape}, expected shape {e.shape}"
    both_inf = np.isinf(g) & np.isinf(e) & (np.sign(g) == np.sign(e))
    bad = ~(both_inf | np.isclose(g, e, atol=atol, rtol=rtol))
    if not bad.any():
        return None
    if g.ndim == 0:
        return f"{_show(got if np.ndim(got) == 0 else float(g))}, expected {_show(expected)}"
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    g_raw, e_raw = np.asarray(got), np.asarray(expected)
    g_i = g_raw[idx] if g_raw.dtype.kind in "iu" else g[idx]
    e_i = e_raw[idx] if e_raw.dtype.kind in "iu" else e[idx]
    return (
        f"{int(bad.sum())} of {bad.size} entries differ; first at index {idx}: {_entry(g_i)} vs {_entry(e_i)}"
    )


class _Checker:
    """Runs one exercise's cases and reports the first failure."""

    def __init__(self, exercise: str):
        self.exercise = exercise
        self.verified: list[str] = []

    def fail(self, case: str, inputs: str, expected: Any, got: Any, hint: str, cause=None):
        msg = (
            f"✗ {self.exercise}: case '{case}' failed\n"
            f"    input:    {inputs}\n"
            f"    expected: {expected if isinstance(expected, str) else _show(expected)}\n"
            f"    got:      {got if isinstance(got, str) else _show(got)}\n"
            f"    hint:     {hint}"
        )
        raise ExerciseFailed(msg) from cause  # shown once, by the traceback (not printed as well)

    def call(self, fn: Callable, case: str, inputs: str, *args, **kwargs):
        """``fn(*args, **kwargs)``; a blank or an exception becomes a failure that names the case."""
        name = getattr(fn, "__name__", "the function")
        try:
            return fn(*args, **kwargs)
        except NotImplementedError as err:
            if str(err).startswith("exercise:"):
                msg = f"✗ {self.exercise}: {name} is still a blank ({err}); fill it in and run the cell again"
                raise ExerciseFailed(msg) from None
            self.fail(case, inputs, "a result", f"NotImplementedError: {err}", "finish the function", err)
        except ExerciseFailed:
            raise
        except Exception as err:  # noqa: BLE001 - any student error is reported with its case
            self.fail(
                case,
                inputs,
                "a result",
                f"{type(err).__name__}: {err}",
                "the traceback above this message points at the failing line of your function",
                err,
            )

    def expect(
        self,
        case: str,
        inputs: str,
        got: Any,
        expected: Any,
        hint: str,
        atol=1e-9,
        rtol=1e-7,
        known: Sequence[tuple[Any, str]] = (),
    ):
        """Fail unless ``got`` matches ``expected``. ``known``: (wrong value, hint) pairs of recognised
        mistakes, most specific first; the hint of the first one that ``got`` equals replaces ``hint``."""
        problem = _mismatch(got, expected, atol=atol, rtol=rtol)
        if problem is not None:
            hint = _recognised(got, known, atol, rtol) or hint
            self.fail(case, inputs, expected, f"{_show(got)}  ({problem})", hint)

    def ok(self, what: str):
        self.verified.append(what)

    def done(self) -> bool:
        lines = "\n".join(f"    - {v}" for v in self.verified)
        print(f"✓ {self.exercise}: all {len(self.verified)} checks passed. Verified:\n{lines}")
        return True


def _recognised(got: Any, known: Sequence[tuple[Any, str]], atol: float, rtol: float) -> str | None:
    """The hint of the first known wrong value that ``got`` equals, or None: one hint, never a list."""
    for value, hint in known:
        with np.errstate(all="ignore"):
            if _mismatch(got, value, atol=atol, rtol=rtol) is None:
                return hint
    return None


def _pair(result: Any, checker: _Checker, case: str, inputs: str, what: str) -> tuple[Any, Any]:
    try:
        a, b = result
    except (TypeError, ValueError):
        checker.fail(case, inputs, f"a pair {what}", _show(result), f"return a tuple {what}")
    return a, b


def _exercise(check: Callable[..., bool]) -> Callable[..., bool]:
    """Re-raise a checker's failure from one short frame, so that a student sees the message (and the
    traceback of their own code, when it crashed) rather than the checker's internals."""

    @functools.wraps(check)
    def wrapper(*args, **kwargs) -> bool:
        __tracebackhide__ = True  # noqa: F841 - honoured by pytest and IPython
        try:
            return check(*args, **kwargs)
        except ExerciseFailed as err:
            failure = err
        raise ExerciseFailed(str(failure)) from failure.__cause__

    return wrapper


COSINE = S.cosine_alpha_bars(100)
LINEAR = S.linear_alpha_bars(100, 1e-4, 0.02)


# ----------------------------------------------------------------------------------------------
# ex01: w1, w2 (Eq. (25)), mu(k) (Eq. (26)), the endpoint conditions (Eq. (20)) and U (Eq. (24))
# ----------------------------------------------------------------------------------------------
@_exercise
def check_mean_weights(
    mean_weights: Callable, prior_aligned_mean: Callable | None = None, upper_bound: Callable | None = None
) -> bool:
    """Exercise 01. ``mean_weights(k, k_star, alpha_bars) -> (w1, w2)``; optionally
    ``prior_aligned_mean(a0, mu_rl, k, k_star, alpha_bars) -> mu_k`` and
    ``upper_bound(k_star, alpha_bars) -> U`` (pass None to check the first part alone)."""
    c = _Checker("check_mean_weights (ex01)")
    setups = [("cosine K = 100", COSINE, 20), ("cosine K = 100", COSINE, 8), ("linear K = 100", LINEAR, 40)]
    for sched, ab, ks in setups:
        for k, (e1, e2), case, hint in (
            (
                0,
                (0.0, 1.0),
                "endpoint k = 0",
                "Eq. (20): at k = 0 the mean is the clean action, w1(0) = 0, w2(0) = 1",
            ),
            (ks, (1.0, 0.0), "endpoint k = k*", "Eq. (20): w1(k*) = 1; is your k indexing abar off by one?"),
        ):
            inputs = f"k = {k}, k_star = {ks}, alpha_bars = {sched}"
            w1, w2 = _pair(c.call(mean_weights, case, inputs, k, ks, ab), c, case, inputs, "(w1, w2)")
            c.expect(case, inputs, np.asarray([w1, w2], dtype=float).ravel(), [e1, e2], hint)
    c.ok("endpoint conditions of Eq. (20) (coefficients) at k = 0 and k = k*, for k* = 8, 20, 40")

    for sched, ab, ks in setups:
        for k, case, hint in (
            (ks + 1, "just above k*", "Eq. (25) has a second branch: for k > k*, w1 = 1 and w2 = 0"),
            (100, "k = K", "for k > k* the mean is mu_RL alone: w1 = 1, w2 = 0"),
        ):
            inputs = f"k = {k}, k_star = {ks}, alpha_bars = {sched}"
            w1, w2 = _pair(c.call(mean_weights, case, inputs, k, ks, ab), c, case, inputs, "(w1, w2)")
            c.expect(case, inputs, np.asarray([w1, w2], dtype=float).ravel(), [1.0, 0.0], hint)
    c.ok("the branch k > k* (w1 = 1, w2 = 0)")

    for sched, ab, ks in setups:
        k = np.arange(101)
        inputs = f"k = [0, 1, ..., 100], k_star = {ks}, alpha_bars = {sched}"
        w1, w2 = _pair(c.call(mean_weights, "every k", inputs, k, ks, ab), c, "every k", inputs, "(w1, w2)")
        e1, e2 = ref.mean_weights(k, ks, ab)
        with np.errstate(divide="ignore", invalid="ignore"):
            known_w1 = [
                (
                    np.where(k <= ks, (1 - ab[k]) / (1 - ab[ks]), 1.0),
                    "the square root is missing: w1 = sqrt((1 - abar_k) / (1 - abar_k*))",
                ),
                (
                    np.where(k <= ks, np.sqrt((1 - ab[ks]) / (1 - ab[k])), 1.0),
                    "the ratio is upside down: 1 - abar_k on top, 1 - abar_k* below",
                ),
                (
                    np.where(k <= ks, np.sqrt(ab[k] / ab[ks]), 1.0),
                    "abar where 1 - abar belongs: w1 = sqrt((1 - abar_k) / (1 - abar_k*))",
                ),
            ]
        c.expect(
            "every k, w1",
            inputs,
            w1,
            e1,
            "w1 = sqrt((1 - abar_k) / (1 - abar_k*)) for k <= k*",
            known=known_w1,
        )
        c.expect(
            "every k, w2",
            inputs,
            w2,
            e2,
            "w2 = 1 - w1 for k <= k* and 0 beyond",
            known=[(np.where(k <= ks, e1, 0.0), "w2 is w1 here: w2 = 1 - w1")],
        )
    c.ok("w1(k), w2(k) of Eq. (25) (coeff schedule) at every k = 0..100, cosine and linear schedules")

    k = np.array([[0, 4, 8, 12], [16, 20, 24, 100], [1, 2, 3, 5]])
    inputs = f"k of shape {k.shape}, k_star = 20, cosine"
    w1, w2 = _pair(
        c.call(mean_weights, "broadcasting", inputs, k, 20, COSINE), c, "broadcasting", inputs, "(w1, w2)"
    )
    e1, e2 = ref.mean_weights(k, 20, COSINE)
    hint = "use numpy operations on the whole array k (np.where instead of an if on k)"
    c.expect("broadcasting, w1", inputs, w1, e1, hint)
    c.expect("broadcasting, w2", inputs, w2, e2, hint)
    c.ok("an array k of any shape gives w1, w2 of that shape")

    if prior_aligned_mean is not None:
        rng = np.random.default_rng(0)
        a0 = rng.uniform(-1, 1, (6, 2))
        mu = np.array([0.3, -0.6])
        for k, expect_what, case, hint in (
            (np.zeros(6, int), a0, "mu(0) = a0", "Eq. (18): at k = 0 the mean is the clean action a0"),
            (
                np.full(6, 20),
                np.broadcast_to(mu, (6, 2)),
                "mu(k*) = mu_RL",
                "Eq. (18): at k* the mean is mu_RL",
            ),
            (
                np.full(6, 60),
                np.broadcast_to(mu, (6, 2)),
                "mu(k > k*) = mu_RL",
                "beyond k*, w1 = 1 and w2 = 0",
            ),
            (np.array([0, 1, 5, 12, 19, 20]), None, "mixed k", "mu(k) = w1(k) mu_RL + w2(k) a0, Eq. (19)"),
        ):
            inputs = f"a0 of shape (6, 2), mu_rl = {mu.tolist()}, k = {k.tolist()}, k_star = 20, cosine"
            got = c.call(prior_aligned_mean, case, inputs, a0, mu, k, 20, COSINE)
            expected = ref.prior_aligned_mean(a0, mu, k, 20, COSINE) if expect_what is None else expect_what
            c.expect(
                case,
                inputs,
                got,
                expected,
                hint + " (give w1, w2 a trailing axis, w[..., None], so they scale whole actions)",
            )
        c.ok("mu(k) of Eq. (26) (mu final): mu(0) = a0, mu(k >= k*) = mu_RL, per-sample k, mu_RL broadcast")

    if upper_bound is not None:
        for sched, ab, ks in setups:
            inputs = f"k_star = {ks}, alpha_bars = {sched}"
            got = c.call(upper_bound, "U", inputs, ks, ab)
            w1, _ = ref.mean_weights(np.arange(1, ks + 1), ks, ab)
            worst = float(np.max(w1 / np.sqrt(1 - ab[1 : ks + 1])))
            c.expect(
                "U",
                inputs,
                got,
                ref.upper_bound(ks, ab),
                "U is the largest |w1(k)| / sqrt(1 - abar_k) over k <= k*; where is it reached?",
            )
            c.expect("U is attained", inputs, got, worst, "U must equal max_k |w1| / sqrt(1 - abar_k)")
        got = float(upper_bound(20, COSINE))
        if not 2.7 < got < 3.3:
            c.fail("the paper's U ~ 3", "k_star = 20 = K/5, cosine", "about 3", got, "see Sec. IV-B")
        c.ok("U = max |w1| / sqrt(1 - abar_k) of Eq. (24) (upper bound), ~3 at k* = K/5 under cosine")
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex02: the eps' target (Eq. (22)) and the DDIM step (Eqs. (12), (13)) with the oracle
# ----------------------------------------------------------------------------------------------
@_exercise
def check_eps_target_and_ddim_step(eps_target: Callable, ddim_step: Callable | None = None) -> bool:
    """Exercise 02. ``eps_target(a0, mu_rl, eps, k, k_star, alpha_bars) -> eps'`` (Eq. (22)) and
    ``ddim_step(a_k, eps_pred, k, k_prev, alpha_bars) -> a^(k_prev)`` (Eqs. (12), (13))."""
    c = _Checker("check_eps_target_and_ddim_step (ex02)")
    rng = np.random.default_rng(1)
    a0, eps = rng.uniform(-1, 1, (5, 2)), rng.normal(size=(5, 2))
    mu = np.array([0.4, -0.2])
    for k, case, hint in (
        (60, "k above k*", "for k > k*, mu(k) = mu_RL, so eps' = eps + sqrt(abar/(1-abar)) (mu_RL - a0)"),
        (
            20,
            "k = k*",
            "check the factor sqrt(abar_k / (1 - abar_k)): both abar at the same k, under one root",
        ),
        (1, "k = 1", "at small k use mu(k) (not mu_RL): mu(k) - a0 = w1(k) (mu_RL - a0)"),
        (
            7,
            "k inside (0, k*)",
            "eps' = eps + sqrt(abar_k/(1-abar_k)) (mu(k) - a0); mind the sign of mu(k) - a0",
        ),
    ):
        kk = np.full(5, k)
        inputs = (
            f"a0, eps of shape (5, 2), mu_rl = {mu.tolist()}, k = {k} for every sample, k_star = 20, cosine"
        )
        got = c.call(eps_target, case, inputs, a0, mu, eps, kk, 20, COSINE)
        mu_k = ref.prior_aligned_mean(a0, mu, kk, 20, COSINE)
        ratio = (COSINE[kk] / (1 - COSINE[kk]))[:, None]
        known = [
            (
                eps + ratio * (mu_k - a0),
                "the square root is missing: the factor is sqrt(abar_k / (1 - abar_k))",
            ),
            (eps + np.sqrt(ratio) * (a0 - mu_k), "the sign is flipped: the shift is + factor (mu(k) - a0)"),
            (
                eps + np.sqrt(ratio) * (mu - a0),
                "use mu(k) of Eq. (26), not mu_RL: mu(k) - a0 = w1(k) (mu_RL - a0)",
            ),
            (eps, "eps' is not eps: add the shift sqrt(abar_k / (1 - abar_k)) (mu(k) - a0)"),
        ]
        c.expect(case, inputs, got, ref.eps_target(a0, mu, eps, kk, 20, COSINE), hint, known=known)
    c.ok("eps' of Eq. (22) (new loss) at k = 1, 7, k* = 20 and above k*")

    n = 400
    a0, eps = rng.uniform(-1, 1, (n, 2)), rng.normal(size=(n, 2))
    kk = rng.integers(1, 101, n)
    inputs = "400 random (a0, eps), k ~ U{1..100} per sample, k_star = 20, cosine"
    got = c.call(eps_target, "identity", inputs, a0, mu, eps, kk, 20, COSINE)
    a_k, _ = S.prior_aligned_sample(a0, mu, kk, 20, COSINE, eps)  # Eq. (16), the library
    standard = np.sqrt(COSINE[kk])[:, None] * a0 + np.sqrt(1 - COSINE[kk])[:, None] * np.asarray(got)
    c.expect(
        "identity a^(k) = sqrt(abar) a0 + sqrt(1 - abar) eps'",
        inputs,
        standard,
        a_k,
        "eps' is defined so that the aligned a^(k) of Eq. (16) has the standard form of Eq. (8)",
        atol=1e-9,
    )
    c.ok("per-sample k, and the identity a^(k) = sqrt(abar_k) a0 + sqrt(1 - abar_k) eps' (Eq. (21))")

    if ddim_step is not None:
        a, e = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
        for k, kp, case, hint in (
            (20, 16, "one grid step 20 -> 16", "a0_hat = (a - sqrt(1-abar_k) eps) / sqrt(abar_k), Eq. (12)"),
            (20, 8, "a skipped grid 20 -> 8", "the step goes to k_prev, which need not be k - 1"),
            (12, 0, "last step 12 -> 0", "at k_prev = 0 (abar_0 = 1) the step returns a0_hat itself"),
            (
                100,
                96,
                "first step of DP 100 -> 96",
                "Eq. (13): sqrt(abar_prev) a0_hat + sqrt(1 - abar_prev) eps",
            ),
        ):
            inputs = f"a_k, eps_pred of shape (4, 2), k = {k}, k_prev = {kp}, cosine"
            got = c.call(ddim_step, case, inputs, a, e, k, kp, COSINE)
            ab = COSINE
            known = [
                (ref.ddim_step(a, e, k, k - 1, ab), "this steps to k - 1: step to the k_prev you are given"),
                (
                    ab[kp] * (a - (1 - ab[k]) * e) / ab[k] + (1 - ab[kp]) * e,
                    "the square roots are missing: Eqs. (12), (13) use sqrt(abar) and sqrt(1 - abar)",
                ),
            ]
            c.expect(case, inputs, got, ref.ddim_step(a, e, k, kp, COSINE), hint, rtol=1e-9, known=known)
        c.ok("the DDIM step of Eqs. (12) (ddim 1), (13) (ddim 2), also on a skipped grid and at k_prev = 0")

        for k in (20, 8, 1):
            kk = np.full(n, k)
            a_k, _ = S.prior_aligned_sample(a0, mu, kk, 20, COSINE, eps)
            inputs = f"a^(k) from 400 aligned samples at k = {k}, eps_pred = your eps', k_prev = 0"
            oracle = c.call(eps_target, "oracle", inputs, a0, mu, eps, kk, 20, COSINE)
            got = c.call(ddim_step, "oracle step", inputs, a_k, oracle, k, 0, COSINE)
            c.expect(
                f"oracle step from k = {k} returns a0",
                inputs,
                got,
                a0,
                "with eps_theta = eps' one DDIM step to 0 inverts Eq. (21) exactly",
                atol=1e-8,
            )
        c.ok("with the oracle eps' one step from k = 1, 8, 20 down to 0 returns a0 (the algebra of one step)")
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex03: k* (Eq. (17)) and the DDIM grid truncated at k* (Alg. 2)
# ----------------------------------------------------------------------------------------------
@_exercise
def check_k_star_and_grid(select_k_star: Callable, truncated_grid: Callable | None = None) -> bool:
    """Exercise 03. ``select_k_star(sigma_rl, alpha_bars, candidates=None) -> int`` (Eq. (17)) and
    ``truncated_grid(K, n_steps, k_star) -> decreasing int array ending in 0`` (Alg. 2)."""
    c = _Checker("check_k_star_and_grid (ex03)")
    grid = np.arange(100, 0, -4)  # the DDIM grid without its final 0
    s = np.sqrt(1 - COSINE)
    cases = [
        (float(s[20]), COSINE, grid, "cosine", "sigma equal to the noise std at k = 20"),
        (0.3, COSINE, grid, "cosine", "the toy prior, sigma = 0.3"),
        (0.1, COSINE, grid, "cosine", "a narrow prior"),
        (0.3, LINEAR, grid, "linear", "the linear schedule"),
        (float(s[18]), COSINE, grid, "cosine", "sigma between two grid points"),
        (float(s[18]), COSINE, None, "cosine", "no candidates: every k in 1..K"),
        (0.5 * (s[16] + s[20]) + 1e-4, COSINE, grid, "cosine", "just past the midpoint of two stds"),
    ]
    for sigma, ab, cand, sched, case in cases:
        cand_txt = "the DDIM grid 100, 96, ..., 4" if cand is not None else "None"
        inputs = f"sigma_rl = {sigma:.6g}, alpha_bars = {sched} K = 100, candidates = {cand_txt}"
        got = c.call(select_k_star, case, inputs, sigma, ab, cand)
        expected = ref.select_k_star(sigma, ab, cand)
        ks_all = np.arange(1, ab.size) if cand is None else np.sort(np.asarray(cand))
        position = int(np.argmin(np.abs(sigma - np.sqrt(1.0 - ab[ks_all]))))
        known = [
            (position, "this is the position of k* in candidates: return the step k itself, candidates[i]"),
            (
                int(ks_all[np.argmin(np.abs(sigma**2 - (1.0 - ab[ks_all])))]),
                "this matches variances: Eq. (17) matches the std sigma_RL with sqrt(1 - abar_k)",
            ),
            (ref.select_k_star(sigma, ab, None), "search only the candidates you are given (the DDIM grid)"),
            (expected - 1, "off by one: k* is the step k itself, abar[k] (abar[0] is k = 0)"),
            (expected + 1, "off by one: k* is the step k itself, abar[k] (abar[0] is k = 0)"),
        ]
        if not isinstance(got, (int, np.integer)) or isinstance(got, bool):
            c.fail(case, inputs, f"the integer {expected}", _show(got), "return an int (e.g. int(...))")
        c.expect(
            case,
            inputs,
            got,
            expected,
            "k* = argmin over the candidates of |sigma - sqrt(1 - abar_k)|",
            known=known,
        )
    c.ok("k* of Eq. (17) (k selection): on and off the grid, cosine and linear, std (not variance) matched")

    if truncated_grid is not None:
        for K, n, ks, case, hint in (
            (100, 25, 20, "the paper's k* = 20", "start at k*, step down by K / n_steps, end at 0"),
            (100, 25, 100, "k* = K: the full grid", "with k* = K the truncated grid is the whole DDIM grid"),
            (100, 25, 4, "one step", "k* = 4 on a stride of 4 is a single model call: [4, 0]"),
            (100, 50, 20, "a finer grid", "the stride is K / n_steps = 2 here"),
            (1000, 50, 200, "K = 1000", "the stride is K / n_steps"),
        ):
            inputs = f"K = {K}, n_steps = {n}, k_star = {ks}"
            got = c.call(truncated_grid, case, inputs, K, n, ks)
            expected = ref.truncated_grid(K, n, ks)
            stride = K // n
            known = [
                (np.arange(K, -1, -stride), "this is the full grid: start at k*, not at K"),
                (np.arange(ks, -1, -1), "this visits every k: step down by the stride K / n_steps"),
                (np.arange(ks, 0, -stride), "the grid ends at 0 (the last step goes to k = 0)"),
                (
                    np.arange(ks - stride, -1, -stride),
                    "the grid starts at k* itself (the first model call is at k*)",
                ),
            ]
            c.expect(
                case,
                inputs,
                got,
                expected,
                hint,
                known=[(v, h) for v, h in known if v.shape != expected.shape or (v != expected).any()],
            )
            if np.asarray(got).dtype.kind not in "iu":
                c.fail(case, inputs, "an integer array", f"dtype {np.asarray(got).dtype}", "k are integers")
        c.ok("the truncated grid: k*, k* - K/n, ..., 0 (k*/stride model calls), for several K and n_steps")
        inputs = "K = 100, n_steps = 25, k_star = 18 (not a multiple of 4)"
        try:
            got = truncated_grid(100, 25, 18)
        except ValueError:
            c.ok("a k* off the grid raises ValueError")
        except NotImplementedError as err:
            c.fail(
                "k* off the grid", inputs, "ValueError", f"NotImplementedError: {err}", "finish the function"
            )
        else:
            c.fail(
                "k* off the grid",
                inputs,
                "ValueError",
                _show(got),
                "a chain must start on the grid; raise ValueError when k_star % (K // n_steps) != 0",
            )
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex04: the truncated DDIM loop of Alg. 2 on the 2-D toy
# ----------------------------------------------------------------------------------------------
def _toy_eps_model(model=None, seed: int = 0):
    """eps_theta(a, k) on numpy arrays from a toy EpsMLP (seeded, untrained if ``model`` is None),
    recording the k of every call."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    import torch

    from drip_lite import toy

    if model is None:
        torch.manual_seed(seed)
        model = toy.EpsMLP(100, hidden=32)
    calls: list[int] = []

    @torch.no_grad()
    def eps_model(a, k):
        calls.append(int(k))
        x = torch.as_tensor(np.asarray(a), dtype=torch.float32)
        return model(x, torch.full((x.shape[0],), int(k))).numpy().astype(np.float64)

    return eps_model, calls


def _ddim_clipping_the_output(eps_model, a, grid, clip) -> np.ndarray:
    """The DDIM chain with the clip applied to a^(k_prev) instead of a0_hat: a recognised wrong answer."""
    for k, kp in zip(grid[:-1], grid[1:], strict=True):
        e = eps_model(a, int(k))
        a0 = (a - math.sqrt(1 - COSINE[k]) * e) / math.sqrt(COSINE[k])
        a = np.clip(math.sqrt(COSINE[kp]) * a0 + math.sqrt(1 - COSINE[kp]) * e, *clip)
    return a


@_exercise
def check_truncated_ddim(truncated_ddim: Callable, model=None) -> bool:
    """Exercise 04. ``truncated_ddim(eps_model, a_start, k_star, alpha_bars, n_steps=25, clip=None)``
    runs Alg. 2 lines 3-6; it must reproduce the library's chain (schedules.ddim_sample) for
    ``model`` (a toy EpsMLP; None = a seeded untrained one), with and without the action-box clip."""
    c = _Checker("check_truncated_ddim (ex04)")
    rng = np.random.default_rng(2)
    a_start = np.array([-0.12, 0.12]) + 0.3 * rng.normal(size=(256, 2))
    for ks, n, clip, case, hint in (
        (20, 25, None, "k* = 20, 25-step grid", "loop over the grid truncated at k*: 20, 16, ..., 4, then 0"),
        (8, 25, None, "k* = 8", "start the loop at k*, not at K"),
        (20, 50, None, "k* = 20, 50-step grid", "the grid's stride is K / n_steps"),
        (100, 25, (-1.0, 1.0), "k* = K with the clip", "clip a0_hat to [low, high] before Eq. (13)"),
        (20, 25, (-1.0, 1.0), "k* = 20 with the clip", "clip a0_hat, not a^(k_prev)"),
    ):
        eps_model, calls = _toy_eps_model(model)
        inputs = f"a_start: 256 prior samples, k_star = {ks}, n_steps = {n}, clip = {clip}, cosine K = 100"
        got = c.call(truncated_ddim, case, inputs, eps_model, a_start.copy(), ks, COSINE, n, clip)
        student_calls = list(calls)
        calls.clear()
        expected = S.ddim_sample(
            eps_model, a_start.copy(), S.ddim_timesteps(100, n, start=ks), COSINE, clip=clip
        )
        want_calls = [int(k) for k in S.ddim_timesteps(100, n, start=ks)[:-1]]
        if student_calls != want_calls:
            call_patterns = [
                ([int(k) for k in S.ddim_timesteps(100, n)[:-1]], "start the loop at k*, not at K"),
                (want_calls[1:] + [0], "call eps_model at the k you step from, not at k_prev"),
                (want_calls[1:] + want_calls[-1:], "call eps_model at the k you step from, not at k_prev"),
                (
                    [int(k) for k in S.ddim_timesteps(100, 25, start=ks)[:-1]],
                    "the grid's stride is K / n_steps: do not hard-code 4 (n_steps = 25)",
                ),
            ]
            call_hint = next((h for p, h in call_patterns if student_calls == p), None)
            c.fail(
                f"{case}: model calls",
                inputs,
                f"eps_model called at k = {want_calls}",
                f"called at k = {student_calls}",
                call_hint or "call eps_model(a, k) once per grid step, with the k you step from (not k_prev)",
            )
        known = []
        if clip is not None:
            grid = S.ddim_timesteps(100, n, start=ks)
            known = [
                (
                    S.ddim_sample(eps_model, a_start.copy(), grid, COSINE, clip=None),
                    "the clip is missing: clip a0_hat of Eq. (12) to [low, high] before Eq. (13)",
                ),
                (
                    _ddim_clipping_the_output(eps_model, a_start.copy(), grid, clip),
                    "this clips a^(k_prev): "
                    "clip a0_hat of Eq. (12) instead (a^(k_prev) is noisy and may leave the box)",
                ),
            ]
            calls.clear()
        c.expect(case, inputs, got, expected, hint, atol=1e-6, rtol=1e-6, known=known)
    c.ok("the loop calls eps_theta once per grid step, at k*, k* - stride, ..., stride (k*/stride calls)")
    c.ok(
        "its samples equal the library's schedules.ddim_sample (k* = 8, 20, 100; two grids; clip on and off)"
    )
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex05: the CSC family of Reeds-Shepp words against the library
# ----------------------------------------------------------------------------------------------
def _lands(word: str, arcs, goal) -> bool:
    """Whether driving the three arcs (unit radius) of a C S C word from the origin reaches ``goal``."""
    segs = tuple((kind, float(s)) for kind, s in zip(word, arcs, strict=True))
    end = RS.Path(segs, 1.0).end(np.zeros(3))
    d_th = (end[2] - goal[2] + math.pi) % (2 * math.pi) - math.pi
    return bool(np.hypot(end[0] - goal[0], end[1] - goal[1]) < 1e-7 and abs(d_th) < 1e-7)


def _csc_without_timeflip(start, goal, radius: float) -> float:
    """The shortest CSC length with the reflect symmetry only (forward gear): a recognised wrong answer."""
    x0, y0, th0 = (float(v) for v in start)
    dx, dy = float(goal[0]) - x0, float(goal[1]) - y0
    x = (math.cos(th0) * dx + math.sin(th0) * dy) / radius
    y = (-math.sin(th0) * dx + math.cos(th0) * dy) / radius
    phi = ref._wrap(float(goal[2]) - th0)
    best = math.inf
    for word in (ref.lsl, ref.lsr):
        for mirror in (False, True):
            arcs = word(x, -y if mirror else y, -phi if mirror else phi)
            if arcs is not None:
                best = min(best, sum(abs(v) for v in arcs))
    return best * radius


@_exercise
def check_csc_words(lsl: Callable, lsr: Callable | None = None, csc_length: Callable | None = None) -> bool:
    """Exercise 05. ``lsl(x, y, phi)`` and ``lsr(x, y, phi)`` return the arcs (t, u, v) of L+S+L+ and
    L+S+R+ (unit radius, goal in the start frame) or None; ``csc_length(start, goal, radius)`` the
    shortest CSC length [m] over LSL, LSR and their timeflip / reflect versions."""
    c = _Checker("check_csc_words (ex05)")
    rng = np.random.default_rng(3)
    goals = np.column_stack(
        [rng.uniform(-6, 6, 150), rng.uniform(-6, 6, 150), rng.uniform(-math.pi, math.pi, 150)]
    )
    fixed = [(3.0, 0.0, 0.0, "straight ahead"), (1.0, 1.0, math.pi / 2, "a quarter turn left")]
    for name, word, fn, kinds in (("lsl", "LSL", lsl, "LSL"), ("lsr", "LSR", lsr, "LSR")):
        if fn is None:
            continue
        reference = getattr(ref, name)
        cases = [(x, y, p, case) for x, y, p, case in fixed] + [
            (*g, f"random goal {i}") for i, g in enumerate(goals)
        ]
        for x, y, phi, case in cases:
            inputs = f"{name}(x={x:.6g}, y={y:.6g}, phi={phi:.6g})"
            got = c.call(fn, f"{name}: {case}", inputs, x, y, phi)
            expected = reference(x, y, phi)
            if got is not None and (np.ndim(got) != 1 or len(got) != 3 or not np.all(np.isfinite(got))):
                c.fail(
                    f"{name}: {case}",
                    inputs,
                    "None or three finite arcs (t, u, v)",
                    _show(got),
                    "return a tuple (t, u, v) in units of R, or None where the word does not exist",
                )
            if (got is None) != (expected is None):
                c.fail(
                    f"{name}: {case}",
                    inputs,
                    "None (no such word)" if expected is None else f"arcs {_show(list(expected))}",
                    "None" if got is None else _show(got),
                    "the word exists only when t >= 0 and v >= 0 after wrapping to [-pi, pi)"
                    + ("; LSR also needs rho^2 >= 4" if name == "lsr" else ""),
                )
            if got is None:
                continue
            if not _lands(kinds, got, (x, y, phi)):
                c.fail(
                    f"{name}: {case}",
                    inputs,
                    f"arcs that drive {word} onto the goal, e.g. {_show(list(expected))}",
                    f"{_show(list(got))}, which does not end at the goal",
                    "drive t on the first circle (centre (0, 1)), u straight, v on the last circle",
                )
            c.expect(f"{name}: {case}", inputs, list(got), list(expected), "arcs are wrapped to [-pi, pi)")
        c.ok(
            f"{name} (R&S formula 8.{1 if name == 'lsl' else 2}): 152 goals, existence and arcs, "
            "each driven onto its goal"
        )

    if csc_length is not None:
        radius = 4.81
        starts = np.column_stack(
            [rng.uniform(-10, 10, 120), rng.uniform(-10, 10, 120), rng.uniform(-3, 3, 120)]
        )
        ends = starts + np.column_stack(
            [rng.uniform(-12, 12, 120), rng.uniform(-12, 12, 120), rng.uniform(-3, 3, 120)]
        )
        ends[:3] = starts[:3] + [[-8.0, 0.0, 0.0], [0.0, 0.0, 0.0], [6.0, 0.5, 0.0]]  # reverse, zero, forward
        library_shortest = RS.shortest_length(starts, ends, radius)
        for i, (st, gl) in enumerate(zip(starts, ends, strict=True)):
            inputs = f"start = {_show(st)}, goal = {_show(gl)}, radius = {radius}"
            got = c.call(csc_length, f"pose pair {i}", inputs, st, gl, radius)
            expected = ref.csc_length(st, gl, radius)
            known = [
                (ref.csc_length(st, gl, 1.0), "divide the goal by R and multiply the length by R"),
                (ref.csc_length(st, gl, 1.0) * radius, "divide the goal's position by R before the formulas"),
                (
                    _csc_without_timeflip(st, gl, radius),
                    "try the timeflip too: (x, y, phi) -> (-x, y, -phi) "
                    "gives the words driven in reverse gear",
                ),
            ]
            c.expect(
                f"pose pair {i}",
                inputs,
                got,
                expected,
                "express the goal in the start frame divided by R, try LSL and LSR under timeflip "
                "(x, y, phi) -> (-x, y, -phi) and reflect (x, -y, -phi), multiply the best by R",
                atol=1e-7,
                known=known,
            )
            if float(got) < library_shortest[i] - 1e-7:
                c.fail(
                    f"pose pair {i}",
                    inputs,
                    f">= {library_shortest[i]:.6g}",
                    got,
                    "no word is shorter than RS",
                )
        n_csc = sum(
            p is not None and len(p.segments) <= 3 and p.gear_changes == 0 and "S" in p.word
            for p in (RS.shortest_path(s, g, radius) for s, g in zip(starts[:40], ends[:40], strict=True))
        )
        c.ok(
            "csc_length on 120 pose pairs (R = 4.81 m, reverse and zero moves included): equal to the "
            f"CSC words of the library, never below its shortest path ({n_csc} of the first 40 are CSC)"
        )
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex06: path length and gear shifts of Table III
# ----------------------------------------------------------------------------------------------
@_exercise
def check_trajectory_metrics(trajectory_metrics: Callable) -> bool:
    """Exercise 06. ``trajectory_metrics(step_lengths, expansion_segments=()) -> (path_length [m],
    gear_shifts)``: gear shifts = sign changes of consecutive nonzero moves, path length = sum of
    |moves|, the analytic expansion's segments (kind, signed length [m]) included after the steps."""
    c = _Checker("check_trajectory_metrics (ex06)")
    cases = [
        ([1.0, 1.25, 0.5], [], "forward only", "no reversal, no gear shift"),
        ([1.0, -1.0], [], "one reversal", "forward then reverse is one gear shift"),
        ([1.0, -0.5, -0.5, 1.25], [], "two reversals", "count every change of sign"),
        ([1.0, 0.0, 0.0, 1.0], [], "standing still", "a step of length 0 is no gear: skip zeros"),
        ([1.0, 0.0, -1.0], [], "stop, then reverse", "the zero in between does not hide the reversal"),
        ([-1.0, -1.0], [], "reverse only", "starting in reverse is not a shift"),
        ([], [("L", 2.0), ("S", -1.0)], "expansion only", "the expansion's segments are moves too"),
        (
            [0.5, -1.0],
            [("R", 2.0), ("S", 3.0)],
            "steps then expansion",
            "count across the last step and the expansion",
        ),
        (
            [0.5, 1.0],
            [("L", 0.0), ("S", -3.0), ("R", -1.0)],
            "expansion reverses",
            "a zero-length segment is skipped",
        ),
        ([0.0, 0.0], [], "never moved", "nothing driven: length 0, no shifts"),
    ]
    for steps, expansion, case, hint in cases:
        inputs = f"step_lengths = {steps}, expansion_segments = {expansion}"
        got = c.call(trajectory_metrics, case, inputs, np.asarray(steps, dtype=float), expansion)
        length, shifts = _pair(got, c, case, inputs, "(path_length, gear_shifts)")
        exp_len, exp_shifts = ref.trajectory_metrics(steps, expansion)
        c.expect(
            f"{case}: path length [m]",
            inputs,
            length,
            exp_len,
            "path length = sum of |move| [m], expansion included",
        )
        c.expect(f"{case}: gear shifts", inputs, shifts, exp_shifts, hint)
    c.ok("10 hand-made trajectories: reversals, zero steps, reverse starts, expansion segments")

    rng = np.random.default_rng(4)
    for i in range(50):
        steps = rng.choice([-1.0, 0.0, 1.0], size=rng.integers(0, 8)) * rng.uniform(0.1, 1.25)
        segs = rng.choice([-1.0, 0.0, 1.0], size=5) * rng.uniform(0.1, 5.0, 5)
        expansion = [(k, float(s)) for k, s in zip("LSRSL", segs, strict=True)]
        signs = np.sign(steps[steps != 0])
        last = int(signs[-1]) if signs.size else 0
        expected_shifts = int(np.sum(signs[1:] != signs[:-1])) + int(gear_changes_of(segs[None], last)[0])
        inputs = f"step_lengths = {_show(steps)}, expansion_segments = {expansion}"
        length, shifts = _pair(
            c.call(trajectory_metrics, f"random {i}", inputs, steps, expansion),
            c,
            f"random {i}",
            inputs,
            "a pair",
        )
        c.expect(
            f"random {i}: gear shifts", inputs, shifts, expected_shifts, "as the environment counts them"
        )
        c.expect(
            f"random {i}: path length",
            inputs,
            length,
            np.abs(steps).sum() + np.abs(segs).sum(),
            "sum of |moves|",
        )
    c.ok("50 random trajectories agree with the environment's own gear count (env.gear_changes_of)")
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex07: the prior-aligned training step of Alg. 1 (lines 5-10): Eqs. (16), (26) and (22)
# ----------------------------------------------------------------------------------------------
def _as_float64(x: Any) -> Any:
    """A torch tensor as a float64 numpy array (detached); anything else unchanged."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    import torch

    if torch.is_tensor(x):
        return x.detach().cpu().to(torch.float64).numpy()
    return x


def _aligned_pair(a0, mu, k, eps, k_star: int, ab: np.ndarray, swap: bool = False):
    """(a^(k), eps') on numpy inputs at any k in 0..K (no validation; 0/0 gives nan), weights optionally
    swapped: the building block of the wrong answers the checker recognises."""
    w1, w2 = ref.mean_weights(k, k_star, ab)
    if swap:
        w1, w2 = w2, w1
    mu_k = w1[:, None] * mu + w2[:, None] * a0
    a_k = np.sqrt(ab[k])[:, None] * mu_k + np.sqrt(1.0 - ab[k])[:, None] * eps
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.sqrt(ab[k] / (1.0 - ab[k]))[:, None]
        return a_k, eps + factor * (mu_k - a0)


def _wrong_pairs(a0, mu, k, eps, k_star: int, ab: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Plausible wrong training pairs on one case's inputs, each with the hint that names its mistake."""
    K = ab.size - 1
    a_k, _ = _aligned_pair(a0, mu, k, eps, k_star, ab)
    standard = (np.sqrt(ab[k])[:, None] * a0 + np.sqrt(1.0 - ab[k])[:, None] * eps, eps)
    return [
        (
            *standard,
            "this is the *standard* pair (noise around a0, target eps: Eqs. (8), (14)), which a table built "
            "without k* gives; DRIP noises around mu(k) of Eq. (26) (mu final)",
        ),
        (
            *_aligned_pair(a0, mu, k, eps, k_star, ab, swap=True),
            "w1 and w2 look swapped: mu(k) = w1 mu_RL + w2 a0 (Eq. (19) (mu blend))",
        ),
        (a_k, eps, "a^(k) is right but the target is eps: DRIP's target is eps' of Eq. (22) (new loss)"),
        (
            *_aligned_pair(a0, mu, np.maximum(k - 1, 0), eps, k_star, ab),
            "this is the pair of step k - 1: read abar and w1, w2 at k itself (abar[0] is k = 0, no noise)",
        ),
        (
            *_aligned_pair(a0, mu, np.minimum(k + 1, K), eps, k_star, ab),
            "this is the pair of step k + 1: read abar and w1, w2 at k itself (abar[0] is k = 0, no noise)",
        ),
    ]


def _close(got: Any, expected: Any, atol: float, rtol: float) -> bool:
    return _mismatch(got, expected, atol=atol, rtol=rtol) is None


def _disambiguated(training_pair: Callable, known: list[str], a0, mu, eps, k_t, k_star: int, ab, atol, rtol):
    """Of several recognised mistakes that give the same pair at ``k_t``, those that still match the
    student's pair at k = k*/2 (below k*, where the weights matter); ``known`` if the probe says nothing."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    import torch

    k_probe = torch.full_like(k_t, max(1, k_star // 2))
    try:
        pa, pe = (_as_float64(x) for x in training_pair(a0, mu, k_probe, eps, k_star, ab))
    except Exception:  # noqa: BLE001 - the probe only refines the hint
        return known
    x = [_as_float64(v) for v in (a0, mu, eps)]
    still = [
        h
        for wa, we, h in _wrong_pairs(x[0], x[1], k_probe.numpy(), x[2], k_star, ab)
        if h in known and _close(pa, wa, atol, rtol) and _close(pe, we, atol, rtol)
    ]
    return still or known


def _stand_in_eps(k_star: int, batch: int, seed: int):
    """The library's DRIP model (diffusion.DiffusionModel, method drip_il, a small EpsHead) at ``k_star``
    on a fixed latent h (batch, 16), and eps_theta(a_k, k) recording its k: (model, h, eps_theta, calls)."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    import torch

    from drip_lite import diffusion
    from drip_lite.nets import EncoderConfig

    with torch.random.fork_rng():
        torch.manual_seed(seed)
        config = diffusion.DiffusionConfig(hidden=32, head_layers=2, time_embedding_dim=8)
        model = diffusion.DiffusionModel(
            "drip_il", config, EncoderConfig(use_bev=False, latent_dim=16), k_star
        )
        h = torch.randn(batch, 16)
    calls: list[Any] = []

    def eps_theta(a_k, k):
        calls.append(k)
        return model.eps(a_k, k, h)

    return model, h, eps_theta, calls


@_exercise
def check_prior_aligned_training_step(training_pair: Callable, drip_loss: Callable | None = None) -> bool:
    """Exercise 07. ``training_pair(a0, mu_rl, k, eps, k_star, alpha_bars) -> (a_k, eps_target)`` on torch
    tensors (a0, mu_rl, eps of shape (B, D), k a LongTensor (B,) in 1..K): Alg. 1 lines 7-8, Eqs. (16)
    (modified forward), (26) (mu final), (22) (new loss). ``drip_loss(eps_theta, a0, mu_rl, k, eps, k_star,
    alpha_bars)``: L_DP of Eq. (22) (new loss) (lines 9-10) as a 0-d tensor; ``eps_theta(a_k, k)`` is the
    library's DRIP model on a fixed latent h. Expected values come from the library
    (schedules.prior_aligned_sample, diffusion.dp_loss)."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    import torch
    import torch.nn.functional as F

    from drip_lite import diffusion

    c = _Checker("check_prior_aligned_training_step (ex07)")
    atol = rtol = 1e-4  # float32 tensors: a pair computed in float32 throughout must pass

    def case_inputs(B: int, D: int, k, ks: int, mu_equals_a0: bool = False, seed: int = 7):
        rng = np.random.default_rng(seed)
        a0 = rng.uniform(-1, 1, (B, D))
        mu = a0.copy() if mu_equals_a0 else rng.uniform(-0.8, 0.8, (B, D))  # one prior mean per state
        eps = rng.normal(size=(B, D))
        t = [torch.as_tensor(x, dtype=torch.float32) for x in (a0, mu, eps)]
        k_t = torch.as_tensor(np.broadcast_to(np.asarray(k), (B,)).copy(), dtype=torch.long)
        return (*t, k_t)

    def describe(a0, mu, eps, k, ks, sched):
        B, D = a0.shape
        ks_txt = str(k.tolist()) if B <= 8 else f"{B} values from {int(k.min())} to {int(k.max())}"
        return (
            f"float32 tensors a0, mu_rl, eps of shape ({B}, {D}) with a0[0] = {_show(_as_float64(a0[0]))}, "
            f"mu_rl[0] = {_show(_as_float64(mu[0]))}, eps[0] = {_show(_as_float64(eps[0]))}; k = {ks_txt}; "
            f"k_star = {ks}; alpha_bars = {sched}"
        )

    cos, lin = "cosine K = 100", "linear K = 100"
    pair_cases = [  # (case, B, D, k, k_star, schedule, mu_RL = a0)
        ("k above k*", 5, 2, 60, 20, cos, False),
        ("k = K", 5, 2, 100, 20, cos, False),
        ("k = k*", 5, 2, 20, 20, cos, False),
        ("k below k*", 5, 2, 8, 20, cos, False),
        ("k = 1", 5, 2, 1, 20, cos, False),
        ("mu_RL = a0: DRIP is standard diffusion", 6, 2, [1, 8, 20, 21, 60, 100], 20, cos, True),
        ("every k in one batch", 512, 2, np.arange(512) % 100 + 1, 20, cos, False),
        ("k* = 40, linear schedule", 64, 2, np.arange(64) + 1, 40, lin, False),
        ("a batch of one", 1, 2, 13, 20, cos, False),
        ("three action dimensions", 6, 3, [2, 9, 20, 33, 70, 99], 20, cos, False),
    ]
    pair_hints = {
        "k above k*": "for k > k*, w1 = 1 and w2 = 0 (Eq. (25)): a^(k) is noise around sqrt(abar_k) mu_RL; "
        "eps' != eps",
        "k = K": "the last step, abar_K ~ 2e-7: a^(K) is almost eps",
        "k = k*": "at k* the mean is sqrt(abar_k*) mu_RL (Eq. (18)): w1(k*) = 1",
        "k below k*": "below k*, mu(k) = w1 mu_RL + w2 a0, w1 = sqrt((1-abar_k) / (1-abar_k*)) (Eq. (26))",
        "k = 1": "at k = 1 the factor sqrt(abar / (1 - abar)) ~ 40 meets a small w1: both at the same k",
        "mu_RL = a0: DRIP is standard diffusion": "when the prior mean is the clean action, mu(k) = a0 "
        "at every k and eps' = eps",
        "every k in one batch": "one k per sample: give per-sample coefficients a trailing axis, (B, 1)",
        "k* = 40, linear schedule": "use the alpha_bars and k_star you are given",
        "a batch of one": "shapes (1, D) and (1,) work like any other",
        "three action dimensions": "do not hard-code D = 2",
    }
    schedules = {cos: COSINE, lin: LINEAR}
    for case, B, D, k, ks, sched, same in pair_cases:
        ab, hint = schedules[sched], pair_hints[case]
        a0, mu, eps, k_t = case_inputs(B, D, k, ks, mu_equals_a0=same)
        inputs = describe(a0, mu, eps, k_t, ks, sched)
        originals = [x.clone() for x in (a0, mu, k_t, eps)]
        got = c.call(training_pair, case, inputs, a0, mu, k_t, eps, ks, ab)
        a_k, e_t = _pair(got, c, case, inputs, "(a_k, eps_target)")
        for name, x in (("a^(k)", a_k), ("eps'", e_t)):
            if not torch.is_tensor(x):
                c.fail(
                    f"{case}: {name}",
                    inputs,
                    "a torch tensor",
                    type(x).__name__,
                    "return torch tensors: the training loop feeds a^(k) to eps_theta and backpropagates",
                )
            if x.dtype != a0.dtype:
                c.fail(
                    f"{case}: {name}",
                    inputs,
                    f"dtype {a0.dtype} (the dtype of a0)",
                    f"dtype {x.dtype}",
                    "numpy coefficients become float64 tensors: torch.as_tensor(w, dtype=a0.dtype)",
                )
        for name, before, after in zip(
            ("a0", "mu_rl", "k", "eps"), originals, (a0, mu, k_t, eps), strict=True
        ):
            if not torch.equal(before, after):
                c.fail(
                    case,
                    inputs,
                    f"{name} unchanged",
                    f"{name} changed in place",
                    "use x = x + ..., not x += ...",
                )
        a0_, mu_, eps_ = (_as_float64(x) for x in (a0, mu, eps))
        k_ = k_t.numpy()
        exp_a, exp_e = S.prior_aligned_sample(a0_, mu_, k_, ks, ab, eps_)
        got_a, got_e = _as_float64(a_k), _as_float64(e_t)
        if _close(got_a, exp_a, atol, rtol) and _close(got_e, exp_e, atol, rtol):
            continue
        known = [
            h
            for wa, we, h in _wrong_pairs(a0_, mu_, k_, eps_, ks, ab)
            if _close(got_a, wa, atol, rtol) and _close(got_e, we, atol, rtol)
        ]
        if len(known) > 1:  # mistakes that agree at this k (swapped weights = standard pair above k*)
            known = _disambiguated(training_pair, known, a0, mu, eps, k_t, ks, ab, atol, rtol)
        hint = known[0] if known else hint
        if not _close(got_a, exp_a, atol, rtol):
            c.expect(f"{case}: a^(k)", inputs, got_a, exp_a, hint, atol=atol, rtol=rtol)
        c.expect(f"{case}: eps'", inputs, got_e, exp_e, hint, atol=atol, rtol=rtol)
    c.ok(
        "a^(k) of Eq. (16) (modified forward) with mu(k) of Eq. (26) (mu final) and eps' of Eq. (22) "
        "(new loss) equal the library's schedules.prior_aligned_sample at k above k* (mean mu_RL, "
        "eps' != eps), k = K, k = k*, k below k*, k = 1"
    )
    c.ok("mu_RL = a0 reduces the pair to standard diffusion (Eq. (8) (diffusion forward), eps' = eps)")
    c.ok(
        "batched: every k = 1..100 in a batch of 512, k* = 40 on the linear schedule, a batch of one, three "
        "action dimensions; torch tensors of a0's dtype, inputs left unchanged"
    )

    if drip_loss is None:
        return c.done()
    loss_cases = [
        ("L_DP on a batch of 64, mixed k", 64, np.arange(64) * 37 % 100 + 1, 20),
        ("L_DP with every k above k*", 16, 60, 20),
        ("L_DP with k* = 8", 32, np.arange(32) * 3 + 1, 8),
    ]
    for case, B, k, ks in loss_cases:
        model, h, eps_theta, calls = _stand_in_eps(ks, B, seed=ks)
        a0, mu, eps, k_t = case_inputs(B, 2, k, ks, seed=B)
        inputs = (
            describe(a0, mu, eps, k_t, ks, "cosine K = 100")
            + "; eps_theta = the library's DRIP model (an EpsHead) on a fixed latent h"
        )
        got = c.call(drip_loss, case, inputs, eps_theta, a0, mu, k_t, eps, ks, COSINE)
        expected = diffusion.dp_loss(model, h, a0, mu, k_t, eps)
        expected_value = float(expected.detach())
        if not torch.is_tensor(got) or got.ndim != 0:
            what = f"a tensor of shape {tuple(got.shape)}" if torch.is_tensor(got) else type(got).__name__
            c.fail(
                case, inputs, "a 0-d torch tensor", what, "L_DP is one number: the mean of the squared errors"
            )
        if not got.requires_grad:
            c.fail(
                f"{case}: the loss keeps the graph",
                inputs,
                "a tensor with requires_grad (loss.backward() trains eps_theta)",
                "a tensor without a graph",
                "stay in torch from eps_theta's output to the loss: no .item(), .numpy() or torch.no_grad()",
            )
        if not calls:
            c.fail(
                case, inputs, "eps_theta called", "never called", "predict the noise with eps_theta(a_k, k)"
            )
        bad_k = [kk for kk in calls if not (torch.is_tensor(kk) and torch.equal(kk.long(), k_t))]
        if bad_k:
            c.fail(
                f"{case}: eps_theta's k",
                inputs,
                f"eps_theta(a_k, k) with the sampled k = {_show(k_t.numpy())}",
                _show(_as_float64(bad_k[0])) if torch.is_tensor(bad_k[0]) else _show(bad_k[0]),
                "pass the k you built a^(k) with, as the LongTensor you were given",
            )
        if not _close(_as_float64(got), expected_value, 1e-6, 1e-5):
            with torch.no_grad():
                table = torch.as_tensor(S.forward_coefficients(COSINE), dtype=torch.float32)
                a_std, e_std = S.prior_aligned_sample_torch(a0, mu, k_t, table, eps)
                a_k, e_t = S.prior_aligned_sample_torch(a0, mu, k_t, model.train_table, eps)
                pred = model.eps(a_k, k_t, h)
                known = [
                    (F.mse_loss(model.eps(a_std, k_t, h), e_std), "this is the loss of the standard pair"),
                    (F.mse_loss(pred, eps), "the target must be eps', not eps"),
                    (F.mse_loss(model.eps(a0, k_t, h), e_t), "eps_theta predicts from a^(k), not from a0"),
                    (
                        2 * expected,
                        "L_DP is the mean over the action dimensions too (F.mse_loss), not their sum",
                    ),
                    (B * 2 * expected, "L_DP is a mean, not a sum"),
                    (expected.sqrt(), "no square root: L_DP is a mean of squares"),
                ]
            c.expect(
                case,
                inputs,
                _as_float64(got),
                expected_value,
                "L_DP = mean over batch and action dims of (eps' - eps_theta(a^(k), k))^2",
                atol=1e-6,
                rtol=1e-5,
                known=[(float(v.detach()), hint) for v, hint in known],
            )
        params = list(model.head.parameters())
        grads_got = torch.autograd.grad(got, params, allow_unused=True)
        grads_exp = torch.autograd.grad(expected, params)
        for p_got, p_exp in zip(grads_got, grads_exp, strict=True):
            g = np.zeros(p_exp.shape) if p_got is None else _as_float64(p_got)
            c.expect(
                f"{case}: the gradient of L_DP",
                inputs,
                g,
                _as_float64(p_exp),
                "the loss must depend on eps_theta's output through torch operations only",
                atol=1e-6,
                rtol=1e-4,
            )
    c.ok(
        "L_DP equals the library's diffusion.dp_loss on its DRIP model (EpsHead on a fixed h) at k* = 20 "
        "and 8, mixed k and k above k*: one 0-d tensor, the mean over batch and action dimensions, eps_theta "
        "called with the sampled k"
    )
    c.ok(
        "its gradient with respect to eps_theta's weights is the library's (loss.backward() trains the head)"
    )
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex10: the moments of the squashed SAC policy, the Gaussian prior of Eq. (15) (RL distribution)
# ----------------------------------------------------------------------------------------------
def _tanh_moments_on_a_grid(m: float, s: float) -> tuple[float, float]:
    """Mean and std of tanh(m + s z), z ~ N(0, 1), by the trapezoid rule on z in [-12, 12] (400,001
    points): slow, independent of Gauss-Hermite, accurate to ~1e-10 over the policy's range."""
    z = np.linspace(-12.0, 12.0, 400_001)
    p = np.exp(-0.5 * z * z) * (z[1] - z[0]) / math.sqrt(2.0 * math.pi)
    t = np.tanh(m + s * z)
    mean = float((t * p).sum())
    return mean, math.sqrt(max(float((t * t * p).sum()) - mean**2, 0.0))


def _squashed_wrong_answers(m, log_s) -> tuple[list[tuple[Any, str]], list[tuple[Any, str]]]:
    """Recognised wrong (mu_RL, sigma_RL) on one case's inputs: (known means, known stds), with hints."""
    m, log_s = np.asarray(m, dtype=np.float64), np.asarray(log_s, dtype=np.float64)
    s = np.exp(log_s)
    mu, sigma = ref.squashed_moments(m, log_s)
    x, w = np.polynomial.hermite.hermgauss(32)  # physicists' nodes: weight exp(-x^2), not N(0, 1)
    t = np.tanh(m[..., None] + s[..., None] * x)
    mu_h = (t * w).sum(-1) / w.sum()
    sig_h = np.sqrt(((t - mu_h[..., None]) ** 2 * w).sum(-1) / w.sum())
    herm = (
        "hermgauss integrates against exp(-x^2), whose std is 1/sqrt(2): use u = m + sqrt(2) s x with "
        "weights w / sqrt(pi), or hermegauss (probabilists' nodes, weight exp(-x^2 / 2))"
    )
    no_exp = "log_s is the log of the std: s = exp(log_s)"
    mu_no_exp, sig_no_exp = ref.squashed_moments(m, np.log(np.abs(log_s) + 1e-300))
    few = [ref.squashed_moments(m, log_s, n) for n in range(2, 16)]
    few_hint = (
        "too few quadrature nodes: n-point Gauss-Hermite is exact for polynomials of degree < 2n, and "
        "tanh at unit width needs about 32 nodes"
    )
    known_mu = [
        (np.tanh(m), "mu_RL is the mean of tanh(u), not tanh of the mean: tanh is not linear (Jensen)"),
        (mu_h, herm),
        (mu_no_exp if np.all(log_s < 0) else mu, no_exp),
    ] + [(f[0], few_hint) for f in few]
    known_sigma = [
        (
            s,
            "sigma_RL is the std of tanh(u), not s (nor s tanh'(m), the delta method, which equals s at "
            "m = 0 and holds for a narrow policy only)"
            if np.all(m == 0)
            else "sigma_RL is the std of tanh(u), not of u: the squashing shrinks it (by tanh'(m) when "
            "narrow)",
        ),
        (
            s * (1.0 - np.tanh(m) ** 2),
            "this is the delta method, s tanh'(m): first order in s, right for a narrow policy only",
        ),
        (sigma**2, "this is the variance: sigma_RL is its square root"),
        (sig_h, herm),
        (sig_no_exp if np.all(log_s < 0) else sigma, no_exp),
    ] + [(f[1], few_hint) for f in few]
    return known_mu, known_sigma


@_exercise
def check_squashed_moments(squashed_moments: Callable) -> bool:
    """Exercise 10. ``squashed_moments(m, log_s) -> (mu_rl, sigma_rl)``: the mean and std of tanh(u),
    u ~ N(m, exp(log_s)^2), per entry (numpy arrays of one shape), the moment-matched Gaussian prior of
    Eq. (15) (RL distribution). Expected values: the library's nets.squashed_moments where its 32-point
    quadrature is exact (log_s <= 0), an independent trapezoid rule at the widest policies, Monte Carlo."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    from drip_lite.nets import LOG_STD_MAX, LOG_STD_MIN
    from drip_lite.nets import squashed_moments as library

    c = _Checker("check_squashed_moments (ex10)")
    close_hint = (
        "close, but not equal: if you sampled u, Monte Carlo errors shrink like 1/sqrt(n); use the "
        "quadrature (hermegauss) for exact moments"
    )

    def run(case: str, m, log_s, exp_mu, exp_sigma, atol: float, hint_mu: str, hint_sigma: str):
        m, log_s = np.asarray(m, dtype=np.float64), np.asarray(log_s, dtype=np.float64)
        inputs = (
            f"m = {_show(m if m.ndim else float(m))}, log_s = {_show(log_s if log_s.ndim else float(log_s))}"
        )
        got = c.call(squashed_moments, case, inputs, m.copy(), log_s.copy())
        mu, sigma = _pair(got, c, case, inputs, "(mu_rl, sigma_rl)")
        known_mu, known_sigma = _squashed_wrong_answers(m, log_s)
        for name, g, e, known, hint in (
            ("mu_RL", mu, exp_mu, known_mu, hint_mu),
            ("sigma_RL", sigma, exp_sigma, known_sigma, hint_sigma),
        ):
            if _mismatch(g, e, atol=atol, rtol=0) is not None and _close(g, e, 2e-2, 0):
                known = [*known, (g, close_hint)]  # no recognised slip: say that it is close
            c.expect(f"{case}: {name}", inputs, g, e, hint, atol=atol, rtol=0, known=known)

    lib_cases = [  # (case, m, log_s, hint for mu, hint for sigma): the library is exact to 2e-6 here
        ("narrow, at the centre", 0.0, LOG_STD_MIN, "tanh is odd: at m = 0 the mean is 0", "s = exp(log_s)"),
        (
            "unit width, at the centre",
            0.0,
            0.0,
            "tanh is odd: at m = 0 the mean is 0",
            "sigma_RL^2 = E[tanh(u)^2] - mu_RL^2 over u ~ N(m, s^2)",
        ),
        (
            "unit width, off centre",
            1.0,
            0.0,
            "mu_RL = E[tanh(u)], u = m + s z, z ~ N(0, 1)",
            "sigma_RL^2 = E[(tanh(u) - mu_RL)^2]",
        ),
        ("saturated", 4.0, -1.0, "near saturation the mean is just below 1", "and the std is tiny"),
        (
            "narrow, off centre",
            -1.5,
            -4.0,
            "mu_RL ~ tanh(m) when narrow",
            "sigma_RL ~ s tanh'(m) when narrow",
        ),
    ]
    for case, m, log_s, h_mu, h_sigma in lib_cases:
        e_mu, e_sigma = library(np.array([m]), np.array([log_s]))
        run(case, m, log_s, float(e_mu[0]), float(e_sigma[0]), 1e-5, h_mu, h_sigma)
    c.ok(
        "mu_RL and sigma_RL equal the library's nets.squashed_moments (to 1e-5) at the centre and off it, "
        f"narrow (log_s = {LOG_STD_MIN:g}), unit width and saturated (m = 4)"
    )

    rng = np.random.default_rng(10)
    m = rng.uniform(-3, 3, (64, 2))
    log_s = rng.uniform(LOG_STD_MIN, 0.0, (64, 2))
    e_mu, e_sigma = library(m, log_s)
    run(
        "a batch of (64, 2) policy outputs",
        m,
        log_s,
        e_mu,
        e_sigma,
        1e-5,
        "one mean per entry: give m and s a trailing axis for the nodes, m[..., None]",
        "one std per entry, of the shape of m",
    )
    inputs = "m of shape (64, 2) and -m, the same log_s"
    flipped = c.call(squashed_moments, "symmetry", inputs, -m, log_s.copy())
    f_mu, f_sigma = _pair(flipped, c, "symmetry", inputs, "(mu_rl, sigma_rl)")
    c.expect("symmetry: mu_RL(-m) = -mu_RL(m)", inputs, f_mu, -e_mu, "tanh is odd", atol=1e-5, rtol=0)
    c.expect(
        "symmetry: sigma_RL(-m) = sigma_RL(m)", inputs, f_sigma, e_sigma, "tanh is odd", atol=1e-5, rtol=0
    )
    c.ok("a (64, 2) batch of SAC outputs (log_s in [-5, 0]) entry by entry; mu_RL odd and sigma_RL even in m")

    for m_w in (0.0, 0.5, 1.0):
        t_mu, t_sigma = _tanh_moments_on_a_grid(m_w, math.exp(LOG_STD_MAX))
        run(
            f"the widest policy, m = {m_w:g}",
            m_w,
            LOG_STD_MAX,
            t_mu,
            t_sigma,
            1e-2,
            "at s = e the distribution of tanh(u) piles up near -1 and 1",
            "sigma_RL approaches 1 as the policy widens",
        )
    c.ok(
        f"at the widest policy the network allows (log_s = {LOG_STD_MAX:g}) within 1e-2 of an independent "
        "trapezoid rule (32 Gauss-Hermite nodes are off by up to 7e-3 there)"
    )

    n = 400_000
    for m_mc, ls_mc in ((1.0, 0.0), (0.5, 0.5), (-2.0, -1.0)):
        u = m_mc + math.exp(ls_mc) * rng.standard_normal(n)
        t = np.tanh(u)
        inputs = f"m = {m_mc:g}, log_s = {ls_mc:g}; {n:,} samples of tanh(u)"
        got = c.call(squashed_moments, "Monte Carlo", inputs, np.array([m_mc]), np.array([ls_mc]))
        mu, sigma = (float(np.ravel(v)[0]) for v in _pair(got, c, "Monte Carlo", inputs, "(mu, sigma)"))
        se_mu = t.std() / math.sqrt(n)
        se_sigma = np.sqrt(max(np.mean((t - t.mean()) ** 4) - t.var() ** 2, 0.0) / n) / (2 * t.std())
        for name, g, e, se in (("mean", mu, t.mean(), se_mu), ("std", sigma, t.std(), se_sigma)):
            if abs(g - e) > 5 * se + 5e-4:
                c.fail(
                    f"Monte Carlo: {name} of tanh(u)",
                    inputs,
                    f"{e:.6g} +- {5 * se:.2g} (5 standard errors)",
                    g,
                    "your function must agree with sampling u ~ N(m, exp(log_s)^2) and averaging tanh(u)",
                )
    c.ok(
        "the moments agree with Monte Carlo (400,000 samples of tanh(u), 5 standard errors) at three policies"
    )
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex08: the TD target of the twin critics and the value term of Eq. (27) (dql)
# ----------------------------------------------------------------------------------------------
def _library_td_target(reward, done, q1_next, q2_next, gamma: float):
    """The target y that the library's critic step (diffusion.training._critic_step) regresses Q_1 and Q_2
    on, read off exactly: the critics are two parameter vectors at 0 (one Q per transition), the target
    critics return ``q1_next``, ``q2_next``, and one SGD step of rate B / 2 on mse(Q_1, y) + mse(Q_2, y)
    moves Q_1 from 0 to y. The chain that draws a' runs but the stand-in target critics ignore it."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    from types import SimpleNamespace

    import torch

    from drip_lite.diffusion import DiffusionConfig, chain_steps
    from drip_lite.diffusion.training import _critic_step

    B = reward.shape[0]

    class TableCritic(torch.nn.Module):
        def __init__(self, fixed=None):
            super().__init__()
            self.q1 = torch.nn.Parameter(torch.zeros(B, dtype=reward.dtype))
            self.q2 = torch.nn.Parameter(torch.zeros(B, dtype=reward.dtype))
            self.fixed = fixed

        def forward(self, obs, action):
            return self.fixed if self.fixed is not None else (self.q1, self.q2)

    critic, target = TableCritic(), TableCritic((q1_next.detach(), q2_next.detach()))
    model = SimpleNamespace(
        spec=SimpleNamespace(prior_start=False),
        encoder=lambda obs: torch.zeros(B, 1),
        eps=lambda a, k, h: torch.zeros_like(a),
        alpha_bars=COSINE,
    )
    batch = {"obs": None, "action": None, "next_obs": None, "reward": reward, "done": done}
    opt = torch.optim.SGD(critic.parameters(), lr=B / 2)
    config = DiffusionConfig(gamma=gamma, max_grad_norm=None)
    _critic_step(
        model, critic, target, opt, None, batch, chain_steps([100, 0], COSINE), torch.Generator(), config
    )
    return critic.q1.detach().clone()


class _GivenTwinQ:
    """Twin critics whose values are given: Q_i(h, a) = h[:, i] + a . h[:, 2 + 2 i : 4 + 2 i] (so
    Q_i = h[:, i] at a = 0, and dQ_i/da = h[:, 2 + 2 i : 4 + 2 i]); a stand-in for diffusion.Critic.q."""

    def __call__(self, h, a):
        return h[:, 0] + (a * h[:, 2:4]).sum(-1), h[:, 1] + (a * h[:, 4:6]).sum(-1)

    def requires_grad_(self, flag: bool):  # no weights
        return self


def _library_value_term(h, a, lam: float):
    """(term, d term / d a) of the library's diffusion.q_value_term with the given twin critics, the action
    ``a`` as a_hat0 (an empty DDIM chain: no denoising step)."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    from types import SimpleNamespace

    import torch

    from drip_lite.diffusion import q_value_term

    a = a.detach().clone().requires_grad_(True)
    model = SimpleNamespace(eps=None, config=SimpleNamespace(clip_sample=False))
    term, _ = q_value_term(model, SimpleNamespace(q=_GivenTwinQ()), h, None, a, [], lam)
    (grad,) = torch.autograd.grad(term, a)
    return term.detach(), grad


def _wrong_td_targets(r, d, q1, q2, gamma):
    """Recognised wrong TD targets on one case's inputs (numpy), most specific first, with their hints."""
    lo, hi = np.minimum(q1, q2), np.maximum(q1, q2)
    return [
        (r + gamma * lo, "a terminal transition has no next state: multiply the bootstrap by (1 - done)"),
        (r + gamma * d * lo, "the mask is (1 - done): done = 1 ends the return there"),
        (r + (1 - d) * lo, "discount the next value: y = r + gamma (1 - done) min Q'"),
        (gamma * (r + (1 - d) * lo), "the reward is not discounted: y = r + gamma (1 - done) min Q'"),
        (
            r + gamma * (1 - d) * hi,
            "the max of the twin critics overestimates: take their min (clipped double Q)",
        ),
        (r + gamma * (1 - d) * (q1 + q2) / 2, "take the min of the twin critics, not their mean"),
        (r + gamma * (1 - d) * q1, "use both target critics: min(Q'_1, Q'_2), not Q'_1 alone"),
        (r + gamma * (1 - d) * q2, "use both target critics: min(Q'_1, Q'_2), not Q'_2 alone"),
    ]


def _wrong_value_terms(q1, q2, lam):
    """Recognised wrong value terms (floats) on one case's Q values (numpy), with their hints."""
    q = np.minimum(q1, q2)
    scale = max(float(np.abs(q).mean()), 1e-8)
    with np.errstate(all="ignore"):
        return [
            (float(-lam * q.mean()), "divide by the batch's mean |Q-tilde| (detached): Diffusion-QL's scale"),
            (
                float(lam * q.mean() / scale),
                "the loss is minimised: the value term is -lambda Q, not +lambda Q",
            ),
            (float(-lam * q.mean() / abs(q.mean())), "normalise by the mean of |Q|, not by |mean Q|"),
            (
                float(-lam * np.mean(q / np.abs(q))),
                "normalise by the batch's mean |Q|, not each Q by its own |Q|",
            ),
            (
                float(-lam * np.maximum(q1, q2).mean() / np.abs(np.maximum(q1, q2)).mean()),
                "Q-tilde is the min of the twin critics, not the max",
            ),
            (
                float(-lam * ((q1 + q2) / 2).mean() / np.abs((q1 + q2) / 2).mean()),
                "Q-tilde is the min of the twin critics, not their mean",
            ),
            (float(-lam * q1.mean() / np.abs(q1).mean()), "Q-tilde = min(Q_1, Q_2), not Q_1 alone"),
            (float(-q.mean() / scale), "multiply by the lambda you are given"),
            (float(-q.mean() / (lam * scale)), "lambda multiplies the term; it does not divide it"),
        ]


def _wrong_value_gradients(h, a, lam: float) -> list[tuple[np.ndarray, str]]:
    """Gradients (with respect to the action) of recognised wrong value terms, with their hints: the
    normaliser left in the graph, and the twin critics combined otherwise than by their min."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    import torch

    def grad_of(combine, detach: bool = True):
        x = a.detach().clone().requires_grad_(True)
        q = combine(*_GivenTwinQ()(h, x))
        scale = q.abs().mean().clamp_min(1e-8)
        (g,) = torch.autograd.grad(-lam * q.mean() / (scale.detach() if detach else scale), x)
        return _as_float64(g)

    return [
        (
            grad_of(torch.min, detach=False),
            "the normaliser mean |Q-tilde| is a constant: .detach() it (with Q of one sign, its gradient "
            "cancels the term's)",
        ),
        (grad_of(lambda q1, q2: (q1 + q2) / 2), "Q-tilde is the min of the twin critics, not their mean"),
        (grad_of(torch.max), "Q-tilde is the min of the twin critics, not the max"),
        (grad_of(lambda q1, q2: q1), "Q-tilde = min(Q_1, Q_2), not Q_1 alone"),
    ]


@_exercise
def check_dql_value_term(td_target: Callable, value_term: Callable | None = None) -> bool:
    """Exercise 08. ``td_target(reward, done, q1_next, q2_next, gamma) -> y`` (B,), the target of the twin
    critics' TD step, and ``value_term(q1, q2, lam)`` -> the 0-d value term of Eq. (27) (dql), on torch
    tensors. Expected values: the library's critic step (diffusion.training._critic_step, its y read off
    exactly) and diffusion.q_value_term (value and gradient with respect to the action)."""
    # start-up time: torch (and the modules built on it) only for the checkers that need it
    import torch

    c = _Checker("check_dql_value_term (ex08)")
    f32 = torch.float32

    def t(x):
        return torch.as_tensor(np.asarray(x, dtype=np.float32))

    td_cases = [  # (case, reward, done, Q'_1, Q'_2, gamma, hint)
        (
            "a non-terminal transition",
            [1.0, -0.5, 0.0, 2.0],
            [0.0, 0.0, 0.0, 0.0],
            [10.0, 20.0, -5.0, 3.0],
            [10.0, 20.0, -5.0, 3.0],
            0.98,
            "y = r + gamma Q'(o', a') when the episode goes on",
        ),
        (
            "a terminal transition",
            [1.0, -0.5, 0.0, 2.0],
            [1.0, 1.0, 1.0, 1.0],
            [10.0, 20.0, -5.0, 3.0],
            [10.0, 20.0, -5.0, 3.0],
            0.98,
            "at done = 1 the return ends: y = r",
        ),
        (
            "the twin critics disagree",
            [0.5, 0.5, -1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
            [4.0, -2.0, 7.0, -6.0],
            [3.0, -1.0, 9.0, -8.0],
            0.98,
            "bootstrap from min(Q'_1, Q'_2), entry by entry (torch.min of two tensors)",
        ),
        (
            "another discount",
            [0.5, 1.0, -1.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [4.0, -2.0, 7.0, -6.0],
            [3.0, -1.0, 9.0, -8.0],
            0.5,
            "use the gamma you are given",
        ),
    ]
    rng = np.random.default_rng(8)
    B = 256
    td_cases.append(
        (
            "a batch of 256 transitions",
            rng.normal(-0.1, 0.5, B),
            (rng.random(B) < 0.1).astype(float),
            rng.normal(-20, 8, B),
            rng.normal(-20, 8, B),
            0.98,
            "y = r + gamma (1 - done) min(Q'_1, Q'_2), entry by entry",
        )
    )
    for case, r, d, q1n, q2n, gamma, hint in td_cases:
        r_t, d_t, q1_t, q2_t = t(r), t(d), t(q1n), t(q2n)
        inputs = (
            f"reward = {_show(r_t.numpy())}, done = {_show(d_t.numpy())}, q1_next = {_show(q1_t.numpy())}, "
            f"q2_next = {_show(q2_t.numpy())}, gamma = {gamma} (float32 tensors)"
        )
        got = c.call(td_target, case, inputs, r_t, d_t, q1_t, q2_t, gamma)
        if not torch.is_tensor(got):
            c.fail(case, inputs, "a torch tensor of shape (B,)", type(got).__name__, "stay in torch")
        expected = _library_td_target(r_t, d_t, q1_t, q2_t, gamma).numpy()
        c.expect(
            case,
            inputs,
            _as_float64(got),
            expected,
            hint,
            atol=1e-5,
            rtol=1e-5,
            known=_wrong_td_targets(
                *(np.asarray(x, dtype=np.float32).astype(np.float64) for x in (r, d, q1n, q2n)), gamma
            ),
        )
    c.ok(
        "y = r + gamma (1 - done) min(Q'_1, Q'_2) equals the target of the library's critic step "
        "(diffusion.training._critic_step): terminal and non-terminal transitions, twin critics that "
        "disagree, gamma = 0.98 and 0.5, a batch of 256 with 10 % terminal"
    )
    q1n = torch.tensor([3.0, -1.0, 2.0], requires_grad=True)
    q2n = torch.tensor([2.0, -4.0, 5.0], requires_grad=True)
    inputs = "reward = [0, 1, 0], done = [0, 0, 1], q1_next, q2_next that require grad (a network's output)"
    got = c.call(
        td_target,
        "the target is a constant",
        inputs,
        torch.zeros(3),
        torch.tensor([0.0, 0.0, 1.0]),
        q1n,
        q2n,
        0.98,
    )
    if torch.is_tensor(got) and got.requires_grad:
        c.fail(
            "the target is a constant",
            inputs,
            "a tensor without a graph",
            "a tensor that requires grad",
            "TD regresses Q on a fixed y: compute it under torch.no_grad() (or .detach() it), as the "
            "library does",
        )
    c.ok("the target carries no graph (semi-gradient TD: no gradient flows into the target critics)")

    if value_term is None:
        return c.done()
    lam1 = 1.0
    v_cases = [  # (case, Q_1, Q_2, lambda, hint)
        ("one transition", [5.0], [7.0], lam1, "-lambda min(Q_1, Q_2) / mean |min(Q_1, Q_2)|: here -lambda"),
        (
            "the twin critics disagree",
            [1.0, 4.0, -2.0, 3.0],
            [2.0, 3.0, -1.0, 5.0],
            lam1,
            "Q-tilde = min(Q_1, Q_2)",
        ),
        (
            "Q of both signs",
            [-3.0, 1.0, 4.0, -1.0],
            [-3.0, 1.0, 4.0, -1.0],
            lam1,
            "the normaliser is mean |Q-tilde|",
        ),
        ("lambda = 2.5", [1.0, 4.0, -2.0, 3.0], [2.0, 3.0, -1.0, 5.0], 2.5, "the term scales with lambda"),
        ("every Q is zero", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], lam1, "clamp the normaliser: mean |Q| >= 1e-8"),
        (
            "a batch of 256, Q ~ -30",
            rng.normal(-30, 10, B),
            rng.normal(-30, 10, B),
            lam1,
            "min, mean, normalise",
        ),
        (
            "Q of both signs, batch of 256",
            rng.normal(2, 10, B),
            rng.normal(2, 10, B),
            1.5,
            "min, mean, normalise",
        ),
    ]
    for case, q1, q2, lam, hint in v_cases:
        q1, q2 = np.asarray(q1, dtype=np.float32), np.asarray(q2, dtype=np.float32)
        n = q1.size
        slopes = rng.normal(size=(n, 4)).astype(np.float32)  # dQ_i / da of the stand-in critics
        h = torch.as_tensor(np.column_stack([q1, q2, slopes]))
        a = torch.zeros(n, 2, dtype=f32, requires_grad=True)
        qq1, qq2 = _GivenTwinQ()(h, a)
        shown = (
            f"q1 = {_show(q1)}, q2 = {_show(q2)}" if n <= 8 else f"q1, q2: {n} values around {q1.mean():.3g}"
        )
        inputs = f"{shown} (float32 tensors that depend on the action a), lam = {lam}"
        got = c.call(value_term, case, inputs, qq1, qq2, lam)
        if not torch.is_tensor(got) or got.ndim != 0:
            what = f"a tensor of shape {tuple(got.shape)}" if torch.is_tensor(got) else type(got).__name__
            c.fail(
                case,
                inputs,
                "a 0-d torch tensor",
                what,
                "the value term is one number: a mean over the batch",
            )
        expected, grad_expected = _library_value_term(h, a, lam)
        known = _wrong_value_terms(q1.astype(np.float64), q2.astype(np.float64), lam)
        c.expect(case, inputs, _as_float64(got), float(expected), hint, atol=1e-6, rtol=1e-5, known=known)
        if not got.requires_grad:
            c.fail(
                f"{case}: the term keeps the graph",
                inputs,
                "a tensor with requires_grad (the actor learns from dQ/da)",
                "a tensor without a graph",
                "stay in torch from Q to the term: no .item(), .numpy() or torch.no_grad()",
            )
        (grad,) = torch.autograd.grad(got, a, allow_unused=True)
        grad = torch.zeros_like(a) if grad is None else grad
        c.expect(
            f"{case}: the gradient with respect to the action",
            inputs,
            _as_float64(grad),
            _as_float64(grad_expected),
            "the term must depend on the actions through Q-tilde = min(Q_1, Q_2) only",
            atol=1e-6,
            rtol=1e-4,
            known=_wrong_value_gradients(h, a, lam),
        )
    c.ok(
        "the value term -lambda mean(min(Q_1, Q_2)) / mean |min(Q_1, Q_2)| equals the library's "
        "diffusion.q_value_term: one transition, disagreeing critics, Q of both signs, lambda = 2.5, every "
        "Q zero (the 1e-8 clamp), batches of 256 around -30 and of both signs"
    )
    c.ok("its gradient with respect to the action is the library's (the normaliser detached)")
    return c.done()


# ----------------------------------------------------------------------------------------------
# ex09: the paired scene bootstrap of the paper's claims (report.paired_difference)
# ----------------------------------------------------------------------------------------------
def _outcomes(fractions: np.ndarray, trials: int) -> np.ndarray:
    """Episode outcomes (seeds, scenes, trials) with the given success fraction of each scene (seeds,
    scenes): the first round(fraction * trials) trials succeed."""
    counts = np.rint(np.asarray(fractions) * trials).astype(int)
    return (np.arange(trials) < counts[..., None]).astype(np.float64)


def _library_paired_difference(success_a, success_b, n_boot: int, seed: int) -> tuple[float, float, float]:
    """report.paired_difference on result documents holding these outcomes' per-scene fractions."""
    from drip_lite import report

    def docs(success):
        frac = np.asarray(success, dtype=np.float64).mean(-1)
        return [{"per_scene": list(f), "levels": ["normal"] * frac.shape[1]} for f in frac]

    return report.paired_difference(docs(success_a), docs(success_b), "overall", n_boot=n_boot, seed=seed)


def _bootstrap_variants(success_a, success_b, n_boot: int, seed: int) -> dict[str, np.ndarray]:
    """Bootstrap replicates of A - B (n_boot,) under the right scheme and under recognised wrong ones, all
    with the library's order of draws where they share it."""
    a, b = (np.asarray(x, dtype=np.float64) for x in (success_a, success_b))
    fa, fb = a.mean(-1), b.mean(-1)
    S_a, n = fa.shape
    S_b = fb.shape[0]
    out = {k: np.empty(n_boot) for k in ("right", "unpaired", "no seeds", "episodes", "episodes unpaired")}
    rng = np.random.default_rng(seed)
    for i in range(n_boot):
        c = rng.integers(0, n, n)
        sa, sb = rng.integers(0, S_a, S_a), rng.integers(0, S_b, S_b)
        out["right"][i] = fa[sa][:, c].mean() - fb[sb][:, c].mean()
    rng = np.random.default_rng(seed)
    for i in range(n_boot):
        ca, cb = rng.integers(0, n, n), rng.integers(0, n, n)
        sa, sb = rng.integers(0, S_a, S_a), rng.integers(0, S_b, S_b)
        out["unpaired"][i] = fa[sa][:, ca].mean() - fb[sb][:, cb].mean()
    rng = np.random.default_rng(seed)
    for i in range(n_boot):
        c = rng.integers(0, n, n)
        out["no seeds"][i] = fa[:, c].mean() - fb[:, c].mean()
    ea, eb = a.reshape(S_a, -1), b.reshape(S_b, -1)  # episodes, scenes and trials flattened
    m = ea.shape[1]
    rng = np.random.default_rng(seed)
    for i in range(n_boot):
        e = rng.integers(0, m, m)
        sa, sb = rng.integers(0, S_a, S_a), rng.integers(0, S_b, S_b)
        out["episodes"][i] = ea[sa][:, e].mean() - eb[sb][:, e].mean()
    rng = np.random.default_rng(seed)
    for i in range(n_boot):
        e_a, e_b = rng.integers(0, m, m), rng.integers(0, m, m)
        sa, sb = rng.integers(0, S_a, S_a), rng.integers(0, S_b, S_b)
        out["episodes unpaired"][i] = ea[sa][:, e_a].mean() - eb[sb][:, e_b].mean()
    return out


_PAIRED_HINTS = {
    "unpaired": "the scenes are resampled separately for A and B: draw one set of scene indices per "
    "replicate and use it for both methods (paired), so that scene difficulty cancels in the difference",
    "no seeds": "the seeds are not resampled: draw each method's seeds with replacement too "
    "(independently), or the interval hides how much training seeds disagree",
    "episodes": "this resamples episodes: the trials of one scene are not independent, so the scene is the "
    "unit; average each scene's trials first, then resample scenes",
    "episodes unpaired": "this resamples episodes (and not in pairs): average each scene's trials "
    "first, then resample scenes, one draw for both methods",
    "90 %": "this is a 90 % interval: the 95 % CI runs from the 2.5 % to the 97.5 % quantile",
    "percent as fraction": "np.percentile takes percents (2.5, 97.5); np.quantile takes fractions "
    "(0.025, 0.975)",
    "normal": "a percentile bootstrap: the quantiles of the replicates, not the mean +- 1.96 standard "
    "deviations",
    "replicate mean": "the first value is the observed difference, mean(A) - mean(B), not the mean of the "
    "bootstrap replicates",
    "percent": "return fractions (0.05), not percent (5.0)",
}


def _paired_known(success_a, success_b, n_boot: int, seed: int, expected) -> list[tuple[Any, str]]:
    """Recognised wrong (mean, lo, hi) on one case, exact for the library's order of draws."""
    reps = _bootstrap_variants(success_a, success_b, n_boot, seed)
    mean = expected[0]
    right = reps["right"]
    known = [
        ((mean, *np.quantile(right, [0.05, 0.95])), _PAIRED_HINTS["90 %"]),
        ((mean, *np.quantile(right, [0.00025, 0.00975])), _PAIRED_HINTS["percent as fraction"]),
        ((mean, mean - 1.96 * right.std(), mean + 1.96 * right.std()), _PAIRED_HINTS["normal"]),
        ((float(right.mean()), *expected[1:]), _PAIRED_HINTS["replicate mean"]),
        (tuple(100 * np.asarray(expected)), _PAIRED_HINTS["percent"]),
    ]
    for name in ("unpaired", "no seeds", "episodes", "episodes unpaired"):
        known.append(((mean, *np.quantile(reps[name], [0.025, 0.975])), _PAIRED_HINTS[name]))
    return known


def _paired_resembles(got, expected, known) -> str | None:
    """For an answer drawn in another order than the library's: the hint of the known interval that it is
    closest to, within Monte-Carlo error (8 % of that interval's width), or the draw-order hint when that
    is the right interval; None when it resembles nothing known."""
    g = np.asarray(got, dtype=np.float64)

    def distance(value) -> float:  # in units of that interval's width; inf if the means differ
        v = np.asarray(value, dtype=np.float64)
        return float(np.max(np.abs(g - v)) / max(v[2] - v[1], 1e-12)) if abs(g[0] - v[0]) < 1e-9 else math.inf

    best, best_d = None, 0.08
    if distance(expected) < best_d:  # the right interval first: a normal interval is within MC error of it
        best = "draw order"
    else:
        for value, hint in known:
            if distance(value) < best_d:
                best, best_d = hint, distance(value)
    if best == "draw order":
        return (
            "your interval is the right one up to Monte-Carlo error, but not the library's for the same "
            "seed: one generator, np.random.default_rng(seed), and per replicate in turn the scenes, then "
            "A's seeds, then B's seeds, each as rng.integers(0, size, size)"
        )
    return best


@_exercise
def check_paired_difference(paired_difference: Callable) -> bool:
    """Exercise 09. ``paired_difference(success_a, success_b, n_boot=2000, seed=0) -> (mean, lo, hi)``:
    success(A) - success(B) with its 95 % percentile-bootstrap CI, scenes resampled in pairs and each
    method's seeds independently, on episode outcomes of shape (seeds, scenes, trials). Expected values:
    the library's report.paired_difference for the same seed."""
    c = _Checker("check_paired_difference (ex09)")
    rng = np.random.default_rng(9)
    T = 10
    base = rng.integers(0, 10, 40) / 10  # 40 scenes of very different difficulty
    cases = [  # (case, A's per-scene fractions (seeds, scenes), B's, n_boot, seed, hint)
        (
            "one method against itself (one seed)",
            base[None],
            base[None],
            2000,
            0,
            "the same scenes for A and B: every replicate's difference is 0",
        ),
        (
            "a constant gap on every scene",
            np.repeat((base + 0.1)[None], 3, 0).clip(0, 1),
            np.repeat(base[None], 2, 0),
            2000,
            0,
            "A succeeds on one more trial than B on every scene: the paired difference is the same in "
            "every replicate",
        ),
        (
            "seeds that disagree, scenes alike",
            np.array([[0.3] * 30, [0.5] * 30, [0.7] * 30]),
            np.array([[0.4] * 30]),
            2000,
            0,
            "all the uncertainty here is in A's three seeds: resample them",
        ),
    ]
    skill = rng.uniform(-2.5, 2.5, 60)  # a scene's difficulty, shared by both methods
    frac_a = 1 / (1 + np.exp(-(skill[None] + rng.normal(0.3, 0.4, (3, 60)))))
    frac_b = 1 / (1 + np.exp(-(skill[None] + rng.normal(0.0, 0.4, (3, 60)))))
    cases += [
        (
            "3 seeds against 3, 60 scenes",
            np.rint(frac_a * T) / T,
            np.rint(frac_b * T) / T,
            2000,
            0,
            "pool the seeds, resample scenes in pairs and each method's seeds, 2.5 % and 97.5 % quantiles",
        ),
        (
            "another seed and n_boot",
            np.rint(frac_a * T) / T,
            np.rint(frac_b * T) / T,
            500,
            7,
            "use the n_boot and seed you are given",
        ),
        (
            "3 seeds against 1",
            np.rint(frac_a * T) / T,
            np.rint(frac_b[:1] * T) / T,
            1000,
            3,
            "each method resamples its own seeds: A three, B one",
        ),
    ]
    for case, fa, fb, n_boot, seed, hint in cases:
        sa, sb = _outcomes(fa, T), _outcomes(fb, T)
        inputs = (
            f"success_a of shape {sa.shape}, success_b of shape {sb.shape} (seeds, scenes, trials; 1 = "
            f"parked), n_boot = {n_boot}, seed = {seed}"
        )
        got = c.call(paired_difference, case, inputs, sa.copy(), sb.copy(), n_boot, seed)
        try:
            got_v = np.asarray(got, dtype=np.float64)
        except (TypeError, ValueError):
            got_v = np.asarray([np.nan])
        if got_v.shape != (3,):
            c.fail(case, inputs, "a tuple (mean, lo, hi)", _show(got), "return three numbers: (mean, lo, hi)")
        expected = _library_paired_difference(sa, sb, n_boot, seed)
        if _mismatch(got_v, expected, atol=1e-12, rtol=1e-9) is None:
            continue
        known = _paired_known(sa, sb, n_boot, seed, expected)
        if n_boot != 2000 or seed != 0:
            known.append(
                (_library_paired_difference(sa, sb, 2000, 0), "use the n_boot and seed you are given")
            )
        hint = _recognised(got_v, known, 1e-12, 1e-9) or _paired_resembles(got_v, expected, known) or hint
        c.expect(case, inputs, got_v, expected, hint, atol=1e-12, rtol=1e-9)
    c.ok("a method against itself gives (0, 0, 0); a constant gap on every scene gives a zero-width interval")
    c.ok("seeds that disagree widen the interval (each method's seeds resampled)")
    c.ok(
        "(mean, lo, hi) equal the library's report.paired_difference for the same seed: 3 seeds against 3 "
        "and against 1, 60 scenes of shared difficulty, n_boot = 2000, 1000 and 500, seeds 0, 3 and 7"
    )
    return c.done()
