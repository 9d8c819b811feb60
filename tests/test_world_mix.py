"""Mixes of worlds (`--world boxes,maze`, `sim.worlds` with weights): each episode of each robot
draws its world; evaluations run world by world and pool; training metrics and periodic
evaluations per world; resume stays exact; what cannot draw a mix says so in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from navrl.checkpoints import decode
from navrl.config import SimConfig, apply_overrides, build_run_config
from navrl.errors import ConfigError
from navrl.evaluate import evaluate_policy
from navrl.runs import open_store
from navrl.sim.navsim import NavSim
from navrl.sim.robot import ObsLayout
from tests.helpers import assert_sim_continues_exactly, cli, heading_policy


def test_a_mix_is_the_world_list_or_the_weighted_pairs():
    assert SimConfig(world="boxes, maze").mix == (("boxes", 1.0), ("maze", 1.0))
    weighted = SimConfig(worlds=(("boxes", 3.0), ("maze", 1.0)))
    assert weighted.mix == (("boxes", 3.0), ("maze", 1.0)) and weighted.world_label == "boxes,maze"
    assert weighted.single("maze").mix == (("maze", 1.0),)
    for bad, needle in [
        ({"world": "boxes,"}, "names an empty world"),
        ({"world": "boxes,boxes"}, "names a world twice"),
        ({"worlds": (("boxes", 0.0),)}, "weight of 'boxes' must be > 0"),
    ]:
        with pytest.raises(ConfigError, match=needle):
            SimConfig(**bad)


def test_a_later_world_replaces_a_mix_set_before_it(tmp_path: Path, monkeypatch):
    """--world over a config file's sim.worlds, and a curriculum stage's sim.world over the
    run's mix: the one world wins (it was ignored: the mix trained on)."""
    mixed = apply_overrides(SimConfig(), {"worlds": [["boxes", 1], ["maze", 2]]}, prefix="sim.")
    assert apply_overrides(mixed, {"world": "empty"}, prefix="sim.").mix == (("empty", 1.0),)
    monkeypatch.chdir(tmp_path)
    db = str(tmp_path / "runs.db")
    code, out = cli("create", "--config", "generalist.toml", "--world", "maze", "--store", db)
    assert code == 0, out
    with open_store(db) as store:
        run = store.get_run(1)
    assert run.world == "maze" and run.config["sim"]["worlds"] == []
    staged = build_run_config(
        overrides=["sim.worlds=[['boxes', 1], ['maze', 2]]"],
        options={"train.curriculum": [{"settings": ["sim.world=empty"], "max_steps": 10}, {}]},
    )
    assert staged.stage_task(0).world_label == "empty" and staged.stage_task(1).world_label == "boxes,maze"


def test_each_episode_draws_its_world_with_the_odds_and_lives_in_its_tile():
    sim = NavSim(SimConfig(worlds=(("empty", 3.0), ("maze", 1.0))), 4)
    try:
        sim.rngs = [np.random.default_rng(s) for s in range(4)]
        seen = []
        for _ in range(100):
            sim.reset_robots(np.arange(4))
            for i in range(4):
                w = int(sim.world_N[i])
                seen.append(w)
                assert np.array_equal(sim.origin_N2[i], sim.tile_origins_NK2[i, w])
                assert sim.world_of(i).name == ("empty", "maze")[w]
                width, height = sim.world_of(i).size_m
                assert abs(sim.x[i]) <= width / 2 and abs(sim.y[i]) <= height / 2  # centred arena
        share = np.mean(np.array(seen) == 0)
        assert 0.68 < share < 0.82  # 3 : 1 over 400 episodes (sd ≈ 0.02)
        with pytest.raises(RuntimeError, match="draws its worlds from empty,maze"):
            _ = sim.world
    finally:
        sim.close()


def test_the_scan_sees_the_world_of_the_episode():
    """In the empty arena a 3.5 m lidar often sees nothing; in the maze every scan hits walls."""
    sim = NavSim(SimConfig(world="empty,maze", lidar=SimConfig().lidar), 2)
    try:
        sim.rngs = [np.random.default_rng(s) for s in (1, 2)]
        free = {"empty": [], "maze": []}
        for _ in range(30):
            sim.reset_robots(np.arange(2))
            for i in range(2):
                free[sim.world_of(i).name].append(
                    np.mean(sim.true_ranges_NB[i] >= sim.lidar.max_range_m - 1e-6)
                )
        assert np.mean(free["empty"]) > np.mean(free["maze"]) + 0.2
    finally:
        sim.close()


def test_a_saved_mix_continues_exactly():
    assert_sim_continues_exactly(SimConfig(world="boxes,warehouse,maze"))


def test_a_mix_is_evaluated_world_by_world_on_the_episodes_each_has_alone():
    cfg = SimConfig(world="empty,pillars")
    policy = heading_policy(ObsLayout.of(cfg))
    pooled = evaluate_policy(policy, cfg, episodes=4, seed=123)
    assert pooled.world == "empty,pillars" and len(pooled.episodes) == 8
    for name in ("empty", "pillars"):
        alone = evaluate_policy(policy, cfg.single(name), episodes=4, seed=123)
        assert pooled.per_world[name].episodes == alone.episodes
    assert pooled.episodes == [*pooled.per_world["empty"].episodes, *pooled.per_world["pillars"].episodes]


def test_training_on_a_mix_logs_each_world_and_resumes_exactly(tmp_path: Path, tiny: Path):
    db = str(tmp_path / "runs.db")
    args = ("--config", str(tiny), "--world", "boxes,maze", "--seed", "2", "--store", db)
    assert cli("train", *args, "--steps", "800", "--name", "whole")[0] == 0
    assert cli("train", *args, "--steps", "400", "--name", "split")[0] == 0
    assert cli("resume", "split", "--steps", "800", "--store", db)[0] == 0
    with open_store(db) as store:
        whole, split = store.get_run("whole"), store.get_run("split")
        assert whole.world == "boxes,maze"
        for key in (
            "train/maze/episodes",
            "train/boxes/success_rate",
            "eval/maze/success_rate",
            "learner/loss",
        ):
            a, b = store.metric_history(whole.id, key), store.metric_history(split.id, key)
            assert a.values and (a.steps, a.values) == (b.steps, b.values), key
        states = [
            decode(store.load_checkpoint(store.find_checkpoint(r.id, "last"), "state"))
            for r in (whole, split)
        ]
    assert np.array_equal(states[0]["env"]["world_N"].numpy(), states[1]["env"]["world_N"].numpy())
    for name, tensor in states[0]["learner"]["q_net"].items():
        assert tensor.equal(states[1]["learner"]["q_net"][name]), name


def test_eval_of_a_mix_prints_and_stores_each_world(tmp_path: Path, tiny: Path):
    db = str(tmp_path / "runs.db")
    assert (
        cli("train", "--config", str(tiny), "--world", "empty,pillars", "--steps", "400", "--store", db)[0]
        == 0
    )
    code, out = cli("eval", "1", "--episodes", "3", "--store", db, "--json")
    assert code == 0, out
    ev = json.loads(out)
    assert ev["episodes"] == 6 and set(ev["per_world"]) == {"empty", "pillars"}
    with open_store(db) as store:
        tests = [e for e in store.list_evaluations(1) if e.eval_seed == ev["eval_seed"]]
    assert [(e.world, e.episodes) for e in tests] == [("empty", 3), ("pillars", 3), ("empty,pillars", 6)]
    code, out = cli("runs", "list", "--store", db, "--json")
    assert json.loads(out)[0]["last_success_rate"] == ev["success_rate"]  # the pooled one is the last
    code, out = cli("eval", "1", "--episodes", "2", "--store", db)
    assert "per world" in out and "pillars" in out
    code, out = cli("eval", "1", "--episodes", "2", "--world", "pillars", "--store", db, "--json")
    assert code == 0 and json.loads(out)["world"] == "pillars"  # one world of the mix, as transfer


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["render", "1", "-o", "x.png"], "drives in a mix of worlds (empty,pillars); draw one of them"),
        (["eval", "1", "--record", "x.mcap"], "record one of them with --world W"),
    ],
)
def test_what_draws_one_map_refuses_a_mix_in_one_line(tmp_path: Path, tiny: Path, args, needle, monkeypatch):
    monkeypatch.chdir(tmp_path)
    db = str(tmp_path / "runs.db")
    assert (
        cli("train", "--config", str(tiny), "--world", "empty,pillars", "--steps", "400", "--store", db)[0]
        == 0
    )
    code, out = cli(*args, "--store", db)
    assert code == 1 and needle in out and len(out.strip().splitlines()) == 1, out
    assert not list(tmp_path.glob("x.*"))


def test_world_files_in_a_mix_are_stored_as_absolute_paths(tmp_path: Path, tiny: Path, monkeypatch):
    (tmp_path / "lab.toml").write_text('name = "lab"\nsize_m = [5.0, 4.0]\n')
    monkeypatch.chdir(tmp_path)
    db = str(tmp_path / "runs.db")
    code, out = cli("create", "--config", str(tiny), "--world", "boxes,lab.toml", "--store", db)
    assert code == 0, out
    with open_store(db) as store:
        assert store.get_run(1).world == f"boxes,{tmp_path / 'lab.toml'}"
    cfg = apply_overrides(SimConfig(), {"worlds": [["lab.toml", 2.0], ["maze", 1.0]]})
    code, out = cli(
        "create", "--config", str(tiny), "--set", "sim.worlds=[['lab.toml',2],['maze',1]]", "--store", db
    )
    assert code == 0, out
    with open_store(db) as store:
        stored = store.get_run(2).config["sim"]["worlds"]
    assert stored == [[str(tmp_path / "lab.toml"), 2.0], ["maze", 1.0]] and cfg.mix[0] == ("lab.toml", 2.0)


def test_a_mix_env_draws_the_world_of_its_episode():
    from navrl.sim.env import NavEnv

    env = NavEnv(SimConfig(world="empty,maze"), render_mode="rgb_array")
    try:
        for seed in range(4):
            env.reset(seed=seed)
            frame = env.render()
            assert frame.ndim == 3 and frame.shape[2] == 3
    finally:
        env.close()


def test_the_shipped_generalist_recipe_creates_a_run(tmp_path: Path, monkeypatch):
    """generalist.toml: TD3 with a forward-speed floor, every world, the geodesic reward."""
    monkeypatch.chdir(tmp_path)  # navrl's own copy, not a file here
    db = str(tmp_path / "runs.db")
    code, out = cli("create", "--config", "generalist.toml", "--seed", "3", "--store", db)
    assert code == 0, out
    with open_store(db) as store:
        run = store.get_run(1)
    sim = run.config["sim"]
    assert run.algo == "td3" and sim["action"] == "continuous" and sim["robot"]["v_min_mps"] == 0.1
    assert sim["reward"]["progress"]["distance"] == "geodesic"
    worlds = ["empty", "pillars", "boxes", "warehouse", "corridor", "maze"]
    assert [name for name, _ in sim["worlds"]] == worlds


def test_a_world_file_edited_after_the_run_was_made_is_refused(tmp_path: Path, tiny: Path):
    lab = tmp_path / "lab.toml"
    lab.write_text('name = "lab"\nsize_m = [6.0, 6.0]\n')
    db = str(tmp_path / "s.db")
    code, out = cli(
        "create", "--world", f"{lab},maze", "--steps", "400", "--config", str(tiny), "--store", db
    )
    assert code == 0, out
    with open_store(db) as store:
        (pinned,) = store.get_run(1).config["sim"]["world_files"]
    assert pinned[0] == str(lab.resolve()) and len(pinned[1]) == 64
    lab.write_text('name = "lab"\nsize_m = [8.0, 8.0]\n')  # another world under the same name
    code, out = cli("train", "1", "--store", db)
    assert code == 1 and f"world file {lab.resolve()} has changed since this run was created" in out, out
    with open_store(db) as store:
        assert store.get_run(1).status == "created"  # given back untouched
    lab.write_text('name = "lab"\nsize_m = [6.0, 6.0]\n')  # as it was: the run trains
    assert cli("train", "1", "--store", db)[0] == 0
    lab.write_text('name = "lab"\nsize_m = [7.0, 7.0]\n')
    code, out = cli("eval", "1", "--episodes", "2", "--store", db)
    assert code == 1 and "has changed" in out
    code, out = cli("eval", "1", "--episodes", "2", "--world", "boxes", "--store", db)  # another world
    assert code == 0, out
