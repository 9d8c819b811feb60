"""How fast the run store logs metrics and saves/loads checkpoints.

    .venv/bin/python bench/store_speed.py                  # a fresh SQLite file in a temp dir
    .venv/bin/python bench/store_speed.py --store URL      # any store (its bench runs are deleted after)

Prints metric rows/s batched (several batch sizes), through MetricLogger as the trainer
logs, and one row per transaction for contrast; then checkpoint save and load MB/s for a
torch-saved training state (network, target, optimizer, replay) of ``--blob-mb``. Each
figure is the best of ``--repeats`` tries. Target: >= 100,000 metric rows/s batched.
"""

from __future__ import annotations

import argparse
import io
import platform
import sqlite3
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

from navrl.store import Run, Store, display_url

TARGET_ROWS_PER_S = 100_000
METRIC_KEYS = ("loss", "q_mean", "q_max", "td_error", "epsilon", "episode/return", "episode/length", "sps")


def best_time(repeats: int, work: Callable[[int], None]) -> float:
    """The shortest wall time of ``work(attempt)`` over ``repeats`` attempts (seconds)."""
    times = []
    for attempt in range(repeats):
        start = time.perf_counter()
        work(attempt)
        times.append(time.perf_counter() - start)
    return min(times)


def training_state(megabytes: float) -> bytes:
    """A torch-saved resumable state like the learners': weights, target, Adam moments, replay."""
    generator = torch.Generator().manual_seed(0)
    sizes = [(256, 30), (256,), (256, 256), (256,), (7, 256), (7,)]
    online = {f"layer{i}": torch.randn(*shape, generator=generator) for i, shape in enumerate(sizes)}
    state: dict[str, object] = {
        "online": online,
        "target": {name: tensor.clone() for name, tensor in online.items()},
        "adam": {name: (torch.zeros_like(t), torch.zeros_like(t)) for name, t in online.items()},
        "rng": torch.get_rng_state(),
    }
    fixed = len(save(state))
    obs_dim = 30
    row_bytes = 4 * (2 * obs_dim + 2) + 2  # obs, next obs, action, reward (float32), two flags (bool)
    rows = max(1, int((megabytes * 1e6 - fixed) / row_bytes))
    state["replay"] = {
        "obs": torch.randn(rows, obs_dim, generator=generator),
        "next_obs": torch.randn(rows, obs_dim, generator=generator),
        "action": torch.randint(0, 7, (rows,), generator=generator, dtype=torch.int32),
        "reward": torch.randn(rows, generator=generator),
        "terminated": torch.zeros(rows, dtype=torch.bool),
        "truncated": torch.zeros(rows, dtype=torch.bool),
    }
    return save(state)


def save(obj: object) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def new_run(store: Store, label: str) -> Run:
    return store.create_run(algo="bench", world="none", config={"bench": label}, seed=0, steps_planned=0)


def bench_metrics(store: Store, *, rows: int, batch_sizes: list[int], unbatched: int, repeats: int) -> list:
    results = []
    for batch in batch_sizes:
        run = new_run(store, f"batch {batch}")

        def batched(attempt: int, run: Run = run, batch: int = batch) -> None:
            key = f"metric/{attempt}"
            for first in range(0, rows, batch):
                store.log_metrics(
                    run, [(key, step, step * 0.5) for step in range(first, min(first + batch, rows))]
                )

        seconds = best_time(repeats, batched)
        results.append((f"log_metrics, batches of {batch:,}", rows, rows / seconds))

    run = new_run(store, "logger")
    steps = rows // len(METRIC_KEYS)

    def through_logger(attempt: int) -> None:
        with store.metric_logger(run, flush_every=1000) as logger:
            for step in range(attempt * steps, (attempt + 1) * steps):
                logger.log(step, dict.fromkeys(METRIC_KEYS, step * 0.5))

    seconds = best_time(repeats, through_logger)
    logged = steps * len(METRIC_KEYS)
    results.append((f"MetricLogger, {len(METRIC_KEYS)} keys a step, flush 1,000", logged, logged / seconds))

    run = new_run(store, "unbatched")

    def one_per_transaction(attempt: int) -> None:
        for step in range(unbatched):
            store.log_metrics(run, [(f"single/{attempt}", step, step * 0.5)])

    seconds = best_time(repeats, one_per_transaction)
    results.append(("log_metrics, 1 row per transaction", unbatched, unbatched / seconds))
    return results


def bench_checkpoints(store: Store, *, blob_mb: float, repeats: int) -> list:
    data = training_state(blob_mb)
    megabytes = len(data) / 1e6
    run = new_run(store, "checkpoints")
    saved = []

    def save_one(attempt: int) -> None:
        saved.append(store.save_checkpoint(run, step=attempt, state=data))

    save_s = best_time(repeats, save_one)

    def load_one(attempt: int) -> None:
        assert store.load_checkpoint(saved[attempt]) == data

    load_s = best_time(repeats, load_one)
    loaded = torch.load(io.BytesIO(store.load_checkpoint(saved[-1])), weights_only=True)
    assert torch.equal(
        loaded["replay"]["obs"], torch.load(io.BytesIO(data), weights_only=True)["replay"]["obs"]
    )
    return [
        ("save_checkpoint: sha256, insert, commit", megabytes, megabytes / save_s),
        ("load_checkpoint: select, sha256 check", megabytes, megabytes / load_s),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", help="store URL or SQLite path (default: a new file in a temp dir)")
    parser.add_argument("--rows", type=int, default=200_000, help="metric rows per batched measurement")
    parser.add_argument("--batch", type=int, nargs="+", default=[1_000, 10_000], help="batch sizes")
    parser.add_argument(
        "--unbatched", type=int, default=1_000, help="rows for the one-row-per-transaction case"
    )
    parser.add_argument("--blob-mb", type=float, default=32.0, help="checkpoint size (MB)")
    parser.add_argument("--repeats", type=int, default=3, help="tries per figure (the best is shown)")
    args = parser.parse_args(argv)

    console = Console()
    with tempfile.TemporaryDirectory(prefix="navrl-bench-") as tmp:
        url = args.store or str(Path(tmp) / "bench.db")
        with Store.open(url) as store:
            before = {run.id for run in store.list_runs()}
            try:
                metrics = bench_metrics(
                    store,
                    rows=args.rows,
                    batch_sizes=args.batch,
                    unbatched=args.unbatched,
                    repeats=args.repeats,
                )
                checkpoints = bench_checkpoints(store, blob_mb=args.blob_mb, repeats=args.repeats)
            finally:
                for run in store.list_runs():
                    if run.id not in before:
                        store.delete_run(run)
            where = display_url(store.url)

    table = Table(title=f"navrl store speed ({where})")
    table.add_column("operation")
    table.add_column("size", justify="right")
    table.add_column("speed", justify="right")
    for name, rows, per_s in metrics:
        table.add_row(name, f"{rows:,} rows", f"{per_s:,.0f} rows/s")
    for name, megabytes, per_s in checkpoints:
        table.add_row(name, f"{megabytes:.1f} MB", f"{per_s:,.0f} MB/s")
    console.print(table)
    console.print(
        f"python {platform.python_version()}, SQLite {sqlite3.sqlite_version}, torch {torch.__version__}, "
        f"{platform.machine()}; best of {args.repeats}"
    )
    best_batched = max(per_s for name, _, per_s in metrics if name.startswith("log_metrics, batches"))
    met = best_batched >= TARGET_ROWS_PER_S
    console.print(
        f"batched metric logging: {best_batched:,.0f} rows/s; target >= {TARGET_ROWS_PER_S:,}: "
        + ("met" if met else "NOT met")
    )
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
