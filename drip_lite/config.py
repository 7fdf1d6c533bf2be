"""Configuration: the run profile (``ci`` | ``quick`` | ``full``) and, per algorithm, a dataclass of
documented settings whose defaults come from the paper's Table I where it gives one.

Notebooks read the profile once, in their first code cell, with :func:`profile_from_env`; everything
costly takes its budget from that profile (ARCHITECTURE.md, "Profiles").
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Literal

Profile = Literal["ci", "quick", "full"]
PROFILES: tuple[str, ...] = ("ci", "quick", "full")
PROFILE_ENV_VAR = "DRIP_PROFILE"
PIPELINE_ONLY_PROFILES: tuple[str, ...] = ("paper", "classic")
"""profiles of the pipeline alone (``reproduce --no-notebooks``, ``pipeline-worker``): ``paper`` = Table I's
budgets for a GPU; ``classic`` = the reproduction on the classic splits and prior that ``full`` replaced
(its results in ``data/results/``)"""
PLAN_GROUPS: tuple[str, ...] = (
    "headline",
    "budget",
    "frozen",
    "recipe",
    "k_sweep",
    "ablation",
    "hope",
    "dp_best",
)
"""the groups of the pipeline's plan (``drip_lite.pipeline.experiment_plan``), in the order workers take
them (``GROUP_PRIORITY``); ``pipeline-worker --groups`` picks some"""
HIDDEN_DTYPES: tuple[str, ...] = ("float32", "bfloat16")
"""the values of ``SACConfig.hidden_dtype`` (here, without torch, for the CLI's choices)"""

BUDGET_SWEEP_METHODS: tuple[str, ...] = ("dp", "prior_init_only", "drip_il")
"""the diffusion methods of the budget sweep (the pipeline trains them at several step budgets; the report
draws their curves)"""


def check_profile(name: str) -> Profile:
    """Return ``name`` if it is a known profile, else raise a ValueError that lists the choices."""
    if name not in PROFILES:
        raise ValueError(f"profile is {name!r}; expected one of {', '.join(PROFILES)}")
    return name  # type: ignore[return-value]


def profile_from_env(default: str = "full") -> Profile:
    """The profile named by the ``DRIP_PROFILE`` environment variable (``full`` when unset)."""
    return check_profile(os.environ.get(PROFILE_ENV_VAR, default).strip() or default)


@dataclass
class DiffusionScheduleConfig:
    """The noise schedule shared by every diffusion method (paper, Table I)."""

    K: int = 100
    """diffusion train steps ("DDIM train steps", Table I)"""
    inference_steps: int = 25
    """DDIM inference steps (Table I); k* is chosen on this grid"""
    schedule: Literal["cosine", "linear"] = "cosine"
    """noise schedule (Table I: cosine; the [1e-4, 0.02] beta range belongs to the linear one)"""
    cosine_s: float = 0.008
    """offset s of Nichol & Dhariwal's cosine schedule"""
    max_beta: float = 0.999
    """clip of beta_k in the cosine schedule (Nichol & Dhariwal)"""
    beta_start: float = 1e-4
    """beta_1 of the linear schedule (Table I, "DDIM beta_k range")"""
    beta_end: float = 0.02
    """beta_K of the linear schedule (Table I)"""
