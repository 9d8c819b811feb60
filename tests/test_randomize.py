"""Sensor and drive imperfections (fixed in sim.lidar / sim.robot, or drawn per episode by
sim.randomize), and `navrl eval --robustness`: each imperfection does what it says, the
episodes stay the same, resume stays exact, evaluations drive the nominal robot."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from navrl.config import LidarConfig, RandomizeConfig, RobotConfig, SimConfig
from navrl.errors import ConfigError
from navrl.evaluate import evaluate_policy
from navrl.robustness import STANDARD
from navrl.runs import open_store
from navrl.sim.navsim import NavSim
from navrl.sim.robot import Lidar, ObsLayout
from tests.helpers import assert_sim_continues_exactly, cli, heading_policy, stored_run

STRAIGHT = 2  # the discrete action (1, 0): full speed ahead


def _sim(cfg: SimConfig, n: int = 2, seed: int = 0) -> NavSim:
    sim = NavSim(cfg, n)
    sim.rngs = [np.random.default_rng(seed + i) for i in range(n)]
    return sim


def _drive(cfg: SimConfig, steps: int, action: int = STRAIGHT) -> np.ndarray:
    """x of one robot in the empty world driving ``action`` from the same start: (steps + 1,)."""
    sim = _sim(replace(cfg, world="empty"), 1)
    try:
        sim.reset_robots([0], {"start": (-2.0, 0.0, 0.0), "goal": (2.5, 2.5), "layout": False})
        xs = [sim.x[0]]
        for _ in range(steps):
            sim.step(np.array([action]))
            xs.append(sim.x[0])
        return np.array(xs)
    finally:
        sim.close()


def test_the_bias_moves_only_the_beams_that_hit():
    lidar = Lidar(LidarConfig(noise_std_m=0.0, range_bias_m=0.05, max_range_m=3.5))
    out = lidar.measure(np.array([1.0, 3.5, 3.48]), np.random.default_rng(0))
    assert np.allclose(out, [1.05, 3.5, 3.5])  # a miss stays a miss; a hit never reads past the range
    assert np.allclose(lidar.measure(np.array([1.0]), np.random.default_rng(0), bias_m=-0.2), [0.8])


def test_latency_delays_the_motion_by_whole_periods():
    on_time = _drive(SimConfig(), 8)
    late = _drive(SimConfig(robot=RobotConfig(latency_steps=2)), 8)
    assert np.allclose(late[:3], on_time[0])  # stands still for two periods
    assert np.allclose(late[2:], on_time[:-2])


def test_slip_and_a_lower_speed_limit_shorten_every_step():
    moved = np.diff(_drive(SimConfig(), 4))
    assert np.allclose(np.diff(_drive(SimConfig(robot=RobotConfig(slip=0.25)), 4)), 0.75 * moved)
    slow = SimConfig(randomize=RandomizeConfig(speed_scale=(0.5, 0.5)))
    assert np.allclose(np.diff(_drive(slow, 4)), 0.5 * moved)


def test_actuation_noise_is_noise_and_reproducible():
    cfg = SimConfig(robot=RobotConfig(actuation_noise=0.2))
    a, b, clean = _drive(cfg, 10), _drive(cfg, 10), _drive(SimConfig(), 10)
    assert np.array_equal(a, b)
    steps = np.diff(a) / np.diff(clean)
    assert steps.std() > 0.05 and abs(steps.mean() - 1) < 0.3


def test_each_episode_draws_its_robot_and_keeps_its_episode():
    spans = RandomizeConfig(
        noise_std_m=(0.0, 0.05), dropout_prob=(0.0, 0.2), range_bias_m=0.03, beam_jitter_rad=0.02,
        latency_steps=(0, 3), actuation_noise=(0.0, 0.1), slip=(0.0, 0.2), speed_scale=(0.7, 1.0),
    )  # fmt: skip
    plain, drawn = _sim(SimConfig(), 8), _sim(SimConfig(randomize=spans), 8)
    try:
        seen = []
        for k in range(10):  # each episode seeded, as evaluations seed them
            for sim in (plain, drawn):
                sim.rngs = [np.random.default_rng(100 * k + i) for i in range(8)]
                sim.reset_robots(np.arange(8))
            for name in ("x", "y", "yaw", "goal_x", "goal_y"):  # the same episodes, another robot
                assert np.array_equal(getattr(plain, name), getattr(drawn, name)), name
            assert np.all((drawn.noise_N >= 0) & (drawn.noise_N <= 0.05))
            assert np.all((drawn.latency_N >= 0) & (drawn.latency_N <= 3))
            assert np.all(np.abs(drawn.bias_N) <= 0.03) and np.all(np.abs(drawn.jitter_NB) <= 0.02)
            assert np.all((drawn.speed_N >= 0.7) & (drawn.speed_N <= 1.0))
            seen.append(drawn.latency_N.copy())
        assert len(np.unique(np.concatenate(seen))) == 4  # every latency of 0..3 came up
        assert np.all(plain.noise_N == 0.01) and np.all(plain.latency_N == 0)  # off: the fixed settings
    finally:
        plain.close()
        drawn.close()


def test_a_randomised_sim_continues_exactly():
    spans = RandomizeConfig(noise_std_m=(0.0, 0.05), latency_steps=(1, 3), actuation_noise=(0.0, 0.1))
    assert_sim_continues_exactly(SimConfig(randomize=spans))


def test_evaluations_drive_the_nominal_robot():
    nominal = SimConfig(world="pillars")
    randomised = replace(nominal, randomize=RandomizeConfig(latency_steps=(2, 3), slip=(0.3, 0.5)))
    policy = heading_policy(ObsLayout.of(nominal))
    a = evaluate_policy(policy, nominal, episodes=4, seed=5)
    b = evaluate_policy(policy, randomised, episodes=4, seed=5)
    assert a.episodes == b.episodes


@pytest.mark.parametrize(
    ("settings", "needle"),
    [
        ({"latency_steps": (3, 1)}, "latency_steps: must be [low, high]"),
        ({"noise_std_m": (-0.1, 0.1)}, "noise_std_m: must be [low, high]"),
        ({"speed_scale": (0.5, 1.5)}, "speed_scale: must be [low, high]"),
        ({"beam_jitter_rad": 1.0}, "beam_jitter_rad: must be in [0, 0.5]"),
    ],
)
def test_bad_ranges_are_refused(settings, needle):
    with pytest.raises(ConfigError) as raised:
        RandomizeConfig(**settings)
    assert needle in str(raised.value)


def test_bad_fixed_imperfections_are_refused_in_one_line(tmp_path: Path):
    for setting, needle in [
        ("sim.robot.latency_steps=21", "sim.robot.latency_steps: must be in 0..20"),
        ("sim.robot.slip=1", "sim.robot.slip: must be in [0, 1)"),
        ("sim.randomize.dropout_prob=[0.2,0.1]", "sim.randomize.dropout_prob: must be [low, high]"),
    ]:
        code, out = cli("train", "--set", setting, "--store", str(tmp_path / "r.db"))
        assert code == 1 and needle in out and len(out.strip().splitlines()) == 1, out
    assert not (tmp_path / "r.db").exists()  # checked before any store is opened: none is made


def test_robustness_evaluates_every_perturbation_and_stores_them(tmp_path: Path, fast: Path):
    db = str(tmp_path / "runs.db")
    stored_run(db, steps=1000, config=fast, name="r", overrides=["sim.task.max_steps=60"])
    code, out = cli("eval", "r", "--robustness", "--episodes", "3", "--store", db, "--json")
    assert code == 0, out
    rows = json.loads(out)["conditions"]
    assert [r["name"] for r in rows] == ["nominal", *(p.name for p in STANDARD)]
    assert rows[2]["settings"] == {"sim.lidar.dropout_prob": 0.1}
    assert rows[3]["settings"] == {"sim.robot.latency_steps": 2}
    code, plain = cli("eval", "r", "--episodes", "3", "--store", db, "--json")
    assert json.loads(plain)["success_rate"] == rows[0]["success_rate"]  # nominal is navrl eval
    with open_store(db) as store:
        tests = [e for e in store.list_evaluations("r") if e.eval_seed == rows[0]["eval_seed"]]
    named = [None if e.conditions is None else e.conditions["name"] for e in tests]
    assert named == [*(p.name for p in STANDARD), None, None]  # the nominal one last, then plain eval
    code, out = cli("eval", "r", "--robustness", "--episodes", "2", "--store", db)
    assert code == 0 and "latency 2 periods" in out and "vs nominal" in out, out
    code, out = cli("runs", "show", "r", "--store", db, "--json")
    shown = [e for e in json.loads(out)["evaluations"] if e["eval_seed"] == rows[0]["eval_seed"]]
    assert [None if e["conditions"] is None else e["conditions"]["name"] for e in shown][:2] == [
        STANDARD[0].name,
        STANDARD[1].name,
    ]
    code, out = cli("compare", "r", "--eval", "test", "--store", db, "--json")
    assert json.loads(out)["runs"][0]["test"]["episodes"] == 2  # the nominal row, not a perturbed one


def test_robustness_the_store_refuses_is_shown_then_refused(tmp_path: Path, fast: Path, monkeypatch):
    from navrl.store import Store, StoreFullError

    db = str(tmp_path / "runs.db")
    stored_run(db, steps=1000, config=fast, name="r", overrides=["sim.task.max_steps=60"])

    def full(*args, **kwargs):
        raise StoreFullError("store x: the disk that holds it is full")

    monkeypatch.setattr(Store, "add_evaluation", full)
    code, out = cli("eval", "r", "--robustness", "--episodes", "2", "--store", db)
    assert code == 1 and "latency 2 periods" in out, out
    assert (
        out.strip().splitlines()[-1]
        == "error: this evaluation is not stored: store x: the disk that holds it is full"
    )


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--record", "x.mcap"], "leave out --record"),
        (["--stochastic"], "leave out --stochastic"),
    ],
)
def test_robustness_refuses_what_it_does_not_do(tmp_path: Path, fast: Path, args, needle, monkeypatch):
    monkeypatch.chdir(tmp_path)
    db = str(tmp_path / "runs.db")
    stored_run(db, steps=1000, config=fast, name="r", overrides=["sim.task.max_steps=60"])
    code, out = cli("eval", "r", "--robustness", *args, "--store", db)
    assert code == 1 and needle in out and len(out.strip().splitlines()) == 1, out


def test_a_perturbation_past_a_limit_is_refused_before_any_episode(tmp_path: Path, fast: Path):
    db = str(tmp_path / "runs.db")
    stored_run(db, steps=1000, config=fast, name="r", overrides=["sim.robot.latency_steps=19"])
    with open_store(db) as store:
        before = len(store.list_evaluations("r"))
    code, out = cli("eval", "r", "--robustness", "--episodes", "2", "--store", db)
    assert code == 1 and len(out.strip().splitlines()) == 1, out
    assert "'latency 2 periods' cannot be applied to run 1 (r)" in out and "latency_steps" in out, out
    with open_store(db) as store:
        assert len(store.list_evaluations("r")) == before


def test_robustness_of_a_swing_up_run_is_one_line(tmp_path: Path):
    db = str(tmp_path / "runs.db")
    stored_run(db, env="swingup", algo="dqn", steps=1000, name="s", overrides=["train.eval_episodes=2"])
    code, out = cli("eval", "s", "--robustness", "--episodes", "2", "--store", db)
    assert code == 1 and "is a swingup run" in out and len(out.strip().splitlines()) == 1, out


def test_the_shipped_recipe_is_found_by_its_name(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no robust.toml here: navrl's own
    db = str(tmp_path / "runs.db")
    code, out = cli("create", "--config", "robust.toml", "--store", db, "--json")
    assert code == 0, out
    with open_store(db) as store:
        randomize = store.get_run(1).config["sim"]["randomize"]
    assert randomize["latency_steps"] == [0, 3] and randomize["slip"] == [0.0, 0.25]
    code, out = cli("create", "--config", "nope.toml", "--store", db)
    assert code == 1 and "does not exist (navrl ships: " in out and "robust.toml" in out, out
