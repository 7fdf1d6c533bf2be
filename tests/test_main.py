"""The command line: a bad flag or an output that cannot be written is refused with a message before the
work starts (issue 26), not with a traceback after it."""

import errno
import tempfile

import pytest
import torch

from drip_lite.__main__ import main
from drip_lite.scenes import generate_scenes, save_scenes


def _must_not_train(*args, **kwargs):
    raise AssertionError("the work started")


@pytest.fixture
def no_training(monkeypatch):
    import drip_lite.ppo
    import drip_lite.sac

    monkeypatch.setattr(drip_lite.sac, "train", _must_not_train)
    monkeypatch.setattr(drip_lite.ppo, "train", _must_not_train)


def _refused_by_argparse(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


def test_a_json_output_that_is_a_directory_or_under_a_file_is_refused_before_evaluating(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    base = ["evaluate", "--policy", "random", "--trials", "1", "--json"]
    assert "is a directory" in _refused_by_argparse([*base, str(tmp_path)], capsys)
    assert "is a file, not a directory" in _refused_by_argparse(
        [*base, str(tmp_path / "file" / "r.json")], capsys
    )


def test_an_output_in_a_folder_that_takes_no_file_is_refused_before_training(
    tmp_path, monkeypatch, capsys, no_training
):
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "TemporaryFile", read_only)  # root may write anywhere: fake a ro mount
    err = _refused_by_argparse(["train-sac", "--profile", "ci", "--out", str(tmp_path / "sac.pt")], capsys)
    assert "no file can be written in" in err and "Read-only file system" in err


def test_a_full_disk_at_the_json_write_is_a_message_and_keeps_the_old_file(tmp_path, monkeypatch, capsys):
    import drip_lite.results

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(drip_lite.results, "write_json", full)
    save_scenes(generate_scenes(1, seed=3, split="test"), tmp_path / "s.json")
    (tmp_path / "r.json").write_text("old")
    argv = ["evaluate", "--policy", "random", "--scenes", str(tmp_path / "s.json"), "--trials", "1"]
    assert main([*argv, "--json", str(tmp_path / "r.json")]) == 1
    assert "could not write --json" in capsys.readouterr().err
    assert (tmp_path / "r.json").read_text() == "old"


@pytest.mark.parametrize("shard", ["3/2", "0/0", "-1/2", "2/2"])
def test_a_shard_outside_zero_to_n_is_refused(shard, capsys):
    assert main(["pipeline-worker", "--profile", "ci", f"--shard={shard}"]) == 2
    assert "expected i/n with n >= 1 shards and 0 <= i < n" in capsys.readouterr().err


def test_an_unknown_device_is_refused_by_name(capsys, no_training):
    err = _refused_by_argparse(["train-sac", "--profile", "ci", "--device", "bogus"], capsys)
    assert "'bogus' is not a torch device" in err


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_on_a_machine_without_a_gpu_is_refused(capsys, no_training):
    for command in ("train-sac", "train-ppo", "train"):
        argv = [command, "--device", "cuda"] + (
            ["--method", "dp", "--out", "x.pt"] if command == "train" else []
        )
        assert "0 CUDA device(s); use --device cpu" in _refused_by_argparse(argv, capsys)


def test_grid_together_with_scenes_is_refused_instead_of_ignoring_scenes(tmp_path, capsys):
    from drip_lite.files import REPO_ROOT

    save_scenes(generate_scenes(1, seed=3, split="test"), tmp_path / "s.json")
    grid = REPO_ROOT / "data/grids/garage_bay.json"
    argv = ["evaluate", "--policy", "random", "--grid", str(grid), "--scenes", str(tmp_path / "s.json")]
    assert main([*argv, "--trials", "1"]) == 2
    assert "--grid and --scenes given" in capsys.readouterr().err


@pytest.mark.parametrize(("command", "module"), [("train-sac", "sac"), ("train-ppo", "ppo")])
def test_a_full_disk_at_the_end_of_training_is_a_message(command, module, tmp_path, monkeypatch, capsys):
    import importlib

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(importlib.import_module(f"drip_lite.{module}"), "train", full)
    assert main([command, "--profile", "ci", "--out", str(tmp_path / "x.pt")]) == 1
    err = capsys.readouterr().err
    assert "could not write --out" in err and "No space left on device" in err


def test_train_sac_takes_other_scene_and_demonstration_files(tmp_path, monkeypatch):
    """The wide prior of issue 23 is the shipped configuration on other files: the flags replace exactly the
    three file fields of the profile's config and nothing else."""
    import drip_lite.sac as sac_module

    seen = {}

    def fake_train(cfg, out, **kwargs):
        seen["cfg"] = cfg
        raise OSError(errno.ENOSPC, "No space left on device")  # stop before any work

    monkeypatch.setattr(sac_module, "train", fake_train)
    files = ["data/scenes/wide/train.json", "data/scenes/wide/val.json", "data/scenes/test_hope_style.json"]
    argv = ["train-sac", "--profile", "ci", "--out", str(tmp_path / "x.pt")]
    assert main([*argv, "--train-scenes", files[0], "--val-scenes", files[1], "--demo-file", files[2]]) == 1
    cfg = seen["cfg"]
    assert (cfg.train_scenes, cfg.val_scenes, cfg.demo_file) == tuple(files)
    from dataclasses import replace

    assert cfg == replace(
        sac_module.sac_config("ci"), train_scenes=files[0], val_scenes=files[1], demo_file=files[2]
    )


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--tag", "a/b"], "plain folder name"),
        (["--tag", "t", "--methods", "dp,nope"], "not trainable"),
        (["--tag", "t", "--steps", "200", "100"], "increasing"),
        (["--tag", "t", "--demos-only"], "give demos"),
        (["--tag", "t", "--refine-k", "0.2"], "needs --refine-step"),
        (["--tag", "t", "--methods", "dp", "--refine-k", "0.2", "--refine-step", "7"], "run the sweep"),
    ],
)
def test_a_sweep_it_cannot_run_is_a_message_before_any_work(flags, message, monkeypatch, capsys):
    import drip_lite.convergence

    monkeypatch.setattr(drip_lite.convergence, "run_sweep", _must_not_train)
    assert main(["sweep", *flags]) == 2
    assert message in capsys.readouterr().err


def test_reproduce_with_zero_notebook_jobs_is_refused(capsys):
    assert "below 1" in _refused_by_argparse(["reproduce", "--profile", "ci", "--jobs", "0"], capsys)


def test_pipeline_worker_groups_reach_the_pipeline_and_an_unknown_group_is_refused(monkeypatch, capsys):
    import drip_lite.pipeline

    seen = []
    monkeypatch.setattr(drip_lite.pipeline, "run_pipeline", lambda *a, **kw: seen.append(kw))
    assert main(["pipeline-worker", "--profile", "classic", "--groups", "frozen", "k_sweep"]) == 0
    assert seen[-1]["groups"] == ["frozen", "k_sweep"] and seen[-1]["worker"] is True
    assert main(["pipeline-worker", "--profile", "ci", "--shard", "1/2", "--groups", "budget"]) == 0
    assert seen[-1]["groups"] == ["budget"] and seen[-1]["shard"] == (1, 2)
    assert main(["pipeline-worker", "--profile", "ci"]) == 0
    assert seen[-1]["groups"] is None, "no --groups: the whole plan"
    err = _refused_by_argparse(["pipeline-worker", "--groups", "headlines"], capsys)
    assert "invalid choice: 'headlines'" in err
