"""A lidar action mask: HOPE's safety lever (issue 7 (b)) as a filter that every policy can wear.

HOPE (Jiang et al. 2025, ``src/model/action_mask.py``) computes, for each of 42 discrete (steering,
+-step) candidates, the largest fraction of the step that its lidar says is collision-free, and draws
the action among the candidates with weights Gaussian density x that fraction. Our methods propose
continuous actions and the diffusion ones have no density, so the rule here is one that needs only
samples, and is the same for every method in a table:

1. draw an action from the policy for each row (the policy as it is: SAC's squashed Gaussian, a
   diffusion chain, ...);
2. its lidar-safe fraction f: the share of the arc, checked at the env's own sub-step spacing, along
   which the footprint (grown by ``margin``) covers none of the obstacle points that the lidar
   observation shows (:func:`lidar_points`);
3. a row with f < 1 draws again, up to ``proposals`` draws; it plays its first draw with f = 1, or
   else the one with the largest f, its step shortened to f (the car stops short of what it sees;
   f = 0 is standing still).

What the mask knows is only the observation (36 lidar distances; the surface between neighbouring hits
filled in, with box corners between rays recovered, where HOPE interpolates its rays), so it can miss
what falls between rays: the env's own collision check still ends such an episode. It changes neither
the policy's distribution nor what the diffusion methods start from (mu_RL, sigma_RL are read from the
unmasked actor), only which of its samples is executed. Measured (notebook 10): it trades collisions
for timeouts, and does not help the prior at 36 rays.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numba import njit

from drip_lite.env import EnvConfig
from drip_lite.geometry import points_in_quads
from drip_lite.scenes import Scene
from drip_lite.vehicle import PAPER_SUV, Vehicle, row_substep_poses


def lidar_points(
    lidar: np.ndarray, config: EnvConfig | None = None, fill_gap: float = 1.5, fill: int = 4
) -> np.ndarray:
    """Obstacle points (N, R * (2 + 2 * fill), 2) [m] in the ego frame (origin at the car's centre,
    where the lidar sits; x along the heading) from lidar distances (N, R) [m].

    Rays at the lidar's range saw nothing; their points are put far away (1e6 m). Between neighbouring
    rays i, i + 1 that both hit, less than ``fill_gap`` [m] apart, the surface between them is filled
    in: c and ``fill`` points on each of the segments p_i -> c -> p_i+1, where c is where the
    obstacle's boundary most likely turns between the rays. The scenes' obstacles are polygons, so c is
    the intersection of the face through p_i-1, p_i with the face through p_i+1, p_i+2 when that point
    lies in the wedge between the two rays, on the car's side of the chord p_i p_i+1 (a convex corner:
    a parked car's corner pokes out between rays). Where the faces run on straight (within ~3 deg) or
    turn away from the car, c is the chord's midpoint. Where a face is hit by one ray only, c is the
    apex of the semicircle on the chord, on the car's side: a right-angled corner between the rays lies
    on that semicircle (Thales), so the apex bounds a box corner from the car's side.
    """
    config = config or EnvConfig()
    lidar = np.asarray(lidar, dtype=np.float64)
    if lidar.ndim != 2 or lidar.shape[1] != config.lidar_rays:
        raise ValueError(f"lidar has shape {lidar.shape}; expected (N, {config.lidar_rays}) distances [m]")
    angles = 2 * np.pi / config.lidar_rays * np.arange(config.lidar_rays)  # ego frame [rad]
    hit = lidar < config.lidar_range - 1e-6
    pts = lidar[..., None] * np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (N, R, 2)

    def shift(x, k):  # x[:, i + k] at column i (the rays are a ring)
        return np.roll(x, -k, axis=1)

    p0, p1, p2, p3 = shift(pts, -1), pts, shift(pts, 1), shift(pts, 2)
    h0, h1, h2, h3 = shift(hit, -1), hit, shift(hit, 1), shift(hit, 2)
    chord = p2 - p1
    pair = h1 & h2 & (np.linalg.norm(chord, axis=-1) < fill_gap)
    # corner c = p1 + t d1 = p2 + u d2 (faces through p0 p1 and p2 p3)
    d1, d2 = p1 - p0, p3 - p2
    cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    rel = p2 - p1
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (rel[..., 0] * d2[..., 1] - rel[..., 1] * d2[..., 0]) / cross
    corner = p1 + t[..., None] * d1
    faces = h0 & h3 & (np.linalg.norm(d1, axis=-1) < fill_gap) & (np.linalg.norm(d2, axis=-1) < fill_gap)
    # the two faces turn by more than ~3 deg: a corner, else one flat face (the chord itself)
    turns = np.abs(cross) > 0.05 * np.linalg.norm(d1, axis=-1) * np.linalg.norm(d2, axis=-1)
    # in the wedge between the rays (both cross products with the ray directions keep their sign) ...
    wedge = (p1[..., 0] * corner[..., 1] - p1[..., 1] * corner[..., 0] >= -1e-9) & (
        corner[..., 0] * p2[..., 1] - corner[..., 1] * p2[..., 0] >= -1e-9
    )
    # ... and on the origin's side of the chord (convex), no farther from it than the chord is long
    normal = np.stack([-chord[..., 1], chord[..., 0]], axis=-1)  # to the origin's side (rays run ccw)
    length = np.linalg.norm(chord, axis=-1)
    normal /= np.maximum(length[..., None], 1e-12)
    depth = ((corner - p1) * normal).sum(-1)
    convex = faces & turns & wedge & np.isfinite(depth) & (depth >= 0.0) & (depth <= length)
    apex = (p1 + p2) / 2 + normal * length[..., None] / 2  # Thales
    # faces known: the corner if convex, else the chord (a flat face, or a concave turn lying beyond it)
    c = np.where(convex[..., None], corner, np.where(faces[..., None], (p1 + p2) / 2, apex))
    s = np.arange(1, fill + 2) / (fill + 1)  # (F + 1,): leg 1 ends on c
    leg1 = p1[:, :, None] + s[None, None, :, None] * (c - p1)[:, :, None]  # (N, R, F + 1, 2)
    leg2 = c[:, :, None] + s[None, None, :-1, None] * (p2 - c)[:, :, None]  # (N, R, F, 2)
    between = np.concatenate([leg1, leg2], axis=2)
    between = np.where(pair[..., None, None], between, 1e6)
    pts = np.where(hit[..., None], pts, 1e6)
    return np.concatenate([pts, between.reshape(len(pts), -1, 2)], axis=1)


def safe_fraction(
    actions: np.ndarray,
    lidar: np.ndarray,
    vehicle: Vehicle = PAPER_SUV,
    config: EnvConfig | None = None,
    margin: float = 0.05,
    kernel: str = "numba",
) -> np.ndarray:
    """The lidar-safe fraction (N,) in [0, 1] of each normalised action (N, 2) = (step, steering): the
    largest share of its arc, at the env's sub-step spacing, along which the footprint grown by
    ``margin`` [m] contains none of :func:`lidar_points` of the matching lidar row (N, R).
    ``kernel``: "numba" (a compiled loop that stops at a row's first blocked sub-pose) or "numpy" (the
    array program); the same answers."""
    config = config or EnvConfig()
    a = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) != len(lidar):
        raise ValueError(f"actions has shape {a.shape}; expected ({len(lidar)}, 2) to match the lidar rows")
    if kernel not in ("numba", "numpy"):
        raise ValueError(f"kernel is {kernel!r}; expected 'numba' or 'numpy'")
    step = a[:, 0] * config.max_step_length  # [m]
    steer = a[:, 1] * vehicle.max_steer  # [rad]
    start = np.array([-vehicle.centre_offset, 0.0, 0.0])  # rear axle in the ego frame
    # the env's own sub-poses of the step (env.ParkingCore.step checks the same ones)
    poses, frac = row_substep_poses(start, step, steer, vehicle, config.substep_travel)  # (N, S, 3), (N, S)
    n_sub = poses.shape[1]
    pts = lidar_points(lidar, config)  # (N, P, 2)
    near = np.linalg.norm(pts, axis=-1) < vehicle.half_diagonal + config.max_step_length + margin + 0.5
    width = max(int(near.sum(axis=1).max()), 1)  # only points the step could reach matter
    order = np.argsort(~near, axis=1, kind="stable")[:, :width]
    pts = np.take_along_axis(pts, order[..., None], axis=1)  # (N, W, 2)
    if kernel == "numba":
        box = np.array(
            [
                -vehicle.rear_overhang - margin,
                vehicle.wheelbase + vehicle.front_overhang + margin,
                vehicle.width / 2 + margin,
            ]
        )
        first = _k_first_blocked(poses, pts, box)
    else:
        quads = vehicle.footprint(poses.reshape(-1, 3), margin=margin).reshape(len(a), n_sub, 4, 2)
        inside = points_in_quads(pts[:, None, :, :], quads[:, :, None, :, :])  # (N, S, W)
        blocked = inside.any(axis=-1)  # (N, S)
        first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), n_sub)  # first blocked sub-pose
    last_free = np.take_along_axis(frac, np.clip(first - 1, 0, n_sub - 1)[:, None], 1)[:, 0]
    return np.where(first >= n_sub, 1.0, np.where(first == 0, 0.0, last_free))


@njit(cache=True)
def _k_first_blocked(poses, pts, box):
    """Per row, the index of the first sub-pose (N, S, 3) whose body box (rear, front, half width in the
    rear-axle frame [m]) holds one of the row's points (N, W, 2); S where none does."""
    n, n_sub, n_pts = poses.shape[0], poses.shape[1], pts.shape[1]
    out = np.full(n, n_sub, dtype=np.int64)
    for i in range(n):
        for k in range(n_sub):
            x, y, th = poses[i, k, 0], poses[i, k, 1], poses[i, k, 2]
            c, s = np.cos(th), np.sin(th)
            hit = False
            for j in range(n_pts):
                dx, dy = pts[i, j, 0] - x, pts[i, j, 1] - y
                u = c * dx + s * dy
                v = -s * dx + c * dy
                if box[0] <= u <= box[1] and -box[2] <= v <= box[2]:
                    hit = True
                    break
            if hit:
                out[i] = k
                break
    return out


def masked_choice(
    draw: Callable[[dict[str, np.ndarray]], np.ndarray],
    obs: dict[str, np.ndarray],
    proposals: int = 8,
    margin: float = 0.05,
    vehicle: Vehicle = PAPER_SUV,
    config: EnvConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1-3 of the module docstring: ``draw(obs_rows)`` returns (K, 2) proposals for the observation
    rows it is given; a row draws again (up to ``proposals`` times) only while none of its draws is fully
    lidar-safe. Returns the played actions (N, 2) and their safe fractions before shortening (N,)."""
    n = len(obs["lidar"])
    best_a, best_f = np.zeros((n, 2)), np.full(n, -1.0)
    todo = np.arange(n)
    for _ in range(proposals):
        sub = {k: v[todo] for k, v in obs.items()}
        a = np.asarray(draw(sub), dtype=np.float64)
        f = safe_fraction(a, sub["lidar"], vehicle, config, margin)
        better = f > best_f[todo]
        best_a[todo[better]], best_f[todo[better]] = a[better], f[better]
        todo = todo[best_f[todo] < 1.0]
        if todo.size == 0:
            break
    scale = np.clip(best_f, 0.0, 1.0)
    return np.stack([np.clip(best_a[:, 0], -1, 1) * scale, np.clip(best_a[:, 1], -1, 1)], axis=1), best_f


class LidarMaskedPolicy:
    """A learned :class:`~drip_lite.evaluate.Policy` behind the lidar mask (:func:`masked_choice`)."""

    def __init__(
        self,
        policy,
        proposals: int = 8,
        margin: float = 0.05,
        vehicle: Vehicle = PAPER_SUV,
        config: EnvConfig | None = None,
    ) -> None:
        if proposals < 1:
            raise ValueError(f"proposals is {proposals!r}; expected a positive integer")
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin is {margin!r}; expected a non-negative number [m]")
        self.policy, self.proposals, self.margin = policy, int(proposals), float(margin)
        self.vehicle, self.config = vehicle, config or EnvConfig()
        self.name = f"{getattr(policy, 'name', 'policy')}+mask"
        if hasattr(policy, "n_network_evals"):
            self.n_network_evals = policy.n_network_evals
        self.shortened = 0  # steps played shortened (no draw fully safe)
        self.steps = 0

    def begin(self, rows: np.ndarray, scenes: Sequence[Scene], scene_indices: np.ndarray) -> None:
        self.policy.begin(rows, scenes, scene_indices)

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        a, f = masked_choice(
            lambda sub: self.policy.act(sub, rng), obs, self.proposals, self.margin, self.vehicle, self.config
        )
        self.shortened += int((f < 1.0).sum())
        self.steps += len(a)
        return a
