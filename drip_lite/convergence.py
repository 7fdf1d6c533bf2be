"""The convergence sweep of issue 22 (item 2): how far each diffusion method's validation success climbs
with its training budget, so that every table can train each method at a budget where its curve has
flattened instead of at one budget for all.

Each (method, recipe, seed) is **one** training run with snapshots at the sweep's step counts
(:func:`drip_lite.diffusion.train`'s ``snapshots``: no learning rate depends on the run's length, so the
snapshot at step s is the run of s steps). Each snapshot is written as a checkpoint and evaluated on the
validation scenes (never test) with the project's own harness (:func:`drip_lite.results.evaluate_policy`,
the same episodes for every method: evaluation seed 0); the prior (SAC, sampled) is evaluated on the same
episodes as the reference band. Everything is resumable: a finished snapshot's result file is kept and not
redone, and the run in progress continues from its resume file (written every 5 min and at each snapshot).

**Stopping rule (written before any run was read):** a method's run stops after the first snapshot s whose
overall validation success is less than ``flat_points`` (2) points above the snapshot at s / 2 (the issue's
"until the last doubling moves DP + RL init by < 2 points"), or at the last step of the grid. The default
grid has a doubling at every point but Table I's 60 epochs (53,040 = 60 x 884 steps of the 56,528-pair
set at batch 64): 8,840 (the ``full`` profile's 10 epochs), 17,680, 35,360, 53,040, 70,720, 141,440,
282,880.

**Budget rule (item 3, written with the stopping rule):** a method's chosen budget is s / 2 for the
snapshot s where its run stopped by the rule (so its success at twice the chosen budget is within 2 points),
or the grid's last step when the rule never fired; :func:`chosen_budget`. With several seeds, the largest
of the seeds' budgets (every seed flat there), and no verdict while any seed has none
(:func:`chosen_budgets`). A recipe other than Table I's is
adopted for a method only where it beats Table I's at the same budget by more than ``flat_points`` on val.

Files (``<run>`` = ``<method>_<recipe>_s<seed>``):

- ``data/results/convergence/<tag>/<run>_step<N>.json``: the evaluation document of each snapshot, with a
  ``sweep`` entry (tag, method, recipe, seed, step, training seconds so far);
- ``data/results/convergence/<tag>/prior.json``: the SAC prior on the same episodes;
- ``build/convergence/<tag>/<run>_step<N>.pt`` and ``<run>.resume``: the snapshot checkpoints (rebuilt by
  rerunning, so kept out of git) and the resume file of the run in progress.

    python -m drip_lite sweep --tag wide_prior --methods dp_rlinit,drip_il --seeds 0
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drip_lite import diffusion as D
from drip_lite.checkpoints import load_checkpoint
from drip_lite.evaluate import bootstrap_ci
from drip_lite.files import file_sha256, read_result_json, repo_relative, write_json
from drip_lite.results import evaluate_policy, load_or_evaluate
from drip_lite.rollouts import demonstration_arrays, load_rollouts
from drip_lite.scenes import load_scenes

SWEEP_STEPS: tuple[int, ...] = (8_840, 17_680, 35_360, 53_040, 70_720, 141_440, 282_880)
"""gradient steps of the snapshots (module docstring)"""
SWEEP_METHODS: tuple[str, ...] = ("dp", "dp_rlinit", "prior_init_only", "drip_il", "bc_gauss")
"""the imitation methods of item 2 (DP, DP + RL init from noise and from the prior, DRIP (IL), Gaussian BC)"""
RECIPES: dict[str, Callable[[D.DiffusionConfig], D.DiffusionConfig]] = {
    "table1": lambda cfg: cfg,
    "dp_ema": D.diffusion_policy_ema,
    "dql_authors": D.diffusion_ql_recipe,
}
"""``table1``: the paper's Table I settings; ``dp_ema``: with Diffusion Policy's EMA of the weights
(torch's ``AveragedModel``, power 0.75, the averaged weights evaluated); ``dql_authors``: the critic methods
with Diffusion-QL's own recipe (:func:`drip_lite.diffusion.diffusion_ql_recipe`: the averaged actor for the
TD target, gradient clipping at 1.0, 50 candidates chosen by Q at inference), Table I's chain kept"""
CRITIC_RECIPES = ("dql_authors",)
"""recipes that only a method with critics can follow"""
FLAT_POINTS = 2.0
"""[percentage points] the stopping rule's threshold (module docstring)"""


@dataclass
class SweepSpec:
    """What one sweep trains and where it writes (paths relative to ``root``, the repository)."""

    tag: str
    """names the sweep's folders (one prior and dataset per tag)"""
    methods: Sequence[str] = SWEEP_METHODS
    seeds: Sequence[int] = (0,)
    steps: Sequence[int] = SWEEP_STEPS
    recipe: str = "table1"
    data: str = "data/rollouts/train.npz"
    """the rollout file (successful episodes of the prior)"""
    train_scenes: str = "data/scenes/train.json"
    """the scenes the rollouts were collected on"""
    sac: str = "data/checkpoints/sac.pt"
    val_scenes: str = "data/scenes/val.json"
    demos: str | None = None
    """a search-planner demonstration file of the same training scenes (:func:`~drip_lite.rollouts.
    demonstration_arrays`): its plans join the dataset, ``demo_repeat`` times (issue 22, item 5: data
    better than the prior); None: the rollouts alone"""
    demo_repeat: int = 1
    """how many times the demonstrations enter the mix (batches are uniform over pairs: this weights them)"""
    demos_only: bool = False
    """train on the demonstrations alone (the rollouts left out)"""
    trials: int = 10
    """episodes per validation scene"""
    eval_seed: int = 0
    flat_points: float | None = FLAT_POINTS
    """the stopping rule's threshold; None: every step of the grid"""
    root: Path = field(default_factory=Path.cwd)

    def __post_init__(self) -> None:
        if not self.tag or any(c in self.tag for c in "/\\ ") or self.tag.startswith("."):
            raise ValueError(f"tag is {self.tag!r}; expected a plain folder name")
        unknown = [m for m in self.methods if m not in D.TRAIN_METHOD_NAMES]
        if unknown:
            raise ValueError(f"methods {unknown} are not trainable; expected some of {D.TRAIN_METHOD_NAMES}")
        if self.recipe not in RECIPES:
            raise ValueError(f"recipe is {self.recipe!r}; expected one of {', '.join(RECIPES)}")
        no_critic = [m for m in self.methods if not D.method_spec(m).offline_rl]
        if self.recipe in CRITIC_RECIPES and no_critic:
            raise ValueError(f"recipe {self.recipe!r} trains critics; {no_critic} have none")
        steps = list(self.steps)
        if not steps or steps != sorted(set(steps)) or steps[0] < 1:
            raise ValueError(f"steps are {steps}; expected increasing positive gradient-step counts")
        if self.trials < 1:
            raise ValueError(f"trials is {self.trials!r}; expected >= 1")
        if self.demo_repeat < 1:
            raise ValueError(f"demo_repeat is {self.demo_repeat!r}; expected >= 1")
        if (self.demos_only or self.demo_repeat > 1) and self.demos is None:
            raise ValueError("demos_only / demo_repeat weight a demonstration file; give demos")

    def run_name(self, method: str, seed: int) -> str:
        return f"{method}_{self.recipe}_s{seed}"

    @property
    def results_dir(self) -> Path:
        return self.root / "data" / "results" / "convergence" / self.tag

    @property
    def work_dir(self) -> Path:
        return self.root / "build" / "convergence" / self.tag

    def result_path(self, method: str, seed: int, step: int) -> Path:
        return self.results_dir / f"{self.run_name(method, seed)}_step{step}.json"

    def checkpoint_path(self, method: str, seed: int, step: int) -> Path:
        return self.work_dir / f"{self.run_name(method, seed)}_step{step}.pt"

    def resume_path(self, method: str, seed: int) -> Path:
        return self.work_dir / f"{self.run_name(method, seed)}.resume"

    @property
    def prior_path(self) -> Path:
        return self.results_dir / "prior.json"


def flat_after(success_by_step: dict[int, float], step: int, flat_points: float | None) -> bool:
    """The stopping rule at snapshot ``step``: its overall success (a fraction) is less than
    ``flat_points`` points above the snapshot at ``step / 2`` (one within 5 % of it); False when there is
    none or the rule is off."""
    if flat_points is None:
        return False
    half = [s for s in success_by_step if s < step and abs(s - step / 2) <= 0.05 * step / 2]
    if not half:
        return False
    return 100.0 * (success_by_step[step] - success_by_step[half[0]]) < flat_points


def sweep_config(spec: SweepSpec, n_pairs: int, last_step: int) -> D.DiffusionConfig:
    """The run's config: the ``full`` profile's (Table I), the recipe applied, long enough for
    ``last_step`` (epochs and max_steps; neither changes a step before it)."""
    cfg = RECIPES[spec.recipe](D.diffusion_config("full"))
    per_epoch = math.ceil(n_pairs / cfg.batch_size)
    cfg.epochs = float(math.ceil(last_step / per_epoch))
    cfg.max_steps = int(last_step)
    return cfg


def _load_data(spec: SweepSpec) -> D.TransitionData:
    """The sweep's dataset: the rollouts, the demonstrations (``demo_repeat`` times), or both."""
    scenes = load_scenes(spec.root / spec.train_scenes)
    parts = []
    if not spec.demos_only:
        arr = load_rollouts(spec.root / spec.data, scenes)
        parts.append(D.TransitionData.from_arrays({k: v for k, v in arr.items() if k != "summary"}))
    if spec.demos is not None:
        arr = demonstration_arrays(spec.root / spec.demos, scenes, spec.root / spec.sac)
        parts += [
            D.TransitionData.from_arrays({k: v for k, v in arr.items() if k != "summary"})
        ] * spec.demo_repeat
    return D.TransitionData.concatenate(parts)


def sweep_sources(spec: SweepSpec) -> dict[str, str]:
    """What every result of the sweep depends on, by content: the SHA-256 of the prior's checkpoint, of the
    rollout file and of the validation scenes, and with demonstrations their file's and the mix. Each result
    file records them (``sweep`` entry)."""
    out = {
        "sac_sha256": file_sha256(spec.root / spec.sac),
        "data_sha256": file_sha256(spec.root / spec.data),
        "val_scenes_sha256": file_sha256(spec.root / spec.val_scenes),
    }
    if spec.demos is not None:  # a mix: the demonstrations and their weight too
        out["demos_sha256"] = file_sha256(spec.root / spec.demos)
        out["data_mix"] = f"{'' if spec.demos_only else 'rollouts + '}demos x {spec.demo_repeat}"
    return out


def _check_current(spec: SweepSpec, doc: dict, sources: dict[str, str], path: Path) -> None:
    """Refuse a result file of this tag that another prior, dataset, scene set, trial count or evaluation
    seed made (a tag holds one of each, module docstring). Files written before the hashes were recorded
    carry none and are taken as they are."""
    recorded = doc.get("sweep", {})
    if "sac_sha256" in recorded:  # a file that records its sources: they must be these, no more, no fewer
        keys = sorted({*sources, *(k for k in recorded if k.endswith("_sha256") or k == "data_mix")})
        stale = [k for k in keys if recorded.get(k) != sources.get(k)]
    else:
        stale = []
    stale += [k for k, v in (("trials", spec.trials), ("seed", spec.eval_seed)) if doc.get(k, v) != v]
    if stale:
        raise ValueError(
            f"{repo_relative(path)} was made with another {', '.join(stale)} than sweep {spec.tag!r} has "
            "now; a tag holds one prior, dataset and protocol: run under a new --tag, or delete its results"
        )


def evaluate_prior(spec: SweepSpec, progress: bool = True, sources: dict[str, str] | None = None) -> dict:
    """The SAC prior (sampled, as it made the rollouts) on the sweep's validation episodes; reused when its
    file exists and is current (:func:`_check_current`)."""
    sources = sweep_sources(spec) if sources is None else sources
    if spec.prior_path.exists():
        doc = read_result_json(spec.prior_path)
        _check_current(spec, doc, sources, spec.prior_path)
        return doc
    doc = evaluate_policy(
        str(spec.root / spec.sac), str(spec.root / spec.val_scenes), trials=spec.trials, seed=spec.eval_seed,
        progress=progress,
    )  # fmt: skip
    doc["sweep"] = {"tag": spec.tag, "method": "sac_prior", **sources}
    write_json(doc, spec.prior_path)
    return doc


def run_sweep(
    spec: SweepSpec,
    progress: bool = True,
    log: Callable[[str], None] = print,
    sources: dict[str, str] | None = None,
) -> list[dict]:
    """Train and evaluate every (method, seed) of ``spec`` (module docstring); returns the rows of
    :func:`sweep_rows`. Finished snapshots are kept; an interrupted run resumes. ``sources``:
    :func:`sweep_sources` of ``spec`` when the caller has them already."""
    sources = sweep_sources(spec) if sources is None else sources
    evaluate_prior(spec, progress, sources)
    data = None
    for method in spec.methods:
        for seed in spec.seeds:
            done = _evaluated(spec, method, seed, sources)
            if _run_finished(spec, done):
                continue
            if data is None:
                data = _load_data(spec)
            todo = [s for s in spec.steps if s not in done]
            log(f"sweep {spec.tag}: {spec.run_name(method, seed)}, snapshots {todo}")
            _train_run(spec, method, seed, data, done, sources, progress, log)
    return sweep_rows(spec)


class _Stop(Exception):
    """Raised by the snapshot callback when the stopping rule fires (the run ends there)."""


def _evaluated(spec: SweepSpec, method: str, seed: int, sources: dict[str, str]) -> dict[int, float]:
    out = {}
    for step in spec.steps:
        path = spec.result_path(method, seed, step)
        if path.exists():
            doc = read_result_json(path)
            _check_current(spec, doc, sources, path)
            out[step] = float(doc["success_rate"]["overall"])
    return out


def _run_finished(spec: SweepSpec, done: dict[int, float]) -> bool:
    if spec.steps[-1] in done:
        return True
    return any(flat_after(done, s, spec.flat_points) for s in done)


def _train_run(
    spec: SweepSpec,
    method: str,
    seed: int,
    data: D.TransitionData,
    done: dict[int, float],
    sources: dict[str, str],
    progress: bool,
    log: Callable[[str], None],
) -> None:
    cfg = sweep_config(spec, len(data), spec.steps[-1])
    # every method gets the prior's checkpoint: DP and DQL from scratch take only its encoder *shape* from it
    # (near-field channel, no BEV), as the pipeline's rows do; without it they would get EncoderConfig()'s
    sac = str(spec.root / spec.sac)

    def on_snapshot(result: D.TrainResult) -> None:
        step = int(result.info["steps"])
        if step not in done:
            ck = spec.checkpoint_path(method, seed, step)
            result.save(ck)
            doc = evaluate_policy(
                str(ck), str(spec.root / spec.val_scenes), trials=spec.trials, seed=spec.eval_seed,
                progress=progress,
            )  # fmt: skip
            doc["sweep"] = {
                "tag": spec.tag,
                "method": method,
                "recipe": spec.recipe,
                "seed": int(seed),
                "step": step,
                "train_seconds": float(result.info["seconds"]),
                "data": repo_relative(spec.root / spec.data),
                "sac": repo_relative(spec.root / spec.sac),
                **sources,
            }
            write_json(doc, spec.result_path(method, seed, step))
            done[step] = float(doc["success_rate"]["overall"])
            log(
                f"  step {step}: val overall {done[step]:.1%} ({result.info['seconds'] / 60:.1f} min trained)"
            )
        if flat_after(done, step, spec.flat_points):
            log(f"  flat: less than {spec.flat_points} points over step {step // 2}; the run stops here")
            raise _Stop

    spec.work_dir.mkdir(parents=True, exist_ok=True)
    resume = spec.resume_path(method, seed)
    try:
        D.train(
            method, data, cfg, sac=sac, seed=seed, progress=progress, snapshots=tuple(spec.steps),
            on_snapshot=on_snapshot, resume_file=resume,
        )  # fmt: skip
    except _Stop:
        resume.unlink(missing_ok=True)  # the run is over by the rule: nothing to resume


def sweep_rows(spec: SweepSpec) -> list[dict[str, Any]]:
    """One row per evaluated snapshot on disk: method, recipe, seed, step, overall success and its CI,
    by level, the per-scene success vector, training seconds."""
    rows = []
    for path in sorted(spec.results_dir.glob("*_step*.json")):
        doc = read_result_json(path)
        sw = doc.get("sweep", {})
        rows.append(
            {
                "method": sw["method"],
                "recipe": sw["recipe"],
                "seed": sw["seed"],
                "step": sw["step"],
                "overall": doc["success_rate"]["overall"],
                "ci95": doc["ci95"]["overall"],
                "by_level": {k: doc["success_rate"][k] for k in ("normal", "medium", "hard")},
                "per_scene": np.asarray(doc["per_scene"], dtype=float),
                "train_seconds": sw["train_seconds"],
            }
        )
    return sorted(rows, key=lambda r: (r["method"], r["recipe"], r["step"], r["seed"]))


def curves(
    rows: Sequence[dict[str, Any]], n_boot: int = 2000
) -> dict[tuple[str, str], dict[str, np.ndarray]]:
    """Per (method, recipe): steps, the success averaged over the seeds evaluated at each step, and its
    95 % bootstrap CI over validation scenes (of the seed-averaged per-scene success), and the seed count."""
    out: dict[tuple[str, str], dict[str, list]] = {}
    for key in sorted({(r["method"], r["recipe"]) for r in rows}):
        acc: dict[str, list] = {"step": [], "mean": [], "lo": [], "hi": [], "seeds": []}
        for step in sorted({r["step"] for r in rows if (r["method"], r["recipe"]) == key}):
            group = [r for r in rows if (r["method"], r["recipe"]) == key and r["step"] == step]
            per_scene = np.mean([r["per_scene"] for r in group], axis=0)
            lo, hi = bootstrap_ci(per_scene, n_boot=n_boot)
            acc["step"].append(step)
            acc["mean"].append(float(np.mean([r["overall"] for r in group])))
            acc["lo"].append(lo)
            acc["hi"].append(hi)
            acc["seeds"].append(len(group))
        out[key] = {k: np.asarray(v) for k, v in acc.items()}
    return out


def chosen_budget(
    success_by_step: dict[int, float], grid_last: int, flat_points: float | None = FLAT_POINTS
) -> int | None:
    """The budget rule (module docstring) on one run's val success by snapshot step: the snapshot at half
    of the first s where :func:`flat_after` fires; else ``grid_last`` (the grid's end) when the run got
    there; None while the run is still climbing short of it (no verdict yet)."""
    steps = sorted(success_by_step)
    for s in steps:
        if flat_after(success_by_step, s, flat_points):
            return next(h for h in steps if abs(h - s / 2) <= 0.05 * s / 2)
    return grid_last if grid_last in success_by_step else None


def chosen_budgets(
    rows: Sequence[dict[str, Any]], grid_last: int, recipe: str = "table1"
) -> dict[str, int | None]:
    """The budget rule over seeds (module docstring) for every method of ``rows`` (:func:`sweep_rows`) with
    ``recipe``: the largest of its seeds' :func:`chosen_budget`, None while a seed has no verdict."""
    out: dict[str, int | None] = {}
    for method in sorted({r["method"] for r in rows if r["recipe"] == recipe}):
        runs = [r for r in rows if (r["method"], r["recipe"]) == (method, recipe)]
        per_seed = [
            chosen_budget({r["step"]: r["overall"] for r in runs if r["seed"] == seed}, grid_last)
            for seed in sorted({r["seed"] for r in runs})
        ]
        out[method] = None if None in per_seed else max(per_seed)
    return out


def refinement_path(spec: SweepSpec, method: str, seed: int, step: int, k_ratio: float) -> Path:
    """Where :func:`evaluate_refinement` writes: ``<results>/refine/<run>_step<N>_k<r>.json``."""
    return spec.results_dir / "refine" / f"{spec.run_name(method, seed)}_step{step}_k{k_ratio:g}.json"


def evaluate_refinement(
    spec: SweepSpec, method: str, seed: int, step: int, k_ratio: float, progress: bool = True
) -> dict:
    """One snapshot of the sweep (its checkpoint under ``build/``) started **from the prior** at
    k* = k_ratio K and denoised from there (Alg. 2), on the sweep's validation episodes: how much a trained
    head moves the prior's samples when it is given more of the chain (issue 22, item 5: k*/K on converged
    heads). For a head trained on the standard pair (DP + RL init, prior init only) any k* is a valid start;
    DRIP's aligned table is trained for one k*. Reused while the checkpoint's bytes are the same
    (:func:`drip_lite.results.load_or_evaluate`)."""
    if not 0.0 < k_ratio <= 1.0:
        raise ValueError(f"k_ratio is {k_ratio!r}; expected a fraction in (0, 1]")
    ck = spec.checkpoint_path(method, seed, step)
    if not ck.is_file():
        raise FileNotFoundError(f"no snapshot {repo_relative(ck)}; run the sweep to step {step} first")
    out = refinement_path(spec, method, seed, step, k_ratio)
    out.parent.mkdir(parents=True, exist_ok=True)
    run = {"tag": spec.tag, "method": method, "seed": int(seed), "step": int(step)}  # k*: policy_options
    return load_or_evaluate(
        out, str(ck), str(spec.root / spec.val_scenes), trials=spec.trials, seed=spec.eval_seed,
        progress=progress, labels={"refine": run}, k_ratio=k_ratio, start_from_prior=True,
    )  # fmt: skip


# ------------------------------------------------------------------------------------ the width study
def width_k_star(spec: SweepSpec, tau: float, checkpoint: str | Path | None = None) -> int:
    """k* by Eq. (17) (k selection) for a prior tau times as wide: the inference-grid step whose noise level
    sqrt(1 - abar_k) is nearest tau times the mean sigma_RL of the training pairs. With a snapshot
    ``checkpoint``, from what that head was trained with (:func:`_trained_width_k_star`); without one, from
    the sweep's rollout file and the ``full`` profile's schedule (the no-denoising row)."""
    if checkpoint is not None:
        return _trained_width_k_star(load_checkpoint(checkpoint), tau, checkpoint)
    if spec.demos is not None:
        raise ValueError(
            "the width study reads sigma_RL of the rollout file; this tag mixes in demonstrations"
        )
    with np.load(spec.root / spec.data) as z:
        sigma_rl = np.asarray(z["sigma_rl"], dtype=np.float64)
    cfg = D.diffusion_config("full")
    return D.select_k_star_on_grid(
        tau * sigma_rl, D.alpha_bars_of(cfg.schedule), cfg.schedule.inference_steps
    )


def _trained_width_k_star(ck: dict[str, Any], tau: float, where: str | Path) -> int:
    """:func:`width_k_star` for the snapshot dict ``ck`` (read from ``where``): its recorded mean sigma_RL,
    schedule and grid; at tau = 1 this must give the k* it was trained and is evaluated with, else
    ValueError."""
    cfg = D.DiffusionConfig.from_dict(ck["config"])
    sigma_mean = float(ck["info"]["sigma_rl_mean"])
    abar = D.alpha_bars_of(cfg.schedule)

    def pick(t: float) -> int:
        return D.select_k_star_on_grid(np.array([t * sigma_mean]), abar, cfg.schedule.inference_steps)

    if pick(1.0) != int(ck["info"]["k_star"]):
        raise ValueError(
            f"{repo_relative(where)} was trained with k* = {ck['info']['k_star']}, not Eq. (17)'s "
            f"{pick(1.0)}: the width study widens heads whose k* is Eq. (17)'s"
        )
    return int(pick(tau))


def width_path(spec: SweepSpec, method: str | None, seed: int, step: int, tau: float) -> Path:
    """Where :func:`evaluate_width` writes: ``<results>/width/<run>_step<N>_tau<t>.json``, or for
    ``method`` None (the prior's own widened Gaussian, no denoising) ``<results>/width/prior_tau<t>.json``."""
    if method is None:
        return spec.results_dir / "width" / f"prior_tau{tau:g}.json"
    return spec.results_dir / "width" / f"{spec.run_name(method, seed)}_step{step}_tau{tau:g}.json"


def evaluate_width(
    spec: SweepSpec, method: str | None, seed: int, step: int, tau: float, progress: bool = True
) -> dict:
    """The width study (issue 22, item 5) on the sweep's validation episodes: a snapshot started from the
    prior with sigma_RL scaled by ``tau``, at the k* Eq. (17) picks for tau sigma_RL (:func:`width_k_star`),
    and denoised from there; ``method`` None evaluates the widened prior itself, N(mu_RL, (tau sigma_RL)^2)
    sampled and clipped (no denoising: what the head is given). Can a trained head pull a prior that is too
    wide back to its data? Reused while the checkpoint's bytes are the same."""
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau is {tau!r}; expected a positive number")
    out = width_path(spec, method, seed, step, tau)
    out.parent.mkdir(parents=True, exist_ok=True)
    if method is None:
        ck = spec.root / spec.sac
        k_star = width_k_star(spec, tau)
        options: dict[str, Any] = {"mode": "prior", "sigma_scale": float(tau)}
        run = {"tag": spec.tag, "method": "sac_prior_gaussian", "tau": float(tau)}
    else:
        ck = spec.checkpoint_path(method, seed, step)
        if not ck.is_file():
            raise FileNotFoundError(f"no snapshot {repo_relative(ck)}; run the sweep to step {step} first")
        snapshot = load_checkpoint(ck)  # read once: its k* record and its schedule's K
        k_star = _trained_width_k_star(snapshot, tau, ck)
        K = D.DiffusionConfig.from_dict(snapshot["config"]).schedule.K
        options = {"k_ratio": k_star / K, "start_from_prior": True, "sigma_scale": float(tau)}
        run = {"tag": spec.tag, "method": method, "seed": int(seed), "step": int(step), "tau": float(tau)}
    return load_or_evaluate(
        out, str(ck), str(spec.root / spec.val_scenes), trials=spec.trials, seed=spec.eval_seed,
        progress=progress, labels={"width": {**run, "k_star": int(k_star)}}, **options,
    )  # fmt: skip
