"""Datasets of parking episodes (Sec. IV-A): the successful rollouts of the RL prior that the diffusion
methods train on, and the search planner's demonstrations that the SAC prior may learn from.

Both are stored compactly: what can be rebuilt quickly (observations) is rebuilt by replaying the
stored actions through the env, which is deterministic given the scene (notebook 03, "The dataset").
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drip_lite.checkpoints import load_checkpoint
from drip_lite.env import RUNNING, SUCCESS, TERMINATIONS, TIMEOUT, ParkingCore
from drip_lite.files import atomic_write_text, file_sha256, repo_relative
from drip_lite.planners import search_plan
from drip_lite.sac import SACPolicy, replay_plans
from drip_lite.scenes import Scene, load_scenes

DEMO_PLANNER = {"beam": 48, "step_fractions": [1.0, 0.4]}
"""the search planner's settings for demonstrations (environment.md: it parks 100 / 90 / 50 % of test
normal / medium / hard scenes with these)"""


def plan_demonstrations(
    scenes: Sequence[Scene],
    out: str | os.PathLike,
    scenes_file: str = "",
    indices: Sequence[int] | None = None,
    save_every: int = 50,
    progress: bool = True,
) -> dict:
    """Run the beam-search planner (:func:`drip_lite.planners.search_plan`, settings ``DEMO_PLANNER``,
    seed = scene index) on ``scenes`` and store each successful plan's discrete actions in ``out`` (JSON).

    Resumable: plans already in ``out`` are kept and their scenes skipped; the file is rewritten whole
    (temporary name, then rename) every ``save_every`` scenes, so a killed run loses at most that many.
    Returns the file's content: ``{"planner", "scenes_file", "plans": {index: [[a0, a1], ...]},
    "failed": [index, ...], "seconds": {index: s}}``.
    """
    from tqdm import tqdm

    out = Path(out)
    data = {"planner": DEMO_PLANNER, "scenes_file": scenes_file, "plans": {}, "failed": [], "seconds": {}}
    if out.exists():
        data = json.loads(out.read_text())
    done = set(data["plans"]) | {str(i) for i in data["failed"]}
    todo = [i for i in (range(len(scenes)) if indices is None else indices) if str(i) not in done]
    bar = tqdm(todo, desc="search-planner demonstrations", unit="scene", disable=not progress)
    for n, i in enumerate(bar, 1):
        t0 = time.perf_counter()
        plan = search_plan(
            scenes[i],
            beam=DEMO_PLANNER["beam"],
            step_fractions=tuple(DEMO_PLANNER["step_fractions"]),
            seed=int(i),
        )
        data["seconds"][str(i)] = round(time.perf_counter() - t0, 3)
        if plan["success"]:
            data["plans"][str(i)] = np.round(plan["actions"], 4).tolist()
        else:
            data["failed"].append(int(i))
        bar.set_postfix(parked=f"{len(data['plans'])}/{len(data['plans']) + len(data['failed'])}")
        if n % save_every == 0:
            atomic_write_text(out, json.dumps(data))
    atomic_write_text(out, json.dumps(data))
    return data


# ------------------------------------------------------------------------------------------- RL rollouts

DATASET_VERSION = 1


def collect_rollouts(
    policy,
    scenes: Sequence[Scene],
    out: str | os.PathLike,
    rollouts_per_scene: int = 4,
    seed: int = 0,
    meta: dict | None = None,
    progress: bool = True,
    keep_failures: bool = False,
) -> dict:
    """Roll out ``policy`` (a :class:`drip_lite.sac.SACPolicy`, mode "prior": actions drawn from
    N(mu_RL, sigma_RL^2) and clipped to the box, Sec. IV-A) ``rollouts_per_scene`` times on every scene,
    keep only the episodes that park collision-free within the 50-step budget, and write them to ``out``
    (npz) compactly: per kept step the scene, episode, normalised action, mu_RL, sigma_RL, reward and
    whether the analytic expansion parked the car right after it. Observations are not stored: the env
    is deterministic, so :func:`load_rollouts` rebuilds them by replaying the actions (and checks that
    every replayed episode parks again). Returns the summary stored with it.

    ``keep_failures``: keep every episode and *mark* the file: per pair ``success`` (its episode parked)
    and ``termination`` (how its episode ended, an index into :data:`drip_lite.env.TERMINATIONS`), and in
    the summary ``keep_failures`` and ``failed_episodes``. The paper discards the failures (Sec. IV-A);
    the imitation methods refuse such a file, the critic methods learn Q from all of it (issue 22)."""
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    queue = np.repeat(np.arange(len(scenes)), rollouts_per_scene)
    wave = 256
    kept: dict[str, list] = {
        k: []
        for k in ("scene", "episode", "t", "action", "mu", "sigma", "reward", "expansion", "termination")
    }
    episode_id, n_success = 0, np.zeros(len(scenes), dtype=np.int64)
    bar = tqdm(total=len(queue), desc="rollouts", unit="ep", disable=not progress)
    for begin in range(0, len(queue), wave):
        picks = queue[begin : begin + wave]
        n = len(picks)
        core = ParkingCore(scenes, n)
        core.reset(np.arange(n), picks)
        T = core.config.max_steps
        A, MU, SG, R = (np.zeros((n, T, 2)), np.zeros((n, T, 2)), np.zeros((n, T, 2)), np.zeros((n, T)))
        n_act = np.zeros(n, dtype=np.int64)
        live = np.ones(n, bool)
        final = np.zeros(n, dtype=np.int64)
        while live.any():
            obs = core.observe()
            mu, sigma = policy.prior(obs)
            a = np.clip(mu + sigma * rng.standard_normal(mu.shape), -1.0, 1.0)
            # execute exactly what the file stores (float32), so the replay reproduces every episode
            a = a.astype(np.float32).astype(np.float64)
            a[~live] = 0.0
            r, _, _ = core.step(a)
            rows = np.flatnonzero(live)
            A[rows, n_act[rows]], MU[rows, n_act[rows]], SG[rows, n_act[rows]] = (
                a[rows],
                mu[rows],
                sigma[rows],
            )
            R[rows, n_act[rows]] = r[rows]
            n_act[rows] += 1
            ended = live & (core.status != RUNNING)
            final[ended] = core.status[ended]
            exp_end = ended & core.used_expansion
            live &= ~ended
            for i in np.flatnonzero(ended):
                if final[i] == SUCCESS or keep_failures:
                    m = int(n_act[i])
                    kept["scene"].append(np.full(m, picks[i]))
                    kept["episode"].append(np.full(m, episode_id))
                    kept["t"].append(np.arange(m))
                    kept["action"].append(A[i, :m])
                    kept["mu"].append(MU[i, :m])
                    kept["sigma"].append(SG[i, :m])
                    kept["reward"].append(R[i, :m])
                    e = np.zeros(m, bool)
                    e[-1] = bool(exp_end[i])
                    kept["expansion"].append(e)
                    kept["termination"].append(np.full(m, final[i]))
                    n_success[picks[i]] += int(final[i] == SUCCESS)
                    episode_id += 1
        bar.update(n)
        bar.set_postfix(kept=episode_id)
    bar.close()
    arrays = {k: np.concatenate(v) if v else np.zeros(0) for k, v in kept.items()}
    levels = np.array([s.level for s in scenes])
    summary = {
        "version": DATASET_VERSION,
        "pairs": int(len(arrays["action"])),
        "episodes": int(episode_id),
        "rollouts_per_scene": int(rollouts_per_scene),
        "seed": int(seed),
        "scenes_with_success": {
            lvl: int(((n_success > 0) & (levels == lvl)).sum()) for lvl in ("normal", "medium", "hard")
        },
        "scenes": {lvl: int((levels == lvl).sum()) for lvl in ("normal", "medium", "hard")},
        "successes": {lvl: int(n_success[levels == lvl].sum()) for lvl in ("normal", "medium", "hard")},
        **(meta or {}),
    }
    marks = {}
    if keep_failures:  # a marked file; an unmarked one is byte-for-byte what it was before the option
        term = arrays["termination"].astype(np.int8)
        marks = {"success": term == SUCCESS, "termination": term}
        episode_ends = np.r_[arrays["episode"][1:] != arrays["episode"][:-1], True] if len(term) else term
        summary["keep_failures"] = True
        summary["failed_episodes"] = int((term[episode_ends.astype(bool)] != SUCCESS).sum())
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=out.name + ".", suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez_compressed(
            tmp,
            scene=arrays["scene"].astype(np.int32),
            episode=arrays["episode"].astype(np.int32),
            t=arrays["t"].astype(np.int16),
            action=arrays["action"].astype(np.float32),
            mu_rl=arrays["mu"].astype(np.float32),
            sigma_rl=arrays["sigma"].astype(np.float32),
            reward=arrays["reward"].astype(np.float32),
            expansion=arrays["expansion"].astype(bool),
            summary=np.array(json.dumps(summary)),
            **marks,
        )
        os.chmod(tmp, 0o644)  # mkstemp makes files private; results are for everyone
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return summary


def load_rollouts(
    path: str | os.PathLike, scenes: Sequence[Scene], check: bool = True
) -> dict[str, np.ndarray]:
    """Read a rollout file and rebuild its observations by replaying each episode's actions (all episodes
    in lockstep through one ParkingCore). Returns per pair: obs (bev uint8, lidar, target), action, mu_rl,
    sigma_rl, reward, next obs (``next_bev`` ...), done (1 at the last step of an episode: it parked),
    expansion, scene, episode; and ``summary``. ``check``: refuse the file if a replay does not park
    (the file does not belong to these scenes, or the env changed).

    A marked file (``collect_rollouts(keep_failures=True)``) also gives ``success`` (per pair: its episode
    parked) and ``termination``; its ``done`` is 1 at the last step of an episode that terminated (parked,
    collided, left the map) and 0 where it ran out of steps (a time limit, not a terminal state, so the TD
    target bootstraps there); ``check`` then asks every replay to end as it is marked."""

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"rollout file {str(path)!r} does not exist; build it with `python -m drip_lite collect`"
        )
    need = {"scene", "episode", "t", "action", "mu_rl", "sigma_rl", "reward", "expansion", "summary"}
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except ValueError:  # numpy's words suggest allow_pickle, which would run code from the file
        raise ValueError(
            f"rollout file {str(path)!r} is not an .npz archive of plain numeric arrays (it would need "
            "unpickling, which can run code); build it with `python -m drip_lite collect`"
        ) from None
    except (OSError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(
            f"rollout file {str(path)!r} could not be read as a .npz archive (truncated or not an npz: "
            f"{e}); build it with `python -m drip_lite collect`"
        ) from None
    if not need <= set(d):
        raise ValueError(f"{str(path)!r} is not a rollout file: missing {sorted(need - set(d))}")
    try:
        summary = json.loads(str(d.pop("summary")))
    except (json.JSONDecodeError, RecursionError):
        summary = None
    if not isinstance(summary, dict):
        raise ValueError(f"rollout file {str(path)!r}: its 'summary' is not a JSON object")
    if summary.get("version") != DATASET_VERSION:
        raise ValueError(
            f"rollout file {str(path)!r} has version {summary.get('version')!r}; expected {DATASET_VERSION}"
        )
    rows = {k: len(v) if np.ndim(v) else None for k, v in d.items()}
    if len(set(rows.values())) != 1 or None in rows.values():
        raise ValueError(
            f"rollout file {str(path)!r} is inconsistent: its arrays have {rows} rows; expected one row "
            "per pair in every array"
        )
    if len(d["scene"]) and d["scene"].min() < 0:
        raise ValueError(f"rollout file {str(path)!r} refers to scene {int(d['scene'].min())}")
    if len(d["scene"]) and d["scene"].max() >= len(scenes):
        raise ValueError(
            f"rollout file {str(path)!r} refers to scene {int(d['scene'].max())}; "
            f"only {len(scenes)} scenes given"
        )
    marked = "termination" in d
    if marked != ("success" in d):
        raise ValueError(f"rollout file {str(path)!r} has one of 'success' and 'termination'; expected both")
    if marked and len(d["termination"]):
        t_codes = d["termination"].astype(np.int64)
        if t_codes.min() < SUCCESS or t_codes.max() >= len(TERMINATIONS):
            raise ValueError(
                f"rollout file {str(path)!r}: 'termination' holds codes outside "
                f"{SUCCESS}..{len(TERMINATIONS) - 1} (success .. timeout)"
            )
        if not np.array_equal(d["success"].astype(bool), t_codes == SUCCESS):
            raise ValueError(f"rollout file {str(path)!r}: 'success' disagrees with 'termination'")
    ep_ids, first = np.unique(d["episode"], return_index=True)
    n = len(ep_ids)
    obs_parts = {
        k: np.zeros((len(d["action"]), *shape), dt)
        for k, shape, dt in (
            ("bev", (32, 32), np.uint8),
            ("lidar", (36,), np.float32),
            ("target", (6,), np.float32),
        )
    }
    next_parts = {k: np.zeros_like(v) for k, v in obs_parts.items()}
    row_of = np.searchsorted(ep_ids, d["episode"])
    core = ParkingCore(scenes, max(n, 1))
    ended_as = np.full(n, -1)  # each replayed episode's status at its own last step
    if n:
        core.reset(np.arange(n), d["scene"][first])
        T = int(d["t"].max()) + 1
        idx = np.full((n, T), -1)
        idx[row_of, d["t"]] = np.arange(len(d["action"]))
        ep_len = (idx >= 0).sum(axis=1)
        for t in range(T):
            sel = np.flatnonzero(idx[:, t] >= 0)
            o = core.observe()
            a = np.zeros((n, 2))
            a[sel] = d["action"][idx[sel, t]]
            core.step(a)
            o2 = core.observe()
            for k in obs_parts:
                obs_parts[k][idx[sel, t]] = o[k][sel]
                next_parts[k][idx[sel, t]] = o2[k][sel]
            last_here = sel[ep_len[sel] == t + 1]
            ended_as[last_here] = core.status[last_here]
        expected = d["termination"][first].astype(np.int64) if marked else np.full(n, SUCCESS)
        if check and not (ended_as == expected).all():
            bad = int((ended_as != expected).sum())
            what = "do not end on replay as the file marks them" if marked else "do not park on replay"
            raise ValueError(f"rollout file {str(path)!r}: {bad} of {n} episodes {what}; wrong scene file?")
    # episodes are stored contiguously: the last pair of each is where the car parked
    last = (
        np.r_[d["episode"][1:] != d["episode"][:-1], True].astype(np.float32)
        if n
        else np.zeros(0, np.float32)
    )
    out = {**obs_parts, **{"next_" + k: v for k, v in next_parts.items()}}
    if marked:  # no TD bootstrap stop where an episode only ran out of steps (a time limit)
        last = last * (d["termination"] != TIMEOUT).astype(np.float32)
    out.update(
        action=d["action"],
        mu_rl=d["mu_rl"],
        sigma_rl=d["sigma_rl"],
        reward=d["reward"],
        done=last,
        expansion=d["expansion"],
        scene=d["scene"],
        episode=d["episode"],
    )
    if marked:
        out.update(success=d["success"].astype(bool), termination=d["termination"])
    out["summary"] = summary
    return out


def demonstration_arrays(
    demo_file: str | os.PathLike, scenes: Sequence[Scene], prior: str | os.PathLike | Any, batch: int = 4096
) -> dict[str, Any]:
    """The search planner's plans (a file of :func:`plan_demonstrations`) as a dataset in the flat keys of
    :func:`load_rollouts` (obs, action, next obs, reward, done, scene), with the prior's moments mu_RL,
    sigma_RL at each observation from ``prior`` (a SAC checkpoint file, or an object with the
    ``prior(obs)`` of :class:`~drip_lite.sac.SACPolicy`), so that the diffusion methods can train on
    actions that are not the prior's own (issue 22, item 5: data better than the prior).

    Each plan is replayed through the env (:func:`drip_lite.sac.replay_plans`, the 50-step budget) and
    kept only if it parks again, as SAC's demonstration buffer does (4 of the 1,064 plans of
    ``data/demos/search_train.json`` do not); ``summary`` says how many. ``done`` is 1 at each plan's
    last step (it parked) and ``episode`` numbers the plans."""
    path = Path(demo_file)
    if not path.is_file():
        raise FileNotFoundError(
            f"demonstration file {str(path)!r} does not exist; plan it with rollouts.plan_demonstrations"
        )
    doc = json.loads(path.read_text())
    plans = doc.get("plans") if isinstance(doc, dict) else None
    if not isinstance(plans, dict):
        raise ValueError(f"{str(path)!r} is not a demonstration file: no 'plans' mapping")
    if plans and max(int(k) for k in plans) >= len(scenes):
        raise ValueError(
            f"{str(path)!r} has a plan for scene {max(int(k) for k in plans)}; {len(scenes)} scenes given"
        )
    d = replay_plans(plans, scenes)
    parked, n_plans = (int(x) for x in d["parked"])
    if parked == 0:
        raise ValueError(f"{str(path)!r}: none of its {n_plans} plans parks on replay; wrong scene file?")
    policy = (
        prior if hasattr(prior, "prior") else SACPolicy.from_checkpoint(load_checkpoint(prior), mode="prior")
    )
    out = {k: d[k] for k in ("bev", "lidar", "target", "next_bev", "next_lidar", "next_target")}
    keys = ("bev", "lidar", "target")
    moments = [
        policy.prior({k: d[k][i : i + batch] for k in keys}) for i in range(0, len(d["action"]), batch)
    ]
    out["mu_rl"] = np.concatenate([m for m, _ in moments]).astype(np.float32)
    out["sigma_rl"] = np.concatenate([s for _, s in moments]).astype(np.float32)
    # replay_plans orders rows by time step across plans; each plan's pairs are found by its scene
    out.update(action=d["action"], reward=d["reward"], done=d["done"], scene=d["scene"].astype(np.int32))
    out["episode"] = np.unique(out["scene"], return_inverse=True)[1].astype(np.int32)
    out["summary"] = {"demo_file": repo_relative(path), "plans": n_plans, "parked_on_replay": parked}
    return out


def evenly_spaced(items: Sequence, n: int | None) -> list:
    """``n`` items spread evenly over ``items`` (every ``len // n``-th, the first ``n``); all when ``n`` is
    None. The quick / ci profiles' subsets of a scene file."""
    items = list(items)
    if n is None:
        return items
    return items[:: max(1, len(items) // n)][:n]


def load_or_collect(
    path: str | os.PathLike,
    policy_file: str | os.PathLike,
    scenes_file: str | os.PathLike,
    rollouts_per_scene: int = 4,
    seed: int = 0,
    progress: bool = True,
    n_scenes: int | None = None,
    keep_failures: bool = False,
) -> dict:
    """The rollout file at ``path`` when it is current (same policy file by content hash, wherever it lies
    now; scene file, number of scenes, rollouts per scene, seed and marking); otherwise collect it again.
    Returns its summary. (A prior moved or copied keeps its rollouts, and with them the data fingerprint
    of every diffusion run trained on them.)
    ``n_scenes``: collect on that many evenly spaced scenes of the file (:func:`evenly_spaced`; None = all).
    ``keep_failures``: a marked file with the failed episodes too (:func:`collect_rollouts`)."""

    path, policy_file = Path(path), Path(policy_file)
    scenes = evenly_spaced(load_scenes(scenes_file), n_scenes)
    meta = {
        "policy": repo_relative(policy_file),
        "scenes_file": repo_relative(scenes_file),
        "policy_sha256": file_sha256(policy_file),
    }
    if path.exists():
        with np.load(path, allow_pickle=False) as z:
            summary = json.loads(str(z["summary"]))
        if (
            all(summary.get(k) == meta[k] for k in ("scenes_file", "policy_sha256"))
            and (summary.get("rollouts_per_scene"), summary.get("seed")) == (rollouts_per_scene, seed)
            and sum(summary.get("scenes", {}).values()) == len(scenes)
            and summary.get("keep_failures", False) == keep_failures
        ):
            return summary
    return collect_rollouts(
        SACPolicy.from_checkpoint(load_checkpoint(policy_file), mode="prior"),
        scenes,
        path,
        rollouts_per_scene=rollouts_per_scene,
        seed=seed,
        meta=meta,
        progress=progress,
        keep_failures=keep_failures,
    )
