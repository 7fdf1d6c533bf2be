"""convergence.py: the sweep trains each method once with snapshots, evaluates each snapshot once, stops by
its rule, and resumes after a crash (issue 22, item 2). Evaluation is replaced by a scripted one here; the
training is the real loop on a synthetic dataset."""

import sys
from pathlib import Path

import numpy as np
import pytest

from drip_lite import convergence as C
from drip_lite import diffusion as D
from drip_lite.checkpoints import load_checkpoint, save_checkpoint
from drip_lite.files import file_sha256, read_result_json, write_json

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_diffusion import fake_sac, synthetic_data  # noqa: E402

REAL_LOAD_DATA = C._load_data


@pytest.mark.parametrize(
    ("by_step", "step", "flat"),
    [
        ({10: 0.50, 20: 0.519}, 20, True),  # +1.9 points over the half: flat
        ({10: 0.50, 20: 0.52}, 20, False),  # +2.0 points: still climbing
        ({10: 0.60, 20: 0.55}, 20, True),  # a drop is flat too
        ({10: 0.50, 15: 0.50}, 15, False),  # no snapshot at half the steps
        ({10: 0.50, 21: 0.50}, 21, True),  # 10.5 within 5 % of 10
    ],
)
def test_the_stopping_rule_compares_a_snapshot_with_the_one_at_half_its_steps(by_step, step, flat):
    assert C.flat_after(by_step, step, 2.0) is flat
    assert C.flat_after(by_step, step, None) is False


@pytest.mark.parametrize(
    ("by_step", "budget"),
    [
        ({10: 0.4, 20: 0.5, 40: 0.51}, 20),  # 40 adds 1 point over 20: 20 is enough
        ({10: 0.4, 20: 0.41, 40: 0.6}, 10),  # the first flat doubling decides, even if a later one climbs
        ({10: 0.4, 20: 0.5, 40: 0.6}, None),  # still climbing, grid not done: no verdict
        ({10: 0.4, 20: 0.5, 40: 0.6, 80: 0.7}, 80),  # climbing to the grid's end: its last step
    ],
)
def test_the_chosen_budget_is_half_the_first_flat_snapshot_or_the_grids_end(by_step, budget):
    assert C.chosen_budget(by_step, grid_last=80) == budget


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tag": "a/b"}, "plain folder name"),
        ({"tag": "t", "methods": ("nope",)}, "not trainable"),
        ({"tag": "t", "recipe": "adam"}, "recipe"),
        ({"tag": "t", "steps": (20, 10)}, "increasing"),
        ({"tag": "t", "trials": 0}, "trials"),
        ({"tag": "t", "methods": ("dql", "drip_il"), "recipe": "dql_authors"}, "has none|have none"),
    ],
)
def test_a_sweep_spec_refuses_what_it_cannot_run(kwargs, match):
    with pytest.raises(ValueError, match=match):
        C.SweepSpec(**kwargs)


def test_the_sweep_config_reaches_the_last_step_and_keeps_table_one_otherwise():
    cfg = C.sweep_config(C.SweepSpec(tag="t"), n_pairs=56_528, last_step=282_880)
    assert D.n_train_steps(cfg, 56_528) == 282_880
    assert (cfg.batch_size, cfg.head_lr, cfg.encoder_lr, cfg.ema) == (64, 1e-4, 1e-5, None)
    ema = C.sweep_config(C.SweepSpec(tag="t", recipe="dp_ema"), n_pairs=100, last_step=10)
    assert ema.ema == "power" and ema.ema_eval
    spec = C.SweepSpec(tag="t", methods=("dql", "dql_rlinit", "drip_rl"), recipe="dql_authors")
    authors = C.sweep_config(spec, n_pairs=100, last_step=10)
    assert (authors.ema, authors.ema_decay, authors.ema_td_target, authors.ema_eval) == (
        "constant",
        0.995,
        True,
        False,
    )
    assert (authors.max_grad_norm, authors.n_candidates, authors.schedule) == (1.0, 50, cfg.schedule)


def test_the_cli_offers_every_recipe_of_the_sweep():
    from drip_lite.__main__ import build_parser

    sweep = build_parser()._subparsers._group_actions[0].choices["sweep"]
    recipe = next(a for a in sweep._actions if a.dest == "recipe")
    assert tuple(recipe.choices) == tuple(C.RECIPES)


@pytest.fixture
def sweep_world(tmp_path, monkeypatch):
    """A repository root with a fake SAC checkpoint, the synthetic dataset and a scripted evaluation whose
    success climbs 10 points per snapshot until step 4, then stays."""
    sac = fake_sac()
    save_checkpoint(tmp_path / "sac.pt", "sac", {k: v for k, v in sac.items() if k != "kind"})
    for name in ("data/rollouts/train.npz", "data/scenes/val.json"):  # only hashed: the loaders are scripted
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(name.encode())
    monkeypatch.setattr(C, "_load_data", lambda spec: synthetic_data(n=40))
    evaluated = []

    def scripted(policy, scenes_file, trials, seed, progress=True):
        if policy.endswith("sac.pt"):
            step, success = 0, 0.7
        else:
            step = int(policy.rsplit("_step", 1)[1].removesuffix(".pt"))
            assert Path(policy).is_file()  # the snapshot was written before it was evaluated
            success = 0.3 + 0.1 * min(step, 4)
        evaluated.append(step)
        per_scene = success + np.tile([-0.1, 0.1], 10)  # mean: success
        return {
            "success_rate": {"overall": success, "normal": success, "medium": success, "hard": success},
            "ci95": {"overall": [success - 0.05, success + 0.05]},
            "per_scene": per_scene.tolist(),
            "trials": trials,
            "seed": seed,
        }

    monkeypatch.setattr(C, "evaluate_policy", scripted)
    spec = C.SweepSpec(tag="t", methods=("drip_il",), steps=(1, 2, 4, 8, 16), sac="sac.pt", root=tmp_path)
    return spec, evaluated


def test_the_sweep_stops_when_a_doubling_adds_less_than_two_points_and_does_not_redo_work(sweep_world):
    spec, evaluated = sweep_world
    rows = C.run_sweep(spec, progress=False, log=lambda _: None)
    # 1 -> 2 -> 4 climb 10 points each, 8 adds nothing over 4: the run stops at 8, 16 is never trained
    assert evaluated == [0, 1, 2, 4, 8]
    assert [r["step"] for r in rows] == [1, 2, 4, 8]
    assert not spec.resume_path("drip_il", 0).exists()
    assert spec.result_path("drip_il", 0, 8).exists() and not spec.result_path("drip_il", 0, 16).exists()
    C.run_sweep(spec, progress=False, log=lambda _: None)  # everything on disk: nothing trained or evaluated
    assert evaluated == [0, 1, 2, 4, 8]
    curve = C.curves(rows)[("drip_il", "table1")]
    np.testing.assert_allclose(curve["mean"], [0.4, 0.5, 0.7, 0.7])
    assert (curve["lo"] <= curve["mean"]).all() and (curve["mean"] <= curve["hi"]).all()


def test_an_interrupted_sweep_resumes_from_its_last_snapshot(sweep_world, monkeypatch):
    spec, evaluated = sweep_world
    real = C.evaluate_policy

    def crash_at_four(policy, *args, **kwargs):
        if policy.endswith("_step4.pt"):
            raise KeyboardInterrupt
        return real(policy, *args, **kwargs)

    monkeypatch.setattr(C, "evaluate_policy", crash_at_four)
    with pytest.raises(KeyboardInterrupt):
        C.run_sweep(spec, progress=False, log=lambda _: None)
    assert spec.resume_path("drip_il", 0).exists()
    monkeypatch.setattr(C, "evaluate_policy", real)
    rows = C.run_sweep(spec, progress=False, log=lambda _: None)
    assert evaluated == [0, 1, 2, 4, 8]  # 1 and 2 once each; 4 handed over again from the resume file
    assert [r["step"] for r in rows] == [1, 2, 4, 8]


def test_every_method_of_the_sweep_gets_the_priors_encoder_shape(sweep_world, monkeypatch):
    spec, _ = sweep_world
    shapes = []
    real = D.train

    def spy(method, data, config, sac=None, **kwargs):
        shapes.append((method, sac))
        return real(method, data, config, sac=sac, **kwargs)

    monkeypatch.setattr(C.D, "train", spy)
    spec.methods = ("dp",)
    C.run_sweep(spec, progress=False, log=lambda _: None)
    assert shapes == [("dp", str(spec.root / spec.sac))]
    snapshot = load_checkpoint(spec.checkpoint_path("dp", 0, 1))
    assert snapshot["encoder_config"] == load_checkpoint(spec.root / spec.sac)["encoder_config"]


def test_a_tags_results_from_another_prior_or_protocol_are_refused_not_reused(sweep_world):
    spec, evaluated = sweep_world
    C.run_sweep(spec, progress=False, log=lambda _: None)
    recorded = read_result_json(spec.result_path("drip_il", 0, 1))["sweep"]
    assert recorded["sac_sha256"] == file_sha256(spec.root / spec.sac)
    (spec.root / spec.data).write_bytes(b"other rollouts")
    with pytest.raises(ValueError, match="data_sha256"):
        C.run_sweep(spec, progress=False, log=lambda _: None)
    (spec.root / spec.data).write_bytes(spec.data.encode())
    spec.trials = 5
    with pytest.raises(ValueError, match="trials"):
        C.run_sweep(spec, progress=False, log=lambda _: None)
    assert evaluated == [0, 1, 2, 4, 8]  # nothing evaluated again


def test_result_files_from_before_the_hashes_were_recorded_are_taken_as_they_are(sweep_world):
    spec, evaluated = sweep_world
    C.run_sweep(spec, progress=False, log=lambda _: None)
    for path in [spec.prior_path, *spec.results_dir.glob("*_step*.json")]:
        doc = read_result_json(path)
        doc["sweep"] = {k: v for k, v in doc["sweep"].items() if not k.endswith("_sha256")}
        write_json(doc, path)
    C.run_sweep(spec, progress=False, log=lambda _: None)
    assert evaluated == [0, 1, 2, 4, 8]


def test_a_sweep_with_demonstrations_trains_on_the_weighted_mix_and_records_it(sweep_world, monkeypatch):
    spec, _ = sweep_world
    rollouts, demos = synthetic_data(n=40, seed=0), synthetic_data(n=5, seed=9)
    monkeypatch.setattr(C, "load_rollouts", lambda path, scenes: _flat(rollouts))
    monkeypatch.setattr(C, "demonstration_arrays", lambda path, scenes, prior: _flat(demos))
    monkeypatch.setattr(C, "load_scenes", lambda path: [])
    monkeypatch.setattr(C, "_load_data", REAL_LOAD_DATA)
    (spec.root / "demos.json").write_text("{}")
    spec.demos, spec.demo_repeat = "demos.json", 3
    sizes = []
    real = D.train

    def spy(method, data, *args, **kwargs):
        sizes.append(len(data))
        return real(method, data, *args, **kwargs)

    monkeypatch.setattr(C.D, "train", spy)
    C.run_sweep(spec, progress=False, log=lambda _: None)
    assert sizes == [40 + 3 * 5]
    recorded = read_result_json(spec.result_path("drip_il", 0, 1))["sweep"]
    assert recorded["data_mix"] == "rollouts + demos x 3" and recorded["demos_sha256"] == file_sha256(
        spec.root / "demos.json"
    )
    spec.demo_repeat = 1  # another weight is another dataset: refused under the same tag
    with pytest.raises(ValueError, match="data_mix"):
        C.run_sweep(spec, progress=False, log=lambda _: None)
    only = C.SweepSpec(
        tag="t2",
        methods=("drip_il",),
        steps=(1,),
        sac="sac.pt",
        root=spec.root,
        demos="demos.json",
        demos_only=True,
    )
    C.run_sweep(only, progress=False, log=lambda _: None)
    assert sizes[-1] == 5
    with pytest.raises(ValueError, match="give demos"):
        C.SweepSpec(tag="t", demos_only=True)


def _flat(data: D.TransitionData) -> dict:
    arrays = {**data.obs, **{f"next_{k}": v for k, v in data.next_obs.items()}}
    return {
        **arrays,
        "action": data.action,
        "mu_rl": data.mu_rl,
        "sigma_rl": data.sigma_rl,
        "reward": data.reward,
        "done": data.done,
        "summary": {},
    }


def test_the_budget_over_seeds_is_the_largest_seeds_and_none_while_a_seed_has_no_verdict():
    def rows(method, seed, by_step, recipe="table1"):
        return [
            {"method": method, "recipe": recipe, "seed": seed, "step": s, "overall": v}
            for s, v in by_step.items()
        ]

    flat_early = {10: 0.4, 20: 0.41}  # budget 10
    flat_later = {10: 0.4, 20: 0.5, 40: 0.51}  # budget 20
    climbing = {10: 0.4, 20: 0.5, 40: 0.6}  # no verdict yet
    sweep = (
        rows("a", 0, flat_early)
        + rows("a", 1, flat_later)
        + rows("b", 0, flat_early)
        + rows("b", 1, climbing)
    )
    sweep += rows("c", 0, climbing, recipe="dp_ema")
    assert C.chosen_budgets(sweep, grid_last=80) == {"a": 20, "b": None}
    assert C.chosen_budgets(sweep, grid_last=80, recipe="dp_ema") == {"c": None}


def test_a_snapshot_is_refined_from_the_prior_at_the_asked_k_and_the_result_says_so(sweep_world, monkeypatch):
    spec, _ = sweep_world
    C.run_sweep(spec, progress=False, log=lambda _: None)
    calls = []

    def spy(json_path, policy, scenes_file, trials, seed, progress=True, labels=None, **kwargs):
        calls.append((Path(json_path), Path(policy), trials, seed, labels, kwargs))
        return {"success_rate": {"overall": 0.5}, **labels}

    monkeypatch.setattr(C, "load_or_evaluate", spy)
    doc = C.evaluate_refinement(spec, "drip_il", 0, 2, 0.4, progress=False)
    path = C.refinement_path(spec, "drip_il", 0, 2, 0.4)
    run = {"tag": spec.tag, "method": "drip_il", "seed": 0, "step": 2}
    options = {"k_ratio": 0.4, "start_from_prior": True}
    assert calls == [(path, spec.checkpoint_path("drip_il", 0, 2), 10, 0, {"refine": run}, options)]
    assert doc["refine"] == run
    assert path.parent.name == "refine" and path.parent.parent == spec.results_dir  # not a sweep row
    assert [r["step"] for r in C.sweep_rows(spec)] == [1, 2, 4, 8]
    with pytest.raises(FileNotFoundError, match="run the sweep"):
        C.evaluate_refinement(spec, "drip_il", 0, 16, 0.4)
    with pytest.raises(ValueError, match="fraction"):
        C.evaluate_refinement(spec, "drip_il", 0, 2, 0.0)


def test_a_critic_method_sweeps_with_the_authors_recipe_and_its_snapshots_carry_it(sweep_world):
    from dataclasses import replace

    spec, evaluated = sweep_world
    spec = replace(spec, methods=("dql",), recipe="dql_authors", steps=(1, 2))
    rows = C.run_sweep(spec, progress=False, log=lambda _: None)
    assert [(r["method"], r["recipe"], r["step"]) for r in rows] == [
        ("dql", "dql_authors", 1),
        ("dql", "dql_authors", 2),
    ]
    cfg = load_checkpoint(spec.checkpoint_path("dql", 0, 2))["config"]
    assert (cfg["ema_td_target"], cfg["max_grad_norm"], cfg["n_candidates"]) == (True, 1.0, 50)


def test_the_width_studys_k_star_for_a_snapshot_is_the_one_it_was_trained_with_at_tau_one(sweep_world):
    from dataclasses import replace

    spec, _ = sweep_world
    C.run_sweep(replace(spec, steps=(1,)), progress=False, log=lambda _: None)
    ck = spec.checkpoint_path("drip_il", 0, 1)
    trained = load_checkpoint(ck)["info"]["k_star"]
    assert C.width_k_star(spec, 1.0, ck) == trained
    assert C.width_k_star(spec, 3.0, ck) >= C.width_k_star(spec, 1.5, ck) >= trained
    doc = load_checkpoint(ck)
    doc["info"]["k_star"] = trained + 4  # a head trained at another k*/K: not Eq. (17)'s, refused
    save_checkpoint(ck, doc["kind"], {k: v for k, v in doc.items() if k != "kind"})
    with pytest.raises(ValueError, match="Eq. \\(17\\)"):
        C.width_k_star(spec, 2.0, ck)


def test_the_width_studys_k_star_is_eq_17_for_tau_sigma_and_the_trained_k_star_at_tau_one(tmp_path):
    from drip_lite.diffusion.training import resolve_k_star

    sigma = np.full((50, 2), 0.154)  # the shipped rollouts' mean sigma_RL
    (tmp_path / "data").mkdir()
    np.savez(tmp_path / "data" / "r.npz", sigma_rl=sigma)
    spec = C.SweepSpec(tag="t", data="data/r.npz", root=tmp_path)
    cfg = D.diffusion_config("full")
    abar = D.alpha_bars_of(cfg.schedule)
    assert C.width_k_star(spec, 1.0) == resolve_k_star(cfg, sigma, abar) == 8
    grid = [k for k in range(4, 100, 4)]  # the 25-step DDIM grid's steps below K
    for tau in (1.5, 2.0, 3.0):
        best = min(grid, key=lambda k: abs(tau * 0.154 - np.sqrt(1 - abar[k])))
        assert C.width_k_star(spec, tau) == best
    assert C.width_k_star(spec, 3.0) > C.width_k_star(spec, 1.5) > 8  # wider prior, more of the chain
    with pytest.raises(ValueError, match="demonstrations"):
        C.width_k_star(C.SweepSpec(tag="t", demos="d.json", root=tmp_path), 1.0)


def test_a_snapshot_and_the_prior_are_evaluated_widened_with_the_k_star_for_tau(sweep_world, monkeypatch):
    spec, _ = sweep_world
    C.run_sweep(spec, progress=False, log=lambda _: None)
    monkeypatch.setattr(C, "width_k_star", lambda spec, tau, checkpoint=None: {1.0: 8, 2.0: 20}[tau])
    monkeypatch.setattr(C, "_trained_width_k_star", lambda ck, tau, where: {1.0: 8, 2.0: 20}[tau])
    calls = []

    def spy(json_path, policy, scenes_file, trials, seed, progress=True, labels=None, **kwargs):
        calls.append((Path(json_path), Path(policy), labels, kwargs))
        return {"success_rate": {"overall": 0.5}, **labels}

    monkeypatch.setattr(C, "load_or_evaluate", spy)
    doc = C.evaluate_width(spec, "drip_il", 0, 2, 2.0, progress=False)
    assert doc["width"] == {"tag": "t", "method": "drip_il", "seed": 0, "step": 2, "tau": 2.0, "k_star": 20}
    path, policy, _, options = calls[-1]
    assert path == C.width_path(spec, "drip_il", 0, 2, 2.0) and policy == spec.checkpoint_path(
        "drip_il", 0, 2
    )
    assert options == {"k_ratio": 0.2, "start_from_prior": True, "sigma_scale": 2.0}
    C.evaluate_width(spec, None, 0, 0, 2.0, progress=False)
    path, policy, labels, options = calls[-1]
    assert path.name == "prior_tau2.json" and policy == spec.root / spec.sac
    assert (
        options == {"mode": "prior", "sigma_scale": 2.0} and labels["width"]["method"] == "sac_prior_gaussian"
    )
    with pytest.raises(FileNotFoundError, match="run the sweep"):
        C.evaluate_width(spec, "drip_il", 0, 16, 2.0)
    with pytest.raises(ValueError, match="positive"):
        C.evaluate_width(spec, "drip_il", 0, 2, 0.0)
