"""Scripted scenes: lidar ranges against hand geometry, walls, success, collision, timeout."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from navrl.config import DEFAULT_DISCRETE_ACTIONS, LidarConfig
from navrl.sim import NavEnv
from navrl.sim.bullet import MAX_RAYS_PER_CALL, BulletWorld, box_outline
from navrl.sim.robot import beam_angles, integrate_unicycle

EXACT = {"lidar.noise_std_m": 0.0, "lidar.dropout_prob": 0.0}
ON_THE_SPOT = {"discrete_actions": [*DEFAULT_DISCRETE_ACTIONS[:-2], (0.0, -1.0), (0.0, 1.0)]}
"""The default table with its last two actions turning on the spot (the defaults turn slowly)."""


def write_world(tmp_path: Path, body: str, name: str = "scene") -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(body)
    return str(path)


def ray_box_distance(ox, oy, dx, dy, cx, cy, sx, sy) -> float:
    """Distance along a unit ray to an axis-aligned rectangle (slab method); inf on a miss."""
    t0, t1 = -math.inf, math.inf
    for o, d, lo, hi in ((ox, dx, cx - sx / 2, cx + sx / 2), (oy, dy, cy - sy / 2, cy + sy / 2)):
        if abs(d) < 1e-12:
            if not lo <= o <= hi:
                return math.inf
            continue
        a, b = (lo - o) / d, (hi - o) / d
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    return t0 if t0 <= t1 and t0 >= 0 else math.inf


def ray_circle_distance(ox, oy, dx, dy, cx, cy, r) -> float:
    fx, fy = ox - cx, oy - cy
    b = fx * dx + fy * dy
    c = fx * fx + fy * fy - r * r
    disc = b * b - c
    if disc < 0:
        return math.inf
    t = -b - math.sqrt(disc)
    return t if t >= 0 else math.inf


SCENE = """
name = "scene"
size_m = [8.0, 6.0]
boxes = [
  { center_m = [2.0, 0.0], size_m = [0.4, 1.0] },
  { center_m = [-1.0, 1.5], size_m = [1.2, 0.3] },
  { center_m = [0.0, -2.0], size_m = [2.0, 0.5] },
]
cylinders = [ { center_m = [-1.5, -1.0], radius_m = 0.3 } ]
"""


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.3])
def test_every_lidar_beam_reads_the_true_distance_to_1_cm(tmp_path: Path, yaw: float) -> None:
    world = write_world(tmp_path, SCENE)
    env = NavEnv(world=world, overrides={**EXACT, "lidar.n_beams": 72, "lidar.max_range_m": 5.0})
    env.reset(seed=0, options={"start": (0.0, 0.0, yaw), "goal": (3.0, 2.0)})
    ranges = env.sim.ranges_NB[0]
    boxes = [((2.0, 0.0), (0.4, 1.0)), ((-1.0, 1.5), (1.2, 0.3)), ((0.0, -2.0), (2.0, 0.5))]
    # the perimeter walls' inner faces at x = ±4, y = ±3
    walls = [
        ((4.05, 0.0), (0.1, 6.2)),
        ((-4.05, 0.0), (0.1, 6.2)),
        ((0.0, 3.05), (8.2, 0.1)),
        ((0.0, -3.05), (8.2, 0.1)),
    ]
    for k, angle in enumerate(env.sim.lidar.angles_B):
        dx, dy = math.cos(yaw + angle), math.sin(yaw + angle)
        expected = min(
            [ray_box_distance(0, 0, dx, dy, c[0], c[1], s[0], s[1]) for c, s in boxes + walls]
            + [ray_circle_distance(0, 0, dx, dy, -1.5, -1.0, 0.3)]
        )
        expected = min(expected, 5.0)
        assert ranges[k] == pytest.approx(expected, abs=0.01), f"beam {k} at {math.degrees(angle):.0f}°"
    env.close()


def test_lidar_beyond_range_reads_max_range_and_noise_is_bounded(tmp_path: Path) -> None:
    world = write_world(tmp_path, 'name = "big"\nsize_m = [20.0, 20.0]\n')
    env = NavEnv(world=world, overrides={**EXACT, "lidar.max_range_m": 2.0})
    obs, _ = env.reset(seed=0, options={"start": (0.0, 0.0, 0.0), "goal": (5.0, 0.0)})
    np.testing.assert_array_equal(obs[env.obs_layout.lidar], 1.0)
    env.close()
    noisy = NavEnv(world=world, overrides={"lidar.max_range_m": 2.0, "lidar.noise_std_m": 0.05})
    obs, _ = noisy.reset(seed=0, options={"start": (0.0, 0.0, 0.0), "goal": (5.0, 0.0)})
    assert np.all(obs[noisy.obs_layout.lidar] <= 1.0)  # clipped at max range
    assert np.any(obs[noisy.obs_layout.lidar] < 1.0)
    noisy.close()


def test_dropout_reports_max_range(tmp_path: Path) -> None:
    world = write_world(tmp_path, 'name = "tight"\nsize_m = [2.0, 2.0]\n')
    env = NavEnv(
        world=world,
        overrides={
            "lidar.noise_std_m": 0.0,
            "lidar.dropout_prob": 0.5,
            "lidar.n_beams": 200,
            "task.min_goal_distance_m": 0.5,
        },
    )
    obs, _ = env.reset(seed=0, options={"start": (0.0, 0.0, 0.0), "goal": (0.6, 0.0)})
    lidar = obs[env.obs_layout.lidar]
    dropped = np.isclose(lidar, 1.0)
    assert 0.3 < dropped.mean() < 0.7  # all true ranges are < 1.5 m of 3.5 m: only dropouts read 1.0
    env.close()


def test_beam_angles_cover_the_field_of_view() -> None:
    full = beam_angles(LidarConfig(n_beams=4))
    np.testing.assert_allclose(full, [-math.pi, -math.pi / 2, 0.0, math.pi / 2])
    front = beam_angles(LidarConfig(n_beams=3, fov_rad=math.pi))
    np.testing.assert_allclose(front, [-math.pi / 2, 0.0, math.pi / 2])


@pytest.mark.parametrize("v_max", [0.5, 5.0])  # 5 m/s moves 0.5 m a step, 5x the wall's thickness
def test_robot_cannot_pass_through_a_wall(v_max: float) -> None:
    env = NavEnv(world="empty", overrides={**EXACT, "robot.v_max_mps": v_max, "task.max_steps": 1000})
    env.reset(seed=0, options={"start": (1.0, 0.0, 0.0), "goal": (-2.0, 0.0)})
    radius = env.config.robot.radius_m
    outcome = None
    for _ in range(200):
        _, reward, term, _, info = env.step(2)  # straight ahead, +x, toward the wall at x = 3
        assert env.sim.x[0] < 3.0, "the robot's centre crossed the wall"
        if term:
            outcome = info["outcome"]
            break
    assert outcome == "collision"
    assert reward < env.config.reward.progress.collision / 2
    # Contact is checked after each sub-step: the robot stops overlapping the wall by less
    # than one sub-step's travel (sub-steps are at most half the footprint radius long).
    step = v_max * env.config.robot.control_period_s / env.sim.substeps
    assert step <= radius / 2
    assert 3.0 - radius < env.sim.x[0] <= 3.0 - radius + step + 1e-9
    env.close()


def test_reaching_the_goal_is_success() -> None:
    env = NavEnv(world="empty", overrides=EXACT)
    env.reset(seed=0, options={"start": (0.0, 0.0, 0.0), "goal": (1.0, 0.0)})
    total, steps = 0.0, 0
    while True:
        _, r, term, trunc, info = env.step(2)
        total, steps = total + r, steps + 1
        if term or trunc:
            break
    assert info["outcome"] == "success" and term and not trunc and info["is_success"]
    assert info["distance_to_goal_m"] <= env.config.task.goal_radius_m
    assert steps == math.ceil((1.0 - env.config.task.goal_radius_m) / 0.05 - 1e-9)
    assert r > env.config.reward.progress.goal / 2  # the last step carries the goal reward
    env.close()


def test_step_limit_is_a_timeout_not_a_terminal() -> None:
    env = NavEnv(world="empty", overrides={**EXACT, **ON_THE_SPOT, "task.max_steps": 5})
    env.reset(seed=0, options={"start": (0.0, 0.0, 0.0), "goal": (2.0, 0.0)})
    for k in range(5):
        _, _, term, trunc, info = env.step(6)  # turn on the spot
        assert not term
        assert trunc == (k == 4)
    assert info["outcome"] == "timeout"
    env.close()


def test_turning_on_the_spot_keeps_position_and_turns_by_omega_dt() -> None:
    env = NavEnv(world="empty", overrides={**EXACT, **ON_THE_SPOT})
    env.reset(seed=0, options={"start": (0.5, -0.5, 0.0), "goal": (-2.0, 0.0)})
    env.step(6)  # (0, +ω_max)
    assert (env.sim.x[0], env.sim.y[0]) == (0.5, -0.5)
    assert env.sim.yaw[0] == pytest.approx(env.config.robot.omega_max_radps * 0.1)
    env.close()


def test_unicycle_integration_follows_the_exact_arc() -> None:
    v, w, dt = np.array([0.5]), np.array([2.0]), 0.1
    x, y, yaw = integrate_unicycle(np.zeros(1), np.zeros(1), np.zeros(1), v, w, dt)
    r = v / w  # circle of radius v/ω about (0, r)
    assert x[0] == pytest.approx(r[0] * math.sin(w[0] * dt))
    assert y[0] == pytest.approx(r[0] * (1 - math.cos(w[0] * dt)))
    assert yaw[0] == pytest.approx(w[0] * dt)
    x, y, yaw = integrate_unicycle(np.zeros(1), np.zeros(1), np.array([0.3]), v, np.zeros(1), dt)
    assert (x[0], y[0], yaw[0]) == pytest.approx((0.05 * math.cos(0.3), 0.05 * math.sin(0.3), 0.3))


def test_continuous_actions_map_onto_the_speed_limits() -> None:
    env = NavEnv(world="empty", action="continuous", overrides={**EXACT, "robot.v_min_mps": -0.2})
    v, w = env.sim.actions.commands(np.array([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0], [3.0, -3.0]]))
    np.testing.assert_allclose(v, [-0.2, 0.5, 0.15, 0.5])
    np.testing.assert_allclose(w, [-2.0, 2.0, 0.0, -2.0])
    env.close()


def test_drlnav_reward_matches_its_formula() -> None:
    env = NavEnv(world="empty", overrides={**EXACT, "reward.kind": "drlnav"})
    env.reset(seed=0, options={"start": (2.5, 0.0, 0.0), "goal": (-2.0, 0.0)})
    _, r, *_ = env.step(3)  # (v_max, ω_max / 2): the wall at x = 3 is 0.5 m ahead
    min_range = env.sim.true_ranges_NB[0].min()
    expected = 0.5 * 0.5 - 0.5 * 1.0 - 0.5 * max(0.0, 1.0 - min_range)
    assert r == pytest.approx(expected)
    env.close()


def test_progress_reward_pays_for_distance_gained() -> None:
    env = NavEnv(world="empty", overrides={**EXACT, "reward.progress.obstacle_penalty": 0.0})
    env.reset(seed=0, options={"start": (0.0, 0.0, 0.0), "goal": (2.0, 0.0)})
    _, r, *_ = env.step(2)
    p = env.config.reward.progress
    assert r == pytest.approx(p.progress_per_m * 0.05 + p.step)
    env.close()


def test_changing_the_turn_rate_costs_in_proportion_to_the_change() -> None:
    env = NavEnv(world="empty", overrides={**EXACT, **ON_THE_SPOT, "reward.progress.obstacle_penalty": 0.0})
    p = env.config.reward.progress
    env.reset(seed=0, options={"start": (0.0, 0.0, 0.0), "goal": (2.0, 2.0)})
    rewards = [env.step(a)[1] for a in (6, 6, 5, 3)]  # spin left, again, spin right, half left
    progress = [r - p.step for r in rewards]
    # from rest to +ω_max: a change of 1; no change; +ω_max to -ω_max: 2; -ω_max to +ω_max/2: 1.5
    assert progress[:3] == pytest.approx([-p.turn_change_penalty, 0.0, -2 * p.turn_change_penalty])
    assert progress[3] < -1.5 * p.turn_change_penalty + p.progress_per_m * 0.05 + 1e-6
    env.close()


def test_ray_batches_above_the_pybullet_limit_are_split() -> None:
    world = BulletWorld(ray_threads=0)
    world.add_obstacles([box_outline(1.0, 1.0)], 2.0, 0.0)
    n = MAX_RAYS_PER_CALL * 2 + 5
    origins = np.zeros((n, 3))
    origins[:, 2] = 0.25
    ends = origins.copy()
    ends[:, 0] = 4.0
    fractions = world.cast_rays(origins, ends)
    np.testing.assert_allclose(fractions, 1.5 / 4.0, atol=1e-6)  # every ray hits the face at x = 1.5
    world.close()
    world.close()
