"""A scene drawn top-down with matplotlib: walls, obstacles, robot, goal, lidar, path. The
env's rgb_array render and navrl's pictures (:mod:`navrl.pictures`) draw with it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")  # files and arrays only: never open a window

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Polygon

from navrl.sim.worlds import Box, Cylinder, World, layout_shapes

WALL_COLOR = "#3b3b3b"
OBSTACLE_COLOR = "#8c6d46"
ROBOT_COLOR = "#1f77b4"
GOAL_COLOR = "#2ca02c"
RAY_COLOR = "#d62728"


@dataclass(frozen=True)
class Snapshot:
    """What a picture shows, in the arena frame (m, rad)."""

    world: World
    boxes: list[Box]
    cylinders: list[Cylinder]
    robot: tuple[float, float, float]
    robot_radius_m: float
    goal: tuple[float, float]
    goal_radius_m: float
    beam_angles_rad: np.ndarray
    ranges_m: np.ndarray
    path: np.ndarray | None = None


def snapshot(sim, i: int = 0, *, path: Sequence[tuple[float, float]] | None = None) -> Snapshot:
    """The current scene of robot i of a :class:`navrl.sim.env.NavSim`."""
    layout, world = sim.layouts[i], sim.world_of(i)
    boxes, cylinders = layout_shapes(world, layout)
    return Snapshot(
        world=world,
        boxes=boxes,
        cylinders=cylinders,
        robot=(float(sim.x[i]), float(sim.y[i]), float(sim.yaw[i])),
        robot_radius_m=sim.config.robot.radius_m,
        goal=(float(sim.goal_x[i]), float(sim.goal_y[i])),
        goal_radius_m=sim.config.task.goal_radius_m,
        beam_angles_rad=np.asarray(sim.lidar.angles_B),
        ranges_m=sim.ranges_NB[i].copy(),
        path=None if path is None else np.asarray(path, dtype=float),
    )


def _box_corners(b: Box) -> np.ndarray:
    hx, hy = b.size_m[0] / 2, b.size_m[1] / 2
    c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(b.center_m)


def draw_map(ax, world: World, boxes: Sequence[Box], cylinders: Sequence[Cylinder]) -> None:
    """Draw an arena on matplotlib axes: the walls (the first len(world.walls) boxes are drawn
    as walls) and the obstacles; the axes span the arena, in metres, with equal scales."""
    n_walls = len(world.walls)
    for k, b in enumerate(boxes):
        color = WALL_COLOR if k < n_walls else OBSTACLE_COLOR
        ax.add_patch(Polygon(_box_corners(b), closed=True, facecolor=color, edgecolor="none"))
    for c in cylinders:
        ax.add_patch(Circle(c.center_m, c.radius_m, facecolor=OBSTACLE_COLOR, edgecolor="none"))
    w, h = world.size_m
    pad = 0.2
    ax.set_xlim(-w / 2 - pad, w / 2 + pad)
    ax.set_ylim(-h / 2 - pad, h / 2 + pad)
    ax.set_aspect("equal")


def draw(ax, snap: Snapshot, *, rays: bool = True) -> None:
    """Draw a snapshot on matplotlib axes."""
    draw_map(ax, snap.world, snap.boxes, snap.cylinders)
    x, y, yaw = snap.robot
    if rays:
        theta = yaw + snap.beam_angles_rad
        ends = np.stack([x + snap.ranges_m * np.cos(theta), y + snap.ranges_m * np.sin(theta)], axis=1)
        for ex, ey in ends:
            ax.plot([x, ex], [y, ey], color=RAY_COLOR, linewidth=0.5, alpha=0.5)
        ax.scatter(ends[:, 0], ends[:, 1], s=4, color=RAY_COLOR, zorder=3)
    if snap.path is not None and len(snap.path) > 1:
        ax.plot(snap.path[:, 0], snap.path[:, 1], color=ROBOT_COLOR, linewidth=1.2, alpha=0.8)
    ax.add_patch(
        Circle(snap.goal, snap.goal_radius_m, facecolor=GOAL_COLOR, alpha=0.35, edgecolor=GOAL_COLOR)
    )
    ax.plot(*snap.goal, marker="*", color=GOAL_COLOR, markersize=10)
    ax.add_patch(Circle((x, y), snap.robot_radius_m, facecolor=ROBOT_COLOR, edgecolor="black", zorder=4))
    r = snap.robot_radius_m
    ax.plot([x, x + r * math.cos(yaw)], [y, y + r * math.sin(yaw)], color="white", linewidth=2, zorder=5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def figure(snap: Snapshot, *, title: str | None = None, dpi: int = 100):
    """A matplotlib Figure of one snapshot (the caller closes it)."""
    w, h = snap.world.size_m
    scale = 6.0 / max(w, h)
    fig, ax = plt.subplots(figsize=(max(3.0, w * scale) + 1.0, max(3.0, h * scale) + 0.8), dpi=dpi)
    draw(ax, snap)
    ax.set_title(title or snap.world.name)
    fig.tight_layout()
    return fig


def render_rgb(snap: Snapshot) -> np.ndarray:
    """The snapshot as an (H, W, 3) uint8 image."""
    fig = figure(snap)
    try:
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    finally:
        plt.close(fig)
