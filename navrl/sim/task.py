"""The navigation task: where episodes start and end, what they pay, how they end.

Start and goal are sampled on the clearance grid of the episode's layout
(:func:`navrl.sim.worlds.clearance_grid`): both lie where the footprint plus
``task.clearance_m`` is free, and in the same connected region of the space the
footprint can sweep, so the goal is reachable. The grid test is conservative: a cell
counts as free only if every point in it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from navrl.config import RewardConfig, SimConfig
from navrl.errors import ConfigError, NavrlError
from navrl.sim.worlds import (
    GRID_RESOLUTION_M,
    World,
    draw_layout,
    fixed_clearance,
    grid_centers,
    with_layout_clearance,
)

START_ATTEMPTS = 20
"""Start cells tried per layout before the layout is redrawn."""
GOAL_BATCH = 32
"""Goal cells drawn at once per start when sampling by rejection."""
LAYOUT_ATTEMPTS = 200
"""Layouts drawn before giving up on a world that has no room for the task."""


def check_task_fits(config: SimConfig, world: World) -> None:
    """Raise ConfigError when the task's distances cannot fit in the world's arena."""
    w, h = world.size_m
    task, radius = config.task, config.robot.radius_m
    if task.goal_radius_m >= min(w, h) / 2:
        raise ConfigError(
            f"task.goal_radius_m: {task.goal_radius_m} m is larger than world '{world.name}' "
            f"({w:g} × {h:g} m) allows; use less than {min(w, h) / 2:g} m"
        )
    if 2 * (radius + task.clearance_m) >= min(w, h):
        raise ConfigError(
            f"robot.radius_m: a {radius} m robot with {task.clearance_m} m clearance does not fit "
            f"in world '{world.name}' ({w:g} × {h:g} m)"
        )
    if task.min_goal_distance_m >= math.hypot(w, h) - 2 * radius:
        raise ConfigError(
            f"task.min_goal_distance_m: {task.min_goal_distance_m} m does not fit in world "
            f"'{world.name}' ({w:g} × {h:g} m)"
        )


@dataclass(frozen=True)
class FreeSpace:
    """Where a robot may start or aim, on the clearance grid of one layout."""

    spawn_cells: np.ndarray
    """Flat indices of cells where the footprint plus clearance is free."""
    region: np.ndarray
    """(H·W,) connected-region label of each cell (0: not traversable)."""
    xs: np.ndarray
    ys: np.ndarray


def free_space(
    clearance_HW: np.ndarray, world: World, robot_radius_m: float, clearance_m: float
) -> FreeSpace:
    """Spawnable cells and traversable regions of a layout's clearance grid."""
    xs, ys = grid_centers(world)
    half_diag = GRID_RESOLUTION_M * math.sqrt(0.5)
    traversable = clearance_HW > robot_radius_m + half_diag
    region, _ = ndimage.label(traversable)
    spawn = np.flatnonzero(clearance_HW.ravel() > robot_radius_m + clearance_m + half_diag)
    return FreeSpace(spawn, region.ravel(), xs, ys)


def sample_start_goal(
    space: FreeSpace, min_distance_m: float, rng: np.random.Generator
) -> tuple[float, float, float, float, float] | None:
    """(x, y, yaw, goal_x, goal_y) in the arena frame, or None if this layout has no room.

    The start is uniform over spawnable cells; the goal uniform over the spawnable cells of
    the start's region at least ``min_distance_m`` away (first by rejection from a batch of
    uniform draws, which is cheap and exactly uniform; if none of the batch qualifies, from
    the full list). Both are jittered uniformly within their cell.
    """
    cells = space.spawn_cells
    if cells.size == 0:
        return None
    nx, cell = len(space.xs), GRID_RESOLUTION_M
    # Jitter moves each point by at most half a cell diagonal: keep the margin on both ends.
    need_sq = (min_distance_m + cell * math.sqrt(2)) ** 2

    def valid(start: int, candidates: np.ndarray) -> np.ndarray:
        same = space.region[candidates] == space.region[start]
        dx = space.xs[candidates % nx] - space.xs[start % nx]
        dy = space.ys[candidates // nx] - space.ys[start // nx]
        return same & (dx * dx + dy * dy >= need_sq)

    for _ in range(START_ATTEMPTS):
        start = int(cells[rng.integers(cells.size)])
        batch = cells[rng.integers(cells.size, size=GOAL_BATCH)]
        ok = np.flatnonzero(valid(start, batch))
        if ok.size:
            goal = int(batch[ok[0]])
        else:
            every = cells[valid(start, cells)]
            if every.size == 0:
                continue
            goal = int(every[rng.integers(every.size)])
        jitter = rng.uniform(-cell / 2, cell / 2, size=4)
        yaw = float(rng.uniform(-math.pi, math.pi))
        return (
            float(space.xs[start % nx] + jitter[0]),
            float(space.ys[start // nx] + jitter[1]),
            yaw,
            float(space.xs[goal % nx] + jitter[2]),
            float(space.ys[goal // nx] + jitter[3]),
        )
    return None


def clearance_reach_m(config: SimConfig) -> float:
    """How far a clearance grid must be exact: past the largest clearance :func:`free_space`
    compares with (the robot's radius plus the task's clearance), by a cell."""
    return config.robot.radius_m + config.task.clearance_m + GRID_RESOLUTION_M


def check_room(config: SimConfig, world: World, *, layouts: int = 20) -> None:
    """Raise :func:`no_room_error` when none of ``layouts`` layouts of ``world`` (drawn from a
    fixed seed) has a start and a goal that fit the task: checked before a run is stored, so
    that a world without room is refused then, not when training starts. (An episode tries
    LAYOUT_ATTEMPTS layouts; a world that passes here with some layouts to spare is far from
    running out of them.)"""
    robot, task = config.robot, config.task
    reach = clearance_reach_m(config)
    fixed = fixed_clearance(world, reach)
    rng = np.random.default_rng(0)
    for _ in range(layouts if world.n_random else 1):
        layout = draw_layout(world, rng)
        grid = fixed if layout.empty else with_layout_clearance(fixed, world, layout, reach)
        space = free_space(grid, world, robot.radius_m, task.clearance_m)
        if sample_start_goal(space, task.min_goal_distance_m, rng) is not None:
            return
    raise no_room_error(world)


def no_room_error(world: World) -> NavrlError:
    return NavrlError(
        f"world '{world.name}': found no start and goal with enough room in {LAYOUT_ATTEMPTS} layouts; "
        "lower task.min_goal_distance_m or task.clearance_m, or use fewer obstacles"
    )


def reward(
    config: RewardConfig,
    *,
    d_prev_N: np.ndarray,
    d_now_N: np.ndarray,
    min_range_N: np.ndarray,
    v_N: np.ndarray,
    w_N: np.ndarray,
    w_prev_N: np.ndarray,
    omega_max_radps: float,
    success_N: np.ndarray,
    collision_N: np.ndarray,
    robot_radius_m: float,
) -> np.ndarray:
    """The step reward for each robot.

    ``progress``: progress_per_m · (d_prev - d_now) + step - obstacle_penalty ·
    clip(1 - gap / obstacle_margin_m, 0, 1) - turn_change_penalty · |ω - ω_prev| / ω_max,
    where gap = min range - robot radius and ω_prev the previous command's turn rate (0 at
    an episode's start), plus goal on success and collision on collision.

    ``drlnav`` (DRL-robot-navigation): goal on success, collision on collision, else
    linear_gain · v - angular_gain · |ω| - obstacle_gain · max(0, obstacle_range_m - min range).
    """
    if config.kind == "progress":
        p = config.progress
        gap = min_range_N - robot_radius_m
        near = np.minimum(np.maximum(1.0 - gap / p.obstacle_margin_m, 0.0), 1.0)
        r = p.progress_per_m * (d_prev_N - d_now_N) + p.step - p.obstacle_penalty * near
        if p.turn_change_penalty:
            r = r - p.turn_change_penalty / omega_max_radps * np.abs(w_N - w_prev_N)
        return r + success_N * p.goal + collision_N * p.collision
    d = config.drlnav
    r3 = np.maximum(0.0, d.obstacle_range_m - min_range_N)
    shaped = d.linear_gain * v_N - d.angular_gain * np.abs(w_N) - d.obstacle_gain * r3
    return np.where(success_N, d.goal, np.where(collision_N, d.collision, shaped))
