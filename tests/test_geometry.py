"""Batched collision, lidar and BEV raster (drip_lite.geometry) against shapely as the reference."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from drip_lite.geometry import (
    KERNELS,
    TOUCH_TOLERANCE,
    bev_cell_centres,
    cast_lidar,
    convex_overlap_area,
    cull_obstacles,
    footprints_collide,
    points_in_quads,
    poses_collide,
    quads_are_convex,
    quads_intersect,
    rasterize_bev,
)
from drip_lite.vehicle import PAPER_SUV

# --- random convex quads ----------------------------------------------------------------------------


def ellipse_quads(
    rng: np.random.Generator, n: int, half_axes=(0.05, 3.0), spread=4.0, even=False
) -> np.ndarray:
    """(n, 4, 2) convex CCW quads: 4 points in angular order on a random rotated ellipse (always convex;
    close angles give near-duplicate vertices, long thin ellipses give slivers). ``even`` spaces the
    angles a quarter turn apart (+-0.3 rad), so the quad holds a disc of 0.6 x its smaller half axis."""
    if even:
        angles = np.arange(4) * np.pi / 2 + rng.uniform(-0.3, 0.3, (n, 4))
    else:
        angles = np.sort(rng.uniform(0, 2 * np.pi, (n, 4)), axis=1)
    axes = rng.uniform(*half_axes, (n, 2))
    x, y = axes[:, :1] * np.cos(angles), axes[:, 1:] * np.sin(angles)
    rot = rng.uniform(-np.pi, np.pi, (n, 1))
    centre = rng.uniform(-spread, spread, (n, 2))
    return np.stack(
        [
            centre[:, :1] + x * np.cos(rot) - y * np.sin(rot),
            centre[:, 1:] + x * np.sin(rot) + y * np.cos(rot),
        ],
        axis=-1,
    )


def random_poses(rng: np.random.Generator, n: int, spread=4.0) -> np.ndarray:
    return np.column_stack([rng.uniform(-spread, spread, (n, 2)), rng.uniform(-np.pi, np.pi, n)])


def rectangles(rng: np.random.Generator, n: int, spread=4.0) -> np.ndarray:
    """(n, 4, 2) random rotated rectangles from 0.05 m to 6 m a side (posts, cars, wall pieces)."""
    size = rng.uniform(0.05, 6.0, (n, 2))
    local = np.stack([-size, size * [1, -1], size, size * [-1, 1]], axis=1) / 2
    theta = rng.uniform(-np.pi, np.pi, (n, 1))
    centre = rng.uniform(-spread, spread, (n, 1, 2))
    cos, sin = np.cos(theta), np.sin(theta)
    return centre + np.stack(
        [cos * local[..., 0] - sin * local[..., 1], sin * local[..., 0] + cos * local[..., 1]], -1
    )


def shift_to_gap(a: np.ndarray, b: np.ndarray, direction: np.ndarray, gap: np.ndarray) -> np.ndarray:
    """b moved along unit ``direction`` (n, 2) so its shadow starts ``gap`` past a's (negative: overlap)."""
    a_high = (a @ direction[..., None])[..., 0].max(-1)
    b_low = (b @ direction[..., None])[..., 0].min(-1)
    return b + ((a_high - b_low + gap)[:, None] * direction)[:, None, :]


def reflect(points: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Mirror image of points (n, k, 2) across the lines p -> q (n, 2)."""
    d = q - p
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    rel = points - p[:, None]
    along = (rel * d[:, None]).sum(-1, keepdims=True) * d[:, None]
    return p[:, None] + 2 * along - rel


def collision_cases(rng: np.random.Generator) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Named families of (footprint-or-quad a, obstacle b) pairs, 135,000 in all."""
    cases = {}
    cases["random quads"] = (ellipse_quads(rng, 30_000), ellipse_quads(rng, 30_000))
    cases["car vs random obstacle"] = (
        PAPER_SUV.footprint(random_poses(rng, 20_000)),
        ellipse_quads(rng, 20_000),
    )
    cases["car vs rectangle"] = (PAPER_SUV.footprint(random_poses(rng, 15_000)), rectangles(rng, 15_000))

    # Near touching: b pushed to a signed gap along a random direction or along one of a's edge normals.
    n = 20_000
    a = PAPER_SUV.footprint(random_poses(rng, n))
    b = np.where(rng.uniform(size=(n, 1, 1)) < 0.5, ellipse_quads(rng, n), rectangles(rng, n))
    angle = rng.uniform(-np.pi, np.pi, n)
    edge = rng.integers(0, 4, n)
    edge_vec = a[np.arange(n), (edge + 1) % 4] - a[np.arange(n), edge]
    edge_normal = np.stack([edge_vec[:, 1], -edge_vec[:, 0]], -1) / np.linalg.norm(edge_vec, axis=-1)[:, None]
    direction = np.where(
        rng.uniform(size=(n, 1)) < 0.5, np.stack([np.cos(angle), np.sin(angle)], -1), edge_normal
    )
    gap = rng.choice([-1e-2, -1e-4, -1e-6, -1e-7, 1e-7, 1e-6, 1e-4, 1e-2], n)
    cases["near touching"] = (a, shift_to_gap(a, b, direction, gap))

    # Near contact along the closest points: b slid towards a until they are delta apart (delta > 0)
    # or overlap by |delta| along that line (delta < 0); for convex shapes the gap shrinks exactly
    # by the distance slid, so the answer turns on delta alone.
    n = 10_000
    a = PAPER_SUV.footprint(random_poses(rng, n))
    b = shift_to_gap(a, ellipse_quads(rng, n), np.stack([np.cos(angle[:n]), np.sin(angle[:n])], -1), 0.5)
    closest = shapely.get_coordinates(shapely.shortest_line(shapely.polygons(a), shapely.polygons(b)))
    towards_a = closest[0::2] - closest[1::2]  # (n, 2), length = current distance
    distance = np.linalg.norm(towards_a, axis=-1, keepdims=True)
    delta = rng.choice([-1e-4, -1e-6, -1e-7, 1e-7, 1e-6, 1e-4], (n, 1))
    cases["near contact"] = (a, b + ((distance - delta) / distance * towards_a)[:, None, :])

    # Exact contact: b the point mirror of a through one vertex (touch at that vertex only), or the mirror
    # across one edge line (a shared edge); the shared points are copied so they are bit-identical.
    n = 5_000
    a = ellipse_quads(rng, n, half_axes=(0.3, 3.0))
    k = rng.integers(0, 4, n)
    vertex = a[np.arange(n), k]
    b = 2 * vertex[:, None] - a
    b[np.arange(n), k] = vertex
    cases["shared vertex"] = (a, b[:, ::-1].copy())  # mirrored quads run clockwise: reverse to CCW
    p, q = a[np.arange(n), k], a[np.arange(n), (k + 1) % 4]
    b = reflect(a, p, q)
    b[np.arange(n), k], b[np.arange(n), (k + 1) % 4] = p, q
    cases["shared edge"] = (a, b[:, ::-1].copy())

    # Containment both ways: a small obstacle inside the car, the car inside a big obstacle.
    n = 5_000
    cars = PAPER_SUV.footprint(random_poses(rng, n))
    centres = cars.mean(axis=1, keepdims=True)
    small = centres + rng.uniform(0.02, 0.4, (n, 1, 1)) * (ellipse_quads(rng, n, (0.5, 1.0), spread=0.0))
    cases["obstacle inside car"] = (cars, small)
    # inscribed disc >= 0.6 * 6 m = 3.6 m > 2.44 m half diagonal + 0.42 m offset
    big = (
        centres + rng.uniform(-0.3, 0.3, (n, 1, 2)) + ellipse_quads(rng, n, (6.0, 9.0), spread=0.0, even=True)
    )
    cases["car inside obstacle"] = (cars, big)

    # Degenerate obstacles: triangles (a repeated vertex), zero-width segments, points, needle slivers.
    n = 5_000
    cars = PAPER_SUV.footprint(random_poses(rng, n))
    tri = ellipse_quads(rng, n)
    tri[:, 3] = tri[:, 2]
    cases["triangle obstacle"] = (cars, tri)
    ends = rng.uniform(-4, 4, (n, 2, 2))
    cases["segment obstacle"] = (cars, ends[:, [0, 1, 1, 0]])
    cases["point obstacle"] = (cars, np.repeat(rng.uniform(-4, 4, (n, 1, 2)), 4, axis=1))
    cases["sliver obstacle"] = (cars, ellipse_quads(rng, n, half_axes=(1e-6, 3.0)))
    return cases


def shapely_hulls(quads: np.ndarray) -> np.ndarray:
    """Reference geometry: the convex hull of the 4 vertices (a LineString or Point when degenerate)."""
    return shapely.convex_hull(shapely.multipoints(quads))


# --- collision ------------------------------------------------------------------------------------


def test_fast_collision_agrees_with_shapely_on_135k_cases():
    rng = np.random.default_rng(20250405)
    cases = collision_cases(rng)
    a = np.concatenate([pair[0] for pair in cases.values()])
    b = np.concatenate([pair[1] for pair in cases.values()])
    names = np.repeat(list(cases), [len(pair[0]) for pair in cases.values()])
    assert len(a) >= 100_000
    # Pairwise through the batched entry point the env uses (one env per pair, P = M = 1)...
    ours = footprints_collide(a[:, None], b[:, None], np.ones((len(a), 1), dtype=bool))[:, 0]
    # ...and through the broadcasting one, either way round.
    np.testing.assert_array_equal(quads_intersect(a, b), ours)
    np.testing.assert_array_equal(quads_intersect(b, a), ours)
    hull_a, hull_b = shapely_hulls(a), shapely_hulls(b)
    reference = shapely.intersects(hull_a, hull_b)
    missed = reference & ~ours
    assert not missed.any(), f"missed collisions in: {sorted(set(names[missed]))}"
    # The only allowed disagreement is the documented contact tolerance: reported colliding, at most
    # TOUCH_TOLERANCE apart.
    extra = ours & ~reference
    gaps = shapely.distance(hull_a[extra], hull_b[extra])
    assert np.all(gaps <= TOUCH_TOLERANCE), (
        f"false collisions up to {gaps.max():.3g} m in {set(names[extra])}"
    )
    # The car families again through the rectangle paths the env runs: the batch of car footprints
    # (parallelograms), and poses_collide on the poses the footprints come from.
    car = ~np.isin(names, ["random quads", "shared vertex", "shared edge"])
    one = np.ones((int(car.sum()), 1), dtype=bool)
    np.testing.assert_array_equal(footprints_collide(a[car, None], b[car, None], one)[:, 0], ours[car])
    heading = np.arctan2(*(a[car, 1] - a[car, 0])[:, ::-1].T)
    rear_axle = (a[car, 0] + a[car, 3]) / 2 + PAPER_SUV.rear_overhang * np.column_stack(
        [np.cos(heading), np.sin(heading)]
    )
    poses = np.column_stack([rear_axle, heading])[:, None]
    np.testing.assert_array_equal(poses_collide(poses, PAPER_SUV, b[car, None], one)[:, 0], ours[car])
    boxes = names == "car vs rectangle"  # parallelogram obstacles too: the two-axis path
    np.testing.assert_array_equal(
        footprints_collide(a[boxes, None], b[boxes, None], one[: boxes.sum()])[:, 0], ours[boxes]
    )
    always_touching = ("shared vertex", "shared edge", "obstacle inside car", "car inside obstacle")
    for name in cases:
        family = reference[names == name]
        if name in always_touching:
            assert family.all() and ours[names == name].all(), name
        else:  # both answers occur, so no family passes trivially
            assert 0.01 < family.mean() < 0.99, (name, family.mean())


def test_contact_and_containment_count_as_collision_but_a_hair_apart_does_not():
    car = PAPER_SUV.footprint(np.array([0.0, 0.0, 0.0]))  # x in [-0.846, 3.674], y in [-0.93, 0.93]
    front = car[:, 0].max()
    wall = np.array([[front, -2.0], [front + 0.2, -2.0], [front + 0.2, 2.0], [front, 2.0]])
    post = np.array([[1.0, 0.0], [1.1, 0.0], [1.1, 0.1], [1.0, 0.1]])  # entirely under the car
    garage = np.array([[-5.0, -5.0], [9.0, -5.0], [9.0, 5.0], [-5.0, 5.0]])  # the car entirely inside
    apart = wall + [1e-6, 0.0]
    obstacles = np.stack([wall, post, garage, apart])
    got = quads_intersect(car, obstacles)
    assert got.tolist() == [True, True, True, False]
    # shapely agrees with intersects; overlaps would call the post and the garage free, area the wall
    polys = shapely.polygons(obstacles)
    assert shapely.intersects(shapely.Polygon(car), polys).tolist() == got.tolist()
    assert shapely.overlaps(shapely.Polygon(car), polys).tolist() == [False, False, False, False]


def test_scene_collision_with_padding_matches_shapely_per_env():
    rng = np.random.default_rng(7)
    n_envs, n_poses, n_obstacles = 48, 40, 12
    obstacles = np.concatenate(
        [
            rectangles(rng, n_envs * 8, spread=8.0).reshape(n_envs, 8, 4, 2),
            ellipse_quads(rng, n_envs * 4, half_axes=(0.05, 1.5), spread=8.0).reshape(n_envs, 4, 4, 2),
        ],
        axis=1,
    )
    mask = rng.uniform(size=(n_envs, n_obstacles)) < 0.7
    obstacles[~mask] = np.nan  # padding may hold anything
    poses = random_poses(rng, n_envs * n_poses, spread=8.0).reshape(n_envs, n_poses, 3)
    footprints = PAPER_SUV.footprint(poses)
    got = footprints_collide(footprints, obstacles, mask)
    assert got.shape == (n_envs, n_poses)
    reference = np.zeros_like(got)
    for env in range(n_envs):
        scene = shapely.union_all(shapely.polygons(obstacles[env][mask[env]]))
        reference[env] = shapely.intersects(shapely.polygons(footprints[env]), scene)
    np.testing.assert_array_equal(got, reference)
    assert 0.1 < got.mean() < 0.9  # both outcomes are exercised
    assert not footprints_collide(footprints, obstacles, np.zeros_like(mask)).any()


@pytest.mark.parametrize("n_poses, margin", [(3, 0.0), (40, 0.0), (40, 0.3)])
def test_poses_collide_equals_footprints_collide_and_shapely(n_poses, margin):
    rng = np.random.default_rng(8 + n_poses)
    n_envs = 40
    obstacles = np.concatenate(
        [
            rectangles(rng, n_envs * 8, spread=8.0).reshape(n_envs, 8, 4, 2),
            ellipse_quads(rng, n_envs * 4, half_axes=(0.05, 1.5), spread=8.0).reshape(n_envs, 4, 4, 2),
        ],
        axis=1,
    )
    mask = rng.uniform(size=(n_envs, 12)) < 0.7
    poses = random_poses(rng, n_envs * n_poses, spread=8.0).reshape(n_envs, n_poses, 3)
    got = poses_collide(poses, PAPER_SUV, obstacles, mask, margin=margin)
    footprints = PAPER_SUV.footprint(poses, margin=margin)
    np.testing.assert_array_equal(got, footprints_collide(footprints, obstacles, mask))
    reference = np.zeros_like(got)
    for env in range(n_envs):
        scene = shapely.union_all(shapely.polygons(obstacles[env][mask[env]]))
        reference[env] = shapely.intersects(shapely.polygons(footprints[env]), scene)
    np.testing.assert_array_equal(got, reference)
    assert 0.1 < got.mean() < 0.9


@pytest.mark.parametrize(
    "footprints, obstacles, mask, message",
    [
        (np.zeros((2, 3, 4)), np.zeros((2, 1, 4, 2)), np.ones((2, 1), bool), r"footprints has shape"),
        (np.zeros((2, 3, 4, 2)), np.zeros((3, 1, 4, 2)), np.ones((3, 1), bool), r"expected \(2, M, 4, 2\)"),
        (np.zeros((2, 3, 4, 2)), np.zeros((2, 1, 4, 2)), np.ones((2, 1)), r"expected bool"),
        (np.zeros((2, 3, 4, 2)), np.full((2, 1, 4, 2), np.nan), np.ones((2, 1), bool), "mask marks valid"),
        (
            np.full((2, 3, 4, 2), np.inf),
            np.zeros((2, 1, 4, 2)),
            np.ones((2, 1), bool),
            "footprints holds NaN",
        ),
    ],
)
def test_bad_collision_input_is_refused_with_a_message(footprints, obstacles, mask, message):
    with pytest.raises(ValueError, match=message):
        footprints_collide(footprints, obstacles, mask)


# --- small helpers --------------------------------------------------------------------------------


def test_points_in_quads_agree_with_shapely_either_orientation():
    rng = np.random.default_rng(11)
    quads = ellipse_quads(rng, 20_000, spread=1.0)
    points = rng.uniform(-2, 2, (20_000, 2))  # dense enough that about a tenth fall inside
    reference = shapely.intersects_xy(shapely.polygons(quads), points[:, 0], points[:, 1])
    np.testing.assert_array_equal(points_in_quads(points, quads), reference)
    np.testing.assert_array_equal(points_in_quads(points, quads[:, ::-1]), reference)
    assert 0.05 < reference.mean() < 0.95
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert points_in_quads(np.array([[1.0, 0.5], [0.0, 0.0], [1.0 + 1e-12, 0.5]]), square).tolist() == [
        True,
        True,
        False,
    ]


def test_quads_are_convex_rejects_clockwise_bow_ties_and_reflex():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    bow_tie = square[[0, 2, 1, 3]]
    reflex = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 0.5], [0.0, 2.0]])
    got = quads_are_convex(np.stack([square, square[::-1], bow_tie, reflex]))
    assert got.tolist() == [True, False, False, False]
    assert quads_are_convex(square[::-1], ccw=False)
    assert quads_are_convex(PAPER_SUV.footprint(random_poses(np.random.default_rng(0), 100))).all()


def test_overlap_area_agrees_with_shapely():
    rng = np.random.default_rng(12)
    n = 20_000
    cars = PAPER_SUV.footprint(random_poses(rng, n, spread=1.5))
    slots = np.concatenate([rectangles(rng, n // 2, spread=1.5), ellipse_quads(rng, n // 2, spread=1.5)])
    slots[::3] = slots[::3, ::-1]  # clockwise slots too
    got = convex_overlap_area(cars, slots)
    reference = shapely.area(shapely.intersection(shapely.polygons(cars), shapely.polygons(slots)))
    np.testing.assert_allclose(got, reference, atol=1e-9)
    assert (reference == 0).mean() > 0.05 and (reference > 0).mean() > 0.5
    # A car exactly in its slot, edges on the slot's edges: no double counting along shared lines.
    assert convex_overlap_area(cars[0], cars[0]) == pytest.approx(
        PAPER_SUV.length * PAPER_SUV.width, abs=1e-9
    )


# --- lidar ----------------------------------------------------------------------------------------


def lidar_reference(poses, obstacles, mask, n_rays, max_range, origin_offset):
    """shapely: each ray a segment of length max_range; the reading is the distance from the sensor to
    the nearest point it shares with any obstacle (0 when the sensor is inside one)."""
    origins = poses[:, :2] + origin_offset * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
    angles = poses[:, 2, None] + 2 * np.pi * np.arange(n_rays) / n_rays
    tips = origins[:, None] + max_range * np.stack([np.cos(angles), np.sin(angles)], -1)
    rays = shapely.linestrings(np.stack([np.broadcast_to(origins[:, None], tips.shape), tips], axis=-2))
    polygons = shapely_hulls(np.where(mask[..., None, None], obstacles, 0.0))  # a segment stays a segment
    hits = shapely.intersection(rays[:, :, None], polygons[:, None, :])
    distance = shapely.distance(shapely.points(origins)[:, None, None], hits)  # NaN where no hit
    distance = np.where(np.isnan(distance) | ~mask[:, None, :], np.inf, distance).min(-1)
    return np.minimum(distance, max_range)


def test_lidar_agrees_with_shapely_ray_intersection():
    rng = np.random.default_rng(13)
    n_envs = 60
    obstacles = np.concatenate(
        [
            rectangles(rng, n_envs * 6, spread=9.0).reshape(n_envs, 6, 4, 2),
            ellipse_quads(rng, n_envs * 6, half_axes=(0.02, 2.0), spread=9.0).reshape(n_envs, 6, 4, 2),
        ],
        axis=1,
    )
    obstacles[:, ::3] = obstacles[:, ::3, ::-1]  # clockwise ones too
    ends = rng.uniform(-9, 9, (n_envs, 2, 2))
    obstacles[:, 1] = ends[:, [0, 1, 1, 0]]  # a zero-width segment in every scene
    mask = rng.uniform(size=obstacles.shape[:2]) < 0.8
    mask[:, 0] = True
    poses = random_poses(rng, n_envs, spread=6.0)
    for n_rays, max_range, offset in [(36, 10.0, PAPER_SUV.centre_offset), (7, 4.0, 0.0)]:
        # five sensors placed inside an obstacle: they read 0
        sensor_in_obstacle = obstacles[:5, 0].mean(axis=1)
        poses[:5, :2] = sensor_in_obstacle - offset * np.column_stack(
            [np.cos(poses[:5, 2]), np.sin(poses[:5, 2])]
        )
        got = cast_lidar(poses, obstacles, mask, n_rays=n_rays, max_range=max_range, origin_offset=offset)
        assert got.shape == (n_envs, n_rays) and got.dtype == np.float32
        reference = lidar_reference(poses, obstacles, mask, n_rays, max_range, offset)
        np.testing.assert_allclose(got, reference, atol=1e-5)  # float32 of <= 10 m: ~1e-6 m rounding
        assert (reference[:5] == 0).all() and (reference[5:] > 0).mean() > 0.8
        assert 0.2 < (reference < max_range).mean() < 0.95  # hits and misses both present


def test_lidar_ray_zero_looks_ahead_and_rays_go_counter_clockwise():
    wall_ahead = np.array([[5.0, -20.0], [6.0, -20.0], [6.0, 20.0], [5.0, 20.0]])  # x in [5, 6]
    wall_left = np.array([[-20.0, 3.0], [20.0, 3.0], [20.0, 4.0], [-20.0, 4.0]])  # y in [3, 4]
    obstacles = np.stack([wall_ahead, wall_left])[None]
    poses = np.array([[0.0, 0.0, 0.0]])
    got = cast_lidar(poses, obstacles, np.ones((1, 2), bool), n_rays=8, max_range=10.0)[0]
    assert got[0] == pytest.approx(5.0)  # ahead
    assert got[2] == pytest.approx(3.0)  # +90 deg: left
    assert got[1] == pytest.approx(3.0 * np.sqrt(2))  # +45 deg hits the left wall first
    assert got[4] == 10.0 and got[6] == 10.0  # behind and right: nothing within range
    turned = cast_lidar(np.array([[0.0, 0.0, np.pi / 2]]), obstacles, np.ones((1, 2), bool), 8, 10.0)[0]
    assert turned[0] == pytest.approx(3.0) and turned[6] == pytest.approx(5.0)  # ahead = left wall now


# --- BEV ------------------------------------------------------------------------------------------


def bev_sample_points(poses, shape, resolution, supersample, origin_offset=0.0) -> np.ndarray:
    """World coordinates (N, H, W, s, s, 2) [m] of the sample points of each raster cell, from the
    definition: the points at ((i + 0.5) / s, (j + 0.5) / s) of the cell, i down its rows (backwards),
    j along its columns (to the car's right), around the cell centres of :func:`bev_cell_centres`."""
    centres = bev_cell_centres(poses, shape, resolution, origin_offset=origin_offset)
    fraction = 0.5 - (np.arange(supersample) + 0.5) / supersample  # of a cell, from its centre
    back, right = fraction[:, None] * resolution, fraction[None, :] * resolution  # [m] ahead, to the left
    cos, sin = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    forward, left = np.stack([cos, sin], -1), np.stack([-sin, cos], -1)  # (N, 2) unit vectors
    offsets = back[None, ..., None] * forward[:, None, None] + right[None, ..., None] * left[:, None, None]
    return centres[:, :, :, None, None] + offsets[:, None, None]


@pytest.mark.parametrize("supersample", [1, 3])
def test_bev_agrees_with_shapely_point_in_polygon(supersample):
    # reference: a cell is 1 iff one of its s x s sample points is inside a shapely polygon
    rng = np.random.default_rng(14)
    n_envs = 6
    obstacles = np.concatenate(
        [
            rectangles(rng, n_envs * 6, spread=9.0).reshape(n_envs, 6, 4, 2),
            ellipse_quads(rng, n_envs * 4, half_axes=(0.05, 3.0), spread=9.0).reshape(n_envs, 4, 4, 2),
        ],
        axis=1,
    )
    mask = rng.uniform(size=obstacles.shape[:2]) < 0.8
    poses = random_poses(rng, n_envs, spread=5.0)
    offset = PAPER_SUV.centre_offset
    for shape, resolution in [((64, 64), 0.25), ((30, 45), 0.4)]:
        got = rasterize_bev(poses, obstacles, mask, shape, resolution, offset, supersample=supersample)
        assert got.shape == (n_envs, *shape) and got.dtype == np.uint8
        points = bev_sample_points(poses, shape, resolution, supersample, offset)
        for env in range(n_envs):
            scene = shapely.union_all(shapely.polygons(obstacles[env][mask[env]]))
            inside = shapely.intersects_xy(scene, points[env, ..., 0], points[env, ..., 1])
            np.testing.assert_array_equal(got[env], inside.any(axis=(-2, -1)).astype(np.uint8))
        assert 0.02 < got.mean() < 0.6
        centres = bev_cell_centres(poses, shape, resolution, offset)
        # odd s: the centre is one of the sample points (s = 1: the only one), so no cell is lost
        np.testing.assert_allclose(points[..., supersample // 2, supersample // 2, :], centres, atol=1e-12)
        assert np.all(got >= rasterize_bev(poses, obstacles, mask, shape, resolution, offset))


@pytest.mark.parametrize("heading", [0.0, 1e-15, -3e-13, np.pi / 2 + 1e-13, np.pi])
def test_bev_of_axis_aligned_boxes_at_nearly_axis_aligned_headings(heading):
    # Edges then run (nearly) along the raster's columns: steep slopes, where a crossing computed far
    # from its edge would lose its digits.
    boxes = np.array(
        [
            [[1.1, -2.3], [4.7, -2.3], [4.7, 0.3], [1.1, 0.3]],
            [[-6.2, 2.05], [7.3, 2.05], [7.3, 2.6], [-6.2, 2.6]],
        ]
    )[None]
    mask = np.ones((1, 2), bool)
    pose = np.array([[0.03, -0.07, heading]])
    got = rasterize_bev(pose, boxes, mask)[0]
    centres = bev_cell_centres(pose)[0]
    scene = shapely.union_all(shapely.polygons(boxes[0]))
    np.testing.assert_array_equal(got, shapely.intersects_xy(scene, centres[..., 0], centres[..., 1]))
    assert got.sum() > 100


def test_bev_heading_points_up_and_left_is_left():
    ahead = np.array([[3.0, -0.5], [4.0, -0.5], [4.0, 0.5], [3.0, 0.5]])  # 3..4 m ahead, centred
    left = np.array([[-0.5, 5.0], [0.5, 5.0], [0.5, 6.0], [-0.5, 6.0]])  # 5..6 m to the left
    obstacles = np.stack([ahead, left])[None]
    bev = rasterize_bev(np.zeros((1, 3)), obstacles, np.ones((1, 2), bool), (64, 64), 0.25)[0]
    rows, cols = np.nonzero(bev)
    ahead_cells = cols >= 28  # the left obstacle sits in columns < 12
    # ahead: forward 3..4 m is rows 31.5 - 16..31.5 - 12 = 15.5..19.5 -> rows 16..19, columns 30..33
    assert set(rows[ahead_cells]) == {16, 17, 18, 19} and set(cols[ahead_cells]) == {30, 31, 32, 33}
    # left: 5..6 m left is columns 31.5 - 24..31.5 - 20 -> 8..11, rows around the centre 30..33
    assert set(cols[~ahead_cells]) == {8, 9, 10, 11} and set(rows[~ahead_cells]) == {30, 31, 32, 33}
    # turning the car left by 90 deg puts the left obstacle straight ahead
    turned = rasterize_bev(np.array([[0.0, 0.0, np.pi / 2]]), obstacles, np.ones((1, 2), bool))[0]
    assert turned[8:12, 30:34].all() and turned[30:34, 44:48].all() and turned.sum() == 32


def test_batched_calls_equal_one_env_at_a_time():
    # The batch is one array program; N = 1 takes other code paths (a cumulative sum in the raster,
    # fewer compacted edges in the lidar), so the two must agree exactly.
    rng = np.random.default_rng(15)
    n_envs = 40
    obstacles = rectangles(rng, n_envs * 10, spread=8.0).reshape(n_envs, 10, 4, 2)
    mask = rng.uniform(size=(n_envs, 10)) < 0.8
    poses = random_poses(rng, n_envs * 6, spread=6.0).reshape(n_envs, 6, 3)
    footprints = PAPER_SUV.footprint(poses)
    offset = PAPER_SUV.centre_offset
    bev = rasterize_bev(poses[:, 0], obstacles, mask, origin_offset=offset)
    lidar = cast_lidar(poses[:, 0], obstacles, mask, origin_offset=offset)
    collide = footprints_collide(footprints, obstacles, mask)
    for env in range(n_envs):
        one = slice(env, env + 1)
        args = (obstacles[one], mask[one])
        np.testing.assert_array_equal(bev[one], rasterize_bev(poses[one, 0], *args, origin_offset=offset))
        np.testing.assert_array_equal(lidar[one], cast_lidar(poses[one, 0], *args, origin_offset=offset))
        np.testing.assert_array_equal(collide[one], footprints_collide(footprints[one], *args))
    assert 0.05 < bev.mean() < 0.5 and 0.05 < collide.mean() < 0.95


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(shape=(64,)), "shape"),
        (dict(resolution=0.0), "resolution"),
        (dict(origin_offset=np.nan), "origin_offset"),
        (dict(supersample=0), "supersample is 0"),
        (dict(supersample=1.5), "supersample is 1.5"),
        (dict(supersample=True), "supersample is True"),
    ],
)
def test_bad_raster_input_is_refused_with_a_message(kwargs, message):
    for kernel in KERNELS:
        with pytest.raises(ValueError, match=message):
            rasterize_bev(
                np.zeros((1, 3)), np.zeros((1, 1, 4, 2)), np.ones((1, 1), bool), kernel=kernel, **kwargs
            )


def test_nan_pose_is_refused_by_lidar():
    with pytest.raises(ValueError, match="poses holds NaN"):
        cast_lidar(np.array([[np.nan, 0.0, 0.0]]), np.zeros((1, 1, 4, 2)), np.ones((1, 1), bool))


@pytest.mark.parametrize("n_envs, n_obstacles, n_poses", [(3, 0, 4), (0, 5, 4), (2, 3, 0)])
def test_empty_batches_and_scenes_give_empty_or_free_answers(n_envs, n_obstacles, n_poses):
    obstacles = np.zeros((n_envs, n_obstacles, 4, 2))
    mask = np.zeros((n_envs, n_obstacles), bool)
    poses = np.zeros((n_envs, n_poses, 3))
    assert not footprints_collide(PAPER_SUV.footprint(poses), obstacles, mask).any()
    assert poses_collide(poses, PAPER_SUV, obstacles, mask).shape == (n_envs, n_poses)
    assert (cast_lidar(poses[:, 0] if n_poses else np.zeros((n_envs, 3)), obstacles, mask) == 10.0).all()
    assert rasterize_bev(np.zeros((n_envs, 3)), obstacles, mask).shape == (n_envs, 64, 64)
    assert not rasterize_bev(np.zeros((n_envs, 3)), obstacles, mask).any()


# --- compiled kernels vs array programs -------------------------------------------------------------


def kernel_test_scenes(rng: np.random.Generator, n_envs: int, spread: float = 9.0):
    """Obstacles (n_envs, 14, 4, 2) with mask: rectangles, ellipse quads, clockwise ones, a zero-width
    segment, a zero-area point and an axis-aligned box per scene, padding with NaN."""
    obstacles = np.concatenate(
        [
            rectangles(rng, n_envs * 6, spread=spread).reshape(n_envs, 6, 4, 2),
            ellipse_quads(rng, n_envs * 6, half_axes=(0.02, 3.0), spread=spread).reshape(n_envs, 6, 4, 2),
            np.zeros((n_envs, 2, 4, 2)),
        ],
        axis=1,
    )
    obstacles[:, ::3] = obstacles[:, ::3, ::-1]  # clockwise
    ends = rng.uniform(-spread, spread, (n_envs, 2, 2))
    obstacles[:, 1] = ends[:, [0, 1, 1, 0]]  # a segment
    obstacles[:, 12] = rng.uniform(-spread, spread, (n_envs, 1, 2))  # a point
    low = rng.uniform(-spread, spread, (n_envs, 2))
    high = low + rng.uniform(0.1, 4.0, (n_envs, 2))
    obstacles[:, 13] = np.stack(  # axis-aligned box: edges along the raster at headings k pi / 2
        [low, np.column_stack([high[:, 0], low[:, 1]]), high, np.column_stack([low[:, 0], high[:, 1]])], 1
    )
    mask = rng.uniform(size=obstacles.shape[:2]) < 0.85
    mask[:, 0] = True
    obstacles[~mask] = np.nan  # padding may hold anything
    return obstacles, mask


@pytest.mark.parametrize("n_envs", [1, 3, 50])
def test_numba_kernels_equal_the_numpy_array_programs_exactly(n_envs):
    rng = np.random.default_rng(40 + n_envs)
    for trial in range(12 if n_envs > 1 else 60):
        obstacles, mask = kernel_test_scenes(rng, n_envs)
        poses = random_poses(rng, n_envs, spread=7.0)
        if trial % 4 == 0:
            poses[:, 2] = rng.integers(-4, 5, n_envs) * np.pi / 2  # axis-aligned headings
        offset = PAPER_SUV.centre_offset if trial % 2 else 0.0
        if trial % 5 == 1:  # a sensor inside an obstacle
            heading = np.array([np.cos(poses[0, 2]), np.sin(poses[0, 2])])
            poses[0, :2] = obstacles[0, 0].mean(axis=0) - offset * heading
        for n_rays, max_range in [(36, 10.0), (7, 4.0)]:
            args = (poses, obstacles, mask, n_rays, max_range, offset)
            np.testing.assert_array_equal(
                cast_lidar(*args, kernel="numba"), cast_lidar(*args, kernel="numpy")
            )
        for shape, resolution in [((32, 32), 0.5), ((30, 45), 0.4)]:
            args = (poses, obstacles, mask, shape, resolution, offset)
            for supersample in (1, 2, 3):
                np.testing.assert_array_equal(
                    rasterize_bev(*args, kernel="numba", supersample=supersample),
                    rasterize_bev(*args, kernel="numpy", supersample=supersample),
                )
        n_poses = int(rng.integers(1, 30))
        sub = poses[:, None, :] + rng.normal(scale=[0.5, 0.5, 0.3], size=(n_envs, n_poses, 3))
        for margin in (0.0, 0.2):
            args = (sub, PAPER_SUV, obstacles, mask, margin)
            got = poses_collide(*args, kernel="numba")
            np.testing.assert_array_equal(got, poses_collide(*args, kernel="numpy"))
            np.testing.assert_array_equal(
                got, footprints_collide(PAPER_SUV.footprint(sub, margin), obstacles, mask)
            )


def test_unknown_kernel_is_refused_with_a_message():
    with pytest.raises(ValueError, match="kernel is 'cuda'"):
        cast_lidar(np.zeros((1, 3)), np.zeros((1, 1, 4, 2)), np.ones((1, 1), bool), kernel="cuda")
    with pytest.raises(ValueError, match="kernel is 'fortran'"):
        rasterize_bev(np.zeros((1, 3)), np.zeros((1, 1, 4, 2)), np.ones((1, 1), bool), kernel="fortran")


def test_culled_obstacles_hold_every_one_within_reach_and_give_the_same_readings():
    """cull_obstacles keeps every valid obstacle within the radius (shapely distance) and only those whose
    box comes that close; lidar of that range, a raster inside the disc and poses near the point answer
    exactly as on all the obstacles."""
    rng = np.random.default_rng(11)
    n_envs, n_obstacles, radius = 16, 80, 6.0  # [m]
    obstacles = np.concatenate(
        [
            ellipse_quads(rng, n_envs * n_obstacles // 2, spread=20.0),
            rectangles(rng, n_envs * n_obstacles // 2, spread=20.0),
        ]
    )
    obstacles = rng.permutation(obstacles).reshape(n_envs, n_obstacles, 4, 2)
    mask = rng.uniform(size=(n_envs, n_obstacles)) < 0.9
    obstacles[~mask] = np.nan  # padding may hold anything
    poses = random_poses(rng, n_envs, spread=10.0)
    kept, kept_mask = cull_obstacles(poses[:, :2], radius, obstacles, mask)
    assert kept.shape[1] < n_obstacles  # it dropped something
    for n in range(n_envs):
        point = shapely.Point(poses[n, :2])
        near = {
            m for m in np.flatnonzero(mask[n]) if shapely.Polygon(obstacles[n, m]).distance(point) <= radius
        }
        # each kept quad is one of row n's valid ones, its box within the radius
        rows = kept[n][kept_mask[n]]
        matches = [np.flatnonzero(np.all(np.isclose(obstacles[n], q), axis=(1, 2)) & mask[n]) for q in rows]
        assert all(len(m) == 1 for m in matches)
        kept_ids = {int(m[0]) for m in matches}
        assert near <= kept_ids
        lo, hi = obstacles[n, sorted(kept_ids)].min(1), obstacles[n, sorted(kept_ids)].max(1)
        gap = np.maximum(np.maximum(lo - poses[n, :2], poses[n, :2] - hi), 0.0)
        assert np.all(np.hypot(*gap.T) <= radius)
    lidar = cast_lidar(poses, obstacles, mask, max_range=radius)
    assert np.array_equal(lidar, cast_lidar(poses, kept, kept_mask, max_range=radius))
    bev = dict(shape=(16, 16), resolution=0.5, supersample=3)  # 8 m square: corners 5.66 m away
    assert np.array_equal(
        rasterize_bev(poses, obstacles, mask, **bev), rasterize_bev(poses, kept, kept_mask, **bev)
    )
    # sample poses whose footprints lie within the radius: rear axle 1 m around the point, 3.5 m reach
    near_poses = poses[:, None, :] + np.concatenate(
        [rng.uniform(-0.7, 0.7, (n_envs, 32, 2)), rng.uniform(-np.pi, np.pi, (n_envs, 32, 1))], axis=-1
    )
    for kernel in KERNELS:
        full = poses_collide(near_poses, PAPER_SUV, obstacles, mask, kernel=kernel)
        assert full.any() and not full.all()
        assert np.array_equal(full, poses_collide(near_poses, PAPER_SUV, kept, kept_mask, kernel=kernel))
