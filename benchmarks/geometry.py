"""Throughput of drip_lite.geometry next to a shapely reference, measured side by side on one core.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/geometry.py [--envs 256] [--repeat 7]

Scenes are synthetic bay-parking lots built here (so the numbers do not move when the scene
generator changes): a row of 4 parked cars with a free slot in the middle, a row of 4 across a 7 m
aisle, 4 boundary walls and 0-3 random posts/boxes, i.e. 12-15 obstacles padded to M = 15 with the
mask. Poses are the paper's SUV in the aisle; the P = 50 or 150 poses per env lie along a random
5 m constant-curvature arc (what the sub-steps of an action or a Reeds-Shepp path's samples check).
Each figure is the best of ``--repeat`` runs; the shapely side loops over envs and is vectorised
inside an env. ``poses_collide``, ``cast_lidar`` and ``rasterize_bev`` are timed with both of their
implementations (``kernel="numba"``, the default, and ``kernel="numpy"``, the array programs); the BEV
twice, at 64 x 64 cells of 0.25 m with the centre rule and as the env draws it (32 x 32 of 0.5 m, 3 x 3
samples per cell). The ratio line reads shapely time / drip_lite time (the default kernel).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import shapely

from drip_lite.geometry import bev_cell_centres, cast_lidar, footprints_collide, poses_collide, rasterize_bev
from drip_lite.vehicle import PAPER_SUV, step_poses


def rectangle(cx, cy, length, width, heading):
    """(..., 4, 2) CCW rectangles centred at (cx, cy) [m] with ``length`` along ``heading`` [rad]."""
    local = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    lx, ly = local[:, 0] * np.asarray(length)[..., None], local[:, 1] * np.asarray(width)[..., None]
    cos, sin = np.cos(heading)[..., None], np.sin(heading)[..., None]
    return np.stack(
        [np.asarray(cx)[..., None] + cos * lx - sin * ly, np.asarray(cy)[..., None] + sin * lx + cos * ly], -1
    )


def synthetic_lots(rng: np.random.Generator, n_envs: int):
    """obstacles (N, 15, 4, 2), mask (N, 15): bay lots around a slot at the origin (module docstring)."""
    car_l, car_w = PAPER_SUV.length, PAPER_SUV.width
    slot_w = car_w + rng.uniform(0.4, 1.2, n_envs)  # [m] bay width, ISO-20900-like range
    aisle = 7.0  # [m]
    jitter = lambda: rng.uniform(-0.15, 0.15, n_envs)  # noqa: E731  [m] parked cars are not aligned
    quads = []
    for side in (-2, -1, 1, 2):  # parked cars left and right of the slot, bay orientation (heading up)
        cx = np.sign(side) * (slot_w / 2 + (abs(side) - 0.5) * slot_w) + jitter()
        quads.append(
            rectangle(cx, car_l / 2 + jitter(), np.full(n_envs, car_l), car_w, np.pi / 2 + jitter() / 3)
        )
    for k in range(4):  # the row across the aisle
        cx = (k - 1.5) * slot_w + jitter()
        quads.append(
            rectangle(cx, car_l + aisle + car_l / 2 + jitter(), np.full(n_envs, car_l), car_w, np.pi / 2)
        )
    top = 2 * car_l + aisle
    walls = [
        (0.0, -0.25, 30.0, 0.5, 0.0),
        (0.0, top + 0.25, 30.0, 0.5, 0.0),
        (-15.25, top / 2, top, 0.5, np.pi / 2),
    ]
    walls.append((15.25, top / 2, top, 0.5, np.pi / 2))
    for cx, cy, length, width, heading in walls:
        quads.append(
            rectangle(
                np.full(n_envs, cx),
                np.full(n_envs, cy),
                np.full(n_envs, length),
                width,
                np.full(n_envs, heading),
            )
        )
    for _ in range(3):  # random posts and boxes in the aisle
        quads.append(
            rectangle(
                rng.uniform(-12, 12, n_envs),
                rng.uniform(car_l + 1.0, car_l + aisle - 1.0, n_envs),
                rng.uniform(0.2, 1.5, n_envs),
                rng.uniform(0.2, 1.0, n_envs),
                rng.uniform(-np.pi, np.pi, n_envs),
            )
        )
    obstacles = np.stack(quads, axis=1)
    mask = np.ones(obstacles.shape[:2], dtype=bool)
    mask[:, -3:] = rng.uniform(size=(n_envs, 3)) < 0.5  # 0-3 extras per scene
    return obstacles, mask


def aisle_poses(rng: np.random.Generator, n_envs: int, n_poses: int) -> np.ndarray:
    """(N, P, 3) rear-axle poses along a random arc of 5 m starting in the aisle."""
    # along the aisle (x), either way, within 0.6 rad: most poses are free, some touch a parked car
    heading = rng.choice([0.0, np.pi], n_envs) + rng.uniform(-0.6, 0.6, n_envs)
    start = np.column_stack([rng.uniform(-8, 8, n_envs), rng.uniform(7.0, 9.0, n_envs), heading])
    steer = rng.uniform(-PAPER_SUV.max_steer, PAPER_SUV.max_steer, n_envs)
    lengths = rng.choice([-1.0, 1.0], n_envs)[:, None] * np.linspace(0.0, 5.0, n_poses)  # [m]
    return step_poses(start[:, None, :], lengths, steer[:, None], PAPER_SUV)


def best_time(fn, repeat: int) -> float:
    fn()  # warm up caches and lazy imports
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def shapely_collide(footprints, obstacles, mask):
    out = np.zeros(footprints.shape[:2], dtype=bool)
    for env in range(footprints.shape[0]):
        feet = shapely.polygons(footprints[env])
        obst = shapely.polygons(obstacles[env][mask[env]])
        out[env] = shapely.intersects(feet[:, None], obst[None, :]).any(axis=1)
    return out


def shapely_lidar(poses, obstacles, mask, n_rays=36, max_range=10.0, offset=0.0):
    origins = poses[:, :2] + offset * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
    out = np.empty((poses.shape[0], n_rays))
    for env in range(poses.shape[0]):
        angles = poses[env, 2] + 2 * np.pi * np.arange(n_rays) / n_rays
        tips = origins[env] + max_range * np.column_stack([np.cos(angles), np.sin(angles)])
        rays = shapely.linestrings(np.stack([np.broadcast_to(origins[env], tips.shape), tips], axis=1))
        scene = shapely.union_all(shapely.polygons(obstacles[env][mask[env]]))
        distance = shapely.distance(shapely.points(origins[env]), shapely.intersection(rays, scene))
        out[env] = np.where(np.isnan(distance), max_range, distance)
    return out


def shapely_bev(cell_centres, obstacles, mask):
    out = np.empty(cell_centres.shape[:3], dtype=np.uint8)
    for env in range(cell_centres.shape[0]):
        scene = shapely.union_all(shapely.polygons(obstacles[env][mask[env]]))
        out[env] = shapely.intersects_xy(scene, cell_centres[env, ..., 0], cell_centres[env, ..., 1])
    return out


def report(
    title: str,
    unit: str,
    count: int,
    ours: float,
    reference: float | None,
    ref_name: str,
    agree: str,
    ours_numpy: float | None = None,
):
    print(title)
    print(f"  drip_lite (numba kernel)    {count / ours:12,.0f} {unit}/s   {ours * 1e3:8.3f} ms per call")
    if ours_numpy is not None:
        rate, ms = count / ours_numpy, ours_numpy * 1e3
        print(f"  drip_lite (numpy arrays)    {rate:12,.0f} {unit}/s   {ms:8.3f} ms per call")
    if reference is not None:
        print(f"  {ref_name:27s} {count / reference:12,.0f} {unit}/s   {reference * 1e3:8.3f} ms per call")
        print(f"  ratio                       {reference / ours:12.1f}x   {agree}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n_envs = args.envs
    obstacles, mask = synthetic_lots(rng, n_envs)
    offset = PAPER_SUV.centre_offset
    threads = os.environ.get("OMP_NUM_THREADS", "unset")
    print(
        f"drip_lite.geometry benchmark: N = {n_envs} envs, M = {obstacles.shape[1]} obstacles "
        f"({mask.sum(1).mean():.1f} valid on average), OMP_NUM_THREADS={threads}, best of {args.repeat}\n"
    )

    for n_poses in (1, 50, 150):
        poses = aisle_poses(rng, n_envs, n_poses)
        feet = PAPER_SUV.footprint(poses)
        ours = footprints_collide(feet, obstacles, mask)
        from_poses = poses_collide(poses, PAPER_SUV, obstacles, mask)
        reference = shapely_collide(feet, obstacles, mask)
        t_ours = best_time(lambda feet=feet: footprints_collide(feet, obstacles, mask), args.repeat)
        t_poses = best_time(lambda poses=poses: poses_collide(poses, PAPER_SUV, obstacles, mask), args.repeat)
        t_poses_np = best_time(
            lambda poses=poses: poses_collide(poses, PAPER_SUV, obstacles, mask, kernel="numpy"), args.repeat
        )
        t_ref = best_time(lambda feet=feet: shapely_collide(feet, obstacles, mask), max(1, args.repeat // 3))
        agree = (
            f"{int((ours != reference).sum())} + {int((from_poses != reference).sum())} disagreements, "
            f"{ours.mean():.1%} colliding"
        )
        count = n_envs * n_poses
        print(f"collision  P = {n_poses} poses per env ({count:,} footprints)")
        for name, seconds in (
            ("footprints_collide", t_ours),
            ("poses_collide (numba)", t_poses),
            ("poses_collide (numpy)", t_poses_np),
            ("shapely (loop over envs)", t_ref),
        ):
            print(f"  {name:27s} {count / seconds:12,.0f} footprints/s   {seconds * 1e3:8.3f} ms per call")
        print(f"  ratio                       {t_ref / t_ours:6.1f}x / {t_ref / t_poses:.1f}x   {agree}")

    poses = aisle_poses(rng, n_envs, 1)[:, 0]
    lidar = cast_lidar(poses, obstacles, mask, origin_offset=offset)
    t_ours = best_time(lambda: cast_lidar(poses, obstacles, mask, origin_offset=offset), args.repeat)
    t_np = best_time(
        lambda: cast_lidar(poses, obstacles, mask, origin_offset=offset, kernel="numpy"), args.repeat
    )
    reference = shapely_lidar(poses, obstacles, mask, offset=offset)
    t_ref = best_time(lambda: shapely_lidar(poses, obstacles, mask, offset=offset), 1)
    agree = f"max |difference| {np.abs(lidar - reference).max():.2g} m"
    report(
        "cast_lidar  36 rays, 10 m", "scans", n_envs, t_ours, t_ref, "shapely (loop over envs)", agree, t_np
    )

    bev = rasterize_bev(poses, obstacles, mask, origin_offset=offset)
    t_ours = best_time(lambda: rasterize_bev(poses, obstacles, mask, origin_offset=offset), args.repeat)
    t_np = best_time(
        lambda: rasterize_bev(poses, obstacles, mask, origin_offset=offset, kernel="numpy"), args.repeat
    )
    centres = bev_cell_centres(poses, origin_offset=offset)
    reference = shapely_bev(centres, obstacles, mask)
    t_ref = best_time(lambda: shapely_bev(centres, obstacles, mask), 1)
    agree = f"{int((bev != reference).sum())} of {bev.size:,} cells differ, {bev.mean():.1%} occupied"
    report(
        "rasterize_bev  64 x 64 @ 0.25 m",
        "rasters",
        n_envs,
        t_ours,
        t_ref,
        "shapely (loop over envs)",
        agree,
        t_np,
    )

    # The env's raster: 32 x 32 cells of 0.5 m, a cell 1 when any of its 3 x 3 sample points is covered
    # (EnvConfig.bev_supersample); the reference tests the sample points, the 96 x 96 cell centres at
    # 0.5 / 3 m, with shapely and ORs each 3 x 3 block.
    env_bev = dict(shape=(32, 32), resolution=0.5, origin_offset=offset, supersample=3)
    bev = rasterize_bev(poses, obstacles, mask, **env_bev)
    t_ours = best_time(lambda: rasterize_bev(poses, obstacles, mask, **env_bev), args.repeat)
    t_np = best_time(lambda: rasterize_bev(poses, obstacles, mask, **env_bev, kernel="numpy"), args.repeat)
    samples = bev_cell_centres(poses, (96, 96), 0.5 / 3, origin_offset=offset)

    def shapely_bev_supersampled():
        return shapely_bev(samples, obstacles, mask).reshape(n_envs, 32, 3, 32, 3).max(axis=(2, 4))

    reference = shapely_bev_supersampled()
    t_ref = best_time(shapely_bev_supersampled, 1)
    agree = f"{int((bev != reference).sum())} of {bev.size:,} cells differ, {bev.mean():.1%} occupied"
    report(
        "rasterize_bev  32 x 32 @ 0.5 m, 3 x 3 samples per cell (the env's)",
        "rasters",
        n_envs,
        t_ours,
        t_ref,
        "shapely (loop over envs)",
        agree,
        t_np,
    )

    # What one batched env step spends here: a 5-sub-step collision check plus the observation.
    sub = aisle_poses(rng, n_envs, 5)

    def observation_step(k=slice(None), kernel="numba"):
        poses_collide(sub[k], PAPER_SUV, obstacles[k], mask[k], kernel=kernel)
        cast_lidar(poses[k], obstacles[k], mask[k], origin_offset=offset, kernel=kernel)
        rasterize_bev(poses[k], obstacles[k], mask[k], origin_offset=offset, kernel=kernel)

    print("poses_collide (5 sub-steps) + lidar + BEV, per env step")
    for kernel in ("numba", "numpy"):
        t_batch = best_time(lambda kernel=kernel: observation_step(kernel=kernel), args.repeat)
        t_single = best_time(lambda kernel=kernel: observation_step(slice(0, 1), kernel), args.repeat * 20)
        for label, seconds, count in (
            (f"batched N = {n_envs} ({kernel})", t_batch, n_envs),
            (f"single env N = 1 ({kernel})", t_single, 1),
        ):
            print(f"  {label:27s} {seconds * 1e3:8.3f} ms   = {count / seconds:10,.0f} env-steps/s")


if __name__ == "__main__":
    main()
