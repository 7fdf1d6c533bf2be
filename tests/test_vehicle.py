"""Vehicle geometry and the kinematic bicycle model of Eq. (2) (drip_lite.vehicle)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, seed, settings
from hypothesis import strategies as st

from drip_lite.vehicle import (
    HOPE_VEHICLE,
    PAPER_SUV,
    PAPER_SUV_REAR_AXLE_RADIUS,
    Vehicle,
    arc_poses,
    body_ray_lengths,
    point_travel_per_metre,
    rear_axle_radius_from_curb_radius,
    row_substep_poses,
    step_poses,
    substeps_for,
    wrap_angle,
)

VEHICLES = [PAPER_SUV, HOPE_VEHICLE]


def random_steps(rng: np.random.Generator, n: int, vehicle: Vehicle):
    poses = np.column_stack([rng.uniform(-20, 20, n), rng.uniform(-20, 20, n), rng.uniform(-np.pi, np.pi, n)])
    step_length = rng.uniform(-3.0, 3.0, n)  # [m], both gears
    steer = rng.uniform(-vehicle.max_steer, vehicle.max_steer, n)  # [rad]
    steer[: n // 10] = 0.0  # straight lines are a special case of the closed form
    steer[n // 10 : n // 5] = rng.choice([-1, 1], n // 5 - n // 10) * vehicle.max_steer  # full lock
    return poses, step_length, steer


def heading_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(wrap_angle(a - b))


# --- presets --------------------------------------------------------------------------------------


def test_paper_suv_outer_front_wheel_traces_the_papers_6_27_m():
    track = 1.60  # [m] the assumption written in the module docstring
    radius = PAPER_SUV.min_turning_radius
    outer_front_wheel = np.hypot(radius + track / 2, PAPER_SUV.wheelbase)  # [m] from the turning centre
    assert outer_front_wheel == pytest.approx(6.27, abs=1e-9)
    assert radius == pytest.approx(PAPER_SUV_REAR_AXLE_RADIUS, abs=1e-9)
    assert 4.7 < radius < 4.9  # the 4.7-4.8 m the issue expects of this reading
    # the footprint the env checks is the paper's 4.52 m x 1.86 m body, the rear axle rear_overhang from its
    # back (shapely measures the polygon at a turned pose)
    poly = shapely.Polygon(PAPER_SUV.footprint(np.array([[1.0, -2.0, 0.7]]))[0])
    assert poly.area == pytest.approx(4.52 * 1.86, rel=1e-12)
    assert shapely.Point(1.0, -2.0).distance(poly.exterior) == pytest.approx(
        min(PAPER_SUV.rear_overhang, 1.86 / 2), abs=1e-9
    )


def _full_lock_circle(vehicle):
    """Rear-axle poses every 1/200 of a full-lock circle driven with step_poses, and the circle's radius
    fitted through them (the distance from their centroid)."""
    poses = np.zeros((201, 3))
    for i in range(200):
        poses[i + 1] = step_poses(
            poses[i], 2 * np.pi * vehicle.min_turning_radius / 200, vehicle.max_steer, vehicle
        )
    centre = poses[:-1, :2].mean(axis=0)
    return poses, np.hypot(*(poses[:, :2] - centre).T)


def test_hope_vehicle_matches_its_published_numbers():
    """HOPE's car (4.69 m x 1.94 m, 0.96 m front overhang, 2.8 m wheelbase, 0.75 rad lock): driven at full
    lock its rear axle runs on a circle of radius 2.8 / tan(0.75) = 3.00 m and closes it after 2 pi R."""
    poly = shapely.Polygon(HOPE_VEHICLE.footprint(np.zeros((1, 3)))[0])
    minx, miny, maxx, maxy = poly.bounds
    assert (maxx - minx, maxy - miny) == (pytest.approx(4.69, abs=0.005), pytest.approx(1.94, abs=0.005))
    assert maxx - HOPE_VEHICLE.wheelbase == pytest.approx(0.96, abs=1e-9)  # front overhang ahead of the axle
    for vehicle, radius in ((HOPE_VEHICLE, 2.8 / np.tan(0.75)), (PAPER_SUV, PAPER_SUV_REAR_AXLE_RADIUS)):
        poses, r = _full_lock_circle(vehicle)
        np.testing.assert_allclose(r, radius, rtol=1e-9)
        np.testing.assert_allclose(poses[-1], poses[0], atol=1e-9)  # the circle closes after 2 pi R


def test_curb_radius_formula_inverts():
    radius = rear_axle_radius_from_curb_radius(7.0, wheelbase=2.5, track_width=1.5)
    assert np.hypot(radius + 0.75, 2.5) == pytest.approx(7.0, abs=1e-12)
    with pytest.raises(ValueError, match="too small"):
        rear_axle_radius_from_curb_radius(2.6, wheelbase=2.5, track_width=1.5)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(length=-1.0), "length"),
        (dict(width=float("nan")), "width"),
        (dict(rear_overhang=3.0), "axles must lie inside"),
        (dict(max_steer=1.6), "below pi/2"),
    ],
)
def test_bad_vehicle_is_refused_with_a_message(kwargs, message):
    base = dict(length=4.5, width=1.8, wheelbase=2.7, rear_overhang=0.9, max_steer=0.5)
    with pytest.raises(ValueError, match=message):
        Vehicle(**{**base, **kwargs})


# --- footprint ------------------------------------------------------------------------------------


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_footprint_is_the_car_rectangle_counter_clockwise(vehicle):
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-10, 10, 50), rng.uniform(-10, 10, 50), rng.uniform(-4, 4, 50)])
    corners = vehicle.footprint(poses)
    assert corners.shape == (50, 4, 2)
    edges = np.roll(corners, -1, axis=-2) - corners
    edge_lengths = np.linalg.norm(edges, axis=-1)
    np.testing.assert_allclose(edge_lengths, [[vehicle.length, vehicle.width] * 2] * 50, atol=1e-12)
    for quad in corners:
        polygon = shapely.Polygon(quad)
        assert polygon.is_valid and polygon.exterior.is_ccw
        assert polygon.area == pytest.approx(vehicle.length * vehicle.width, abs=1e-9)
        # the pose point is the rear-axle centre: rear_overhang inside the rear edge, on the centre line
    rear_mid = (corners[:, 0] + corners[:, 3]) / 2
    front_mid = (corners[:, 1] + corners[:, 2]) / 2
    np.testing.assert_allclose(
        np.linalg.norm(rear_mid - poses[:, :2], axis=-1), vehicle.rear_overhang, atol=1e-12
    )
    heading = np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
    np.testing.assert_allclose((front_mid - rear_mid) / vehicle.length, heading, atol=1e-12)
    np.testing.assert_allclose(vehicle.centres(poses), corners.mean(axis=-2), atol=1e-12)


def test_footprint_margin_grows_every_side_and_radii_hold_the_body():
    corners = PAPER_SUV.footprint(np.zeros(3), margin=0.1)
    np.testing.assert_allclose(corners.min(axis=0), [-PAPER_SUV.rear_overhang - 0.1, -0.93 - 0.1], atol=1e-12)
    body = PAPER_SUV.footprint(np.zeros(3))
    assert np.linalg.norm(body, axis=-1).max() == pytest.approx(PAPER_SUV.bounding_radius, abs=1e-12)
    centre = body.mean(axis=0)
    assert np.linalg.norm(body - centre, axis=-1).max() == pytest.approx(PAPER_SUV.half_diagonal, abs=1e-12)


# --- Eq. (2) --------------------------------------------------------------------------------------


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_step_matches_fine_euler_integration_of_eq_2(vehicle):
    rng = np.random.default_rng(1)
    poses, step_length, steer = random_steps(rng, 200, vehicle)
    n_euler = 20_000
    ds = step_length / n_euler  # [m] per Euler step, v dt of Eq. (2)
    x, y, theta = poses.T.copy()
    for _ in range(n_euler):
        x, y, theta = (
            x + ds * np.cos(theta),
            y + ds * np.sin(theta),
            theta + ds / vehicle.wheelbase * np.tan(steer),
        )
    exact = step_poses(poses, step_length, steer, vehicle)
    # Euler's global error is about s^2 kappa / (2 n) = 9 * 0.36 / 40000 ~ 1e-4 m at worst here.
    np.testing.assert_allclose(exact[:, 0], x, atol=2e-4)
    np.testing.assert_allclose(exact[:, 1], y, atol=2e-4)
    assert heading_error(exact[:, 2], theta).max() < 1e-9  # the heading of Eq. (2) is exact in s


def test_straight_step_moves_along_the_heading_without_blow_up():
    poses = np.array([[1.0, 2.0, 0.3], [0.0, 0.0, -2.0]])
    out = step_poses(poses, np.array([1.5, -0.7]), np.array([0.0, 1e-300]), PAPER_SUV)
    expected = poses[:, :2] + np.array([1.5, -0.7])[:, None] * np.column_stack(
        [np.cos(poses[:, 2]), np.sin(poses[:, 2])]
    )
    np.testing.assert_allclose(out[:, :2], expected, atol=1e-14)
    np.testing.assert_allclose(out[:, 2], poses[:, 2], atol=1e-14)


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_reverse_then_forward_returns_to_the_start(vehicle):
    rng = np.random.default_rng(2)
    poses, step_length, steer = random_steps(rng, 1000, vehicle)
    back = step_poses(step_poses(poses, -step_length, steer, vehicle), step_length, steer, vehicle)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-12)
    assert heading_error(back[:, 2], poses[:, 2]).max() < 1e-12


def test_steps_compose_along_one_arc():
    rng = np.random.default_rng(3)
    poses, step_length, steer = random_steps(rng, 500, PAPER_SUV)
    split = rng.uniform(0, 1, 500)
    two = step_poses(
        step_poses(poses, split * step_length, steer, PAPER_SUV), (1 - split) * step_length, steer, PAPER_SUV
    )
    one = step_poses(poses, step_length, steer, PAPER_SUV)
    np.testing.assert_allclose(two[:, :2], one[:, :2], atol=1e-12)
    assert heading_error(two[:, 2], one[:, 2]).max() < 1e-12


@pytest.mark.parametrize("vehicle", VEHICLES)
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_full_lock_runs_on_the_min_turning_radius_circle(vehicle, direction):
    start = np.array([3.0, -1.0, 0.4])
    radius = vehicle.min_turning_radius
    centre = start[:2] + radius * direction * np.array([-np.sin(start[2]), np.cos(start[2])])
    lengths = np.linspace(-2 * np.pi * radius, 2 * np.pi * radius, 101)
    poses = step_poses(start, lengths, direction * vehicle.max_steer, vehicle)
    np.testing.assert_allclose(np.linalg.norm(poses[:, :2] - centre, axis=-1), radius, atol=1e-12)
    np.testing.assert_allclose(poses[[0, 50, -1]], np.tile(start, (3, 1)), atol=1e-12)  # full circles
    assert np.all((poses[:, 2] > -np.pi) & (poses[:, 2] <= np.pi))


def test_heading_is_wrapped_to_half_open_interval():
    np.testing.assert_allclose(
        wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.5 - 4 * np.pi])), [np.pi, np.pi, np.pi, 0.5]
    )


def test_inputs_broadcast_over_leading_axes():
    poses = np.zeros((4, 1, 3))
    out = step_poses(poses, np.linspace(-1, 1, 5), np.zeros((1, 5)), PAPER_SUV)
    assert out.shape == (4, 5, 3)


@pytest.mark.parametrize(
    "args, message",
    [
        ((np.array([np.nan, 0.0, 0.0]), 1.0, 0.0), "poses holds NaN"),
        ((np.zeros((2, 2)), 1.0, 0.0), r"expected \(\.\.\., 3\)"),
        ((np.zeros(3), np.inf, 0.0), "step_length holds NaN"),
        ((np.zeros(3), 1.0, np.nan), "steer holds NaN"),
        ((np.zeros(3), 1.0, 0.6), "max_steer"),
    ],
)
def test_bad_step_input_is_refused_with_a_message(args, message):
    with pytest.raises(ValueError, match=message):
        step_poses(*args, PAPER_SUV)


# --- sub-steps ------------------------------------------------------------------------------------


def test_arc_poses_end_at_step_poses_and_are_evenly_spaced():
    rng = np.random.default_rng(4)
    poses, step_length, steer = random_steps(rng, 300, PAPER_SUV)
    sub = arc_poses(poses, step_length, steer, PAPER_SUV, 7)
    assert sub.shape == (300, 7, 3)
    np.testing.assert_array_equal(sub[:, -1], step_poses(poses, step_length, steer, PAPER_SUV))
    # rear-axle chords between neighbours are all equal on one arc
    chain = np.concatenate([poses[:, None], sub], axis=1)
    chords = np.linalg.norm(np.diff(chain[..., :2], axis=1), axis=-1)
    np.testing.assert_allclose(chords, chords[:, :1].repeat(7, axis=1), atol=1e-12)
    with pytest.raises(ValueError, match="n_sub"):
        arc_poses(poses, step_length, steer, PAPER_SUV, 0)


@seed(20250101)
@settings(max_examples=300, deadline=None)
@given(
    step_length=st.floats(-3.0, 3.0),
    steer_fraction=st.floats(-1.0, 1.0),
    heading=st.floats(-np.pi, np.pi),
    max_point_travel=st.floats(0.02, 0.5),
    use_hope=st.booleans(),
)
def test_substep_spacing_bounds_every_footprint_point(
    step_length, steer_fraction, heading, max_point_travel, use_hope
):
    vehicle = HOPE_VEHICLE if use_hope else PAPER_SUV
    steer = steer_fraction * vehicle.max_steer
    start = np.array([1.0, -2.0, heading])
    n_sub = int(substeps_for(step_length, steer, vehicle, max_point_travel))
    chain = np.concatenate([start[None], arc_poses(start, step_length, steer, vehicle, n_sub)])
    corners = vehicle.footprint(chain)  # (n_sub + 1, 4, 2)
    # A rigid motion moves points by an affine map, so the largest displacement is at a corner.
    displacement = np.linalg.norm(np.diff(corners, axis=0), axis=-1).max()
    assert displacement <= max_point_travel * (1 + 1e-9)
    # ...and the bound is the farthest corner's own chord, not a loose over-estimate.
    arc_per_substep = abs(step_length) * float(point_travel_per_metre(steer, vehicle)) / n_sub
    dtheta = abs(step_length) * np.tan(abs(steer)) / vehicle.wheelbase / n_sub
    assert displacement == pytest.approx(arc_per_substep * np.sinc(dtheta / (2 * np.pi)), rel=1e-9, abs=1e-12)
    # ...and one sub-step fewer would break the bound (n_sub is the least that works).
    if n_sub > 1:
        assert (
            abs(step_length) * float(point_travel_per_metre(steer, vehicle)) / (n_sub - 1) > max_point_travel
        )


def test_substeps_for_refuses_a_non_positive_bound():
    with pytest.raises(ValueError, match="max_point_travel"):
        substeps_for(1.0, 0.0, PAPER_SUV, 0.0)
    assert substeps_for(np.array([0.0, 1.0]), 0.0, PAPER_SUV, 0.25).tolist() == [1, 4]


@pytest.mark.parametrize("offset", [None, 0.0, -0.5])
def test_body_ray_lengths_reach_the_body_edge(offset):
    vehicle = PAPER_SUV
    lengths = body_ray_lengths(vehicle, 36, offset)
    x0 = vehicle.centre_offset if offset is None else offset
    body = shapely.Polygon(vehicle.footprint(np.zeros(3))).exterior
    for j, length in enumerate(lengths):
        a = 2 * np.pi * j / 36
        ray = shapely.LineString([(x0, 0.0), (x0 + 10 * np.cos(a), 10 * np.sin(a))])
        assert length == pytest.approx(shapely.Point(x0, 0.0).distance(ray.intersection(body)), abs=1e-12)
    assert lengths[0] == pytest.approx(vehicle.length - vehicle.rear_overhang - x0)
    with pytest.raises(ValueError, match="inside the body"):
        body_ray_lengths(vehicle, 36, origin_offset=5.0)


def test_substeps_with_half_spacing_margin_never_miss_what_a_dense_sweep_hits():
    # The guarantee of the module docstring, end to end: thin posts near random arcs; the truth is a
    # dense sweep (400 sub-poses), the check is the start pose plus substeps_for's sub-poses with the
    # footprint inflated by d / 2.
    from drip_lite.geometry import footprints_collide

    rng = np.random.default_rng(5)
    n, spacing = 3000, 0.25  # [m] d, the prototype's spacing that let corners cut through
    poses, step_length, steer = random_steps(rng, n, PAPER_SUV)
    step_length = np.sign(step_length) * rng.uniform(0.5, 2.0, n)  # [m]
    dense = np.concatenate([poses[:, None], arc_poses(poses, step_length, steer, PAPER_SUV, 400)], axis=1)
    # posts 2-10 cm wide dropped within 15 cm of where a corner passes at a random moment of the step:
    # the grazes between two checked poses that a check can miss
    moment = rng.integers(1, 400, n)
    corner = PAPER_SUV.footprint(dense[np.arange(n), moment])[np.arange(n), rng.integers(0, 4, n)]
    size = rng.uniform(0.02, 0.1, (n, 1, 1))
    square = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    post = corner[:, None, :] + rng.uniform(-0.15, 0.15, (n, 1, 2)) + size * square
    obstacles, mask = post[:, None], np.ones((n, 1), bool)
    truth = footprints_collide(PAPER_SUV.footprint(dense), obstacles, mask).any(axis=1)
    # each row checked with its own substeps_for count (grouped by count to stay batched)
    per_row = substeps_for(step_length, steer, PAPER_SUV, spacing)
    inflated, plain = np.zeros(n, bool), np.zeros(n, bool)
    for k in np.unique(per_row):
        rows = per_row == k
        sub = arc_poses(poses[rows], step_length[rows], steer[rows], PAPER_SUV, int(k))
        sub = np.concatenate([poses[rows, None], sub], axis=1)
        args = (obstacles[rows], mask[rows])
        inflated[rows] = footprints_collide(PAPER_SUV.footprint(sub, margin=spacing / 2), *args).any(axis=1)
        plain[rows] = footprints_collide(PAPER_SUV.footprint(sub), *args).any(axis=1)
    assert not (truth & ~inflated).any()
    # Without the margin, checks d apart do miss some grazes: the margin is not decoration.
    assert (truth & ~plain).any()
    assert 0.1 < truth.mean() < 0.9


def test_row_substep_poses_space_each_row_by_its_own_step_and_end_on_it():
    rng = np.random.default_rng(4)
    poses = np.column_stack([rng.uniform(-5, 5, 6), rng.uniform(-5, 5, 6), rng.uniform(-np.pi, np.pi, 6)])
    step = np.array([1.25, -0.3, 0.0, 0.7, -1.25, 0.05])  # [m]
    steer = rng.uniform(-PAPER_SUV.max_steer, PAPER_SUV.max_steer, 6)  # [rad]
    sub, frac = row_substep_poses(poses, step, steer, PAPER_SUV, 0.1)
    n_row = substeps_for(step, steer, PAPER_SUV, 0.1)
    assert sub.shape == (6, n_row.max(), 3) and frac.shape == (6, n_row.max())
    assert np.allclose(frac[:, -1], 1.0)  # every row ends on its whole step
    for i in range(6):  # row i alone gives the same sub-poses: the batch does not matter
        alone, _ = row_substep_poses(poses[i : i + 1], step[i : i + 1], steer[i : i + 1], PAPER_SUV, 0.1)
        assert np.array_equal(sub[i, : n_row[i]], alone[0])
        assert np.array_equal(sub[i, n_row[i] :], np.repeat(alone[0, -1:], n_row.max() - n_row[i], 0))
    shared, _ = row_substep_poses(poses[0], step, steer, PAPER_SUV, 0.1)  # one (3,) start for all rows
    assert np.array_equal(
        shared, row_substep_poses(np.tile(poses[0], (6, 1)), step, steer, PAPER_SUV, 0.1)[0]
    )
