"""The simulated car: its rectangle, its turning limit, and the kinematic bicycle model of Eq. (2)
(the paper's kinematic model, an unlabelled `align`; ARCHITECTURE.md has the equation map).

Paper, Sec. III-A: the pose P_t = (x_t, y_t, theta_t) is the **rear-axle centre** and the heading, and
the transition is the kinematic model

    P_{t+1} = (x + v cos(theta) dt,  y + v sin(theta) dt,  theta + v / L tan(delta) dt),     Eq. (2)

with L the wheelbase. The action of Sec. V-A is a *path increment* s = v dt and a steering angle delta.
Eq. (2) is an Euler step; at constant steering the exact solution is an arc of constant curvature
kappa = tan(delta) / L, which :func:`step_poses` integrates in closed form (a straight line when
delta = 0, without dividing by zero). Pictured in notebooks/01_parking_world.ipynb (kinematics).

Vehicle used for the reproduction (``PAPER_SUV``)
--------------------------------------------------
Sec. V-A gives length 4.52 m, width 1.86 m and a minimum turning radius of 6.27 m, nothing else. We
read 6.27 m as the usual automotive figure, the *curb-to-curb* radius: the circle traced by the outer
front wheel's contact point at full lock. The paper does not say so; this reading is the one a car's
data sheet means by "minimum turning radius", and it is the reading under which a 4.5 m SUV is an
ordinary car: 6.27 m curb-to-curb is a 12.5 m turning circle, at the large end for SUVs, whereas
6.27 m at the rear axle would put the outer front wheel on a 7.6 m radius (a 15 m circle, a van's).
The remaining numbers are ours, stated so they can be changed in one place:

- wheelbase L = 2.80 m, the same as HOPE's car (Jiang et al. 2025), the benchmark the paper runs on;
- track width (wheel centre to wheel centre) T = 1.60 m, i.e. 0.86 of the body width, typical of
  SUVs of this size (tyres sit inside the body);
- overhangs: HOPE's car splits its 1.889 m of overhang 0.960 front : 0.929 rear; the same split of
  this car's 4.52 - 2.80 = 1.72 m gives rear 0.846 m, front 0.874 m.

The turning centre lies on the rear-axle line, R to the side of the rear-axle centre; the outer
front wheel is L ahead of that line and R + T/2 to the side, so the curb radius is
R_curb = sqrt((R + T/2)^2 + L^2) and the rear-axle radius is

    R = sqrt(R_curb^2 - L^2) - T/2 = sqrt(6.27^2 - 2.80^2) - 0.80 = 5.610 - 0.800 = 4.810 m,

i.e. a maximum (bicycle) steering angle delta_max = atan(L / R) = atan(2.80 / 4.810) = 0.5272 rad
(30.2 deg). For comparison, other readings of the same 6.27 m: at the rear-axle centre R = 6.27 m
(delta_max = 0.420 rad); at the outer front body corner (wall-to-wall) R = 4.15 m; at the body's
centre (1.41 m ahead of the rear axle) R = 6.11 m. HOPE's own car (``HOPE_VEHICLE``, 4.69 x 1.94 m, L = 2.8 m,
delta_max = 0.75 rad) turns on R = 3.00 m at the rear axle, much tighter than either reading.
:func:`rear_axle_radius_from_curb_radius` is the formula above; ``PAPER_SUV`` is built with it.

Sub-steps and swept collisions
------------------------------
A step is collision-checked on poses along its arc (:func:`arc_poses`). Checking poses alone can let
a corner jump over a thin obstacle, so the spacing is bounded by the travel of the *farthest* point of
the footprint, rotation included (:func:`point_travel_per_metre`, :func:`substeps_for`): if no point of
the car moves more than d between consecutive checked poses, then, because on one arc every point
has covered the same fraction of its own path, every footprint in between lies within d / 2 of one
of the two checked footprints. So an obstacle that the continuous sweep touches but no checked pose
touches comes within d / 2 of a checked footprint, and checking the start pose and every sub-pose
with footprints inflated by ``margin = d / 2`` never misses a collision (at the price of reporting
some near misses). Without the inflation, a corner can jump right across an obstacle only if the
obstacle is thinner than d along the corner's path, and whatever part of an obstacle a missed sweep
touches lies within d / 2 of a checked footprint; so keep d below the thinnest obstacle of the
scenes and read d / 2 as the collision check's resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "HOPE_VEHICLE",
    "PAPER_SUV",
    "PAPER_SUV_REAR_AXLE_RADIUS",
    "Vehicle",
    "arc_poses",
    "body_ray_lengths",
    "point_travel_per_metre",
    "rear_axle_radius_from_curb_radius",
    "step_poses",
    "substeps_for",
    "row_substep_poses",
    "wrap_angle",
]


def _positive(name: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"Vehicle.{name} is {value!r}; expected a positive finite number")


@dataclass(frozen=True)
class Vehicle:
    """A rectangular car steered like a bicycle about its rear-axle centre (Sec. III-A, Eq. (2)).

    Body frame: origin at the rear-axle centre, x forward, y to the left. The rectangle spans
    x in [-rear_overhang, wheelbase + front_overhang], y in [-width / 2, width / 2].
    """

    length: float
    """bumper to bumper [m]"""
    width: float
    """body width, mirrors excluded [m]"""
    wheelbase: float
    """rear axle to front axle, L of Eq. (2) [m]"""
    rear_overhang: float
    """rear axle to rear bumper [m]"""
    max_steer: float
    """largest |delta| of the bicycle model's front wheel [rad]"""

    def __post_init__(self) -> None:
        for name in ("length", "width", "wheelbase", "max_steer"):
            _positive(name, getattr(self, name))
        if not (np.isfinite(self.rear_overhang) and self.rear_overhang >= 0):
            raise ValueError(f"Vehicle.rear_overhang is {self.rear_overhang!r}; expected a number >= 0 [m]")
        if self.front_overhang < 0:
            raise ValueError(
                f"Vehicle: wheelbase + rear_overhang = {self.wheelbase + self.rear_overhang!r} m exceeds "
                f"length {self.length!r} m; the axles must lie inside the body"
            )
        if self.max_steer >= np.pi / 2:
            raise ValueError(f"Vehicle.max_steer is {self.max_steer!r}; expected a value below pi/2 rad")

    @property
    def front_overhang(self) -> float:
        """front axle to front bumper [m]"""
        return self.length - self.wheelbase - self.rear_overhang

    @property
    def max_curvature(self) -> float:
        """curvature of the tightest arc of the rear-axle centre, tan(max_steer) / wheelbase [1/m]"""
        return float(np.tan(self.max_steer) / self.wheelbase)

    @property
    def min_turning_radius(self) -> float:
        """radius of the tightest circle of the rear-axle centre, wheelbase / tan(max_steer) [m]"""
        return float(self.wheelbase / np.tan(self.max_steer))

    @property
    def centre_offset(self) -> float:
        """distance from the rear-axle centre forward to the rectangle's centre [m]"""
        return self.length / 2 - self.rear_overhang

    @property
    def bounding_radius(self) -> float:
        """radius of the smallest circle about the rear-axle centre that holds the body [m]"""
        reach = max(self.wheelbase + self.front_overhang, self.rear_overhang)  # [m]
        return float(np.hypot(reach, self.width / 2))

    @property
    def half_diagonal(self) -> float:
        """radius of the smallest circle about the rectangle's centre that holds the body [m]"""
        return float(np.hypot(self.length / 2, self.width / 2))

    def body_corners(self, margin: float = 0.0) -> np.ndarray:
        """(4, 2) corners in the body frame, counter-clockwise from the rear right; ``margin`` [m]
        grows the rectangle on every side."""
        rear = -self.rear_overhang - margin  # [m]
        front = self.wheelbase + self.front_overhang + margin  # [m]
        half_width = self.width / 2 + margin  # [m]
        return np.array(
            [[rear, -half_width], [front, -half_width], [front, half_width], [rear, half_width]],
            dtype=np.float64,
        )

    def footprint(self, poses: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """World corners (..., 4, 2) of the body at rear-axle poses (..., 3) = (x, y, theta).

        Corners are counter-clockwise (rear right, front right, front left, rear left), the
        orientation :mod:`drip_lite.geometry` expects. ``margin`` [m] inflates the rectangle, e.g.
        by half the sub-step point travel for a conservative swept check (module docstring).
        """
        poses = _as_poses(poses, "poses")
        if not (np.isfinite(margin) and margin > -min(self.width, self.length) / 2):
            raise ValueError(f"margin is {margin!r}; expected a finite number above -width/2 [m]")
        corners = self.body_corners(margin)  # (4, 2) body frame [m]
        cos = np.cos(poses[..., 2])[..., None]
        sin = np.sin(poses[..., 2])[..., None]
        world_x = poses[..., 0, None] + cos * corners[:, 0] - sin * corners[:, 1]
        world_y = poses[..., 1, None] + sin * corners[:, 0] + cos * corners[:, 1]
        return np.stack([world_x, world_y], axis=-1)

    def centres(self, poses: np.ndarray) -> np.ndarray:
        """World position (..., 2) of the rectangle's centre for rear-axle poses (..., 3)."""
        poses = _as_poses(poses, "poses")
        offset = self.centre_offset  # [m] along the heading
        return poses[..., :2] + offset * np.stack([np.cos(poses[..., 2]), np.sin(poses[..., 2])], axis=-1)


def body_ray_lengths(vehicle: Vehicle, n_rays: int = 36, origin_offset: float | None = None) -> np.ndarray:
    """Distance (n_rays,) [m] from the sensor to the car's own body edge along each lidar ray of
    :func:`drip_lite.geometry.cast_lidar` (ray j at heading + 2 pi j / n_rays, counter-clockwise).

    The sensor sits ``origin_offset`` [m] ahead of the rear axle (default: the rectangle's centre,
    ``vehicle.centre_offset``) and must lie inside the body. Subtracting these lengths from a lidar
    scan gives the clearance between the body and the obstacles, the form in which HOPE feeds its
    lidar to the policy. Each ray leaves the rectangle through the nearer of the two slab walls it
    heads for: t = min((x_wall - x0) / cos, (y_wall - y0) / sin).
    """
    if isinstance(n_rays, bool) or not isinstance(n_rays, int | np.integer) or n_rays < 1:
        raise ValueError(f"n_rays is {n_rays!r}; expected a positive integer")
    offset = vehicle.centre_offset if origin_offset is None else float(origin_offset)
    rear, front = -vehicle.rear_overhang, vehicle.wheelbase + vehicle.front_overhang  # [m] body frame
    if not (rear < offset < front):
        raise ValueError(
            f"origin_offset is {offset!r} m; expected a sensor inside the body ({rear}, {front})"
        )
    angles = 2 * np.pi * np.arange(n_rays) / n_rays
    cos, sin = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        along = np.where(cos > 0, (front - offset) / cos, np.where(cos < 0, (rear - offset) / cos, np.inf))
        across = np.where(sin != 0, (vehicle.width / 2) / np.abs(sin), np.inf)
    return np.minimum(along, across)


def rear_axle_radius_from_curb_radius(curb_radius: float, wheelbase: float, track_width: float) -> float:
    """Rear-axle-centre turning radius R [m] of a bicycle-model car whose outer front wheel traces the
    curb-to-curb radius ``curb_radius`` [m]: R = sqrt(R_curb^2 - L^2) - T/2 (module docstring)."""
    for name, value in (("curb_radius", curb_radius), ("wheelbase", wheelbase), ("track_width", track_width)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} is {value!r}; expected a positive finite number [m]")
    if curb_radius**2 - wheelbase**2 <= (track_width / 2) ** 2:
        raise ValueError(
            f"curb_radius {curb_radius!r} m is too small for wheelbase {wheelbase!r} m and track "
            f"{track_width!r} m; the outer front wheel cannot trace it"
        )
    return float(np.sqrt(curb_radius**2 - wheelbase**2) - track_width / 2)


# Sec. V-A: 4.52 m x 1.86 m, minimum turning radius 6.27 m read as the curb-to-curb radius (docstring).
PAPER_SUV_REAR_AXLE_RADIUS = rear_axle_radius_from_curb_radius(6.27, wheelbase=2.80, track_width=1.60)
"""4.810 m: the paper's 6.27 m curb-to-curb radius seen from the rear-axle centre (module docstring)."""
PAPER_SUV = Vehicle(4.52, 1.86, 2.80, 0.846, max_steer=float(np.arctan(2.8 / PAPER_SUV_REAR_AXLE_RADIUS)))
"""The paper's SUV: rear-axle radius 4.810 m, max steer 0.5272 rad (module docstring for the reading)."""

# HOPE (Jiang et al. 2025): 4.69 x 1.94 m (front/rear overhang 0.960/0.929 m), wheelbase 2.8 m, 0.75 rad.
HOPE_VEHICLE = Vehicle(length=4.689, width=1.942, wheelbase=2.8, rear_overhang=0.929, max_steer=0.75)
"""HOPE's car: rear-axle radius 2.8 / tan(0.75) = 3.005 m."""


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angle [rad] wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=np.float64), 2 * np.pi)


def _as_poses(poses: np.ndarray, name: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim == 0 or poses.shape[-1] != 3:
        raise ValueError(f"{name} has shape {poses.shape}; expected (..., 3) = (x [m], y [m], theta [rad])")
    if not np.isfinite(poses).all():
        raise ValueError(f"{name} holds NaN or inf; expected finite poses (x [m], y [m], theta [rad])")
    return poses


def _as_finite(values: np.ndarray, name: str, unit: str) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    if not np.isfinite(values).all():
        raise ValueError(f"{name} holds NaN or inf; expected finite values [{unit}]")
    return values


def _checked_curvature(steer: np.ndarray, vehicle: Vehicle) -> np.ndarray:
    """kappa = tan(delta) / L [1/m] (Eq. (2)), refusing steering beyond the vehicle's limit."""
    steer = _as_finite(steer, "steer", "rad")
    # A hair of slack so that a path built with exactly min_turning_radius (Reeds-Shepp) passes.
    if np.any(np.abs(steer) > vehicle.max_steer * (1 + 1e-9)):
        worst = float(np.max(np.abs(steer)))
        raise ValueError(
            f"steer reaches |delta| = {worst:.6g} rad; expected |delta| <= max_steer = "
            f"{vehicle.max_steer:.6g} rad (clip normalised actions before stepping)"
        )
    return np.tan(steer) / vehicle.wheelbase


def step_poses(poses: np.ndarray, step_length: np.ndarray, steer: np.ndarray, vehicle: Vehicle) -> np.ndarray:
    """Poses (..., 3) after driving ``step_length`` [m] (signed: negative = reverse) at constant
    ``steer`` [rad] from rear-axle ``poses`` (..., 3): Eq. (2) integrated exactly.

    At constant steering the rear-axle centre runs on an arc of curvature kappa = tan(delta) / L, and
    the heading turns by dtheta = s kappa. The chord of that arc has length s sinc(dtheta / 2) and
    points along theta + dtheta / 2, which is exact for every dtheta and tends to the straight line
    s (cos theta, sin theta) as delta -> 0 with no division by zero. Heading is wrapped to (-pi, pi].
    Leading axes of the three inputs broadcast.
    """
    poses = _as_poses(poses, "poses")
    step_length = _as_finite(step_length, "step_length", "m")
    dtheta = step_length * _checked_curvature(steer, vehicle)  # [rad]
    chord = step_length * np.sinc(dtheta / (2 * np.pi))  # [m]; np.sinc(x) = sin(pi x) / (pi x)
    mid_heading = poses[..., 2] + dtheta / 2  # [rad] direction of the chord
    return np.stack(
        [
            poses[..., 0] + chord * np.cos(mid_heading),
            poses[..., 1] + chord * np.sin(mid_heading),
            wrap_angle(poses[..., 2] + dtheta),
        ],
        axis=-1,
    )


def arc_poses(
    poses: np.ndarray, step_length: np.ndarray, steer: np.ndarray, vehicle: Vehicle, n_sub: int
) -> np.ndarray:
    """The ``n_sub`` poses (..., n_sub, 3) at path lengths s k / n_sub, k = 1..n_sub, along the arc of
    :func:`step_poses`; the last equals ``step_poses(poses, step_length, steer, vehicle)``. The start
    pose is not repeated. Use :func:`substeps_for` to choose ``n_sub`` (one value for the batch: take
    the max over environments)."""
    if isinstance(n_sub, bool) or not isinstance(n_sub, int | np.integer) or n_sub < 1:
        raise ValueError(f"n_sub is {n_sub!r}; expected a positive integer")
    poses = _as_poses(poses, "poses")
    step_length = _as_finite(step_length, "step_length", "m")
    steer = np.asarray(steer, dtype=np.float64)
    fractions = np.arange(1, n_sub + 1, dtype=np.float64) / n_sub
    return step_poses(poses[..., None, :], step_length[..., None] * fractions, steer[..., None], vehicle)


def point_travel_per_metre(steer: np.ndarray, vehicle: Vehicle, margin: float = 0.0) -> np.ndarray:
    """Largest distance (...) [m] any point of the footprint (inflated by ``margin`` [m]) travels per
    metre of rear-axle path at steering ``steer`` [rad].

    A body point at (b_x, b_y) in the body frame turns about the instantaneous centre (0, 1/kappa), so
    per metre of path it travels |kappa| * hypot(b_x, 1/kappa - b_y) = hypot(kappa b_x, 1 - kappa b_y).
    That is convex in the point, hence largest at a corner: the far end (max of front reach and rear
    overhang) on the outer side, giving hypot(|kappa| x_far, 1 + |kappa| w/2) -- exactly 1 on a
    straight line, and always >= 1.
    """
    kappa = np.abs(_checked_curvature(steer, vehicle))  # [1/m]
    x_far = max(vehicle.wheelbase + vehicle.front_overhang, vehicle.rear_overhang) + margin  # [m]
    half_width = vehicle.width / 2 + margin  # [m]
    return np.hypot(kappa * x_far, 1 + kappa * half_width)


def substeps_for(
    step_length: np.ndarray, steer: np.ndarray, vehicle: Vehicle, max_point_travel: float
) -> np.ndarray:
    """Number of sub-steps (..., int64, >= 1) such that no point of the footprint travels more than
    ``max_point_travel`` [m] (arc length, so also straight-line displacement) between consecutive
    poses of ``arc_poses(..., n_sub)``, the start pose included. See the module docstring for what the
    bound guarantees about obstacles between checked poses."""
    if not (np.isfinite(max_point_travel) and max_point_travel > 0):
        raise ValueError(f"max_point_travel is {max_point_travel!r}; expected a positive number [m]")
    step_length = _as_finite(step_length, "step_length", "m")
    travel = np.abs(step_length) * point_travel_per_metre(steer, vehicle)  # [m] farthest point, whole step
    # The 1e-12 keeps an exact multiple (e.g. 1.0 m in 0.25 m pieces) from gaining a sub-step to rounding.
    return np.maximum(np.ceil(travel / max_point_travel - 1e-12), 1).astype(np.int64)


def row_substep_poses(
    poses: np.ndarray, step_length: np.ndarray, steer: np.ndarray, vehicle: Vehicle, max_point_travel: float
) -> tuple[np.ndarray, np.ndarray]:
    """The collision-checked sub-poses of one step per row: row i of ``poses`` (N, 3) drives
    ``step_length[i]`` [m] at ``steer[i]`` [rad] in :func:`substeps_for` pieces of its own, so a row's
    checks do not depend on the other rows of the batch (rows with fewer pieces repeat their end pose).
    Returns (sub-poses (N, S, 3), fractions of the step (N, S) in (0, 1]), S the most pieces of any row.
    ``poses`` may also be one (3,) pose shared by every row."""
    n_row = substeps_for(step_length, steer, vehicle, max_point_travel)  # (N,)
    n_sub = int(n_row.max())
    frac = np.minimum(np.arange(1, n_sub + 1)[None, :], n_row[:, None]) / n_row[:, None]  # (N, S)
    start = np.asarray(poses, dtype=np.float64)
    start = start if start.ndim == 1 else start[:, None, :]
    return step_poses(start, step_length[:, None] * frac, steer[:, None], vehicle), frac
