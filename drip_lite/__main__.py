"""The command line: ``python -m drip_lite COMMAND ...`` (also installed as ``drip-lite``).

Commands appear here as the modules that implement them land (ARCHITECTURE.md, "Public names").

Each command imports what it runs inside its own function, for start-up time: ``--help`` or ``scenes``
should not pay for torch. There is no cycle to avoid (the CLI is the top layer, ARCHITECTURE.md, "Layers").
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from drip_lite.config import HIDDEN_DTYPES, PIPELINE_ONLY_PROFILES, PLAN_GROUPS, PROFILES
from drip_lite.files import refuse_output_over_inputs


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from drip_lite.reproduce import reproduce

    if args.profile in PIPELINE_ONLY_PROFILES and not args.no_notebooks:
        print(
            f"drip-lite reproduce: --profile {args.profile} runs the pipeline only; add --no-notebooks",
            file=sys.stderr,
        )
        return 2

    timings = reproduce(args.profile, device=args.device, notebooks_too=not args.no_notebooks, jobs=args.jobs)
    print(f"reproduce ({args.profile}): {len(timings)} stages in {sum(timings.values()):.0f} s")
    return 0


def _cmd_pipeline_worker(args: argparse.Namespace) -> int:
    from drip_lite.pipeline import ClaimsUnavailable, run_pipeline

    groups = args.groups  # None: the whole plan (nargs="+" never gives an empty list)
    if args.shard is None:  # the shared queue: start one per core, each takes the next unclaimed run
        try:
            run_pipeline(args.profile, device=args.device, groups=groups, worker=True)
        except ClaimsUnavailable as e:
            print(f"drip-lite pipeline-worker: {e}", file=sys.stderr)
            return 2
        return 0
    try:
        i, n = (int(x) for x in args.shard.split("/"))
    except ValueError:
        print(f"drip-lite pipeline-worker: --shard {args.shard!r}; expected i/n, e.g. 0/2", file=sys.stderr)
        return 2
    if not 0 <= i < n:
        print(
            f"drip-lite pipeline-worker: --shard {args.shard!r}; expected i/n with n >= 1 shards and "
            "0 <= i < n, e.g. 0/2 and 1/2",
            file=sys.stderr,
        )
        return 2
    run_pipeline(args.profile, device=args.device, groups=groups, shard=(i, n))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from drip_lite.pipeline import write_partial_report

    try:
        out, missing = write_partial_report(args.profile)
    except FileNotFoundError as e:
        print(f"drip-lite report: {e}", file=sys.stderr)
        return 2
    print(f"{out}: written; {len(missing)} evaluations of the plan still missing or stale")
    if missing:
        print("  " + ", ".join(missing))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    import numpy as np

    from drip_lite import diffusion as D
    from drip_lite.rollouts import load_rollouts
    from drip_lite.scenes import load_scenes

    cfg = D.diffusion_config(args.profile)
    if args.k_ratio is not None:
        cfg.k_ratio = args.k_ratio
    try:
        refuse_output_over_inputs(args.out, {"--data": args.data, "--scenes": args.scenes, "--sac": args.sac})
        arr = load_rollouts(args.data, load_scenes(args.scenes))
        data = D.TransitionData.from_arrays({k: v for k, v in arr.items() if k != "summary"})
        needs_sac = args.method not in ("dp", "dql")
        result = D.train(
            args.method,
            data,
            cfg,
            sac=args.sac if Path(args.sac).is_file() or needs_sac else None,
            seed=args.seed,
            device=args.device,
        )
    except (FileNotFoundError, ValueError) as e:
        print(f"drip-lite train: {e}", file=sys.stderr)
        return 2
    try:
        result.save(args.out)
    except OSError as e:  # checked before training; a full disk shows only at the write
        print(f"drip-lite train: could not write --out {args.out}: {e}", file=sys.stderr)
        return 1
    loss = "loss_nll" if "loss_nll" in result.history else "loss_dp"
    final = float(np.nanmean(result.history[loss][-200:]))
    k_star = f"k* = {result.info['k_star']}, " if "k_star" in result.info else ""
    print(
        f"wrote {args.out}: {args.method}, {result.info['steps']} steps on {result.info['n_pairs']} pairs, "
        f"{k_star}{result.info['seconds'] / 60:.1f} min; final {'NLL' if loss == 'loss_nll' else 'L_DP'} "
        f"{final:.4f}"
    )
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from drip_lite import convergence as C
    from drip_lite.figures import draw_convergence, save_figure

    try:
        spec = C.SweepSpec(
            tag=args.tag,
            methods=tuple(args.methods.split(",")),
            seeds=tuple(args.seeds),
            steps=tuple(args.steps) if args.steps else C.SWEEP_STEPS,
            recipe=args.recipe,
            data=args.data,
            train_scenes=args.scenes,
            sac=args.sac,
            val_scenes=args.val_scenes,
            demos=args.demos,
            demo_repeat=args.demo_repeat,
            demos_only=args.demos_only,
            trials=args.trials,
            flat_points=None if args.every_step else C.FLAT_POINTS,
        )
        if args.refine_k or args.width:
            return _sweep_refine(C, spec, args)
        sources = None if args.report else C.sweep_sources(spec)  # hashed once for the run and its prior row
        rows = C.sweep_rows(spec) if args.report else C.run_sweep(spec, sources=sources)
        prior = (
            C.evaluate_prior(spec, sources=sources) if not args.report or spec.prior_path.exists() else None
        )
    except (FileNotFoundError, ValueError) as e:
        print(f"drip-lite sweep: {e}", file=sys.stderr)
        return 2
    print(
        f"{'method':16s} {'recipe':7s} {'seed':>4s} {'steps':>8s} {'val overall':>11s}  95% CI        minutes"
    )
    for r in rows:
        lo, hi = r["ci95"]
        print(
            f"{r['method']:16s} {r['recipe']:7s} {r['seed']:4d} {r['step']:8d} {r['overall']:10.1%}  "
            f"[{lo:.1%}, {hi:.1%}]  {r['train_seconds'] / 60:6.1f}"
        )
    for method, recipe, seed in sorted({(r["method"], r["recipe"], r["seed"]) for r in rows}):
        by_step = {
            r["step"]: r["overall"]
            for r in rows
            if (r["method"], r["recipe"], r["seed"]) == (method, recipe, seed)
        }
        budget = C.chosen_budget(by_step, grid_last=spec.steps[-1], flat_points=C.FLAT_POINTS)
        verdict = f"chosen budget {budget:,} steps" if budget is not None else "still climbing: no budget yet"
        print(f"{method} {recipe} seed {seed}: {verdict}")
    for recipe in sorted({r["recipe"] for r in rows}):
        for method, budget in C.chosen_budgets(rows, grid_last=spec.steps[-1], recipe=recipe).items():
            verdict = f"{budget:,} steps" if budget is not None else "no verdict while a seed climbs"
            print(f"{method} {recipe}, over its seeds: {verdict}")
    band = None
    if prior is not None:
        band = (prior["success_rate"]["overall"], *prior["ci95"]["overall"])
        print(f"SAC prior (sampled) on the same episodes: {band[0]:.1%} [{band[1]:.1%}, {band[2]:.1%}]")
    if rows:
        fig = draw_convergence(C.curves(rows), band, title=f"Convergence sweep '{spec.tag}' (validation)")
        print(f"figure: {save_figure(fig, spec.results_dir / 'convergence.png')}")
    return 0


def _sweep_refine(C, spec, args: argparse.Namespace) -> int:
    """``sweep --refine-k``: the snapshots at ``--refine-step`` started from the prior at each k*/K;
    ``sweep --width``: started from the prior widened by each tau (and the widened prior alone)."""
    if args.refine_step is None:
        flag = "--refine-k" if args.refine_k else "--width"
        print(f"drip-lite sweep: {flag} needs --refine-step (the snapshot to refine)", file=sys.stderr)
        return 2

    def show(what: str, doc: dict) -> None:  # one line per evaluated start: val overall and its CI
        lo, hi = doc["ci95"]["overall"]
        print(f"{what}: val {doc['success_rate']['overall']:.1%} [{lo:.1%}, {hi:.1%}]")

    runs = [(method, seed) for method in spec.methods for seed in spec.seeds]
    at = f"step {args.refine_step:,}"
    try:
        for tau in args.width or ():
            show(
                f"the prior's Gaussian, sigma x {tau:g}, no denoising",
                C.evaluate_width(spec, None, 0, 0, tau),
            )
            for method, seed in runs:
                doc = C.evaluate_width(spec, method, seed, args.refine_step, tau)
                show(
                    f"{method} seed {seed} {at}, from the prior x {tau:g} at k* {doc['width']['k_star']}", doc
                )
        for method, seed in runs if args.refine_k else ():
            for k_ratio in args.refine_k:
                doc = C.evaluate_refinement(spec, method, seed, args.refine_step, k_ratio)
                show(f"{method} seed {seed} {at}, from the prior, k*/K {k_ratio:g}", doc)
    except (FileNotFoundError, ValueError) as e:
        print(f"drip-lite sweep: {e}", file=sys.stderr)
        return 2
    return 0


def _int_at_least(low: int, what: str):
    """argparse type: an integer >= ``low`` (argparse names the flag in its error); ``what`` says what
    the number is, for the message."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not an integer; expected {what} >= {low}"
            ) from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} is below {low}; expected {what} >= {low}")
        return value

    return parse


# numpy's default_rng([seed, i]) takes no negative entropy, hence seeds >= 0
_positive_int = _int_at_least(1, "a number of scenes")
_seed = _int_at_least(0, "a seed")
_env_steps = _int_at_least(1, "a number of environment steps")
_batch_size = _int_at_least(1, "a number of transitions per gradient step")
_interaction_steps = _int_at_least(1, "a number of interaction steps")
_trials = _int_at_least(1, "a number of episodes per scene")


def _finite_float(ok, what: str):
    """argparse type: a finite number for which ``ok(value)`` holds, ``what`` naming it in the error."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number; expected {what}") from None
        if not math.isfinite(value) or not ok(value):
            raise argparse.ArgumentTypeError(f"{value} is not {what}")
        return value

    return parse


_penalty = _finite_float(lambda v: v <= 0, "a finite reward <= 0")  # a crash must not pay
_near_length = _finite_float(lambda v: v >= 0, "0 (off) or a finite length > 0 [m]")


def _scene_file(text: str) -> str:
    """argparse type: a path an output file (scenes, checkpoint, rollouts, result JSON) can be written to:
    not a directory, no file among its parents, and a file can be created in the nearest existing folder
    (the writes make a temporary file there and rename it), so that the command fails before its work,
    not after it. A full disk is only found at the write; the commands report it as a message."""
    path = Path(text)
    if not text:
        raise argparse.ArgumentTypeError("is empty; expected the path of a file")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory; expected the path of a file")
    parent = next((p for p in path.absolute().parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: {parent} is a file, not a directory")
    if parent is not None:
        import tempfile

        try:
            with tempfile.TemporaryFile(dir=parent, prefix=".drip-lite-probe-"):
                pass
        except OSError as e:
            raise argparse.ArgumentTypeError(
                f"{text!r}: no file can be written in {parent} ({e.strerror or e})"
            ) from None
    return text


def _device(text: str) -> str:
    """argparse type: a torch device this machine has (``cpu``, ``cuda``, ``cuda:1``, ``mps``)."""
    if text == "cpu":
        return text  # no torch import for the default
    import torch

    try:
        device = torch.device(text)
    except (RuntimeError, ValueError):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a torch device; expected cpu, cuda[:i] or mps"
        ) from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0 or (device.index or 0) >= count:
            raise argparse.ArgumentTypeError(
                f"{text!r}: this machine has {count} CUDA device(s); use --device cpu"
            )
    elif device.type == "mps":
        if not torch.backends.mps.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: MPS is not available here; use --device cpu")
    elif device.type != "cpu":
        raise argparse.ArgumentTypeError(f"{text!r}: drip_lite runs on cpu, cuda or mps")
    return text


def _cmd_scenes(args: argparse.Namespace) -> int:
    from collections import Counter

    from drip_lite.scenes import generate_scenes, save_scenes, split_levels

    scenes = generate_scenes(args.n, args.seed, split=args.split, progress=True, style=args.style)
    style = "" if args.style == "classic" else f" --style {args.style}"
    meta = {
        "split": args.split,
        "n": args.n,
        "seed": args.seed,
        "style": args.style,
        "command": f"python -m drip_lite scenes{style} --split {args.split} --n {args.n} --seed {args.seed}",
    }
    try:
        save_scenes(scenes, args.out, meta=meta)
    except OSError as e:
        print(f"drip-lite scenes: could not write --out {args.out}: {e}", file=sys.stderr)
        return 1
    if args.style == "hope":
        cells = Counter(f"{s.level} {s.kind}" for s in scenes)
        shown = ", ".join(f"{k} {v}" for k, v in cells.items())
        print(f"wrote {len(scenes)} hope-style scenes ({shown}) to {args.out}")
        return 0
    levels = split_levels(args.split, args.n)
    counts = ", ".join(f"{lvl} {levels.count(lvl)}" for lvl in ("normal", "medium", "hard"))
    word = "" if args.style == "classic" else f"{args.style} "
    print(f"wrote {len(scenes)} {word}scenes ({counts}; bay and parallel alternating) to {args.out}")
    return 0


def _existing_file(text: str) -> str:
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"{text!r} does not exist or is not a file")
    return text


def _training_inputs(cfg) -> dict[str, Path | None]:
    """The files a SAC / PPO config reads (relative to the repository root, as the trainers read them)."""
    from drip_lite.files import REPO_ROOT

    names = ("train_scenes", "val_scenes", "demo_file", "init_from")
    return {n: REPO_ROOT / getattr(cfg, n) for n in names if getattr(cfg, n, None)}


def _cmd_train_sac(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from drip_lite.sac import sac_config, train

    given = {  # a flag left out keeps the profile's value (full: seed 1 and keep_best_val, the shipped prior)
        "seed": args.seed,
        "action_mask": args.action_mask,
        "keep_best_val": args.keep_best_val,
        "total_env_steps": args.env_steps,
        "train_max_steps": args.train_max_steps,
        "collision_reward": args.collision_reward,
        "timeout_reward": args.timeout_reward,
        "target_entropy": args.target_entropy,
        "n_step": args.n_step,
        "lr_final": args.lr_final,
        "hidden_dtype": args.hidden_dtype,
        "threads": args.threads,
        "env_steps_per_update": args.env_steps_per_update,
        "batch_size": args.batch_size,
        "eval_trials": args.eval_trials,
        "eval_every_steps": args.eval_every_steps,
    }
    chosen = {field: value for field, value in given.items() if value is not None}  # else the profile's
    files = {
        "train_scenes": args.train_scenes,
        "val_scenes": args.val_scenes,
        "demo_file": args.demo_file,
        "init_from": args.init_from,
    }
    chosen.update({field: value for field, value in files.items() if value is not None})
    cfg = sac_config(args.profile, device=args.device, **chosen)
    if args.lidar_near is not None:
        cfg = replace(cfg, encoder=replace(cfg.encoder, lidar_near_m=args.lidar_near))
    payload = _train_checked("train-sac", train, cfg, args.out)
    if isinstance(payload, int):
        return payload
    val = next((r["val"] for r in reversed(payload["log"]) if "val" in r), {})
    print(
        f"wrote {args.out}: {payload['env_steps']} env steps, {payload['updates']} updates, "
        f"{payload['wall_s'] / 60:.1f} min; validation success {val}"
    )
    if "selected" in payload:
        sel = payload["selected"]
        print(f"networks of the check at {sel['env_steps']} env steps: validation success {sel['val']}")
    return 0


def _train_checked(command: str, train, cfg, out: Path) -> dict | int:
    """``train(cfg, out)`` for ``train-sac`` / ``train-ppo``: the payload, or the exit code after a message
    (2: --out is one of the run's inputs, a resume file of another config, scene files that do not load;
    1: the final write failed, e.g. a full disk, which only shows at the end)."""
    try:
        refuse_output_over_inputs(out, _training_inputs(cfg))
        return train(cfg, out)
    except ValueError as e:
        print(f"drip-lite {command}: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # checked before training; a full disk shows only at the write
        print(
            f"drip-lite {command}: could not write --out {out}: {e} (the resume file keeps the run "
            "from its last save; rerun the same command to continue)",
            file=sys.stderr,
        )
        return 1


def _cmd_train_ppo(args: argparse.Namespace) -> int:
    from drip_lite.ppo import ppo_config, train

    chosen = {} if args.seed is None else {"seed": args.seed}  # else the profile's, as train-sac does
    cfg = ppo_config(args.profile, device=args.device, **chosen)
    if args.out is None:  # where the reference rows of the pipeline profile that uses this PPO look
        from drip_lite.pipeline import Paths, pipeline_profile_of

        args.out = str(Paths.of(pipeline_profile_of(args.profile) or args.profile).checkpoints / "ppo.pt")
    payload = _train_checked("train-ppo", train, cfg, args.out)
    if isinstance(payload, int):
        return payload
    val = next((r["val"] for r in reversed(payload["log"]) if "val" in r), {})
    print(
        f"wrote {args.out}: {payload['env_steps']} env steps, {payload['updates']} updates "
        f"({payload['gradient_steps']} gradient steps), {payload['wall_s'] / 60:.1f} min; "
        f"validation success {val}"
    )
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from drip_lite.results import evaluate_policy

    if args.grid is not None and args.scenes is not None:
        print(
            "drip-lite evaluate: --grid and --scenes given; --grid evaluates on the one scene of the grid "
            "file and would ignore --scenes: give one of them",
            file=sys.stderr,
        )
        return 2
    scenes = args.scenes if args.scenes is not None else "data/scenes/test.json"
    try:
        inputs = {"--policy": args.policy, "--scenes": scenes, "--grid": args.grid}
        if args.json is not None:
            refuse_output_over_inputs(args.json, inputs, out_name="--json")
        doc = evaluate_policy(
            args.policy,
            scenes,
            trials=args.trials,
            seed=args.seed,
            k_ratio=args.k_ratio,
            json_out=args.json,
            grid=args.grid,
            mask=args.mask,
            **({"n_candidates": args.candidates} if args.candidates is not None else {}),
        )
    except (FileNotFoundError, ValueError) as e:
        print(f"drip-lite evaluate: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # checked before the work; a full disk shows only here (the old file stays)
        print(f"drip-lite evaluate: could not write --json {args.json}: {e}", file=sys.stderr)
        return 1
    sr, ci = doc["success_rate"], doc["ci95"]
    for lvl in ("normal", "medium", "hard", "overall"):
        if sr[lvl] != sr[lvl]:  # nan: no scene of this level in the set
            print(f"  {lvl:8s}      –")
            continue
        print(f"  {lvl:8s} {sr[lvl]:6.1%}   95% CI [{ci[lvl][0]:.1%}, {ci[lvl][1]:.1%}]")
    print(
        f"  path length avg {doc['path_length']['avg']:.2f} m, steps avg {doc['steps']['avg']:.1f}, "
        f"gear shifts avg {doc['gear_shifts']['avg']:.2f}; {doc['ms_per_step']:.2f} ms per step"
    )
    return 0


def _cmd_collect(args: argparse.Namespace) -> int:
    from drip_lite.checkpoints import load_checkpoint
    from drip_lite.files import repo_relative
    from drip_lite.rollouts import collect_rollouts
    from drip_lite.sac import SACPolicy
    from drip_lite.scenes import load_scenes

    try:
        refuse_output_over_inputs(args.out, {"--scenes": args.scenes, "--policy": args.policy})
    except ValueError as e:
        print(f"drip-lite collect: {e}", file=sys.stderr)
        return 2
    try:  # the prior N(mu_RL, sigma_RL^2) is SAC's (Sec. IV-A): a file of another kind is refused by name
        ck = load_checkpoint(args.policy, kinds=("sac",))
        policy = SACPolicy.from_checkpoint(ck, mode="prior")
    except (FileNotFoundError, ValueError) as e:
        print(f"drip-lite collect: --policy: {e}", file=sys.stderr)
        return 2
    try:
        summary = collect_rollouts(
            policy,
            load_scenes(args.scenes),
            args.out,
            rollouts_per_scene=args.rollouts,
            seed=args.seed,
            meta={"policy": repo_relative(args.policy), "scenes_file": repo_relative(args.scenes)},
            keep_failures=args.keep_failures,
        )
    except ValueError as e:  # a scene file that does not load
        print(f"drip-lite collect: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # checked before the work; a full disk shows only at the write
        print(f"drip-lite collect: could not write --out {args.out}: {e}", file=sys.stderr)
        return 1
    failed = summary.get("failed_episodes", 0)
    kept = (
        f"{summary['episodes'] - failed} successful and {failed} failed (marked)"
        if args.keep_failures
        else (f"{summary['episodes']} successful")
    )
    print(
        f"wrote {args.out}: {summary['pairs']} pairs from {kept} episodes; "
        f"scenes with a success {summary['scenes_with_success']} of {summary['scenes']}"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drip-lite", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "reproduce",
        help="the whole pipeline (scenes, SAC, rollouts, every diffusion run, evaluation, tables, figures), "
        "then the numbered notebooks, under a profile",
    )
    p.add_argument(
        "--profile",
        choices=(*PROFILES, *PIPELINE_ONLY_PROFILES),
        default="full",
        help="paper = Table I's budgets (a GPU's work), classic = the reproduction on the classic splits "
        "and prior in data/ (both with --no-notebooks)",
    )
    p.add_argument(
        "--device",
        type=_device,
        default="cpu",
        help="torch device of the training runs (cuda where available)",
    )
    p.add_argument("--no-notebooks", action="store_true", help="run the pipeline stages only")
    p.add_argument(
        "--jobs",
        type=_int_at_least(1, "a number of notebooks at a time"),
        default=None,
        help="notebooks executed side by side (default: one per core, at most 2)",
    )
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser(
        "pipeline-worker",
        help="train and evaluate the pipeline's runs alongside other workers (to use several cores: start "
        "one per core; each takes the next run no other worker holds, tables first; then `reproduce` "
        "reuses their results)",
    )
    p.add_argument("--profile", choices=(*PROFILES, *PIPELINE_ONLY_PROFILES), default="full")
    p.add_argument(
        "--shard",
        default=None,
        help="i/n: a fixed share of the runs instead of the shared queue (the same split however many are "
        "already done)",
    )
    p.add_argument(
        "--groups",
        nargs="+",
        choices=PLAN_GROUPS,
        default=None,
        metavar="GROUP",
        help="only the runs of these plan groups (default: all), e.g. the checks whose networks are not "
        f"shipped before the tables' rows; one or more of: {', '.join(PLAN_GROUPS)}",
    )
    p.add_argument("--device", type=_device, default="cpu")
    p.set_defaults(func=_cmd_pipeline_worker)

    p = sub.add_parser(
        "report",
        help="tables.md and the figures from the results that are current now, while workers still run "
        "(missing rows say pending); lists what is left",
    )
    p.add_argument("--profile", choices=(*PROFILES, *PIPELINE_ONLY_PROFILES), default="full")
    p.set_defaults(func=_cmd_report)

    from drip_lite.diffusion import TRAIN_METHOD_NAMES

    p = sub.add_parser("train", help="train one diffusion method (Alg. 1) on the rollout dataset")
    p.add_argument(
        "--method", required=True, choices=TRAIN_METHOD_NAMES, help="bc_gauss: the Gaussian BC row"
    )
    p.add_argument("--profile", choices=(*PROFILES, "paper"), default="full")
    p.add_argument("--out", type=_scene_file, required=True, help="checkpoint to write")
    p.add_argument("--data", type=_existing_file, default="data/rollouts/train.npz", help="rollout file")
    p.add_argument("--scenes", type=_existing_file, default="data/scenes/train.json", help="its scene file")
    p.add_argument("--sac", default="data/checkpoints/sac.pt", help="the SAC prior (encoder init, k*, prior)")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--k-ratio", type=float, default=None, help="k*/K (default: Eq. (17) on the dataset)")
    p.add_argument("--device", type=_device, default="cpu", help="torch device (cuda where available)")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("scenes", help="generate a scene set (environment.md, 'Scenes')")
    p.add_argument(
        "--split",
        required=True,
        help="name of the split; 'test' has equal thirds per level, "
        "any other name the paper's 2:3:2 (hard : medium : normal)",
    )
    p.add_argument("--n", type=_positive_int, required=True, help="number of scenes (>= 1)")
    p.add_argument(
        "--seed", type=_seed, required=True, help="seed >= 0; scene i draws from default_rng([seed, i])"
    )
    p.add_argument(
        "--style",
        choices=("classic", "wide", "hope"),
        default="classic",
        help="classic: the shipped splits' layout; wide: covers HOPE's slots too (training); hope: HOPE's "
        "generation rules, its five cells in turn (a held-out test); environment.md, 'Scene styles'",
    )
    p.add_argument(
        "--out", type=_scene_file, required=True, help="output JSON file (written whole or not at all)"
    )
    p.set_defaults(func=_cmd_scenes)

    p = sub.add_parser("train-sac", help="SAC pretraining of the RL prior (notebook 03)")
    p.add_argument("--profile", choices=(*PROFILES, "paper"), default="full")
    for flag, what in (
        ("--train-scenes", "training scene file (default: the profile's, data/scenes/train.json)"),
        ("--val-scenes", "validation scene file of the checks (default: data/scenes/val.json)"),
        ("--demo-file", "search-planner demonstrations of the training scenes (default: the profile's)"),
        (
            "--init-from",
            "a SAC checkpoint to continue from: its networks and temperature start the run, the buffer "
            "starts empty, BC and the random warm-up are skipped (SACConfig.init_from)",
        ),
    ):
        p.add_argument(flag, type=_existing_file, default=None, help=what)
    p.add_argument("--out", type=_scene_file, default="data/checkpoints/sac.pt", help="checkpoint to write")
    p.add_argument("--seed", type=_seed, default=None, help="training seed (default: the profile's; full: 1)")
    p.add_argument(
        "--device", type=_device, default="cpu", help="torch device of the networks (cuda where available)"
    )
    p.add_argument(
        "--action-mask",
        action="store_true",
        default=None,
        help="act through the lidar action mask while training (HOPE)",
    )
    p.add_argument(
        "--env-steps",
        type=_env_steps,
        default=None,
        help="environment steps to train for (all envs together), instead of the profile's budget",
    )
    p.add_argument(
        "--train-max-steps",
        type=_interaction_steps,
        default=None,
        help="interaction steps per training episode (default 50; evaluation always uses 50)",
    )
    p.add_argument(
        "--env-steps-per-update",
        type=_env_steps,
        default=None,
        help="one gradient step per this many env steps (default 8: the update-to-data ratio 1/8)",
    )
    p.add_argument(
        "--batch-size",
        type=_batch_size,
        default=None,
        help="transitions per gradient step (default 256; a quarter from the demonstrations)",
    )
    p.add_argument(
        "--lidar-near",
        type=_near_length,
        default=None,
        help="[m] the encoder's near-field lidar channel exp(-clearance / this) (EncoderConfig; the full "
        "profile's is 0.5; 0 = off, the base configuration of notebook 10's lever rows)",
    )
    p.add_argument(
        "--keep-best-val",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write the networks of the best validation check instead of the last ones (SACConfig; default: "
        "the profile's, on in full; --no-keep-best-val writes the last networks)",
    )
    p.add_argument(
        "--eval-every-steps",
        type=_env_steps,
        default=None,
        help="env steps between validation checks (default: every eval_every_s wall seconds, 300 in full)",
    )
    p.add_argument(
        "--eval-trials",
        type=_trials,
        default=None,
        help="sampled episodes per validation scene in each check (default 1)",
    )
    p.add_argument(
        "--collision-reward",
        type=_penalty,
        default=None,
        help="terminal reward of a training crash or exit from the map (default -5; HOPE: minus success)",
    )
    p.add_argument(
        "--timeout-reward",
        type=_penalty,
        default=None,
        help="terminal reward of a training episode that runs out of steps (default 0)",
    )
    p.add_argument(
        "--target-entropy",
        type=_finite_float(lambda v: True, "a finite number"),
        default=None,
        help="SAC's entropy target H_target of the temperature loss [nats] (default -2 = -|A|)",
    )
    p.add_argument(
        "--n-step",
        type=_int_at_least(1, "transitions per TD target"),
        default=None,
        help="transitions summed into the TD target before it bootstraps (default 1: SAC's one-step target)",
    )
    p.add_argument(
        "--lr-final",
        type=_finite_float(lambda v: v >= 0, "a learning rate >= 0"),
        default=None,
        help="anneal every optimiser's learning rate linearly from the config's lr (3e-4) to this over the "
        "run's env steps (default: constant)",
    )
    p.add_argument(
        "--hidden-dtype",
        choices=HIDDEN_DTYPES,
        default=None,
        help="dtype of the hidden layers' matmuls in the gradient steps (default float32; bfloat16 keeps "
        "weights, output layers and losses in float32, benchmarks/sac.py)",
    )
    p.add_argument(
        "--threads",
        type=_int_at_least(1, "a number of torch threads"),
        default=None,
        help="torch intra-op threads (default 1: the pipeline trains two one-thread processes side by side; "
        "2 ran the loop 1.47x as fast on an idle 2-core machine, benchmarks/sac.py)",
    )
    p.set_defaults(func=_cmd_train_sac)

    p = sub.add_parser("train-ppo", help="PPO, the plain on-policy baseline of Table II (notebook 08)")
    p.add_argument("--profile", choices=(*PROFILES, "wide"), default="full")
    p.add_argument(
        "--out",
        type=_scene_file,
        default=None,
        help="checkpoint to write (default: where the pipeline's Table II looks: "
        "data/wide/checkpoints/ppo.pt for wide, data/checkpoints/ppo.pt for full (the classic "
        "reproduction's), else "
        "build/<profile>/checkpoints/ppo.pt)",
    )
    p.add_argument("--seed", type=_seed, default=None, help="training seed (default: the profile's)")
    p.add_argument(
        "--device", type=_device, default="cpu", help="torch device of the networks (cuda where available)"
    )
    p.set_defaults(func=_cmd_train_ppo)

    p = sub.add_parser("evaluate", help="success by level, CIs and Table III metrics of a policy")
    p.add_argument(
        "--policy",
        required=True,
        help="checkpoint file or built-in name (random, expansion_only, search, hybrid_astar = Hybrid A* at "
        "the paper-like budget, hybrid_astar_generous = at the generous one)",
    )
    p.add_argument(
        "--scenes", type=_existing_file, default=None, help="scene file (default data/scenes/test.json)"
    )
    p.add_argument("--trials", type=_trials, default=10, help="episodes per scene (paper: 10)")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--json", type=_scene_file, default=None, help="write the result document here")
    p.add_argument("--k-ratio", type=float, default=None, help="k*/K for the diffusion methods")
    p.add_argument(
        "--grid",
        type=_existing_file,
        default=None,
        help="evaluate on the scene of an occupancy-grid file (data/grids/NAME.json) instead of --scenes",
    )
    p.add_argument(
        "--mask",
        action="store_true",
        help="play the policy through the lidar action mask (drip_lite.action_mask; learned policies only)",
    )
    p.add_argument(
        "--candidates",
        type=_int_at_least(1, "a number of candidate actions"),
        default=None,
        help="N-candidate selection (Diffusion-QL: 50): N chains per step, one drawn by a softmax over Q; "
        "the critic methods only (dql, dql_rlinit, drip_rl); 1 = off",
    )
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser(
        "sweep",
        help="convergence sweep: train methods with snapshots, evaluate each on val (issue 22; resumable)",
    )
    p.add_argument("--tag", required=True, help="names the sweep's folders (one prior and dataset per tag)")
    p.add_argument(
        "--methods", default="dp_rlinit,prior_init_only,drip_il,dp,bc_gauss", help="comma-separated"
    )
    p.add_argument("--seeds", type=_seed, nargs="+", default=[0])
    p.add_argument(
        "--steps", type=_positive_int, nargs="+", default=None, help="snapshot steps (default: the grid)"
    )
    p.add_argument("--recipe", choices=("table1", "dp_ema", "dql_authors"), default="table1")
    p.add_argument("--data", type=_existing_file, default="data/rollouts/train.npz", help="rollout file")
    p.add_argument("--scenes", type=_existing_file, default="data/scenes/train.json", help="its scene file")
    p.add_argument("--sac", type=_existing_file, default="data/checkpoints/sac.pt", help="the SAC prior")
    p.add_argument("--val-scenes", type=_existing_file, default="data/scenes/val.json")
    p.add_argument(
        "--demos", type=_existing_file, default=None, help="search-planner plans of --scenes to mix in"
    )
    p.add_argument(
        "--demo-repeat", type=_positive_int, default=1, help="times the plans enter the mix (their weight)"
    )
    p.add_argument("--demos-only", action="store_true", help="train on the plans alone, no rollouts")
    p.add_argument("--trials", type=_trials, default=10, help="episodes per validation scene")
    p.add_argument("--every-step", action="store_true", help="no stopping rule: every step of the grid")
    p.add_argument("--report", action="store_true", help="print the table and figure of what is on disk")
    p.add_argument(
        "--refine-k",
        type=float,
        nargs="+",
        default=None,
        help="instead of training: start the --refine-step snapshots from the prior at these k*/K",
    )
    p.add_argument(
        "--width",
        type=_finite_float(lambda v: v > 0, "a positive number"),
        nargs="+",
        default=None,
        help="instead of training: start the --refine-step snapshots from the prior with sigma_RL x these "
        "tau, at Eq. (17)'s k* for tau sigma_RL (the width study; also the widened prior alone)",
    )
    p.add_argument(
        "--refine-step", type=_positive_int, default=None, help="the snapshot --refine-k / --width refines"
    )
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("collect", help="successful rollouts of the SAC prior (the diffusion dataset)")
    p.add_argument("--policy", type=_existing_file, required=True, help="SAC checkpoint")
    p.add_argument("--scenes", type=_existing_file, default="data/scenes/train.json")
    p.add_argument("--out", type=_scene_file, default="data/rollouts/train.npz")
    p.add_argument("--rollouts", type=_positive_int, default=4, help="rollouts per scene")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument(
        "--keep-failures",
        action="store_true",
        help="keep the failed episodes too, each pair marked by its episode's success (the critic methods "
        "learn from them; the imitation methods refuse such a file)",
    )
    p.set_defaults(func=_cmd_collect)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
