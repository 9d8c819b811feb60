"""Starting a run from another run's weights (`--init-from`, `--init-replay`): what it takes
over, what it keeps its own, the lineage it stores, and one line for every way it cannot fit."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from navrl.checkpoints import decode
from navrl.config import ScheduleConfig
from navrl.learners.replay import ReplayBuffer, Transitions
from navrl.runs import init_options, open_store, start_training
from tests.helpers import cli, stored_run


def _last_state(db: str, ref: str) -> dict:
    """The learner state in the last checkpoint of run ``ref``."""
    with open_store(db) as store:
        blob = store.load_checkpoint(store.find_checkpoint(ref, "last"), "state")
    return decode(blob)["learner"]


def _started(db: str, ref: str):
    """The learner of created run ``ref`` as training starts: (its state, its replay buffer)."""
    with open_store(db) as store:
        trainer = start_training(store, store.get_run(ref), resume=False)  # starts it fresh
        try:
            return trainer.learner.state(), trainer.learner.buffer
        finally:
            trainer.close()


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _created(db: str, *args: str) -> dict:
    code, out = cli("create", *args, "--store", db, "--json")
    assert code == 0, out
    return json.loads(out)


@pytest.mark.parametrize("algo", ["dqn", "td3"])
def test_a_run_starts_from_every_network_of_the_last_checkpoint(tmp_path: Path, fast: Path, algo: str):
    db = str(tmp_path / "runs.db")
    source = stored_run(db, algo=algo, steps=1000, config=fast, name="src")
    _created(
        db,
        "--algo",
        algo,
        "--config",
        str(fast),
        "--seed",
        "7",
        "--world",
        "maze",
        "--name",
        "ft",
        "--init-from",
        "src",
    )
    fresh = _created(db, "--algo", algo, "--config", str(fast), "--seed", "7", "--name", "fresh")
    theirs = _last_state(db, str(source.id))
    ours, buffer = _started(db, "ft")
    scratch, _ = _started(db, str(fresh["id"]))
    networks = (
        ("q_net", "target_net") if algo == "dqn" else ("actor", "actor_target", "critics", "critics_target")
    )
    for name in networks:
        assert _same(theirs[name], ours[name]), name
        assert not _same(scratch[name], ours[name]), name  # seed 7 would have drawn others
    assert ours["counters"]["step"] == 0 and len(buffer) == 0  # the rest is its own, fresh


def test_from_a_best_checkpoint_td3_takes_the_actor_and_keeps_fresh_critics(tmp_path: Path, fast: Path):
    db = str(tmp_path / "runs.db")
    stored_run(db, algo="td3", steps=1000, config=fast, name="src")
    _created(
        db, "--algo", "td3", "--config", str(fast), "--seed", "7", "--name", "ft", "--init-from", "src:best"
    )
    theirs, (ours, _) = _last_state(db, "src"), _started(db, "ft")
    assert _same(theirs["actor"], ours["actor"]) and _same(theirs["actor"], ours["actor_target"])
    assert not _same(theirs["critics"], ours["critics"])


@pytest.mark.parametrize("algo", ["dqn", "td3"])
def test_exploration_restarts_or_continues_where_the_source_stood(tmp_path: Path, fast: Path, algo: str):
    db = str(tmp_path / "runs.db")
    code, out = cli(
        "train", "--algo", algo, "--config", str(fast), "--steps", "1000", "--name", "src", "--store", db
    )
    assert code == 0, out
    common = ("--algo", algo, "--config", str(fast), "--seed", "7", "--init-from", "src")
    _created(db, *common, "--name", "again", "--set", "init.exploration=restart")
    _created(db, *common, "--name", "on")  # continue: the default
    key = "dqn.epsilon" if algo == "dqn" else "td3.exploration_noise"
    _created(db, *common, "--name", "half", "--set", f"{key}.kind=linear", "--set", "init.exploration=0.25")
    with open_store(db) as store:
        learners = {}
        for ref in ("again", "on", "half"):
            trainer = start_training(store, store.get_run(ref), resume=False)
            learners[ref] = trainer.learner
            trainer.close()
    obs = np.zeros((3, learners["on"].obs_size), np.float32)
    if algo == "dqn":
        schedule = learners["on"].config.epsilon
        assert learners["again"].epsilon == schedule.start
        assert learners["on"].epsilon == schedule.value(1000) != schedule.start
    else:
        schedule = learners["on"].config.exploration_noise
        assert learners["again"].noise_std == schedule.start
        assert learners["on"].noise_std == schedule.value(1000) != schedule.start
        # no random warm-up: the source's actor acts, with noise around its action
        greedy = learners["on"].act(obs, explore=False)
        explored = learners["on"].act(obs, explore=True)
        spread = np.abs(explored - greedy).max()
        assert 0 < spread < 1.0
    assert learners["on"].state()["counters"]["schedule_offset"] == 1000
    half = learners["half"]  # entered where its own schedule comes down to 0.25
    entered = half.epsilon if algo == "dqn" else half.noise_std
    assert entered == pytest.approx(0.25, abs=1e-4) and half.state()["counters"]["schedule_offset"] > 0


@pytest.mark.parametrize(
    ("schedule", "value", "step"),
    [
        (dict(kind="linear", start=1.0, end=0.05, decay_steps=40_000), 0.5, 21_053),
        (dict(kind="linear", start=1.0, end=0.05, decay_steps=40_000), 0.05, 40_000),
        (dict(kind="linear", start=1.0, end=0.05, decay_steps=40_000), 1.0, 0),
        (dict(kind="exponential", start=1.0, end=0.0, decay_steps=1000), math.exp(-2), 2000),
        (dict(kind="constant", start=0.3), 0.3, 0),
    ],
)
def test_a_schedule_is_entered_at_the_first_step_it_comes_to_a_value(schedule: dict, value: float, step: int):
    config = ScheduleConfig(**schedule)
    assert config.step_at(value) == step
    assert config.value(step) <= value + 1e-12 and (step == 0 or config.value(step - 1) > value)


def test_a_fine_tuned_source_passes_on_where_its_schedule_stood(tmp_path: Path, fast: Path):
    db = str(tmp_path / "runs.db")
    for name, source in (("src", ()), ("mid", ("--init-from", "src"))):
        args = ("--config", str(fast), "--steps", "1000", "--name", name, *source, "--store", db)
        code, out = cli("train", *args)
        assert code == 0, out
    _created(db, "--config", str(fast), "--name", "last", "--init-from", "mid")
    ours, _ = _started(db, "last")
    assert ours["counters"]["schedule_offset"] == 2000  # 1000 steps of src, then 1000 of mid


def test_exploration_must_be_restart_or_continue(tmp_path: Path, fast: Path):
    db = str(tmp_path / "runs.db")
    code, out = cli("create", "--config", str(fast), "--set", "init.exploration=warm", "--store", db)
    assert code == 1 and len(out.strip().splitlines()) == 1
    assert "init.exploration" in out and "'restart', 'continue' or an ε / σ >= 0" in out


def test_the_replay_comes_along_oldest_first(tmp_path: Path, tiny: Path):
    db = str(tmp_path / "runs.db")
    code, out = cli(
        "train", "--config", str(tiny), "--steps", "400", "--name", "src", "--store", db, "--json"
    )
    assert code == 0, out
    _created(db, "--config", str(tiny), "--seed", "3", "--name", "ft", "--init-from", "src", "--init-replay")
    theirs = _last_state(db, "src")["replay"]
    _, ours = _started(db, "ft")
    n = int(theirs["size"])  # 400 steps less the n-step windows still open
    assert len(ours) == n > 300
    assert np.array_equal(ours.obs[:n], theirs["obs"].numpy())  # not yet wrapped: slot order is age order
    assert np.array_equal(ours.action[:n], theirs["action"].numpy())


def test_add_saved_keeps_the_newest_transitions_in_order():
    def buffer(capacity: int) -> ReplayBuffer:
        return ReplayBuffer(capacity=capacity, obs_size=1, action_shape=(), action_dtype=np.int64)

    def transitions(values: np.ndarray) -> Transitions:
        n = len(values)
        obs = values.astype(np.float32).reshape(n, 1)
        false = np.zeros(n, bool)
        return Transitions(obs, values.astype(np.int64), obs[:, 0], obs, false, false, np.ones(n, np.float32))

    full = buffer(5)
    full.add(transitions(np.arange(7)))  # wrapped: slots hold 5, 6, 2, 3, 4
    small = buffer(3)
    assert small.add_saved(full.state()) == 3
    assert small.action[:3].tolist() == [4, 5, 6]  # the newest three, oldest first
    roomy = buffer(10)
    assert roomy.add_saved(full.state()) == 5
    assert roomy.action[:5].tolist() == [2, 3, 4, 5, 6]


@pytest.mark.parametrize("exploration", ["restart", "continue"])
def test_a_fine_tuned_run_resumes_exactly(tmp_path: Path, tiny: Path, exploration: str):
    db = str(tmp_path / "runs.db")
    cli("train", "--config", str(tiny), "--steps", "400", "--name", "src", "--store", db)
    args = ("--config", str(tiny), "--seed", "4", "--world", "pillars", "--init-from", "src", "--store", db)
    args += ("--set", f"init.exploration={exploration}")
    assert cli("train", *args, "--steps", "800", "--name", "whole")[0] == 0
    assert cli("train", *args, "--steps", "400", "--name", "split")[0] == 0
    assert cli("resume", "split", "--steps", "800", "--store", db)[0] == 0
    whole, split = _last_state(db, "whole"), _last_state(db, "split")
    for name in ("q_net", "target_net", "optimizer"):
        assert (
            _same(whole[name], split[name]) if name != "optimizer" else str(whole[name]) == str(split[name])
        )


def test_the_lineage_is_stored_and_shown(tmp_path: Path, fast: Path):
    db = str(tmp_path / "runs.db")
    source = stored_run(db, steps=1000, config=fast, name="boxes-policy")
    _created(db, "--config", str(fast), "--name", "ft", "--init-from", "boxes-policy:1000")
    _, out = cli("runs", "show", "ft", "--store", db, "--json")
    init = json.loads(out)["config"]["init"]
    with open_store(db) as store:
        checkpoint = store.find_checkpoint(source.id, "1000")
    assert init["run"] == str(source.id) and init["checkpoint"] == "1000"
    assert init["checkpoint_id"] == checkpoint.id and init["sha256"] == checkpoint.state.sha256
    _, out = cli("runs", "show", "ft", "--store", db)
    assert f"started from run {source.id} (boxes-policy), its 1000 checkpoint" in out


def test_run_names_may_hold_colons():
    assert init_options("a:b") == [("init.run", "a:b")]
    assert init_options("a:b:best") == [("init.run", "a:b"), ("init.checkpoint", "best")]
    assert init_options("12:150000") == [("init.run", "12"), ("init.checkpoint", "150000")]
    assert init_options(None) == []


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--init-from", "nope"], "--init-from: no run 'nope'"),
        (
            ["--init-from", "src:newest"],
            "(after ':' comes the checkpoint: best, last or a step number, not 'newest')",
        ),
        (["--init-from", "src:777"], "has no checkpoint at step 777"),
        (["--init-from", "src", "--set", "sim.lidar.n_beams=18"], "has observation size 41, this run 23"),
        (
            ["--init-from", "src", "--set", "sim.observation.last_command=false"],
            "observation size 41, this run 39",
        ),
        (
            ["--init-from", "src", "--set", "sim.discrete_actions=[[1,0],[0.5,1],[0.5,-1]]"],
            "has actions 7, this run 3 (set by sim.discrete_actions)",
        ),
        (["--init-from", "src", "--set", "dqn.network.hidden_sizes=[32]"], "do not fit this run's networks"),
        (["--init-from", "src", "--set", "dqn.dueling=false"], "do not fit this run's networks"),
        (["--init-from", "src", "--algo", "td3"], "is dqn on nav, this run td3 on nav"),
        (["--init-from", "src", "--algo", "dwa"], "--init-from: dwa has no learned weights"),
        (["--init-from", "src:best", "--init-replay"], "holds only policy weights, no replay"),
        (["--init-from", "src", "--init-replay", "--set", "dqn.gamma=0.9"], "made with other dqn.gamma"),
        (
            ["--init-from", "src", "--init-replay", "--set", "dqn.replay.enabled=false"],
            "has no replay buffer",
        ),
        (["--init-replay"], "needs init.run"),
        (["--set", "init.exploration=0.5"], "init.exploration: says how a fine-tuned run explores"),
        (["--set", "init.checkpoint=best"], "init.checkpoint: says its source, so it needs init.run"),
        (["--set", "init.checkpoint=newest"], "init.checkpoint: must be best, last or a step number"),
        (
            ["--init-from", "src", "--set", "dqn.epsilon.end=0.05", "--set", "init.exploration=0.01"],
            "init.exploration=0.01: dqn.epsilon cannot be entered there: it never comes down to 0.01",
        ),
        (
            ["--init-from", "src", "--set", "init.exploration=1.5"],
            "init.exploration=1.5: dqn.epsilon cannot be entered there: it starts at 1, below 1.5",
        ),
        (
            ["--init-from", "src", "--set", "dqn.epsilon.kind=constant", "--set", "init.exploration=0.2"],
            "init.exploration=0.2: dqn.epsilon cannot be entered there: it does not decay",
        ),
    ],
)
def test_a_source_that_does_not_fit_is_one_line_and_nothing_is_stored(
    tmp_path: Path, fast: Path, args: list[str], needle: str
):
    db = str(tmp_path / "runs.db")
    stored_run(db, steps=1000, config=fast, name="src")
    code, out = cli("train", "--config", str(fast), *args, "--store", db)
    assert code == 1, out
    assert needle in out, out
    assert "Traceback" not in out and len(out.strip().splitlines()) == 1, out
    with open_store(db) as store:
        assert [r.name for r in store.list_runs()] == ["src"]


def test_a_source_deleted_before_training_is_one_line_and_the_run_stays_created(tmp_path: Path, fast: Path):
    db = str(tmp_path / "runs.db")
    stored_run(db, steps=1000, config=fast, name="src")
    created = _created(db, "--config", str(fast), "--name", "ft", "--init-from", "src")
    code, out = cli("runs", "delete", "src", "--yes", "--store", db)
    assert code == 0 and f"note: run {created['id']} (ft) starts from it and has not trained yet" in out, out
    code, out = cli("train", str(created["id"]), "--store", db)
    assert code == 1 and "which is no longer in the store" in out, out
    assert len(out.strip().splitlines()) == 1, out
    with open_store(db) as store:
        assert store.get_run("ft").status == "created"


def test_a_pinned_periodic_checkpoint_outlives_the_sources_pruning(tmp_path: Path, tiny: Path):
    db = str(tmp_path / "runs.db")
    assert cli("train", "--config", str(tiny), "--steps", "800", "--name", "src", "--store", db)[0] == 0
    _created(db, "--config", str(tiny), "--steps", "400", "--name", "ft", "--init-from", "src:400")
    # The source trains on: its default keep_checkpoints (2) prunes the states of 400 and 800,
    # but step 400 is what the child, not yet trained, starts from.
    code, out = cli("resume", "src", "--steps", "1600", "--store", db)
    assert code == 0, out
    with open_store(db) as store:
        kept = [c.step for c in store.list_checkpoints("src") if c.resumable and c.kind == "periodic"]
    assert kept == [400, 1200, 1600]
    code, out = cli("train", "ft", "--store", db)  # it trains; with a checkpoint of its own,
    assert code == 0, out  # the source may prune step 400 after all
    assert cli("resume", "src", "--steps", "2000", "--store", db)[0] == 0
    with open_store(db) as store:
        kept = [c.step for c in store.list_checkpoints("src") if c.resumable and c.kind == "periodic"]
    assert kept == [1600, 2000]


def test_compare_groups_fine_tuned_runs_apart_from_fresh_ones(tmp_path: Path, fast: Path):
    db = str(tmp_path / "runs.db")
    for seed in (1, 2):
        stored_run(db, steps=1000, config=fast, name=f"src-{seed}", overrides=[f"train.seed={seed}"])
        stored_run(
            db,
            steps=1000,
            config=fast,
            name=f"ft-{seed}",
            overrides=[f"train.seed={seed}", f"init.run=src-{seed}"],
        )
    code, out = cli("compare", "--store", db, "--json")
    assert code == 0, out
    data = json.loads(out)
    names = {r["id"]: r["name"] for r in data["runs"]}
    groups = {g["label"]: sorted(names[i] for i in g["runs"]) for g in data["groups"]}
    assert groups == {"init.fine_tuned=false": ["src-1", "src-2"], "init.fine_tuned=true": ["ft-1", "ft-2"]}


def test_the_replay_check_reads_the_reward_that_made_the_transitions():
    """A curriculum source's newest transitions are its last stage's; the swing-up's reward
    settings are its own (there is no swingup.reward section to compare)."""
    from navrl.config import build_run_config
    from navrl.errors import NavrlError
    from navrl.finetune import _check_replay

    staged = [{"settings": ["sim.world=empty"], "max_steps": 10}, {"settings": [_GEODESIC]}]
    source = build_run_config(options={"train.curriculum": staged})
    _check_replay(source, build_run_config(overrides=[_GEODESIC]), "src", "state", 10)  # the same reward
    with pytest.raises(NavrlError, match=re.escape("made with other sim.reward.progress.distance")):
        _check_replay(source, build_run_config(), "src", "state", 10)
    swing = {"env": "swingup", "algo": "dqn"}
    for setting in ("swingup.off_track_reward=-5", "swingup.plant.pole_length_m=1.2"):
        with pytest.raises(NavrlError, match=re.escape(f"made with other {setting.partition('=')[0]}")):
            _check_replay(
                build_run_config(options=swing),
                build_run_config(options=swing, overrides=[setting]),
                "s",
                "state",
                1,
            )


_GEODESIC = "sim.reward.progress.distance=geodesic"
