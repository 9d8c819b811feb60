"""The reactive controllers (`navrl train --algo dwa`, `--algo gap`): their geometry on
hand-made scans, their limits, and their runs through the CLI like any other."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from navrl.config import DWAConfig, GapConfig, SimConfig
from navrl.control.dwa import DWAController, Sensing
from navrl.control.gap import GapController
from navrl.learners.reactive import DWAPlanner, GapPlanner
from navrl.sim.env import NavSim
from navrl.store import Store
from tests.helpers import cli
from tests.test_train_cli import _wait_for, metric_stream

SIM = SimConfig()
SENSING = Sensing.of(SIM)
ANGLES = np.asarray(SIM.lidar.beam_angles())
MAX_RANGE = SIM.lidar.max_range_m


def observation(ranges_m: np.ndarray, goal_distance_m: float, goal_bearing_rad: float) -> np.ndarray:
    """A navigation observation (default layout) of a scan and a goal; the last command 0."""
    scale = SIM.task.goal_distance_scale_m
    goal = [goal_distance_m / scale, math.cos(goal_bearing_rad), math.sin(goal_bearing_rad)]
    return np.concatenate([np.asarray(ranges_m) / MAX_RANGE, goal, [0.0, 0.0]])[None, :].astype(np.float32)


CONTROLLERS = {"dwa": (DWAController, DWAConfig), "gap": (GapController, GapConfig)}


def command(obs: np.ndarray, kind: str = "dwa") -> tuple[float, float]:
    controller, config = CONTROLLERS[kind]
    v, w = controller(config(), SENSING).commands(obs)
    return float(v[0]), float(w[0])


@pytest.mark.parametrize("kind", CONTROLLERS)
def test_a_clear_path_goes_straight_to_the_goal(kind: str) -> None:
    v, w = command(observation(np.full(len(ANGLES), MAX_RANGE), 3.0, 0.0), kind)
    assert v == pytest.approx(SIM.robot.v_max_mps) and w == 0.0
    v, w = command(observation(np.full(len(ANGLES), MAX_RANGE), 3.0, math.pi / 2), kind)
    assert w > 0  # the goal on the left: turn left (CCW)
    v, w = command(observation(np.full(len(ANGLES), MAX_RANGE), 3.0, -math.pi / 2), kind)
    assert w < 0


def wall_ahead(distance_m: float = 0.4) -> np.ndarray:
    """The ranges of a straight wall ``distance_m`` ahead across the whole front half."""
    ranges = np.full(len(ANGLES), MAX_RANGE)
    front = np.abs(ANGLES) < math.pi / 2
    ranges[front] = np.minimum(MAX_RANGE, distance_m / np.cos(ANGLES[front]))
    return ranges


def test_follow_the_gap_turns_away_from_a_wall_and_heads_through_a_gap() -> None:
    v, w = command(observation(wall_ahead(), 3.0, 0.05), "gap")
    assert abs(w) >= 1.0 and v < 0.2  # the whole front is blocked: it turns hard, slowly
    ranges = wall_ahead(0.7)
    gap = np.abs(ANGLES - 0.6) < 0.35  # an opening up and to the left
    ranges[gap] = MAX_RANGE
    free = GapController(GapConfig(), SENSING).free_beams(ranges[None, :])[0]
    assert free[gap].any() and not free[np.abs(ANGLES) < 0.2].any()
    v, w = command(observation(ranges, 3.0, 0.0), "gap")
    assert w > 0  # toward the opening


def test_dwa_turns_away_from_a_wall_and_never_drives_into_it() -> None:
    obs = observation(wall_ahead(), 3.0, 0.0)  # the goal straight behind the wall
    controller = DWAController(DWAConfig(), SENSING)
    scores, contact = controller.scores(obs)
    best = int(scores[0].argmax())
    v, w = controller.v_C[best], controller.w_C[best]
    assert not (v > 0 and w == 0.0)  # not straight ahead
    # The chosen arc keeps its first min_free_s clear of the wall (or turns on the spot).
    free_steps = math.ceil(DWAConfig().min_free_s / DWAConfig().arc_step_s)
    assert v == 0.0 or contact[0, best] >= free_steps
    # Straight ahead at 0.4 m/s or faster reaches the wall within min_free_s: inadmissible.
    straight_fast = (controller.w_C == 0.0) & (controller.v_C >= 0.4)
    assert np.all(np.isneginf(scores[0, straight_fast]))


def _sensing(v_min_mps: float) -> Sensing:
    return Sensing.of(dataclasses.replace(SIM, robot=dataclasses.replace(SIM.robot, v_min_mps=v_min_mps)))


@pytest.mark.parametrize("bearing", [1.5, -1.5], ids=["goal-left", "goal-right"])
def test_dwa_boxed_in_without_turning_on_the_spot_drives_the_freest_arc_toward_the_goal(bearing) -> None:
    """v_min > 0 and returns all round: no arc is admissible, so the fallback decides (it used
    to be candidate 0, a hard right turn, wherever the goal was)."""
    reach = SIM.robot.radius_m + DWAConfig().margin_m
    controller = DWAController(DWAConfig(), _sensing(0.1))
    obs = observation(np.full(len(ANGLES), reach + 0.03), 3.0, bearing)
    scores, contact = controller.scores(obs)
    assert np.all(np.isneginf(scores))
    v, w = controller.commands(obs)
    chosen = (controller.v_C == v[0]) & (controller.w_C == w[0])
    assert contact[0, chosen][0] == contact[0].max()
    assert np.sign(w[0]) == np.sign(bearing)


def test_dwa_does_not_reverse_into_a_return_behind_it() -> None:
    reach = SIM.robot.radius_m + DWAConfig().margin_m
    ranges = np.full(len(ANGLES), MAX_RANGE)
    ranges[np.abs(np.abs(ANGLES) - math.pi) < 0.5] = reach + 0.02  # a wall just behind
    controller = DWAController(DWAConfig(), _sensing(-0.3))
    scores, _ = controller.scores(observation(ranges, 3.0, math.pi))  # the goal behind the wall
    fast_back = controller.v_C <= -0.2
    assert np.all(np.isneginf(scores[0, fast_back]))


@pytest.mark.parametrize("kind", CONTROLLERS)
def test_an_obstacle_on_one_side_is_passed_on_the_other(kind: str) -> None:
    ranges = np.full(len(ANGLES), MAX_RANGE)
    left = (ANGLES > 0.05) & (ANGLES < 0.8)
    ranges[left] = 0.6  # something just left of the heading
    _, w = command(observation(ranges, 3.0, 0.1), kind)  # the goal slightly left, behind it
    assert w <= 0  # go round on the right


@pytest.mark.parametrize(("planner_class", "settings"), [(DWAPlanner, DWAConfig), (GapPlanner, GapConfig)])
def test_commands_stay_within_the_robot_limits_on_env_observations(planner_class, settings) -> None:
    config = SimConfig(action="continuous")
    sim = NavSim(config, 8)
    planner = planner_class(settings(), sim.observation_space, sim.actions.space, sim=config)
    try:
        sim.reset_robots(list(range(8)))
        for _ in range(40):
            actions = planner.act(sim.observations())
            assert actions.dtype == np.float32 and actions.shape == (8, 2)
            assert np.all(np.abs(actions) <= 1.0)
            v, w = sim.actions.commands(actions)
            assert np.all((v >= SIM.robot.v_min_mps - 1e-9) & (v <= SIM.robot.v_max_mps + 1e-9))
            assert np.all(np.abs(w) <= SIM.robot.omega_max_radps + 1e-9)
            _, _, terminated, truncated, _ = sim.step(actions)
            ended = np.flatnonzero(terminated | truncated).tolist()
            if ended:
                sim.reset_robots(ended)
    finally:
        sim.close()
    assert planner.policy_metrics()["decision_ms_median"] > 0


@pytest.mark.parametrize("algo", ["dwa", "gap"])
def test_a_controller_run_is_a_run_like_any_other(tmp_path: Path, algo: str) -> None:
    db = str(tmp_path / "d.db")
    code, out = cli(
        "train", "--algo", algo, "--name", "dwa1", "--set", "train.eval_episodes=4", "--store", db
    )
    assert code == 0, out
    lines = out.splitlines()  # it takes no steps: it plans
    assert lines[0] == f"run 1 (dwa1): {algo} in boxes, plans once, seed 0" and "planned in " in out, out
    code, out = cli("eval", "dwa1", "--episodes", "6", "--store", db, "--json")
    assert code == 0, out
    result = json.loads(out)
    assert (
        result["episodes"] == 6
        and result["success_rate"] + result["collision_rate"] + result["timeout_rate"] == 1
    )
    assert result["task_metrics"]["decision_ms_median"] > 0
    code, out = cli("eval", "dwa1", "--episodes", "2", "--record", str(tmp_path / "d.mcap"), "--store", db)
    assert code == 0, out
    code, out = cli("runs", "show", "dwa1", "--store", db)
    assert code == 0 and algo in out
    code, out = cli("eval", "dwa1", "--stochastic", "--episodes", "2", "--store", db)
    assert code == 1 and "has no exploration to keep" in out and len(out.strip().splitlines()) == 1, out
    code, out = cli("export", "checkpoint", "dwa1", "-o", str(tmp_path / "d.onnx"), "--store", db)
    assert code == 1 and "fixed controller" in out and len(out.strip().splitlines()) == 1
    assert not (tmp_path / "d.onnx").exists()


def test_a_finished_controller_run_is_refused_more_steps_and_stays_as_it_was(tmp_path: Path) -> None:
    db = str(tmp_path / "d.db")
    code, out = cli("train", "--algo", "gap", "--name", "g", "--set", "train.eval_episodes=2", "--store", db)
    assert code == 0, out
    with Store.open(db) as st:
        before = st.get_run(1), metric_stream(st, 1)
    for args in (["resume", "g", "--steps", "10"], ["resume", "g"], ["train", "g"]):
        code, out = cli(*args, "--store", db)
        assert code == 1 and len(out.strip().splitlines()) == 1, out
        assert "gap plans once" in out and "navrl eval 1" in out and "--steps N" not in out
    with Store.open(db) as st:
        after = st.get_run(1), metric_stream(st, 1)
    assert after == before  # status, steps, the stored train.steps, every metric


def test_an_interrupted_controller_run_plans_again_from_scratch(tmp_path: Path) -> None:
    """A run whose process died after its plan was stored, before it was marked finished."""
    db = str(tmp_path / "d.db")
    code, out = cli("train", "--algo", "dwa", "--name", "d", "--set", "train.eval_episodes=2", "--store", db)
    assert code == 0, out
    with Store.open(db) as st:
        finished = metric_stream(st, 1), [e.success_rate for e in st.list_evaluations(1)]
        kinds = [c.kind for c in st.list_checkpoints(1)]
        st.update_status(1, "running")  # as a resume claims it, then dies at once
        st.update_status(1, "interrupted")
    code, out = cli("resume", "d", "--store", db)
    assert code == 0, out
    with Store.open(db) as st:
        assert st.get_run(1).status == "finished"
        assert (metric_stream(st, 1), [e.success_rate for e in st.list_evaluations(1)]) == finished
        assert [c.kind for c in st.list_checkpoints(1)] == kinds  # made again, not twice


def _running(db: str) -> bool:
    with Store.open(db) as st:
        return st.get_run(1).status == "running"


def test_ctrl_c_while_a_controller_validates_interrupts_it(tmp_path: Path) -> None:
    db = str(tmp_path / "d.db")
    proc = subprocess.Popen(
        [sys.executable, "-m", "navrl.cli", "train", "--algo", "dwa", "--store", db,
         "--set", "train.eval_episodes=1000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    _wait_for(lambda: _running(db), proc, timeout_s=60)  # (the store not made yet counts as not yet)
    time.sleep(1.0)  # into the validation episodes
    stopped_at = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert time.monotonic() - stopped_at < 10  # not after 1,000 episodes
    assert "navrl resume 1" in err
    with Store.open(db) as st:
        run = st.get_run(1)
        assert run.status == "interrupted" and run.steps_done == 0 and st.list_checkpoints(1) == []


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "swingup", "--algo", "dwa"], "'dwa' does not run on env 'swingup'"),
        (["--env", "swingup", "--set", "dwa.margin_m=0.1"], "dwa.margin_m: a setting of env 'nav'"),
        (["--algo", "dwa", "--set", "dwa.v_samples=1"], "dwa.v_samples: must be >= 2"),
        (["--algo", "dwa", "--set", "dwa.min_free_s=9"], "dwa.min_free_s: must be in [0, horizon_s]"),
        (["--algo", "gap", "--set", "gap.turn_gain=0"], "gap.turn_gain: must be > 0"),
        (["--env", "swingup", "--algo", "gap"], "'gap' does not run on env 'swingup'"),
        (["--algo", "dwa", "--envs", "8"], "--envs: dwa plans rather than trains"),
        (["--algo", "gap", "--steps", "5000"], "--steps: gap plans rather than trains, so it has no steps"),
        (["--env", "swingup", "--algo", "ilqr", "--envs", "2"], "--envs: ilqr plans rather than trains"),
    ],
)
def test_bad_settings_are_one_line_errors(tmp_path: Path, args, message) -> None:
    code, out = cli("train", *args, "--store", str(tmp_path / "d.db"))
    assert code == 1, out
    assert message in out and len(out.strip().splitlines()) == 1


def test_the_controllers_read_the_observation_as_the_env_lays_it_out() -> None:
    """Sensing.decode knows the layout by position; ObsLayout is where the env defines it."""
    config = SimConfig(action="continuous")
    sim = NavSim(config, 4)
    try:
        sim.reset_robots(list(range(4)))
        obs = sim.observations()
        layout = sim.obs_layout
        ranges, goal = Sensing.of(config).decode(obs)
        np.testing.assert_allclose(ranges, obs[:, layout.lidar] * layout.max_range_m, rtol=1e-6)
        distance = obs[:, layout.goal_distance] * layout.goal_distance_scale_m
        np.testing.assert_allclose(goal[:, 0], distance * obs[:, layout.goal_cos], rtol=1e-6)
        np.testing.assert_allclose(goal[:, 1], distance * obs[:, layout.goal_sin], rtol=1e-6)
        np.testing.assert_allclose(Sensing.of(config).beam_angles_L, layout.beam_angles_rad)
    finally:
        sim.close()
