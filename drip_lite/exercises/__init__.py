"""Classroom exercises: checkers and reference solutions for ``notebooks/exercises/``.

A notebook defines the student's function with a blank body that raises
``NotImplementedError("exercise: ...")``, passes it through :func:`fill_blank` (which swaps in the
reference of :mod:`drip_lite.exercises.solutions` when ``DRIP_SOLUTIONS=1``, the mode ``make test``
runs them in), then hands it to its checker in :mod:`drip_lite.exercises.checkers`. A checker raises
:class:`ExerciseFailed` with one message, shown once by the traceback: which case failed (input,
expected, got) and one hint, the one for the slip it recognised when it recognises one; on success it
prints what it verified. notebooks/exercises/README.md is the instructor's page.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

from drip_lite.exercises import solutions
from drip_lite.exercises.checkers import (
    ExerciseFailed,
    check_csc_words,
    check_dql_value_term,
    check_eps_target_and_ddim_step,
    check_k_star_and_grid,
    check_mean_weights,
    check_paired_difference,
    check_prior_aligned_training_step,
    check_squashed_moments,
    check_trajectory_metrics,
    check_truncated_ddim,
)

SOLUTIONS_ENV_VAR = "DRIP_SOLUTIONS"

F = TypeVar("F", bound=Callable)


def solutions_enabled() -> bool:
    """Whether ``DRIP_SOLUTIONS=1`` asks the exercise notebooks to use the reference solutions."""
    value = os.environ.get(SOLUTIONS_ENV_VAR, "").strip()
    if value not in ("", "0", "1"):
        raise ValueError(f"{SOLUTIONS_ENV_VAR} is {value!r}; expected 1 (use the solutions), 0 or unset")
    return value == "1"


def fill_blank(fn: F) -> F:
    """``fn`` itself, or with ``DRIP_SOLUTIONS=1`` the reference solution of the same name."""
    if not solutions_enabled():
        return fn

    reference = getattr(solutions, fn.__name__, None)
    if reference is None:
        raise ValueError(f"no reference solution named {fn.__name__!r} in drip_lite.exercises.solutions")
    print(f"{SOLUTIONS_ENV_VAR}=1: {fn.__name__} is the reference solution")
    return reference


__all__ = [
    "ExerciseFailed",
    "check_csc_words",
    "check_dql_value_term",
    "check_eps_target_and_ddim_step",
    "check_k_star_and_grid",
    "check_mean_weights",
    "check_paired_difference",
    "check_prior_aligned_training_step",
    "check_squashed_moments",
    "check_trajectory_metrics",
    "check_truncated_ddim",
    "fill_blank",
    "solutions_enabled",
]
