"""Evaluation: the one harness every table uses (issue 7; paper Tables II-III).

For now it holds the batched episode runner used to calibrate the levels (environment.md) and the
success table by kind and level; the policy interface, bootstrap CIs and trajectory metrics join it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drip_lite.env import RUNNING, SUCCESS, ParkingCore
from drip_lite.scenes import Scene


def run_policy_episodes(
    scenes: Sequence[Scene],
    policy=None,
    episodes_per_scene: int = 1,
    seed: int = 0,
    wave: int = 256,
    **core_kwargs,
) -> dict[str, np.ndarray]:
    """Run ``episodes_per_scene`` episodes on each scene, ``wave`` at a time in one :class:`ParkingCore`.

    ``policy(target (K, 6), rng) -> actions (K, 2)``; None = the uniform-random policy of issue 4
    (actions uniform in [-1, 1]^2). Returns per-episode arrays: scene, success, termination code,
    steps, path_length, gear_shifts, used_expansion. Used to calibrate the levels (environment.md).
    """
    rng = np.random.default_rng(seed)
    queue = np.repeat(np.arange(len(scenes)), episodes_per_scene)
    out = {
        k: []
        for k in ("scene", "success", "termination", "steps", "path_length", "gear_shifts", "used_expansion")
    }
    core = None
    for begin in range(0, len(queue), wave):
        picks = queue[begin : begin + wave]
        if core is None or core.n != len(picks):
            core = ParkingCore(scenes, len(picks), **core_kwargs)
        core.reset(np.arange(len(picks)), picks)
        live = np.ones(len(picks), dtype=bool)
        final = {
            k: np.zeros(len(picks), dtype=v.dtype)
            for k, v in (
                ("status", core.status),
                ("steps", core.steps),
                ("path_length", core.path_length),
                ("gear_shifts", core.gear_shifts),
                ("used_expansion", core.used_expansion),
            )
        }
        while live.any():
            if policy is None:
                actions = rng.uniform(-1.0, 1.0, size=(len(picks), 2))
            else:
                actions = np.asarray(policy(core.target(core.pose, core.scene_goal[core.scene]), rng))
            core.step(actions)
            ended = live & (core.status != RUNNING)
            for k in final:
                arr = core.status if k == "status" else getattr(core, k)
                final[k][ended] = arr[ended]
            live &= ~ended
            # finished envs restart their scene so that stepping them stays harmless; their result is kept
            if ended.any():
                core.reset(np.flatnonzero(ended), picks[ended])
        out["scene"].append(picks)
        out["success"].append(final["status"] == SUCCESS)
        out["termination"].append(final["status"])
        for k in ("steps", "path_length", "gear_shifts", "used_expansion"):
            out[k].append(final[k])
    return {k: np.concatenate(v) for k, v in out.items()}


def success_by_level(scenes: Sequence[Scene], results: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Success rate per (kind, level) and per level from :func:`run_policy_episodes` results."""
    kinds = np.array([s.kind for s in scenes])[results["scene"]]
    levels = np.array([s.level for s in scenes])[results["scene"]]
    table: dict[str, dict[str, float]] = {}
    for level in ("normal", "medium", "hard"):
        row = {}
        for kind in ("bay", "parallel"):
            sel = (levels == level) & (kinds == kind)
            row[kind] = float(results["success"][sel].mean()) if sel.any() else float("nan")
        sel = levels == level
        row["all"] = float(results["success"][sel].mean()) if sel.any() else float("nan")
        row["episodes"] = int(sel.sum())
        table[level] = row
    return table
