"""The policy interface, at the bottom so that every layer can implement it: a learner (SAC, PPO, the
diffusion methods) or a planner is a policy without importing the harness that measures it.

The harness (:mod:`drip_lite.evaluate`) runs any object with ``act(obs, rng)`` and, optionally,
``begin(rows, scenes, scene_indices)``; nothing here loads, trains or scores.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # for the annotations only: the bottom layer imports nothing of the world
    from drip_lite.scenes import Scene


@runtime_checkable
class Policy(Protocol):
    """What the harness needs of a policy. ``act`` gets the batched observation dict of all N rows (as
    :meth:`drip_lite.env.ParkingCore.observe` returns it) and the harness's seeded generator, and returns
    (N, 2) actions in [-1, 1]^2 = (step length, steering), normalised. ``begin`` is told when new episodes
    start in rows ``rows`` on ``scenes[scene_indices]`` (planners plan there; learned policies ignore it)."""

    name: str

    def begin(self, rows: np.ndarray, scenes: Sequence[Scene], scene_indices: np.ndarray) -> None: ...

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray: ...


class BasePolicy:
    """Convenience base: a no-op ``begin``."""

    name = "policy"

    def begin(self, rows: np.ndarray, scenes: Sequence[Scene], scene_indices: np.ndarray) -> None:
        return None

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError


class RandomPolicy(BasePolicy):
    """Actions uniform in [-1, 1]^2 (the reference row ``random``; environment.md, "Levels")."""

    name = "random"

    def act(self, obs, rng):
        return rng.uniform(-1.0, 1.0, size=(len(obs["target"]), 2))


class ExpansionOnlyPolicy(BasePolicy):
    """The zero action: the car stands still, so only the Reeds-Shepp shortcut from the start can park
    (the reference row ``expansion_only``)."""

    name = "expansion_only"

    def act(self, obs, rng):
        return np.zeros((len(obs["target"]), 2))


def checked_sigma_scale(value: object) -> float:
    """``sigma_scale`` tau of a prior-started policy (SAC's Gaussian reading, a diffusion chain's prior start)
    as a float: a finite real number > 0 (bools refused), else ValueError."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and np.isfinite(value) and value > 0
    if not ok:
        raise ValueError(f"sigma_scale is {value!r}; expected a positive number")
    return float(value)
