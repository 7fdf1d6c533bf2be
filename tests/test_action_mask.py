"""The lidar action mask (drip_lite.action_mask): what it reads from the lidar, what it lets through."""

from __future__ import annotations

import numpy as np
import pytest

from drip_lite.action_mask import LidarMaskedPolicy, lidar_points, masked_choice, safe_fraction
from drip_lite.env import COLLISION, EnvConfig, ParkingCore
from drip_lite.geometry import cast_lidar
from drip_lite.policy import RandomPolicy
from drip_lite.scenes import load_scenes, rectangle
from drip_lite.vehicle import PAPER_SUV

CFG = EnvConfig()
OFF = PAPER_SUV.centre_offset  # [m] lidar ahead of the rear axle


def _lidar(obstacles: np.ndarray, pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    obs = np.asarray(obstacles, dtype=np.float64)[None]
    return cast_lidar(
        np.array([pose], dtype=np.float64), obs, np.ones(obs.shape[:2], bool), origin_offset=OFF
    ).astype(np.float64)


def test_lidar_points_lie_at_the_measured_distance_and_misses_are_far_away():
    wall = rectangle(OFF + 3.0 + 0.5, 0.0, 1.0, 20.0)  # a wall 3 m ahead of the sensor [m]
    lidar = _lidar([wall])
    pts = lidar_points(lidar)[0]
    rays = pts[: CFG.lidar_rays]
    assert np.allclose(rays[0], [3.0, 0.0], atol=1e-4)
    assert np.allclose(
        np.linalg.norm(rays, axis=1)[lidar[0] < CFG.lidar_range], lidar[0][lidar[0] < CFG.lidar_range]
    )
    assert (np.linalg.norm(rays[lidar[0] >= CFG.lidar_range], axis=1) > 1e5).all()
    near = pts[np.abs(pts[:, 1]) < 2.0]  # away from the face's ends (seen by one ray only: bulged)
    assert len(near) > 40 and np.allclose(near[:, 0], 3.0, atol=1e-3)  # a flat face stays flat


def test_lidar_points_recover_a_box_corner_between_two_rays():
    # a box whose corner points at the sensor between rays 0 and 1 (0 and 10 deg), about 2.5 m away
    corner_angle = np.deg2rad(5.0)
    corner = 2.5 * np.array([np.cos(corner_angle), np.sin(corner_angle)])  # ego frame [m]
    phi = corner_angle - np.pi / 4  # the square's diagonal from that vertex points away from the car
    rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    box = corner + np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float) @ rot.T + [OFF, 0.0]  # world, CCW
    lidar = _lidar([box])
    pts = lidar_points(lidar)[0]
    gap = np.min(np.linalg.norm(pts - corner, axis=1))
    ray_only = np.min(np.linalg.norm(pts[: CFG.lidar_rays] - corner, axis=1))
    assert ray_only > 0.1  # the rays alone miss the corner by more than 10 cm
    assert gap < 0.02  # the face intersection finds it


def test_safe_fraction_is_one_in_free_space_and_stops_before_a_wall():
    far = np.full((3, CFG.lidar_rays), CFG.lidar_range)
    assert np.allclose(safe_fraction(np.array([[1, 0], [-1, 1], [0.3, -1]]), far), 1.0)
    front = PAPER_SUV.wheelbase + PAPER_SUV.front_overhang  # [m] rear axle to front bumper
    wall = rectangle(front + 0.6 + 0.5, 0.0, 1.0, 20.0)  # 0.6 m ahead of the bumper
    lidar = np.repeat(_lidar([wall]), 3, axis=0)
    f = safe_fraction(np.array([[1.0, 0.0], [-1.0, 0.0], [0.3, 0.0]]), lidar, margin=0.05)
    s_max = CFG.max_step_length
    assert f[0] < 0.6 / s_max + 1e-9 and f[0] >= (0.6 - 0.05 - CFG.substep_travel) / s_max - 1e-9
    assert f[1] == 1.0 and f[2] == 1.0  # reversing and a 0.375 m creep are free


def test_safe_fraction_agrees_with_the_env_on_most_steps_of_real_scenes():
    """On val scenes, random actions: what the mask calls fully safe rarely collides in the env, and it
    flags most of the colliding steps (it reads 36 rays, not the map, so not all)."""
    scenes = load_scenes("data/scenes/val.json")
    rng = np.random.default_rng(0)
    n = len(scenes)
    core = ParkingCore(scenes, n, analytic_expansion=False)
    core.reset(np.arange(n), np.arange(n))
    safe, hit = [], []
    for _ in range(4):
        a = rng.uniform(-1, 1, size=(n, 2))
        safe.append(safe_fraction(a, core.observe()["lidar"], margin=0.05) >= 1.0)
        core.step(a)
        hit.append(core.status == COLLISION)
        ended = np.flatnonzero(core.status != 0)
        core.reset(ended, ended)
    safe, hit = np.concatenate(safe), np.concatenate(hit)
    assert hit.sum() >= 20
    assert (~safe[hit]).mean() >= 0.8  # most colliding steps are flagged
    assert hit[safe].mean() <= 0.05  # few steps called safe collide


def test_masked_choice_keeps_a_safe_first_draw_and_shortens_when_nothing_is_safe():
    front = PAPER_SUV.wheelbase + PAPER_SUV.front_overhang
    wall = rectangle(front + 0.6 + 0.5, 0.0, 1.0, 20.0)
    lidar = np.concatenate([np.full((1, CFG.lidar_rays), CFG.lidar_range), _lidar([wall])])
    obs = {"lidar": lidar, "target": np.zeros((2, 6))}
    calls = []

    def draw(sub):
        calls.append(len(sub["lidar"]))
        return np.tile([1.0, 0.0], (len(sub["lidar"]), 1))  # always full speed ahead

    a, f = masked_choice(draw, obs, proposals=4)
    assert calls == [2, 1, 1, 1]  # only the blocked row draws again
    assert np.allclose(a[0], [1.0, 0.0]) and f[0] == 1.0
    assert a[1, 0] == pytest.approx(f[1]) and 0.0 < f[1] < 0.6 / CFG.max_step_length and a[1, 1] == 0.0


def test_masked_policy_is_reproducible_and_refuses_bad_options():
    scenes = load_scenes("data/scenes/val.json")[:4]
    core = ParkingCore(scenes, 4)
    core.reset(np.arange(4), np.arange(4))
    obs = core.observe()
    pol = LidarMaskedPolicy(RandomPolicy())
    a1 = pol.act(obs, np.random.default_rng(3))
    a2 = pol.act(obs, np.random.default_rng(3))
    assert np.array_equal(a1, a2) and pol.name == "random+mask"
    with pytest.raises(ValueError, match="proposals"):
        LidarMaskedPolicy(RandomPolicy(), proposals=0)
    with pytest.raises(ValueError, match="margin"):
        LidarMaskedPolicy(RandomPolicy(), margin=-0.1)
    with pytest.raises(ValueError, match="lidar has shape"):
        lidar_points(np.zeros((2, 5)))


def test_the_compiled_and_the_array_safe_fraction_agree():
    scenes = load_scenes("data/scenes/val.json")[::5]
    core = ParkingCore(scenes, len(scenes))
    core.reset(np.arange(len(scenes)), np.arange(len(scenes)))
    lidar = core.observe()["lidar"]
    for seed in range(3):
        a = np.random.default_rng(seed).uniform(-1, 1, size=(len(scenes), 2))
        for margin in (0.0, 0.05):
            fast = safe_fraction(a, lidar, margin=margin, kernel="numba")
            slow = safe_fraction(a, lidar, margin=margin, kernel="numpy")
            assert np.allclose(fast, slow)
    with pytest.raises(ValueError, match="kernel"):
        safe_fraction(a, lidar, kernel="cuda")
