"""The policy registry: a name or a checkpoint file to the policy object it stands for, in one place
above the learners and the harness (for the CLI, the pipeline and the notebooks).

Built-in names are the reference rows and the planners (:data:`BUILTIN_POLICIES`); a checkpoint file is
read by its kind: ``sac`` -> :class:`~drip_lite.sac.SACPolicy`, ``ppo`` ->
:class:`~drip_lite.ppo.PPOPolicy`, one of the seven diffusion methods ->
:class:`~drip_lite.diffusion.DiffusionPolicy`. The harness (:mod:`drip_lite.evaluate`) runs whatever
object it is given and loads nothing by kind.
"""

from __future__ import annotations

import os
from pathlib import Path

from drip_lite import diffusion
from drip_lite.checkpoints import load_checkpoint
from drip_lite.planners import HYBRID_ASTAR_POLICIES, HybridAStarPolicy, SearchPolicy
from drip_lite.policy import ExpansionOnlyPolicy, Policy, RandomPolicy
from drip_lite.ppo import PPOPolicy
from drip_lite.sac import SACPolicy

BUILTIN_POLICIES = ("random", "expansion_only", "search", "hybrid_astar", "hybrid_astar_generous")
"""hybrid_astar: Hybrid A* at the paper-like budget (150 expansions / 0.5 s per scene); _generous: at
the generous one (5,000 / 60 s); :data:`drip_lite.planners.HYBRID_ASTAR_POLICIES`"""


def load_checkpoint_policy(path: str | os.PathLike, **kwargs) -> Policy:
    """The evaluation policy stored in ``path`` (dispatch on the checkpoint's kind)."""
    ck = load_checkpoint(path)
    if ck["kind"] == "sac":
        return SACPolicy.from_checkpoint(ck, **kwargs)
    if ck["kind"] == "ppo":
        return PPOPolicy.from_checkpoint(ck, **kwargs)
    return diffusion.policy_from_checkpoint(ck, **kwargs)  # refuses a kind that is none of the methods


def load_policy(spec: str, **kwargs) -> Policy:
    """A built-in policy by name (:data:`BUILTIN_POLICIES`) or a checkpoint file (SAC, PPO or a diffusion
    method). A missing file or unknown name is refused with the choices."""
    if spec in ("random", "expansion_only"):
        if kwargs:
            raise ValueError(f"policy {spec!r} takes no options; got {sorted(kwargs)}")
        return RandomPolicy() if spec == "random" else ExpansionOnlyPolicy()
    if spec == "search":
        return SearchPolicy(**kwargs)
    if spec in ("hybrid_astar", "hybrid_astar_generous"):
        return HybridAStarPolicy(**{"budget": HYBRID_ASTAR_POLICIES[spec], "name": spec, **kwargs})
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(
            f"--policy {spec!r} is neither a built-in policy ({', '.join(BUILTIN_POLICIES)}) nor an existing "
            "checkpoint file"
        )
    return load_checkpoint_policy(path, **kwargs)
