"""Episodes: a policy driven through the batched env, the one loop every measurement and every training
check runs (:func:`run_episodes`), and the success fractions read off its episodes.

It sits below the learners and the harness: SAC's and PPO's validation checks run episodes here without
importing the harness (:mod:`drip_lite.evaluate`) that turns them into result documents.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from tqdm import tqdm

from drip_lite.env import RUNNING, SUCCESS, EnvConfig, ParkingCore, chunk_counts
from drip_lite.policy import Policy
from drip_lite.scenes import LEVEL_NAMES, Scene

EPISODE_KEYS = (
    "scene",
    "trial",
    "success",
    "termination",
    "steps",
    "path_length",
    "gear_shifts",
    "used_expansion",
)


MAX_EPISODES = 20_000_000
"""episodes one :func:`run_episodes` call may run (scenes x trials): its per-episode results and queues
take ~``EPISODE_BYTES`` each, so this bounds them near 1.5 GB (the paper's protocol is 2,100: 210 scenes x
10 trials; 20 M episodes are days of CPU at ~10 ms each)"""
EPISODE_BYTES = 75
"""[bytes] per episode: 5 int64 / float64 result arrays, the scene and trial queues, success and the
expansion flag, and summarize's per-episode copies"""


def run_episodes(
    policy: Policy,
    scenes: Sequence[Scene],
    trials: int = 10,
    seed: int = 0,
    wave: int = 256,
    config: EnvConfig | None = None,
    analytic_expansion: bool = True,
    progress: bool = False,
    keep_trajectories: bool = False,
) -> dict[str, np.ndarray]:
    """Run ``trials`` episodes of ``policy`` on every scene, at most ``wave`` at once. Returns per-episode
    arrays (episode order: scene-major, then trial): scene, trial, success, termination (index into
    ``env.TERMINATIONS``), steps, path_length [m], gear_shifts, used_expansion; with
    ``keep_trajectories`` also ``trajectories``, a list of (T + 1, 3) pose arrays (expansion paths
    densely sampled). The same seed gives the same numbers."""
    if trials < 1:
        raise ValueError(f"trials is {trials!r}; expected a positive integer")
    if not scenes:
        raise ValueError("scenes is empty; expected at least one Scene")
    n_ep = len(scenes) * trials
    if n_ep > MAX_EPISODES:
        raise ValueError(
            f"{trials} trials on {len(scenes)} scenes are {n_ep:,} episodes; at most {MAX_EPISODES:,} per "
            f"evaluation (each keeps its results in memory, ~{EPISODE_BYTES} bytes): at most "
            f"{MAX_EPISODES // len(scenes):,} trials here; run more with other seeds and pool them"
        )
    rng = np.random.default_rng(seed)
    queue_scene = np.repeat(np.arange(len(scenes)), trials)
    queue_trial = np.tile(np.arange(trials), len(scenes))
    n = min(wave, n_ep)
    core = ParkingCore(scenes, n, config=config, analytic_expansion=analytic_expansion)
    out = {k: np.zeros(n_ep, dtype=np.int64) for k in ("steps", "gear_shifts", "termination")}
    out["path_length"] = np.zeros(n_ep)
    out["used_expansion"] = np.zeros(n_ep, dtype=bool)
    trajectories: list = [None] * n_ep if keep_trajectories else []
    episode = np.arange(n)  # episode index each row runs (-1 = idle)
    core.reset(np.arange(n), queue_scene[:n])
    policy.begin(np.arange(n), scenes, queue_scene[:n])
    next_ep = n
    bar = tqdm(
        total=n_ep, desc=f"evaluate {getattr(policy, 'name', 'policy')}", unit="ep", disable=not progress
    )
    while (episode >= 0).any():
        actions = np.asarray(policy.act(core.observe(), rng), dtype=np.float64)
        if actions.shape != (n, 2):
            raise ValueError(
                f"policy {policy.name!r} returned actions of shape {actions.shape}; expected ({n}, 2)"
            )
        actions = np.where((episode >= 0)[:, None], actions, 0.0)
        core.step(actions)
        ended = np.flatnonzero((episode >= 0) & (core.status != RUNNING))
        if ended.size == 0:
            continue
        ep = episode[ended]
        out["termination"][ep] = core.status[ended]
        out["steps"][ep] = core.steps[ended]
        out["path_length"][ep] = core.path_length[ended]
        out["gear_shifts"][ep] = core.gear_shifts[ended]
        out["used_expansion"][ep] = core.used_expansion[ended]
        if keep_trajectories:
            for row, e in zip(ended.tolist(), ep.tolist(), strict=True):
                trajectories[e] = episode_trajectory(core, row)
        bar.update(ended.size)
        take = min(ended.size, n_ep - next_ep)
        fresh, idle = ended[:take], ended[take:]
        episode[fresh] = np.arange(next_ep, next_ep + take)
        next_ep += take
        episode[idle] = -1
        # restart every ended row (idle ones on their old scene, harmless); only fresh rows are told
        core.reset(
            ended,
            np.where(episode[ended] >= 0, queue_scene[np.maximum(episode[ended], 0)], core.scene[ended]),
        )
        # idle rows sit at the step budget, so the core never tries the expansion for them again
        core.steps[idle] = core.config.max_steps
        if take:
            policy.begin(fresh, scenes, queue_scene[episode[fresh]])
    bar.close()
    out["success"] = out["termination"] == SUCCESS
    out["scene"], out["trial"] = queue_scene, queue_trial
    if keep_trajectories:
        out["trajectories"] = trajectories
    return out


def episode_trajectory(core: ParkingCore, row: int) -> np.ndarray:
    """Rear-axle poses (T, 3) of row's finished episode: the pose after each policy step, then, when the
    analytic expansion parked it, the Reeds-Shepp path sampled densely (for drawing)."""
    traj = core.trajectory(row)
    if core.status[row] == SUCCESS and core.used_expansion[row] and row in core.expansion_paths:
        _, segs, _ = core.expansion_paths[row]
        n_chunks = int(chunk_counts(segs[None], core.config.max_step_length)[0])
        traj = np.concatenate([traj[: len(traj) - n_chunks], core.expansion_poses[row][1:]])
    return traj


def per_scene_success(results: dict[str, np.ndarray], n_scenes: int) -> np.ndarray:
    """(S,) success fraction of each scene over its trials."""
    s = np.bincount(results["scene"], weights=results["success"].astype(float), minlength=n_scenes)
    c = np.bincount(results["scene"], minlength=n_scenes)
    return s / np.maximum(c, 1)


def success_rates(results: dict[str, np.ndarray], scenes: Sequence[Scene]) -> dict[str, float]:
    """Success by level and ``overall``: the mean over a level's scenes of each scene's success fraction
    (:func:`per_scene_success`), so every scene weighs the same whatever its number of trials; nan for a
    level without scenes. The ``success_rate`` entry of a result document."""
    levels = np.array([s.level for s in scenes])
    frac = per_scene_success(results, len(scenes))
    rates = {}
    for name in (*LEVEL_NAMES, "overall"):
        sel = np.ones(len(scenes), bool) if name == "overall" else levels == name
        rates[name] = float(frac[sel].mean()) if sel.any() else float("nan")
    return rates
