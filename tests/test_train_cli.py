"""Train, resume, evaluate and inspect runs through the CLI (CliRunner and real processes)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from navrl.checkpoints import decode
from navrl.cli import app
from navrl.config import task_defaults
from navrl.evaluate import validation_block_seed
from navrl.store import Run, Store
from tests.helpers import TINY, cli, fill, full_disk, ram_disk, resize, runner

REPO = Path(__file__).resolve().parents[1]


def store_at(tmp_path: Path) -> str:
    return str(tmp_path / "runs.db")


def metric_stream(store: Store, run: int) -> dict[str, list[tuple[int, float]]]:
    """Every metric but wall-clock ones, as (step, value) lists."""
    out = {}
    for key in store.metric_keys(run):
        if key.startswith("time/"):
            continue
        series = store.metric_history(run, key)
        out[key] = list(zip(series.steps, series.values, strict=True))
    return out


def evaluations(store: Store, run: int) -> list[tuple]:
    return [
        (e.step, e.success_rate, e.collision_rate, e.timeout_rate, e.mean_return, e.mean_steps, e.spl)
        for e in store.list_evaluations(run)
    ]


def assert_same_training(store: Store, first: str, second: str) -> None:
    """Two runs trained alike: the same final weights, metrics (but wall time) and evaluations."""
    a, b = store.get_run(first).id, store.get_run(second).id
    wa, wb = final_policy(store, a), final_policy(store, b)
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    assert metric_stream(store, a) == metric_stream(store, b)
    assert evaluations(store, a) == evaluations(store, b)


def final_policy(store: Store, run: int) -> dict[str, torch.Tensor]:
    ckpt = store.find_checkpoint(run, "last")
    return decode(store.load_checkpoint(ckpt, "weights"))["policy"]


def test_train_creates_and_trains_a_run(tmp_path: Path, fast: Path) -> None:
    db = store_at(tmp_path)
    code, out = cli(
        "train", "--steps", "2000", "--seed", "3", "--config", str(fast), "--store", db, "--name", "first"
    )
    assert code == 0, out
    assert out.splitlines()[0].startswith("run 1 (first): dqn in boxes, 2,000 steps, seed 3")
    assert "success rate" in out
    with Store.open(db) as st:
        run = st.get_run("first")
        assert run.status == "finished" and run.steps_done == 2000
        assert [e.step for e in st.list_evaluations(run.id)] == [1000, 2000]
        assert st.find_checkpoint(run.id, "last").kind == "final"
        assert st.best_checkpoint(run.id) is not None
        keys = st.metric_keys(run.id)
        for key in (
            "train/episode_return",
            "train/success_rate",
            "learner/loss",
            "learner/q_mean",
            "learner/epsilon",
            "eval/success_rate",
            "time/sps",
        ):
            assert key in keys


def test_create_then_train_the_created_run(tmp_path: Path, fast: Path) -> None:
    db = store_at(tmp_path)
    code, out = cli(
        "create",
        "--algo",
        "td3",
        "--world",
        "pillars",
        "--steps",
        "800",
        "--config",
        str(fast),
        "--store",
        db,
        "--json",
    )
    assert code == 0, out
    created = json.loads(out)
    assert created["status"] == "created"
    code, out = cli("train", str(created["id"]), "--store", db, "--json")
    assert code == 0, out
    data = json.loads(out)
    assert data["status"] == "finished" and data["evaluation"]["episodes"] == 3
    with Store.open(db) as st:
        run = st.get_run(created["id"])
        assert run.config["sim"]["action"] == "continuous" and run.world == "pillars"


@pytest.mark.parametrize("algo", ["dqn", "td3"])
def test_a_run_split_by_resume_equals_the_uninterrupted_run(tmp_path: Path, fast: Path, algo: str) -> None:
    db = store_at(tmp_path)
    common = [
        "--algo",
        algo,
        "--seed",
        "7",
        "--config",
        str(fast),
        "--store",
        db,
        "--envs",
        "2",
        "--set",
        "dqn.replay.prioritized.enabled=true",
        "--set",
        "dqn.replay.n_step=3",
        "--set",
        "train.mirror=true",
    ]
    assert cli("train", "--steps", "3000", "--name", "straight", *common)[0] == 0
    assert cli("train", "--steps", "2000", "--name", "split", *common)[0] == 0
    code, out = cli("resume", "split", "--steps", "3000", "--store", db)
    assert code == 0, out
    with Store.open(db) as st:
        assert_same_training(st, "straight", "split")
        assert st.get_run("split").config["train"]["steps"] == 3000  # the settings follow the plan


def test_stop_at_success_ends_a_validated_run_and_resumes_exactly(tmp_path: Path, fast: Path) -> None:
    db = store_at(tmp_path)
    # A goal almost as large as the room: most validation episodes succeed whatever the policy does.
    common = ["--world", "empty", "--seed", "2", "--config", str(fast), "--store", db]
    common += ["--set", "sim.task.goal_radius_m=2.9", "--set", "train.eval_episodes=8"]
    rule = ["--set", "train.stop_at_success=0.5", "--set", "train.stop_window=2"]
    code, out = cli("train", "--steps", "8000", "--name", "stops", *common, *rule, "--json")
    assert code == 0, out
    result = json.loads(out)
    assert result["stopped_early"] and result["step"] == 2000  # the first two evaluations pass
    window = ["--set", "train.stop_at_success=0.5", "--set", "train.stop_window=4"]  # 3 evaluations
    code, out = cli("train", "--steps", "3000", "--name", "never", *common, *window)
    assert code == 0 and "stopped early" not in out
    with Store.open(db) as st:
        stopped = st.get_run("stops")
        assert stopped.status == "finished" and stopped.steps_done == stopped.steps_planned == 2000
        evaluations = st.list_evaluations(stopped.id)
        assert [e.success_rate >= 0.5 for e in evaluations] == [True, True]
        # the rule pools distinct episodes: each evaluation drives the next block of them
        assert [e.eval_seed for e in evaluations] == [validation_block_seed(2, n, 8) for n in (0, 1)]
        assert st.find_checkpoint(stopped.id, "last").kind == "final"
        assert st.get_run("never").steps_done == 3000
    code, out = cli("resume", "stops", "--store", db)
    assert code == 1 and "`navrl resume 1 --steps N`" in out
    # The rule's window is part of the resumable state: a run split after one evaluation stops
    # where the straight one did.
    code, _ = cli("train", "--steps", "1000", "--name", "split", *common, *rule)
    assert code == 0
    code, out = cli("resume", "split", "--steps", "8000", "--store", db, "--json")
    assert code == 0 and json.loads(out)["step"] == 2000 and json.loads(out)["stopped_early"]
    with Store.open(db) as st:
        resumed = st.list_evaluations(st.get_run("split").id)
        assert [(e.eval_seed, e.success_rate) for e in resumed] == [
            (e.eval_seed, e.success_rate) for e in evaluations
        ]


def test_navigation_runs_stop_by_default_once_two_validations_all_succeed(tmp_path: Path, fast: Path) -> None:
    db = store_at(tmp_path)
    common = ["--world", "empty", "--seed", "2", "--config", str(fast), "--store", db]
    common += ["--set", "sim.task.goal_radius_m=2.9", "--set", "train.eval_episodes=8"]
    code, out = cli("train", "--steps", "8000", "--name", "default-rule", *common)
    assert code == 0 and "stopped early: validation success 100% over the last 2 evaluations" in out
    code, out = cli(
        "train", "--steps", "6000", "--name", "no-rule", *common, "--set", "train.stop_at_success=none"
    )
    assert code == 0 and "stopped early" not in out
    with Store.open(db) as st:
        run = st.get_run("default-rule")
        rates = [e.success_rate for e in st.list_evaluations(run.id)]
        assert run.steps_done == run.steps_planned == 1000 * len(rates) < 8000
        assert rates[-2:] == [1.0, 1.0] and [1.0, 1.0] not in [
            rates[i : i + 2] for i in range(len(rates) - 2)
        ]
        assert st.get_run("no-rule").steps_done == 6000  # past where the rule stops the same run
    assert task_defaults("swingup").train.stop_at_success is None  # its README results train all steps


def test_eval_stores_an_evaluation_and_allows_transfer(finished_run: tuple[str, Run]) -> None:
    db, _ = finished_run
    code, out = cli(
        "eval",
        "1",
        "--episodes",
        "6",
        "--world",
        "warehouse",
        "--checkpoint",
        "last",
        "--store",
        db,
        "--json",
    )
    assert code == 0, out
    data = json.loads(out)
    assert data["world"] == "warehouse" and data["episodes"] == 6 and data["checkpoint_step"] == 1000
    assert 0 <= data["ci95"]["success_rate"][0] <= data["success_rate"] <= data["ci95"]["success_rate"][1]
    code, out = cli("eval", "1", "--episodes", "4", "--stochastic", "--store", db)
    assert code == 0 and "stochastic policy" in out
    with Store.open(db) as st:
        evs = st.list_evaluations(1)
        assert {e.world for e in evs} == {"boxes", "warehouse"} and not evs[-1].deterministic


def test_runs_list_show_delete(finished_run: tuple[str, Run]) -> None:
    db, _ = finished_run
    assert cli("create", "--algo", "td3", "--store", db, "--name", "gone")[0] == 0
    code, out = cli("runs", "list", "--store", db, "--json")
    rows = json.loads(out)
    assert [r["name"] for r in rows] == ["keep", "gone"] and rows[1]["status"] == "created"
    code, out = cli("runs", "list", "--status", "finished", "--store", db)
    assert "keep" in out and "gone" not in out
    code, out = cli("runs", "show", "keep", "--store", db)
    assert code == 0 and "checkpoints" in out and "last evaluation" in out and "train.steps" in out
    data = json.loads(cli("runs", "show", "keep", "--store", db, "--json")[1])
    assert data["config"]["train"]["steps"] == 1000 and data["checkpoints"]
    result = runner.invoke(app, ["runs", "delete", "gone", "--store", db], input="n\n")
    assert result.exit_code == 1
    assert cli("runs", "delete", "gone", "--store", db, "--yes")[0] == 0
    assert [r["name"] for r in json.loads(cli("runs", "list", "--store", db, "--json")[1])] == ["keep"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["resume", "42"], "no run '42'"),
        (["resume", "nobody"], "nobody"),
        (["eval", "7"], "no run '7'"),
        (["runs", "show", "nobody"], "nobody"),
        (["train", "--set", "dqn.learnig_starts=1"], "did you mean 'dqn.learning_starts'"),
        (["train", "--set", "train.steps=many"], "train.steps: expected an integer"),
        (["train", "--set", "train.eval_every=0"], "train.eval_every"),
        (["train", "--config", "missing.toml"], "config file 'missing.toml' does not exist"),
        (["train", "--world", "moon"], "unknown world 'moon'"),
        (["train", "--algo", "ppo"], "algo"),
        (["train", "--algo", "td3", "--set", "sim.action=discrete"], "td3 needs continuous"),
        (["create", "--seed", "100000"], "train.seed"),
        (["train", "--set", "sim.task.goal_radius_m=4.0"], "task.goal_radius_m"),
        (
            [
                "create",
                "--set",
                "train.mirror=true",
                "--set",
                "sim.discrete_actions=[[1.0, 0.5], [0.0, 1.0]]",
            ],
            "no mirror image",
        ),
    ],
)
def test_bad_input_is_one_line_and_changes_nothing(tmp_path: Path, args: list[str], message: str) -> None:
    db = store_at(tmp_path)
    Store.open(db).close()  # an empty store (read-only commands do not create one)
    before = json.loads(cli("runs", "list", "--store", db, "--json")[1])
    code, out = cli(*args, "--store", db)
    assert code == 1, out
    assert message in out and "Traceback" not in out
    assert len(out.strip().splitlines()) == 1
    assert json.loads(cli("runs", "list", "--store", db, "--json")[1]) == before


def test_finished_runs_and_runs_without_checkpoints_are_refused_clearly(
    finished_run: tuple[str, Run],
) -> None:
    db, _ = finished_run
    code, out = cli("resume", "1", "--store", db)
    assert code == 1 and "`navrl resume 1 --steps N`" in out
    code, out = cli("resume", "1", "--steps", "500", "--store", db)
    assert code == 1 and "--steps must be more" in out
    code, out = cli("resume", "1", "--steps", str(10**23), "--store", db)
    assert code == 1 and "--steps: 1e+23 is too large" in out and "Traceback" not in out
    assert cli("create", "--store", db)[0] == 0
    code, out = cli("eval", "2", "--store", db)
    assert code == 1 and "checkpoint" in out and "Traceback" not in out
    code, out = cli("resume", "2", "--store", db)
    assert code == 1 and "navrl train 2" in out


def test_an_unopenable_store_is_one_line(tmp_path: Path) -> None:
    code, out = cli("runs", "list", "--store", str(tmp_path / "no" / "such" / "dir" / "x.db"))
    assert code == 1 and "Traceback" not in out
    code, out = cli("runs", "list", "--store", "postgresql://nobody@127.0.0.1:1/none")
    assert code == 1 and "Traceback" not in out


# -- real processes: Ctrl-C and kill -9 -------------------------------------------------


def _spawn_training(db: str, fast: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "navrl.cli",
            "train",
            "--steps",
            "1000000",
            "--config",
            str(fast),
            "--store",
            db,
            "--json",
            *extra,
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(predicate, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    """Poll the store until predicate() holds; fail if the child dies or time runs out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"training exited early: {proc.communicate()}")
        try:
            if predicate():
                return
        except Exception:  # the store may not exist yet
            pass
        time.sleep(0.2)
    proc.kill()
    raise AssertionError("timed out waiting for training")


def _checkpoints(db: str) -> int:
    with Store.open(db) as st:
        return len([c for c in st.list_checkpoints(1) if c.resumable])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGHUP], ids=["ctrl-c", "terminal-closed"])
def test_ctrl_c_checkpoints_marks_interrupted_and_resume_continues(tmp_path: Path, fast: Path, sig) -> None:
    db = store_at(tmp_path)
    proc = _spawn_training(db, fast, "--set", "train.checkpoint_every=100000")
    _wait_for(lambda: Store.open(db).get_run(1).status == "running" and _metric_rows(db) > 0, proc)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "navrl resume 1" in err
    with Store.open(db) as st:
        run = st.get_run(1)
        assert run.status == "interrupted"
        ckpt = st.latest_checkpoint(1)
        assert ckpt is not None and ckpt.step == run.steps_done > 0
        stopped = run.steps_done
    code, out = cli("resume", "1", "--steps", str(stopped + 500), "--store", db)
    assert code == 0, out
    with Store.open(db) as st:
        assert st.get_run(1).status == "finished" and st.get_run(1).steps_done == stopped + 500


def _metric_rows(db: str) -> int:
    with Store.open(db) as st:
        return len(st.metric_keys(1))


def test_kill_9_leaves_a_running_run_that_resume_continues(tmp_path: Path, fast: Path) -> None:
    db = store_at(tmp_path)
    proc = _spawn_training(db, fast)
    _wait_for(lambda: _checkpoints(db) >= 1, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    with Store.open(db) as st:
        run = st.get_run(1)
        assert run.status == "running"  # the owner died without a word
        last = st.latest_checkpoint(1)
        assert last is not None
    assert json.loads(cli("runs", "list", "--store", db, "--json")[1])[0]["owner_gone"] is True
    code, out = cli("resume", "1", "--steps", str(last.step + 1000), "--store", db)
    assert code == 0, out
    with Store.open(db) as st:
        run = st.get_run(1)
        assert run.status == "finished" and run.steps_done == last.step + 1000
        # the metrics the dead process logged after its last checkpoint were replaced, not duplicated
        steps = st.metric_history(1, "train/episode_return").steps
        assert list(steps) == sorted(set(steps))


def test_a_run_from_a_world_file_works_from_another_folder(tmp_path: Path, fast: Path, monkeypatch) -> None:
    (tmp_path / "lab").mkdir()
    (tmp_path / "lab" / "lab.toml").write_text(
        'name = "lab"\nsize_m = [5.0, 4.0]\nboxes = [{ center_m = [1.0, 0.5], size_m = [0.6, 0.6] }]\n'
    )
    db = store_at(tmp_path)
    monkeypatch.chdir(tmp_path / "lab")
    code, out = cli("train", "--world", "lab.toml", "--steps", "600", "--config", str(fast), "--store", db)
    assert code == 0, out
    monkeypatch.chdir(tmp_path)
    code, out = cli("eval", "1", "--episodes", "2", "--store", db, "--json")
    assert code == 0, out
    assert json.loads(out)["world"] == "lab"
    with Store.open(db) as st:
        assert st.get_run(1).world == str(tmp_path / "lab" / "lab.toml")


@pytest.mark.parametrize("stage", ["load", "rewind"])
def test_an_interrupt_while_a_run_is_claimed_gives_the_run_back(
    tmp_path: Path, fast: Path, monkeypatch, stage: str
) -> None:
    """A Ctrl-C that lands between the claim and the training loop (before any signal handler
    is in place, as for a Python caller) leaves the run as it was, not `running`."""
    from navrl.runs import start_training
    from navrl.train import Trainer

    db = store_at(tmp_path)
    code, out = cli("create", "--config", str(fast), "--steps", "1000", "--store", db)
    assert code == 0, out

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    target = (Trainer, "start_fresh") if stage == "load" else (Store, "rewind")
    monkeypatch.setattr(*target, interrupt)
    with Store.open(db) as st, pytest.raises(KeyboardInterrupt):
        start_training(st, st.get_run(1), resume=False)
    monkeypatch.undo()
    with Store.open(db) as st:
        run = st.get_run(1)
        assert run.status == "created" and run.steps_done == 0
    code, out = cli("train", "1", "--store", db)  # and it trains as if nothing happened
    assert code == 0, out


def test_a_disk_that_fills_mid_run_interrupts_it_and_resume_continues(tmp_path: Path) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    with ram_disk(tmp_path / "disk", size="4m") as disk:
        db = str(disk / "s.db")
        code, out = cli("create", "--steps", "2400", "--config", str(config), "--name", "r", "--store", db)
        assert code == 0, out
        fill(disk, free_bytes=800 * 1024)  # room for the first checkpoint, not for the run
        code, out = cli("train", "r", "--store", db)
        assert code == 1 and "the disk that holds it is full" in out and "`navrl resume 1`" in out, out
        assert re.search(r"stopped at step [\d,]+; its last checkpoint is at step [\d,]+", out), out
        assert "Traceback" not in out
        resize(disk, "64m")
        with Store.open(db) as store:
            run = store.get_run("r")
            assert run.status == "interrupted" and "the store's disk was full" in run.notes
            assert run.steps_done == store.latest_checkpoint(run.id).step  # where resume goes on
        code, out = cli("resume", "r", "--store", db)
        assert code == 0, out
        with Store.open(db) as store:
            assert store.get_run("r").status == "finished"
            assert store.get_run("r").steps_done == 2400


def test_a_store_that_cannot_be_made_on_a_full_disk_leaves_no_file(tmp_path: Path) -> None:
    with full_disk(tmp_path / "disk") as disk:
        for command in ("train", "create"):
            code, out = cli(command, "--steps", "10", "--store", str(disk / "new.db"))
            assert code == 1 and f"the disk that holds {disk} is full" in out and out.count("\n") == 1, out
            assert sorted(p.name for p in disk.iterdir()) == ["filler"]
    empty = tmp_path / "empty.db"
    empty.write_bytes(b"")
    code, out = cli("runs", "list", "--store", str(empty))  # a command that only reads makes no store
    assert code == 1 and "no navrl tables yet" in out, out
    code, out = cli("train", "--steps", "10", "--set", "train.eval_episodes=1", "--store", str(empty))
    assert code == 0, out


def test_db_vacuum_gives_a_deleted_runs_room_back(tmp_path: Path) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    db = str(tmp_path / "s.db")
    assert cli("train", "--steps", "800", "--config", str(config), "--store", db)[0] == 0
    assert cli("runs", "delete", "1", "--yes", "--store", db)[0] == 0
    code, out = cli("db", "vacuum", "--store", db)
    before, after = (float(x) for x in re.findall(r"([\d.]+) MB", out))
    assert code == 0 and after < before, out
    code, out = cli("db", "vacuum", "--store", str(tmp_path / "none.db"))
    assert code == 1 and "no store at" in out
