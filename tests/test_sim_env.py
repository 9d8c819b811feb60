"""NavEnv and VecNavEnv: gymnasium conformance, determinism, autoreset, memory, errors."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import navrl  # noqa: F401  (registers navrl/Nav-v0)
from navrl.errors import ConfigError, NavrlError
from navrl.sim import WORLDS, NavEnv, VecNavEnv
from navrl.sim.env import make_config


@pytest.mark.parametrize("action", ["discrete", "continuous"])
@pytest.mark.parametrize("world", sorted(WORLDS))
def test_check_env_passes_for_every_world_and_action_mode(world: str, action: str) -> None:
    env = gym.make("navrl/Nav-v0", world=world, action=action, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env.unwrapped)
    env.close()


def trajectory_digest(world: str, action: str, seed: int, steps: int) -> str:
    """sha256 over every observation, reward and flag of a seeded random-action run."""
    env = NavEnv(world=world, action=action)
    env.action_space.seed(seed)
    h = hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    h.update(obs.tobytes())
    for _ in range(steps):
        obs, r, term, trunc, _ = env.step(env.action_space.sample())
        h.update(obs.tobytes())
        h.update(np.float64(r).tobytes())
        h.update(bytes([term, trunc]))
        if term or trunc:
            obs, _ = env.reset()
            h.update(obs.tobytes())
    env.close()
    return h.hexdigest()


def test_same_seed_gives_identical_trajectories_in_process() -> None:
    assert trajectory_digest("boxes", "discrete", 7, 600) == trajectory_digest("boxes", "discrete", 7, 600)
    assert trajectory_digest("boxes", "continuous", 7, 600) == trajectory_digest(
        "boxes", "continuous", 7, 600
    )


def test_same_seed_gives_identical_trajectories_across_processes() -> None:
    code = (
        "from tests.test_sim_env import trajectory_digest;"
        "print(trajectory_digest('warehouse', 'continuous', 3, 600))"
    )
    other = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=_repo_root()
    ).stdout.strip()
    assert other == trajectory_digest("warehouse", "continuous", 3, 600)


def _repo_root() -> str:
    from pathlib import Path

    return str(Path(__file__).resolve().parents[1])


def test_different_seeds_give_different_layouts_and_goals() -> None:
    env = NavEnv(world="boxes")
    layouts, goals = set(), set()
    for seed in range(5):
        env.reset(seed=seed)
        layouts.add(env.sim.layouts[0].box_xy.round(6).tobytes())
        goals.add((round(float(env.sim.goal_x[0]), 6), round(float(env.sim.goal_y[0]), 6)))
    assert len(layouts) == 5 and len(goals) == 5
    env.close()


def test_reset_without_seed_continues_the_generator() -> None:
    env = NavEnv(world="boxes")
    first, _ = env.reset(seed=1)
    second, _ = env.reset()
    assert not np.array_equal(first, second)
    again, _ = env.reset(seed=1)
    np.testing.assert_array_equal(first, again)
    env.close()


def test_close_twice_is_fine() -> None:
    env = NavEnv()
    env.reset(seed=0)
    env.close()
    env.close()
    venv = VecNavEnv(4)
    venv.reset(seed=0)
    venv.close()
    venv.close()


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        import os

        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ten_thousand_random_steps_leak_no_memory() -> None:
    env = NavEnv(world="boxes")
    env.action_space.seed(0)
    env.reset(seed=0)

    def run(steps: int) -> int:
        resets = 0
        for _ in range(steps):
            *_, term, trunc, _info = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
                resets += 1
        return resets

    run(1000)  # warm up allocator pools and caches
    before = _rss_bytes()
    resets = run(10_000)
    growth = _rss_bytes() - before
    env.close()
    assert resets > 50, "the run should cross many episode resets"
    assert growth < 5 * 2**20, f"RSS grew by {growth / 2**20:.2f} MiB over 10,000 steps"


def test_vec_env_with_one_robot_follows_nav_env_exactly() -> None:
    seed, steps = 11, 1500
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 7, size=steps)
    env = NavEnv(world="boxes")
    venv = VecNavEnv(1, world="boxes")
    obs, _ = env.reset(seed=seed)
    vobs, _ = venv.reset(seed=seed)
    np.testing.assert_array_equal(vobs[0], obs)
    ends = 0
    for a in actions:
        obs, r, term, trunc, info = env.step(int(a))
        vobs, vr, vterm, vtrunc, vinfo = venv.step(np.array([a]))
        assert (vr[0], vterm[0], vtrunc[0]) == (r, term, trunc)
        if term or trunc:
            ends += 1
            np.testing.assert_array_equal(vinfo["final_obs"][0], obs)
            assert vinfo["final_info"]["outcome"][0] == info["outcome"]
            obs, _ = env.reset()
        np.testing.assert_array_equal(vobs[0], obs)
    assert ends > 10
    env.close()
    venv.close()


def test_vec_env_autoresets_each_robot_on_its_own() -> None:
    n = 8
    venv = VecNavEnv(n, world="boxes", action="continuous")
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (n, venv.obs_layout.size) and obs.dtype == np.float32
    venv.action_space.seed(0)
    finished = np.zeros(n, dtype=int)
    for _ in range(400):
        obs, r, term, trunc, info = venv.step(venv.action_space.sample())
        assert r.shape == term.shape == trunc.shape == (n,)
        assert obs in venv.observation_space
        done = term | trunc
        if done.any():
            np.testing.assert_array_equal(info["_final_obs"], done)
            assert set(info["final_info"]["outcome"][done]) <= {"success", "collision", "timeout"}
            assert all(o is None for o in info["outcome"][done])  # the new episode has no outcome yet
            # The new episode starts with zero path and the robot's previous command cleared.
            assert np.all(info["path_length_m"][done] == 0.0)
            assert np.all(obs[done, venv.obs_layout.last_v] == 0.0)
        finished += done
    assert np.all(finished > 0), "every robot should have finished an episode"
    venv.close()


def test_the_last_command_is_an_observation_option() -> None:
    with_command = NavEnv(world="boxes", overrides={"observation.last_command": True})
    without = NavEnv(world="boxes", overrides={"observation.last_command": False})
    lay = without.obs_layout
    assert lay.size == lay.n_beams + 3 == without.observation_space.shape[0]
    assert lay.last_v is None and "last_v" not in lay.to_dict()["fields"]
    assert with_command.obs_layout.size == lay.size + 2
    a, _ = with_command.reset(seed=4)
    b, _ = without.reset(seed=4)
    for action in (None, 2, 6, 0, 3):
        if action is not None:
            a, b = with_command.step(action)[0], without.step(action)[0]
        np.testing.assert_array_equal(a[: lay.size], b)  # the same scan and goal, nothing after them
        assert b in without.observation_space
    assert a[with_command.obs_layout.last_omega] == 0.5  # the last action turned at half rate
    with_command.close()
    without.close()


@pytest.mark.parametrize("action", ["discrete", "continuous"])
def test_the_mirror_symmetry_maps_a_scene_onto_its_mirror_image(action: str) -> None:
    """Two robots in the pillars world (symmetric about y = 0), one the mirror image of the
    other: the symmetry maps each one's observation onto the other's, and mirrored actions
    keep them mirror images with equal rewards."""
    from navrl.sim.env import NavSim
    from navrl.sim.robot import mirror_symmetry

    cfg = make_config(world="pillars", action=action, overrides={"lidar.noise_std_m": 0.0})
    sym = mirror_symmetry(cfg)
    index, sign = np.asarray(sym["obs_index"]), np.asarray(sym["obs_sign"])
    sim = NavSim(cfg, 2)
    sim.reset_robots([0], {"start": (-2.2, 0.4, 0.3), "goal": (2.1, 1.3)})
    sim.reset_robots([1], {"start": (-2.2, -0.4, -0.3), "goal": (2.1, -1.3)})
    obs = sim.observations()
    rng = np.random.default_rng(0)
    for _ in range(40):
        np.testing.assert_allclose(obs[0][index] * sign, obs[1], atol=1e-5)
        if action == "discrete":
            a = int(rng.integers(len(sym["action_index"])))
            actions = np.array([a, sym["action_index"][a]])
        else:
            a = rng.uniform(-1, 1, 2)
            actions = np.stack([a, a * np.asarray(sym["action_sign"])])
        obs, reward, terminated, _, _ = sim.step(actions)
        assert reward[0] == pytest.approx(reward[1], abs=1e-6) and terminated[0] == terminated[1]
        if terminated.any():
            break
    sim.close()


def test_an_action_table_without_mirror_images_has_no_mirror_symmetry() -> None:
    from navrl.sim.robot import mirror_symmetry

    lopsided = make_config(overrides={"discrete_actions": [[1.0, 0.0], [1.0, 0.5], [0.0, 1.0], [0.0, -1.0]]})
    with pytest.raises(ConfigError, match=r"discrete_actions\[1\].*no mirror"):
        mirror_symmetry(lopsided)


def test_vec_env_robots_in_different_tiles_do_not_see_each_other() -> None:
    venv = VecNavEnv(4, world="empty", overrides={"lidar.noise_std_m": 0.0})
    options = {"start": (0.0, 0.0, 0.0), "goal": (2.0, 0.0)}
    obs, _ = venv.reset(seed=0, options=options)
    # Every robot stands at the centre of an empty 6 x 6 m room: all four see the same walls.
    for i in range(1, 4):
        np.testing.assert_allclose(obs[i], obs[0], atol=1e-5)
    venv.close()


def test_gymnasium_make_and_make_vec() -> None:
    env = gym.make("navrl/Nav-v0", world="maze", action="continuous", max_episode_steps=None)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.close()
    venv = gym.make_vec("navrl/VecNav-v0", num_envs=3, world="pillars")
    obs, _ = venv.reset(seed=0)
    assert obs.shape[0] == 3
    venv.close()


def test_info_reports_outcome_distance_and_path() -> None:
    env = NavEnv(world="empty")
    _, info = env.reset(seed=0)
    assert info["outcome"] is None and info["path_length_m"] == 0.0
    assert info["distance_to_goal_m"] >= env.config.task.min_goal_distance_m
    _, _, _, _, info = env.step(2)  # straight ahead at full speed for 0.1 s
    assert info["path_length_m"] == pytest.approx(0.05)
    env.close()


def test_obs_layout_describes_the_vector() -> None:
    env = NavEnv(overrides={"lidar.n_beams": 24})
    obs, _ = env.reset(seed=0)
    lay = env.obs_layout
    assert lay.size == obs.shape[0] == 29
    assert np.all(obs[lay.lidar] <= 1.0) and np.all(obs[lay.lidar] >= 0.0)
    assert obs[lay.goal_cos] ** 2 + obs[lay.goal_sin] ** 2 == pytest.approx(1.0, abs=1e-6)
    assert obs[lay.goal_distance] == pytest.approx(env.sim.dist[0] / env.config.task.goal_distance_scale_m)
    d = lay.to_dict()
    assert d["fields"]["lidar"] == [0, 24] and len(d["lidar_beam_angles_rad"]) == 24
    env.close()


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"lidar.n_beams": -3}, "lidar.n_beams"),
        ({"lidar.n_beams": 0}, "lidar.n_beams"),
        ({"lidar.max_range_m": 0.0}, "lidar.max_range_m"),
        ({"lidar.max_range_m": -1.0}, "lidar.max_range_m"),
        ({"task.goal_radius_m": 4.0}, "task.goal_radius_m"),
        ({"action": "teleport"}, "action"),
        ({"robot.v_max_mps": 0.0}, "robot.v_max_mps"),
        ({"lidar.dropout_prob": 1.5}, "lidar.dropout_prob"),
        ({"lidar.n_beams": 2.5}, "lidar.n_beams"),
        ({"reward.kind": "sparse"}, "reward.kind"),
        ({"discrete_actions": [[1.0, 2.0], [0.0, 0.0]]}, "discrete_actions[0]"),
    ],
)
def test_bad_config_values_name_the_field(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        NavEnv(world="boxes", overrides=overrides)
    assert field in str(err.value)


def test_a_speed_floor_checks_the_discrete_table_only_when_it_is_used() -> None:
    """A speed floor above the default table's slow turns (a fifth of v_max): a discrete config
    names the first entry below it; a continuous one, which never uses the table, runs."""
    floor = {"robot.v_min_mps": 0.15}
    with pytest.raises(ConfigError, match=r"discrete_actions\[5\]: v fraction 0.2 is outside \[0.3, 1\]"):
        NavEnv(world="empty", overrides=floor)
    env = NavEnv(world="empty", action="continuous", overrides=floor)
    try:
        env.reset(seed=0)
        env.step(np.array([-1.0, 1.0], dtype=np.float32))  # the slowest command
        assert env.sim.last_v[0] == pytest.approx(0.15)
    finally:
        env.close()


def test_unknown_setting_suggests_the_closest() -> None:
    with pytest.raises(ConfigError, match=r"did you mean 'lidar\.max_range_m'"):
        NavEnv(overrides={"lidar.max_range": 2.0})


def test_unknown_world_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError) as err:
        NavEnv(world="moon")
    for name in WORLDS:
        assert name in str(err.value)


def test_a_world_with_no_room_for_the_task_is_a_clear_error() -> None:
    with pytest.raises(NavrlError, match=r"min_goal_distance_m"):
        NavEnv(world="corridor", overrides={"task.min_goal_distance_m": 10.5})


def test_out_of_range_discrete_action_is_rejected() -> None:
    env = NavEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="out of range"):
        env.step(7)
    with pytest.raises(ValueError, match="out of range"):
        env.step(-1)
    env.close()


def test_render_returns_an_image() -> None:
    env = NavEnv(world="pillars", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(2)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 0  # not a blank canvas
    env.close()


def _drive(env, actions, start_obs):
    """Step a VecNavEnv through actions; returns every obs, reward and flag in one digest."""
    h = hashlib.sha256(start_obs.tobytes())
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        h.update(obs.tobytes())
        h.update(r.tobytes())
        h.update(term.tobytes() + trunc.tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("world", ["boxes", "warehouse"])
def test_state_round_trip_continues_exactly(world: str) -> None:
    actions = np.random.default_rng(1).integers(0, 7, size=(600, 4))
    straight = VecNavEnv(4, world=world)
    straight.reset(seed=5)
    for a in actions[:300]:
        straight.step(a)
    saved = straight.state()
    expected = _drive(straight, actions[300:], straight.sim.observations())

    resumed = VecNavEnv(4, world=world)
    resumed.reset(seed=99)  # a different episode, to be overwritten
    obs = resumed.load_state(saved)
    assert _drive(resumed, actions[300:], obs) == expected
    straight.close()
    resumed.close()


def test_state_survives_torch_save_with_weights_only(tmp_path) -> None:
    torch = pytest.importorskip("torch")
    env = NavEnv(world="boxes")
    env.reset(seed=3)
    for _ in range(20):
        env.step(2)
    state = env.state()
    tensors = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in state.items()}
    tensors["layouts"] = [{k: torch.from_numpy(v) for k, v in lay.items()} for lay in state["layouts"]]
    torch.save(tensors, tmp_path / "env.pt")
    loaded = torch.load(tmp_path / "env.pt", weights_only=True)
    plain = {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in loaded.items()}
    plain["layouts"] = [{k: v.numpy() for k, v in lay.items()} for lay in loaded["layouts"]]
    other = NavEnv(world="boxes")
    obs = other.load_state(plain)
    np.testing.assert_array_equal(obs, env.sim.observations()[0])
    a = env.step(3)
    b = other.step(3)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1:4] == b[1:4]
    env.close()
    other.close()


def test_loading_a_state_of_another_shape_is_refused() -> None:
    env = VecNavEnv(2, world="boxes")
    env.reset(seed=0)
    other = VecNavEnv(3, world="boxes")
    with pytest.raises(ValueError, match="cannot load"):
        other.load_state(env.state())
    env.close()
    other.close()
