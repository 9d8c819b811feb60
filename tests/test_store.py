"""The run store: round trips, cascades, non-finite metrics, schema versions, checksums,
locking, many writer processes, SIGKILL mid-write, and the `navrl db` commands.

Run as a script (``python tests/test_store.py WORKER ...``) this file is also the child
process of the concurrency and crash tests.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import math
import os
import random
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from datetime import UTC, datetime
from pathlib import Path

import pytest
import sqlalchemy

from navrl.store import (
    SCHEMA_REVISION,
    CheckpointNotFoundError,
    ChecksumError,
    EpisodeResult,
    RunNotFoundError,
    SchemaVersionError,
    Store,
    StoreBusyError,
    StoreConflictError,
    StoreError,
    StoreOpenError,
    StoreValueError,
    resolve_store_url,
    schema_status,
    upgrade,
)
from navrl.store import schema as schema_module
from navrl.store import transactions as transactions_module
from navrl.store.urls import display_url, store_bytes

if __name__ == "__main__":  # run as a script (a child process below): the repository is not on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.postgres import BACKENDS, backend_url

HERE = Path(__file__).resolve()


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "navrl.db"


@pytest.fixture(params=BACKENDS)
def store(request: pytest.FixtureRequest, tmp_path: Path):
    """An empty store on each backend in turn: a SQLite file, a fresh PostgreSQL database."""
    with backend_url(request.param, tmp_path) as url, Store.open(url) as opened:
        yield opened


@pytest.fixture
def sqlite_store(db_path: Path):
    """A store in the SQLite file ``db_path``, for tests that look at the file behind its back."""
    with Store.open(str(db_path)) as opened:
        yield opened


def new_run(store: Store, **overrides):
    settings = {"algo": "dqn", "world": "boxes", "config": {"lr": 1e-3}, "seed": 1, "steps_planned": 10_000}
    settings.update(overrides)
    return store.create_run(**settings)


def raw(db_path: Path) -> sqlite3.Connection:
    """A plain sqlite3 connection, to look at (or tamper with) the file behind the store's back."""
    return sqlite3.connect(db_path, isolation_level=None)


def rows_of(db_path: Path, sql: str, *args: object) -> list[tuple]:
    with raw(db_path) as connection:
        return connection.execute(sql, args).fetchall()


def sql_rows(url: str, sql: str) -> list[tuple]:
    """The rows of ``sql`` in the store at ``url``, on any backend, read behind the store's back."""
    engine = sqlalchemy.create_engine(url)
    try:
        with engine.connect() as connection:
            return [tuple(row) for row in connection.exec_driver_sql(sql)]
    finally:
        engine.dispose()


def check_sqlite_file(url: str) -> None:
    """A SQLite store's file is intact and its references hold (other backends check every write)."""
    if url.startswith("sqlite"):
        assert sql_rows(url, "PRAGMA integrity_check") == [("ok",)]
        assert sql_rows(url, "PRAGMA foreign_key_check") == []


def blob(tag: str, size: int) -> bytes:
    """Deterministic bytes of ``size``, different for every tag."""
    seed = hashlib.sha256(tag.encode()).digest()
    return (seed * (size // len(seed) + 1))[:size]


def episodes(outcomes: str) -> list[EpisodeResult]:
    """Episodes from a string of outcome letters: s(uccess), c(ollision), t(imeout)."""
    names = {"s": "success", "c": "collision", "t": "timeout"}
    return [
        EpisodeResult(
            seed=1000 + i,
            outcome=names[letter],
            episode_return=10.0 - i,
            steps=50 + i,
            path_length_m=3.0 + i / 10,
            optimal_distance_m=2.5 if i % 2 == 0 else None,
        )
        for i, letter in enumerate(outcomes)
    ]


def evaluation_summary(eps: list[EpisodeResult]) -> dict:
    n = len(eps)
    return {
        "success_rate": sum(e.outcome == "success" for e in eps) / n,
        "collision_rate": sum(e.outcome == "collision" for e in eps) / n,
        "timeout_rate": sum(e.outcome == "timeout" for e in eps) / n,
        "mean_return": sum(e.episode_return for e in eps) / n,
        "mean_steps": sum(e.steps for e in eps) / n,
        "mean_path_length_m": sum(e.path_length_m for e in eps) / n,
        "spl": 0.5,
    }


def add_evaluation(
    store: Store, run, *, step: int, outcomes: str = "sstc", checkpoint=None, eval_seed=10_000
):
    eps = episodes(outcomes)
    return store.add_evaluation(
        run,
        step=step,
        world="boxes",
        eval_seed=eval_seed,
        deterministic=True,
        episodes=eps,
        checkpoint=checkpoint,
        **evaluation_summary(eps),
    )


# ---------------------------------------------------------------------------------------
# Where the store is
# ---------------------------------------------------------------------------------------


def test_store_url_comes_from_flag_then_env_then_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("NAVRL_STORE", raising=False)
    assert resolve_store_url() == f"sqlite:///{tmp_path / 'navrl.db'}"
    monkeypatch.setenv("NAVRL_STORE", "runs/env.db")
    assert resolve_store_url() == f"sqlite:///{tmp_path / 'runs' / 'env.db'}"
    assert resolve_store_url("flag.db") == f"sqlite:///{tmp_path / 'flag.db'}"
    assert resolve_store_url("postgresql://me@db.lab/navrl") == "postgresql://me@db.lab/navrl"
    assert resolve_store_url("sqlite:///relative.db") == "sqlite:///relative.db"
    assert resolve_store_url(":memory:") == "sqlite://"
    assert resolve_store_url("~/x.db") == f"sqlite:///{Path.home() / 'x.db'}"
    monkeypatch.setenv("NAVRL_STORE", " ")  # an empty variable is an unset one
    assert resolve_store_url() == f"sqlite:///{tmp_path / 'navrl.db'}"
    with pytest.raises(StoreOpenError, match="--store is empty"):  # an empty flag is a mistake
        resolve_store_url(" ")


@pytest.mark.parametrize("bad", ["://nowhere", "sqlite://u:p@host:port/db"])
def test_malformed_store_url_is_a_clear_error(bad):
    with pytest.raises(StoreOpenError, match="not a database URL"):
        resolve_store_url(bad)


def test_new_store_file_gets_schema_and_connection_settings(db_path):
    assert schema_status(str(db_path)).state == "missing"
    assert not db_path.exists()  # asking does not create it
    names = ("journal_mode", "foreign_keys", "busy_timeout", "synchronous")
    with Store.open(str(db_path)) as store, store.engine.connect() as connection:
        pragmas = {name: connection.exec_driver_sql(f"PRAGMA {name}").scalar() for name in names}
    assert pragmas == {"journal_mode": "wal", "foreign_keys": 1, "busy_timeout": 10_000, "synchronous": 1}
    status = schema_status(str(db_path))
    assert (status.state, status.revision, status.head) == ("current", SCHEMA_REVISION, SCHEMA_REVISION)


def test_in_memory_store_works():
    with Store.open(":memory:") as store:
        run = new_run(store)
        assert store.get_run(run.id) == run


def test_schema_revision_constant_is_the_migration_head():
    from alembic.script import ScriptDirectory

    assert ScriptDirectory.from_config(schema_module.alembic_config()).get_current_head() == SCHEMA_REVISION


def test_migrations_create_exactly_the_models(store):
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from navrl.store.models import Base

    with store.engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        assert compare_metadata(context, Base.metadata) == []


def test_migrations_render_for_postgresql():
    """Nothing in the schema is SQLite-only: the migrations compile for PostgreSQL (offline)."""
    from alembic import command

    config = schema_module.alembic_config(url="postgresql://navrl@db.example/navrl")
    config.output_buffer = io.StringIO()
    command.upgrade(config, "head", sql=True)
    sql = config.output_buffer.getvalue()
    for table in ("runs", "checkpoints", "checkpoint_blobs", "metrics", "evaluations", "evaluation_episodes"):
        assert f"CREATE TABLE {table} (" in sql
    assert "DOUBLE PRECISION" in sql and "TIMESTAMP WITH TIME ZONE" in sql and "BYTEA" in sql
    assert "ON DELETE CASCADE" in sql


# ---------------------------------------------------------------------------------------
# Runs
# ---------------------------------------------------------------------------------------


def test_run_round_trip(store):
    config = {
        "algo": {"lr": 1e-4, "hidden": [256, 256], "clip": math.inf},
        "sim": {"world": "boxes", "actions": [[1.0, -1.0], [0.0, 1.0]], "noise": -math.inf},
        "flag": True,
        "none": None,
    }
    created = store.create_run(
        algo="td3",
        world="warehouse",
        config=config,
        seed=-7,
        steps_planned=300_000,
        name="td3-warehouse.s7",
        tags=["ablation", "td3", "ablation"],
        notes="first try",
    )
    assert created.name == "td3-warehouse.s7"
    assert created.status == "created" and created.steps_done == 0 and created.steps_planned == 300_000
    assert created.seed == -7 and created.tags == ("ablation", "td3")
    assert created.pid == os.getpid() and created.host and created.navrl_version
    assert created.created_at.tzinfo is UTC and created.started_at is None and created.finished_at is None
    assert abs((datetime.now(UTC) - created.created_at).total_seconds()) < 60
    for ref in (created.id, str(created.id), created.name, created):
        assert store.get_run(ref) == created
    assert created.config == config and created.config["algo"]["clip"] == math.inf


def test_config_keeps_nan_and_is_a_copy(store):
    run = new_run(store, config={"target": {"tau": math.nan}, "x": [1, math.nan]})
    again = store.get_run(run.id)
    assert math.isnan(again.config["target"]["tau"]) and math.isnan(again.config["x"][1])
    again.config["x"] = "changed"
    assert store.get_run(run.id).config["x"][0] == 1


def test_generated_names_are_unique_adjective_noun_id(store):
    runs = [new_run(store) for _ in range(5)]
    for run in runs:
        assert re.fullmatch(rf"[a-z]+-[a-z]+-{run.id}", run.name)
    assert len({run.name for run in runs}) == 5


def test_store_leaves_the_global_random_stream_alone(store):
    random.seed(1234)
    expected = [random.random() for _ in range(3)]
    random.seed(1234)
    run = new_run(store)  # draws a generated name
    store.log_step(run, 1, {"loss": 1.0})
    assert [random.random() for _ in range(3)] == expected


def test_run_names_are_checked(store):
    taken = new_run(store, name="mine")
    with pytest.raises(StoreConflictError, match=rf"already exists \(run {taken.id}\)"):
        new_run(store, name="mine")
    for bad in ("12", "has space", "-dash-first", "x" * 129, ""):
        with pytest.raises(StoreValueError, match="run name"):
            new_run(store, name=bad)
    assert [run.name for run in store.list_runs()] == ["mine"]


def test_bad_run_arguments_are_store_value_errors(store):
    with pytest.raises(StoreValueError, match="steps_planned must be >= 0"):
        new_run(store, steps_planned=-1)
    with pytest.raises(StoreValueError, match="seed must be an integer"):
        new_run(store, seed=1.5)
    with pytest.raises(StoreValueError, match=r"config\.bad: a set cannot be stored as JSON"):
        new_run(store, config={"bad": {1, 2}})
    with pytest.raises(StoreValueError, match="tags must be a list"):
        new_run(store, tags="one")
    with pytest.raises(StoreValueError, match="steps_planned must be at most 9,223,372,036,854,775,807"):
        new_run(store, steps_planned=2**63)
    assert store.list_runs() == []


def test_unknown_run_is_a_clear_error_with_a_suggestion(store):
    new_run(store, name="brave-otter")
    with pytest.raises(RunNotFoundError, match="did you mean 'brave-otter'"):
        store.get_run("brave-oter")
    with pytest.raises(RunNotFoundError, match=r"no run 99 in store .*navrl runs list"):
        store.get_run(99)
    with pytest.raises(RunNotFoundError):
        store.get_run(2**40)


def test_status_changes_record_owner_and_times(store):
    run = new_run(store)
    running = store.update_status(run, "running")
    assert running.status == "running" and running.pid == os.getpid() and running.started_at is not None
    interrupted = store.update_status(run.id, "interrupted", steps_done=5000)
    assert interrupted.steps_done == 5000 and interrupted.finished_at is None
    resumed = store.update_status(run.name, "running")
    assert resumed.started_at == running.started_at  # the first start is kept
    assert store.update_status(run, "running").status == "running"  # a resume taking over from a killed owner
    finished = store.update_status(run, "finished", steps_done=10_000)
    assert finished.finished_at is not None and finished.finished_at >= finished.started_at
    with pytest.raises(StoreConflictError, match="is finished; it cannot become interrupted"):
        store.update_status(run, "interrupted")
    with pytest.raises(StoreValueError, match="status must be one of"):
        store.update_status(run, "paused")  # type: ignore[arg-type]
    assert store.get_run(run).status == "finished"
    extended = store.update_run(run, steps_planned=20_000)
    assert store.update_status(extended, "running").finished_at is None


def test_update_run_and_list_filters(store):
    a = new_run(store, algo="dqn", world="boxes", tags=["x"])
    b = new_run(store, algo="td3", world="boxes")
    c = new_run(store, algo="td3", world="maze")
    store.update_status(c, "running")
    updated = store.update_run(a, name="renamed", notes="good", tags=["y", "z"], steps_done=12)
    assert (updated.name, updated.notes, updated.tags, updated.steps_done) == (
        "renamed",
        "good",
        ("y", "z"),
        12,
    )
    with pytest.raises(StoreConflictError):
        store.update_run(b, name="renamed")
    assert [r.id for r in store.list_runs()] == [a.id, b.id, c.id]
    assert [r.id for r in store.list_runs(algo="td3")] == [b.id, c.id]
    assert [r.id for r in store.list_runs(algo="td3", world="maze")] == [c.id]
    assert [r.id for r in store.list_runs(status="running")] == [c.id]
    assert [r.id for r in store.list_runs(tag="z")] == [a.id]


# ---------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------


def test_metrics_round_trip(store):
    run = new_run(store)
    assert (
        store.log_metrics(run, [("loss", s, 1.0 / (s + 1), 1_700_000_000.0 + s) for s in range(100)]) == 100
    )
    assert store.log_step(run.id, 7, {"eval/success": 0.25, "eps": 0.5}) == 2
    with store.metric_logger(run.name, flush_every=6) as logger:
        for step in range(10):
            logger.log(step * 10, {"q_mean": step * 1.5, "q_max": step * 2.0})
        assert len(store.metric_history(run, "q_mean")) == 9  # 18 rows flushed, 2 still buffered
    assert len(store.metric_history(run, "q_mean")) == 10  # the rest on leaving the block
    loss = store.metric_history(run, "loss")
    assert loss.steps == tuple(range(100))
    assert loss.values == tuple(1.0 / (s + 1) for s in range(100))
    assert loss.wall_times == tuple(1_700_000_000.0 + s for s in range(100))
    window = store.metric_history(run, "loss", min_step=10, max_step=12)
    assert window.steps == (10, 11, 12)
    assert store.metric_keys(run) == ["eps", "eval/success", "loss", "q_max", "q_mean"]
    last = store.last_metrics(run)
    assert last["loss"] == (99, 0.01) and last["q_mean"] == (90, 13.5) and last["eps"] == (7, 0.5)
    assert len(store.metric_history(run, "no/such/key")) == 0


def test_metric_values_accept_numpy_and_torch_like_scalars(store):
    import numpy as np

    run = new_run(store)
    store.log_metrics(run, [("a", np.int64(3), np.float32(0.5)), ("b", 4, np.float64(2.25))])
    assert store.metric_history(run, "a").values == (0.5,)
    assert store.metric_history(run, "b").steps == (4,)


@pytest.mark.parametrize("driver_path", [True, False], ids=["driver-executemany", "core-executemany"])
def test_nan_and_inf_metrics_are_stored_faithfully(sqlite_store, db_path, monkeypatch, driver_path):
    if not driver_path:  # the portable path every non-positional driver (e.g. PostgreSQL's) takes
        monkeypatch.setattr(Store, "_raw_insert_sql", lambda self, table: None)
    run = new_run(sqlite_store)
    values = [1.5, math.nan, math.inf, -math.inf, 0.0, -2.5, 1e308, 5e-324]
    sqlite_store.log_metrics(run, [("x", step, value) for step, value in enumerate(values)])
    got = sqlite_store.metric_history(run, "x").values
    assert math.isnan(got[1])
    assert [v for i, v in enumerate(got) if i != 1] == [v for i, v in enumerate(values) if i != 1]
    stored = rows_of(db_path, "SELECT step, value, nonfinite FROM metrics ORDER BY step")
    assert stored[1:4] == [(1, None, "nan"), (2, None, "inf"), (3, None, "-inf")]
    # Aggregates over the value column see only finite numbers.
    assert rows_of(db_path, "SELECT max(value) FROM metrics") == [(1e308,)]
    assert sqlite_store.last_metrics(run)["x"] == (7, 5e-324)
    sqlite_store.log_metrics(run, [("y", 1, math.nan)])
    assert math.isnan(sqlite_store.last_metrics(run)["y"][1])


def test_duplicate_metric_rejects_the_whole_batch(store):
    run = new_run(store)
    store.log_metrics(run, [("loss", 5, 1.0)])
    with pytest.raises(StoreConflictError, match=r"already has metric 'loss' at step 5.*rewind"):
        store.log_metrics(run, [("loss", 4, 2.0), ("loss", 5, 2.0), ("loss", 6, 2.0)])
    assert store.metric_history(run, "loss").steps == (5,)  # nothing of the failed batch
    with pytest.raises(StoreConflictError, match="appears twice at step 9"):
        store.log_metrics(run, [("q", 9, 1.0), ("q", 9, 2.0)])
    assert store.metric_keys(run) == ["loss"]


def test_bad_metric_rows_are_clear_errors(store):
    run = new_run(store)
    cases = [
        ([("loss", -1, 1.0)], "must be >= 0"),
        ([("loss", 1.5, 1.0)], "must be an integer"),
        ([("loss", 1, "high")], "must be numbers"),
        ([("", 1, 1.0)], "metric key must be a non-empty string"),
        ([("k" * 201, 1, 1.0)], "at most 200"),
        ([("loss", 1)], r"a metric row is \(key, step, value"),
    ]
    for rows, message in cases:
        with pytest.raises(StoreValueError, match=message):
            store.log_metrics(run, rows)
    with pytest.raises(RunNotFoundError, match="no run 99"):
        store.log_metrics(99, [("loss", 1, 1.0)])
    assert store.metric_keys(run) == []


# ---------------------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------------------


def test_checkpoint_round_trip_with_a_torch_state():
    import torch

    generator = torch.Generator().manual_seed(0)
    state = {
        "online": {"0.weight": torch.randn(256, 30, generator=generator), "0.bias": torch.zeros(256)},
        "replay_obs": torch.randn(2000, 30, generator=generator),
        "rng_torch": torch.get_rng_state(),
        "step": torch.tensor(5000),
    }
    buffer = io.BytesIO()
    torch.save(state, buffer)
    weights = io.BytesIO()
    torch.save(state["online"], weights)
    with Store.open(":memory:") as store:
        run = new_run(store)
        checkpoint = store.save_checkpoint(
            run, step=5000, state=buffer.getvalue(), weights=weights.getvalue()
        )
        assert checkpoint.state.size_bytes == len(buffer.getvalue())
        assert checkpoint.state.sha256 == hashlib.sha256(buffer.getvalue()).hexdigest()
        loaded = torch.load(io.BytesIO(store.load_checkpoint(checkpoint)), weights_only=True)
        only_weights = torch.load(io.BytesIO(store.load_checkpoint(checkpoint, "weights")), weights_only=True)
    for key in ("replay_obs", "rng_torch", "step"):
        assert torch.equal(loaded[key], state[key])
    for key, tensor in state["online"].items():
        assert torch.equal(loaded["online"][key], tensor) and torch.equal(only_weights[key], tensor)


def test_checkpoint_kinds_latest_best_and_find(store):
    run = new_run(store)
    assert store.latest_checkpoint(run) is None and store.best_checkpoint(run) is None
    with pytest.raises(CheckpointNotFoundError, match="has no checkpoint yet"):
        store.find_checkpoint(run, "last")
    first = store.save_checkpoint(run, step=1000, state=blob("s1000", 1000))
    best = store.save_checkpoint(
        run,
        step=1000,
        kind="best",
        state=blob("s1000", 1000),
        eval_metrics={"success": 0.9, "ret": -math.inf},
    )
    last = store.save_checkpoint(run, step=2000, state=blob("s2000", 500), weights=blob("w2000", 100))
    final = store.save_checkpoint(run, step=3000, kind="final", state=None, weights=blob("w3000", 100))
    assert [c.id for c in store.list_checkpoints(run)] == [first.id, best.id, last.id, final.id]
    assert store.best_checkpoint(run) == best
    assert best.eval_metrics == {"success": 0.9, "ret": -math.inf}
    assert store.latest_checkpoint(run) == last  # the newest one that can be resumed
    assert store.latest_checkpoint(run, resumable=False) == final
    assert final.resumable is False and final.size_bytes == 100 and last.size_bytes == 600
    assert store.find_checkpoint(run.name, "best") == best
    assert store.find_checkpoint(run, "last") == final
    assert store.find_checkpoint(run, 2000) == last
    assert store.find_checkpoint(run, "1000").resumable
    assert store.get_checkpoint(last.id) == last
    with pytest.raises(
        CheckpointNotFoundError, match="no checkpoint at step 1500; it has them at steps 1000, 2000"
    ):
        store.find_checkpoint(run, 1500)
    with pytest.raises(StoreValueError, match="use best, last or a step number"):
        store.find_checkpoint(run, "newest")
    with pytest.raises(StoreConflictError, match="already has a periodic checkpoint at step 2000"):
        store.save_checkpoint(run, step=2000, state=b"again")
    with pytest.raises(StoreValueError, match="needs a state or weights"):
        store.save_checkpoint(run, step=4000, state=None)
    with pytest.raises(StoreValueError, match="must be bytes"):
        store.save_checkpoint(run, step=4000, state="text")  # type: ignore[arg-type]
    with pytest.raises(CheckpointNotFoundError, match="holds no state"):
        store.load_checkpoint(final)
    assert store.load_checkpoint(final.id, "weights") == blob("w3000", 100)


@pytest.mark.parametrize("tamper", ["flip-a-byte", "truncate", "edit-the-digest"])
def test_tampered_checkpoint_is_refused(sqlite_store, db_path, tamper):
    run = new_run(sqlite_store)
    data = blob("state", 4096)
    checkpoint = sqlite_store.save_checkpoint(run, step=100, state=data)
    assert sqlite_store.load_checkpoint(checkpoint) == data
    with raw(db_path) as connection:
        if tamper == "flip-a-byte":
            changed = bytearray(data)
            changed[2000] ^= 0x01
            connection.execute("UPDATE checkpoint_blobs SET data = ?", (bytes(changed),))
        elif tamper == "truncate":
            connection.execute("UPDATE checkpoint_blobs SET data = ?", (data[:-1],))
        else:
            connection.execute("UPDATE checkpoint_blobs SET sha256 = ?", ("0" * 64,))
    with pytest.raises(
        ChecksumError, match=rf"checkpoint {checkpoint.id} \(run {run.id}, step 100.*is corrupt"
    ):
        sqlite_store.load_checkpoint(checkpoint)


def test_pruning_keeps_the_newest_periodic_states_and_all_weights(store):
    run = new_run(store)
    saved = {}
    for step in range(1000, 6000, 1000):
        weights = blob(f"w{step}", 64) if step % 2000 == 0 else None  # weights only at 2000 and 4000
        saved[step] = store.save_checkpoint(run, step=step, state=blob(f"s{step}", 256), weights=weights)
    store.save_checkpoint(run, step=500, kind="best", state=blob("best", 256))
    assert store.prune_checkpoints(run, keep=2) == 3
    by_step = {(c.kind, c.step): c for c in store.list_checkpoints(run)}
    assert sorted(by_step) == [("best", 500), ("periodic", 2000), ("periodic", 4000), ("periodic", 5000)]
    assert by_step[("periodic", 2000)].state is None and by_step[("periodic", 2000)].weights is not None
    assert by_step[("periodic", 4000)].resumable and by_step[("periodic", 5000)].resumable
    assert by_step[("best", 500)].resumable  # best and final are never pruned
    with pytest.raises(CheckpointNotFoundError, match="resumable state was pruned"):
        store.load_checkpoint(saved[2000])
    assert store.load_checkpoint(saved[2000], "weights") == blob("w2000", 64)
    assert store.prune_checkpoints(run, keep=2) == 0
    # Pruning while saving happens in the same transaction.
    store.save_checkpoint(run, step=6000, state=blob("s6000", 256), keep_periodic=1)
    resumable = [c.step for c in store.list_checkpoints(run) if c.resumable and c.kind == "periodic"]
    assert resumable == [6000]
    assert store.latest_checkpoint(run).step == 6000


def test_pruning_spares_a_state_another_run_starts_from_until_it_has_its_own(store):
    source = new_run(store, name="source")
    pinned = store.save_checkpoint(source, step=1000, state=blob("s1000", 256))
    child = new_run(store, name="child", config={"algo": "dqn", "init": {"checkpoint_id": pinned.id}})
    new_run(store, name="other", config={"algo": "dqn", "init": {"checkpoint_id": None}})
    for step in (2000, 3000):
        store.save_checkpoint(source, step=step, state=blob(f"s{step}", 256), keep_periodic=1)
    kept = [c.step for c in store.list_checkpoints(source) if c.resumable]
    assert kept == [1000, 3000]  # the child has not trained: it still needs step 1000's state
    assert store.load_checkpoint(pinned) == blob("s1000", 256)
    store.save_checkpoint(
        child, step=500, state=None, weights=blob("w500", 64)
    )  # weights alone do not resume
    assert store.prune_checkpoints(source, keep=1) == 0
    store.save_checkpoint(child, step=1000, state=blob("c1000", 256))
    assert store.prune_checkpoints(source, keep=1) == 1  # now the child resumes from its own
    assert [c.step for c in store.list_checkpoints(source) if c.resumable] == [3000]


# ---------------------------------------------------------------------------------------
# Evaluations
# ---------------------------------------------------------------------------------------


def test_evaluation_round_trip(store):
    run = new_run(store)
    checkpoint = store.save_checkpoint(run, step=5000, state=b"state")
    evaluation = add_evaluation(store, run, step=5000, outcomes="sstcs", checkpoint=checkpoint)
    assert evaluation.checkpoint_id == checkpoint.id and evaluation.episodes == 5
    assert (evaluation.success_rate, evaluation.collision_rate, evaluation.timeout_rate) == (0.6, 0.2, 0.2)
    assert evaluation.world == "boxes" and evaluation.eval_seed == 10_000 and evaluation.deterministic is True
    assert evaluation.spl == 0.5 and evaluation.navrl_version and evaluation.created_at.tzinfo is UTC
    later = add_evaluation(store, run.name, step=10_000, outcomes="ss")
    assert store.list_evaluations(run) == [evaluation, later]
    assert store.episodes(evaluation) == episodes("sstcs")
    assert store.episodes(later.id) == episodes("ss")


def test_evaluation_summary_must_agree_with_its_episodes(store):
    run = new_run(store)
    eps = episodes("sct")
    summary = evaluation_summary(eps) | {"success_rate": 0.5}
    common = {"step": 1, "world": "boxes", "eval_seed": 0, "deterministic": True}
    with pytest.raises(
        StoreValueError, match=r"success_rate is 0\.5, but 1 of the 3 episodes ended in success"
    ):
        store.add_evaluation(run, episodes=eps, **common, **summary)
    with pytest.raises(StoreValueError, match="at least one episode"):
        store.add_evaluation(run, episodes=[], **common, **evaluation_summary(eps))
    with pytest.raises(StoreValueError, match="mean_return must be finite"):
        store.add_evaluation(
            run, episodes=eps, **common, **(evaluation_summary(eps) | {"mean_return": math.nan})
        )
    other = new_run(store)
    foreign = store.save_checkpoint(other, step=1, state=b"x")
    with pytest.raises(CheckpointNotFoundError, match=f"run {run.id} has no checkpoint {foreign.id}"):
        store.add_evaluation(run, episodes=eps, checkpoint=foreign, **common, **evaluation_summary(eps))
    assert store.list_evaluations(run) == []


# ---------------------------------------------------------------------------------------
# Deleting, rewinding, transactions
# ---------------------------------------------------------------------------------------

CHILD_TABLES = {
    "metrics": "SELECT count(*) FROM metrics WHERE run_id = ?",
    "checkpoints": "SELECT count(*) FROM checkpoints WHERE run_id = ?",
    "checkpoint_blobs": "SELECT count(*) FROM checkpoint_blobs JOIN checkpoints ON id = checkpoint_id "
    "WHERE run_id = ?",
    "evaluations": "SELECT count(*) FROM evaluations WHERE run_id = ?",
    "evaluation_episodes": "SELECT count(*) FROM evaluation_episodes JOIN evaluations ON id = evaluation_id "
    "WHERE run_id = ?",
}


def fill(store: Store, run) -> None:
    store.log_metrics(run, [("loss", s, float(s)) for s in range(50)])
    checkpoint = store.save_checkpoint(run, step=40, state=b"s", weights=b"w")
    add_evaluation(store, run, step=40, checkpoint=checkpoint)
    add_evaluation(store, run, step=45)


def test_delete_run_cascades_to_everything_it_owns(sqlite_store, db_path):
    doomed, kept = new_run(sqlite_store), new_run(sqlite_store)
    fill(sqlite_store, doomed)
    fill(sqlite_store, kept)
    counts = {table: rows_of(db_path, sql, kept.id)[0][0] for table, sql in CHILD_TABLES.items()}
    assert all(counts.values())
    assert sqlite_store.delete_run(doomed.name) == doomed
    for table, sql in CHILD_TABLES.items():
        assert rows_of(db_path, sql, doomed.id) == [(0,)], table
        assert rows_of(db_path, sql, kept.id) == [(counts[table],)], table
    assert rows_of(db_path, "SELECT count(*) FROM evaluation_episodes") == [(8,)]
    assert rows_of(db_path, "PRAGMA foreign_key_check") == []
    with pytest.raises(RunNotFoundError):
        sqlite_store.get_run(doomed.id)
    with pytest.raises(RunNotFoundError):
        sqlite_store.delete_run(doomed.id)


def test_rewind_forgets_what_came_after_a_step(store):
    run = new_run(store)
    store.log_metrics(run, [("loss", s, float(s)) for s in range(0, 100, 10)])
    kept = store.save_checkpoint(run, step=50, state=b"s50")
    lost = store.save_checkpoint(run, step=70, state=b"s70")
    add_evaluation(store, run, step=50, checkpoint=kept)
    add_evaluation(store, run, step=70, checkpoint=lost)
    rewound = store.rewind(run, 50)
    assert rewound.steps_done == 50
    assert store.metric_history(run, "loss").steps == (0, 10, 20, 30, 40, 50)
    assert [c.step for c in store.list_checkpoints(run)] == [50]
    assert [e.step for e in store.list_evaluations(run)] == [50]
    store.log_metrics(run, [("loss", 60, 6.0)])  # the replayed steps can be logged again
    store.save_checkpoint(run, step=70, state=b"s70 again")


def test_rewind_keeps_the_evaluations_a_user_asked_for(store):
    run = new_run(store)
    lost = store.save_checkpoint(run, step=70, state=b"s70")
    add_evaluation(store, run, step=70, checkpoint=lost, eval_seed=2_000_000_000)  # the trainer's
    asked = add_evaluation(store, run, step=70, checkpoint=lost, eval_seed=1_000_000_000)  # navrl eval
    store.rewind(run, 50, trainer_seeds_from=2_000_000_000)
    (kept,) = store.list_evaluations(run)
    assert (kept.id, kept.step, kept.checkpoint_id) == (asked.id, 70, None)  # its checkpoint is remade
    assert store.list_checkpoints(run) == []


def test_session_commits_rolls_back_and_wraps_database_errors(store):
    from sqlalchemy import select, text

    from navrl.store import models

    run = new_run(store)
    with pytest.raises(RuntimeError, match="boom"), store.session(write=True) as session:
        session.get(models.Run, run.id).notes = "changed"
        raise RuntimeError("boom")
    assert store.get_run(run).notes == ""
    with store.session(write=True) as session:
        session.get(models.Run, run.id).notes = "committed"
    with store.session() as session:
        assert session.scalar(select(models.Run.notes)) == "committed"
    with (
        pytest.raises(
            StoreError, match=r"no such table: nothing_here|relation \"nothing_here\" does not exist"
        ) as caught,
        store.session() as session,
    ):
        session.execute(text("SELECT * FROM nothing_here"))
    assert "SELECT" not in str(caught.value)  # no SQL in a user-facing message


def test_write_transactions_take_the_write_lock_at_begin(sqlite_store, db_path):
    from sqlalchemy import select

    other = raw(db_path)
    other.execute("PRAGMA busy_timeout = 0")
    with sqlite_store.session(write=True) as session:
        session.execute(select(1))  # only a read so far, yet the lock is held
        with pytest.raises(sqlite3.OperationalError, match="database is locked"):
            other.execute("BEGIN IMMEDIATE")
    with sqlite_store.session() as session:
        session.execute(select(1))  # a read transaction leaves writers free
        other.execute("BEGIN IMMEDIATE")
        other.execute("COMMIT")
    other.close()


def test_a_locked_store_is_retried_with_backoff_then_refused(db_path, monkeypatch):
    Store.open(str(db_path)).close()
    blocker = raw(db_path)
    blocker.execute("BEGIN IMMEDIATE")  # another process holding the write lock
    store = Store.open(str(db_path), busy_timeout_s=0, max_attempts=3, backoff_s=0.1, max_backoff_s=0.15)
    waits: list[float] = []
    monkeypatch.setattr(transactions_module.time, "sleep", waits.append)
    with pytest.raises(StoreBusyError, match="gave up after 3 tries"):
        new_run(store)
    assert len(waits) == 2 and 0.05 <= waits[0] <= 0.15 and waits[1] <= 0.15 * 1.5
    assert store.list_runs() == []  # reads still work, and nothing was written

    def release_then_wait(seconds: float) -> None:
        waits.append(seconds)
        blocker.execute("COMMIT")

    waits.clear()
    assert blocker.in_transaction  # still holding the lock
    monkeypatch.setattr(transactions_module.time, "sleep", release_then_wait)
    run = new_run(store)  # the second try finds the lock free
    assert len(waits) == 1 and store.get_run(run.id) == run
    store.close()
    blocker.close()


# ---------------------------------------------------------------------------------------
# Schema versions
# ---------------------------------------------------------------------------------------

NEXT = f"{int(SCHEMA_REVISION) + 1:04d}"
"""The revision a future navrl would add."""
FUTURE_REVISIONS = {
    "adds-a-column": """
        def upgrade():
            # A SQLite table rebuild: with foreign keys on, dropping the old runs table would
            # cascade-delete every metric. The upgrade must keep them. (Other databases alter in place.)
            rebuild = "always" if op.get_bind().dialect.name == "sqlite" else "auto"
            with op.batch_alter_table("runs", recreate=rebuild) as batch:
                batch.add_column(sa.Column("priority", sa.Integer(), nullable=True))
    """,
    "fails-midway": """
        def upgrade():
            op.add_column("runs", sa.Column("priority", sa.Integer(), nullable=True))
            op.execute("UPDATE no_such_table SET x = 1")  # fails after the first change
    """,
    "breaks-references": """
        def upgrade():
            op.execute("DELETE FROM runs")  # leaves metrics pointing at no run
    """,
}


@pytest.fixture
def future_navrl(tmp_path, monkeypatch):
    """Make this process a navrl whose schema has one more revision (NEXT) of the given kind."""

    def install(kind: str) -> None:
        migrations = tmp_path / "future_migrations"
        shutil.copytree(
            schema_module.MIGRATIONS_DIR, migrations, ignore=shutil.ignore_patterns("__pycache__")
        )
        header = (
            "import sqlalchemy as sa\nfrom alembic import op\n\n"
            f'revision = "{NEXT}"\ndown_revision = "{SCHEMA_REVISION}"\n'
        )
        body = textwrap.dedent(FUTURE_REVISIONS[kind])
        (migrations / "versions" / f"{NEXT}_future.py").write_text(header + body)
        monkeypatch.setattr(schema_module, "MIGRATIONS_DIR", migrations)
        monkeypatch.setattr(schema_module, "SCHEMA_REVISION", NEXT)

    return install


def test_older_store_is_refused_until_upgraded(empty_url, future_navrl):
    from typer.testing import CliRunner

    from navrl.cli import app

    with Store.open(empty_url) as store:
        run = new_run(store)
        fill(store, run)
    future_navrl("adds-a-column")
    with pytest.raises(SchemaVersionError) as caught:
        Store.open(empty_url)
    message = str(caught.value)
    assert (
        f"schema {SCHEMA_REVISION}, this navrl needs {NEXT}" in message
        and "run `navrl db upgrade --store" in message
    )
    current = CliRunner().invoke(app, ["db", "current", "--store", empty_url])
    assert current.exit_code == 0 and "navrl db upgrade" in current.stdout
    result = CliRunner().invoke(app, ["db", "upgrade", "--store", empty_url])
    assert result.exit_code == 0, result.output
    assert f"upgraded schema {SCHEMA_REVISION} → {NEXT}" in result.stdout
    assert sql_rows(empty_url, "SELECT version_num FROM alembic_version") == [(NEXT,)]
    assert "priority" in run_columns(empty_url)
    with Store.open(empty_url) as store:
        assert store.metric_history(run, "loss").steps == tuple(range(50))
        assert len(store.list_checkpoints(run)) == 1 and len(store.list_evaluations(run)) == 2
    check_sqlite_file(empty_url)


def run_columns(url: str) -> list[str]:
    engine = sqlalchemy.create_engine(url)
    try:
        return [column["name"] for column in sqlalchemy.inspect(engine).get_columns("runs")]
    finally:
        engine.dispose()


def test_a_migration_that_fails_midway_changes_nothing(empty_url, future_navrl):
    with Store.open(empty_url) as store:
        fill(store, new_run(store))
    future_navrl("fails-midway")
    with pytest.raises(StoreError, match="no_such_table"):
        upgrade(empty_url)
    assert sql_rows(empty_url, "SELECT version_num FROM alembic_version") == [(SCHEMA_REVISION,)]
    assert "priority" not in run_columns(empty_url)
    assert sql_rows(empty_url, "SELECT count(*) FROM metrics") == [(50,)]


def test_failed_migration_changes_nothing(db_path, future_navrl):
    with Store.open(str(db_path)) as store:
        fill(store, new_run(store))
    future_navrl("breaks-references")
    with pytest.raises(
        SchemaVersionError, match=r"would leave \d+ broken references .*; nothing was changed"
    ):
        upgrade(str(db_path))
    assert rows_of(db_path, "SELECT version_num FROM alembic_version") == [(SCHEMA_REVISION,)]
    assert rows_of(db_path, "SELECT count(*) FROM runs") == [(1,)]


def test_newer_store_asks_for_a_newer_navrl(db_path):
    Store.open(str(db_path)).close()
    with raw(db_path) as connection:
        connection.execute("UPDATE alembic_version SET version_num = '0099'")
    with pytest.raises(
        SchemaVersionError, match=r"schema 0099 is newer than this navrl knows.*upgrade navrl"
    ):
        Store.open(str(db_path))
    with pytest.raises(SchemaVersionError, match="newer"):
        upgrade(str(db_path))


def test_foreign_database_is_not_taken_for_a_store(db_path):
    with raw(db_path) as connection:
        connection.execute("CREATE TABLE photos (id INTEGER PRIMARY KEY)")
    with pytest.raises(SchemaVersionError, match=r"holds tables \(photos\) .* not a navrl store"):
        Store.open(str(db_path))
    assert rows_of(db_path, "SELECT name FROM sqlite_master WHERE type = 'table'") == [("photos",)]


# ---------------------------------------------------------------------------------------
# Many processes at once
# ---------------------------------------------------------------------------------------

WRITERS, METRICS_PER_WRITER, CHECKPOINTS_PER_WRITER, BATCH = 8, 2000, 5, 50
CHECKPOINT_BYTES = 256 * 1024


def metric_value(writer: int, step: int) -> float:
    return writer * 1e6 + step * 0.25


def concurrent_writer(url: str, writer: int) -> None:
    """Child: wait for the start line, then open the store, create a run and write into it."""
    print("ready", flush=True)
    sys.stdin.readline()
    with Store.open(url) as store:  # first use of the file, by all writers at once
        run = store.create_run(
            algo="dqn",
            world="boxes",
            config={"writer": writer},
            seed=writer,
            steps_planned=METRICS_PER_WRITER,
        )
        store.update_status(run, "running")
        per_checkpoint = METRICS_PER_WRITER // CHECKPOINTS_PER_WRITER
        for k in range(CHECKPOINTS_PER_WRITER):
            for first in range(k * per_checkpoint, (k + 1) * per_checkpoint, BATCH):
                store.log_metrics(
                    run, [("loss", s, metric_value(writer, s)) for s in range(first, first + BATCH)]
                )
            step = (k + 1) * per_checkpoint
            store.save_checkpoint(run, step=step, state=blob(f"{writer}-{step}", CHECKPOINT_BYTES))
        store.update_status(run, "finished", steps_done=METRICS_PER_WRITER)
    print(f"done {run.id}", flush=True)


def child(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(HERE), *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_eight_processes_write_at_once_without_errors(empty_url):
    url = empty_url
    children = [child("concurrent", url, str(writer)) for writer in range(WRITERS)]
    for process in children:
        assert process.stdout.readline() == "ready\n", process.stderr.read()
    for process in children:  # all of them start now
        process.stdin.write("go\n")
        process.stdin.flush()
    results = [process.communicate(timeout=300) for process in children]
    for process, (out, err) in zip(children, results, strict=True):
        assert process.returncode == 0 and err == "", err
        assert out.startswith("done ")
    check_sqlite_file(url)
    with Store.open(url) as store:
        runs = store.list_runs()
        assert len(runs) == WRITERS and len({run.name for run in runs}) == WRITERS
        for run in runs:
            writer = run.config["writer"]
            assert run.status == "finished" and run.steps_done == METRICS_PER_WRITER
            history = store.metric_history(run, "loss")
            assert history.steps == tuple(range(METRICS_PER_WRITER))
            assert history.values == tuple(metric_value(writer, s) for s in range(METRICS_PER_WRITER))
            checkpoints = store.list_checkpoints(run)
            assert [c.step for c in checkpoints] == [400, 800, 1200, 1600, 2000]
            for checkpoint in checkpoints:
                assert store.load_checkpoint(checkpoint) == blob(
                    f"{writer}-{checkpoint.step}", CHECKPOINT_BYTES
                )
    assert sql_rows(url, "SELECT count(*) FROM metrics") == [(WRITERS * METRICS_PER_WRITER,)]


OPENER = "import sys; from navrl.store import Store; sys.stdin.readline(); Store.open(sys.argv[1]).close()"


def test_processes_opening_a_new_store_at_once_all_find_one_schema(empty_url):
    """First use by many processes at once: one creates the schema, the others wait and use it
    (on PostgreSQL, without the schema lock, 5 rounds of 8 processes failed 12 times)."""
    openers = [
        subprocess.Popen(
            [sys.executable, "-c", OPENER, empty_url],
            stdin=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(WRITERS)
    ]
    for process in openers:  # all at once, once every interpreter has started
        process.stdin.write("go\n")
        process.stdin.flush()
    errors = [process.communicate(timeout=120)[1] for process in openers]
    assert [process.returncode for process in openers] == [0] * WRITERS, errors
    assert sql_rows(empty_url, "SELECT version_num FROM alembic_version") == [(SCHEMA_REVISION,)]


BIG_BLOB_BYTES = 110 * 1024 * 1024


def test_checkpoints_over_100_mb_round_trip(store):
    """A large learner's state (a replay buffer of millions of transitions) is one blob."""
    run = new_run(store)
    big = blob("big", BIG_BLOB_BYTES)
    checkpoint = store.save_checkpoint(run, step=1, state=big, weights=b"w")
    assert checkpoint.state.size_bytes == BIG_BLOB_BYTES
    assert checkpoint.state.sha256 == hashlib.sha256(big).hexdigest()
    assert store.load_checkpoint(checkpoint) == big


# ---------------------------------------------------------------------------------------
# SIGKILL in the middle of writing
# ---------------------------------------------------------------------------------------

CRASH_CHECKPOINT_BYTES = 8 * 1024 * 1024  # beyond SQLite's page cache: pages reach the log before commit
CRASH_METRICS = 200


def crash_writer(url: str, hang_at: int) -> None:
    """Child: a stream of metric batches and checkpoints, reporting each commit on stdout.

    With ``hang_at`` = N it stops inside the N-th checkpoint's transaction, after the blob is
    written and before the commit, and waits there to be killed; with 0 it never stops.
    """
    from sqlalchemy import event

    store = Store.open(url)
    run = store.create_run(algo="dqn", world="boxes", config={}, seed=0, steps_planned=10**6, name="crash")
    armed = False

    @event.listens_for(store.engine, "commit")
    def hang_before_commit(connection) -> None:
        if armed:
            print("in flight", flush=True)
            sys.stdin.readline()  # the parent kills us here

    for step in itertools.count(1):
        store.log_metrics(run, [(f"m{i}", step, step + i / 1000) for i in range(CRASH_METRICS)])
        print(f"metrics {step}", flush=True)
        armed = step == hang_at
        store.save_checkpoint(run, step=step, state=blob(f"state-{step}", CRASH_CHECKPOINT_BYTES))
        print(f"checkpoint {step}", flush=True)


@pytest.mark.parametrize("hang_at", [3, 0], ids=["killed-inside-a-checkpoint-commit", "killed-mid-stream"])
def test_sigkill_mid_write_leaves_every_commit_and_no_half_checkpoint(empty_url, hang_at):
    url = empty_url
    committed: dict[str, int] = {"metrics": 0, "checkpoint": 0}
    with child("crash", url, str(hang_at)) as process:
        for line in process.stdout:
            if line == "in flight\n":
                break
            what, step = line.split()
            committed[what] = int(step)
            if hang_at == 0 and committed["checkpoint"] == 3:
                break  # the child goes on writing; the kill lands wherever it is
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)
        errors = process.stderr.read()
    assert process.returncode == -signal.SIGKILL and errors == "", errors

    check_sqlite_file(url)
    with Store.open(url) as store:
        metric_steps = store.metric_history("crash", "m7").steps
        checkpoints = store.list_checkpoints("crash")
        # Every reported commit is there, in full; nothing is there in part.
        assert metric_steps == tuple(range(1, len(metric_steps) + 1))
        assert len(metric_steps) >= committed["metrics"]
        assert store.metric_history("crash", "m199").values == tuple(step + 0.199 for step in metric_steps)
        steps = [c.step for c in checkpoints]
        assert steps == list(range(1, len(steps) + 1)) and len(steps) >= committed["checkpoint"]
        if hang_at:
            assert steps == [1, 2] and committed["metrics"] == 3  # the third was killed before its commit
        for checkpoint in checkpoints:
            assert checkpoint.state.size_bytes == CRASH_CHECKPOINT_BYTES
            assert store.load_checkpoint(checkpoint) == blob(
                f"state-{checkpoint.step}", CRASH_CHECKPOINT_BYTES
            )
    per_step = sql_rows(url, "SELECT DISTINCT count(*) FROM metrics GROUP BY step")
    assert per_step == [(CRASH_METRICS,)]  # no batch half-written
    orphans = "SELECT count(*) FROM checkpoint_blobs WHERE checkpoint_id NOT IN (SELECT id FROM checkpoints)"
    assert sql_rows(url, orphans) == [(0,)]


# ---------------------------------------------------------------------------------------
# navrl db
# ---------------------------------------------------------------------------------------


def invoke(*args: str):
    from typer.testing import CliRunner

    from navrl.cli import app

    return CliRunner().invoke(app, list(args))


def test_db_upgrade_creates_the_schema_once(empty_url):
    shown = display_url(empty_url)
    first = invoke("db", "upgrade", "--store", empty_url)
    assert first.exit_code == 0, first.output
    assert first.stdout.strip() == f"{shown}: created schema {SCHEMA_REVISION}"
    again = invoke("db", "upgrade", "--store", empty_url)
    assert again.exit_code == 0 and "is current; nothing to do" in again.stdout
    current = invoke("db", "current", "--store", empty_url)
    assert current.exit_code == 0
    assert current.stdout.strip() == f"{shown}: schema {SCHEMA_REVISION} (current)"
    as_json = invoke("db", "current", "--store", empty_url, "--json")
    assert '"state": "current"' in as_json.stdout


def test_a_plain_path_is_a_sqlite_store(db_path):
    first = invoke("db", "upgrade", "--store", str(db_path))
    assert (
        first.exit_code == 0
        and first.stdout.strip() == f"sqlite:///{db_path}: created schema {SCHEMA_REVISION}"
    )


def test_db_current_does_not_create_a_store(db_path):
    result = invoke("db", "current", "--store", str(db_path))
    assert (
        result.exit_code == 0 and "no such file yet" in result.stdout and "navrl db upgrade" in result.stdout
    )
    assert not db_path.exists()


def test_db_commands_find_the_store_from_env_or_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("NAVRL_STORE", str(tmp_path / "from-env.db"))
    assert invoke("db", "upgrade").exit_code == 0
    assert (tmp_path / "from-env.db").exists() and not (tmp_path / "navrl.db").exists()
    monkeypatch.delenv("NAVRL_STORE")
    assert invoke("db", "upgrade").exit_code == 0
    assert (tmp_path / "navrl.db").exists()
    assert f"{tmp_path / 'navrl.db'}: schema" in invoke("db", "current").stdout


@pytest.mark.parametrize(
    ("store_arg", "expected"),
    [
        ("missing-dir/x.db", "directory .*missing-dir does not exist"),
        (".", "is a directory"),
        ("not-a-db.txt", "file is not a database"),
        ("foo://bar", "unknown database kind 'foo'"),
        ("sqlite://u:p@host:port/db", "not a database URL"),
        ("postgresql+nosuchdriver://me@localhost/navrl", "unknown database kind"),
    ],
)
@pytest.mark.parametrize("command", ["upgrade", "current"])
def test_db_commands_on_an_unopenable_store_print_one_line(
    tmp_path, monkeypatch, command, store_arg, expected
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "not-a-db.txt").write_text("hello\n")
    result = invoke("db", command, "--store", store_arg)
    assert result.exit_code == 1
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and re.search(expected, lines[0])
    assert "Traceback" not in result.output
    assert (tmp_path / "not-a-db.txt").read_text() == "hello\n"


def test_db_command_in_a_real_process(tmp_path):
    navrl = Path(sys.executable).with_name("navrl")
    bad = subprocess.run(
        [navrl, "db", "upgrade", "--store", str(tmp_path / "nope" / "x.db")], capture_output=True, text=True
    )
    assert bad.returncode == 1 and bad.stdout == ""
    assert bad.stderr.count("\n") == 1 and bad.stderr.startswith("error: cannot open store")
    good = subprocess.run(
        [navrl, "db", "upgrade", "--store", str(tmp_path / "x.db")], capture_output=True, text=True
    )
    assert good.returncode == 0 and "created schema" in good.stdout and good.stderr == ""


if __name__ == "__main__":
    role, url, number = sys.argv[1:]
    (concurrent_writer if role == "concurrent" else crash_writer)(url, int(number))


def test_a_deleted_runs_id_is_never_given_out_again(store):
    first, newest = new_run(store, name="first"), new_run(store, name="newest")
    store.delete_run(newest.id)  # the largest id: SQLite without AUTOINCREMENT would hand it out again
    assert new_run(store, name="next").id == newest.id + 1 and first.id < newest.id


def test_upgrading_to_0006_keeps_every_row_and_ends_id_reuse(db_path):
    from alembic import command

    url = f"sqlite:///{db_path}"
    with Store.open(url) as store:
        kept = new_run(store, name="kept")
        fill(store, kept)
        store.delete_run(new_run(store, name="gone").id)
    command.downgrade(schema_module.alembic_config(url=url), "0005")
    counts = "SELECT " + ", ".join(
        f"(SELECT count(*) FROM {table})" for table in ("runs", "metrics", "checkpoints", "evaluations")
    )
    before = rows_of(db_path, counts)
    assert "AUTOINCREMENT" not in rows_of(db_path, "SELECT sql FROM sqlite_master WHERE name = 'runs'")[0][0]
    upgrade(url)
    assert rows_of(db_path, counts) == before == [(1, 50, 1, 2)]
    assert "AUTOINCREMENT" in rows_of(db_path, "SELECT sql FROM sqlite_master WHERE name = 'runs'")[0][0]
    check_sqlite_file(url)
    with Store.open(url) as store:
        assert store.get_run("kept").steps_planned == 10_000  # constraints kept: a bad status is refused
        with pytest.raises(sqlite3.IntegrityError, match="ck_runs_status"), raw(db_path) as connection:
            connection.execute("UPDATE runs SET status = 'lost'")
        later = new_run(store, name="later")
        store.delete_run(later.id)
        assert new_run(store, name="last").id == later.id + 1
        store.delete_run(kept.id)  # the children still cascade
    assert rows_of(db_path, counts) == [(1, 0, 0, 0)]


def test_vacuum_gives_a_deleted_runs_room_back_and_keeps_the_rest(store):
    kept, gone = new_run(store, name="kept"), new_run(store, name="gone")
    store.save_checkpoint(kept, step=1000, state=blob("kept", 50_000))
    store.save_checkpoint(gone, step=1000, state=blob("gone", 2_000_000))
    store.delete_run(gone.id)

    before = store_bytes(store.url)  # the file and its write-ahead log
    store.vacuum()
    if before is not None:  # SQLite rewrites the file; PostgreSQL marks the room reusable
        assert store_bytes(store.url) < before - 1_500_000
    assert [r.name for r in store.list_runs()] == ["kept"]
    assert store.load_checkpoint(store.latest_checkpoint(kept.id)) == blob("kept", 50_000)
    assert new_run(store).id == gone.id + 1  # ids still never come back


# ---------------------------------------------------------------------------------------
# A database server out of reach
# ---------------------------------------------------------------------------------------


def test_a_dropped_server_connection_is_tried_again_and_nothing_is_lost_or_doubled(tmp_path: Path):
    """The server drops every connection of the store for a while (as a restart does): each
    write waits it out and is stored exactly once."""
    import threading

    with backend_url("postgresql", tmp_path) as url, Store.open(url) as store:
        run = new_run(store)
        database = sqlalchemy.engine.make_url(url).database
        admin = sqlalchemy.create_engine(url, isolation_level="AUTOCOMMIT")
        dropping = threading.Event()

        def drop_connections() -> None:
            with admin.connect() as connection:
                while not dropping.is_set():
                    connection.exec_driver_sql(
                        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                        f"WHERE datname = '{database}' AND pid <> pg_backend_pid()"
                    )
                    time.sleep(0.02)

        killer = threading.Thread(target=drop_connections)
        killer.start()
        try:
            for step in range(40):
                store.log_metrics(run.id, [("train/x", step, float(step))])
        finally:
            dropping.set()
            killer.join()
            admin.dispose()
        series = store.metric_history(run.id, "train/x")
        assert list(series.steps) == list(range(40)) and list(series.values) == [float(s) for s in range(40)]


def test_a_server_that_stays_away_ends_in_one_line_after_the_outage_limit(monkeypatch, tmp_path: Path):
    """Tried again while the outage lasts, then one error that says what happened."""
    import psycopg

    from navrl.store import StoreUnreachableError

    with backend_url("sqlite", tmp_path) as url, Store.open(url) as store:
        calls = []

        def gone(session):
            calls.append(time.monotonic())
            orig = psycopg.errors.AdminShutdown("terminating connection due to administrator command")
            raise sqlalchemy.exc.OperationalError("SELECT 1", {}, orig)

        monkeypatch.setattr(store._transactions, "_outage_s", 1.0)
        with pytest.raises(StoreUnreachableError, match=r"cannot be reached .*gave up after \d+ s") as info:
            store._transactions.run(gone, write=False)
        assert len(calls) >= 2 and calls[-1] - calls[0] >= 1.0
        assert "\n" not in str(info.value)


def test_a_metric_batch_whose_commit_was_acknowledged_too_late_is_stored_once(store, monkeypatch):
    """The connection drops just after the server committed: the batch, tried again, finds its
    own rows (value and wall time alike) and counts as stored — not refused, not doubled."""
    import psycopg
    from sqlalchemy.orm import Session as OrmSession

    run = new_run(store)
    original, lost = OrmSession.commit, []

    def commit_then_lose_the_reply(self) -> None:
        original(self)
        if not lost:
            lost.append(True)
            orig = psycopg.errors.AdminShutdown("terminating connection due to administrator command")
            raise sqlalchemy.exc.OperationalError("COMMIT", {}, orig)

    monkeypatch.setattr(OrmSession, "commit", commit_then_lose_the_reply)
    assert store.log_metrics(run.id, [("train/x", 0, 1.0), ("train/x", 1, float("nan"))]) == 2
    monkeypatch.undo()
    assert lost and store.metric_history(run.id, "train/x").steps == (0, 1)
    with pytest.raises(StoreConflictError, match="already has metric 'train/x' at step 0"):
        store.log_metrics(run.id, [("train/x", 0, 1.0)])  # a later batch with the same step: refused


@pytest.mark.parametrize(
    ("where", "outage"),
    [
        ("postgresql+psycopg://postgres@127.0.0.1:1/x", True),  # nothing listens: a server down
        ("postgresql+psycopg://postgres@no-such-host.invalid/x", True),  # a name not resolved: a network cut
        ("SERVER/no_such_database_here", False),  # the server answers no: nothing to wait for
        ("SERVER:no_such_role_here", False),
    ],
)
def test_an_outage_is_told_from_a_server_that_refuses(where, outage):
    from sqlalchemy.engine import make_url

    from navrl.store.engine import _unreachable
    from tests.postgres import server_url

    if where.startswith("SERVER"):
        server = make_url(server_url())
        if "/" in where:
            url = server.set(database=where.split("/")[1])
        else:
            url = server.set(username=where.split(":")[1])
    else:
        url = make_url(where)
    engine = sqlalchemy.create_engine(url)
    try:
        with pytest.raises(sqlalchemy.exc.DBAPIError) as info:
            engine.connect()
    finally:
        engine.dispose()
    assert _unreachable(info.value) is outage, info.value
