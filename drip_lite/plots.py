"""Pictures of the parking world: scenes with trajectories (successful runs yellow, failed red, as in
the paper's Figs. "visualization" and "case study", Sec. V-B), the env's ``rgb_array`` frames, and
an episode-to-GIF helper (matplotlib's PillowWriter).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import matplotlib
import numpy as np

from drip_lite.files import atomic_write
from drip_lite.scenes import Scene
from drip_lite.vehicle import PAPER_SUV, Vehicle

SUCCESS_COLOUR = "#f2c500"  # yellow, the paper's successful runs
FAILURE_COLOUR = "#d62728"  # red, the paper's failed runs
OBSTACLE_COLOUR = "#555555"
SLOT_COLOUR = "#2ca02c"


def draw_scene(
    scene: Scene,
    trajectories: Sequence[np.ndarray] | None = None,
    successes: Sequence[bool] | None = None,
    ax=None,
    vehicle: Vehicle = PAPER_SUV,
    show_start: bool = True,
    footprint_every: int = 0,
    title: str | None = None,
):
    """Draw ``scene`` (obstacles grey, slot green, goal footprint dashed, start footprint blue) and
    ``trajectories`` ((T, 3) rear-axle poses each; yellow where ``successes[i]``, red otherwise).

    ``footprint_every`` > 0 also draws the car's outline every that many poses. Returns the axes.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.5))
    xmin, ymin, xmax, ymax = scene.bounds
    ax.add_patch(
        MplPolygon(
            [[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]],
            closed=True,
            fill=False,
            edgecolor="black",
            linewidth=0.8,
        )
    )
    for quad in scene.obstacles:
        ax.add_patch(MplPolygon(quad, closed=True, facecolor=OBSTACLE_COLOUR, edgecolor="none"))
    ax.add_patch(
        MplPolygon(scene.slot, closed=True, facecolor=SLOT_COLOUR, alpha=0.25, edgecolor=SLOT_COLOUR)
    )
    ax.add_patch(
        MplPolygon(
            vehicle.footprint(scene.goal),
            closed=True,
            fill=False,
            edgecolor=SLOT_COLOUR,
            linestyle="--",
            linewidth=1.0,
        )
    )
    if show_start:
        ax.add_patch(
            MplPolygon(
                vehicle.footprint(scene.start), closed=True, fill=False, edgecolor="#1f77b4", linewidth=1.2
            )
        )
        _arrow(ax, scene.start, "#1f77b4")
    for i, traj in enumerate(trajectories or []):
        traj = np.asarray(traj)
        ok = True if successes is None else bool(successes[i])
        colour = SUCCESS_COLOUR if ok else FAILURE_COLOUR
        ax.plot(traj[:, 0], traj[:, 1], color=colour, linewidth=1.5, alpha=0.9)
        if footprint_every > 0:
            for pose in traj[::footprint_every]:
                ax.add_patch(
                    MplPolygon(
                        vehicle.footprint(pose),
                        closed=True,
                        fill=False,
                        edgecolor=colour,
                        linewidth=0.6,
                        alpha=0.7,
                    )
                )
        ax.add_patch(
            MplPolygon(vehicle.footprint(traj[-1]), closed=True, fill=False, edgecolor=colour, linewidth=1.2)
        )
    ax.set_xlim(xmin - 0.5, xmax + 0.5)
    ax.set_ylim(ymin - 0.5, ymax + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title if title is not None else f"{scene.kind} / {scene.level}")
    return ax


def _arrow(ax, pose: np.ndarray, colour: str, length: float = 1.2) -> None:
    ax.arrow(
        pose[0],
        pose[1],
        length * np.cos(pose[2]),
        length * np.sin(pose[2]),
        color=colour,
        width=0.05,
        head_width=0.35,
        length_includes_head=True,
    )


def render_frame(
    scene: Scene,
    pose: np.ndarray,
    trail: np.ndarray | None = None,
    vehicle: Vehicle = PAPER_SUV,
    size_px: tuple[int, int] = (480, 360),
    status: str | None = None,
) -> np.ndarray:
    """An (H, W, 3) uint8 picture of ``scene`` with the car at ``pose`` (the env's ``rgb_array``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon as MplPolygon

    dpi = 80
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.1, 0.9, 0.82))
    draw_scene(
        scene, ax=ax, vehicle=vehicle, show_start=False, title=status or f"{scene.kind} / {scene.level}"
    )
    if trail is not None and len(trail) > 1:
        ax.plot(trail[:, 0], trail[:, 1], color="#1f77b4", linewidth=1.0)
    ax.add_patch(
        MplPolygon(vehicle.footprint(pose), closed=True, facecolor="#1f77b4", alpha=0.6, edgecolor="#1f77b4")
    )
    _arrow(ax, pose, "white", length=1.0)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def save_episode_gif(
    scene: Scene,
    poses: np.ndarray,
    path: str | os.PathLike,
    vehicle: Vehicle = PAPER_SUV,
    fps: int = 8,
    success: bool | None = None,
) -> str:
    """Animate a rollout (``poses`` (T, 3), one per interaction step or sub-pose) to a GIF at ``path``
    with matplotlib's PillowWriter; the trail turns yellow / red on the last frame if ``success`` is given.
    Returns the path (written via a temporary name, then renamed)."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon as MplPolygon

    poses = np.asarray(poses)
    fig = Figure(figsize=(6, 4.5), dpi=80)
    matplotlib.backends.backend_agg.FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw_scene(scene, ax=ax, vehicle=vehicle, show_start=False)
    (trail,) = ax.plot([], [], color="#1f77b4", linewidth=1.2)
    car = MplPolygon(vehicle.footprint(poses[0]), closed=True, facecolor="#1f77b4", alpha=0.6)
    ax.add_patch(car)

    def update(i: int):
        trail.set_data(poses[: i + 1, 0], poses[: i + 1, 1])
        car.set_xy(vehicle.footprint(poses[i]))
        if i == len(poses) - 1 and success is not None:
            colour = SUCCESS_COLOUR if success else FAILURE_COLOUR
            trail.set_color(colour)
            car.set_facecolor(colour)
        return trail, car

    anim = FuncAnimation(fig, update, frames=len(poses), blit=False)
    path = os.fspath(path)
    atomic_write(path, lambda tmp: anim.save(tmp, writer=PillowWriter(fps=fps)), suffix=".tmp.gif")
    return path
