"""The cart-pole swing-up task: its reward, episodes and outcomes, its runs (iLQR, tabular
Q-learning, DQN, TD3) through the CLI, resume, and the errors of settings that do not fit it."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from navrl.config import QLearningConfig, ScheduleConfig, SwingUpConfig, build_run_config
from navrl.errors import ConfigError
from navrl.learners.qlearning import QLearning, TabularQ
from navrl.sim.swingup import SwingUpSim, VecSwingUpEnv, swingup_reward
from navrl.store import Store
from tests.helpers import cli
from tests.test_train_cli import assert_same_training, metric_stream

L = 0.6  # the default pole length (m)

# -- the reward ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("state", "tip_distance_sq"),
    [
        ((0.0, 0.0, 0.0, 0.0), 0.0),  # upright over the centre: the target
        ((0.0, 0.0, math.pi, 0.0), 4 * L**2),  # hanging: the tip 2 l below its target
        ((1.0, 0.0, math.pi / 2, 0.0), 1 + 2 * L + 2 * L**2),  # e = (1, 1, −1)
        ((-0.5, 3.0, -math.pi / 2, -2.0), 0.25 + L + 2 * L**2),  # e = (−½, −1, −1); velocities ignored
        ((2.0, 0.0, 2 * math.pi, 0.0), 4.0),  # a full turn is upright again
    ],
)
def test_reward_is_the_formula_on_hand_computed_states(state, tip_distance_sq) -> None:
    r = swingup_reward(np.array([state]), L)[0]
    assert r == pytest.approx(-(1 - math.exp(-0.5 * tip_distance_sq)), abs=1e-12)


# -- episodes -------------------------------------------------------------------------------------


def test_an_episode_starts_hanging_with_a_seeded_perturbation() -> None:
    sims = [SwingUpSim(SwingUpConfig(), 1) for _ in range(2)]
    starts = []
    for sim in sims:
        sim.rngs[0] = np.random.default_rng(5)
        obs = sim.reset_robots([0])
        starts.append(sim.s_NS[0].copy())
        x, v, _, c, w = obs[0]
        assert c < -0.99 and abs(x) <= 0.05 and abs(v) <= 0.05 and abs(w) <= 0.05
        sim.close()
    assert np.array_equal(starts[0], starts[1])
    assert abs(starts[0][2] - math.pi) <= 0.05 and starts[0][2] != math.pi


def test_leaving_the_track_terminates_with_the_penalty() -> None:
    cfg = SwingUpConfig(track_limit_m=0.5, action="continuous")
    sim = SwingUpSim(cfg, 1)
    sim.reset_robots([0], {"state": (0.0, 0.0, math.pi, 0.0)})
    for _ in range(200):
        _, r, term, trunc, info = sim.step(np.array([[1.0]]))
        if term[0]:
            break
    assert term[0] and not trunc[0] and info["outcome"][0] == "collision"
    assert r[0] == cfg.off_track_reward and abs(sim.s_NS[0, 0]) > 0.5
    assert info["mean_abs_force_n"][0] == pytest.approx(cfg.plant.force_max_n)
    sim.close()


def test_success_needs_the_last_steps_upright_and_centred() -> None:
    cfg = SwingUpConfig(max_steps=20, success_steps=10, action="continuous", upright_deg=12.0)
    sim = SwingUpSim(cfg, 2)
    # robot 0 balanced still at the top (it stays for 20 steps); robot 1 hanging: never upright
    sim.reset_robots([0], {"state": (0.0, 0.0, 0.0, 0.0)})
    sim.reset_robots([1], {"state": (0.0, 0.0, math.pi, 0.0)})
    for t in range(20):
        _, r, term, trunc, info = sim.step(np.zeros((2, 1)))
        assert not term.any()
        assert trunc.all() == (t == 19)
    assert list(info["outcome"]) == ["success", "timeout"]
    assert info["time_to_upright_s"][0] == pytest.approx(cfg.plant.dt_s)  # upright from step 1
    assert math.isnan(info["time_to_upright_s"][1])
    assert r[0] == pytest.approx(0.0, abs=1e-9) and r[1] < -0.4
    sim.close()


def test_discrete_actions_are_the_force_table() -> None:
    sim = SwingUpSim(SwingUpConfig(), 3)
    assert sim.action_space == gym.spaces.Discrete(11)
    assert list(sim.forces_of(np.array([0, 5, 10]))) == [-10.0, 0.0, 10.0]
    sim.close()


def test_the_vector_env_autoresets_and_resumes_exactly() -> None:
    cfg = SwingUpConfig(max_steps=30, success_steps=10)
    a, b = VecSwingUpEnv(2, cfg), VecSwingUpEnv(2, cfg)
    a.reset(seed=3)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 11, (80, 2))
    for act in actions[:45]:
        a.step(act)
    saved = a.state()
    ended = []
    for act in actions[45:]:
        obs_a, r_a, _, trunc, _ = a.step(act)
        ended.append(trunc.copy())
    b.load_state(saved)
    for act in actions[45:]:
        obs_b, r_b, *_ = b.step(act)
    assert np.array_equal(obs_a, obs_b) and np.array_equal(r_a, r_b)
    assert np.any(ended)  # episodes of 30 steps ended and restarted on their own
    a.close()
    b.close()


# -- tabular Q-learning -------------------------------------------------------------------------


def test_tabular_q_bins_uniformly_and_updates_by_the_td_rule() -> None:
    box = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    cfg = QLearningConfig(
        bins=(2, 4), alpha=0.5, gamma=0.9, epsilon=ScheduleConfig(kind="constant", start=0.0)
    )
    learner = QLearning(cfg, box, gym.spaces.Discrete(3))
    table: TabularQ = learner.policy
    # cells: row-major over (2, 4); outside the box counts in the edge cell
    assert list(table.cells(np.array([[-1.0, -1.0], [0.9, 0.9], [0.1, -0.4], [5.0, -5.0]]))) == [0, 7, 5, 4]
    obs, nxt = np.array([[0.1, -0.4]]), np.array([[0.9, 0.9]])
    table.q[7] = [1.0, 3.0, 2.0]
    learner.observe(obs, np.array([2]), np.array([-1.0]), nxt, np.array([False]), np.array([False]))
    assert table.q[5, 2] == pytest.approx(0.5 * (-1.0 + 0.9 * 3.0))
    learner.observe(obs, np.array([2]), np.array([-1.0]), nxt, np.array([True]), np.array([False]))
    assert table.q[5, 2] == pytest.approx(0.85 + 0.5 * (-1.0 - 0.85))  # terminal: no bootstrap
    # the module's forward pass is the same lookup (the policy evaluation and explain use)
    q = table(torch.tensor([[0.9, 0.9]], dtype=torch.float32))
    assert q.tolist() == [[1.0, 3.0, 2.0]] and learner.act(nxt, explore=False).tolist() == [1]
    assert learner.update()["abs_td_error"] > 0


def test_tabular_q_explores_ties_at_random() -> None:
    box = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
    cfg = QLearningConfig(bins=(1,), epsilon=ScheduleConfig(kind="constant", start=0.0))
    learner = QLearning(cfg, box, gym.spaces.Discrete(4), seed=1)
    picks = learner.act(np.zeros((400, 1)), explore=True)
    assert set(picks.tolist()) == {0, 1, 2, 3}  # all tied at 0: any of them
    assert set(learner.act(np.zeros((5, 1)), explore=False).tolist()) == {1}  # ties: the middle


# -- runs through the CLI -------------------------------------------------------------------------


def _train(db: str, *args: str) -> dict:
    code, out = cli("train", "--env", "swingup", "--store", db, "--json", *args)
    assert code == 0, out
    return json.loads(out)


def test_ilqr_run_plans_stores_its_cost_and_swings_up(tmp_path: Path) -> None:
    db = str(tmp_path / "s.db")
    _train(db, "--algo", "ilqr", "--name", "il", "--set", "train.eval_episodes=1")
    code, out = cli("eval", "il", "--episodes", "2", "--store", db, "--json")
    assert code == 0, out
    result = json.loads(out)
    assert result["success_rate"] == 1.0
    metrics = result["task_metrics"]
    assert 1.0 < metrics["time_to_upright_s"] < 4.0 and 0 < metrics["mean_abs_force_n"] <= 10
    assert metrics["planning_ms_median"] > 0
    with Store.open(db) as st:
        run = st.get_run("il")
        assert run.status == "finished" and run.world == "swingup"
        steps, costs = zip(*sorted(metric_stream(st, run.id)["plan/cost"]), strict=True)
        assert len(costs) > 10 and all(b < a for a, b in itertools.pairwise(costs))
        assert steps[0] == 0 and steps[-1] <= run.steps_done  # each at its iteration
    code, out = cli("export", "checkpoint", "il", "-o", str(tmp_path / "il.onnx"), "--store", db)
    assert code == 1 and "no network to export" in out and len(out.strip().splitlines()) == 1


@pytest.mark.parametrize("algo", ["dqn", "td3", "qlearning"])
def test_a_swingup_run_split_by_resume_equals_the_uninterrupted_run(tmp_path: Path, fast: Path, algo) -> None:
    db = str(tmp_path / "s.db")
    common = ["--algo", algo, "--seed", "3", "--config", str(fast), "--envs", "2"]
    _train(db, "--steps", "3000", "--name", "straight", *common)
    _train(db, "--steps", "2000", "--name", "split", *common)
    code, out = cli("resume", "split", "--steps", "3000", "--store", db)
    assert code == 0, out
    with Store.open(db) as st:
        assert_same_training(st, "straight", "split")
        assert st.list_evaluations("straight")[-1].task_metrics["mean_abs_force_n"] > 0


# -- settings that do not fit the task ------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "swingup", "--world", "boxes"], "--world: a setting of env 'nav'"),
        (["--env", "swingup", "--set", "sim.lidar.n_beams=12"], "sim.lidar.n_beams: a setting of env 'nav'"),
        (["--set", "swingup.max_steps=100"], "swingup.max_steps: a setting of env 'swingup'"),
        (["--algo", "ilqr"], "'ilqr' does not run on env 'nav'"),
        (["--env", "swingup", "--set", "swingup.discrete_forces_n=[-20, 0, 20]"], "outside the force limit"),
        (
            ["--env", "swingup", "--algo", "ilqr", "--set", "ilqr.horizon=0"],
            "ilqr.horizon: must be in 1..10,000",
        ),
        (["--env", "swingup", "--set", "train.mirror=true"], "train.mirror"),
        (["--env", "moon"], "env: must be one of 'nav', 'swingup'"),
        (
            ["--env", "swingup", "--algo", "qlearning", "--set", "qlearning.bins=[3, 3]"],
            "qlearning.bins: needs one entry per observation entry (5)",
        ),
    ],
)
def test_settings_of_the_other_task_are_one_line_errors(tmp_path: Path, args, message) -> None:
    db = str(tmp_path / "s.db")
    code, out = cli("train", *args, "--store", db)
    assert code == 1, out
    assert message in out and "Traceback" not in out and len(out.strip().splitlines()) == 1
    assert not Path(db).exists()  # refused before a store is made: no dead `created` run


def test_swingup_defaults_are_the_tasks_own() -> None:
    nav, swing = build_run_config(), build_run_config(options={"env": "swingup"})
    assert swing.world == "swingup" and swing.action == "discrete" and not swing.train.mirror
    assert swing.dqn != nav.dqn and nav.sim == swing.sim  # the other task's section keeps its defaults
    assert build_run_config(options={"env": "swingup", "algo": "ilqr"}).swingup.action == "continuous"
    tabular = build_run_config(options={"env": "swingup", "algo": "qlearning"}).train
    assert (tabular.steps, tabular.eval_every, tabular.checkpoint_every) == (2_000_000, 100_000, 100_000)
    assert (
        swing.train.steps == 150_000
        and build_run_config(overrides=["algo=qlearning", "env=swingup"]).train == tabular
    )
    with pytest.raises(ConfigError, match="does not run on env 'nav'"):
        build_run_config(options={"algo": "qlearning"})


def test_render_draws_a_swingup(tmp_path: Path, fast: Path) -> None:
    db = str(tmp_path / "s.db")
    _train(db, "--algo", "dqn", "--steps", "1000", "--name", "d", "--config", str(fast))
    png = tmp_path / "d.png"
    code, out = cli("render", "d", "-o", str(png), "--episodes", "2", "--store", db)
    assert code == 0, out
    assert "2 episodes in swingup" in out and png.stat().st_size > 10_000


def test_tabular_q_limits_narrow_the_grid() -> None:
    box = gym.spaces.Box(-10.0, 10.0, (1,), dtype=np.float32)
    cfg = QLearningConfig(bins=(4,), limits=(2.0,))
    table = QLearning(cfg, box, gym.spaces.Discrete(2)).policy
    assert list(table.cells(np.array([[-9.0], [-0.5], [0.5], [1.9], [9.0]]))) == [0, 1, 2, 3, 3]
    with pytest.raises(ConfigError, match="limits"):
        QLearningConfig(bins=(4, 4), limits=(2.0,))
