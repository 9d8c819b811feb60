"""Worlds: the registry, world files, free-space sampling and reachability, rendering."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from navrl.config import SimConfig, apply_overrides
from navrl.errors import ConfigError, NavrlError
from navrl.pictures import save_png
from navrl.sim import WORLDS, NavEnv, get_world
from navrl.sim.render import snapshot
from navrl.sim.task import free_space, sample_start_goal
from navrl.sim.worlds import (
    Box,
    Cylinder,
    clearance_grid,
    draw_layout,
    grid_centers,
    layout_shapes,
    load_world_file,
    with_layout_clearance,
)


def test_registry_has_the_required_arenas() -> None:
    assert {"empty", "pillars", "boxes", "maze", "corridor", "warehouse"} <= set(WORLDS)
    assert len({w.difficulty for w in WORLDS.values()}) >= 4


@pytest.mark.parametrize("world", sorted(WORLDS))
def test_sampled_start_and_goal_are_free_far_apart_and_connected(world: str) -> None:
    env = NavEnv(world=world)
    radius = env.config.robot.radius_m
    for seed in range(20):
        env.reset(seed=seed)
        sim = env.sim
        start, goal = (sim.x[0], sim.y[0]), (sim.goal_x[0], sim.goal_y[0])
        assert math.dist(start, goal) >= env.config.task.min_goal_distance_m
        boxes, cyls = _shapes(env)
        for point in (start, goal):
            # Exact clearance at the point itself, from the same geometry the grid uses.
            d = _point_clearance(env, point, boxes, cyls)
            assert d > radius + env.config.task.clearance_m
        assert not env.sim.bullet.touching(env.sim.robot_ids)[0]
    env.close()


def _shapes(env: NavEnv) -> tuple[list[Box], list[Cylinder]]:
    from navrl.sim.worlds import layout_shapes

    return layout_shapes(env.sim.world, env.sim.layouts[0])


def _point_clearance(env: NavEnv, point, boxes, cyls) -> float:
    from dataclasses import replace

    from navrl.sim.worlds import RandomObstacles

    tiny = replace(
        env.sim.world, size_m=(1e-3, 1e-3), boxes=(), cylinders=(), random=RandomObstacles()
    )  # a one-cell grid at the origin
    shifted_boxes = [replace(b, center_m=(b.center_m[0] - point[0], b.center_m[1] - point[1])) for b in boxes]
    shifted_cyls = [replace(c, center_m=(c.center_m[0] - point[0], c.center_m[1] - point[1])) for c in cyls]
    return float(clearance_grid(tiny, shifted_boxes, shifted_cyls)[0, 0])


def test_goal_behind_a_closed_wall_is_never_sampled(tmp_path: Path) -> None:
    # A wall splits the room in two: start and goal must land on the same side.
    path = tmp_path / "split.toml"
    path.write_text("size_m = [6.0, 3.0]\nboxes = [{ center_m = [0.0, 0.0], size_m = [0.2, 3.0] }]\n")
    env = NavEnv(world=str(path), overrides={"task.min_goal_distance_m": 1.0})
    for seed in range(30):
        env.reset(seed=seed)
        assert np.sign(env.sim.x[0]) == np.sign(env.sim.goal_x[0])
    env.close()


def test_clearance_grid_is_the_exact_signed_distance() -> None:
    world = get_world("empty")
    box = Box((1.0, 0.5), (1.0, 0.4), yaw_rad=0.0)
    cyl = Cylinder((-1.0, -1.0), 0.5)
    grid = clearance_grid(world, [box], [cyl])
    xs, ys = grid_centers(world)
    j, i = np.argmin(abs(ys - 0.5)), np.argmin(abs(xs - 2.0))
    assert grid[j, i] == pytest.approx(abs(xs[i] - 1.5), abs=1e-9)
    j, i = np.argmin(abs(ys + 1.0)), np.argmin(abs(xs + 1.0))
    assert grid[j, i] == pytest.approx(math.hypot(xs[i] + 1, ys[j] + 1) - 0.5, abs=1e-9)


@pytest.mark.parametrize("name", ["maze", "warehouse", "pillars"])
def test_a_clearance_grid_with_a_reach_is_exact_below_it(name: str) -> None:
    world = get_world(name)
    rng = np.random.default_rng(5)
    boxes = [*world.walls, *world.boxes]  # and turned boxes, one reaching off the grid, and cylinders
    boxes += [Box((float(x), float(y)), (0.9, 0.3), float(yaw)) for x, y, yaw in rng.uniform(-3, 3, (6, 3))]
    boxes.append(Box((world.size_m[0] / 2 + 0.2, 0.0), (1.0, 0.5), 0.4))
    cylinders = [*world.cylinders, Cylinder((0.3, -0.2), 0.25), Cylinder((-world.size_m[0], 0.0), 0.3)]
    exact = clearance_grid(world, boxes, cylinders)
    windowed = clearance_grid(world, boxes, cylinders, reach_m=0.4)
    near = exact < 0.4
    assert near.any() and (~near).any()
    np.testing.assert_array_equal(windowed[near], exact[near])
    assert np.all(windowed[~near] >= 0.4)


def test_layout_clearance_matches_the_exact_grid_below_its_reach() -> None:
    world = get_world("warehouse")
    rng = np.random.default_rng(3)
    fixed = clearance_grid(world, list(world.walls) + list(world.boxes), list(world.cylinders))
    for _ in range(10):
        layout = draw_layout(world, rng)
        # put one obstacle half outside the arena to exercise the window clipping
        layout.box_xy[0] = (world.size_m[0] / 2, 0.1)
        boxes, cyls = layout_shapes(world, layout)
        exact = clearance_grid(world, boxes, cyls)
        windowed = with_layout_clearance(fixed, world, layout, reach_m=0.4)
        near = exact < 0.4
        np.testing.assert_allclose(windowed[near], exact[near], atol=1e-12)
        assert np.all(windowed[~near] >= 0.4 - 1e-12)


def test_a_layout_with_no_room_returns_none() -> None:
    world = get_world("empty")
    grid = np.full((len(grid_centers(world)[1]), len(grid_centers(world)[0])), 0.01)
    space = free_space(grid, world, robot_radius_m=0.15, clearance_m=0.1)
    assert sample_start_goal(space, 1.0, np.random.default_rng(0)) is None


def test_world_file_toml_and_json_round_trip(tmp_path: Path) -> None:
    data = {
        "name": "lab",
        "description": "two tables",
        "size_m": [5.0, 4.0],
        "boxes": [{"center_m": [1.0, 0.5], "size_m": [1.2, 0.6], "yaw_rad": 0.3}],
        "cylinders": [{"center_m": [-1.5, 0.0], "radius_m": 0.2}],
        "random": {"boxes_m": [[0.4, 0.4]], "cylinders_m": [0.1]},
    }
    (tmp_path / "lab.json").write_text(json.dumps(data))
    toml = tmp_path / "lab.toml"
    toml.write_text(
        'name = "lab"\ndescription = "two tables"\nsize_m = [5.0, 4.0]\n'
        "boxes = [{ center_m = [1.0, 0.5], size_m = [1.2, 0.6], yaw_rad = 0.3 }]\n"
        "cylinders = [{ center_m = [-1.5, 0.0], radius_m = 0.2 }]\n"
        "[random]\nboxes_m = [[0.4, 0.4]]\ncylinders_m = [0.1]\n"
    )
    a, b = load_world_file(tmp_path / "lab.json"), load_world_file(toml)
    assert a == b and a.n_random == 2 and a.boxes[0].yaw_rad == 0.3
    env = NavEnv(world=str(toml))
    env.reset(seed=0)
    assert len(env.sim.layouts[0].box_xy) == 1 and len(env.sim.layouts[0].cylinder_xy) == 1
    env.close()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("size_m = [5.0, -1.0]\n", "size_m"),
        ("size_m = [5.0, 4.0]\nboxes = [{ center_m = [0, 0], size_m = [0, 1] }]\n", "boxes[0].size_m"),
        ("size_m = [5.0, 4.0]\ncylinders = [{ center_m = [0, 0] }]\n", "radius_m"),
        ("size_m = [5.0, 4.0]\nwalls = 3\n", "unknown setting 'walls'"),
        ("size_m = [5.0, \n", "is not valid TOML"),
    ],
)
def test_bad_world_files_say_what_is_wrong(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(NavrlError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_world_file(path)


def test_missing_world_file_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(NavrlError, match="does not exist"):
        get_world(str(tmp_path / "nope.toml"))


def test_render_png_is_written_and_readable(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    env = NavEnv(world="warehouse")
    env.reset(seed=2)
    for _ in range(5):
        env.step(2)
    out = save_png(snapshot(env.sim, 0, path=env.path), tmp_path / "scene.png")
    img = mpimg.imread(out)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.05
    env.close()


def test_render_to_an_unwritable_path_is_a_clear_error(tmp_path: Path) -> None:
    env = NavEnv(world="empty")
    env.reset(seed=0)
    with pytest.raises(NavrlError, match="cannot write"):
        save_png(snapshot(env.sim, 0), tmp_path / "no" / "such" / "dir.png")
    env.close()


def test_config_overrides_parse_strings_like_the_cli() -> None:
    cfg = apply_overrides(SimConfig(), ["lidar.n_beams=24", "action=continuous", "reward.progress.goal=5"])
    assert cfg.lidar.n_beams == 24 and cfg.action == "continuous" and cfg.reward.progress.goal == 5.0
    with pytest.raises(ConfigError, match="expected an integer"):
        apply_overrides(SimConfig(), ["lidar.n_beams=many"])
    with pytest.raises(ConfigError, match="key=value"):
        apply_overrides(SimConfig(), ["lidar.n_beams"])


def test_none_sets_optional_settings_but_stays_a_string_for_string_settings() -> None:
    from navrl.config import build_run_config

    cfg = build_run_config(overrides=["dqn.max_grad_norm=none", "dqn.target_update=none", "dqn.double=false"])
    assert cfg.dqn.max_grad_norm is None and cfg.dqn.target_update == "none"
