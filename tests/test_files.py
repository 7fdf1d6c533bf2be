"""Files: an output aimed at an input of the same command is refused and the input left as it was."""

import os
from pathlib import Path

import numpy as np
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


def test_write_json_writes_null_for_non_finite_numbers_so_strict_parsers_accept_it(tmp_path):
    import json
    import math

    from drip_lite.files import read_result_json, write_json

    nan = float("nan")
    doc = {
        "success_rate": {"normal": 0.5, "hard": nan},
        "ci95": {"hard": (nan, nan)},
        "by_level": {"hard": {"steps": {"avg": nan, "avg_best": float("inf")}}},
        "policy_sha256": None,
        "spec": {"k_ratio": None, "x": [1, 2.5]},
    }
    write_json(doc, tmp_path / "r.json")
    text = (tmp_path / "r.json").read_text()
    assert "NaN" not in text and "Infinity" not in text

    def refuse(name):
        raise ValueError(f"bare {name} in the file")

    strict = json.loads(text, parse_constant=refuse)
    assert strict["success_rate"]["hard"] is None and strict["ci95"]["hard"] == [None, None]
    back = read_result_json(tmp_path / "r.json")  # a reader sees what the evaluation made
    assert math.isnan(back["success_rate"]["hard"]) and back["success_rate"]["normal"] == 0.5
    assert all(math.isnan(v) for v in back["ci95"]["hard"])
    assert math.isnan(back["by_level"]["hard"]["steps"]["avg"])
    assert back["policy_sha256"] is None and back["spec"] == {"k_ratio": None, "x": [1, 2.5]}  # metadata


def test_every_shipped_result_file_reads_as_written_with_null_metrics_as_nan():
    """Files written before nulls existed (a bare NaN) read exactly as json reads them; in files written
    since (the hope-style rows have metrics with nothing parked), a null under a metric field reads as NaN
    and a null among the metadata stays None."""
    import json
    import math

    from drip_lite.files import RESULT_METRIC_FIELDS, read_result_json

    def same(a, b, metric):
        if isinstance(b, dict):
            return isinstance(a, dict) and a.keys() == b.keys() and all(same(a[k], b[k], metric) for k in b)
        if isinstance(b, list):
            return (
                isinstance(a, list)
                and len(a) == len(b)
                and all(same(x, y, metric) for x, y in zip(a, b, strict=True))
            )
        if b is None and metric or isinstance(b, float) and math.isnan(b):
            return isinstance(a, float) and math.isnan(a)
        return a == b and type(a) is type(b)

    files = sorted((REPO_ROOT / "data" / "results").rglob("*.json"))
    assert len(files) > 100
    nulls = 0
    for f in files:
        raw, read = json.loads(f.read_text()), read_result_json(f)
        if not isinstance(raw, dict):
            assert same(read, raw, False), f
            continue
        assert read.keys() == raw.keys(), f
        for k in raw:
            assert same(read[k], raw[k], k in RESULT_METRIC_FIELDS), (f, k)
        nulls += any(raw.get(k) is not None and "null" in json.dumps(raw[k]) for k in RESULT_METRIC_FIELDS)
    assert nulls > 0  # the null branch is exercised by shipped files


def test_a_reused_result_holds_nan_where_the_fresh_evaluation_did(tmp_path):
    import math

    from drip_lite.results import load_or_evaluate

    normal = [s for s in generate_scenes(12, seed=4, split="test") if s.level == "normal"][:2]
    save_scenes(normal, tmp_path / "s.json")  # no medium or hard scene: NaN success for those levels
    fresh = load_or_evaluate(
        tmp_path / "r.json", "random", str(tmp_path / "s.json"), trials=1, progress=False
    )
    assert math.isnan(fresh["success_rate"]["hard"])
    assert "NaN" not in (tmp_path / "r.json").read_text()
    reused = load_or_evaluate(
        tmp_path / "r.json", "random", str(tmp_path / "s.json"), trials=1, progress=False
    )
    assert (
        math.isnan(reused["success_rate"]["hard"])
        and reused["success_rate"].keys() == fresh["success_rate"].keys()
    )
    assert all(math.isnan(v) for v in reused["ci95"]["hard"])


def test_two_writers_of_a_figure_or_gif_never_share_a_temporary_name(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from drip_lite.figures import save_figure

    names = []
    fig = Figure()
    real = fig.savefig
    monkeypatch.setattr(fig, "savefig", lambda tmp, **kw: (names.append(tmp), real(tmp, **kw)))
    save_figure(fig, tmp_path / "f.png")
    save_figure(fig, tmp_path / "f.png")
    assert len(set(names)) == 2 and all(
        n.endswith(".png") and n != str(tmp_path / "f.tmp.png") for n in names
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png"]


def test_two_writers_of_an_episode_gif_never_share_a_temporary_name(tmp_path, monkeypatch):
    from matplotlib.animation import FuncAnimation

    from drip_lite.plots import save_episode_gif

    names = []
    real = FuncAnimation.save
    monkeypatch.setattr(
        FuncAnimation, "save", lambda self, tmp, **kw: (names.append(tmp), real(self, tmp, **kw))
    )
    scene = generate_scenes(1, seed=3, split="test")[0]
    poses = np.stack([scene.start, scene.start + [0.5, 0.0, 0.0]])
    for _ in range(2):
        save_episode_gif(scene, poses, tmp_path / "e.gif", success=True)
    assert len(set(names)) == 2 and all(
        n.endswith(".gif") and n != str(tmp_path / "e.gif.tmp.gif") for n in names
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.gif"]
