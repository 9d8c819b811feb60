"""A run has one owner at a time: the lease (host, pid, heartbeat) taken when it starts running.

Real processes: a `navrl train` in the background, a second `navrl resume` / `train RUN` /
`runs delete` beside it, kill -9, and two resumes started at the same moment.
"""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from navrl.store import LEASE_TIMEOUT_S, RunOwnedError, Store

HOST = socket.gethostname()
LONG = ["--steps", "10000000", "--set", "train.envs=1", "--set", "train.eval_every=1000000"]


def navrl(*args: str, db) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "navrl.cli", *args, "--store", str(db)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finish(proc: subprocess.Popen, timeout: float = 180) -> tuple[int, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out + err


def wait_running(db, name: str, *, pid: int, timeout: float = 180.0):
    """The run once process ``pid`` owns it and has trained a few steps (it logged metrics)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with Store.open(str(db)) as st:
            run = st.get_run(name)
            if run.status == "running" and run.pid == pid and st.metric_keys(run.id):
                return run
        time.sleep(0.2)
    raise AssertionError(f"run {name} did not start under pid {pid}")


def created(db, name: str) -> None:
    code, out = finish(navrl("create", "--name", name, *LONG, "--set", "train.log_every=100", db=db))
    assert code == 0, out


def test_a_trained_run_refuses_a_second_owner_until_its_owner_dies(tmp_path):
    db = tmp_path / "lease.db"
    created(db, "owned")
    first = navrl("train", "owned", db=db)
    try:
        run = wait_running(db, "owned", pid=first.pid)
        assert run.heartbeat_at is not None and run.host == HOST
        owner = f"being trained by process {first.pid} on {HOST}"
        for args in (("resume", "owned"), ("train", "owned"), ("runs", "delete", "owned", "--yes")):
            code, out = finish(navrl(*args, db=db))
            assert code == 1 and owner in out and "Traceback" not in out, (args, out)
            assert len(out.strip().splitlines()) == 1, out
        with Store.open(str(db)) as st:  # the refusals changed nothing
            assert st.get_run("owned").status == "running" and st.get_run("owned").pid == first.pid
        first.kill()  # kill -9: no chance to mark anything
        first.wait(timeout=30)
        with Store.open(str(db)) as st:
            assert not st.get_run("owned").owner_alive()
        second = navrl("resume", "owned", db=db)  # a dead owner's run is taken over
        wait_running(db, "owned", pid=second.pid)
        second.send_signal(signal.SIGINT)
        code, out = finish(second)
        assert code == 130, out
        with Store.open(str(db)) as st:
            assert st.get_run("owned").status == "interrupted"
    finally:
        for proc in (first,):
            if proc.poll() is None:
                proc.kill()


def test_two_resumes_at_once_give_one_owner(tmp_path):
    db = tmp_path / "race.db"
    created(db, "contested")
    starter = navrl("train", "contested", db=db)
    wait_running(db, "contested", pid=starter.pid)
    starter.send_signal(signal.SIGINT)
    assert finish(starter)[0] == 130
    racers = [navrl("resume", "contested", db=db) for _ in range(2)]
    try:
        deadline = time.monotonic() + 180
        while all(p.poll() is None for p in racers) and time.monotonic() < deadline:
            time.sleep(0.2)
        loser = next(p for p in racers if p.poll() is not None)
        winner = next(p for p in racers if p is not loser)
        code, out = finish(loser)
        assert code == 1 and f"being trained by process {winner.pid} on {HOST}" in out, out
        wait_running(db, "contested", pid=winner.pid)
        winner.send_signal(signal.SIGINT)
        code, out = finish(winner)
        assert code == 130 and "failed" not in out, out
        with Store.open(str(db)) as st:
            run = st.get_run("contested")
            assert run.status == "interrupted" and run.pid == winner.pid
    finally:
        for proc in racers:
            if proc.poll() is None:
                proc.kill()


def set_owner(db, run_id: int, *, host: str, pid: int, beat_age_s: float | None) -> None:
    beat = None
    if beat_age_s is not None:
        beat = (datetime.now(UTC) - timedelta(seconds=beat_age_s)).strftime("%Y-%m-%d %H:%M:%S.%f")
    with sqlite3.connect(db) as connection:
        connection.execute(
            "UPDATE runs SET status = 'running', host = ?, pid = ?, heartbeat_at = ? WHERE id = ?",
            (host, pid, beat, run_id),
        )


@pytest.fixture
def store_run(tmp_path):
    db = tmp_path / "s.db"
    st = Store.open(str(db))
    run = st.create_run(config={"algo": "dqn"}, algo="dqn", world="boxes", seed=1, steps_planned=100)
    yield st, run, db
    st.close()


def test_a_lease_on_another_host_holds_until_it_lapses(store_run):
    st, run, db = store_run
    set_owner(db, run.id, host="far-away", pid=4242, beat_age_s=5)
    with pytest.raises(RunOwnedError, match=r"being trained by process 4242 on far-away, alive \d+ s ago"):
        st.update_status(run.id, "running")
    for change in (
        lambda: st.delete_run(run.id),
        lambda: st.rewind(run.id, 0),
        lambda: st.update_run(run.id, steps_planned=200),
        st.vacuum,  # the whole store, under the trainer's writes
    ):
        with pytest.raises(RunOwnedError):
            change()
    with pytest.raises(RunOwnedError, match="no longer trained by this process"):
        st.heartbeat(run.id)
    set_owner(db, run.id, host="far-away", pid=4242, beat_age_s=LEASE_TIMEOUT_S + 1)
    taken = st.update_status(run.id, "running")  # the lease lapsed: taken over
    assert (taken.host, taken.pid) == (HOST, os.getpid()) and taken.owner_alive()
    assert st.heartbeat(run.id).heartbeat_at >= taken.heartbeat_at


def test_a_dead_pid_on_this_host_frees_the_run_at_once(store_run):
    st, run, db = store_run
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    set_owner(db, run.id, host=HOST, pid=dead.pid, beat_age_s=1)
    assert not st.get_run(run.id).owner_alive()
    assert st.update_status(run.id, "running").pid == os.getpid()
    assert st.update_status(run.id, "created").status == "created"  # a start that failed gives it back
    assert st.get_run(run.id).started_at is None


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="zombies are told apart through /proc")
def test_a_killed_owner_not_yet_reaped_frees_the_run(store_run):
    st, run, db = store_run
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        set_owner(db, run.id, host=HOST, pid=child.pid, beat_age_s=1)
        assert st.get_run(run.id).owner_alive()
        child.kill()
        deadline = time.monotonic() + 10
        while Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
            assert time.monotonic() < deadline, "the child did not die"
            time.sleep(0.01)
        os.kill(child.pid, 0)  # a zombie still takes signal 0 ...
        assert not st.get_run(run.id).owner_alive()  # ... but owns nothing
        assert st.update_status(run.id, "running").pid == os.getpid()
    finally:
        child.kill()
        child.wait()
