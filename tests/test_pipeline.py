"""Tests of the reproduction pipeline (drip_lite/pipeline.py): the plan, currency by content, sharding, the
paper profile, and one end-to-end run of the ci profile into a temporary folder."""

from __future__ import annotations

import json

import pytest

from drip_lite import diffusion as D
from drip_lite import pipeline as P
from drip_lite.sac import sac_config


def test_full_plan_has_three_seeds_of_every_method_and_unique_result_names():
    plan = P.experiment_plan("full")
    names = [ev.name for ev in plan]
    assert len(names) == len(set(names))
    head = [ev for ev in plan if ev.group == "headline"]
    assert sorted({ev.train.method for ev in head}) == sorted(D.METHOD_NAMES)
    assert all(sum(ev.train.method == m for ev in head) == 3 for m in D.METHOD_NAMES)
    assert {ev.split for ev in plan if ev.group == "budget"} == {"val"}, "the budget sweep never reads test"
    assert {ev.split for ev in plan if ev.group != "budget"} == {"test"}


def test_run_names_and_configs_carry_what_the_run_changes():
    assert P.TrainRun("drip_il").name == "drip_il"
    assert P.TrainRun("drip_il", 2, k_ratio=0.4).name == "drip_il_k0.4_s2"
    assert P.TrainRun("dp", 1, max_steps=300).name == "dp_steps300_s1"
    cfg = P.TrainRun("dp", max_steps=300).config("full")
    assert cfg.max_steps == 300 and D.n_train_steps(cfg, 36_157) == 300
    assert P.TrainRun("dp", encoder_lr=1e-4).config("full").encoder_lr == 1e-4
    assert P.TrainRun("drip_rl", k_ratio=0.1).config("full").k_ratio == 0.1
    assert P.TrainRun("dp").config("full") == D.diffusion_config("full")
    # the headline names are diffusion.checkpoint_name's
    assert P.TrainRun("drip_rl", 1, k_ratio=0.2).name + ".pt" == D.checkpoint_name("drip_rl", 0.2, 1)


def test_shards_split_the_plan_into_whole_training_runs():
    plan = P.experiment_plan("full")
    shards = [P.shard_plan(plan, "full", (i, 2)) for i in range(2)]
    assert sorted(ev.name for s in shards for ev in s) == sorted(ev.name for ev in plan)
    runs = [{ev.train for ev in s} for s in shards]
    assert not runs[0] & runs[1], "a training run belongs to one worker only"
    costs = [sum(P._run_cost(r, "full") for r in rs) for rs in runs]
    assert max(costs) < 1.3 * min(costs)
    with pytest.raises(ValueError, match="expected"):
        P.shard_plan(plan, "full", (2, 2))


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


def test_queue_workers_take_every_run_no_other_process_holds_most_expensive_first(tmp_path, monkeypatch):
    import threading
    import time

    paths = P.Paths(tmp_path)
    monkeypatch.setattr(P, "stage_scenes", lambda profile, paths: {"train": None})
    monkeypatch.setattr(P, "stage_sac", lambda *a: None)
    monkeypatch.setattr(P, "stage_collect", lambda *a: None)
    monkeypatch.setattr(P, "rollout_dataset", lambda *a: None)
    monkeypatch.setattr(P, "data_fingerprint", lambda paths: {})
    done = []
    monkeypatch.setattr(P, "stage_evaluate", lambda ev, *a: done.append(ev) or {})
    plan = P.experiment_plan("full")
    order = P.queue_order(plan, "full")
    busy = order[0]  # another worker is training the most expensive run
    others = [ev for ev in plan if ev.train not in (None, busy)]
    worker = threading.Thread(
        target=P.run_pipeline,
        kwargs=dict(profile="full", progress=False, paths=paths, worker=True),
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


def test_paper_profile_holds_table_one_budgets():
    b = P.BUDGETS["paper"]
    assert b.scene_counts == (7_000, 700, 700)
    assert P.TrainRun("drip_rl").config("paper").epochs == 60.0
    assert sac_config("paper").total_env_steps == 100_000 * 30  # 100,000 episodes of up to 30 steps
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


def test_ci_pipeline_runs_every_stage_and_a_second_run_reuses_everything(tmp_path):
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
