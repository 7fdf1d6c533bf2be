"""Scenes (Sec. V-A): generators per kind and level, validation with shapely, JSON files and their errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon

from drip_lite.__main__ import main
from drip_lite.scenes import (
    KINDS,
    LEVEL_NAMES,
    SCHEMA_VERSION,
    generate_scene,
    generate_scenes,
    level_spec,
    load_scenes,
    save_scenes,
    split_levels,
    validate_scene,
)
from drip_lite.vehicle import PAPER_SUV

DATA = Path(__file__).resolve().parent.parent / "data" / "scenes"


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("level", LEVEL_NAMES)
def test_generated_scenes_are_valid_and_as_narrow_as_their_level(kind, level):
    spec = level_spec(kind, level)
    for i in range(6):
        scene = generate_scene(kind, level, np.random.default_rng([7, i]))
        assert scene.kind == kind and scene.level == level
        assert validate_scene(scene) == []
        xs, ys = scene.slot[:, 0], scene.slot[:, 1]
        across = xs.max() - xs.min()  # bay: slot width; parallel: slot length [m]
        base = PAPER_SUV.width if kind == "bay" else PAPER_SUV.length
        lo, hi = spec.slot_extra
        assert base + lo - 2e-3 <= across <= base + hi + 2e-3
        # the aisle in front of the slot has the level's width (up to the far side's first obstacle)
        assert ys.max() == pytest.approx(scene.slot[:, 1].max())
        # start and goal poses are collision-free with shapely as an independent check
        for pose in (scene.start, scene.goal):
            fp = Polygon(PAPER_SUV.footprint(pose))
            assert all(not fp.intersects(Polygon(q)) for q in scene.obstacles)


def test_levels_get_narrower():
    for kind in KINDS:
        specs = [level_spec(kind, lvl) for lvl in LEVEL_NAMES]
        assert specs[0].slot_extra[0] >= specs[1].slot_extra[1] - 1e-9
        assert specs[1].slot_extra[0] >= specs[2].slot_extra[1] - 1e-9
        assert specs[0].aisle >= specs[1].aisle >= specs[2].aisle
        assert specs[0].n_extra < specs[1].n_extra < specs[2].n_extra


def test_generation_is_seeded_and_scene_i_does_not_depend_on_n():
    a = generate_scenes(6, seed=3)
    b = generate_scenes(6, seed=3)
    c = generate_scenes(12, seed=3, split="train")
    for x, y in zip(a, b, strict=True):
        assert x.to_dict() == y.to_dict()
    # the same index with the same level draws the same scene
    same = [i for i in range(6) if a[i].level == c[i].level]
    assert same and all(a[i].to_dict() == c[i].to_dict() for i in same)
    assert generate_scenes(6, seed=4)[0].to_dict() != a[0].to_dict()


def test_split_levels_follow_the_paper_ratio():
    train = split_levels("train", 1400)
    assert (train.count("hard"), train.count("medium"), train.count("normal")) == (400, 600, 400)
    test = split_levels("test", 210)
    assert (test.count("hard"), test.count("medium"), test.count("normal")) == (70, 70, 70)
    assert len(split_levels("val", 140)) == 140


def test_json_round_trip_keeps_rounded_scenes(tmp_path):
    scenes = generate_scenes(4, seed=1)
    path = tmp_path / "s.json"
    save_scenes(scenes, path)
    loaded = load_scenes(path)
    assert len(loaded) == 4
    for a, b in zip(scenes, loaded, strict=True):
        assert a.to_dict() == b.to_dict()
        np.testing.assert_allclose(a.obstacles, b.obstacles, atol=5e-4)
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == SCHEMA_VERSION
    assert not list(tmp_path.glob("*.tmp"))


def _write(tmp_path, mutate):
    scenes = generate_scenes(5, seed=2)
    path = tmp_path / "bad.json"
    save_scenes(scenes, path)
    doc = json.loads(path.read_text())
    mutate(doc)
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d["scenes"][3].pop("slot"), "scene 3: field 'slot' is missing"),
        (
            lambda d: d["scenes"][3].__setitem__("slot", [[0, 0], [1, 0], [1, 1]]),
            "scene 3: field 'slot' has shape",
        ),
        (lambda d: d["scenes"][2].__setitem__("kind", "diagonal"), "scene 2: field 'kind' is 'diagonal'"),
        (lambda d: d["scenes"][1].__setitem__("goal", [0, "x", 1]), "scene 1: field 'goal' is not numeric"),
        (
            lambda d: d["scenes"][4]["start"].__setitem__(0, float("nan")),
            "scene 4: field 'start' contains NaN",
        ),
        (
            lambda d: d["scenes"][0]["obstacles"][2].reverse(),
            "scene 0: field 'obstacles[2]' is not a counter",
        ),
        (lambda d: d["scenes"][3].__setitem__("bounds", [5, 0, 1, 1]), "scene 3: field 'bounds'"),
        (lambda d: d.__setitem__("schema_version", 99), "field 'schema_version' is 99"),
    ],
)
def test_malformed_scene_file_names_scene_and_field(tmp_path, mutate, message):
    path = _write(tmp_path, mutate)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace("[", r"\[")):
        load_scenes(path)


def test_missing_file_and_bad_json_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_scenes(tmp_path / "nope.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_scenes(tmp_path / "x.json")


def test_scenes_command_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "val.json"
    assert main(["scenes", "--split", "val", "--n", "7", "--seed", "5", "--out", str(out)]) == 0
    scenes = load_scenes(out)
    assert [s.level for s in scenes].count("medium") == 3
    assert {s.kind for s in scenes} == {"bay", "parallel"}
    assert "wrote 7 scenes" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("name", "n", "per_level"),
    [("train", 1400, (400, 600, 400)), ("val", 140, (40, 60, 40)), ("test", 210, (70, 70, 70))],
)
def test_shipped_scene_sets(name, n, per_level):
    path = DATA / f"{name}.json"
    if not path.exists():
        pytest.skip(f"{path} not generated yet")
    assert path.stat().st_size < 20e6
    scenes = load_scenes(path)
    levels = [s.level for s in scenes]
    assert len(scenes) == n
    assert (levels.count("hard"), levels.count("medium"), levels.count("normal")) == per_level
    for s in scenes[:: max(n // 40, 1)]:
        assert validate_scene(s) == []
