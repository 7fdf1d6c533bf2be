"""Evaluation: the one harness every table uses (issue 7; paper Tables II-III).

Every scene of a set x ``trials`` episodes, batched through one :class:`~drip_lite.env.ParkingCore` (a
row that finishes takes the next queued episode), scored by the env's own success rule under the
50-step budget. Any policy plugs in through :class:`Policy`: ``act(obs, rng) -> actions`` on the batched
observation dict, plus an optional ``begin`` hook for planners that see the map.

Metrics (Table III): path length [m] (rear-axle arc length, expansion included), interaction steps,
gear shifts (sign changes of consecutive non-zero step lengths, the expansion's segments included), each
as Avg (over successful runs) and Avg-Best (per scene the best successful run, averaged over scenes with
one); success by level with a 95 % bootstrap CI over scenes (:func:`bootstrap_ci`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from drip_lite.files import REPO_ROOT, file_sha256, read_result_json, repo_relative, write_json
from drip_lite.policy import BasePolicy, ExpansionOnlyPolicy, Policy, RandomPolicy
from drip_lite.env import RUNNING, SUCCESS, TERMINATIONS, EnvConfig, ParkingCore, chunk_counts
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
    from tqdm import tqdm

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


def bootstrap_ci(
    per_scene: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean of ``per_scene`` values (e.g. a scene's success fraction over
    its trials), resampling scenes with replacement: trials of one scene are not independent, so scenes
    are the unit. Returns (lo, hi); (nan, nan) for an empty input."""
    x = np.asarray(per_scene, dtype=np.float64)
    if x.size == 0:
        return (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    a = (1.0 - level) / 2
    return (float(np.quantile(means, a)), float(np.quantile(means, 1 - a)))


def per_scene_success(results: dict[str, np.ndarray], n_scenes: int) -> np.ndarray:
    """(S,) success fraction of each scene over its trials."""
    s = np.bincount(results["scene"], weights=results["success"].astype(float), minlength=n_scenes)
    c = np.bincount(results["scene"], minlength=n_scenes)
    return s / np.maximum(c, 1)


def trajectory_metrics(results: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Table III: path_length [m], steps, gear_shifts, each {"avg": mean over successful runs, "avg_best":
    mean over scenes with a success of that scene's best (smallest) successful run}; nan when nothing
    succeeded."""
    ok = results["success"]
    table = {}
    for key in ("path_length", "steps", "gear_shifts"):
        v = np.asarray(results[key], dtype=np.float64)
        avg = float(v[ok].mean()) if ok.any() else float("nan")
        best = [v[ok & (results["scene"] == s)].min() for s in np.unique(results["scene"][ok])]
        table[key] = {"avg": avg, "avg_best": float(np.mean(best)) if best else float("nan")}
    return table


RESULT_VERSION = 2
"""Version of the result document: 2 added ``by_level``, ``per_scene`` and ``levels``; older documents
are evaluated again by :func:`load_or_evaluate`."""


def summarize(
    results: dict[str, np.ndarray],
    scenes: Sequence[Scene],
    method: str,
    trials: int,
    seed: int,
    ms_per_step: float = float("nan"),
) -> dict:
    """The ``evaluate --json`` document (ARCHITECTURE.md, "evaluate --json writes")."""
    levels = np.array([s.level for s in scenes])
    frac = per_scene_success(results, len(scenes))
    success, ci = {}, {}
    for name in (*LEVEL_NAMES, "overall"):
        sel = np.ones(len(scenes), bool) if name == "overall" else levels == name
        success[name] = float(frac[sel].mean()) if sel.any() else float("nan")
        ci[name] = list(bootstrap_ci(frac[sel], seed=seed))
    term = np.bincount(results["termination"], minlength=len(TERMINATIONS)) / len(results["termination"])
    row_level = levels[results["scene"]]
    doc = {
        "version": RESULT_VERSION,
        "method": method,
        "scenes": len(scenes),
        "trials": int(trials),
        "seed": int(seed),
        "success_rate": success,
        "ci95": ci,
        **trajectory_metrics(results),
        "ms_per_step": float(ms_per_step),
        "terminations": {TERMINATIONS[i]: float(term[i]) for i in range(1, len(TERMINATIONS))},
        "by_kind": {
            f"{kind}/{lvl}": float(
                frac[(levels == lvl) & (np.array([s.kind for s in scenes]) == kind)].mean()
            )
            for kind in ("bay", "parallel")
            for lvl in LEVEL_NAMES
            if ((levels == lvl) & (np.array([s.kind for s in scenes]) == kind)).any()
        },
        # Table III by level (the paper's rows) and each scene's success fraction, in scene order: the
        # tables pair methods scene by scene and pool training seeds (drip_lite.report)
        "by_level": {
            lvl: trajectory_metrics(
                {k: v[row_level == lvl] for k, v in results.items() if isinstance(v, np.ndarray)}
            )
            for lvl in LEVEL_NAMES
            if (row_level == lvl).any()
        },
        "per_scene": [float(x) for x in frac],
        "levels": [str(x) for x in levels],
    }
    return doc


def ms_per_step(policy: Policy, scenes: Sequence[Scene], n_calls: int = 50, seed: int = 0) -> float:
    """Policy inference time per planning step at batch 1 on this CPU [ms] (median of ``n_calls``
    calls on the first scene's start observation; the env step is not included)."""
    core = ParkingCore(scenes[:1], 1)
    core.reset(np.array([0]), np.array([0]))
    policy.begin(np.array([0]), scenes[:1], np.array([0]))
    obs = core.observe()
    rng = np.random.default_rng(seed)
    policy.act(obs, rng)  # warm-up
    times = []
    for _ in range(n_calls):
        t0 = time.perf_counter()
        policy.act(obs, rng)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def evaluate_policy(
    policy: str,
    scenes_file: str,
    trials: int = 10,
    seed: int = 0,
    k_ratio: float | None = None,
    json_out: str | None = None,
    progress: bool = True,
    grid: str | None = None,
    mask: bool = False,
    **policy_kwargs,
) -> dict:
    """The ``evaluate`` command: load ``policy`` (:func:`load_policy`), run every scene of
    ``scenes_file`` x ``trials`` (or, with ``grid``, the one scene built from that occupancy-grid file by
    :func:`drip_lite.grids.load_grid`), time the policy at batch 1, and return (and write to
    ``json_out``) the result document. ``mask``: play a learned policy through the lidar action mask
    (:class:`drip_lite.action_mask.LidarMaskedPolicy`, default settings); the method is named "...+mask"."""
    from drip_lite.scenes import load_scenes

    if k_ratio is not None:
        if not 0.0 < k_ratio <= 1.0:
            raise ValueError(f"--k-ratio is {k_ratio!r}; expected a fraction in (0, 1]")
        policy_kwargs["k_ratio"] = k_ratio
    pol = load_policy(policy, **policy_kwargs)
    if mask:
        if policy in BUILTIN_POLICIES:
            raise ValueError(f"--mask is for learned policies (checkpoints); {policy!r} is a built-in one")
        from drip_lite.action_mask import LidarMaskedPolicy

        pol = LidarMaskedPolicy(pol)
    if grid is not None:
        from drip_lite.grids import load_grid

        scenes, scenes_file = [load_grid(grid).scene], grid
    else:
        scenes = load_scenes(scenes_file)
    res = run_episodes(pol, scenes, trials=trials, seed=seed, progress=progress)
    method = getattr(pol, "name", str(policy))
    doc = summarize(res, scenes, method, trials, seed, ms_per_step=ms_per_step(pol, scenes))
    doc["policy"], doc["scenes_file"] = repo_relative(policy), repo_relative(scenes_file)
    if mask:
        doc["mask"] = True
    if hasattr(pol, "n_network_evals"):  # a diffusion policy: eps_theta calls per planning step (Alg. 2)
        doc["network_evals"] = int(pol.n_network_evals)
    if getattr(pol, "plan_seconds", None):  # a planner: ms_per_step times replaying its plan, not planning
        secs = np.array([pol.plan_seconds[id(s)] for s in scenes])  # [s] CPU, in scene order
        levels = np.array([s.level for s in scenes])
        doc["plan_seconds"] = {
            "median": float(np.median(secs)),
            "max": float(secs.max()),
            "scenes": len(secs),
            "by_level": {
                lvl: {
                    "median": float(np.median(secs[levels == lvl])),
                    "max": float(secs[levels == lvl].max()),
                }
                for lvl in LEVEL_NAMES
                if (levels == lvl).any()
            },
        }
        # per scene, in scene order: the plan found, its planning time [s], its node expansions
        plans = [pol.plans[id(s)] for s in scenes]
        doc["plans"] = {
            "found": [bool(p["success"]) for p in plans],
            "seconds": [round(float(x), 4) for x in secs],
            "expansions": [int(p.get("expansions", -1)) for p in plans],
        }
    if json_out:
        write_json(doc, json_out)
    return doc


BUILTIN_POLICIES = ("random", "expansion_only", "search", "hybrid_astar", "hybrid_astar_generous")
"""hybrid_astar: Hybrid A* at the paper-like budget (150 expansions / 0.5 s per scene); _generous: at
the generous one (5,000 / 60 s); :data:`drip_lite.planners.HYBRID_ASTAR_POLICIES`"""


def load_policy(spec: str, **kwargs) -> Policy:
    """A built-in policy by name (``BUILTIN_POLICIES``) or a checkpoint file (SAC; the diffusion methods
    join). A missing file or unknown name is refused with the choices."""
    if spec in ("random", "expansion_only"):
        if kwargs:
            raise ValueError(f"policy {spec!r} takes no options; got {sorted(kwargs)}")
        return RandomPolicy() if spec == "random" else ExpansionOnlyPolicy()
    if spec == "search":
        from drip_lite.planners import SearchPolicy

        return SearchPolicy(**kwargs)
    if spec in ("hybrid_astar", "hybrid_astar_generous"):
        from drip_lite.planners import HYBRID_ASTAR_POLICIES, HybridAStarPolicy

        return HybridAStarPolicy(**{"budget": HYBRID_ASTAR_POLICIES[spec], "name": spec, **kwargs})
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(
            f"--policy {spec!r} is neither a built-in policy ({', '.join(BUILTIN_POLICIES)}) nor an existing "
            "checkpoint file"
        )
    from drip_lite.checkpoints import load_checkpoint_policy

    return load_checkpoint_policy(path, **kwargs)


# ------------------------------------------------------------------------------------------- calibration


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


# ------------------------------------------------------------------------------------------- reuse

def load_or_evaluate(
    json_path: str | os.PathLike,
    policy: str,
    scenes_file: str,
    trials: int = 10,
    seed: int = 0,
    progress: bool = True,
    **policy_kwargs,
) -> dict:
    """The result document at ``json_path`` when it is current (same result version, policy, scene file,
    trials, seed and ``mask`` option, and, for a checkpoint file, the same file content by hash);
    otherwise evaluate and write it. Content, not file times: a fresh clone's checkout sets every mtime."""

    path = Path(json_path)
    ck = Path(policy)
    sha = file_sha256(ck) if ck.is_file() else None
    if path.exists():
        doc = read_result_json(path)
        same = (
            doc.get("version"),
            doc.get("policy"),
            doc.get("scenes_file"),
            doc.get("trials"),
            doc.get("seed"),
        ) == (RESULT_VERSION, repo_relative(policy), repo_relative(scenes_file), trials, seed)
        same = same and doc.get("mask", False) == bool(policy_kwargs.get("mask", False))
        if same and doc.get("policy_sha256") == sha:
            return doc
    doc = evaluate_policy(policy, scenes_file, trials=trials, seed=seed, progress=progress, **policy_kwargs)
    doc["policy_sha256"] = sha
    write_json(doc, path)
    return doc


# ------------------------------------------------------------------------------------------- witnesses


def success_on_witnessed(
    result: dict | Sequence[float] | np.ndarray,
    witnesses: dict | str | os.PathLike,
    seed: int = 0,
) -> dict[str, dict]:
    """A result's success by level over only the scenes that have a solvability witness (issue 9): a
    collision-free parking found by a planner that sees the map, ``data/results/witnesses.json``
    (``benchmarks/witnesses.py``). A reader then sees how much of what a method misses nobody solved.

    ``result``: one of
      * a result document with ``per_scene`` (each scene's success fraction over its trials, in the
        scene file's order; the ``evaluate --json`` document that carries it), checked to be of the
        witnesses' scene file when it names one (``scenes_file``);
      * the per-episode results of :func:`run_episodes` (``scene`` and ``success`` arrays);
      * an (S,) array of per-scene success fractions in the scene file's order.
    ``witnesses``: the witness document or its path; it must be ``complete`` (one entry per scene).

    Returns, for each level and ``overall``: ``success`` (mean per-scene success over the witnessed
    scenes; nan where none), ``ci95`` (bootstrap over those scenes, :func:`bootstrap_ci` with ``seed``),
    ``witnessed`` and ``scenes`` (counts), and ``solved_unwitnessed`` (scenes without a witness that the
    result parked at least once: nonzero means the witness search missed a solvable scene).
    """
    if not isinstance(witnesses, dict):
        witnesses = json.loads(Path(witnesses).read_text())
    if not witnesses.get("complete"):
        raise ValueError(
            f"the witness document of {witnesses.get('scenes_file')!r} is not complete; expected one entry "
            "per scene (run benchmarks/witnesses.py --resume to finish it)"
        )
    entries = sorted(witnesses["entries"], key=lambda e: e["index"])
    if [e["index"] for e in entries] != list(range(len(entries))):
        raise ValueError("witness entries are not indexed 0..S-1; expected one entry per scene of the file")
    if isinstance(result, dict) and "per_scene" in result:
        named = result.get("scenes_file")
        if named is not None and named != witnesses.get("scenes_file"):
            raise ValueError(
                f"result of {result.get('method')!r} is on {named!r}, the witnesses on "
                f"{witnesses.get('scenes_file')!r}; expected the same scene file"
            )
        frac = np.asarray(result["per_scene"], dtype=np.float64)
    elif isinstance(result, dict) and "scene" in result and "success" in result:
        frac = per_scene_success(result, len(entries))
    elif isinstance(result, dict):
        raise ValueError(
            f"result of {result.get('method')!r} has no per-scene success (keys {sorted(result)}); expected "
            "a document with 'per_scene', run_episodes results or a per-scene array"
        )
    else:
        frac = np.asarray(result, dtype=np.float64)
    if frac.shape != (len(entries),):
        raise ValueError(
            f"per-scene success has shape {frac.shape}; expected ({len(entries)},), one per witness entry"
        )
    levels = np.array([e["level"] for e in entries])
    witnessed = np.array([bool(e["witness"]) for e in entries])
    table = {}
    for name in (*LEVEL_NAMES, "overall"):
        sel = np.ones(len(entries), bool) if name == "overall" else levels == name
        w = frac[sel & witnessed]
        table[name] = {
            "success": float(w.mean()) if w.size else float("nan"),
            "ci95": list(bootstrap_ci(w, seed=seed)),
            "witnessed": int(w.size),
            "scenes": int(sel.sum()),
            "solved_unwitnessed": int((frac[sel & ~witnessed] > 0).sum()),
        }
    return table


# ------------------------------------------------------------------------------------------- case study


def action_feasibility(scene: Scene, pose: np.ndarray, actions: np.ndarray, max_gear_changes: int = 1):
    """For each action (K, 2) taken from ``pose``: the length [m] of the shortest collision-free
    Reeds-Shepp path with at most ``max_gear_changes`` gear changes from the post-action pose to the goal
    (inf = infeasible, a colliding action included), and the post-action poses (K, 3). The paper's
    case-study panels colour actions by this (notebook 01, panel (b-1))."""
    from drip_lite.planners import remaining_rs_length

    actions = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
    k = len(actions)
    core = ParkingCore([scene], k, analytic_expansion=False)
    core.reset(np.arange(k), np.zeros(k, dtype=np.int64))
    core.pose[:] = pose
    core.step(np.clip(actions, -1, 1))
    remaining = remaining_rs_length(scene, core.pose, max_gear_changes=max_gear_changes)
    remaining[core.status != RUNNING] = np.inf
    return remaining, core.pose.copy()


def case_study_pose(scene: Scene, n_actions: int = 400, seed: int = 0) -> np.ndarray:
    """An informative pose for the case-study figures: in the aisle beside the slot, collision-free, where
    15-60 % of uniform actions allow a one-gear-change park-in (the first such pose on a small grid of
    headings and positions; notebook 01 uses the same rule)."""
    from drip_lite import geometry
    from drip_lite.scenes import level_spec
    from drip_lite.vehicle import PAPER_SUV

    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(n_actions, 2))
    depth = scene.slot[:, 1].max()
    aisle = level_spec(scene.kind, scene.level).aisle
    mask = np.ones((1, len(scene.obstacles)), dtype=bool)
    pose = None
    for heading in (0.0, np.pi / 6):  # [rad]
        for x0 in (0.0, 2.0, 4.0):  # [m]
            for y_frac in (0.3, 0.5):
                pose = np.array([x0, depth + y_frac * aisle, heading])
                foot = PAPER_SUV.footprint(pose)[None, None]
                if (
                    len(scene.obstacles)
                    and geometry.footprints_collide(foot, scene.obstacles[None], mask)[0, 0]
                ):
                    continue
                share = np.isfinite(action_feasibility(scene, pose, actions)[0]).mean()
                if 0.15 <= share <= 0.6:
                    return pose
    return pose
