"""``reproduce``: the main job. It executes the numbered notebooks headless under one profile and
writes them back with their outputs, so a reader sees the figures and tables of that run.

Later stages of the pipeline (scene sets, SAC, rollouts, diffusion training, evaluation) run inside
the notebooks through ``load_or_train``; this module only orchestrates and never leaves a
half-written notebook behind (each is written to a temporary name, then renamed).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from drip_lite.config import PIPELINE_ONLY_PROFILES, PROFILE_ENV_VAR, check_profile
from drip_lite.files import atomic_write
from drip_lite.pipeline import Paths, run_pipeline, write_timings

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"


def numbered_notebooks(directory: Path = NOTEBOOK_DIR) -> list[Path]:
    """The story notebooks ``NN_topic.ipynb`` in reading order (exercises are not part of it)."""
    found = sorted(p for p in directory.glob("[0-9][0-9]_*.ipynb"))
    if not found:
        raise FileNotFoundError(f"no numbered notebooks (NN_topic.ipynb) in {directory}")
    return found


def execute_notebook(path: Path, profile: str, out: Path | None = None, cell_timeout_s: int = 3600) -> float:
    """Execute ``path`` with ``DRIP_PROFILE=profile`` and write it, with outputs, to ``out`` (default: in
    place); returns the wall time [s]. The kernel runs in the notebook's folder, as JupyterLab does, so
    relative paths inside a notebook mean the same wherever the executed copy is written.
    """
    import nbformat
    from nbclient import NotebookClient

    check_profile(profile)
    path = Path(path)
    nb = nbformat.read(path, as_version=4)
    old = os.environ.get(PROFILE_ENV_VAR)
    os.environ[PROFILE_ENV_VAR] = profile
    os.environ.setdefault("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    t0 = time.perf_counter()
    try:
        client = NotebookClient(
            nb,
            timeout=cell_timeout_s,
            kernel_name="python3",
            resources={"metadata": {"path": str(path.parent)}},
        )
        client.execute()
    finally:
        if old is None:
            os.environ.pop(PROFILE_ENV_VAR, None)
        else:
            os.environ[PROFILE_ENV_VAR] = old
    out = path if out is None else Path(out)
    atomic_write(out, lambda tmp: nbformat.write(nb, tmp), suffix=".ipynb.tmp")  # a unique temporary name
    return time.perf_counter() - t0


BUILD_DIR = NOTEBOOK_DIR.parent / "build"


def default_jobs() -> int:
    """Notebooks executed side by side: one per core, at most 2 (measured on the 2-core machine: a
    fresh clone's notebooks take ~5 min one after another, most of it one kernel waiting on one core)."""
    return max(1, min(2, os.cpu_count() or 1))


def execute_notebooks(
    paths: list[Path], profile: str, out_dir: Path | None = None, jobs: int = 1
) -> dict[str, float]:
    """Execute ``paths`` under ``profile`` (:func:`execute_notebook`), ``jobs`` at a time, each written
    in place or to ``out_dir``; returns ``{notebook name: seconds}`` in the order of ``paths``. Notebooks
    share only what the pipeline's stages made before them, so their order does not change their outputs.
    A failing notebook cancels those still queued and is raised once those running have ended (each is
    written only when it completed, so nothing is left half-written); the others are reported as they end."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from tqdm import tqdm

    if jobs < 1:
        raise ValueError(f"jobs is {jobs}; expected at least 1")
    outs = {p: None if out_dir is None else Path(out_dir) / p.name for p in paths}
    seconds: dict[str, float] = {}
    bar = tqdm(total=len(paths), desc=f"reproduce ({profile})", unit="notebook")

    def finished(path: Path, s: float) -> None:
        seconds[path.name] = s
        tqdm.write(f"  {path.name}: {s:.1f} s")
        bar.update()

    if jobs == 1:
        for path in paths:
            bar.set_postfix_str(path.name)
            finished(path, execute_notebook(path, profile, out=outs[path]))
    else:
        import multiprocessing

        # spawn, not fork: the parent has torch's thread pools from the pipeline's stages
        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(execute_notebook, p, profile, outs[p]): p for p in paths}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    if f.exception() is not None:
                        for other in pending:
                            other.cancel()
                        wait(pending)
                        raise f.exception()
                    finished(futures[f], f.result())
    bar.close()
    return {p.name: seconds[p.name] for p in paths}


def reproduce(
    profile: str = "full",
    notebooks: list[Path] | None = None,
    device: str = "cpu",
    notebooks_too: bool = True,
    stages: bool = True,
    jobs: int | None = None,
) -> dict[str, float]:
    """The pipeline's stages (:func:`drip_lite.pipeline.run_pipeline`: scenes, SAC, rollouts, every
    diffusion run, evaluation, tables and figures), then every numbered notebook under ``profile``,
    ``jobs`` at a time (default :func:`default_jobs`); returns ``{stage or notebook name: seconds}`` (also
    in ``results/timings.json``).

    ``full`` writes the notebooks back in place (the committed outputs are those of a full run);
    ``quick`` and ``ci`` write executed copies to ``build/notebooks_<profile>/`` so that a trial run
    never overwrites the full outputs.
    """
    if notebooks_too or profile not in PIPELINE_ONLY_PROFILES:  # paper, classic: the stages only
        check_profile(profile)
    timings: dict[str, float] = {}
    if stages:
        timings.update({f"stage: {k}": v for k, v in run_pipeline(profile, device=device).items()})
    if not notebooks_too:
        return timings
    paths = numbered_notebooks() if notebooks is None else [Path(p) for p in notebooks]
    out_dir = None if profile == "full" else BUILD_DIR / f"notebooks_{profile}"
    timings.update(execute_notebooks(paths, profile, out_dir, default_jobs() if jobs is None else jobs))
    if stages:
        write_timings(Paths.of(profile), profile, timings)
    return timings
