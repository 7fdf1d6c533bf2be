"""Result documents of policies named by a string (a built-in name or a checkpoint file): the
``evaluate`` command's document (:func:`evaluate_policy`), its reuse by content hash
(:func:`load_or_evaluate`), and the real-world case study's table on occupancy-grid maps
(:func:`evaluate_on_grids`, :func:`load_or_evaluate_grids`).

This is the face of the harness: it loads a policy by name (:mod:`drip_lite.policies`) and scenes or
grid maps from files, and hands the objects to :mod:`drip_lite.evaluate`, which runs any policy object.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from drip_lite.action_mask import LidarMaskedPolicy
from drip_lite.evaluate import RESULT_VERSION, evaluation_document, grid_rows
from drip_lite.files import file_sha256, read_result_json, repo_relative, write_json
from drip_lite.grids import load_grid
from drip_lite.policies import BUILTIN_POLICIES, load_policy
from drip_lite.scenes import load_scenes

# ------------------------------------------------------------------------------------------- scene sets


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
    """The ``evaluate`` command: load ``policy`` (:func:`drip_lite.policies.load_policy`), run every scene of
    ``scenes_file`` x ``trials`` (or, with ``grid``, the one scene built from that occupancy-grid file by
    :func:`drip_lite.grids.load_grid`), time the policy at batch 1, and return (and write to
    ``json_out``) the result document. ``mask``: play a learned policy through the lidar action mask
    (:class:`drip_lite.action_mask.LidarMaskedPolicy`, default settings); the method is named "...+mask"."""
    if k_ratio is not None:
        if not 0.0 < k_ratio <= 1.0:
            raise ValueError(f"--k-ratio is {k_ratio!r}; expected a fraction in (0, 1]")
        policy_kwargs["k_ratio"] = k_ratio
    pol = load_policy(policy, **policy_kwargs)
    if mask:
        if policy in BUILTIN_POLICIES:
            raise ValueError(f"--mask is for learned policies (checkpoints); {policy!r} is a built-in one")
        pol = LidarMaskedPolicy(pol)
    if grid is not None:
        scenes, scenes_file = [load_grid(grid).scene], grid
    else:
        scenes = load_scenes(scenes_file)
    names = {"policy": repo_relative(policy), "scenes_file": repo_relative(scenes_file)}
    if mask:
        names["mask"] = True
    doc = evaluation_document(pol, scenes, trials=trials, seed=seed, progress=progress, names=names)
    if json_out:
        write_json(doc, json_out)
    return doc


def result_is_current(
    doc: dict, policy: str, scenes_file: str, trials: int = 10, seed: int = 0, **policy_kwargs
) -> bool:
    """Whether the result document ``doc`` is the evaluation :func:`load_or_evaluate` would make of these
    arguments (its currency rule: result version, policy, scene file, trials, seed, ``mask`` and the other
    policy options, and for a checkpoint file the same content by hash)."""
    ck = Path(policy)
    sha = file_sha256(ck) if ck.is_file() else None
    options = {k: v for k, v in policy_kwargs.items() if k != "mask"}
    same = (
        doc.get("version"),
        doc.get("policy"),
        doc.get("scenes_file"),
        doc.get("trials"),
        doc.get("seed"),
    ) == (RESULT_VERSION, repo_relative(policy), repo_relative(scenes_file), trials, seed)
    same = same and doc.get("mask", False) == bool(policy_kwargs.get("mask", False))
    return same and doc.get("policy_options", {}) == options and doc.get("policy_sha256") == sha


def load_or_evaluate(
    json_path: str | os.PathLike,
    policy: str,
    scenes_file: str,
    trials: int = 10,
    seed: int = 0,
    progress: bool = True,
    labels: dict | None = None,
    **policy_kwargs,
) -> dict:
    """The result document at ``json_path`` when it is current (same result version, policy, scene file,
    trials, seed, ``mask`` option and other policy options, and, for a checkpoint file, the same file
    content by hash); otherwise evaluate and write it. The policy options (``policy_kwargs`` but ``mask``:
    ``k_ratio``, ``start_from_prior``, ``mode`` ...) are recorded as ``policy_options`` when there are any.
    ``labels``: top-level fields written with the document (what the caller calls the result, e.g. the
    sweep run a refinement row belongs to); they do not decide currency, and a current document whose
    labels differ is rewritten with these without evaluating. Content, not file times: a fresh clone's
    checkout sets every mtime."""

    path = Path(json_path)
    if path.exists():
        doc = read_result_json(path)
        if result_is_current(doc, policy, scenes_file, trials, seed, **policy_kwargs):
            if labels and any(doc.get(k) != v for k, v in labels.items()):
                doc.update(labels)
                write_json(doc, path)
            return doc
    # hashed here, not again beside result_is_current's own hash: a current document costs one read
    ck = Path(policy)
    sha = file_sha256(ck) if ck.is_file() else None
    options = {k: v for k, v in policy_kwargs.items() if k != "mask"}
    doc = evaluate_policy(policy, scenes_file, trials=trials, seed=seed, progress=progress, **policy_kwargs)
    clash = sorted(set(labels or {}) & {*doc, "policy_sha256", "policy_options"})
    if clash:
        raise ValueError(f"labels {clash} would overwrite the evaluation's own fields; name them otherwise")
    doc["policy_sha256"] = sha
    if options:
        doc["policy_options"] = options
    doc.update(labels or {})
    write_json(doc, path)
    return doc


# ------------------------------------------------------------------------------------------- grid maps


GRID_RESULTS_SCHEMA = 1
"""version of the document :func:`evaluate_on_grids` writes"""


def grid_sources(policies: dict[str, str], grid_files: Sequence[str | os.PathLike]) -> dict:
    """What a result of :func:`evaluate_on_grids` depends on: per policy its spec and, for a checkpoint
    file, the SHA-256 of its bytes; per grid the SHA-256 of its metadata file and of its image."""

    out: dict = {"policies": {}, "grids": {}}
    for name, spec in policies.items():
        p = Path(spec)
        out["policies"][name] = {
            "spec": repo_relative(spec),
            "sha256": file_sha256(p) if p.is_file() else None,
        }
    for f in grid_files:
        f = Path(f)
        image = json.loads(f.read_text())["image"]
        out["grids"][f.stem] = {
            "file": repo_relative(f),
            "sha256": file_sha256(f),
            "image_sha256": file_sha256(f.parent / image),
        }
    return out


def evaluate_on_grids(
    policies: dict[str, str],
    grid_files: Sequence[str | os.PathLike],
    runs: int = 20,
    seed: int = 0,
    keep_trajectories: int = 5,
    policy_kwargs: dict[str, dict] | None = None,
    progress: bool = False,
) -> dict:
    """The real-world case study's table (paper Sec. V, Table V in the PDF, label tab:real_world_scenarios)
    on occupancy grids: every policy (display name -> a checkpoint file or a built-in name, loaded by
    :func:`drip_lite.policies.load_policy`, with ``policy_kwargs[name]``) runs ``runs`` episodes on each
    grid (:func:`drip_lite.grids.load_grid`), seeded, all grids in one batch
    (:func:`drip_lite.evaluate.grid_rows`, which says what a row holds).

    Returns ``{"schema", "runs", "seed", "sources" (:func:`grid_sources`), "results": {grid: {policy:
    row}}}``. Derived in notebooks/09_grid_maps.ipynb."""
    if runs < 1:
        raise ValueError(f"runs is {runs!r}; expected a positive number of episodes per grid")
    grids = [load_grid(f) for f in grid_files]
    results: dict = {g.name: {} for g in grids}
    for name, spec in policies.items():
        policy = load_policy(spec, **(policy_kwargs or {}).get(name, {}))
        rows = grid_rows(
            policy, grids, runs=runs, seed=seed, keep_trajectories=keep_trajectories, progress=progress
        )
        for grid_name, row in rows.items():
            results[grid_name][name] = row
    return {
        "schema": GRID_RESULTS_SCHEMA,
        "runs": int(runs),
        "seed": int(seed),
        "sources": grid_sources(policies, grid_files),
        "results": results,
    }


def load_or_evaluate_grids(
    json_path: str | os.PathLike,
    policies: dict[str, str],
    grid_files: Sequence[str | os.PathLike],
    runs: int = 20,
    seed: int = 0,
    **kwargs,
) -> dict:
    """The document of :func:`evaluate_on_grids` at ``json_path``, evaluating only what is not current
    there: a policy's rows are reused while the file has the same schema, runs, seed and grid files
    (:func:`grid_sources`) and that policy's source (the checkpoint's bytes), so retraining one checkpoint
    re-runs its rows only (and not Hybrid A*'s planning). Each policy evaluated is merged into the file
    at once (written atomically), so an interrupted run keeps what it finished. ``kwargs`` go to
    :func:`evaluate_on_grids`. Returns the document with the policies in the order given."""

    path = Path(json_path)
    sources = grid_sources(policies, grid_files)

    def current() -> dict:
        doc = json.loads(path.read_text()) if path.exists() else {}
        same = (doc.get("schema"), doc.get("runs"), doc.get("seed")) == (GRID_RESULTS_SCHEMA, runs, seed)
        if not same or doc.get("sources", {}).get("grids") != sources["grids"]:
            return {**sources, "policies": {}}, {g: {} for g in sources["grids"]}
        kept = {
            name: src
            for name, src in doc["sources"]["policies"].items()
            if all(name in doc["results"].get(g, {}) for g in sources["grids"])
        }
        return {**sources, "policies": kept}, doc["results"]

    for name, spec in policies.items():
        have, results = current()
        if have["policies"].get(name) == sources["policies"][name]:
            continue
        part = evaluate_on_grids({name: spec}, grid_files, runs=runs, seed=seed, **kwargs)
        have, results = current()  # again: another process may have written meanwhile
        have["policies"][name] = sources["policies"][name]
        for g, rows in part["results"].items():
            results.setdefault(g, {})[name] = rows[name]
        doc = {"schema": GRID_RESULTS_SCHEMA, "runs": int(runs), "seed": int(seed), "sources": have}
        write_json({**doc, "results": results}, path)
    have, results = current()
    doc = {"schema": GRID_RESULTS_SCHEMA, "runs": int(runs), "seed": int(seed)}
    doc["sources"] = {"policies": {n: have["policies"][n] for n in policies}, "grids": have["grids"]}
    doc["results"] = {g: {n: results[g][n] for n in policies} for g in sources["grids"]}
    return doc
