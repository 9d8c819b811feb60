"""navrl sweep: the space (axes, variants, seeds, searches), bad input, trials on a real local
Ray, continuing an interrupted sweep, a worker killed mid-trial, and the store on PostgreSQL."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from navrl import sweep as sweeps
from navrl.errors import NavrlError
from navrl.store import Store
from navrl.sweep import Axis, SweepSpec, build_spec, parse_seeds, parse_set, parse_variant, split_values
from tests.helpers import TINY, cli

NAVRL = [sys.executable, "-m", "navrl.cli"]


# -- the space ------------------------------------------------------------------------------


def test_set_items_are_fixed_values_axes_or_ranges():
    assert parse_set("dqn.lr=3e-4") == ("dqn.lr", "3e-4")
    assert parse_set("dqn.double=false,true") == Axis("dqn.double", values=(False, True))
    assert parse_set("sim.worlds=[['boxes', 1]],[['maze', 1]]").values == ([["boxes", 1]], [["maze", 1]])
    assert parse_set("dqn.lr=log:1e-4..1e-3") == Axis("dqn.lr", low=1e-4, high=1e-3, log=True)
    assert parse_set("dqn.batch_size=32..256") == Axis("dqn.batch_size", low=32, high=256, integer=True)
    assert split_values('a,"b,c",[1, 2],{x = 1, y = 2}') == ["a", '"b,c"', "[1, 2]", "{x = 1, y = 2}"]


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("dqn.double=", "no values"),
        ("dqn.double=true,", "an empty value"),
        ("dqn.double=,", "an empty value"),
        ("dqn.double=true,true", "appears twice"),
        ("noequals", "not of the form"),
        ("dqn.lr=1e-3..1e-4", "low < high"),
        ("dqn.lr=log:0..1e-4", "low > 0"),
    ],
)
def test_bad_set_items_are_one_clear_error(item, message):
    with pytest.raises(NavrlError, match=message):
        parse_set(item)


def test_seeds_and_variants():
    assert parse_seeds("1-3,7,2") == (1, 2, 3, 7)
    assert parse_variant("no-replay: dqn.replay.enabled=false dqn.double=false").settings == (
        ("dqn.replay.enabled", False),
        ("dqn.double", False),
    )
    assert parse_variant("default:").settings == ()
    for bad in ("x-y", "a,b", ""):
        with pytest.raises(NavrlError, match="--seeds"):
            parse_seeds(bad)
    with pytest.raises(NavrlError, match="LABEL: key=value"):
        parse_variant("no label here")


def test_a_grid_is_the_product_of_variants_and_axes_and_random_points_are_seeded():
    spec = build_spec(
        sets=["dqn.double=false,true", "dqn.lr=1e-3", "dqn.batch_size=32,64,128"],
        variants=["a: dqn.dueling=false", "b:"],
        seeds="1-2",
    )
    points = spec.grid_points()
    assert spec.n_points == len(points) == 12 and spec.fixed == ("dqn.lr=1e-3",)
    assert points[0] == {"variant": "a", "dqn.dueling": False, "dqn.double": False, "dqn.batch_size": 32}
    assert SweepSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec  # as the store keeps it
    drawn = build_spec(sets=["dqn.lr=log:1e-4..1e-2", "dqn.double=false,true"], samples=20)
    assert drawn.search == "random" and drawn.random_points() == drawn.random_points()
    assert all(1e-4 <= p["dqn.lr"] <= 1e-2 for p in drawn.random_points())


def test_every_trial_has_its_own_name_where_variants_and_axes_multiply(tmp_path):
    from navrl.sweep import create_sweep

    spec = build_spec(sets=["dqn.double=false,true"], variants=["a: dqn.dueling=false", "b:"], seeds="1-2")
    alone = build_spec(variants=["a: dqn.dueling=false", "b:"], seeds="1")
    with Store.open(str(tmp_path / "s.db")) as st:
        names = [t.run.name for t in create_sweep(st, "mix", spec).trials]
        assert len(names) == len(set(names)) == 8 and "mix-a-p0-s1" in names and "mix-b-p3-s2" in names
        assert sorted(t.run.name for t in create_sweep(st, "v", alone).trials) == ["v-a-s1", "v-b-s1"]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({}, "nothing to sweep"),
        ({"sets": ["dqn.lr=1e-4..1e-3"]}, "a range has no grid"),
        ({"sets": ["dqn.lr=1,2"], "search": "optuna"}, "--samples N"),
        ({"sets": ["dqn.lr=1,2"], "search": "bayes", "samples": 2}, "--search must be one of"),
        ({"sets": ["dqn.lr=1,2", "dqn.lr=3"]}, "given twice"),
        ({"sets": ["dqn.lr=1,2"], "variants": ["v: dqn.lr=3"]}, "set it in one place"),
        ({"sets": ["dqn.lr=1,2"], "variants": ["v:", "v:"]}, "same label"),
        ({"sets": ["dqn.batch_size=" + ",".join(map(str, range(1, 202)))], "seeds": "1-50"}, "at most"),
    ],
)
def test_bad_spaces_are_one_clear_error(options, message):
    with pytest.raises(NavrlError, match=message):
        build_spec(**options)


# -- bad input from the command line: one line, exit 1, nothing stored ------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "dqn.dubble=false,true"], "unknown setting 'dqn.dubble'; did you mean 'dqn.double'?"),
        (["--set", "dqn.double="], "no values"),
        (["--set", "dqn.double=false,true", "--world", "nowhere,boxes"], "nowhere"),
        (["--set", "dqn.double=false,true", "--address", "ADDRESS"], "no Ray cluster answers there"),
        (["--set", "dqn.double=false,true", "--address", "ray://ADDRESS"], "no Ray cluster answers there"),
    ],
)
def test_bad_sweeps_print_one_line_and_store_nothing(tmp_path, args, message):
    db = tmp_path / "s.db"
    args = [a.replace("ADDRESS", f"127.0.0.1:{free_port()}") for a in args]
    code, out = cli("sweep", "bad", *args, "--store", str(db))
    assert code == 1 and message in out and out.count("\n") == 1, out
    if db.exists():
        with Store.open(str(db)) as store:
            assert store.list_sweeps() == [] and store.list_runs() == []


@pytest.fixture
def not_ray():
    """A port where something answers, but not Ray: a server that reads and says nothing, as a
    PostgreSQL server does to HTTP/2's greeting (Ray would try to join it for minutes)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    accepted = []
    threading.Thread(target=lambda: accepted.append(server.accept()), daemon=True).start()
    yield server.getsockname()[1]
    for connection, _ in accepted:
        connection.close()
    server.close()


def test_an_address_where_something_else_answers_is_one_line_at_once(tmp_path, not_ray, monkeypatch):
    monkeypatch.setattr(sweeps, "CONNECT_TIMEOUT_S", 1.0)
    db = tmp_path / "s.db"
    started = time.monotonic()
    code, out = cli(
        "sweep", "b", "--set", "dqn.lr=1,2", "--address", f"127.0.0.1:{not_ray}", "--store", str(db)
    )
    assert code == 1 and "something answers there, but not Ray" in out and out.count("\n") == 1, out
    assert time.monotonic() - started < 10 and not db.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--workers", "1000000000"], "runs at most"),
        (["--cpus-per-trial", "1000"], "this machine has"),
        (["--seeds", "1-1000000000"], "more than 10,000 seeds"),
        (["--seeds", "1-6000,5000-11000"], "more than 10,000 seeds"),
        (["--seeds", "0-99999999999999999999"], "more than 10,000 seeds"),
        (["--metric", "train/maze/episode_return"], "higher is better; use one of"),
        (["--metric", "eval/collision_rate"], "lower is better there"),
        (["--metric", "nosuch/metric"], "higher is better; use one of eval/success_rate"),
    ],
)
def test_more_than_the_machine_holds_and_unrankable_metrics_are_refused_first(tmp_path, args, message):
    db = tmp_path / "s.db"
    started = time.monotonic()
    code, out = cli("sweep", "b", "--set", "dqn.lr=1,2", *args, "--store", str(db))
    assert code == 1 and message in out and out.count("\n") == 1, out
    assert time.monotonic() - started < 10 and not db.exists()


def test_a_local_ray_that_cannot_start_leaves_no_store(tmp_path, monkeypatch):
    def fails(*args, **kwargs):
        raise NavrlError("cannot start a local Ray (no room)")

    monkeypatch.setattr(sweeps, "start_ray", fails)
    db = tmp_path / "s.db"
    code, out = cli("sweep", "b", "--set", "dqn.lr=1,2", "--store", str(db))
    assert code == 1 and "cannot start a local Ray" in out and not db.exists(), out


def test_a_store_whose_server_is_down_is_one_line(tmp_path):
    url = f"postgresql+psycopg://nobody@127.0.0.1:{free_port()}/navrl"
    code, out = cli("sweep", "bad", "--set", "dqn.double=false,true", "--store", url)
    assert code == 1 and "cannot open store" in out and "Connection refused" in out and out.count("\n") == 1


def test_continuing_a_sweep_that_does_not_exist_or_redefining_one_is_refused(tmp_path):
    db = str(tmp_path / "s.db")
    Store.open(db).close()
    code, out = cli("sweep", "ghost", "--store", db)
    assert code == 1 and "no sweep 'ghost'" in out
    code, out = cli("sweep", "show", "--store", db)
    assert code == 1 and "name the sweep" in out
    code, out = cli("sweep", "show", "ghost", "--store", db)
    assert code == 1 and "no sweep 'ghost'" in out
    from navrl.sweep import create_sweep

    with Store.open(db) as st:
        create_sweep(st, "made", build_spec(sets=["dqn.double=false,true"]))
    code, out = cli("sweep", "made", "--set", "dqn.double=false,true", "--seeds", "1-2", "--store", db)
    assert code == 1 and "sweep 'made' exists with another space" in out and out.count("\n") == 1, out


def test_a_refused_new_sweep_makes_no_store(tmp_path):
    db = tmp_path / "new.db"
    code, out = cli("sweep", "nw", "--set", "dqn.lrr=1,2", "--store", str(db))
    assert code == 1 and "unknown setting 'dqn.lrr'" in out and out.count("\n") == 1
    code, out = cli(
        "sweep", "list", "--set", "dqn.lr=1,2", "--seeds", "1-2", "--variant", "a:", "--store", str(db)
    )
    assert code == 1 and "takes no --set, --variant, --seeds" in out
    assert list(tmp_path.iterdir()) == []


def test_show_and_list_refuse_the_options_that_define_or_run_a_sweep(tmp_path):
    db = str(tmp_path / "s.db")
    Store.open(db).close()
    code, out = cli("sweep", "list", "--set", "dqn.lr=1e-3", "--seeds", "1-3", "--store", db)
    assert code == 1 and out.count("\n") == 1
    assert out.strip().endswith("navrl sweep list only reads the store; it takes no --set, --seeds")
    code, out = cli("sweep", "show", "ghost", "--workers", "2", "--store", db)
    assert code == 1 and "it takes no --workers" in out and out.count("\n") == 1
    code, out = cli("sweep", "list", "--store", db)
    assert code == 0


# -- on a real local Ray --------------------------------------------------------------------


def navrl(*args: str, cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run([*NAVRL, *args], capture_output=True, text=True, cwd=cwd, timeout=600)
    if check:
        assert done.returncode == 0, done.stderr
    return done


def test_the_acceptance_sweep_finishes_four_tagged_runs_and_compare_prints_them(tmp_path, empty_url):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    sweep = [
        "sweep", "abl", "--set", "dqn.double=false,true", "--seeds", "1-2", "--steps", "600",
        "--workers", "2", "--config", str(config), "--test-episodes", "3", "--store", empty_url,
    ]  # fmt: skip
    done = navrl(*sweep, cwd=tmp_path)
    assert "best settings: dqn.double=" in done.stdout and "4 finished" in done.stdout
    with Store.open(empty_url) as store:
        runs = store.list_runs(tag="abl")
        assert len(runs) == 4 and {r.status for r in runs} == {"finished"}
        assert sorted((r.config["dqn"]["double"], r.seed) for r in runs) == [
            (False, 1), (False, 2), (True, 1), (True, 2)
        ]  # fmt: skip
        sweep_record = store.get_sweep("abl")
        assert [t.attempts for t in sweep_record.trials] == [1, 1, 1, 1]
        assert all(len(store.list_evaluations(r.id)) > 1 for r in runs)  # periodic + the test episodes
    compared = navrl("compare", "--where", "sweep=abl", "--store", empty_url, "--json", cwd=tmp_path)
    assert sorted(r["name"] for r in json.loads(compared.stdout)["runs"]) == sorted(r.name for r in runs)
    shown = json.loads(navrl("sweep", "show", "abl", "--store", empty_url, "--json", cwd=tmp_path).stdout)
    assert [p["states"] for p in shown["points"]] == [["finished", "finished"]] * 2
    assert shown["best"]["score"] == max(p["score"] for p in shown["points"])
    again = navrl("sweep", "abl", "--store", empty_url, cwd=tmp_path)  # nothing left to do
    assert "4 finished" in again.stdout
    with Store.open(empty_url) as store:
        assert [t.attempts for t in store.get_sweep("abl").trials] == [1, 1, 1, 1]


def _wait_for(predicate, timeout_s: float = 240.0, what: str = "the condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _running_trial(store_url: str, min_steps: int):
    with Store.open(store_url) as store:
        for run in store.list_runs(status="running"):
            if run.steps_done >= min_steps and run.pid is not None:
                return run
    return None


SLOW_TINY = TINY.replace("checkpoint_every = 400", "checkpoint_every = 200")


def test_a_worker_killed_mid_trial_is_retried_and_resumes_without_duplicated_metrics(tmp_path):
    db = str(tmp_path / "s.db")
    config = tmp_path / "tiny.toml"
    config.write_text(SLOW_TINY)
    sweep = subprocess.Popen(
        [*NAVRL, "sweep", "kill", "--set", "dqn.double=false,true", "--steps", "3000", "--workers", "1",
         "--config", str(config), "--store", db, "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    victim = _wait_for(lambda: _running_trial(db, 400), what="a trial past its first checkpoints")
    assert victim.pid != sweep.pid  # the trial runs in a Ray worker, not in the sweep's process
    os.kill(victim.pid, signal.SIGKILL)
    out, err = sweep.communicate(timeout=600)
    assert sweep.returncode == 0, err
    report = json.loads(out)
    assert report["failed"] == [] and [t["status"] for t in report["trials"]] == ["finished", "finished"]
    attempts = {t["run"]: t["attempts"] for t in report["trials"]}
    assert attempts[victim.name] == 2 and sorted(attempts.values()) == [1, 2]
    with Store.open(db) as store:
        for run in store.list_runs():
            assert run.steps_done == 3000
            for key in ("eval/success_rate", "train/episode_return", "time/wall_s"):
                steps = store.metric_history(run.id, key).steps
                assert len(steps) == len(set(steps)) and list(steps) == sorted(steps), (run.name, key)
            assert store.metric_history(run.id, "eval/success_rate").steps[-1] == 3000
            for checkpoint in store.list_checkpoints(run.id):  # every stored part's sha256 checked
                for part in ("state", "weights"):
                    if getattr(checkpoint, part) is not None:
                        store.load_checkpoint(checkpoint, part)


def test_an_interrupted_sweep_continues_where_it_stopped(tmp_path):
    db = str(tmp_path / "s.db")
    config = tmp_path / "tiny.toml"
    config.write_text(SLOW_TINY)
    # 5,000 steps: the first trial must still be running when the stop reaches it. The sweep
    # sees Ctrl-C within 0.5 s, the trial the store's stop request within 1 s: ~400 steps of
    # the tiny config on the 2-core box, so a machine 10x faster still stops mid-run.
    args = ["sweep", "cont", "--set", "dqn.double=false,true", "--seeds", "1", "--steps", "5000",
            "--workers", "1", "--config", str(config), "--store", db]  # fmt: skip
    sweep = subprocess.Popen([*NAVRL, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = _wait_for(lambda: _running_trial(db, 400), what="the first trial past a checkpoint")
    sweep.send_signal(signal.SIGINT)  # Ctrl-C
    _, err = sweep.communicate(timeout=120)
    assert sweep.returncode == 130 and "navrl sweep cont" in err and "Traceback" not in err, err
    with Store.open(db) as store:
        stopped = store.get_run(first.id)
        # The trial's worker was asked to stop as Ctrl-C stops `navrl train`: it checkpointed.
        assert stopped.status == "interrupted" and 400 <= stopped.steps_done < 5000
    code = navrl(*args, "--json", cwd=tmp_path)  # the same command again continues it
    report = json.loads(code.stdout)
    assert [t["status"] for t in report["trials"]] == ["finished", "finished"]
    with Store.open(db) as store:
        steps = store.metric_history(first.id, "eval/success_rate").steps
        assert len(steps) == len(set(steps)) and steps[-1] == 5000


def test_an_optuna_search_asks_points_and_stores_each_as_trials(tmp_path, empty_url):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    navrl(
        "sweep", "tpe", "--set", "dqn.lr=log:1e-4..1e-2", "--set", "dqn.double=false,true",
        "--search", "optuna", "--samples", "3", "--seeds", "1", "--steps", "400", "--workers", "2",
        "--config", str(config), "--store", empty_url, cwd=tmp_path,
    )  # fmt: skip
    with Store.open(empty_url) as store:
        trials = store.get_sweep("tpe").trials
        assert [t.point for t in trials] == [0, 1, 2]
        assert all(1e-4 <= t.settings["dqn.lr"] <= 1e-2 for t in trials)
        assert all(t.run.config["dqn"]["lr"] == t.settings["dqn.lr"] for t in trials)
        assert {t.run.status for t in trials} == {"finished"}


def test_a_trial_whose_run_was_deleted_gets_a_new_run_when_the_sweep_continues(tmp_path):
    db = str(tmp_path / "s.db")
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    navrl("sweep", "redo", "--variant", "a:", "--variant", "b: dqn.double=false", "--steps", "400",
          "--workers", "2", "--config", str(config), "--store", db, cwd=tmp_path)  # fmt: skip
    navrl("runs", "delete", "redo-a-s1", "--yes", "--store", db, cwd=tmp_path)
    with Store.open(db) as store:
        assert [t.run is None for t in store.get_sweep("redo").trials] == [True, False]
    shown = json.loads(navrl("sweep", "show", "redo", "--store", db, "--json", cwd=tmp_path).stdout)
    assert [t["status"] for t in shown["trials"]] == [None, "finished"]
    navrl("sweep", "redo", "--store", db, cwd=tmp_path)
    with Store.open(db) as store:
        trials = store.get_sweep("redo").trials
        assert [t.run.name for t in trials] == ["redo-a-s1", "redo-b-s1"]
        assert [t.run.status for t in trials] == ["finished", "finished"]
        assert [t.attempts for t in trials] == [2, 1]  # the trial row kept its count
        assert trials[1].run.config["dqn"]["double"] is False


# -- one driver a sweep --------------------------------------------------------------------


@pytest.fixture
def other_process():
    """The pid of a live process that is not this one (a second `navrl sweep`, say)."""
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    yield child.pid
    child.kill()
    child.wait()


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_a_sweep_has_one_driver_at_a_time(tmp_path, other_process, backend):
    import socket as sockets

    import sqlalchemy as sa

    from navrl.store import SweepDrivenError
    from navrl.store import models as tables
    from navrl.sweep import create_sweep
    from tests.postgres import backend_url

    spec = build_spec(sets=["dqn.double=false,true"], steps=400)
    with backend_url(backend, tmp_path) as url, Store.open(url) as st:
        create_sweep(st, "one", spec)
        st.claim_sweep_driver("one")
        st.claim_sweep_driver("one")  # its own lease again: fine
        st.renew_sweep_driver("one")

        def driven_by(pid: int) -> None:
            with st.session(write=True) as s:
                s.execute(
                    sa.update(tables.Sweep)
                    .where(tables.Sweep.name == "one")
                    .values(driver_host=sockets.gethostname(), driver_pid=pid)
                )

        driven_by(other_process)
        with pytest.raises(SweepDrivenError, match=f"is being run by process {other_process}"):
            st.claim_sweep_driver("one")
        with pytest.raises(SweepDrivenError, match="was taken over"):
            st.renew_sweep_driver("one")
        st.release_sweep_driver("one")  # not ours: left as it is
        code, out = cli("sweep", "one", "--store", url)  # a second `navrl sweep one`: refused, nothing run
        assert code == 1 and f"is being run by process {other_process}" in out and out.count("\n") == 1, out
        assert all(t.attempts == 0 and t.run.status == "created" for t in st.get_sweep("one").trials)
        driven_by(2**22 + 12345)  # a driver that died (kill -9): its lease is free at once
        st.claim_sweep_driver("one")
        st.release_sweep_driver("one")
        with st.session() as s:
            assert s.scalar(sa.select(tables.Sweep.driver_pid).where(tables.Sweep.name == "one")) is None


def test_a_driver_that_was_taken_over_kills_its_own_tasks_and_leaves_the_sweep_running():
    """Its lease lapsed and another driver took the sweep: the store's stop request is the
    sweep's, and would stop the new driver's trials too."""

    class Ray:
        def __init__(self) -> None:
            self.cancelled: list[str] = []

        def wait(self, *args, **kwargs):
            raise AssertionError("no waiting for a stop that was not asked")

        def cancel(self, ref, force):
            self.cancelled.append(ref)

    class Untouched:
        def request_sweep_stop(self, name):
            raise AssertionError("the sweep's stop request would stop the new driver's trials")

    ray = Ray()
    sweeps._stop_trials(ray, Untouched(), "s", {"a": None, "b": None}, ask=False)
    assert ray.cancelled == ["a", "b"]
