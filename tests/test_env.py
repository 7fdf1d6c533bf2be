"""The parking env (Sec. III-A, V-A): gymnasium API, determinism, refusals, a batched fuzz run, and the
analytic expansion against an independent Reeds-Shepp + shapely reference."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import shapely
from gymnasium.utils.env_checker import check_env
from shapely.geometry import Polygon, box

import drip_lite  # noqa: F401  (registers the env)
from drip_lite import reeds_shepp
from drip_lite.env import (
    COLLISION,
    RUNNING,
    SUCCESS,
    TERMINATIONS,
    EnvConfig,
    ParkingCore,
    ParkingEnv,
    chunk_counts,
    footprints_hit,
    gear_changes_of,
    make_vector_env,
    rs_candidates,
    sample_paths,
)
from drip_lite.scenes import generate_scenes
from drip_lite.vehicle import PAPER_SUV


@pytest.fixture(scope="module")
def scenes():
    return generate_scenes(24, seed=123)


def test_check_env_passes(scenes):
    env = gymnasium.make("drip_lite/Parking-v0", scenes=scenes)
    check_env(env.unwrapped, skip_render_check=True)


def test_observation_matches_its_space_and_sizes(scenes):
    env = ParkingEnv(scenes=scenes)
    obs, _ = env.reset(seed=0)
    assert obs["bev"].shape == (32, 32) and obs["lidar"].shape == (36,) and obs["target"].shape == (6,)
    assert all(v.dtype == np.float32 for v in obs.values())
    assert set(np.unique(obs["bev"])) <= {0.0, 1.0}
    assert env.observation_space.contains(obs)
    # target: the goal in the ego frame reproduces the world goal
    pose, goal = env.core.pose[0], env.core.scene_goal[env.core.scene[0]]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = obs["target"][:2]
    np.testing.assert_allclose([pose[0] + c * dx - s * dy, pose[1] + s * dx + c * dy], goal[:2], atol=1e-4)


def _rollout(env, seed, n=60):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs["lidar"].copy()]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2))
        out.append(np.r_[obs["lidar"], obs["target"], r])
        if term or trunc:
            obs, _ = env.reset()
    return np.concatenate(out)


def test_same_seed_same_rollout(scenes):
    a = _rollout(ParkingEnv(scenes=scenes), seed=5)
    b = _rollout(ParkingEnv(scenes=scenes), seed=5)
    c = _rollout(ParkingEnv(scenes=scenes), seed=6)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_vector_env_same_seed_same_rollout(scenes):
    def run(seed):
        env = make_vector_env(8, scenes=scenes, seed=seed)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        rewards = [env.step(rng.uniform(-1, 1, (8, 2)))[1] for _ in range(30)]
        return np.array(rewards)

    np.testing.assert_array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2)), "the seed picks the scenes"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_refused_with_a_message(scenes, bad):
    env = ParkingEnv(scenes=scenes)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or infinity"):
        env.step(np.array([0.5, bad]))
    venv = make_vector_env(4, scenes=scenes, seed=0)
    venv.reset(seed=0)
    actions = np.zeros((4, 2))
    actions[2, 0] = bad
    with pytest.raises(ValueError, match="NaN or infinity"):
        venv.step(actions)


def test_out_of_range_action_is_clipped(scenes):
    a, b = (
        ParkingEnv(scenes=scenes, analytic_expansion=False),
        ParkingEnv(scenes=scenes, analytic_expansion=False),
    )
    a.reset(seed=1)
    b.reset(seed=1)
    oa = a.step(np.array([7.0, -3.0]))[0]
    ob = b.step(np.array([1.0, -1.0]))[0]
    np.testing.assert_array_equal(oa["target"], ob["target"])
    assert a.core.path_length[0] == pytest.approx(EnvConfig().max_step_length)


def test_standing_still_times_out_after_max_steps(scenes):
    env = ParkingEnv(scenes=scenes, analytic_expansion=False, max_steps=50)
    env.reset(seed=0)
    for t in range(50):  # noqa: B007 (t is checked after the loop)
        _, _, term, trunc, info = env.step(np.zeros(2))
        assert not term
        if trunc:
            break
    assert t == 49 and info["termination"] == "timeout" and info["steps"] == 50 and not info["success"]


def test_fuzz_random_steps_batched(scenes):
    """>= 20,000 random steps over random scenes: no exception, finite observations, no episode past 50
    steps, and a car that overlaps an obstacle (shapely's verdict) has always ended as a collision."""
    n_envs, n_steps = 256, 80  # 20,480 env steps
    env = make_vector_env(n_envs, scenes=scenes, seed=42)
    obs, _ = env.reset(seed=42)
    rng = np.random.default_rng(42)
    core = env.core
    obstacle_union = [shapely.union_all([Polygon(q) for q in s.obstacles]) for s in scenes]
    episodes, checked = 0, 0
    for _ in range(n_steps):
        actions = rng.uniform(-1.2, 1.2, size=(n_envs, 2))
        obs, reward, term, trunc, infos = env.step(actions)
        assert all(np.isfinite(v).all() for v in obs.values()) and np.isfinite(reward).all()
        done = term | trunc
        pose = np.where(done[:, None], infos.get("final_pose", core.pose), core.pose)
        scene = np.where(done, infos.get("scene_index", core.scene), core.scene)
        assert (core.steps <= 50).all()
        term_name = infos.get("termination", np.full(n_envs, "", dtype=object))
        for i in range(n_envs):
            s = scenes[int(scene[i])]
            fp = Polygon(PAPER_SUV.footprint(pose[i]))
            overlaps = fp.intersects(obstacle_union[int(scene[i])])
            outside = not box(*s.bounds).contains(fp)
            if overlaps or outside:
                assert done[i] and term_name[i] in ("collision", "out_of_bounds"), (i, term_name[i])
            checked += 1
        if done.any():
            episodes += int(done.sum())
            assert (infos["steps"][done] <= 50).all()
            assert set(infos["termination"][done]) <= set(TERMINATIONS[1:])
            assert all(np.isfinite(v[done]).all() for v in infos["final_obs"].values())
    assert checked == n_envs * n_steps >= 20_000
    assert episodes > 200


def test_footprints_hit_agrees_with_shapely():
    rng = np.random.default_rng(0)
    n = 3000
    poses = np.c_[rng.uniform(-4, 4, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    fp = PAPER_SUV.footprint(poses)[:, None]
    centres = rng.uniform(-5, 5, (n, 3, 2))
    sizes = rng.uniform(0.1, 2.0, (n, 3, 2))
    yaw = rng.uniform(-np.pi, np.pi, (n, 3))
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * 0.5
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    lx, ly = local[:, 0] * sizes[..., :1], local[:, 1] * sizes[..., 1:]
    quads = np.stack([centres[..., :1] + c * lx - s * ly, centres[..., 1:] + s * lx + c * ly], -1)
    mask = rng.uniform(size=(n, 3)) < 0.8
    got = footprints_hit(fp, quads, mask)[:, 0]
    ref = np.array(
        [
            any(Polygon(fp[i, 0]).intersects(Polygon(quads[i, m])) for m in range(3) if mask[i, m])
            for i in range(n)
        ]
    )
    assert got.sum() > 300 and (~got).sum() > 300
    np.testing.assert_array_equal(got, ref)


def test_batched_rs_sampling_matches_reeds_shepp_module():
    rng = np.random.default_rng(1)
    radius = PAPER_SUV.min_turning_radius
    start = np.c_[rng.uniform(-8, 8, (50, 2)), rng.uniform(-np.pi, np.pi, 50)]
    goal = np.c_[rng.uniform(-8, 8, (50, 2)), rng.uniform(-np.pi, np.pi, 50)]
    segs, kinds, valid = rs_candidates(start, goal, radius)
    for i in range(50):
        paths = reeds_shepp.all_paths(start[i], goal[i], radius)
        lengths = np.sort(np.abs(segs[i][valid[i]]).sum(-1))
        assert lengths[0] == pytest.approx(paths[0].length, rel=1e-9)
        j = int(np.flatnonzero(valid[i])[np.argmin(np.abs(segs[i][valid[i]]).sum(-1))])
        poses = sample_paths(start[i : i + 1], segs[i : i + 1, j], kinds[j][None], radius, 0.1)[0]
        np.testing.assert_allclose(poses[-1, :2], goal[i, :2], atol=1e-6)
        assert np.max(np.hypot(*np.diff(np.r_[start[i : i + 1], poses][:, :2], axis=0).T)) <= 0.1 + 1e-9
        assert (
            gear_changes_of(segs[i, j])
            == reeds_shepp.Path(
                tuple(
                    (reeds_shepp.KINDS[k], s * 1.0)
                    for k, s in zip(kinds[j], segs[i, j], strict=True)
                    if abs(s) > 1e-9
                ),
                radius,
            ).gear_changes
        )
    assert chunk_counts(np.array([1.0, 1.0, -0.2, 0.0, 0.0]), 1.25) == 3  # 2.0 m forward -> 2 chunks, then 1


def _sweep_clearance(scene, start, path, spacing=0.01):
    """Clearance [m] of the car's sweep along ``path`` from ``start`` (shapely, samples ``spacing`` m of
    rear-axle arc apart, at most 1.5 cm of corner travel): the smallest distance to an obstacle or to the
    map edge, or -1 when the car overlaps an obstacle or leaves the map somewhere along the path."""
    poses = reeds_shepp.sample(path, start, spacing)
    feet = shapely.polygons(PAPER_SUV.footprint(poses))
    obstacles, inner = _scene_shapes(scene)
    if shapely.intersects(feet, obstacles).any() or not shapely.within(feet, inner).all():
        return -1.0
    return float(min(shapely.distance(feet, obstacles).min(), shapely.distance(feet, inner.exterior).min()))


_SHAPES: dict[int, tuple] = {}


def _scene_shapes(scene):
    """Prepared shapely union of a scene's obstacles and its map rectangle (cached per scene)."""
    if id(scene) not in _SHAPES:
        obstacles = shapely.union_all([Polygon(q) for q in scene.obstacles])
        shapely.prepare(obstacles)
        _SHAPES[id(scene)] = (obstacles, box(*scene.bounds), scene)  # keep scene alive: ids stay unique
    return _SHAPES[id(scene)][:2]


def _reference_candidates(scene, pose, steps_left, config):
    """Independent list of the candidates the expansion must try: RS paths from the reeds_shepp module in
    length order (the 2 shortest and all within 1.6x, at most 8), those fitting in the step budget."""
    paths = reeds_shepp.all_paths(pose, scene.goal, PAPER_SUV.min_turning_radius)
    out = []
    for rank, path in enumerate(paths[: config.expansion_max_paths]):
        if (
            rank >= config.expansion_min_paths
            and path.length > config.expansion_length_ratio * paths[0].length
        ):
            break
        segs = np.zeros(5)
        segs[: len(path.segments)] = [s for _, s in path.segments]
        if chunk_counts(segs, config.max_step_length) <= steps_left:
            out.append(path)
    return out


def test_expansion_drives_only_collision_free_paths_and_misses_none_with_room_to_spare():
    """Soundness, without slack: every path the expansion drives keeps the car clear of obstacles and
    inside the map along its whole sweep (shapely, 5 mm samples). Completeness up to the documented
    conservatism: where it finds nothing, no candidate path keeps more than 1.5 cm of clearance (its last
    check inflates the car by 1 cm)."""
    scenes = [s for s in generate_scenes(12, seed=77) if s.level != "hard"][:6]
    rng = np.random.default_rng(3)
    config = EnvConfig()
    driven, refused, checked = 0, 0, 0
    for k, scene in enumerate(scenes):
        # candidate poses: around the slot mouth, collision-free
        # half of them roughly lined up for a reverse park-in, so that free paths are common
        lined_up = rng.uniform(size=300) < 0.5
        gx = np.where(lined_up, scene.goal[0] + rng.uniform(-3, 3, 300), rng.uniform(-6, 6, 300))
        gy = scene.slot[:, 1].max() + rng.uniform(0.5, 4.0, 300)
        th = np.where(lined_up, scene.goal[2] + rng.uniform(-0.7, 0.7, 300), rng.uniform(-np.pi, np.pi, 300))
        poses = np.c_[gx, gy, th]
        core = ParkingCore([scene], len(poses), PAPER_SUV, config)
        core.reset(np.arange(len(poses)), np.zeros(len(poses), dtype=int))
        fp = PAPER_SUV.footprint(poses)[:, None]
        free = ~footprints_hit(fp, core.scene_obstacles[core.scene], core.scene_mask[core.scene])[:, 0]
        free &= (fp[:, 0, :, 0].min(-1) > scene.bounds[0]) & (fp[:, 0, :, 0].max(-1) < scene.bounds[2])
        free &= (fp[:, 0, :, 1].min(-1) > scene.bounds[1]) & (fp[:, 0, :, 1].max(-1) < scene.bounds[3])
        rows = np.flatnonzero(free)[:40]
        core.pose[rows] = poses[rows]
        core.steps[rows] = rng.integers(0, 45, rows.size)
        steps_before = core.steps[rows].copy()
        choice = core.expand(rows)
        for r, ch, before in zip(rows, choice, steps_before, strict=True):
            checked += 1
            if ch >= 0:
                driven += 1
                np.testing.assert_allclose(core.pose[r], scene.goal, atol=1e-6)
                assert core.steps[r] <= config.max_steps
                start, segs, kinds = core.expansion_paths[int(r)]
                np.testing.assert_array_equal(start, poses[r])
                path = reeds_shepp.Path(
                    tuple(
                        (reeds_shepp.KINDS[int(kd)], float(sg))
                        for sg, kd in zip(segs, kinds, strict=True)
                        if abs(sg) > 1e-12
                    ),
                    PAPER_SUV.min_turning_radius,
                )
                gap = _sweep_clearance(scene, poses[r], path)
                assert gap > 0, (k, r, gap)  # not even a graze
            else:
                refused += 1
                best = max(
                    (
                        _sweep_clearance(scene, poses[r], p)
                        for p in _reference_candidates(scene, poses[r], config.max_steps - before, config)
                    ),
                    default=-np.inf,
                )
                # a path with room to spare must not be missed: the deciding check inflates the car by
                # half its last spacing (0.01 m); 0.005 m more covers this reference's own 1 cm sampling
                slack = EnvConfig().expansion_check_steps[-1] / 2 + 0.005
                assert best < slack, (k, r, best)
    assert checked >= 150 and driven >= 10 and refused >= 10, (checked, driven, refused)


def test_step_collision_is_checked_along_the_arc_not_only_at_its_end(scenes):
    """A thin post that the outer front corner sweeps through in mid-step, outside the start and end
    footprints, must end the step as a collision (sub-poses keep every footprint point within 0.1 m)."""
    from drip_lite.vehicle import arc_poses

    scene = scenes[0]
    car = PAPER_SUV
    start = np.array([0.0, 20.0, 0.0])  # far from the scene's obstacles; the map is widened below
    steer = car.max_steer  # full lock left: the front right corner swings out the most
    sweep = arc_poses(start[None], np.array([1.25]), np.array([steer]), car, 400)[0]  # (400, 3)
    mid = sweep[199]
    corner = car.footprint(mid)[1]  # front right corner at mid-step
    centre = np.array([mid[0], mid[1] + car.min_turning_radius])  # turning centre (left turn)
    inward = (centre - corner) / np.linalg.norm(centre - corner)
    post_xy = corner + 0.02 * inward  # 2 cm inside the corner's arc
    post = np.array(
        [post_xy + d for d in ([-0.005, -0.005], [0.005, -0.005], [0.005, 0.005], [-0.005, 0.005])]
    )
    end = sweep[-1]
    assert not Polygon(car.footprint(start)).intersects(Polygon(post))
    assert not Polygon(car.footprint(end)).intersects(Polygon(post))
    assert Polygon(car.footprint(mid)).intersects(Polygon(post))

    def step_into_post(config):
        core = ParkingCore([scene], 1, car, config, analytic_expansion=False)
        core.scene_obstacles[0, 0] = post
        core.scene_mask[0] = False
        core.scene_mask[0, 0] = True
        core.scene_bounds[0] = (-100.0, -100.0, 100.0, 100.0)
        core.reset(np.array([0]), np.array([0]))
        core.pose[0] = start
        core.step(np.array([[1.0, 1.0]]))
        return core.status[0], core.pose[0]

    status, pose = step_into_post(EnvConfig())
    assert status == COLLISION
    assert pose[0] < end[0]  # the car stopped before the end of the arc
    # the same step checked only at its end would pass through the post: the sub-poses matter
    status_end_only, _ = step_into_post(EnvConfig(substep_travel=10.0))
    assert status_end_only != COLLISION


def test_success_needs_the_whole_car_inside_the_slot(scenes):
    """Within the pose tolerance but with a side of the car over the slot's edge is not parked."""
    scene = min((s for s in scenes if s.kind == "bay"), key=lambda s: np.ptp(s.slot[:, 0]))
    margin = (np.ptp(scene.slot[:, 0]) - PAPER_SUV.width) / 2  # free space beside the car [m]
    assert margin + 0.03 <= EnvConfig().success_position_tol
    results = {}
    for offset in (margin - 0.03, margin + 0.03):
        core = ParkingCore([scene], 1, PAPER_SUV, EnvConfig(), analytic_expansion=False)
        core.reset(np.array([0]), np.array([0]))
        core.pose[0] = scene.goal + np.array([offset, 0.0, 0.0])  # bays: sideways is along x
        core.step(np.array([[0.0, 0.0]]))
        results[offset] = core.status[0]
    assert results[margin - 0.03] == SUCCESS
    assert results[margin + 0.03] != SUCCESS
    # in one batch each row is judged by its own corners: the car over the edge does not spoil its neighbour
    core = ParkingCore([scene], 2, PAPER_SUV, EnvConfig(), analytic_expansion=False)
    core.reset(np.arange(2), np.zeros(2, dtype=np.int64))
    core.pose[:] = scene.goal + np.array([[margin - 0.03, 0.0, 0.0], [margin + 0.03, 0.0, 0.0]])
    core.step(np.zeros((2, 2)))
    assert core.status.tolist() == [SUCCESS, RUNNING]


def test_max_steps_of_a_config_is_kept_unless_given(scenes):
    assert ParkingEnv(scenes=scenes, config=EnvConfig(max_steps=20)).core.config.max_steps == 20
    assert ParkingEnv(scenes=scenes, config=EnvConfig(max_steps=20), max_steps=30).core.config.max_steps == 30
    assert make_vector_env(2, scenes=scenes, config=EnvConfig(max_steps=7)).core.config.max_steps == 7
    with pytest.raises(ValueError, match="max_steps"):
        ParkingEnv(scenes=scenes, max_steps=0)


def test_vector_reset_refuses_scene_indices_out_of_range(scenes):
    env = make_vector_env(2, scenes=scenes, seed=0)
    for bad in ([-1, 0], [0, len(scenes)], [0], [0.5, 1]):
        with pytest.raises(ValueError, match="scene_indices"):
            env.reset(options={"scene_indices": bad})
    _, info = env.reset(options={"scene_indices": [1, 2]})
    np.testing.assert_array_equal(info["scene_index"], [1, 2])


def test_expansion_episode_reports_info(scenes):
    env = ParkingEnv(scenes=scenes)
    for seed in range(40):
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(50):
            _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2))
            if term or trunc:
                break
        if info["used_expansion"]:
            break
    assert info["used_expansion"] and info["success"] and info["termination"] == "success"
    assert set(info) >= {"success", "termination", "path_length", "steps", "gear_shifts", "used_expansion"}
    traj = env.trajectory()
    assert len(traj) == info["steps"] + 1
    np.testing.assert_allclose(traj[-1], env.scenes[info["scene_index"]].goal, atol=1e-6)
    assert np.all(np.hypot(*np.diff(traj[:, :2], axis=0).T) <= EnvConfig().max_step_length + 1e-6)
    assert env.core.status[0] == SUCCESS != RUNNING


def test_rgb_array_render(scenes):
    env = ParkingEnv(scenes=scenes, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0


def bev_sample_points(poses: np.ndarray, config: EnvConfig) -> np.ndarray:
    """(N, H, W, s, s, 2) world points [m]: the s x s sample points at ((i + 0.5) / s, (j + 0.5) / s) of
    each BEV cell (s = config.bev_supersample), around the cell centres of geometry.bev_cell_centres."""
    from drip_lite import geometry

    s, res = config.bev_supersample, config.bev_resolution
    centres = geometry.bev_cell_centres(poses, config.bev_shape, res, origin_offset=PAPER_SUV.centre_offset)
    fraction = (0.5 - (np.arange(s) + 0.5) / s) * res  # [m] from the cell centre
    cos, sin = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    forward, left = np.stack([cos, sin], -1), np.stack([-sin, cos], -1)
    offsets = fraction[:, None, None] * forward[:, None, None] + fraction[None, :, None] * left[:, None, None]
    return centres[:, :, :, None, None] + offsets[:, None, None]  # offsets (N, s, s, 2)


def test_lidar_and_bev_agree_with_shapely(scenes):
    """Lidar: first crossing of each ray with an obstacle or the map edge (shapely), clipped to 10 m.
    BEV: a cell is 1 exactly where one of its s x s sample points (EnvConfig.bev_supersample, 3) is
    inside an obstacle or outside the map (was: its centre, before the supersampled rule)."""
    env = make_vector_env(6, scenes=scenes, seed=9)
    obs, _ = env.reset(seed=9)
    core = env.core
    config = EnvConfig()
    assert config.bev_supersample == 3
    points = bev_sample_points(core.pose, config)
    for i in range(6):
        s = scenes[int(core.scene[i])]
        sensor = PAPER_SUV.centres(core.pose[i])
        world = shapely.union_all([Polygon(q) for q in s.obstacles] + [box(*s.bounds).exterior])
        for j, d in enumerate(obs["lidar"][i]):
            a = core.pose[i, 2] + j * np.pi / 18
            ray = shapely.LineString([sensor, sensor + 10 * np.array([np.cos(a), np.sin(a)])])
            hit = ray.intersection(world)
            ref = 10.0 if hit.is_empty else min(10.0, shapely.Point(sensor).distance(hit))
            assert abs(d - ref) < 1e-3, (i, j, d, ref)
        pts = shapely.points(points[i].reshape(-1, 2))
        occupied = shapely.intersects(pts, shapely.union_all([Polygon(q) for q in s.obstacles]))
        occupied |= ~shapely.intersects(pts, box(*s.bounds))
        occupied = occupied.reshape(32, 32, -1).any(axis=-1)
        assert np.mean(occupied == obs["bev"][i].astype(bool)) > 0.995


def test_expansion_refuses_a_path_that_does_not_end_on_the_goal(scenes, monkeypatch):
    """If the Reeds-Shepp module handed over segments that end elsewhere, the expansion must not call it a
    success (the car would jump onto the goal)."""
    import drip_lite.env as env_module

    def in_front_of(scene):  # 3 m straight out of the slot: reversing in is free, with room to spare
        heading = np.array([np.cos(scene.goal[2]), np.sin(scene.goal[2]), 0.0])
        return scene.goal + 3.0 * heading

    def clearance(scene):
        car = Polygon(PAPER_SUV.footprint(in_front_of(scene)))
        return min(car.distance(Polygon(q)) for q in scene.obstacles)

    # the expansion's last check inflates the car by 0.05 m, so the test pose keeps 0.1 m from obstacles
    scene = next(s for s in scenes if s.kind == "bay" and clearance(s) > 0.1)
    in_front = in_front_of(scene)
    core = ParkingCore([scene], 1)
    core.reset(np.array([0]), np.array([0]))
    core.pose[0] = in_front
    assert (core.expand(np.array([0])) >= 0).all()  # the true paths work

    real = env_module.rs_candidates

    def overshooting(start, goal, radius):
        segs, kinds, valid = real(start, goal, radius)
        return segs * 1.01, kinds, valid  # every path drives 1 % too far

    monkeypatch.setattr(env_module, "rs_candidates", overshooting)
    core.reset(np.array([0]), np.array([0]))
    core.pose[0] = in_front
    assert (core.expand(np.array([0])) == -1).all()
    np.testing.assert_array_equal(core.pose[0], in_front)


def test_vector_env_matches_single_env_and_autoresets(scenes):
    """N = 1 of the vector env is the single env; when the episode ends the returned observation is the
    next episode's first and infos['final_obs'] holds the terminal one (same-step autoreset)."""
    single = ParkingEnv(scenes=scenes)
    vec = make_vector_env(1, scenes=scenes, seed=0)
    rng = np.random.default_rng(4)
    for k in (0, 5, 11):
        obs_s, _ = single.reset(options={"scene_index": k})
        obs_v, _ = vec.reset(options={"scene_indices": [k]})
        for key in obs_s:
            np.testing.assert_array_equal(obs_s[key], obs_v[key][0])
        for _ in range(50):
            a = rng.uniform(-1, 1, 2)
            obs_s, r_s, term_s, trunc_s, info_s = single.step(a)
            obs_v, r_v, term_v, trunc_v, info_v = vec.step(a[None])
            assert r_s == pytest.approx(r_v[0]) and term_s == term_v[0] and trunc_s == trunc_v[0]
            if term_s or trunc_s:
                for key in obs_s:
                    np.testing.assert_array_equal(obs_s[key], info_v["final_obs"][key][0])
                assert info_v["_success"][0] and info_v["termination"][0] == info_s["termination"]
                assert info_v["steps"][0] == info_s["steps"] and vec.core.steps[0] == 0  # already reset
                break
            for key in obs_s:
                np.testing.assert_array_equal(obs_s[key], obs_v[key][0])


def test_reward_signs_follow_the_outcome(scenes):
    """Success pays the +10 bonus, collisions the -5 penalty; shaping terms stay small beside them."""
    env = make_vector_env(64, scenes=scenes, seed=3)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    seen = {"success": [], "collision": []}
    for _ in range(60):
        _, reward, term, trunc, infos = env.step(rng.uniform(-1, 1, (64, 2)))
        if infos:
            for i in np.flatnonzero(infos["_termination"]):
                if infos["termination"][i] in seen:
                    seen[infos["termination"][i]].append(reward[i])
    assert seen["success"] and seen["collision"]
    assert min(seen["success"]) > 5.0 and max(seen["collision"]) < -3.0


def test_pose_based_checks_match_footprint_based_ones():
    from drip_lite.env import outside_bounds, poses_hit, poses_outside_bounds

    rng = np.random.default_rng(5)
    poses = np.c_[rng.uniform(-14, 14, (400, 2)), rng.uniform(-np.pi, np.pi, 400)].reshape(4, 100, 3)
    bounds = np.array([[-12.0, -3.0, 12.0, 9.0]] * 4)
    fp = PAPER_SUV.footprint(poses)
    np.testing.assert_array_equal(poses_outside_bounds(poses, PAPER_SUV, bounds), outside_bounds(fp, bounds))
    scene = generate_scenes(4, seed=8)
    obstacles = np.stack([s.obstacles[:9] for s in scene])
    mask = np.ones(obstacles.shape[:2], dtype=bool)
    np.testing.assert_array_equal(
        poses_hit(poses, PAPER_SUV, obstacles, mask), footprints_hit(fp, obstacles, mask)
    )


@pytest.mark.parametrize("expansion", [False, True])
def test_numba_and_numpy_geometry_kernels_give_identical_episodes(scenes, expansion):
    """EnvConfig.geometry_kernel picks compiled loops or numpy array programs for lidar, BEV and pose
    collision; observations, rewards and episode ends agree exactly, expansion included."""
    envs = [
        make_vector_env(
            16, scenes=scenes, seed=7, analytic_expansion=expansion, config=EnvConfig(geometry_kernel=k)
        )
        for k in ("numba", "numpy")
    ]
    first = [env.reset(seed=7)[0] for env in envs]
    for key in first[0]:
        np.testing.assert_array_equal(first[0][key], first[1][key])
    rng = np.random.default_rng(9)
    ended = 0
    for _ in range(40):
        actions = rng.uniform(-1, 1, (16, 2))
        (obs_a, r_a, term_a, trunc_a, info_a), (obs_b, r_b, term_b, trunc_b, info_b) = (
            env.step(actions) for env in envs
        )
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
        np.testing.assert_array_equal(r_a, r_b)
        np.testing.assert_array_equal(term_a, term_b)
        np.testing.assert_array_equal(trunc_a, trunc_b)
        np.testing.assert_array_equal(envs[0].core.pose, envs[1].core.pose)
        ended += int((term_a | trunc_a).sum())
    assert ended > 10


def test_unknown_geometry_kernel_is_refused(scenes):
    with pytest.raises(ValueError, match="geometry_kernel"):
        ParkingEnv(scenes=scenes, config=EnvConfig(geometry_kernel="cuda"))


def thin_rectangles_in_view(rng: np.random.Generator, n: int, config: EnvConfig):
    """Car poses (n, 3) and one random thin rectangle per pose (n, 1, 4, 2): 0.3 m x 0.3 .. 3 m, any yaw,
    wholly inside the BEV square around the car's centre (a wall piece or a thin extra obstacle)."""
    half = np.array(config.bev_shape) * config.bev_resolution / 2  # [m] ahead, to the left
    size = np.column_stack([rng.uniform(0.3, 3.0, n), np.full(n, 0.3)])
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * size[:, None] / 2
    yaw = rng.uniform(-np.pi, np.pi, (n, 1))
    local = np.stack(  # in the ego frame (forward, left), centred on the car's centre
        [
            corners[..., 0] * np.cos(yaw) - corners[..., 1] * np.sin(yaw),
            corners[..., 0] * np.sin(yaw) + corners[..., 1] * np.cos(yaw),
        ],
        -1,
    )
    reach = np.abs(local).max(axis=1)  # (n, 2) half extent along forward, left
    local += rng.uniform(-1, 1, (n, 1, 2)) * (half - reach - 1e-6)[:, None]
    poses = np.column_stack([rng.uniform(-20, 20, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    cos, sin = np.cos(poses[:, 2:]), np.sin(poses[:, 2:])
    centre = poses[:, :2] + PAPER_SUV.centre_offset * np.column_stack([cos, sin])
    world = (
        np.stack([local[..., 0] * cos - local[..., 1] * sin, local[..., 0] * sin + local[..., 1] * cos], -1)
        + centre[:, None]
    )
    return poses, world[:, None]


def test_bev_sees_every_thin_obstacle_in_view_at_any_yaw():
    """EnvConfig's BEV (3 x 3 samples per 0.5 m cell: spacing h = 0.167 m) sets a cell for every obstacle
    at least 0.3 m thick, as a square lattice of spacing h has a point in every band of width
    h sqrt(2) = 0.236 m; the centre rule (spacing 0.5 m) misses some."""
    from drip_lite import geometry

    config = EnvConfig()
    rng = np.random.default_rng(31)
    poses, quads = thin_rectangles_in_view(rng, 20_000, config)
    mask = np.ones(quads.shape[:2], bool)
    args = (poses, quads, mask, config.bev_shape, config.bev_resolution, PAPER_SUV.centre_offset)
    seen = geometry.rasterize_bev(*args, supersample=config.bev_supersample).any(axis=(1, 2))
    assert seen.all(), f"{int((~seen).sum())} of {seen.size} thin obstacles set no cell"
    centre_rule = geometry.rasterize_bev(*args, supersample=1).any(axis=(1, 2))
    assert (~centre_rule).mean() > 0.05  # measured: 2,427 of 20,000 (12.1 %) set no cell (seed 31)
    assert config.bev_resolution * np.sqrt(2) / config.bev_supersample < 0.3


def test_bad_bev_supersample_is_refused(scenes):
    for s in (0, 2.0, True):
        with pytest.raises(ValueError, match="bev_supersample"):
            ParkingEnv(scenes=scenes, config=EnvConfig(bev_supersample=s))


def test_an_episode_does_not_depend_on_the_other_episodes_in_its_batch(scenes):
    # a row's sub-step spacing is its own: a neighbour with a long full-lock step must not refine it
    rng = np.random.default_rng(5)
    acts = rng.uniform(-1, 1, size=(30, 2)) * np.array([1.0, 0.3])  # gentle steering for row 0
    alone = ParkingCore(scenes, 1)
    pair = ParkingCore(scenes, 2)
    alone.reset(np.array([0]), np.array([3]))
    pair.reset(np.array([0, 1]), np.array([3, 7]))
    for a in acts:
        alone.step(a[None])
        pair.step(np.array([a, [1.0, 1.0]]))  # row 1: full step at full lock (most sub-steps)
        if alone.status[0] != RUNNING:
            break
        pair.reset(np.array([1]), np.array([7])) if pair.status[1] != RUNNING else None
    np.testing.assert_array_equal(pair.pose[0], alone.pose[0])
    assert pair.path_length[0] == alone.path_length[0] and pair.status[0] == alone.status[0]


def test_vector_env_refuses_actions_shaped_two_by_n_and_keeps_rows_and_flat_rows(scenes):
    envs = make_vector_env(3, scenes=scenes, seed=0)
    envs.reset(seed=0)
    rows = np.array([[0.5, 0.1], [-0.3, 0.2], [0.8, -0.9]])
    with pytest.raises(ValueError, match=r"shape \(2, 3\); expected \(3, 2\)"):
        envs.step(rows.T)
    a = make_vector_env(3, scenes=scenes, seed=0)
    b = make_vector_env(3, scenes=scenes, seed=0)
    a.reset(seed=0), b.reset(seed=0)
    out_rows, out_flat = a.step(rows), b.step(rows.reshape(-1))  # (N, 2) and the documented flat (2N,)
    np.testing.assert_array_equal(out_rows[1], out_flat[1])
    np.testing.assert_array_equal(a.core.pose, b.core.pose)


def test_stepping_before_reset_or_after_the_episode_ended_raises(scenes):
    env = ParkingEnv(scenes=scenes, max_steps=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0, options={"scene_index": 0})
    ended = False
    while not ended:
        _, _, term, trunc, _ = env.step(np.array([0.0, 0.0]))
        ended = term or trunc
    with pytest.raises(RuntimeError, match="after the episode terminated or was truncated"):
        env.step(np.zeros(2))
    env.reset(seed=1)
    env.step(np.zeros(2))  # a new episode steps again
    with pytest.raises(RuntimeError, match="before reset"):
        make_vector_env(2, scenes=scenes, seed=0).step(np.zeros((2, 2)))


@pytest.mark.parametrize("index", [1.7, True, "1", -1, 24, np.float64(2.0)])
def test_scene_index_must_be_an_integer_in_range(scenes, index):
    env = ParkingEnv(scenes=scenes)
    with pytest.raises(ValueError, match="scene_index"):
        env.reset(seed=0, options={"scene_index": index})


def test_scene_index_accepts_python_and_numpy_integers(scenes):
    env = ParkingEnv(scenes=scenes)
    assert env.reset(seed=0, options={"scene_index": 3})[1]["scene_index"] == 3
    assert env.reset(seed=0, options={"scene_index": np.int64(5)})[1]["scene_index"] == 5


def test_unknown_reset_option_keys_are_refused(scenes):
    with pytest.raises(ValueError, match=r"unknown keys \['scene'\]"):
        ParkingEnv(scenes=scenes).reset(seed=0, options={"scene": 2})
    with pytest.raises(ValueError, match=r"unknown keys \['scene_index'\]"):
        make_vector_env(2, scenes=scenes).reset(seed=0, options={"scene_index": 1})


@pytest.mark.parametrize("n", [0, -2, 1.5, True])
def test_make_vector_env_refuses_a_count_that_is_not_a_positive_integer(scenes, n):
    with pytest.raises(ValueError, match=f"num_envs is {n!r}; expected an integer >= 1"):
        make_vector_env(n, scenes=scenes)


# ---------------------------------------------------------------- the success rule and the reward by hand
def _open_scene(obstacle: np.ndarray | None = None):
    """A parallel slot 14 m x 6 m (far wider than the car) around the goal (0, 3, 0), one obstacle (or a
    stack of them), a 60 m map: the footprint-in-slot condition holds for every pose the tolerance tests
    try, so only the pose rule decides."""
    from drip_lite.scenes import Scene, aabb

    obs = aabb(25.0, 25.0, 26.0, 26.0) if obstacle is None else obstacle
    return Scene(
        "parallel",
        "normal",
        np.array([-8.0, 12.0, 0.0]),
        np.array([0.0, 3.0, 0.0]),
        aabb(-7.0, 0.0, 7.0, 6.0),
        obs if obs.ndim == 3 else obs[None],
        np.array([-30.0, -30.0, 30.0, 30.0]),
    )


def _status_at(offset, config=None):
    core = ParkingCore([_open_scene()], 1, PAPER_SUV, config or EnvConfig(), analytic_expansion=False)
    core.reset(np.array([0]), np.array([0]))
    core.pose[0] = np.array([0.0, 3.0, 0.0]) + np.asarray(offset, dtype=np.float64)
    core.step(np.zeros((1, 2)))  # a zero-length step: the pose stays where it was put
    return TERMINATIONS[core.status[0]]


def test_success_rule_holds_at_each_tolerance_and_fails_just_past_it():
    c = EnvConfig()
    p, h = c.success_position_tol, c.success_heading_tol
    assert (p, h) == (0.25, 0.1)  # environment.md's numbers
    assert _status_at([0.0, 0.0, 0.0]) == "success"
    assert _status_at([p, 0.0, 0.0]) == "success"  # exactly at: <=
    assert _status_at([0.0, -p, 0.0]) == "success"
    assert _status_at([p * 0.6, p * 0.8 * (1 - 1e-9), 0.0]) == "success"  # a diagonal inside
    assert _status_at([p + 1e-4, 0.0, 0.0]) == "running"
    assert _status_at([p * 0.6, p * 0.8 + 1e-4, 0.0]) == "running"  # the distance, not each axis
    assert _status_at([0.0, 0.0, h - 1e-9]) == "success"
    assert _status_at([0.0, 0.0, -(h - 1e-9)]) == "success"
    assert _status_at([0.0, 0.0, h + 1e-3]) == "running"
    assert _status_at([0.0, 0.0, -(h + 1e-3)]) == "running"
    assert _status_at([0.0, 0.0, 2 * np.pi + 0.05]) == "success"  # headings wrap
    assert _status_at([p * 0.99, 0.0, h * 0.99]) == "success"  # both near their edges at once
    assert _status_at([p * 0.99, 0.0, h * 1.01]) == "running"
    # the tolerances are read from the config
    assert _status_at([0.4, 0.0, 0.0], EnvConfig(success_position_tol=0.5)) == "success"
    assert _status_at([0.0, 0.0, 0.3], EnvConfig(success_heading_tol=0.35)) == "success"
    # a heading error of exactly the tolerance passes (<=): 0.1 itself is no wrapped angle's error (wrap_angle
    # returns pi - a float near 3.04, on a grid of 4.4e-16 that misses 0.1), 0.125 is one
    eighth = EnvConfig(success_heading_tol=0.125)
    assert _status_at([0.0, 0.0, 0.125], eighth) == "success"
    assert _status_at([0.0, 0.0, -0.125], eighth) == "success"
    assert _status_at([0.0, 0.0, 0.125 + 1e-9], eighth) == "running"


def _body_overlap_by_shapely(pose, goal):
    """Share of the car's 7 x 3 body sample grid (interior points of a 9 x 5 lattice over the body) inside
    the goal footprint, by shapely."""
    v = PAPER_SUV
    gx = np.linspace(-v.rear_overhang, v.length - v.rear_overhang, 9)[1:-1]
    gy = np.linspace(-v.width / 2, v.width / 2, 5)[1:-1]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    goal_poly = Polygon(v.footprint(goal[None])[0]).buffer(1e-9)
    pts = [(pose[0] + c * x - s * y, pose[1] + s * x + c * y) for x in gx for y in gy]
    return np.mean([goal_poly.contains(shapely.Point(q)) for q in pts])


def _distance_by_hand(pose, goal, w):
    d = np.arctan2(np.sin(pose[2] - goal[2]), np.cos(pose[2] - goal[2]))
    return float(np.hypot(pose[0] - goal[0], pose[1] - goal[1]) + w * abs(d))


def test_reward_is_time_penalty_plus_normalised_progress_plus_new_best_overlap_plus_the_terminal_bonus():
    from dataclasses import replace

    from drip_lite.env import RewardConfig

    rc = RewardConfig(
        time_penalty=0.07, progress=1.5, heading_weight=0.8, overlap=3.0, success=7.0, timeout=-1.5
    )
    cfg = replace(EnvConfig(), reward=rc, max_steps=4)
    core = ParkingCore([_open_scene()], 1, PAPER_SUV, cfg, analytic_expansion=False)
    core.reset(np.array([0]), np.array([0]))
    goal = np.array([0.0, 3.0, 0.0])
    start = np.array([-3.0, 3.4, 0.3])  # behind the goal, partly over its footprint
    core.pose[0] = start
    d_start = _distance_by_hand(start, goal, 0.8)
    core.prev_dist[0], core.d0[0] = d_start, max(d_start, 1.0)
    core.best_overlap[0] = best = _body_overlap_by_shapely(start, goal)
    prev, d0 = d_start, max(d_start, 1.0)
    for action, outcome in (([0.8, -0.3], "running"), ([-0.6, 0.5], "running"), ([0.4, 0.0], "running")):
        r, term, trunc = core.step(np.array([action]))
        pose = core.pose[0]
        d, ov = _distance_by_hand(pose, goal, 0.8), _body_overlap_by_shapely(pose, goal)
        expect = -0.07 + 1.5 * (prev - d) / d0 + 3.0 * max(ov - best, 0.0)
        assert TERMINATIONS[core.status[0]] == outcome
        assert r[0] == pytest.approx(expect, abs=1e-9)
        prev, best = d, max(best, ov)
    # the fourth step is the last: a timeout adds its terminal reward
    r, term, trunc = core.step(np.array([[0.0, 0.0]]))
    d, ov = _distance_by_hand(core.pose[0], goal, 0.8), _body_overlap_by_shapely(core.pose[0], goal)
    assert TERMINATIONS[core.status[0]] == "timeout" and trunc[0] and not term[0]
    assert r[0] == pytest.approx(-0.07 + 1.5 * (prev - d) / d0 + 3.0 * max(ov - best, 0.0) - 1.5, abs=1e-9)
    # parking by the pose rule pays the success bonus on top of the terms
    core.reset(np.array([0]), np.array([0]))
    core.pose[0] = goal + np.array([0.1, 0.0, 0.05])
    core.prev_dist[0] = prev = 2.0
    core.best_overlap[0] = best = 0.5
    r, term, trunc = core.step(np.zeros((1, 2)))
    d, ov = _distance_by_hand(core.pose[0], goal, 0.8), _body_overlap_by_shapely(core.pose[0], goal)
    assert TERMINATIONS[core.status[0]] == "success" and term[0] and not trunc[0]
    assert r[0] == pytest.approx(-0.07 + 1.5 * (prev - d) / core.d0[0] + 3.0 * (ov - best) + 7.0, abs=1e-9)


def test_a_collision_and_an_exit_from_the_map_pay_their_own_terminal_rewards():
    from dataclasses import replace

    from drip_lite.env import RewardConfig
    from drip_lite.scenes import aabb

    rc = RewardConfig(collision=-3.0, out_of_bounds=-4.0, time_penalty=0.0, progress=0.0, overlap=0.0)
    cfg = replace(EnvConfig(), reward=rc)
    post = aabb(-3.5, 11.0, -3.0, 13.0)  # across the lane 1.5 m ahead of the start's front bumper
    core = ParkingCore([_open_scene(post)], 2, PAPER_SUV, cfg, analytic_expansion=False)
    core.reset(np.arange(2), np.zeros(2, dtype=np.int64))
    core.pose[1] = np.array([27.0, 12.0, 0.0])  # 3 m from the map's right edge, heading out
    reward, term, _ = core.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert [TERMINATIONS[s] for s in core.status] == ["collision", "out_of_bounds"]
    np.testing.assert_allclose(reward, [-3.0, -4.0], atol=1e-12)
    assert term.all()


def test_an_expansion_that_parks_pays_every_chunk_the_whole_progress_and_overlap_and_the_bonus():
    """From 4 m behind the goal of the open slot the expansion drives straight in: the step's reward is
    -time_penalty per interaction step used (the policy's and each chunk's), the progress of the whole
    distance, the overlap gained up to 1 and the success bonus; pose, steps and path length are the path's."""
    from dataclasses import replace

    from drip_lite.env import RewardConfig

    rc = RewardConfig(time_penalty=0.07, progress=1.5, heading_weight=0.8, overlap=3.0, success=7.0)
    core = ParkingCore([_open_scene()], 1, PAPER_SUV, replace(EnvConfig(), reward=rc))
    core.reset(np.array([0]), np.array([0]))
    goal = np.array([0.0, 3.0, 0.0])
    start = goal + np.array([-4.0, 0.0, 0.0])
    core.pose[0] = start
    core.prev_dist[0] = d = _distance_by_hand(start, goal, 0.8)
    core.d0[0] = max(d, 1.0)
    core.best_overlap[0] = best = _body_overlap_by_shapely(start, goal)
    r, term, _ = core.step(np.zeros((1, 2)))  # stand still; the expansion does the rest
    assert TERMINATIONS[core.status[0]] == "success" and term[0] and core.used_expansion[0]
    np.testing.assert_allclose(core.pose[0], goal, atol=1e-9)
    steps = int(core.steps[0])
    assert steps == 1 + int(np.ceil(4.0 / EnvConfig().max_step_length))  # the still step, then 4 chunks
    assert core.path_length[0] == pytest.approx(4.0, abs=1e-9)
    expect = -0.07 * steps + 1.5 * d / max(d, 1.0) + 3.0 * (1.0 - best) + 7.0
    assert r[0] == pytest.approx(expect, abs=1e-9)


def test_pose_distance_is_the_axle_distance_plus_heading_weight_times_the_wrapped_heading_error():
    """d = |p - p_goal| + heading_weight |wrap(theta - theta_goal)|, for goals of any heading (the scenes'
    goals face +-x or +-y, so a sign slip on the goal's heading would hide behind a goal heading of 0)."""
    from dataclasses import replace

    from drip_lite.env import RewardConfig

    cfg = replace(EnvConfig(), reward=RewardConfig(heading_weight=0.8))
    core = ParkingCore([_open_scene()], 1, PAPER_SUV, cfg, analytic_expansion=False)
    rng = np.random.default_rng(11)
    pose = np.c_[rng.uniform(-10, 10, (200, 2)), rng.uniform(-4, 4, 200)]
    goal = np.c_[rng.uniform(-10, 10, (200, 2)), rng.uniform(-4, 4, 200)]
    expect = [_distance_by_hand(p, g, 0.8) for p, g in zip(pose, goal, strict=True)]
    np.testing.assert_allclose(core._distance(pose, goal), expect, rtol=0, atol=1e-12)
    # the heading error wraps: 2 pi - 0.1 apart is 0.1 apart
    same_spot = core._distance(np.array([[1.0, 2.0, np.pi - 0.05]]), np.array([[1.0, 2.0, -np.pi + 0.05]]))
    assert same_spot[0] == pytest.approx(0.8 * 0.1, abs=1e-12)


def _exact_shift(edge: float, sample: float) -> float:
    """The float shift t with sample + t == edge exactly (a few ulps around edge - sample)."""
    t = edge - sample
    for _ in range(8):
        if sample + t == edge:
            return t
        t = np.nextafter(t, np.inf if sample + t < edge else -np.inf)
    raise AssertionError((edge, sample))


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_overlap_is_the_share_of_body_samples_inside_the_goal_footprint_edges_included(kernel):
    """Both geometry kernels: on random poses around goals of any heading the overlap is shapely's share of
    the 7 x 3 body samples inside the goal footprint; a sample exactly on the footprint's rear, front or side
    edge counts as inside, one just past it does not."""
    from dataclasses import replace

    v = PAPER_SUV
    core = ParkingCore(
        [_open_scene()], 1, v, replace(EnvConfig(), geometry_kernel=kernel), analytic_expansion=False
    )
    rng = np.random.default_rng(12)
    goal = np.c_[rng.uniform(-5, 5, (300, 2)), rng.uniform(-np.pi, np.pi, 300)]
    pose = goal + np.c_[rng.normal(0, 1.5, (300, 2)), rng.normal(0, 0.6, 300)]
    expect = [_body_overlap_by_shapely(p, g) for p, g in zip(pose, goal, strict=True)]
    got = core._overlap(pose, goal)
    np.testing.assert_allclose(got, expect, rtol=0, atol=1e-12)
    assert 0.0 < got.mean() < 1.0 and (got == 1.0).any() and (got == 0.0).any()
    # at the edges: the goal at the origin facing +x, the car shifted so that a row of samples lies on an edge
    xs, ys = np.unique(core.body_samples[:, 0]), np.unique(core.body_samples[:, 1])
    front = _exact_shift(v.length - v.rear_overhang, xs[-1])  # the front column onto the front edge
    rear = _exact_shift(-v.rear_overhang, xs[0])  # the rear column onto the rear edge
    left = _exact_shift(v.width / 2, ys[-1])  # the left row onto the left edge
    right = _exact_shift(-v.width / 2, ys[0])  # the right row onto the right edge
    past = 1e-9  # [m]
    cases = {
        (front, 0.0): 1.0,
        (front + past, 0.0): 18 / 21,
        (rear, 0.0): 1.0,
        (rear - past, 0.0): 18 / 21,
        (0.0, left): 1.0,
        (0.0, left + past): 14 / 21,
        (0.0, right): 1.0,
        (0.0, right - past): 14 / 21,
    }
    poses = np.array([[dx, dy, 0.0] for dx, dy in cases])
    np.testing.assert_array_equal(core._overlap(poses, np.zeros_like(poses)), list(cases.values()))


def test_a_non_finite_action_is_refused_naming_its_first_four_bad_rows_and_the_expected_range():
    core = ParkingCore([_open_scene()], 6, PAPER_SUV, EnvConfig(), analytic_expansion=False)
    core.reset(np.arange(6), np.zeros(6, dtype=np.int64))
    actions = np.array(
        [[0.5, 0.1], [np.nan, 0.0], [0.2, np.inf], [-np.inf, 0.3], [0.1, np.nan], [np.nan, 1.0]]
    )
    with pytest.raises(ValueError) as refused:
        core.step(actions)
    assert str(refused.value) == (
        "action contains NaN or infinity: [[nan, 0.0], [0.2, inf], [-inf, 0.3], [0.1, nan]]; "
        "expected finite (step length, steering) in [-1, 1]"
    )


def test_a_float32_action_drives_exactly_like_the_same_float64_action():
    """The policies hand the env float32 actions: step() reads them as float64, so the pose, the path length
    and the reward are those of the float64 numbers the float32 ones stand for."""
    a32 = np.array([[0.37, -0.71], [-0.83, 0.29]], dtype=np.float32)
    out = []
    for actions in (a32, a32.astype(np.float64)):
        core = ParkingCore([_open_scene()], 2, PAPER_SUV, EnvConfig(), analytic_expansion=False)
        core.reset(np.arange(2), np.zeros(2, dtype=np.int64))
        reward, _, _ = core.step(actions)
        out.append((core.pose.copy(), core.path_length.copy(), reward))
    for got, expect in zip(out[0], out[1], strict=True):
        np.testing.assert_array_equal(got, expect)


def test_with_the_obstacle_window_on_one_row_collides_and_its_neighbour_drives_on():
    """A scene of 41 obstacles switches the per-row obstacle window on: the row driving into the post stops
    at its first colliding sub-pose, short of the step, with the path length it drove, and ends in a
    collision, while the row beside it in the batch drives its full step and runs on."""
    from drip_lite.scenes import aabb

    far = [aabb(x, -27.0, x + 0.5, -26.5) for x in np.linspace(-28.0, 27.0, 40)]  # along the map's far edge
    post = aabb(-3.5, 11.0, -3.0, 13.0)  # across the lane 1.5 m ahead of the start's front bumper
    core = ParkingCore(
        [_open_scene(np.stack([post, *far]))], 2, PAPER_SUV, EnvConfig(), analytic_expansion=False
    )
    assert core._win_centre is not None  # the window applies
    core.reset(np.arange(2), np.zeros(2, dtype=np.int64))
    core.pose[0] = np.array([10.0, 12.0, 0.0])  # an open lane ahead; row 1 starts behind the post
    s = EnvConfig().max_step_length
    core.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert [TERMINATIONS[k] for k in core.status] == ["running", "collision"]
    np.testing.assert_allclose(core.pose[0], [10.0 + s, 12.0, 0.0], atol=1e-12)
    assert core.path_length[0] == pytest.approx(s, abs=1e-12)
    front = core.pose[1, 0] + PAPER_SUV.length - PAPER_SUV.rear_overhang  # the front bumper's x [m]
    assert -3.5 <= front < -3.5 + EnvConfig().substep_travel + 1e-9  # the first sub-pose into the post
    assert core.pose[1, 1:].tolist() == [12.0, 0.0]
    assert core.path_length[1] == pytest.approx(core.pose[1, 0] + 8.0, abs=1e-9) and core.path_length[1] < s


def test_gear_shifts_count_reversals_of_the_driving_direction_across_standing_still():
    """A gear shift is a step whose direction differs from the last step that moved; a step of no length
    (or shorter than 1e-9 m) shifts nothing and keeps the last direction; the first move of an episode is
    no shift. The path length is the sum of the steps' lengths."""
    core = ParkingCore([_open_scene()], 1, PAPER_SUV, EnvConfig(), analytic_expansion=False)
    core.reset(np.array([0]), np.array([0]))
    core.pose[0] = np.array([0.0, 12.0, 0.0])  # the middle of the open lane
    s = EnvConfig().max_step_length
    # directions +, +, -, still, -, still (5e-10 m), +, -: reversals at the 3rd, 7th and 8th steps
    a0 = [0.6, 0.5, -0.4, 0.0, -0.7, 4e-10, 0.8, -0.3]
    shifts = []
    for a in a0:
        core.step(np.array([[a, 0.0]]))
        shifts.append(int(core.gear_shifts[0]))
    assert shifts == [0, 0, 1, 1, 1, 1, 2, 3]
    assert core.path_length[0] == pytest.approx(s * sum(abs(a) for a in a0), abs=1e-12)
    assert core.pose[0, 0] == pytest.approx(s * sum(a0), abs=1e-12)


def test_a_stepped_cores_state_loads_into_a_fresh_core_which_then_steps_identically():
    """A resume restores the env mid-episode: the state of a core that drove forward and back (gear shifts,
    the last direction, path length, reward bookkeeping) loads into a new core of the same scenes, and both
    take the next steps to the same poses, counters and rewards."""
    a = ParkingCore([_open_scene()], 2, PAPER_SUV, EnvConfig(), analytic_expansion=False)
    a.reset(np.arange(2), np.zeros(2, dtype=np.int64))
    for act in ([[0.6, 0.2], [-0.5, 0.0]], [[-0.4, -0.3], [0.0, 0.0]], [[0.3, 0.0], [0.7, 0.5]]):
        a.step(np.array(act))
    b = ParkingCore([_open_scene()], 2, PAPER_SUV, EnvConfig(), analytic_expansion=False)
    b.load_state_dict(a.state_dict())
    for act in ([[-0.8, 0.1], [0.5, -0.2]], [[0.9, 0.0], [-0.6, 0.4]]):
        ra, rb = a.step(np.array(act))[0], b.step(np.array(act))[0]
        np.testing.assert_array_equal(ra, rb)
        for k in ("pose", "gear_shifts", "last_dir", "path_length", "steps", "status"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert a.gear_shifts.tolist() == [4, 2]  # row 0: +, -, +, -, +; row 1: -, still, +, +, -


def test_a_car_parked_by_the_pose_rule_is_not_driven_on_by_the_expansion():
    """With the analytic expansion on, a step that ends within the success tolerances is a success of its
    own: the car stays where it stopped (not moved onto the goal), the step counts once, and no expansion is
    recorded; a car further away in the same batch is parked by the expansion."""
    core = ParkingCore([_open_scene()], 2, PAPER_SUV, EnvConfig())
    core.reset(np.arange(2), np.zeros(2, dtype=np.int64))
    goal = np.array([0.0, 3.0, 0.0])
    near = goal + np.array([0.1, 0.0, 0.05])
    core.pose[:] = [near, goal + np.array([-4.0, 0.0, 0.0])]
    core.step(np.zeros((2, 2)))
    assert core.status.tolist() == [SUCCESS, SUCCESS]
    assert core.used_expansion.tolist() == [False, True]
    np.testing.assert_allclose(core.pose[0], near, atol=1e-12)  # (the heading comes back wrapped)
    np.testing.assert_allclose(core.pose[1], goal, atol=1e-9)
    assert core.steps[0] == 1 and core.steps[1] > 1 and core.path_length[0] == 0.0
