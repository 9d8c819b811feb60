"""16 trial processes writing to one PostgreSQL store at once, one of them killed mid-trial.

    python bench/pg_trials.py                          # starts a throw-away server (scripts/postgres.sh)
    python bench/pg_trials.py --url postgresql+psycopg://me@host/postgres   # a server of yours

Runs `navrl sweep conc --set dqn.double=false,true --seeds 1-8 --workers 16` (16 trials at
once on a local Ray, each a real training run with frequent metrics, evaluations and
checkpoints) into a fresh database on the server, SIGKILLs one trial's worker once it has
checkpointed, and then checks every run: finished at its planned steps, every metric key's
steps unique and complete, every evaluation there, every checkpoint part read back with its
sha256 verified. Prints the errors found (the target is 0) and the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import make_url

from navrl.store import Store

ROOT = Path(__file__).resolve().parents[1]
CONFIG = """
[train]
eval_every = 1000
eval_episodes = 5
checkpoint_every = 500
log_every = 250

[dqn]
learning_starts = 500
batch_size = 32
[dqn.network]
hidden_sizes = [64, 64]
"""


def check_run(store: Store, run, eval_every: int) -> list[str]:
    """What is wrong with a trial's run (nothing, when all is well)."""
    errors = []
    if run.status != "finished" or run.steps_done != run.steps_planned:
        errors.append(f"{run.name}: {run.status} at {run.steps_done}/{run.steps_planned} steps")
    for key in store.metric_keys(run.id):
        steps = store.metric_history(run.id, key).steps
        if len(steps) != len(set(steps)) or list(steps) != sorted(steps):
            errors.append(f"{run.name}: metric {key} has repeated or unordered steps")
    evals = store.metric_history(run.id, "eval/success_rate").steps
    expected = tuple(range(eval_every, run.steps_planned + 1, eval_every))
    if evals != expected:
        errors.append(f"{run.name}: evaluations at {evals}, expected {expected}")
    checkpoints = store.list_checkpoints(run.id)
    if not checkpoints:
        errors.append(f"{run.name}: no checkpoint")
    for checkpoint in checkpoints:
        for part in ("state", "weights"):
            if getattr(checkpoint, part) is not None:
                try:
                    store.load_checkpoint(checkpoint, part)  # raises ChecksumError on a bad sha256
                except Exception as exc:
                    errors.append(f"{run.name}: checkpoint {checkpoint.id} {part}: {exc}")
    return errors


def fresh_database(server: str) -> str:
    name = f"navrl_bench_{secrets.token_hex(4)}"
    admin = sa.create_engine(server, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.exec_driver_sql(f'CREATE DATABASE "{name}"')
    admin.dispose()
    return make_url(server).set(database=name).render_as_string(hide_password=False)


def kill_one_trial(url: str, deadline_s: float = 600) -> str | None:
    """SIGKILL the worker of the first trial past its first checkpoint; its run's name."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        with Store.open(url) as store:
            for run in store.list_runs(status="running"):
                if run.steps_done >= 1000 and run.pid:
                    os.kill(run.pid, signal.SIGKILL)
                    return run.name
        time.sleep(0.5)
    return None


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--url", help="A PostgreSQL server (default: start a throw-away one).")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--no-kill", action="store_true", help="Leave every worker alone.")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        pg_dir = Path(tempfile.mkdtemp(prefix="navrl-pg-"))  # its own: the server's user must reach it
        server = args.url
        if server is None:
            started = subprocess.run(
                ["bash", str(ROOT / "scripts" / "postgres.sh"), "start", str(pg_dir)],
                capture_output=True,
                text=True,
                check=True,
            )
            server = started.stdout.strip()
        try:
            url = fresh_database(server)
            config = Path(scratch) / "trial.toml"
            config.write_text(CONFIG)
            command = [sys.executable, "-m", "navrl", "sweep", "conc", "--set", "dqn.double=false,true"]
            command += [
                "--seeds",
                "1-8",
                "--workers",
                "16",
                "--steps",
                str(args.steps),
                "--config",
                str(config),
            ]
            command += ["--store", url, "--json"]
            print("$ navrl " + " ".join(command[3:]), flush=True)
            start = time.perf_counter()
            sweep = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            killed = None if args.no_kill else kill_one_trial(url)
            out, err = sweep.communicate()
            wall = time.perf_counter() - start
            errors = (
                []
                if sweep.returncode == 0
                else [f"navrl sweep exited {sweep.returncode}: {err.strip()[-500:]}"]
            )
            report = json.loads(out) if out.strip() else {"trials": [], "failed": []}
            errors += [f"trial {name} failed: {why}" for name, why in report["failed"]]
            with Store.open(url) as store:
                runs = store.list_runs(tag="conc")
                for run in runs:
                    errors += check_run(store, run, eval_every=1000)
                metrics = sum(
                    len(store.metric_history(r.id, k).steps) for r in runs for k in store.metric_keys(r.id)
                )
                checkpoints = sum(len(store.list_checkpoints(r.id)) for r in runs)
            attempts = {t["run"]: t["attempts"] for t in report["trials"]}
        finally:
            if args.url is None:
                subprocess.run(
                    ["bash", str(ROOT / "scripts" / "postgres.sh"), "stop", str(pg_dir)], check=False
                )
    print(
        f"16 trials of {args.steps:,} steps at once on {os.cpu_count()} cores, store {make_url(url).database}"
    )
    print(
        f"runs: {len(runs)} ({sum(r.status == 'finished' for r in runs)} finished); metric rows {metrics:,}; "
        f"checkpoints {checkpoints} (every part's sha256 verified)"
    )
    if killed is not None:
        print(f"killed the worker of {killed} (SIGKILL) mid-trial: attempts {attempts.get(killed)}")
    print(f"errors: {len(errors)}")
    for line in errors[:20]:
        print("  " + line)
    print(f"wall time {wall / 60:.1f} min")
    if errors:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
