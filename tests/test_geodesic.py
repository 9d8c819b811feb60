"""The geodesic goal distance (`sim.reward.progress.distance = "geodesic"`): the shortest way
around walls on the clearance grid, what the progress reward pays on with it, and that a
saved sim continues exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navrl.config import SimConfig, apply_overrides
from navrl.errors import ConfigError
from navrl.sim.geodesic import DistanceField, grid_graph
from navrl.sim.navsim import NavSim
from tests.helpers import assert_sim_continues_exactly

GEODESIC = {"reward.progress.distance": "geodesic"}
FORWARD = SimConfig().discrete_actions.index((1.0, 0.0))  # full speed ahead, no turn


def _field(free_HW: np.ndarray, goal_xy: tuple[float, float], cell: float = 0.1) -> DistanceField:
    h, w = free_HW.shape
    xs = (np.arange(w) + 0.5) * cell
    ys = (np.arange(h) + 0.5) * cell
    return DistanceField(grid_graph(free_HW, cell), free_HW, xs, ys, goal_xy)


def test_an_open_grid_gives_about_the_straight_line():
    field = _field(np.ones((40, 40), dtype=bool), (0.55, 0.55))
    for x, y in [(3.55, 0.55), (0.55, 2.05), (3.05, 3.05), (1.3, 2.7)]:
        straight = math.hypot(x - 0.55, y - 0.55)
        assert straight <= field.at(x, y) <= 1.03 * straight  # 16-connected: ≤ 2.7% long


def test_a_wall_makes_the_way_around_it():
    free = np.ones((40, 40), dtype=bool)
    free[:30, 19:21] = False  # a wall from the bottom edge up to y = 3.0 m, at x = 1.9..2.1 m
    field = _field(free, (1.0, 0.5))
    around = math.hypot(2.0 - 1.0, 3.05 - 0.5) + math.hypot(3.0 - 2.0, 3.05 - 0.5)  # over the wall's end
    assert field.at(3.0, 0.5) == pytest.approx(around, rel=0.1)
    assert field.at(3.0, 0.5) > 2.5 * math.hypot(3.0 - 1.0, 0.0)
    # Beside the wall, headway toward its end (away from the goal) shortens the way.
    assert field.at(2.4, 1.5) < field.at(2.4, 1.0)


def test_cells_beside_a_wall_are_interpolated_from_the_free_side():
    free = np.ones((20, 40), dtype=bool)
    free[:, 18:22] = False  # a wall the path cannot cross: the right half is another region
    field = _field(free, (0.5, 1.0))
    near_wall = field.at(1.9, 1.0)  # between two blocked cells left of the wall's middle
    assert near_wall == pytest.approx(field.at(1.75, 1.0) + 0.15, abs=1e-9)  # the free cell + the step
    assert field.at(3.5, 1.0) == pytest.approx(3.0)  # unreachable: the straight line


def _maze(distance: str) -> NavSim:
    sim = NavSim(apply_overrides(SimConfig(world="maze"), {"reward.progress.distance": distance}), 1)
    sim.rngs = [np.random.default_rng(0)]
    return sim


def test_in_the_maze_the_geodesic_reward_pays_for_the_way_around_not_through_the_wall():
    # Lane 2 (between the walls at x = -1.8 and -0.6), goal in lane 1 behind the wall at
    # x = -1.8 (which runs from y = -3 to 1.2): straight 1.2 m, the way round ~8 m.
    start, goal = (-1.2, -2.0, math.pi), (-2.4, -2.0)  # facing the goal, i.e. the wall
    up = (-1.2, -2.0, math.pi / 2)  # facing the open end of the wall
    rewards = {}
    for distance in ("straight", "geodesic"):
        sim = _maze(distance)
        try:
            for name, pose in (("at_wall", start), ("to_end", up)):
                sim.reset_robots(np.array([0]), {"start": pose, "goal": goal})
                if distance == "geodesic" and name == "at_wall":
                    assert sim.progress_dist[0] == pytest.approx(8.0, rel=0.15)
                    assert sim.dist[0] == pytest.approx(1.2)
                total = 0.0
                for _ in range(5):
                    _, r, terminated, _, _ = sim.step(np.array([FORWARD]))
                    assert not terminated[0]
                    total += float(r[0])
                rewards[distance, name] = total
        finally:
            sim.close()
    assert rewards["straight", "at_wall"] > rewards["straight", "to_end"]  # straight: into the wall pays
    assert rewards["geodesic", "to_end"] > rewards["geodesic", "at_wall"]  # geodesic: the way round pays
    assert rewards["geodesic", "to_end"] > 0 > rewards["geodesic", "at_wall"]


def test_the_observation_does_not_change_with_the_reward_distance():
    obs = []
    for distance in ("straight", "geodesic"):
        sim = _maze(distance)
        try:
            first = sim.reset_robots(np.array([0]))
            steps = [sim.step(np.array([a]))[0] for a in (FORWARD, 1, 4, FORWARD)]
            obs.append(np.concatenate([first, *steps]))
        finally:
            sim.close()
    assert np.array_equal(obs[0], obs[1])


@pytest.mark.parametrize("world", ["boxes,maze", "warehouse"])
def test_a_geodesic_sim_continues_exactly(world: str):
    assert_sim_continues_exactly(apply_overrides(SimConfig(world=world), GEODESIC))


def test_a_state_saved_without_the_geodesic_distance_loads_as_straight():
    a, b = NavSim(SimConfig(), 2), NavSim(SimConfig(), 2)
    try:
        a.reset_robots(np.arange(2))
        state = a.state()
        del state["progress_dist"]  # as an older navrl saved it
        b.load_state(state)
        assert np.array_equal(b.progress_dist, a.dist)
        assert np.array_equal(a.step(np.array([0, 1]))[1], b.step(np.array([0, 1]))[1])
    finally:
        a.close()
        b.close()


def test_an_unknown_distance_names_the_setting():
    with pytest.raises(ConfigError, match=r"reward\.progress\.distance.*'straight' or 'geodesic'"):
        apply_overrides(SimConfig(), {"reward.progress.distance": "manhattan"})
