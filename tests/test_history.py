"""Observation history (`sim.observation.history=k`): the policy sees its last k frames, newest
first; a new episode starts with k copies of its first frame; the mirror, the controllers,
resume and export all read the frames as laid out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from navrl.config import ObservationConfig, SimConfig
from navrl.sim.navsim import NavSim
from navrl.sim.robot import ObsLayout
from tests.helpers import assert_sim_continues_exactly, cli, stored_run

THREE = SimConfig(observation=ObservationConfig(history=3))


def test_the_layout_repeats_the_frame():
    one, three = ObsLayout.of(SimConfig()), ObsLayout.of(THREE)
    assert three.frame_size == one.size == 41 and three.size == 123
    assert three.frame(2) == slice(82, 123) and three.goal_sin == one.goal_sin
    space_one, space_three = one.space(SimConfig().robot, 8.5), three.space(THREE.robot, 8.5)
    assert np.array_equal(space_three.low, np.tile(space_one.low, 3))
    mirror_one, mirror_three = one.mirror(), three.mirror()
    for j in range(3):  # each frame mirrors within itself, as the single frame does
        block = slice(j * 41, (j + 1) * 41)
        assert [i - j * 41 for i in mirror_three["obs_index"][block]] == list(mirror_one["obs_index"])
        assert mirror_three["obs_sign"][block] == mirror_one["obs_sign"]
    assert json.dumps(three.to_dict())  # the export sidecar's description


def test_frames_age_by_one_each_step_and_a_new_episode_fills_them():
    sim = NavSim(THREE, 2)
    try:
        sim.rngs = [np.random.default_rng(s) for s in (4, 5)]
        first = sim.reset_robots(np.arange(2)).reshape(2, 3, 41)
        assert np.array_equal(first[:, 1], first[:, 0]) and np.array_equal(first[:, 2], first[:, 0])
        seen = [first[:, 0]]
        for _ in range(3):
            obs = sim.step(np.array([2, 0]))[0].reshape(2, 3, 41)
            seen.append(obs[:, 0])
            t = len(seen) - 1
            for j in (1, 2):  # frame j is the frame of step t - j (the first one before the start)
                assert np.array_equal(obs[:, j], seen[max(0, t - j)]), (t, j)
        assert np.array_equal(sim.observations(), obs.reshape(2, -1))
        again = sim.reset_robots(np.array([1])).reshape(1, 3, 41)
        assert np.array_equal(again[0, 1], again[0, 0]) and np.array_equal(again[0, 2], again[0, 0])
        assert np.array_equal(sim.observations().reshape(2, 3, 41)[0], obs[0])  # robot 0 untouched
    finally:
        sim.close()


def test_a_sim_with_history_continues_exactly():
    assert_sim_continues_exactly(THREE)


def test_training_evaluating_and_exporting_with_history(tmp_path: Path, tiny: Path):
    db = str(tmp_path / "runs.db")
    args = ("--config", str(tiny), "--set", "sim.observation.history=4", "--store", db)
    code, out = cli("train", *args, "--steps", "400", "--json")
    assert code == 0, out
    code, out = cli("eval", "1", "--episodes", "2", "--store", db, "--json")
    assert code == 0, out
    target = tmp_path / "policy.pt"
    code, out = cli("export", "checkpoint", "1", "--format", "state-dict", "-o", str(target), "--store", db)
    assert code == 0 and "parity on 1,000 env observations" in out, out
    sidecar = json.loads(Path(str(target) + ".json").read_text())
    assert sidecar["observation"]["size"] == 4 * 41 and sidecar["observation"]["history"] == 4


def test_a_controller_reads_the_current_frame(tmp_path: Path):
    db = str(tmp_path / "runs.db")
    stored_run(db, algo="dwa", name="d", world="pillars", overrides=["sim.observation.history=3"])
    code, out = cli("eval", "d", "--episodes", "6", "--store", db, "--json")
    assert code == 0 and json.loads(out)["success_rate"] >= 0.8, out
