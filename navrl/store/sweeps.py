"""The sweeps repository: a sweep with its trials (each an ordinary run), attempts and errors.

A sweep and the runs of its trials are created in one transaction, so that a refused or
interrupted ``navrl sweep`` leaves nothing half-made; trials found later (a searcher's next
point) are added the same way, a point with all its seeds at once.
"""

from __future__ import annotations

import difflib
import random
from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from navrl import __version__
from navrl.store import models
from navrl.store.errors import NotFoundError, StoreConflictError, StoreValueError
from navrl.store.lease import LEASE_TIMEOUT_S, _alive_ago, _held_by_me, _lease_alive, _me, _now
from navrl.store.records import Sweep, SweepTrial
from navrl.store.runs import _run_dc, create_run
from navrl.store.urls import display_url
from navrl.store.values import _as_int, _check_name, _decode_json, _encode_json

#: A new trial as callers give it: (point, seed, settings, the run's ``Store.create_run`` arguments).
NewTrialSpec = tuple[int, int, Mapping[str, Any], Mapping[str, Any]]
#: ... and as this module takes it: the run's checked columns (``runs.new_run_columns``) instead.
NewTrial = tuple[int, int, Mapping[str, Any], Mapping[str, Any]]


class SweepNotFoundError(NotFoundError):
    """No sweep has this name."""


def check_sweep_name(name: str) -> str:
    """A sweep is named like a run (letters, digits, '.', '_', '-')."""
    try:
        return _check_name(name)
    except StoreValueError as exc:
        raise StoreValueError(str(exc).replace("run name", "sweep name", 1)) from None


def _sweep_row(session: Session, name: str, *, url: str, lock: bool = False) -> models.Sweep:
    query = select(models.Sweep).where(models.Sweep.name == name)
    row = session.scalar(query.with_for_update() if lock else query)
    if row is None:
        names = session.scalars(select(models.Sweep.name)).all()
        close = difflib.get_close_matches(name, names, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else "; `navrl sweep list` shows the sweeps it holds"
        raise SweepNotFoundError(f"no sweep {name!r} in store {display_url(url)}{hint}")
    return row


def _sweep_dc(session: Session, row: models.Sweep) -> Sweep:
    trials = session.execute(
        select(models.SweepTrial, models.Run)
        .outerjoin(models.Run, models.Run.id == models.SweepTrial.run_id)
        .where(models.SweepTrial.sweep_id == row.id)
        .order_by(models.SweepTrial.point, models.SweepTrial.seed)
    ).all()
    return Sweep(
        id=row.id,
        name=row.name,
        spec=_decode_json(row.spec),
        created_at=row.created_at,
        navrl_version=row.navrl_version,
        trials=tuple(
            SweepTrial(
                point=trial.point,
                seed=trial.seed,
                settings=_decode_json(trial.settings),
                run=None if run is None else _run_dc(run),
                attempts=trial.attempts,
                error=trial.error,
            )
            for trial, run in trials
        ),
    )


def _add_trials(session: Session, sweep_id: int, trials: Sequence[NewTrial], rng: random.Random) -> None:
    for point, seed, settings, columns in trials:
        run = create_run(session, columns, rng)
        session.add(
            models.SweepTrial(
                sweep_id=sweep_id,
                point=_as_int(point, "point"),
                seed=_as_int(seed, "seed", minimum=None),
                settings=_encode_json(dict(settings), "settings"),
                run_id=run.id,
                attempts=0,
                error=None,
            )
        )
    session.flush()


def create_sweep(
    session: Session,
    name: str,
    spec: Mapping[str, Any],
    trials: Sequence[NewTrial],
    rng: random.Random,
    *,
    url: str,
) -> Sweep:
    """Insert a sweep with its first trials and their runs (all or nothing)."""
    if session.scalar(select(models.Sweep.id).where(models.Sweep.name == name)) is not None:
        raise StoreConflictError(f"store {display_url(url)} already has a sweep named {name!r}")
    row = models.Sweep(
        name=name,
        spec=_encode_json(dict(spec), "spec"),
        created_at=_now(),
        navrl_version=__version__,
        stop_requested_at=None,
    )
    session.add(row)
    session.flush()
    _add_trials(session, row.id, trials, rng)
    return _sweep_dc(session, row)


def add_trials(
    session: Session, name: str, trials: Sequence[NewTrial], rng: random.Random, *, url: str
) -> Sweep:
    """Add trials (and their runs) to sweep ``name``; a trial whose run was deleted is made
    again (its row keeps its attempts)."""
    row = _sweep_row(session, name, url=url, lock=True)
    fresh = []
    for trial in trials:
        point, seed, _, columns = trial
        existing = session.get(models.SweepTrial, (row.id, point, seed))
        if existing is None:
            fresh.append(trial)
        elif existing.run_id is None:
            existing.run_id = create_run(session, columns, rng).id
        else:
            raise StoreConflictError(f"sweep {name!r} already has a trial of point {point} with seed {seed}")
    _add_trials(session, row.id, fresh, rng)
    return _sweep_dc(session, row)


def get_sweep(session: Session, name: str, *, url: str) -> Sweep:
    return _sweep_dc(session, _sweep_row(session, name, url=url))


def list_sweeps(session: Session) -> list[Sweep]:
    rows = session.scalars(select(models.Sweep).order_by(models.Sweep.id)).all()
    return [_sweep_dc(session, row) for row in rows]


def record_attempt(
    session: Session, name: str, point: int, seed: int, error: str | None, *, url: str
) -> None:
    """A worker started the trial (``error`` None: attempts + 1, the last error cleared), or its
    attempt failed (``error``: why, in one line)."""
    row = _sweep_row(session, name, url=url)
    trial = models.SweepTrial
    where = (trial.sweep_id == row.id) & (trial.point == point) & (trial.seed == seed)
    values: dict[str, Any] = (
        {"error": error} if error is not None else {"attempts": trial.attempts + 1, "error": None}
    )
    if session.execute(update(trial).where(where).values(**values)).rowcount != 1:
        raise SweepNotFoundError(f"sweep {name!r} has no trial of point {point} with seed {seed}")


def request_stop(session: Session, name: str, stop: bool, *, url: str) -> None:
    """Ask sweep ``name``'s running trials to stop (``stop``), or clear the request."""
    _sweep_row(session, name, url=url).stop_requested_at = _now() if stop else None


def stop_requested(session: Session, name: str, *, url: str) -> bool:
    return _sweep_row(session, name, url=url).stop_requested_at is not None


class SweepDrivenError(StoreConflictError):
    """Another live ``navrl sweep`` process runs the sweep's trials now."""


def claim_driver(session: Session, name: str, *, url: str) -> None:
    """This process becomes the driver of sweep ``name`` — unless another live one is (its lease,
    renewed by :func:`renew_driver`, lapses as a run owner's does): then SweepDrivenError."""
    row = _sweep_row(session, name, url=url, lock=True)
    now, beat = _now(), row.driver_heartbeat_at
    driven = row.driver_host is not None and not _held_by_me(row.driver_host, row.driver_pid)
    if driven and _lease_alive(row.driver_host, row.driver_pid, beat, now, LEASE_TIMEOUT_S):
        raise SweepDrivenError(
            f"sweep {name!r} is being run by process {row.driver_pid} on {row.driver_host}"
            f"{_alive_ago(beat, now)}; it trains the sweep's trials: let it finish (`navrl sweep show` "
            "follows it), or stop it (Ctrl-C) and run this again"
        )
    row.driver_host, row.driver_pid, row.driver_heartbeat_at = *_me(), now


def renew_driver(session: Session, name: str, *, url: str) -> None:
    """The driver's heartbeat; SweepDrivenError when another process took the sweep over."""
    row = _sweep_row(session, name, url=url, lock=True)
    if not _held_by_me(row.driver_host, row.driver_pid):
        raise SweepDrivenError(
            f"sweep {name!r} was taken over by process {row.driver_pid} on {row.driver_host} "
            "(this driver's lease had lapsed); this one stops"
        )
    row.driver_heartbeat_at = _now()


def release_driver(session: Session, name: str, *, url: str) -> None:
    """This process no longer drives sweep ``name`` (a no-op where it did not)."""
    row = _sweep_row(session, name, url=url, lock=True)
    if _held_by_me(row.driver_host, row.driver_pid):
        row.driver_host, row.driver_pid, row.driver_heartbeat_at = None, None, None
