"""Files: an output aimed at an input of the same command is refused and the input left as it was."""

import os
from pathlib import Path

import pytest

from drip_lite.__main__ import main
from drip_lite.files import REPO_ROOT, refuse_output_over_inputs
from drip_lite.scenes import generate_scenes, save_scenes


def test_an_output_that_resolves_to_an_input_is_refused_by_path_link_or_hard_link(tmp_path):
    src = tmp_path / "in.json"
    src.write_text("{}")
    (tmp_path / "sub").mkdir()
    os.symlink(src, tmp_path / "link.json")
    os.link(src, tmp_path / "hard.json")
    for out in (src, tmp_path / "sub" / ".." / "in.json", tmp_path / "link.json", tmp_path / "hard.json"):
        with pytest.raises(ValueError, match=r"--out .* is the same file as --scenes .*refused"):
            refuse_output_over_inputs(out, {"--scenes": src})
    refuse_output_over_inputs(
        tmp_path / "other.json", {"--scenes": src, "--policy": "random", "--grid": None}
    )


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    save_scenes(generate_scenes(2, seed=3, split="test"), root / "scenes.json")
    (root / "sac.pt").write_bytes((REPO_ROOT / "data/checkpoints/sac.pt").read_bytes())
    (root / "train.npz").write_bytes(b"PK rollouts")
    return root


def _unchanged_after(argv: list[str], victim: Path, capsys) -> str:
    before = victim.read_bytes()
    assert main(argv) == 2
    assert victim.read_bytes() == before
    return capsys.readouterr().err


@pytest.mark.parametrize("target", ["scenes.json", "sac.pt"])
def test_evaluate_json_aimed_at_its_policy_or_scenes_is_refused_and_the_input_unchanged(
    inputs, target, capsys
):
    argv = ["evaluate", "--policy", str(inputs / "sac.pt"), "--scenes", str(inputs / "scenes.json")]
    err = _unchanged_after([*argv, "--trials", "1", "--json", str(inputs / target)], inputs / target, capsys)
    assert "--json" in err and "is the same file as" in err


@pytest.mark.parametrize("target", ["scenes.json", "sac.pt"])
def test_collect_out_aimed_at_its_scenes_or_policy_is_refused_and_the_input_unchanged(inputs, target, capsys):
    argv = ["collect", "--policy", str(inputs / "sac.pt"), "--scenes", str(inputs / "scenes.json")]
    err = _unchanged_after([*argv, "--out", str(inputs / target)], inputs / target, capsys)
    assert "is the same file as" in err


@pytest.mark.parametrize("target", ["train.npz", "scenes.json", "sac.pt"])
def test_train_out_aimed_at_its_data_scenes_or_prior_is_refused_and_the_input_unchanged(
    inputs, target, capsys
):
    argv = [
        "train",
        "--method",
        "dp",
        "--data",
        str(inputs / "train.npz"),
        "--scenes",
        str(inputs / "scenes.json"),
    ]
    argv += ["--sac", str(inputs / "sac.pt"), "--out", str(inputs / target)]
    assert "is the same file as" in _unchanged_after(argv, inputs / target, capsys)


@pytest.mark.parametrize("command", ["train-sac", "train-ppo"])
def test_train_sac_and_ppo_out_aimed_at_the_scene_file_they_read_is_refused(command, monkeypatch, capsys):
    import drip_lite.ppo
    import drip_lite.sac

    def must_not_train(*a, **k):
        raise AssertionError("training started")

    monkeypatch.setattr(drip_lite.sac, "train", must_not_train)
    monkeypatch.setattr(drip_lite.ppo, "train", must_not_train)
    victim = REPO_ROOT / "data/scenes/val.json"
    err = _unchanged_after([command, "--profile", "ci", "--out", str(victim)], victim, capsys)
    assert "is the same file as val_scenes" in err
