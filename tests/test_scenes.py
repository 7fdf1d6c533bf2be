"""Scenes (Sec. V-A): generators per kind and level, validation with shapely, JSON files and their errors."""

from __future__ import annotations

import json
import math
import os
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from drip_lite.__main__ import main
from drip_lite.scenes import (
    GOAL_HEADINGS,
    KINDS,
    LEVEL_NAMES,
    SCHEMA_VERSION,
    Scene,
    generate_scene,
    generate_scenes,
    level_spec,
    load_scenes,
    save_scenes,
    scene_problems,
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
        # the aisle in front of the slot has the level's width: measured from the slot's mouth to the far
        # side (parallel: the wall across the street; bay: the far row of bays, as deep as ours, before its
        # wall), and no parked car or wall reaches into it
        mouth = ys.max()
        edges = np.linalg.norm(np.roll(scene.obstacles, -1, axis=1) - scene.obstacles, axis=-1)  # (M, 4) [m]
        long_side = edges.max(axis=1)
        far_wall = scene.obstacles[long_side > 20.0][:, :, 1].min(axis=1).max()  # the wall beyond the aisle
        aisle = far_wall - mouth if kind == "parallel" else far_wall - 2 * mouth
        assert aisle == pytest.approx(spec.aisle, abs=2e-3)
        big = scene.obstacles[long_side > 1.5 + 1e-3]  # parked cars and walls
        low = big[:, :, 1].min(axis=1)
        assert (low[low > mouth - 1e-6] >= mouth + spec.aisle - 0.05).all()
        # the level's number of extra obstacles: the only pieces at most 1.5 m x 1.0 m
        assert int((long_side <= 1.5 + 1e-3).sum()) == spec.n_extra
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


def test_json_round_trip_gives_back_the_generated_scenes_exactly(tmp_path):
    scenes = generate_scenes(4, seed=1)
    path = tmp_path / "s.json"
    save_scenes(scenes, path)
    loaded = load_scenes(path)
    assert len(loaded) == 4
    for a, b in zip(scenes, loaded, strict=True):
        assert a.to_dict() == b.to_dict()
        _assert_same_scene(a, b)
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


# --------------------------------------------------------------------------- validation on load


def _centroid(quad):
    return [float(np.mean([c[0] for c in quad])), float(np.mean([c[1] for c in quad]))]


def _dart(quad):
    """``quad`` with its third corner pulled inside: still counter-clockwise, no longer convex."""
    q = np.array(quad)
    q[2] = q[0] + 0.25 * (q[2] - q[0])
    return q.tolist()


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        # the rear axle on an obstacle's centre: the footprint overlaps it
        (
            lambda d: d["scenes"][3].__setitem__("start", _centroid(d["scenes"][3]["obstacles"][2]) + [0.0]),
            "scene 3: start footprint overlaps an obstacle",
        ),
        (
            lambda d: d["scenes"][2]["start"].__setitem__(0, d["scenes"][2]["bounds"][2] + 1.0),
            "scene 2: start footprint leaves the map",
        ),
        (
            lambda d: d["scenes"][1]["goal"].__setitem__(0, d["scenes"][1]["goal"][0] + 1.5),
            "scene 1: goal footprint",
        ),
        (lambda d: d["scenes"][1]["start"].__setitem__(0, "3.95"), "scene 1: field 'start' is not numeric"),
        (lambda d: d["scenes"][4]["goal"].__setitem__(2, True), "scene 4: field 'goal' is not numeric"),
        (
            lambda d: d["scenes"][0]["obstacles"][1][0].__setitem__(1, False),
            "scene 0: field 'obstacles' is not",
        ),
        (lambda d: d["scenes"][2]["bounds"].__setitem__(3, None), "scene 2: field 'bounds' is not numeric"),
        (lambda d: d.__setitem__("schema_version", True), "field 'schema_version' is True"),
        (lambda d: d.__setitem__("schema_version", 1.0), "field 'schema_version' is 1.0"),
        (
            lambda d: d["scenes"][0]["obstacles"].__setitem__(2, _dart(d["scenes"][0]["obstacles"][2])),
            "scene 0: field 'obstacles[2]' is not a convex quadrilateral",
        ),
        (
            lambda d: d["scenes"][3].__setitem__("slot", _dart(d["scenes"][3]["slot"])),
            "scene 3: field 'slot' is not a convex quadrilateral",
        ),
    ],
)
def test_invalid_scene_file_is_refused_naming_scene_and_problem(tmp_path, mutate, message):
    path = _write(tmp_path, mutate)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace("[", r"\[")):
        load_scenes(path)


def test_from_dict_validates_a_single_scene_too():
    d = generate_scenes(2, seed=2)[0].to_dict()
    d["start"] = _centroid(d["obstacles"][2]) + [0.0]
    with pytest.raises(ValueError, match="scene 7: start footprint overlaps an obstacle"):
        Scene.from_dict(d, index=7)


def _moved(scene, rng):
    """``scene`` with its start moved at random and, sometimes, its goal moved across the slot."""
    start = scene.start + rng.normal(0.0, [3.0, 3.0, 1.0])
    goal = scene.goal + (rng.normal(0.0, [0.6, 0.6, 0.0]) if rng.uniform() < 0.3 else 0.0)
    return Scene(scene.kind, scene.level, start, goal, scene.slot, scene.obstacles, scene.bounds)


def test_batched_validation_agrees_with_shapely_validate_scene():
    rng = np.random.default_rng(0)
    base = generate_scenes(12, seed=11)
    cases = base + [_moved(s, rng) for s in base for _ in range(25)]
    batched = scene_problems(cases)
    for scene, problems in zip(cases, batched, strict=True):
        assert sorted(problems) == sorted(validate_scene(scene))
    # both valid and invalid cases of each kind of problem were exercised
    flat = [p for ps in batched for p in ps]
    for problem in ("start footprint overlaps an obstacle", "start footprint leaves the map"):
        assert problem in flat
    assert "goal footprint is not inside the slot" in flat
    assert sum(not ps for ps in batched) > len(base)


# --------------------------------------------------------------------------- the scene frame


def _transformed(d, f, heading):
    """Scene dict ``d`` with every point mapped by ``f`` and headings by ``heading``."""
    pose = lambda p: [*f(p[:2]), heading(p[2])]  # noqa: E731
    quads = lambda qs: [[f(c) for c in q] for q in qs]  # noqa: E731
    x0, y0, x1, y1 = d["bounds"]
    corners = [f(c) for c in ([x0, y0], [x1, y0], [x1, y1], [x0, y1])]
    xs, ys = [c[0] for c in corners], [c[1] for c in corners]
    out = dict(d, start=pose(d["start"]), goal=pose(d["goal"]), slot=[f(c) for c in d["slot"]])
    out["obstacles"] = quads(d["obstacles"])
    out["bounds"] = [min(xs), min(ys), max(xs), max(ys)]
    return out


def _rotate(angle):
    c, s = math.cos(angle), math.sin(angle)
    return lambda p: [c * p[0] - s * p[1], s * p[0] + c * p[1]]


@pytest.mark.parametrize("kind", KINDS)
def test_generated_scenes_are_in_the_frame_the_env_assumes(kind):
    for i in range(4):
        scene = generate_scene(kind, LEVEL_NAMES[i % 3], np.random.default_rng([5, i]))
        xs, ys = scene.slot[:, 0], scene.slot[:, 1]
        assert ys.min() == 0.0  # back edge on the kerb / wall line
        assert set(np.round(xs, 6)) == {round(xs.min(), 6), round(xs.max(), 6)}  # axis-aligned
        assert set(np.round(ys, 6)) == {0.0, round(ys.max(), 6)}
        assert scene.start[1] > ys.max()  # the car starts beyond the mouth: the aisle is at +y
        assert scene.goal[2] == pytest.approx(GOAL_HEADINGS[kind], abs=1e-4)


@pytest.mark.parametrize(
    ("kind", "angle", "message"),
    [
        ("bay", math.pi / 2, "expected its back edge on y = 0"),
        ("parallel", math.pi, "expected its back edge on y = 0"),
        ("bay", math.radians(20), "expected an axis-aligned rectangle"),
        ("parallel", math.radians(-5), "expected an axis-aligned rectangle"),
    ],
)
def test_rotated_scene_is_refused(kind, angle, message):
    scene = generate_scene(kind, "normal", np.random.default_rng([9, 0]))
    d = _transformed(scene.to_dict(), _rotate(angle), lambda h: h + angle)
    # the rotated scene is otherwise sound: shapely finds nothing wrong with its footprints
    rotated = Scene(
        kind,
        "normal",
        np.array(d["start"]),
        np.array(d["goal"]),
        np.array(d["slot"]),
        np.array(d["obstacles"]),
        np.array(d["bounds"]),
    )
    assert [p for p in validate_scene(rotated) if "footprint" in p] == []
    with pytest.raises(ValueError, match=f"scene 5: field 'slot'.*{message}"):
        Scene.from_dict(d, index=5)


@pytest.mark.parametrize("kind", KINDS)
def test_mirrored_scene_with_the_aisle_at_minus_y_is_refused(kind):
    scene = generate_scene(kind, "normal", np.random.default_rng([9, 1]))
    depth = float(scene.slot[:, 1].max())
    d = _transformed(scene.to_dict(), lambda p: [p[0], depth - p[1]], lambda h: -h)
    # mirroring reverses the corner order; restore CCW so only the frame is wrong
    d["slot"] = d["slot"][::-1]
    d["obstacles"] = [q[::-1] for q in d["obstacles"]]
    with pytest.raises(ValueError, match="aisle on the \\+y side"):
        Scene.from_dict(d)


@pytest.mark.parametrize(("kind", "heading"), [("bay", -math.pi / 2), ("bay", 0.0), ("parallel", math.pi)])
def test_goal_heading_other_than_the_kinds_convention_is_refused(kind, heading):
    d = generate_scene(kind, "normal", np.random.default_rng([9, 2])).to_dict()
    d["goal"][2] = heading
    with pytest.raises(ValueError, match=f"scene 0: field 'goal' has heading .*a {kind} goal faces"):
        Scene.from_dict(d)


def test_shipped_sets_load_with_full_validation():
    """The shipped files are part of the repository: a missing one fails here instead of passing unseen."""
    for name in ("train", "val", "test"):
        path = DATA / f"{name}.json"
        assert path.is_file(), f"{path} is missing"
        scenes = load_scenes(path)
        assert scenes and all(not p for p in scene_problems(scenes))


# --------------------------------------------------------------------------- writing files


def test_failing_save_leaves_no_file_behind(tmp_path):
    scenes = generate_scenes(2, seed=1)
    with pytest.raises(TypeError):
        save_scenes(scenes, tmp_path / "new.json", meta={"bad": object()})  # fails while writing
    assert os.listdir(tmp_path) == []


def test_failing_save_keeps_the_old_file_and_removes_its_temporary(tmp_path, monkeypatch):
    scenes = generate_scenes(2, seed=1)
    path = tmp_path / "s.json"
    save_scenes(scenes, path)
    before = path.read_bytes()

    def refuse(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr("drip_lite.scenes.os.replace", refuse)
    with pytest.raises(OSError, match="disk full"):
        save_scenes(scenes[:1], path)
    assert os.listdir(tmp_path) == ["s.json"]
    assert path.read_bytes() == before


def test_save_to_a_directory_is_refused_without_leftovers(tmp_path):
    (tmp_path / "out").mkdir()
    with pytest.raises(IsADirectoryError, match="is a directory"):
        save_scenes(generate_scenes(1, seed=1), tmp_path / "out")
    assert sorted(os.listdir(tmp_path)) == ["out"] and os.listdir(tmp_path / "out") == []


def test_concurrent_saves_to_one_path_do_not_collide(tmp_path):
    sets = [generate_scenes(3, seed=s) for s in range(4)]
    path = tmp_path / "s.json"
    errors = []

    def write(scenes):
        try:
            for _ in range(5):
                save_scenes(scenes, path)
        except Exception as e:  # noqa: BLE001 - collected for the assertion below
            errors.append(e)

    threads = [threading.Thread(target=write, args=(s,)) for s in sets]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert os.listdir(tmp_path) == ["s.json"]
    loaded = [s.to_dict() for s in load_scenes(path)]
    assert loaded in [[s.to_dict() for s in scenes] for scenes in sets]


def test_saved_file_gets_the_usual_permissions(tmp_path):
    path = tmp_path / "s.json"
    save_scenes(generate_scenes(1, seed=1), path)
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


# --------------------------------------------------------------------------- the scenes command


@pytest.mark.parametrize(
    ("flags", "flag"),
    [
        (["--n", "3", "--seed", "-1"], "--seed"),
        (["--n", "3", "--seed", "x"], "--seed"),
        (["--n", "0", "--seed", "1"], "--n"),
        (["--n", "-4", "--seed", "1"], "--n"),
    ],
)
def test_scenes_command_refuses_bad_numbers_naming_the_flag(tmp_path, capsys, flags, flag):
    out = tmp_path / "s.json"
    with pytest.raises(SystemExit) as exit_info:
        main(["scenes", "--split", "val", *flags, "--out", str(out)])
    assert exit_info.value.code == 2
    assert f"argument {flag}:" in capsys.readouterr().err
    assert os.listdir(tmp_path) == []


def test_scenes_command_refuses_a_directory_as_out_without_leftovers(tmp_path, capsys):
    target = tmp_path / "out"
    target.mkdir()
    with pytest.raises(SystemExit) as exit_info:
        main(["scenes", "--split", "val", "--n", "2", "--seed", "1", "--out", str(target)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "argument --out:" in err and "is a directory" in err
    assert sorted(os.listdir(tmp_path)) == ["out"] and os.listdir(target) == []


# --------------------------------------------------------------------------- save / load round trip


def _assert_same_scene(a, b):
    """``a`` and ``b`` hold the same kind, level and bit-identical arrays."""
    assert (a.kind, a.level) == (b.kind, b.level)
    for field in ("start", "goal", "slot", "obstacles", "bounds"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape and np.array_equal(x, y), field


EDGES = [("left",), ("right",), ("back",), ("mouth",), ("left", "back"), ("right", "mouth")]
"""slot edges a goal is made flush with: left / right = x0 / x1 (a bay's sides, a parallel slot's rear
and front end), back = y 0 (the wall behind a bay, the kerb), mouth = the edge towards the aisle"""


def _flush_goal_scene(kind, edges, tilt=0.0, shift=0.0):
    """A generated ``kind`` scene moved ``shift`` [m] along x (a rigid move, as when another generator's
    scenes are converted into this frame: coordinates off the mm grid), its goal turned ``tilt`` [rad]
    from the kind's heading and moved until its footprint touches each slot edge in ``edges`` (the
    extreme corner exactly on the edge). Obstacles the flush footprint touches (the wall behind the
    slot, a neighbour at the slot's end) are dropped: touching counts as a collision (to 1e-9 m,
    geometry.TOUCH_TOLERANCE), so the loader would rightly refuse the scene for them."""
    scene = generate_scene(kind, "normal", np.random.default_rng([13, 0]))
    at = np.array([shift, 0.0])
    slot, obstacles = scene.slot + at, scene.obstacles + at
    start, bounds = scene.start + [shift, 0.0, 0.0], scene.bounds + [shift, 0.0, shift, 0.0]
    goal = scene.goal + [shift, 0.0, 0.0]
    goal[2] = GOAL_HEADINGS[kind] + tilt
    feet = PAPER_SUV.footprint(goal)
    (sx0, sy0), (sx1, sy1) = slot.min(axis=0), slot.max(axis=0)
    for edge in edges:
        if edge == "left":
            goal[0] += sx0 - feet[:, 0].min()
        elif edge == "right":
            goal[0] += sx1 - feet[:, 0].max()
        elif edge == "back":
            goal[1] += sy0 - feet[:, 1].min()
        else:
            goal[1] += sy1 - feet[:, 1].max()
    feet = Polygon(PAPER_SUV.footprint(goal))
    kept = np.array([q for q in obstacles if feet.distance(Polygon(q)) > 1e-6])
    return Scene(kind, "normal", start, goal, slot, kept, bounds)


def _gap_to_edges(scene):
    """Smallest distance [m] from the goal footprint to each slot edge (left, right, back, mouth)."""
    feet = PAPER_SUV.footprint(scene.goal)
    (x0, y0), (x1, y1) = scene.slot.min(axis=0), scene.slot.max(axis=0)
    return (
        feet[:, 0].min() - x0,
        x1 - feet[:, 0].max(),
        feet[:, 1].min() - y0,
        y1 - feet[:, 1].max(),
    )


FLUSH_CASES = [
    (kind, edges, tilt, shift)
    for kind in KINDS
    for edges in EDGES
    for tilt, shift in ((0.0, 0.0), (2.3e-4, 0.0123456789))
]
"""every flush edge set of each kind, once in the generator's frame (heading exactly pi/2 or 0, mm grid)
and once tilted within HEADING_TOLERANCE and shifted off the mm grid (a converted scene)"""


@pytest.mark.parametrize(
    ("kind", "edges", "tilt", "shift"),
    FLUSH_CASES,
    ids=[f"{k}-{'+'.join(e)}-{'converted' if t else 'grid'}" for k, e, t, _ in FLUSH_CASES],
)
def test_a_goal_flush_with_slot_edges_survives_save_and_load(tmp_path, kind, edges, tilt, shift):
    scene = _flush_goal_scene(kind, edges, tilt, shift)
    gaps = dict(zip(("left", "right", "back", "mouth"), _gap_to_edges(scene), strict=True))
    for edge, gap in gaps.items():  # flush where asked, inside elsewhere
        assert abs(gap) < 1e-9 if edge in edges else gap > 0.01, (edge, gap)
    assert scene_problems([scene]) == [[]] and validate_scene(scene) == []  # the loader accepts it
    path = tmp_path / "flush.json"
    save_scenes([scene], path)
    (loaded,) = load_scenes(path)
    _assert_same_scene(scene, loaded)
    save_scenes([loaded], tmp_path / "again.json")
    assert (tmp_path / "again.json").read_bytes() == path.read_bytes()


@pytest.mark.parametrize("edges", EDGES, ids=["+".join(e) for e in EDGES])
def test_rounding_a_flush_bay_goal_to_the_files_grid_pushes_it_out_of_the_slot(edges):
    """Why files store floats exactly (Scene.to_dict): the generator's 1e-4 rad grid turns a bay goal of
    heading pi/2 by 3.7e-6 rad, which moves a flush corner 3e-6 to 1.4e-5 m across the edge, beyond the
    loader's 1e-6 m."""
    scene = _flush_goal_scene("bay", edges)
    assert scene_problems([scene]) == [[]]
    assert "goal footprint is not inside the slot" in scene_problems([scene.rounded()])[0]


def test_rounded_keeps_generated_scenes_as_they_are():
    for scene in generate_scenes(6, seed=21):
        _assert_same_scene(scene, scene.rounded())


@seed(20261215)
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    scene_seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from(KINDS),
    level=st.sampled_from(LEVEL_NAMES),
    shift=st.floats(-50.0, 50.0, allow_nan=False),
    tilt=st.floats(-1e-3, 1e-3),
    goal_move=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
)
def test_save_load_save_is_identical_for_generated_and_moved_scenes(
    tmp_path, scene_seed, kind, level, shift, tilt, goal_move
):
    """Property: a scene the loader accepts comes back bit-identical and writes the same bytes again.
    Over generated scenes, and the same moved rigidly off the mm grid with the goal tilted within
    HEADING_TOLERANCE and moved across the slot by a fraction of its room (+-1 = flush with an edge)."""
    scene = generate_scene(kind, level, np.random.default_rng(scene_seed))
    goal = scene.goal + [shift, 0.0, tilt]
    moved = Scene(
        kind,
        level,
        scene.start + [shift, 0.0, 0.0],
        goal,
        scene.slot + [shift, 0.0],
        scene.obstacles + [shift, 0.0],
        scene.bounds + [shift, 0.0, shift, 0.0],
    )
    left, right, back, mouth = _gap_to_edges(moved)  # [m] room around the tilted goal
    ux, uy = goal_move
    goal[0] += ux * (right if ux > 0 else left)
    goal[1] += uy * (mouth if uy > 0 else back)
    cases = [scene] + [moved] * (scene_problems([moved]) == [[]])  # flush with the wall behind: refused
    first, second = tmp_path / f"first{scene_seed}.json", tmp_path / f"second{scene_seed}.json"
    save_scenes(cases, first)
    loaded = load_scenes(first)
    for a, b in zip(cases, loaded, strict=True):
        _assert_same_scene(a, b)
    save_scenes(loaded, second)
    assert second.read_bytes() == first.read_bytes()


def test_a_deeply_nested_scene_file_is_refused_with_a_message_not_a_recursion_error(tmp_path):
    from drip_lite.scenes import load_scenes

    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="deep.json: JSON nested too deeply"):
        load_scenes(tmp_path / "deep.json")


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.__setitem__("scene", []), r"unknown fields \['scene'\]; a scene file has"),
        (lambda d: d["scenes"][3].__setitem__("heading", 1.0), r"scene 3: unknown fields \['heading'\]"),
        (lambda d: d.__setitem__("vehicle", {"length": 3.6, "width": 1.6}), "a 3.6 x 1.6 m car; this loader"),
        (lambda d: d.__setitem__("vehicle", {"length": 4.52}), "field 'vehicle' is"),
        (lambda d: d.__setitem__("vehicle", {"length": "4.52", "width": 1.86}), "expected numbers"),
    ],
)
def test_unknown_fields_and_a_file_for_another_car_are_refused(tmp_path, mutate, message):
    from drip_lite.scenes import load_scenes

    with pytest.raises(ValueError, match=message):
        load_scenes(_write(tmp_path, mutate))


def test_a_field_named_twice_in_one_object_is_refused_not_read_as_the_last(tmp_path):
    from drip_lite.scenes import load_scenes

    path = _write(tmp_path, lambda d: None)
    text = path.read_text()
    assert '"kind": "bay"' in text
    path.write_text(text.replace('"kind": "bay"', '"kind": "bay", "kind": "parallel"', 1))
    with pytest.raises(ValueError, match="field 'kind' appears twice in one object"):
        load_scenes(path)


def test_a_file_without_a_vehicle_block_or_for_the_paper_car_loads(tmp_path):
    from drip_lite.scenes import load_scenes

    assert len(load_scenes(_write(tmp_path, lambda d: d.pop("vehicle")))) == 5
    assert len(load_scenes(_write(tmp_path, lambda d: None))) == 5
    for name in ("train", "val", "test"):  # the shipped files name the paper's SUV
        load_scenes(Path(__file__).resolve().parent.parent / "data" / "scenes" / f"{name}.json")


# --------------------------------------------------------------------------- scene styles (issue 23)

from drip_lite import scenes as S  # noqa: E402

L, W = PAPER_SUV.length, PAPER_SUV.width


def test_wide_parallel_ranges_are_hopes_and_ours_together():
    # the figures environment.md documents: 1.25L .. L + 1.85, L + 0.90 .. L + 1.50, L + 0.60 .. L + 1.30
    documented = {"normal": (1.13, 1.85), "medium": (0.90, 1.50), "hard": (0.60, 1.30)}
    for level, (lo, hi) in documented.items():
        wide = S.WIDE_LEVELS["parallel"][level]
        assert wide.slot_extra == pytest.approx((lo, hi), abs=1e-9)
        ours, hope = S.LEVELS["parallel"][level].slot_extra, S.HOPE_LEVELS["parallel"][level].slot_extra
        assert wide.slot_extra[0] == pytest.approx(min(ours[0], hope[0]))
        assert wide.slot_extra[1] == pytest.approx(max(ours[1], hope[1]))
        assert wide.aisle == S.LEVELS["parallel"][level].aisle
    assert S.WIDE_LEVELS["bay"] == S.LEVELS["bay"]
    # still ordered by narrowness: both ends of the range shrink from normal to hard
    ends = [S.WIDE_LEVELS["parallel"][lvl].slot_extra for lvl in LEVEL_NAMES]
    assert ends[0][0] > ends[1][0] > ends[2][0] and ends[0][1] > ends[1][1] > ends[2][1]


def test_hope_style_figures_are_hopes_configs():
    # HOPE's configs.py: parallel slot 1.25L .. 1.25L + 0.5, L + 0.9 .. 1.25L, L + 0.6 .. L + 0.9; bay
    # W + 0.85 .. W + 1.2, W + 0.4 .. W + 0.85; lane 4.5 / 4.0 / 3.5, aisle 7.0 / 6.0; 3 / 5 / 8 obstacles
    documented = {
        ("parallel", "normal"): ((1.13, 1.63), 4.5, 3),
        ("parallel", "medium"): ((0.90, 1.13), 4.0, 5),
        ("parallel", "hard"): ((0.60, 0.90), 3.5, 8),
        ("bay", "normal"): ((0.85, 1.20), 7.0, 3),
        ("bay", "medium"): ((0.40, 0.85), 6.0, 5),
    }
    for (kind, level), (extra, aisle, n_obst) in documented.items():
        got = S.HOPE_SPECS[kind][level]
        assert got[0] == pytest.approx(extra, abs=1e-9) and (got[1], got[2]) == (aisle, n_obst)
    assert "hard" not in S.HOPE_SPECS["bay"]
    assert (S.HOPE_MIN_CLEARANCE, S.HOPE_GAP_MEAN, S.HOPE_GAP_STD, S.HOPE_GAP_SPAN) == (0.1, 0.4, 0.2, 0.8)


def test_a_classic_scene_draws_what_the_shipped_files_hold():
    shipped = load_scenes(DATA / "val.json")
    for i in range(4):
        again = generate_scene(KINDS[i % 2], shipped[i].level, np.random.default_rng([2, i]), style="classic")
        _assert_same_scene(again, shipped[i])


def _far_wall(scene):
    """Whether the map's far side is our closed aisle's wall: a wall longer than 20 m beyond the slot."""
    edges = np.linalg.norm(np.roll(scene.obstacles, -1, axis=1) - scene.obstacles, axis=-1).max(axis=1)
    return bool(((edges > 20.0) & (scene.obstacles[:, :, 1].min(axis=1) > scene.slot[:, 1].max())).any())


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("level", LEVEL_NAMES)
def test_wide_scenes_are_valid_and_measure_within_their_ranges(tmp_path, kind, level):
    spec = level_spec(kind, level, style="wide")
    scenes = [generate_scene(kind, level, np.random.default_rng([21, i]), style="wide") for i in range(10)]
    save_scenes(scenes, tmp_path / "wide.json")
    for a, b in zip(scenes, load_scenes(tmp_path / "wide.json"), strict=True):
        _assert_same_scene(a, b)
    layouts = set()
    for scene in scenes:
        assert validate_scene(scene) == []
        xs, ys = scene.slot[:, 0], scene.slot[:, 1]
        across = xs.max() - xs.min()
        base = W if kind == "bay" else L
        assert base + spec.slot_extra[0] - 2e-3 <= across <= base + spec.slot_extra[1] + 2e-3
        feet = PAPER_SUV.footprint(scene.goal)
        if kind == "parallel":
            assert ys.max() == pytest.approx(W + 1.0, abs=1e-3)  # holds HOPE's deepest goal
            gap = feet[:, 1].min()  # the car's kerb side to the kerb [m]
            assert 0.1 - 1e-3 <= gap <= 0.9 + 1e-3
        closed = _far_wall(scene)
        layouts.add(closed)
        if not closed and kind == "parallel":
            assert abs(scene.start[2]) <= math.pi / 2 + 1e-4  # HOPE's start: roughly along the lane
    assert layouts == {True, False}  # both our closed aisle and HOPE's open layout occur


def test_wide_parallel_goals_spread_over_hopes_depths_and_classic_ones_sit_at_ours():
    gaps = []
    for i in range(40):
        scene = generate_scene("parallel", "normal", np.random.default_rng([22, i]), style="wide")
        gaps.append(PAPER_SUV.footprint(scene.goal)[:, 1].min())
    assert 0.35 < np.median(gaps) < 0.65 and min(gaps) < 0.3 and max(gaps) > 0.7
    classic = generate_scene("parallel", "normal", np.random.default_rng([22, 0]))
    assert PAPER_SUV.footprint(classic.goal)[:, 1].min() == pytest.approx(0.25, abs=1e-3)


@pytest.mark.parametrize("edge", ["back", "mouth"])
def test_a_goal_flush_with_the_kerb_or_the_mouth_of_the_deepest_slot_round_trips(tmp_path, edge):
    """The wide style's parallel slot (W + 1.0 m) at its extremes: the car's side on the kerb, or its
    lane side on the slot's mouth (deeper than any goal the generator draws, 0.9 m + W)."""
    scene = generate_scene("parallel", "hard", np.random.default_rng([23, 1]), style="wide")
    goal = scene.goal.copy()
    feet = PAPER_SUV.footprint(goal)
    goal[1] += -feet[:, 1].min() if edge == "back" else scene.slot[:, 1].max() - feet[:, 1].max()
    fp = Polygon(PAPER_SUV.footprint(goal))
    kept = np.array([q for q in scene.obstacles if fp.distance(Polygon(q)) > 1e-6])
    moved = Scene("parallel", "hard", scene.start, goal, scene.slot, kept, scene.bounds)
    assert scene_problems([moved]) == [[]]
    save_scenes([moved], tmp_path / "flush.json")
    (loaded,) = load_scenes(tmp_path / "flush.json")
    _assert_same_scene(moved, loaded)


def _row_gaps(scene):
    """(left, right, back) gaps [m] of a hope-style goal and the wall behind it: its footprint to the nearest
    obstacle on each side along the row (centroid beside the goal, within the goal's band across the row)
    and to that wall (the long obstacle lowest in y); all distances survive the rigid conversion."""
    fp = Polygon(PAPER_SUV.footprint(scene.goal))
    g = PAPER_SUV.footprint(scene.goal)
    ylo, yhi = g[:, 1].min(), g[:, 1].max()
    centroids = scene.obstacles.mean(axis=1)
    long_side = np.linalg.norm(np.roll(scene.obstacles, -1, axis=1) - scene.obstacles, axis=-1).max(axis=1)
    walls = np.flatnonzero(long_side > 25.0)
    back = walls[np.argmin(centroids[walls, 1])]
    row = (centroids[:, 1] > ylo - 0.5) & (centroids[:, 1] < yhi + 0.5) & (np.arange(len(centroids)) != back)
    cx = PAPER_SUV.centres(scene.goal)[0]
    left = min(fp.distance(Polygon(q)) for q in scene.obstacles[row & (centroids[:, 0] < cx)])
    right = min(fp.distance(Polygon(q)) for q in scene.obstacles[row & (centroids[:, 0] > cx)])
    return left, right, fp.distance(Polygon(scene.obstacles[back])), scene.obstacles[back]


@pytest.mark.parametrize(("kind", "level"), S.HOPE_CELLS)
def test_hope_style_scenes_follow_hopes_rules_and_round_trip(tmp_path, kind, level):
    extra, _, n_obst = S.HOPE_SPECS[kind][level]
    scenes = [generate_scene(kind, level, np.random.default_rng([24, i]), style="hope") for i in range(8)]
    save_scenes(scenes, tmp_path / "hope.json")
    for a, b in zip(scenes, load_scenes(tmp_path / "hope.json"), strict=True):  # the strict loader
        _assert_same_scene(a, b)
    for scene in scenes:
        assert validate_scene(scene) == [] and abs(scene.goal[2] - GOAL_HEADINGS[kind]) <= 1e-4
        left, right, back, wall = _row_gaps(scene)
        assert extra[0] - 2e-3 <= left + right <= extra[1] + 2e-3  # HOPE's slot range
        assert min(left, right) >= 0.1 - 2e-3
        assert 0.1 - 2e-3 <= back <= 0.9 + 2e-3  # HOPE's goal depth
        edge = wall[1] - wall[0]  # the wall's long edge: at most 15 deg off the goal's frame
        tilt = abs(math.remainder(math.atan2(edge[1], edge[0]), math.pi))
        assert tilt <= math.pi / 12 + 1e-3
        if kind == "parallel":
            assert math.cos(scene.start[2]) >= -1e-9  # mirrored so the goal faces the start's way
        bounds = scene.bounds  # 10 m beyond the start and goal rear axles, on whole metres
        xy = np.stack([scene.start[:2], scene.goal[:2]])
        assert (bounds[:2] <= xy.min(axis=0) - 10 + 1e-9).all() and (
            bounds[2:] >= xy.max(axis=0) + 10 - 1e-9
        ).all()
        band = scene.obstacles[scene.obstacles[:, :, 1].min(axis=1) > scene.slot[:, 1].max() + 1.0]
        assert len(band) <= n_obst  # HOPE's tries at its extra obstacles


def test_hope_style_has_no_hard_bay_and_styles_are_checked():
    with pytest.raises(ValueError, match="no hard .*Extrem.* bay"):
        generate_scene("bay", "hard", np.random.default_rng(0), style="hope")
    with pytest.raises(ValueError, match="style is 'hopeish'"):
        generate_scene("bay", "normal", np.random.default_rng(0), style="hopeish")
    with pytest.raises(ValueError, match="not a LevelSpec"):
        generate_scene(
            "bay", "normal", np.random.default_rng(0), style="hope", spec=level_spec("bay", "normal")
        )


def test_hope_style_scenes_are_dealt_over_hopes_five_cells(tmp_path, capsys):
    scenes = generate_scenes(10, seed=5, style="hope")
    assert [(s.kind, s.level) for s in scenes] == list(S.HOPE_CELLS) * 2
    out = tmp_path / "hope.json"
    assert (
        main(["scenes", "--style", "hope", "--split", "test", "--n", "5", "--seed", "5", "--out", str(out)])
        == 0
    )
    doc = json.loads(out.read_text())
    assert doc["meta"]["style"] == "hope" and "--style hope" in doc["meta"]["command"]
    for a, b in zip(load_scenes(out), scenes[:5], strict=True):
        _assert_same_scene(a, b)


def test_shipped_hope_style_test_set_is_the_documented_command():
    doc = json.loads((DATA / "test_hope_style.json").read_text())
    assert doc["meta"]["command"] == "python -m drip_lite scenes --style hope --split test --n 200 --seed 4"
    scenes = load_scenes(DATA / "test_hope_style.json")
    cells = [(s.kind, s.level) for s in scenes]
    assert len(scenes) == 200 and all(cells.count(c) == 40 for c in S.HOPE_CELLS)
    for i in (0, 77, 199):
        again = generate_scene(*S.HOPE_CELLS[i % 5], np.random.default_rng([4, i]), style="hope")
        _assert_same_scene(again, scenes[i])
