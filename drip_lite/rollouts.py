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
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from drip_lite.scenes import Scene

DEMO_PLANNER = {"beam": 48, "step_fractions": [1.0, 0.4]}
"""the search planner's settings for demonstrations (environment.md: it parks 100 / 90 / 50 % of test
normal / medium / hard scenes with these)"""


def _atomic_write_text(path: Path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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

    from drip_lite.planners import search_plan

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
            _atomic_write_text(out, json.dumps(data))
    _atomic_write_text(out, json.dumps(data))
    return data
