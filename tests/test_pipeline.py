"""Tests of the reproduction pipeline (drip_lite/pipeline.py): the plan, currency by content, sharding, the
paper profile, and one end-to-end run of the ci profile into a temporary folder."""

from __future__ import annotations

import json

import pytest

from drip_lite import diffusion as D
from drip_lite import pipeline as P


@pytest.mark.parametrize("profile", ["full", "classic"])
def test_the_shipped_plans_have_three_seeds_of_every_method_and_unique_result_names(profile):
    plan = P.experiment_plan(profile)
    names = [ev.name for ev in plan]
    assert len(names) == len(set(names))
    head = [ev for ev in plan if ev.group == "headline"]
    assert sorted({ev.train.method for ev in head}) == sorted(D.METHOD_NAMES)
    assert all(sum(ev.train.method == m for ev in head) == 3 for m in D.METHOD_NAMES)
    assert {ev.split for ev in plan if ev.group == "budget"} == {"val"}, "the budget sweep never reads test"
    assert {ev.split for ev in plan if ev.group not in ("budget", "hope")} == {"test"}


def test_the_hope_style_test_evaluates_the_headline_drip_checkpoints_and_trains_nothing_new():
    plan = P.experiment_plan("classic")
    hope = [ev for ev in plan if ev.group == "hope"]
    head = {ev.train for ev in plan if ev.group == "headline"}
    assert sorted(ev.name for ev in hope) == sorted(
        f"{m}{'' if s == 0 else f'_s{s}'}_hope" for m in ("drip_il", "drip_rl") for s in (0, 1, 2)
    )
    assert all(ev.split == "test_hope" and ev.train in head and not ev.options for ev in hope)
    files = P.scene_paths("classic")
    assert files["test_hope"] == P.SCENES_DIR / "test_hope_style.json" and files["test_hope"].exists()
    spec = P.current_spec(hope[0], "classic", {"rollouts_sha256": "r", "sac_sha256": "s"}, files)
    assert (
        spec["trials"] == P.BUDGETS["classic"].test_trials
        and spec["scenes_file"] == "data/scenes/test_hope_style.json"
    )
    assert not [ev for ev in P.experiment_plan("ci") if ev.group == "hope"]  # full only: 200 scenes x 10


def test_run_names_and_configs_carry_what_the_run_changes():
    assert P.TrainRun("drip_il").name == "drip_il"
    assert P.TrainRun("drip_il", 2, k_ratio=0.4).name == "drip_il_k0.4_s2"
    assert P.TrainRun("dp", 1, max_steps=300).name == "dp_steps300_s1"
    cfg = P.TrainRun("dp", max_steps=300).config("classic")
    assert cfg.max_steps == 300 and D.n_train_steps(cfg, 36_157) == 300
    assert P.TrainRun("dp", encoder_lr=1e-4).config("classic").encoder_lr == 1e-4
    assert P.TrainRun("drip_rl", k_ratio=0.1).config("classic").k_ratio == 0.1
    assert P.TrainRun("dp").config("classic") == D.diffusion_config("classic")
    # the headline names are diffusion.checkpoint_name's
    assert P.TrainRun("drip_rl", 1, k_ratio=0.2).name + ".pt" == D.checkpoint_name("drip_rl", 0.2, 1)


def test_shards_split_the_plan_into_whole_training_runs():
    plan = P.experiment_plan("classic")
    shards = [P.shard_plan(plan, "classic", (i, 2)) for i in range(2)]
    assert sorted(ev.name for s in shards for ev in s) == sorted(ev.name for ev in plan)
    runs = [{ev.train for ev in s} for s in shards]
    assert not runs[0] & runs[1], "a training run belongs to one worker only"
    costs = [sum(P._run_cost(r, "classic") for r in rs) for rs in runs]
    assert max(costs) < 1.3 * min(costs)
    with pytest.raises(ValueError, match="expected"):
        P.shard_plan(plan, "classic", (2, 2))


def test_a_claim_is_exclusive_and_a_killed_holder_leaves_none(tmp_path):
    import subprocess
    import sys
    import time

    paths = P.Paths(tmp_path)
    with P.claimed(paths, "run_a") as first:
        with P.claimed(paths, "run_a", wait=False) as second, P.claimed(paths, "run_b", wait=False) as other:
            assert (first, second, other) == (True, False, True)
    with P.claimed(paths, "run_a", wait=False) as again:
        assert again, "released when its holder is done"
    # a process that dies holding a claim: the OS drops the lock with it
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; from drip_lite import pipeline as P\n"
            "with P.claimed(P.Paths(Path(sys.argv[1])), 'run_a'):\n"
            "    print('held', flush=True); time.sleep(60)",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with P.claimed(paths, "run_a", wait=False) as while_alive:
            assert not while_alive
    finally:
        holder.kill()
        holder.wait()
    time.sleep(0.1)
    with P.claimed(paths, "run_a", wait=False) as after_kill:
        assert after_kill


def test_without_file_locks_a_claim_warns_and_a_queue_worker_refuses(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "fcntl", None)  # as on a system without fcntl: importing it fails
    paths = P.Paths(tmp_path)
    with pytest.warns(UserWarning, match="going on unclaimed"), P.claimed(paths, "run_a") as held:
        assert held
    with pytest.raises(P.ClaimsUnavailable, match="--shard"), P.claimed(paths, "prior", required=True):
        pass


def test_queue_workers_take_every_run_no_other_process_holds_in_queue_order(tmp_path, monkeypatch):
    import threading
    import time

    paths = P.Paths(tmp_path)
    monkeypatch.setattr(P, "stage_scenes", lambda profile, paths: {"train": None})
    monkeypatch.setattr(P, "stage_sac", lambda *a: None)
    monkeypatch.setattr(P, "stage_collect", lambda *a: None)
    monkeypatch.setattr(P, "stage_prior_rows", lambda *a: None)
    monkeypatch.setattr(P, "rollout_dataset", lambda *a: None)
    monkeypatch.setattr(P, "data_fingerprint", lambda paths: {})
    done = []
    monkeypatch.setattr(P, "stage_evaluate", lambda ev, *a: done.append(ev) or {})
    plan = P.experiment_plan("classic")
    order = P.queue_order(plan, "classic")
    busy = order[0]  # another worker is training the first run of the queue
    others = [ev for ev in plan if ev.train not in (None, busy)]
    worker = threading.Thread(
        target=P.run_pipeline,
        kwargs=dict(profile="classic", progress=False, paths=paths, worker=True),
        daemon=True,
    )
    with P.claimed(paths, busy.name):
        worker.start()
        deadline = time.time() + 30
        while len(done) < len(others) and time.time() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)  # the worker now waits for the busy run
        first_pass = list(done)
    worker.join(timeout=30)
    assert not worker.is_alive(), "the worker did not finish after the claim was released"
    assert sorted(ev.name for ev in first_pass) == sorted(ev.name for ev in others)
    # whole runs, in the queue's order: every evaluation of a checkpoint right after one another
    runs_in_order = list(dict.fromkeys(ev.train for ev in first_pass))
    assert runs_in_order == order[1:]
    # then the run another process held: waited for, and taken once released (reused, had it finished it)
    assert [ev.train for ev in done[len(first_pass) :]] == [busy] * sum(ev.train == busy for ev in plan)


def test_paper_profile_holds_table_one_budgets(tmp_path, monkeypatch):
    """The paper profile's scene stage generates 7,000 / 700 / 700 scenes with the shipped sets' seeds into
    its own folder (never the shipped one), and its runs train Table I's 60 epochs (2,480 steps each of
    the paper's 158,706 pairs at batch 64)."""
    made = []  # the names the pipeline module calls (it imports them from drip_lite.scenes at load time)
    monkeypatch.setattr(P, "generate_scenes", lambda n, seed, split, progress: [(n, seed, split)])
    monkeypatch.setattr(P, "save_scenes", lambda scenes, path, meta: made.append((*scenes[0], path)))
    files = P.stage_scenes("paper", P.Paths(tmp_path))
    folder = tmp_path / "scenes"
    assert made == [
        (7_000, 1, "train", folder / "train.json"),
        (700, 2, "val", folder / "val.json"),
        (700, 3, "test", folder / "test.json"),
    ]
    assert files == {
        **{split: folder / f"{split}.json" for split in ("train", "val", "test")},
        "test_hope": P.SCENES_DIR / "test_hope_style.json",  # the shipped held-out set, never generated
    }
    assert P.scene_paths("classic")["train"].parent == P.SCENES_DIR
    assert D.n_train_steps(P.TrainRun("drip_rl").config("paper"), 158_706) == 60 * 2480
    plan = P.experiment_plan("paper")
    assert {ev.train.method for ev in plan if ev.group == "headline"} == set(D.METHOD_NAMES)
    with pytest.raises(ValueError, match="expected one of"):
        P.experiment_plan("huge")


def test_an_evaluation_with_its_spec_on_disk_is_reused_without_training(tmp_path, monkeypatch):
    paths = P.Paths(tmp_path)
    ev = P.experiment_plan("ci")[0]
    fp = {"rollouts_sha256": "a", "sac_sha256": "b"}
    scene_files = {"test": P.SCENES_DIR / "test.json", "val": P.SCENES_DIR / "val.json"}
    spec = P.eval_spec(ev, "ci", fp, P.BUDGETS["ci"].test_trials, "data/scenes/test.json")
    spec["test_scenes"] = P.BUDGETS["ci"].test_scenes
    (paths.results).mkdir(parents=True)
    (paths.results / f"{ev.name}.json").write_text(json.dumps({"spec": spec, "marker": 1}))

    def refuse(*a, **k):
        raise AssertionError("trained although the result is current")

    monkeypatch.setattr(D, "train", refuse)
    doc = P.stage_evaluate(ev, "ci", paths, None, fp, scene_files, "cpu", P.Timer(), progress=False)
    assert doc["marker"] == 1
    # another data fingerprint (a new SAC prior, new rollouts) makes it stale
    with pytest.raises(RuntimeError, match="needs the dataset"):
        P.stage_evaluate(
            ev, "ci", paths, None, {**fp, "sac_sha256": "c"}, scene_files, "cpu", P.Timer(), False
        )


def test_ci_pipeline_runs_every_stage_and_a_second_run_reuses_everything(tmp_path, monkeypatch):
    """The ci profile made smaller still, so that the two runs take a third of the time: 4 test scenes and 8
    collection scenes; a SAC prior of 640 env steps on 8 envs that replays 12 of the shipped demonstrations
    (the prior was half of the first run); the tables' bootstraps at 200 draws (their statistics are
    tests/test_report.py's). Every stage still runs, and the second run reuses them."""
    import dataclasses
    import functools

    from drip_lite import report, sac

    monkeypatch.setitem(
        P.BUDGETS, "ci", dataclasses.replace(P.BUDGETS["ci"], test_scenes=4, collect_scenes=8)
    )
    shipped = json.loads((P.ROOT / "data" / "demos" / "search_train.json").read_text())
    few = dict(shipped, plans=dict(list(shipped["plans"].items())[:12]))
    (tmp_path / "demos.json").write_text(json.dumps(few))
    real_config = sac.sac_config
    small = dict(
        demo_file=str(tmp_path / "demos.json"),
        total_env_steps=640,
        num_envs=8,
        learning_starts=64,
        batch_size=64,
        bc_pretrain_steps=5,
        eval_scenes=4,
    )

    def small_prior(profile, **overrides):
        return real_config(profile, **{**small, **overrides})

    monkeypatch.setattr(sac, "sac_config", small_prior)
    monkeypatch.setattr(P, "sac_config", small_prior)  # the name stage_sac calls (imported at load time)
    for name in ("pooled_success", "paired_difference"):
        monkeypatch.setattr(report, name, functools.partial(getattr(report, name), n_boot=200))
    paths = P.Paths(tmp_path)
    first = P.run_pipeline("ci", progress=False, paths=paths)
    assert (paths.results / "tables.md").exists() and (paths.results / "timings.json").exists()
    assert paths.sac.exists() and paths.rollouts.exists()
    n_ck = len(list(paths.checkpoints.glob("*.pt")))
    assert n_ck >= 1 + len(D.METHOD_NAMES)
    stamps = {f: f.stat().st_mtime_ns for f in paths.checkpoints.glob("*.pt")}
    second = P.run_pipeline("ci", progress=False, paths=paths)
    assert {f: f.stat().st_mtime_ns for f in paths.checkpoints.glob("*.pt")} == stamps, "nothing retrained"
    assert sum(second.values()) < sum(first.values())
    doc = json.loads((paths.results / "drip_il.json").read_text())
    assert (
        doc["spec"]["train"]["method"] == "drip_il" and len(doc["per_scene"]) == P.BUDGETS["ci"].test_scenes
    )


# ---------------------------------------------------------------- reuse by content hash
def _flip_a_byte(path, at=-1):
    b = bytearray(path.read_bytes())
    b[at] ^= 0x01
    path.write_bytes(bytes(b))


def _current_results_folder(tmp_path):
    """A ci results folder in tmp_path whose every document carries the spec the code would write now,
    with stand-in prior and rollout files (only their bytes matter to the fingerprint)."""
    paths = P.Paths(tmp_path)
    paths.sac.parent.mkdir(parents=True)
    paths.sac.write_bytes(b"prior weights " * 50)
    paths.rollouts.parent.mkdir(parents=True)
    paths.rollouts.write_bytes(b"rollouts " * 50)
    paths.results.mkdir(parents=True)
    fp = P.data_fingerprint(paths)
    scene_files = P.scene_paths("ci", paths)
    for ev in P.experiment_plan("ci"):
        spec = P.current_spec(ev, "ci", fp, scene_files)
        (paths.results / f"{ev.name}.json").write_text(json.dumps({"spec": spec}))
    return paths


def test_a_changed_byte_of_the_prior_or_the_rollouts_makes_every_dependant_stale_and_only_then(tmp_path):
    paths = _current_results_folder(tmp_path)
    plan = [ev.name for ev in P.experiment_plan("ci")]
    assert P.stale_results("ci", paths) == []
    for f in (paths.sac, paths.rollouts):
        original = f.read_bytes()
        _flip_a_byte(f, at=len(original) // 2)
        assert P.stale_results("ci", paths) == plan, f.name  # every run trains on both
        f.write_bytes(original)
        assert P.stale_results("ci", paths) == [], "restoring the bytes restores the currency"
    # a result file that is missing, or was written with another trial count, is stale by itself
    (paths.results / "dql.json").unlink()
    doc = json.loads((paths.results / "dp.json").read_text())
    doc["spec"]["trials"] += 1
    (paths.results / "dp.json").write_text(json.dumps(doc))
    assert P.stale_results("ci", paths) == ["dp", "dql"]


def test_a_changed_config_makes_only_the_runs_of_that_config_stale(tmp_path, monkeypatch):
    import dataclasses

    paths = _current_results_folder(tmp_path)
    real = P.TrainRun.config

    def config(self, profile):
        cfg = real(self, profile)
        return dataclasses.replace(cfg, head_lr=cfg.head_lr * 2) if self.method == "drip_il" else cfg

    monkeypatch.setattr(P.TrainRun, "config", config)
    expect = [ev.name for ev in P.experiment_plan("ci") if ev.train.method == "drip_il"]
    assert expect and P.stale_results("ci", paths) == expect


def test_checkpoint_current_needs_the_same_method_config_seed_pairs_and_data_bytes(tmp_path):
    import dataclasses

    from drip_lite.nets import EncoderConfig

    paths = _current_results_folder(tmp_path)
    run = P.TrainRun("dp", seed=1)
    cfg = dataclasses.replace(run.config("ci"), encoder=EncoderConfig(use_bev=False, latent_dim=8), hidden=8)
    model, _ = D.untrained("dp", None, cfg, k_star=20)
    fp = P.data_fingerprint(paths)
    ck = paths.checkpoints / "dp_s1.pt"
    D.save_diffusion_checkpoint(ck, model, info={"seed": 1, "n_pairs": 40, "data": fp})

    class Run:  # the run as the pipeline sees it, with the config the checkpoint was written with
        method, seed = "dp", 1

        @staticmethod
        def config(profile):
            return cfg

    assert P.checkpoint_current(ck, Run, "ci", fp, 40)
    assert not P.checkpoint_current(ck, Run, "ci", fp, 41), "another dataset size"
    _flip_a_byte(paths.sac)
    assert not P.checkpoint_current(ck, Run, "ci", P.data_fingerprint(paths), 40), "another prior"
    _flip_a_byte(paths.sac)
    _flip_a_byte(paths.rollouts, at=0)
    assert not P.checkpoint_current(ck, Run, "ci", P.data_fingerprint(paths), 40), "other rollouts"
    _flip_a_byte(paths.rollouts, at=0)
    assert P.checkpoint_current(ck, Run, "ci", P.data_fingerprint(paths), 40)
    Run.seed = 2
    assert not P.checkpoint_current(ck, Run, "ci", fp, 40), "another seed"
    Run.seed, Run.method = 1, "dp_rlinit"
    assert not P.checkpoint_current(ck, Run, "ci", fp, 40), "another method"
    Run.method = "dp"
    Run.config = staticmethod(lambda profile: dataclasses.replace(cfg, epochs=2.0))
    assert not P.checkpoint_current(ck, Run, "ci", fp, 40), "another config"
    assert not P.checkpoint_current(paths.checkpoints / "missing.pt", Run, "ci", fp, 40)


def test_load_or_collect_reuses_the_rollouts_until_the_priors_bytes_or_the_scenes_change(
    tmp_path, monkeypatch
):
    import torch

    from drip_lite import rollouts
    from drip_lite.checkpoints import save_checkpoint
    from drip_lite.nets import EncoderConfig, GaussianActorHead, ObservationEncoder, encoder_config_dict
    from drip_lite.scenes import generate_scenes, save_scenes

    def write_prior(seed):
        torch.manual_seed(seed)
        enc_cfg = EncoderConfig(use_bev=False, latent_dim=8)
        entries = {
            "config": {},
            "encoder_config": encoder_config_dict(enc_cfg),
            "encoder": ObservationEncoder(enc_cfg).state_dict(),
            "actor": GaussianActorHead(8).state_dict(),
        }
        save_checkpoint(tmp_path / "sac.pt", "sac", entries)

    write_prior(0)
    scenes_file = tmp_path / "train.json"
    save_scenes(generate_scenes(3, seed=8, split="test"), scenes_file)
    out = tmp_path / "rollouts.npz"
    calls = []
    real = rollouts.collect_rollouts

    def spy(*args, **kwargs):
        calls.append(kwargs["meta"]["policy_sha256"])
        return real(*args, **kwargs)

    monkeypatch.setattr(rollouts, "collect_rollouts", spy)

    def collect(n_scenes=None):
        kw = dict(rollouts_per_scene=1, seed=0, progress=False, n_scenes=n_scenes)
        return rollouts.load_or_collect(out, tmp_path / "sac.pt", scenes_file, **kw)

    first = collect()
    assert len(calls) == 1 and first["policy_sha256"] == calls[0]
    assert collect() == first and len(calls) == 1, "same prior, same scenes: reused"
    (tmp_path / "moved").mkdir()
    (tmp_path / "moved" / "sac.pt").write_bytes((tmp_path / "sac.pt").read_bytes())
    kw = dict(rollouts_per_scene=1, seed=0, progress=False)
    moved = rollouts.load_or_collect(out, tmp_path / "moved" / "sac.pt", scenes_file, **kw)
    assert moved == first and len(calls) == 1, "the same prior's bytes elsewhere: reused"
    write_prior(1)  # another prior: new bytes
    second = collect()
    assert len(calls) == 2 and second["policy_sha256"] != first["policy_sha256"]
    assert collect(n_scenes=2) and len(calls) == 3, "another scene count: collected again"
    assert (
        rollouts.load_or_collect(
            out, tmp_path / "sac.pt", scenes_file, rollouts_per_scene=2, seed=0, progress=False, n_scenes=2
        )
        and len(calls) == 4
    ), "another number of rollouts per scene: collected again"


def test_the_shipped_checkpoints_and_results_keep_the_config_the_pipeline_asks_for_now():
    """Issue 22 added DiffusionConfig options, all off by default; the config the pipeline compares
    (``to_dict``) must still equal what every shipped checkpoint and result document stores, or a fresh
    clone's ``make reproduce`` would retrain everything."""
    from drip_lite.checkpoints import load_checkpoint

    checked = 0
    for ev, profile in [(ev, p) for p in ("full", "classic") for ev in P.experiment_plan(p)]:
        if ev.train is None:
            continue
        paths = P.Paths.of(profile)
        want = P.train_spec(ev.train, profile, {})["config"]
        ck = paths.checkpoints / f"{ev.train.name}.pt"
        doc = paths.results / f"{ev.name}.json"
        if ev.group == "headline" and ck.is_file():
            assert load_checkpoint(ck)["config"] == want, ck.name
            checked += 1
        if doc.is_file():
            assert json.loads(doc.read_text())["spec"]["train"]["config"] == want, doc.name
            checked += 1
    if checked == 0:
        pytest.skip("no shipped checkpoints or results in data/ or data/wide/")


def test_the_frozen_encoder_rows_train_each_rl_init_method_at_encoder_lr_zero_where_the_profile_asks():
    ci = [ev for ev in P.experiment_plan("ci") if ev.group == "frozen"]
    assert [ev.name for ev in ci] == [f"{m}_enclr0" for m in P.FROZEN_METHODS]
    assert all(D.method_spec(ev.train.method).rl_init for ev in ci)
    assert all(ev.train.config("ci").encoder_lr == 0.0 and ev.split == "test" for ev in ci)
    # classic, the record of the first tables, had no frozen rows; full has them (one seed)
    assert not [ev for ev in P.experiment_plan("classic") if ev.group == "frozen"]
    frozen = [ev.name for ev in P.experiment_plan("full") if ev.group == "frozen"]
    assert frozen == [f"{m}_enclr0" for m in P.FROZEN_METHODS]


def test_full_runs_every_group_of_the_plan_and_classic_the_groups_of_the_first_tables():
    groups = {"headline", "ablation", "hope", "budget", "frozen", "recipe", "k_sweep", "dp_best"}
    assert {ev.group for ev in P.experiment_plan("full")} == groups
    assert {ev.group for ev in P.experiment_plan("classic")} == groups - {"frozen", "recipe"}


def test_the_full_profile_trains_each_method_at_its_chosen_budget_on_the_wide_splits():
    """Issue 22 item 6 on issue 23's prior: every run of a method (headline, frozen, k sweep, recipe) at the
    step budget of ``Budget.method_steps``; the step cap decides, never the epochs; the doubling check at
    twice the budget on val; the wide scene files; the recipe rows with Diffusion-QL's recipe (the whole
    plan)."""
    b = P.BUDGETS["full"]
    chosen = dict(b.method_steps)
    assert set(chosen) == set(D.METHOD_NAMES)
    plan = P.experiment_plan("full")
    names = [ev.name for ev in plan]
    assert len(names) == len(set(names))
    for ev in plan:
        run = ev.train
        cfg = run.config("full")
        want = run.max_steps or chosen[run.method]
        assert cfg.max_steps == want and D.n_train_steps(cfg, 47_029) == want, run.name
    doubled = [ev.train for ev in plan if ev.train.max_steps is not None]
    assert doubled == [P.TrainRun("dp_rlinit", 0, max_steps=2 * chosen["dp_rlinit"])]
    assert {ev.split for ev in plan if ev.group == "budget"} == {"val"}
    recipe = [ev.train for ev in plan if ev.group == "recipe"]
    assert {r.method for r in recipe} == {"dql", "drip_rl"} and len(recipe) == 2 * len(b.check_run_seeds)
    checks = [ev.train for ev in plan if ev.group in ("frozen", "recipe")]
    assert {r.seed for r in checks} == set(b.check_run_seeds) == {0}, "the checks run one seed"
    # ... but DP's best shot, on which the claim "DRIP (IL) > DP's best shot" rests, runs three
    assert [ev.train.seed for ev in plan if ev.group == "dp_best"] == list(b.dp_best_run_seeds) == [0, 1, 2]
    assert {ev.train.seed for ev in plan if ev.group in ("headline", "k_sweep")} == {0, 1, 2}
    cfg = recipe[0].config("full")
    assert cfg.ema_td_target and cfg.max_grad_norm == 1.0 and cfg.n_candidates == 50
    assert sorted(r.name for r in recipe) == ["dql_dqlauthors", "drip_rl_dqlauthors"]
    assert {ev.train.encoder_lr for ev in plan if ev.group == "frozen"} == {0.0}
    files = P.scene_paths("full")
    assert {files[s] for s in ("train", "val", "test")} == {
        P.SCENES_DIR / "wide" / f"{s}.json" for s in ("train", "val", "test")
    }
    assert all(files[s].exists() for s in files)
    assert P.Paths.of("full").root == P.ROOT / "data" / "wide"  # tracked: the shipped reproduction
    assert P.Paths.of("classic").root == P.ROOT / "data"  # the classic one, kept beside it
    assert P.Paths.of("full").resume.is_relative_to(P.ROOT / "build")  # resume files are never shipped
    # the shipped prior: issue 23's candidate, since its rerun landed
    assert P.Paths.of("full").sac == P.ROOT / "data/checkpoints/sac_wide_1m_cont500k_cont500k_lr0.pt"
    assert P.Paths.of("classic").sac == P.ROOT / "data/checkpoints/sac.pt"
    with pytest.raises(ValueError, match="recipe"):
        P.TrainRun("dql", recipe="nobody's").config("full")


def test_workers_take_the_tables_rows_first_and_within_a_group_the_cheapest_first():
    plan = P.experiment_plan("full")
    order = P.queue_order(plan, "full")
    first_group = {}
    for ev in plan:
        g = P.GROUP_PRIORITY.index(ev.group)
        first_group[ev.train] = min(first_group.get(ev.train, g), g)
    ranks = [first_group[r] for r in order]
    assert ranks == sorted(ranks), "a later group's run before an earlier group's"
    head = [r for r in order if first_group[r] == 0]
    costs = [P._run_cost(r, "full") for r in head]
    assert costs == sorted(costs) and len(head) == 21
    assert P.BUDGETS["classic"].check_run_seeds == P.BUDGETS["classic"].seeds  # unset: the headline's seeds
    assert set(order) == {ev.train for ev in plan}


def test_stage_train_refuses_a_budget_the_epochs_would_cut_short_and_resumes_under_build(
    tmp_path, monkeypatch
):
    paths = P.Paths(tmp_path / "root")
    seen = {}

    def fake_train(method, data, cfg, **kw):
        seen.update(kw)
        raise RuntimeError("stop here")

    monkeypatch.setattr(D, "train", fake_train)

    class Data:
        def __len__(self):
            return 47_029

    with pytest.raises(RuntimeError, match="stop here"):
        P.stage_train(P.TrainRun("drip_il"), "full", paths, Data(), {}, "cpu")
    resume = seen["resume_file"]
    assert resume.parent == paths.resume == paths.root / "resume", "a profile's folder keeps its own"
    shipped = P.Paths.of("classic").resume
    assert P.ROOT / "build" in shipped.parents and P.ROOT / "data" not in shipped.parents, "never shipped"
    monkeypatch.setattr(P, "STEP_BUDGET_EPOCHS", 2.0)  # 2 epochs of 47,029 pairs: 1,470 steps < 8,840
    with pytest.raises(ValueError, match="budget of 8840 steps"):
        P.stage_train(P.TrainRun("drip_il"), "full", paths, Data(), {}, "cpu")


def test_the_full_profiles_prior_is_the_shipped_candidate_continued_from_the_shipped_wide_run():
    """The pipeline reuses the shipped candidate prior (its stored config is ``sac_config("wide_next")``,
    continued from the shipped wide prior) and, were the chain missing, would train it from its first run:
    the wide prior (``sac_config("wide")``), itself continued from the shipped 1M run."""
    from drip_lite.checkpoints import load_checkpoint
    from drip_lite.files import file_sha256
    from drip_lite.sac import finished_training, sac_config, sac_source_config, same_config

    nxt = load_checkpoint(P.Paths.of("full").sac, kinds=("sac",))
    assert same_config(nxt["config"], sac_config("wide_next"))
    assert finished_training(nxt, sac_config("wide_next"))
    assert nxt["init_from"]["sha256"] == file_sha256(P.ROOT / sac_config("wide_next").init_from)
    assert sac_source_config("wide_next") == sac_config("wide")
    cont = load_checkpoint(P.ROOT / "data/checkpoints/sac_wide_1m_cont500k.pt", kinds=("sac",))
    assert same_config(cont["config"], sac_config("wide")) and finished_training(cont, sac_config("wide"))
    src = load_checkpoint(P.ROOT / sac_config("wide").init_from, kinds=("sac",))
    assert same_config(src["config"], sac_source_config("wide"))
    assert cont["init_from"]["sha256"] == file_sha256(P.ROOT / sac_config("wide").init_from)
    with pytest.raises(ValueError, match="one run"):
        sac_source_config("full")


def test_a_resume_file_of_another_run_is_set_aside_and_the_run_starts_over(tmp_path, monkeypatch):
    paths = P.Paths(tmp_path)
    calls = []

    class Data:
        def __len__(self):
            return 47_029

    class Result:
        info: dict = {}

        def save(self, path):
            path.write_text("checkpoint")

    def fake_train(method, data, cfg, resume_file=None, **kw):
        calls.append(resume_file.exists())
        if resume_file.exists():
            raise D.ResumeOfAnotherRun(f"resume file {str(resume_file)!r} belongs to another run")
        return Result()

    monkeypatch.setattr(D, "train", fake_train)
    stale = paths.resume / "drip_il.resume"
    stale.parent.mkdir(parents=True)
    stale.write_text("an older config's state")
    with pytest.warns(UserWarning, match="set aside as drip_il.unusable, drip_il starts over"):
        out = P.stage_train(P.TrainRun("drip_il"), "full", paths, Data(), {}, "cpu")
    assert calls == [True, False] and out.read_text() == "checkpoint"
    assert (paths.resume / "drip_il.unusable").read_text() == "an older config's state"  # kept, not deleted


def test_a_continued_prior_that_is_current_never_touches_its_source(tmp_path, monkeypatch):
    trained = []
    monkeypatch.setattr(P, "load_or_train", lambda path, cfg: trained.append((path, cfg.init_from)))
    paths = P.Paths(tmp_path, sac_file=tmp_path / "sac.pt")
    monkeypatch.setattr(P, "sac_current", lambda path, cfg: True)
    P.stage_sac("full", paths, {})
    wide = "data/checkpoints/sac_wide_1m_cont500k.pt"
    assert trained == [(tmp_path / "sac.pt", wide)], "the source was loaded"
    trained.clear()
    monkeypatch.setattr(P, "sac_current", lambda path, cfg: False)  # missing or stale: its sources first
    P.stage_sac("full", paths, {})
    assert trained == [
        (P.ROOT / "data/checkpoints/sac_wide_1m.pt", None),
        (P.ROOT / wide, "data/checkpoints/sac_wide_1m.pt"),
        (tmp_path / "sac.pt", wide),
    ]


def test_a_partial_report_tabulates_the_current_results_and_lists_the_missing_and_stale_ones(tmp_path):
    from tests.test_report import _doc

    paths = _current_results_folder(tmp_path)
    plan = [ev.name for ev in P.experiment_plan("ci")]
    for name in plan:
        f = paths.results / f"{name}.json"
        spec = json.loads(f.read_text())["spec"]
        if name == "drip_il":  # current, with episodes: DRIP (IL) parks 2 of its 3 scenes
            f.write_text(json.dumps({**_doc([1, 1, 0]), "spec": spec}))
        elif name == "dp":  # stale (another trial count): no row from it although its file is there
            spec["trials"] += 1
            f.write_text(json.dumps({**_doc([1, 1, 1]), "spec": spec}))
        else:
            f.unlink()
    out, missing = P.write_partial_report("ci", paths)
    assert missing == [n for n in plan if n != "drip_il"]
    table = out.read_text()
    rows = {line.split("|")[1].strip(): line for line in table.splitlines() if line.startswith("| ")}
    assert "66.7" in rows["DRIP (IL)"]
    assert "100.0" not in rows.get("DP", "")  # the stale DP document makes no row


def test_a_partial_report_of_a_folder_without_results_says_what_to_start(tmp_path):
    with pytest.raises(FileNotFoundError, match="pipeline-worker --profile ci"):
        P.write_partial_report("ci", P.Paths(tmp_path))


def test_each_pipeline_profile_trains_its_prior_with_the_sac_profile_it_names_and_finds_its_ppo_there():
    from drip_lite.ppo import ppo_config
    from drip_lite.sac import sac_config

    assert [P.pipeline_profile_of(s) for s in ("wide", "full", "ci", "quick")] == [
        "full",
        "classic",
        "ci",
        "quick",
    ]
    assert P.pipeline_profile_of("nobody's") is None
    for profile, b in P.BUDGETS.items():
        sac_config(b.sac_profile or profile)  # every pipeline profile names a SAC profile that exists
        if b.ppo_profile is not None:
            ppo_config(b.ppo_profile)  # and a PPO profile it names exists
    assert sac_config("wide").train_scenes == "data/scenes/wide/train.json"  # full's prior: the wide split's


def test_plan_results_are_the_plans_documents_in_plan_order_without_runs_outside_it(tmp_path):
    paths = _current_results_folder(tmp_path)
    for ev in P.experiment_plan("ci"):  # pipeline documents carry their group beside the spec
        f = paths.results / f"{ev.name}.json"
        f.write_text(json.dumps({**json.loads(f.read_text()), "group": ev.group}))
    (paths.results / "drip_il_k0.3.json").write_text(
        json.dumps({"spec": {}, "group": "k_sweep"})
    )  # not planned
    (paths.results / "sac.json").write_text(json.dumps({"per_scene": []}))  # a reference document
    docs, refs = P.plan_results("ci", paths)
    assert list(docs) == [ev.name for ev in P.experiment_plan("ci")]
    assert "drip_il_k0.3" not in docs and list(refs) == ["sac"]


def test_dp_best_runs_the_check_seeds_unless_given_its_own():
    from dataclasses import replace

    full = P.BUDGETS["full"]
    assert replace(full, dp_best_seeds=None).dp_best_run_seeds == full.check_run_seeds == (0,)
    assert replace(full, check_seeds=None, dp_best_seeds=None).dp_best_run_seeds == full.seeds


def _staged_profile(monkeypatch, name: str = "next", **changes) -> str:
    """A staged rerun of ``full``'s plan, as the candidate prior's was: a profile of its own whose runs start
    from ``full``'s diffusion profile, in a folder of its own."""
    from dataclasses import replace

    budget = replace(P.BUDGETS["full"], folder=f"build/{name}", diffusion_profile="full", **changes)
    monkeypatch.setitem(P.BUDGETS, name, budget)
    return name


def test_a_staged_profile_on_another_prior_has_fulls_specs_and_trains_no_ppo_row_of_its_own(monkeypatch):
    """A staged rerun differs from ``full`` in its prior and folder alone: every run has the spec it has in
    ``full`` (so its results move over once complete), where ``diffusion_profile`` names ``full``; without it
    the profile's own name is looked up and refused."""
    from dataclasses import replace

    from drip_lite.sac import WIDE_PRIOR

    nxt = _staged_profile(monkeypatch, prior_file=WIDE_PRIOR, sac_profile="wide")
    plan_full, plan_next = P.experiment_plan("full"), P.experiment_plan(nxt)
    assert [(e.name, e.group, e.split) for e in plan_full] == [(e.name, e.group, e.split) for e in plan_next]
    fp, scenes = {"rollouts_sha256": "r", "sac_sha256": "s"}, P.scene_paths("full")
    assert scenes == P.scene_paths(nxt)
    for a, b in zip(plan_full, plan_next, strict=True):
        assert P.current_spec(a, "full", fp, scenes) == P.current_spec(b, nxt, fp, scenes), a.name
    paths = P.Paths.of(nxt)
    assert paths.root == P.ROOT / "build/next" and paths.sac == P.ROOT / WIDE_PRIOR
    # one PPO row: train-ppo --profile wide writes full's, and the staged profile trains none of its own
    assert P.pipeline_profile_of("wide") == "full" and P.pipeline_profile_of("wide_next") is None
    monkeypatch.setitem(P.BUDGETS, nxt, replace(P.BUDGETS[nxt], diffusion_profile=None))
    with pytest.raises(ValueError, match="profile is 'next'"):
        plan_next[0].train.config(nxt)


def test_a_prior_continued_from_a_continued_prior_trains_its_sources_oldest_first(monkeypatch, tmp_path):
    """``wide_next``'s prior, were every file of its chain missing: the 1M-step run, then ``wide``'s prior
    from it, then itself (each reused when current; nothing is trained twice)."""
    from drip_lite.sac import sac_config, sac_source_config

    trained, current = [], set()
    monkeypatch.setattr(P, "sac_current", lambda path, cfg: path in current)

    def fake_train(path, cfg):
        trained.append((path, cfg))
        current.add(path)

    monkeypatch.setattr(P, "load_or_train", fake_train)
    prior = tmp_path / "candidate.pt"
    P.stage_sac("full", P.Paths(tmp_path, prior), P.scene_paths("full"))
    wide = sac_config("wide")
    assert trained == [
        (P.ROOT / wide.init_from, sac_source_config("wide")),
        (P.ROOT / sac_config("wide_next").init_from, wide),
        (prior, sac_config("wide_next")),
    ]
    trained.clear()
    P.stage_sac("full", P.Paths(tmp_path, prior), P.scene_paths("full"))
    assert trained == [(prior, sac_config("wide_next"))], "a current prior: load_or_train reuses it"


def _staged_folder(root, plan_profile: str):
    """A staged folder whose every plan evaluation is current (fake rollouts, prior and networks)."""
    paths = P.Paths(root, root / "prior.pt")
    paths.rollouts.parent.mkdir(parents=True)
    paths.rollouts.write_bytes(b"rollouts")
    paths.sac.write_bytes(b"prior")
    fp, scenes = P.data_fingerprint(paths), P.scene_paths(plan_profile, paths)
    paths.results.mkdir()
    for ev in P.experiment_plan(plan_profile):
        doc = {"spec": P.current_spec(ev, plan_profile, fp, scenes)}
        (paths.results / f"{ev.name}.json").write_text(json.dumps(doc))
    from drip_lite.files import file_sha256, repo_relative
    from drip_lite.results import RESULT_VERSION

    for name, (policy, trials, scenes_file) in P.reference_runs(plan_profile, paths, scenes).items():
        if name in P.PRIOR_REFERENCE_ROWS:  # current for the staged prior (results.result_is_current)
            doc = {"version": RESULT_VERSION, "policy": repo_relative(policy), "trials": trials, "seed": 0}
            doc |= {"scenes_file": repo_relative(scenes_file), "policy_sha256": file_sha256(policy)}
            (paths.results / f"{name}.json").write_text(json.dumps(doc))
    paths.checkpoints.mkdir()
    for ev in P.experiment_plan(plan_profile):
        if ev.group == "headline":
            (paths.checkpoints / f"{ev.train.name}.pt").write_bytes(ev.train.name.encode())
    return paths


def test_a_complete_staged_rerun_is_copied_over_the_shipped_one_and_the_rest_of_its_folder_stays(
    tmp_path, monkeypatch
):
    src = _staged_folder(tmp_path / "next", _staged_profile(monkeypatch))
    dst = P.Paths(tmp_path / "wide", tmp_path / "old_prior.pt")
    (dst.checkpoints).mkdir(parents=True)
    (dst.checkpoints / "ppo.pt").write_bytes(b"ppo")
    (dst.results).mkdir()
    (dst.results / "search.json").write_text("planner row")
    (dst.results / "drip_il.json").write_text("old prior's row")
    doc = json.loads((src.results / "drip_il.json").read_text())
    doc["policy"] = str(src.checkpoints / "drip_il.pt")  # as evaluate_policy names a network outside the repo
    (src.results / "drip_il.json").write_text(json.dumps(doc))
    written = P.promote_staged("next", "full", src, dst)
    plan = P.experiment_plan("next")
    assert len(written) == 1 + len(plan) + 2 + 21, "rollouts, every plan row, the prior's 2 rows, 21 networks"
    assert dst.rollouts.read_bytes() == b"rollouts"
    assert (dst.results / "sac.json").read_text() and (dst.results / "sac_hope.json").read_text()
    moved = json.loads((dst.results / "drip_il.json").read_text())
    assert moved["spec"] == doc["spec"] and moved["policy"] == str(dst.checkpoints / "drip_il.pt")
    assert P.stale_results("full", P.Paths(dst.root, src.sac)) == [], "current once full takes the prior"
    assert (dst.checkpoints / "drip_rl_s2.pt").read_bytes() == b"drip_rl_s2"
    assert (dst.checkpoints / "ppo.pt").read_bytes() == b"ppo" and (dst.results / "search.json").exists()
    assert not list(dst.root.rglob("*.part"))


_INCOMPLETE = {
    "an evaluation missing": (
        lambda p: (p.results / "drip_rl_k0.4_s1.json").unlink(),
        "1 evaluations of 'next' missing or stale: drip_rl_k0.4_s1",
    ),
    "a headline network missing": (
        lambda p: (p.checkpoints / "dql_s1.pt").unlink(),
        "networks missing.*dql_s1",
    ),
    # another prior: the prior's rows, and with them every plan row (its data fingerprint), are not its
    "another prior": (lambda p: p.sac.write_bytes(b"another prior"), "81 evaluations"),
    "a prior's row missing": (lambda p: (p.results / "sac_hope.json").unlink(), "sac_hope.json is missing"),
}


@pytest.mark.parametrize("what", _INCOMPLETE)
def test_an_incomplete_staged_rerun_is_refused_and_nothing_is_copied(tmp_path, monkeypatch, what):
    src, dst = _staged_folder(tmp_path / "next", _staged_profile(monkeypatch)), P.Paths(tmp_path / "wide")
    spoil, message = _INCOMPLETE[what]
    spoil(src)
    with pytest.raises(RuntimeError, match=message):
        P.promote_staged("next", "full", src, dst)
    assert not dst.root.exists()


def test_only_a_rerun_of_the_same_plan_is_promoted(tmp_path, monkeypatch):
    src = _staged_folder(tmp_path / "next", _staged_profile(monkeypatch))
    with pytest.raises(ValueError, match="different plans"):
        P.promote_staged("next", "classic", src, P.Paths(tmp_path / "data"))


def test_the_priors_own_rows_are_made_with_the_prior_so_a_workers_folder_has_them(monkeypatch, tmp_path):
    calls = []
    monkeypatch.setattr(
        P, "load_or_evaluate", lambda path, policy, scenes, **kw: calls.append((path, policy))
    )
    paths = P.Paths(tmp_path, tmp_path / "prior.pt")
    P.stage_prior_rows("full", paths, P.scene_paths("full", paths))
    assert calls == [(paths.results / f"{n}.json", str(paths.sac)) for n in ("sac", "sac_hope")]
    calls.clear()
    P.stage_prior_rows("ci", paths, P.scene_paths("ci", paths))
    assert calls == [(paths.results / "sac.json", str(paths.sac))], "no hope-style test in ci"
