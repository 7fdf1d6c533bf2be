"""Scenes from occupancy grids (drip_lite.grids; paper Sec. V, real-world case study): exact cell cover,
validation errors, frames and their transforms, the shipped grids and their witness plans."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon, box

from drip_lite.env import RUNNING, EnvConfig, ParkingCore, poses_hit
from drip_lite.grids import (
    PNG_FREE,
    PNG_OCCUPIED,
    PNG_UNKNOWN,
    GridCanvas,
    SlotSpec,
    grid_to_scene,
    level_of_slot,
    load_grid,
    merge_cells,
    occupancy_from_array,
    occupancy_from_image,
    replay_actions,
    save_grid,
)
from drip_lite.scenes import generate_scene, validate_scene
from drip_lite.vehicle import PAPER_SUV

GRIDS = Path(__file__).resolve().parent.parent / "data" / "grids"
SHIPPED = ("garage_bay", "garage_turnaround", "wall_protrusion")
RES = 0.1  # [m / cell]


def small_garage(rng: np.random.Generator | None = None) -> tuple[np.ndarray, SlotSpec, list[float]]:
    """A 20 m x 16 m bay scene drawn with GridCanvas: walls, two parked cars flush with the slot's sides,
    a pillar, speckle. Returns (occupied (H, W), slot, start)."""
    cv = GridCanvas(20.0, 16.0, RES)
    cv.box(0, 0, 20, 0.3)
    cv.box(0, 15.7, 20, 16)
    cv.box(0, 0, 0.3, 16)
    cv.rounded_rectangle(7.4, 2.9, 4.5, 1.86, math.pi / 2 + 0.02, 0.3)
    cv.rounded_rectangle(12.6, 2.9, 4.5, 1.86, -math.pi / 2, 0.3)
    cv.box(14.5, 5.0, 15.1, 5.6)
    slot = SlotSpec((10.0, 0.3 + 2.65), math.pi / 2, 2.8, 5.3)
    if rng is not None:
        cv.speckle(20, rng, keep_out=[SlotSpec(slot.centre, slot.mouth_heading, 4.0, 6.5).corners()])
    return cv.image < 128, slot, [4.0, 9.5, 0.0]


def cell_union(occupied: np.ndarray, resolution: float, to_frame) -> shapely.Geometry:
    """Union of the occupied cells' squares, each corner mapped by ``to_frame`` (grid-local metres in),
    built cell by cell from the image (independently of merge_cells)."""
    H = occupied.shape[0]
    r, c = np.nonzero(occupied)
    x0, y0 = c * resolution, (H - 1 - r) * resolution  # lower-left corners [m]
    x1, y1 = x0 + resolution, y0 + resolution
    corners = np.stack([np.stack(p, -1) for p in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))], axis=1)
    return shapely.union_all(shapely.polygons(to_frame(corners)))


def local_to_scene(grid):
    return lambda pts: grid.transform.points_to_scene(grid.local_to_map(pts))


# ------------------------------------------------------------------------------------------- exact cover


@pytest.mark.parametrize("method", ["cover", "runs"])
@pytest.mark.parametrize("seed", range(4))
def test_merged_rectangles_cover_exactly_the_occupied_cells(method, seed):
    rng = np.random.default_rng(seed)
    # blobs and noise: random boxes plus 3 % speckle on a 50 x 70 grid
    occ = rng.uniform(size=(50, 70)) < 0.03
    for _ in range(8):
        r, c = rng.integers(0, 45), rng.integers(0, 65)
        occ[r : r + rng.integers(1, 12), c : c + rng.integers(1, 15)] = True
    rects = merge_cells(occ, method)
    count = np.zeros(occ.shape, dtype=int)
    for r0, c0, r1, c1 in rects:
        assert 0 <= r0 < r1 <= occ.shape[0] and 0 <= c0 < c1 <= occ.shape[1]
        count[r0:r1, c0:c1] += 1
    assert np.array_equal(count > 0, occ)
    if method == "runs":  # a partition: no cell twice
        assert count.max() <= 1


def test_cover_needs_fewer_rectangles_than_the_row_run_partition_on_ragged_blobs():
    cv = GridCanvas(10, 10, RES)
    for k in range(4):
        cv.rounded_rectangle(2.5 + 5 * (k % 2), 2.5 + 5 * (k // 2), 4.5, 1.9, 0.3 * k + 0.01, 0.4)
    occ = cv.image < 128
    assert len(merge_cells(occ)) < len(merge_cells(occ, "runs"))


@pytest.mark.parametrize("origin_yaw, mouth", [(0.0, math.pi / 2), (0.0, math.pi), (0.6, 0.6 + math.pi / 2)])
def test_scene_obstacles_are_exactly_the_occupied_cells_by_shapely(origin_yaw, mouth):
    """Union of the scene's cell obstacles == union of the occupied cell squares (scene frame), to 1e-9 m^2;
    for the grid drawn rotated (origin yaw) too."""
    occ, slot, start = small_garage(np.random.default_rng(3))
    if mouth == math.pi:  # the same world turned by 90 deg in the image: slot mouth towards -x
        occ, slot, start = rotated_twin(occ, slot, start, 1)
    elif origin_yaw:
        rot = np.array(
            [[math.cos(origin_yaw), -math.sin(origin_yaw)], [math.sin(origin_yaw), math.cos(origin_yaw)]]
        )
        slot = SlotSpec(tuple(rot @ np.array(slot.centre)), mouth, slot.width, slot.depth)
        start = [*(rot @ np.array(start[:2])), start[2] + origin_yaw]
    grid = grid_to_scene(occ, RES, "bay", slot, start, origin=(0.0, 0.0, origin_yaw))
    cells = cell_union(occ, RES, local_to_scene(grid))
    obstacles = shapely.union_all([Polygon(q) for q in grid.scene.obstacles[: grid.n_cell_obstacles]])
    assert obstacles.symmetric_difference(cells).area <= 1e-9
    assert abs(obstacles.area - occ.sum() * RES**2) <= 1e-9
    assert validate_scene(grid.scene) == []


def test_shipped_grids_obstacles_cover_exactly_their_cells():
    for name in SHIPPED:
        grid = load_grid(GRIDS / f"{name}.json")
        count = np.zeros(grid.occupied.shape, dtype=int)
        for r0, c0, r1, c1 in grid.rects:
            count[r0:r1, c0:c1] += 1
        assert np.array_equal(count > 0, grid.occupied), name
        # the scene's obstacles are those rectangles, in the scene frame
        corners = grid.cell_corners_local()
        assert np.allclose(local_to_scene(grid)(corners), grid.scene.obstacles[: grid.n_cell_obstacles])


# ------------------------------------------------------------------------------------------- validation


def good_args():
    occ, slot, start = small_garage()
    return {"occupied": occ, "resolution": RES, "kind": "bay", "slot": slot, "start": start}


@pytest.mark.parametrize(
    "change, message",
    [
        ({"occupied": np.zeros((4, 5, 2), dtype=bool)}, r"has shape \(4, 5, 2\); expected a 2-D array"),
        ({"occupied": np.zeros(7, dtype=bool)}, r"has shape \(7,\); expected a 2-D array"),
        ({"occupied": np.zeros((0, 5), dtype=bool)}, r"expected a 2-D array .* at least one cell"),
        ({"occupied": np.zeros((160, 200))}, r"has dtype float64; expected bool .* or integers -1"),
        ({"occupied": np.full((160, 200), 255, dtype=np.uint8)}, r"cells outside -1\.\.100"),
        ({"resolution": 0.0}, r"resolution is 0\.0; expected a positive number of metres per cell"),
        ({"resolution": -0.1}, r"resolution is -0\.1; expected a positive number"),
        ({"resolution": float("nan")}, r"resolution is nan; expected a positive number"),
        ({"resolution": "0.1"}, r"resolution is '0\.1'; expected a positive number"),
        ({"kind": "diagonal"}, r"kind is 'diagonal'; expected one of bay, parallel"),
        ({"start": [1.0, 2.0]}, r"start is \[1\.0, 2\.0\]; expected a rear-axle pose"),
        (
            {"slot": SlotSpec((10.0, 2.95), math.pi / 2, 1.8, 5.3)},
            r"slot is 1\.8 m wide .* wider than 1\.86 m",
        ),
        ({"slot": SlotSpec((19.0, 2.95), math.pi / 2, 2.8, 5.3)}, r"slot .* reaches outside the map"),
        (
            {"slot": SlotSpec((9.0, 2.95), math.pi / 2, 2.8, 5.3)},
            r"slot .* overlaps \d+ occupied cells, e\.g\. row",
        ),
        (
            {"start": [8.0, 3.0, 0.0]},
            r"start pose \[8\.0, 3\.0, 0\.0\] \(map frame\) is in collision: .* touches",
        ),
        ({"start": [0.5, 9.5, math.pi]}, r"start pose .* footprint leaves the map"),
    ],
)
def test_invalid_grid_is_refused_with_a_message(change, message):
    args = {**good_args(), **change}
    with pytest.raises(ValueError, match=message):
        grid_to_scene(**args)


def test_start_touching_an_occupied_cell_counts_as_collision():
    """The env counts touching as collision (drip_lite.geometry), so a start whose front bumper lies on a
    cell's edge is refused."""
    args = good_args()
    occ = args["occupied"].copy()
    front = PAPER_SUV.length - PAPER_SUV.rear_overhang  # rear axle to front bumper [m]
    start = [12.0 - front, 9.55, 0.0]  # the front bumper on x = 12.0 m
    H = occ.shape[0]
    occ[H - 1 - 95, 120] = True  # the cell x 12.0 .. 12.1 m, y 9.5 .. 9.6 m
    with pytest.raises(ValueError, match="is in collision"):
        grid_to_scene(**{**args, "occupied": occ, "start": start})
    occ[H - 1 - 95, 120] = False
    occ[H - 1 - 95, 121] = True  # 0.1 m ahead of the bumper: free
    grid_to_scene(**{**args, "occupied": occ, "start": start})


def test_slot_may_touch_occupied_cells_on_its_edges():
    """Cars and walls flush with the slot's sides and back are allowed; only cells inside it are refused."""
    args = good_args()
    occ = args["occupied"].copy()
    slot = args["slot"]
    c_left = int(round((slot.centre[0] - slot.width / 2) / RES))  # first column inside the slot
    occ[:, c_left - 1] = False
    occ[occ.shape[0] - 30 : occ.shape[0] - 3, c_left - 1] = True  # a wall column ending on the slot's edge
    grid = grid_to_scene(**{**args, "occupied": occ})
    assert validate_scene(grid.scene) == []


def write_grid(tmp_path: Path, **changes) -> Path:
    """small_garage() saved as g.png + g.json, then ``changes`` applied to the JSON (None removes a field)."""
    occ, slot, start = small_garage()
    image = np.where(occ, PNG_OCCUPIED, PNG_FREE).astype(np.uint8)
    meta = {
        "image": "g.png",
        "resolution": RES,
        "kind": "bay",
        "slot": {
            "centre": list(slot.centre),
            "mouth_heading": 1.5708,
            "width": slot.width,
            "depth": slot.depth,
        },
        "start": start,
    }
    path = tmp_path / "g.json"
    save_grid(path, image, meta)
    doc = {**json.loads(path.read_text()), **changes}
    path.write_text(json.dumps({k: v for k, v in doc.items() if v is not None}))
    return path


@pytest.mark.parametrize(
    "change, message",
    [
        ({"resolution": -1}, r"resolution is -1\.0; expected a positive number"),
        ({"resolution": True}, r"resolution is True; expected a positive number"),
        ({"image": "missing.png"}, r"grid image .*missing\.png does not exist"),
        ({"start": None}, r"field 'start' is missing"),
        ({"resolutoin": 0.1}, r"unknown field\(s\) \['resolutoin'\]"),
        (
            {"slot": {"centre": [10, 3], "width": 2.8, "depth": 5.3}},
            r"field 'slot' is .* expected an object with",
        ),
        ({"unknown": "maybe"}, r"field 'unknown' is 'maybe'; expected 'occupied' or 'free'"),
        ({"negate": 1}, r"field 'negate' is 1; expected true or false"),
        ({"level": "extreme"}, r"level is 'extreme'; expected one of normal, medium, hard"),
    ],
)
def test_invalid_metadata_is_refused_with_a_message(tmp_path, change, message):
    path = write_grid(tmp_path, **change)
    with pytest.raises((ValueError, FileNotFoundError), match=message):
        load_grid(path)


def test_wrong_schema_version_and_suffix_are_refused(tmp_path):
    path = write_grid(tmp_path)
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "grid_schema_version": 2}))
    with pytest.raises(ValueError, match="'grid_schema_version' is 2; this drip_lite reads version 1"):
        load_grid(path)
    (tmp_path / "g.txt").write_text("x")
    path.write_text(json.dumps({**doc, "image": "g.txt"}))
    with pytest.raises(ValueError, match=r"suffix '\.txt'; expected \.png or \.npy"):
        load_grid(path)


def test_colour_image_of_wrong_shape_is_refused():
    with pytest.raises(ValueError, match=r"has shape \(3, 4, 2\); expected a 2-D grey image"):
        occupancy_from_image(np.zeros((3, 4, 2), dtype=np.float32))


# ------------------------------------------------------------------------------------------- formats


def test_png_grey_levels_follow_ros_map_server_thresholds():
    grey = np.array([[PNG_OCCUPIED, PNG_UNKNOWN, PNG_FREE, 100]], dtype=np.uint8) / 255.0  # as imread gives
    assert occupancy_from_image(grey).tolist() == [[True, True, False, True]]
    assert occupancy_from_image(grey, unknown="free").tolist() == [[True, False, False, False]]
    assert occupancy_from_image(1.0 - grey, negate=True).tolist() == [[True, True, False, True]]
    ints = np.array([[100, -1, 0, 61, 70, 10]], dtype=np.int8)  # nav_msgs/OccupancyGrid values
    assert occupancy_from_array(ints).tolist() == [[True, True, False, True, True, False]]
    assert occupancy_from_array(ints, unknown="free").tolist() == [[True, False, False, False, True, False]]


def test_png_and_npy_files_give_the_same_scene(tmp_path):
    png = load_grid(write_grid(tmp_path))
    np.save(tmp_path / "g.npy", np.where(png.occupied, 100, 0).astype(np.int8))
    doc = json.loads((tmp_path / "g.json").read_text())
    (tmp_path / "h.json").write_text(json.dumps({**doc, "image": "g.npy"}))
    npy = load_grid(tmp_path / "h.json")
    assert np.array_equal(png.occupied, npy.occupied)
    assert np.array_equal(png.scene.obstacles, npy.scene.obstacles)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "g.json",
        "g.npy",
        "g.png",
        "h.json",
    ]  # no temp files


def test_mouth_heading_written_to_four_decimals_still_gives_an_axis_aligned_map(tmp_path):
    grid = load_grid(write_grid(tmp_path))  # mouth_heading 1.5708, not pi/2
    assert grid.n_cell_obstacles == len(grid.scene.obstacles)  # no border walls
    x0, y0, x1, y1 = grid.scene.bounds
    assert (x0, y0, x1, y1) == pytest.approx((-10.0, -0.3, 10.0, 15.7), abs=1e-12)


def test_level_follows_the_slot_narrowness_of_scenes_levels():
    W = PAPER_SUV.width
    assert [level_of_slot("bay", W + e) for e in (0.3, 0.6, 1.0, 2.0)] == [
        "hard",
        "medium",
        "normal",
        "normal",
    ]
    L = PAPER_SUV.length
    assert [level_of_slot("parallel", L + e) for e in (1.1, 1.4, 1.7)] == ["hard", "medium", "normal"]


# ------------------------------------------------------------------------------------------- frames


def test_transform_puts_the_slot_mouth_on_plus_y_and_maps_poses_back():
    occ, slot, start = small_garage()
    width = occ.shape[1] * RES  # [m]
    occ = np.rot90(occ, k=-1)  # the world turned by -90 deg: the slot's mouth faces +x in the map
    turn = lambda p: np.array([p[1], width - p[0]])  # noqa: E731
    slot = SlotSpec(tuple(turn(slot.centre)), 0.0, slot.width, slot.depth)
    start = [*turn(start[:2]), start[2] - math.pi / 2]
    grid = grid_to_scene(occ, RES, "bay", slot, start)
    t = grid.transform
    assert t.rotation == pytest.approx(math.pi / 2)
    assert np.allclose(t.poses_to_map(grid.scene.start), start)
    goal_map = t.poses_to_map(grid.scene.goal)
    assert goal_map[2] == pytest.approx(0.0, abs=1e-12)  # reversed in: the car faces the mouth (+x)
    centre = PAPER_SUV.centres(goal_map)
    assert np.allclose(centre, slot.centre)  # the goal centres the car on the slot
    poses = np.random.default_rng(0).uniform(-10, 10, size=(20, 3))
    assert np.allclose(t.poses_to_scene(t.poses_to_map(poses))[:, :2], poses[:, :2])
    assert np.allclose(np.cos(t.poses_to_scene(t.poses_to_map(poses))[:, 2] - poses[:, 2]), 1.0)


def test_grid_at_an_angle_gets_border_walls_and_leaving_it_is_a_collision():
    cv = GridCanvas(20.0, 16.0, RES)  # an open map: a pillar, no walls
    cv.box(3.7, 3.7, 4.3, 4.3)
    a = 0.5  # [rad] the slot turned against the grid's axes
    slot = SlotSpec((10.0, 5.0), math.pi / 2 + a, 2.8, 5.3)
    grid = grid_to_scene(cv.image < 128, RES, "bay", slot, [9.0, 11.0, a])
    assert len(grid.scene.obstacles) == grid.n_cell_obstacles + 4
    assert validate_scene(grid.scene) == []
    walls = shapely.union_all([Polygon(q) for q in grid.scene.obstacles[grid.n_cell_obstacles :]])
    x0, y0, x1, y1 = grid.scene.bounds
    grid_rect = Polygon(local_to_scene(grid)(np.array([[0, 0], [20, 0], [20, 16], [0, 16]], dtype=float)))
    assert box(x0, y0, x1, y1).difference(grid_rect).difference(walls).area < 1e-9  # outside covered
    assert walls.intersection(grid_rect).area < 1e-9  # and nothing inside the grid
    # driving straight on leaves the grid: a collision with a border wall, not out_of_bounds
    info, traj = replay_actions(grid.scene, np.tile([1.0, 0.0], (50, 1)), analytic_expansion=False)
    assert info["termination"] == "collision"
    last = grid.transform.poses_to_map(traj[-1])
    foot = grid.map_to_local(PAPER_SUV.footprint(last))
    assert foot.max() >= 16.0 - 1e-6 or foot[:, 0].max() >= 20.0 - 1e-6  # it stopped at the grid's edge


def rotated_twin(occ, slot, start, k):
    """The same world with its image turned by k quarter turns counter-clockwise."""
    H, W = occ.shape
    p = np.array(slot.centre)
    heading, pose = slot.mouth_heading, np.array(start, dtype=float)
    for _ in range(k % 4):  # one quarter turn of the image: map point (x, y) -> (H_now * RES - y, x)
        turn = lambda q, h=H: np.array([h * RES - q[1], q[0]])  # noqa: E731
        p, pose = turn(p), np.array([*turn(pose[:2]), pose[2] + math.pi / 2])
        heading += math.pi / 2
        H, W = W, H
    return np.rot90(occ, k=k), SlotSpec(tuple(p), heading, slot.width, slot.depth), pose.tolist()


@pytest.mark.parametrize("k", [1, 2, 3])
def test_rotated_map_gives_the_same_episode_as_its_unrotated_twin(k):
    occ, slot, start = small_garage(np.random.default_rng(1))
    base = grid_to_scene(occ, RES, "bay", slot, start)
    occ_k, slot_k, start_k = rotated_twin(occ, slot, start, k)
    twin = grid_to_scene(occ_k, RES, "bay", slot_k, start_k)
    assert np.allclose(twin.scene.start, base.scene.start) and np.allclose(
        twin.scene.bounds, base.scene.bounds
    )
    actions = np.random.default_rng(k).uniform(-1, 1, size=(50, 2))
    for expansion in (False, True):
        a, traj_a = replay_actions(base.scene, actions, analytic_expansion=expansion)
        b, traj_b = replay_actions(twin.scene, actions, analytic_expansion=expansion)
        assert a["termination"] == b["termination"] and a["steps"] == b["steps"]
        assert np.allclose(traj_a, traj_b, atol=1e-9)


def test_rotated_shipped_grid_parks_with_the_same_witness():
    grid = load_grid(GRIDS / "garage_bay.json")
    w = grid.meta["witness"]
    occ, slot, start = rotated_twin(
        grid.occupied, grid.slot, grid.transform.poses_to_map(grid.scene.start), 1
    )
    twin = grid_to_scene(occ, grid.resolution, "bay", slot, start)
    info, traj = replay_actions(twin.scene, np.array(w["actions"]))
    base, _ = replay_actions(grid.scene, np.array(w["actions"]))
    assert info["success"] and info["steps"] == base["steps"]  # the twin parks as the unrotated grid does
    _assert_clear_by_shapely(twin.scene, traj)


def _assert_clear_by_shapely(scene, traj):
    """Every replayed pose's footprint is clear of every obstacle (shapely) and the last one is parked in the
    slot."""
    obstacles = shapely.union_all([shapely.Polygon(q) for q in scene.obstacles])
    for pose in traj:
        assert not shapely.Polygon(PAPER_SUV.footprint(pose[None])[0]).intersects(obstacles), pose
    slot = shapely.Polygon(scene.slot).buffer(1e-6)
    assert slot.contains(shapely.Polygon(PAPER_SUV.footprint(traj[-1:])[0]))


@pytest.mark.parametrize("yaw", [0.6, -2.0])
def test_grid_drawn_at_any_angle_parks_with_the_same_witness_and_draws_back_turned(yaw):
    """The same image with its map frame turned by ``yaw`` (origin yaw, slot and start turned with it):
    the scene is the unturned one, the witness parks in the same steps, and its trajectory mapped back to
    the map frame is the unturned one turned by ``yaw``."""
    grid = load_grid(GRIDS / "garage_bay.json")
    actions = np.array(grid.meta["witness"]["actions"])
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    s = grid.slot
    slot = SlotSpec(tuple(rot @ np.array(s.centre)), s.mouth_heading + yaw, s.width, s.depth)
    start = grid.meta["start"]
    start = [*(rot @ np.array(start[:2])), start[2] + yaw]
    twin = grid_to_scene(grid.occupied, grid.resolution, "bay", slot, start, origin=(0.0, 0.0, yaw))
    assert twin.n_cell_obstacles == len(twin.scene.obstacles) == len(grid.scene.obstacles)
    assert np.allclose(twin.scene.obstacles, grid.scene.obstacles, atol=1e-9)
    base, traj = replay_actions(grid.scene, actions)
    info, traj_twin = replay_actions(twin.scene, actions)
    assert base["success"] and info["success"] and info["steps"] == base["steps"]
    back = twin.transform.poses_to_map(traj_twin)[:, :2]
    assert np.allclose(back, grid.transform.poses_to_map(traj)[:, :2] @ rot.T, atol=1e-6)


# ------------------------------------------------------------------------------------------- shipped grids


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_grid_is_feasible_its_witness_parks(name):
    grid = load_grid(GRIDS / f"{name}.json")
    w = grid.meta["witness"]
    assert w["success"]
    info, traj = replay_actions(grid.scene, np.array(w["actions"]))
    assert info["success"] and info["steps"] <= 50
    _assert_clear_by_shapely(grid.scene, traj)
    # the length the env measured is the arc length of the replayed rear-axle path (>= its chords)
    chords = np.hypot(*np.diff(traj[:, :2], axis=0).T).sum()
    assert info["path_length"] >= chords - 1e-6
    assert grid.meta["synthetic"] and grid.occupied.shape[0] * grid.occupied.shape[1] >= 150 * 150


def test_shipped_grid_images_are_compact_grey_pngs():
    import matplotlib.image

    for name in SHIPPED:
        png = GRIDS / f"{name}.png"
        assert png.stat().st_size < 20_000
        a = matplotlib.image.imread(png)
        assert a.ndim == 2  # 8-bit grey
        assert set(np.unique(np.round(a * 255).astype(int))) <= {PNG_OCCUPIED, PNG_UNKNOWN, PNG_FREE}


def test_drawing_puts_scene_results_back_in_the_map_frame():
    import matplotlib

    matplotlib.use("Agg")
    from drip_lite.grids import draw_grid, map_frame_scene

    grid = load_grid(GRIDS / "wall_protrusion.json")  # mouth +x, origin (-6, -12): a turned, shifted frame
    back = map_frame_scene(grid)
    assert np.allclose(back.obstacles, grid.local_to_map(grid.cell_corners_local()))
    assert np.allclose(back.start, grid.meta["start"])
    info, traj = replay_actions(grid.scene, np.array(grid.meta["witness"]["actions"]))
    ax = draw_grid(grid, [traj], [info["success"]])
    line = ax.lines[-1].get_xydata()
    assert np.allclose(line, grid.transform.poses_to_map(traj)[:, :2])
    assert np.allclose(line[0], grid.meta["start"][:2])


# ------------------------------------------------------------------------------------------- culling


def run_core(scenes, config, n_envs=48, n_steps=40, seed=0):
    """Seeded episodes in one ParkingCore (expansion on): every row starts on a random scene at a random
    collision-free pose of it, drives uniform random actions and restarts when its episode ends. Returns
    per step the observation, reward, status, pose and steps of every row, and the core."""
    rng = np.random.default_rng(seed)
    core = ParkingCore(scenes, n_envs, config=config)
    probe = ParkingCore(scenes, 1, config=EnvConfig(obstacle_window=None))

    def restart(rows):
        picks = rng.integers(0, len(scenes), len(rows))
        core.reset(rows, picks)
        for row, k in zip(rows.tolist(), picks.tolist(), strict=True):
            x0, y0, x1, y1 = probe.scene_bounds[k]
            while True:  # a free pose anywhere on the map, so the windows sit everywhere
                pose = np.array([[rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)]])
                obstacles, mask = probe.scene_obstacles[[k]], probe.scene_mask[[k]]
                if not poses_hit(pose[None], PAPER_SUV, obstacles, mask, margin=0.2)[0, 0]:
                    break
            core.pose[row] = pose[0]

    restart(np.arange(n_envs))
    record = []
    for _ in range(n_steps):
        obs = core.observe()
        reward, _, _ = core.step(rng.uniform(-1, 1, (n_envs, 2)))
        record.append(
            (obs["bev"], obs["lidar"], reward, core.status.copy(), core.pose.copy(), core.steps.copy())
        )
        ended = np.flatnonzero(core.status != RUNNING)
        if ended.size:
            restart(ended)
    return record, core


@pytest.mark.parametrize("slack", [0.3, 2.5])
def test_obstacle_window_gives_the_same_episodes_as_every_obstacle(slack):
    """EnvConfig.obstacle_window culls per row; observations (BEV, lidar), collisions, expansions and
    rewards are bit for bit those of the env that tests every obstacle, on a grid scene and on generated
    ones (the window forced on for them), rows switching scenes on restart."""
    grid = load_grid(GRIDS / "garage_bay.json")
    rng = np.random.default_rng([5, 0])
    scenes = [grid.scene, generate_scene("bay", "medium", rng), generate_scene("parallel", "hard", rng)]
    culled, core = run_core(
        scenes, EnvConfig(obstacle_window=slack, window_min_obstacles=0, window_max_cover=np.inf)
    )
    full, reference = run_core(scenes, EnvConfig(obstacle_window=None))
    assert core._win_centre is not None and reference._win_centre is None
    assert core._win_mask.sum(1).max() < grid.n_cell_obstacles  # the windows did drop obstacles
    statuses = np.concatenate([step[3] for step in full])
    assert {2, 1} <= set(statuses.tolist())  # collisions and successes (expansion) both happened
    for a, b in zip(culled, full, strict=True):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)


def test_numba_kernels_give_the_numpy_programs_episodes_on_a_grid_scene():
    """On a grid scene (80 pieces, more than a generated scene's ~20, where cast_lidar, the BEV and the
    per-row obstacle copies take their big-map paths) the compiled kernels give bit for bit the episodes
    of the numpy array programs: observations, rewards, statuses, poses, rows switching between the grid
    and a generated scene on restart."""
    grid = load_grid(GRIDS / "garage_turnaround.json")
    scenes = [grid.scene, generate_scene("bay", "medium", np.random.default_rng([5, 0]))]
    compiled, core = run_core(scenes, EnvConfig(), n_envs=24, n_steps=30)
    reference, _ = run_core(scenes, EnvConfig(geometry_kernel="numpy"), n_envs=24, n_steps=30)
    assert core._win_centre is None and grid.n_cell_obstacles > 64
    assert len(set(core.scene.tolist())) == 2  # both scenes in the batch at the end
    for a, b in zip(compiled, reference, strict=True):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)


def test_grid_case_study_counts_every_run_and_is_reused_while_current(tmp_path):
    from drip_lite.results import load_or_evaluate_grids

    files = [GRIDS / "garage_bay.json", GRIDS / "wall_protrusion.json"]
    policies = {"random": "random", "stand still": "expansion_only"}
    path = tmp_path / "grids.json"
    doc = load_or_evaluate_grids(path, policies, files, runs=2, seed=0, keep_trajectories=1)
    assert set(doc["results"]) == {"garage_bay", "wall_protrusion"}
    for rows in doc["results"].values():
        for row in rows.values():
            assert row["runs"] == 2 and sum(row["terminations"].values()) == 2
            assert row["success"] == sum(row["per_run"]["success"])
            assert row["steps"] == pytest.approx(np.mean(row["per_run"]["steps"]))
            assert len(row["trajectories"]) == 1
    # the car standing still parks only by the expansion from its start; the start is the map-frame one
    grid = load_grid(files[0])
    assert np.allclose(
        doc["results"]["garage_bay"]["stand still"]["trajectories"][0][0], grid.meta["start"], atol=1e-3
    )
    stamp = path.stat().st_mtime_ns
    assert load_or_evaluate_grids(path, policies, files, runs=2, seed=0) == doc  # current: read back
    assert path.stat().st_mtime_ns == stamp
    again = load_or_evaluate_grids(path, policies, files, runs=1, seed=0, keep_trajectories=1)
    assert again["runs"] == 1 and json.loads(path.read_text()) == again


def test_obstacle_window_applies_only_to_big_maps_with_many_obstacles():
    small = load_grid(GRIDS / "garage_bay.json").scene  # 17.7 m x 28 m: the window would keep most of it
    generated = generate_scene("bay", "medium", np.random.default_rng([5, 0]))
    # as many pieces as a grid, on a 60 m x 41 m map
    big = replace(generated, obstacles=np.concatenate([generated.obstacles] * 3))
    big = replace(big, bounds=np.array([-30.0, -1.0, 30.0, 40.0]))
    assert ParkingCore([small], 2)._win_centre is None
    assert ParkingCore([generated], 2)._win_centre is None
    assert ParkingCore([big], 2)._win_centre is not None
    assert ParkingCore([big], 2, config=EnvConfig(obstacle_window=None))._win_centre is None
    with pytest.raises(ValueError, match="obstacle_window is -1.0; expected None or a distance"):
        ParkingCore([big], 2, config=EnvConfig(obstacle_window=-1.0))


def test_a_truncated_png_or_a_text_file_named_png_is_refused_with_a_message(tmp_path):
    path = write_grid(tmp_path)
    doc = json.loads(path.read_text())
    png = (Path(__file__).resolve().parent.parent / "data/grids/garage_bay.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(png[:300])
    (tmp_path / "text.png").write_text("not a picture")
    for name in ("cut.png", "text.png"):
        path.write_text(json.dumps({**doc, "image": name}))
        with pytest.raises(ValueError, match=f"grid image .*{name}: not a readable PNG file"):
            load_grid(path)


def test_a_deeply_nested_grid_file_is_refused_with_a_message(tmp_path):
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="nested too deeply"):
        load_grid(tmp_path / "deep.json")
