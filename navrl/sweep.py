"""Sweeps: a space of settings tried over seeds, every trial an ordinary run, trained on Ray.

A sweep is stored (:class:`SweepSpec`, its space; one trial per point of the space and seed,
each a run tagged with the sweep's name), then its unfinished trials are handed to Ray:

- :func:`build_spec` turns ``--set key=v1,v2`` axes, labelled ``--variant`` points, ``--seeds``
  and the search (``grid``, ``random`` samples, or ``optuna``'s sampler asked point by point)
  into a spec; :func:`create_sweep` checks every trial's config exactly as ``navrl train``
  would and stores the sweep with the runs of its trials in one transaction — a refused sweep
  leaves nothing;
- :func:`run_sweep` starts a local Ray (or joins a cluster by address) and runs up to
  ``workers`` trials at once, each a Ray task that trains (or resumes) its run in the worker
  process, pinned to its share of the cores on a local Ray. Ray retries a task whose worker
  died (SIGKILL, an out-of-memory kill, a lost node): the retry resumes the run from its last
  checkpoint, and the metrics logged after that checkpoint are rewound first, so none is
  duplicated. Running ``navrl sweep NAME`` again continues the same way: finished trials are
  kept, interrupted ones resume.

Scheduling is Ray's; the search is Optuna's (its ask/tell interface, its sampler told the
finished points again when a sweep continues). Trial state lives in navrl's store only, so
``navrl compare --where sweep=NAME`` and ``navrl sweep show NAME`` read it like any run.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import asdict, dataclass, field
from typing import Any

from navrl.errors import NavrlError, first_line
from navrl.stopping import StopFlag, stop_on_signals
from navrl.store import LEASE_RENEW_S, Run, Store, StoreError, Sweep, SweepDrivenError, SweepTrial
from navrl.store.transactions import OUTAGE_S

SEARCHES = ("grid", "random", "optuna")
#: What a trial is scored by: the best value of this metric in its run (higher is better).
DEFAULT_METRIC = "eval/success_rate"
#: Names that are commands of ``navrl sweep``, not sweeps.
RESERVED_NAMES = ("show", "list")
#: How often Ray starts a trial again after its worker died.
WORKER_RETRIES = 3
#: Most trials one sweep may hold (a grid grows fast: say so before storing thousands of runs).
MAX_TRIALS = 10_000
#: How long Ctrl-C waits for the running trials to checkpoint and stop before Ray kills them.
STOP_WAIT_S = 60.0
#: How often a running trial asks the store whether its sweep was stopped (one small query).
STOP_POLL_S = 1.0
#: How long a connection to a Ray address may take before it is called dead.
CONNECT_TIMEOUT_S = 5.0


# -- the space ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One swept setting: a list of values, or a range for the random and optuna searches."""

    key: str
    values: tuple[Any, ...] = ()
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False

    @property
    def is_range(self) -> bool:
        return self.low is not None


@dataclass(frozen=True)
class Variant:
    """A labelled point: settings that go together (``--variant 'no-replay: dqn.replay.enabled=false'``)."""

    label: str
    settings: tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep tries: every trial's config is defaults < ``config_file`` < ``options`` <
    the point's settings < ``fixed`` (``--set key=value`` with one value)."""

    options: dict[str, Any] = field(default_factory=dict)
    """Named options every trial shares (``algo``, ``sim.world``, ``train.steps``), dotted keys."""
    config_file: str | None = None
    fixed: tuple[str, ...] = ()
    axes: tuple[Axis, ...] = ()
    variants: tuple[Variant, ...] = ()
    seeds: tuple[int, ...] = (1,)
    search: str = "grid"
    samples: int | None = None
    """Points to draw (random, optuna); a grid has as many as its product."""
    search_seed: int = 0
    metric: str = DEFAULT_METRIC
    test_episodes: int = 0
    """Test episodes (``navrl eval``, best checkpoint) run after each trial trains; 0: none."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SweepSpec:
        data = dict(data)
        data["fixed"] = tuple(data.get("fixed", ()))
        data["axes"] = tuple(
            Axis(**{**a, "values": tuple(a.get("values", ()))}) for a in data.get("axes", ())
        )
        data["variants"] = tuple(
            Variant(v["label"], tuple((k, value) for k, value in v["settings"]))
            for v in data.get("variants", ())
        )
        data["seeds"] = tuple(data.get("seeds", (1,)))
        return cls(**data)

    @property
    def n_points(self) -> int:
        if self.search != "grid":
            return int(self.samples or 0)
        return max(1, len(self.variants)) * math.prod(len(a.values) for a in self.axes)

    def grid_points(self) -> list[dict[str, Any]]:
        """Every point of a grid (variants × the product of the axes), in a fixed order."""
        variants = self.variants or (None,)
        points = []
        for variant, values in itertools.product(variants, itertools.product(*(a.values for a in self.axes))):
            points.append(_point(variant, zip((a.key for a in self.axes), values, strict=True)))
        return points

    def random_points(self) -> list[dict[str, Any]]:
        """``samples`` points drawn independently (seeded by ``search_seed``): a variant and one
        value of each axis, uniformly (log-uniformly for ``log:`` ranges)."""
        import numpy as np

        rng = np.random.default_rng(self.search_seed)
        points = []
        for _ in range(int(self.samples or 0)):
            variant = self.variants[rng.integers(len(self.variants))] if self.variants else None
            points.append(_point(variant, ((a.key, _draw(a, rng)) for a in self.axes)))
        return points


def _point(variant: Variant | None, pairs: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    point = {} if variant is None else {"variant": variant.label, **dict(variant.settings)}
    point.update(pairs)
    return point


def _draw(axis: Axis, rng) -> Any:
    if not axis.is_range:
        return axis.values[rng.integers(len(axis.values))]
    low, high = axis.low, axis.high
    value = math.exp(rng.uniform(math.log(low), math.log(high))) if axis.log else rng.uniform(low, high)
    return round(value) if axis.integer else float(value)


def _show(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def split_values(text: str) -> list[str]:
    """``a,b,[1, 2],"x,y"`` -> its comma-separated items; commas inside brackets, braces or
    quotes belong to the item."""
    items, depth, quote, current = [], 0, "", []
    for char in text:
        if quote:
            quote = "" if char == quote else quote
        elif char in "\"'":
            quote = char
        elif char in "[{":
            depth += 1
        elif char in "]}":
            depth -= 1
        elif char == "," and depth == 0:
            items.append("".join(current).strip())
            current = []
            continue
        current.append(char)
    items.append("".join(current).strip())
    return items


def _parse_range(key: str, text: str) -> Axis | None:
    """``1e-4..1e-3`` or ``log:1e-4..1e-3`` as a range axis; None when ``text`` is not one."""
    from navrl.config import parse_value

    log = text.startswith("log:")
    low_text, sep, high_text = text.removeprefix("log:").partition("..")
    if not sep:
        return None
    low, high = parse_value(low_text.strip()), parse_value(high_text.strip())
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in (low, high)):
        return None
    if not low < high or (log and low <= 0):
        raise NavrlError(
            f"--set {key}={text}: a range needs low < high" + (" and low > 0 on a log scale" if log else "")
        )
    integer = isinstance(low, int) and isinstance(high, int)
    return Axis(key, low=float(low), high=float(high), log=log, integer=integer)


def parse_set(item: str) -> tuple[str, Any] | Axis:
    """One ``--set`` item: ``key=value`` (a fixed setting, returned as (key, text)),
    ``key=v1,v2,...`` (an axis of values) or ``key=lo..hi`` / ``key=log:lo..hi`` (a range)."""
    from navrl.config import parse_value

    key, sep, text = item.partition("=")
    key, text = key.strip(), text.strip()
    if not sep or not key:
        raise NavrlError(f"--set '{item}' is not of the form key=value or key=v1,v2,...")
    ranged = _parse_range(key, text)
    if ranged is not None:
        return ranged
    items = split_values(text)
    if any(not part for part in items):
        what = "no values" if not text else f"an empty value in '{text}'"
        raise NavrlError(f"--set {key}=: {what}; give one value or a comma-separated list (key=v1,v2)")
    if len(items) == 1:
        return key, text
    values = tuple(parse_value(part) for part in items)
    if len({repr(v) for v in values}) != len(values):
        raise NavrlError(f"--set {key}={text}: a value appears twice")
    return Axis(key, values=values)


def parse_variant(text: str) -> Variant:
    """``'LABEL: key=value key=value'`` (the settings may be empty: ``'default:'``)."""
    from navrl.config import parse_value

    label, sep, rest = text.partition(":")
    label = label.strip()
    if not sep or not label or not all(c.isalnum() or c in "._-" for c in label):
        raise NavrlError(
            f"--variant '{text}': write 'LABEL: key=value key=value' "
            "(a label of letters, digits, '.', '_', '-')"
        )
    settings = []
    for item in rest.split():
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise NavrlError(f"--variant {label}: '{item}' is not of the form key=value")
        settings.append((key.strip(), parse_value(value.strip())))
    return Variant(label, tuple(settings))


def parse_seeds(text: str) -> tuple[int, ...]:
    """``1-5``, ``1,2,7`` or ``1-3,10``: the seeds, in order, each once (at most MAX_TRIALS)."""
    seeds: dict[int, None] = {}  # insertion-ordered, each once
    for part in split_values(text):
        first, dash, last = part.partition("-")
        try:
            low, high = (int(first), int(last)) if dash else (int(part), int(part))
        except ValueError:
            raise NavrlError(f"--seeds '{text}': write seeds as 1-5, 1,2,7 or 1-3,10") from None
        count = high - low + 1  # counted before it is expanded: 1-1000000000 would fill the memory
        if count <= MAX_TRIALS:
            seeds.update(dict.fromkeys(range(low, high + 1)))
        if count > MAX_TRIALS or len(seeds) > MAX_TRIALS:
            raise NavrlError(
                f"--seeds '{text}': more than {MAX_TRIALS:,} seeds (a sweep holds at most as many trials)"
            )
    if not seeds:
        raise NavrlError(f"--seeds '{text}': no seeds")
    if any(s < 0 for s in seeds):
        raise NavrlError(f"--seeds '{text}': seeds are non-negative")
    return tuple(seeds)


#: Metrics a trial may be scored by, besides every higher-is-better evaluation metric (``eval/K``).
TRAIN_SCORES = ("train/success_rate", "train/episode_return")


def check_metric(metric: str) -> None:
    """Refuse a ``--metric`` a sweep cannot rank by: a trial's score is its run's highest value,
    so the metric must be one where higher is better — an evaluation's success rate, return or
    SPL (``eval/K``, or ``eval/WORLD/K`` for one world of a mix), or the training episodes'."""
    from navrl.compare import METRICS

    parts = metric.split("/")
    name = parts[-1]
    if parts[0] == "eval" and len(parts) in (2, 3) and METRICS.get(name) is True:
        return
    if (
        parts[0] == "train"
        and f"train/{name}" in TRAIN_SCORES
        and (len(parts) == 2 or (len(parts) == 3 and name == "success_rate"))
    ):
        return  # (a world of a mix logs its training outcome rates, not its return)
    better = [f"eval/{k}" for k, higher in METRICS.items() if higher] + list(TRAIN_SCORES)
    why = (
        "lower is better there, and a trial is scored by its highest value"
        if METRICS.get(name) is False
        else "a trial is scored by its highest value of a metric where higher is better"
    )
    raise NavrlError(f"--metric {metric}: {why}; use one of {', '.join(better)} (or eval/WORLD/… in a mix)")


def build_spec(
    *,
    sets: Sequence[str] = (),
    variants: Sequence[str] = (),
    seeds: str = "1",
    search: str | None = None,
    samples: int | None = None,
    search_seed: int = 0,
    algo: str | None = None,
    world: str | None = None,
    steps: int | None = None,
    config_file: str | None = None,
    metric: str = DEFAULT_METRIC,
    test_episodes: int = 0,
    cpus_per_trial: int = 1,
) -> SweepSpec:
    """The spec of ``navrl sweep``'s options; a bad item is one clear error."""
    from pathlib import Path

    fixed: list[str] = []
    axes: list[Axis] = []
    options: dict[str, Any] = {}
    named = [f"{key}={value}" for key, value in (("algo", algo), ("sim.world", world)) if value]
    for item in [*named, *sets]:
        parsed = parse_set(item)
        if isinstance(parsed, Axis):
            axes.append(parsed)
        elif item in named:  # a named option with one value applies to every trial, as in navrl train
            options[parsed[0]] = parsed[1]
        else:
            fixed.append(f"{parsed[0]}={parsed[1]}")
    if steps is not None:
        options["train.steps"] = steps
    if cpus_per_trial > 1 and not any(f.startswith("train.torch_threads=") for f in fixed):
        options["train.torch_threads"] = cpus_per_trial
    check_metric(metric)
    variant_list = tuple(parse_variant(v) for v in variants)
    _check_keys_once(fixed, axes, variant_list)
    search = search or ("grid" if samples is None else "random")
    if search not in SEARCHES:
        raise NavrlError(f"--search must be one of {', '.join(SEARCHES)}, got {search!r}")
    if search == "grid":
        if samples is not None:
            raise NavrlError(
                "--samples draws points at random (--search random or optuna); a grid tries every point"
            )
        ranged = [a.key for a in axes if a.is_range]
        if ranged:
            raise NavrlError(f"--set {ranged[0]}: a range has no grid; list its values, or draw --samples N")
    elif samples is None or samples < 1:
        raise NavrlError(f"--search {search} draws --samples N points; give N ≥ 1")
    if not axes and not variant_list:
        raise NavrlError("nothing to sweep: give a --set key=v1,v2 with several values, or --variant")
    if config_file is not None:
        path = Path(config_file)
        config_file = str(path.resolve()) if path.exists() else config_file  # shipped names stay names
    spec = SweepSpec(
        options=options,
        config_file=config_file,
        fixed=tuple(fixed),
        axes=tuple(axes),
        variants=variant_list,
        seeds=parse_seeds(seeds),
        search=search,
        samples=samples,
        search_seed=search_seed,
        metric=metric,
        test_episodes=test_episodes,
    )
    total = spec.n_points * len(spec.seeds)
    if total > MAX_TRIALS:
        raise NavrlError(
            f"the sweep would hold {total:,} trials (at most {MAX_TRIALS:,}); sweep fewer values"
        )
    return spec


def _check_keys_once(fixed: Sequence[str], axes: Sequence[Axis], variants: Sequence[Variant]) -> None:
    seen: dict[str, str] = {}
    for where, keys in (
        ("a fixed --set", [f.partition("=")[0] for f in fixed]),
        ("a swept --set", [a.key for a in axes]),
    ):
        for key in keys:
            if key in seen:
                raise NavrlError(f"--set {key}: given twice ({seen[key]} and {where}); give it once")
            seen[key] = where
    for variant in variants:
        for key, _ in variant.settings:
            if key in seen:
                raise NavrlError(f"--variant {variant.label}: {key} is also {seen[key]}; set it in one place")
    if len({v.label for v in variants}) != len(variants):
        raise NavrlError("--variant: two variants have the same label")


# -- creating a sweep -----------------------------------------------------------------------


def trial_name(sweep: str, point: Mapping[str, Any], index: int, seed: int, *, axes: bool = False) -> str:
    """``SWEEP-LABEL-sSEED`` for a variant, ``SWEEP-pINDEX-sSEED`` for a point of axes, and
    ``SWEEP-LABEL-pINDEX-sSEED`` where a sweep's variants and ``axes`` multiply (a label
    alone would name several points)."""
    label = point.get("variant")
    parts = [label] if label else []
    if axes or not label:
        parts.append(f"p{index}")
    return "-".join([sweep, *parts, f"s{seed}"])


def _trial_runs(store: Store, name: str, spec: SweepSpec, points: Sequence[tuple[int, Mapping[str, Any]]]):
    """The new trials of ``points`` (index, settings), each seed's run config checked as
    ``navrl train`` checks it (the first bad one is the error, nothing is stored)."""
    from navrl.runs import checked_config, run_columns

    trials = []
    for index, point in points:
        settings = {k: v for k, v in point.items() if k != "variant"}
        for seed in spec.seeds:
            try:
                cfg = checked_config(
                    store,
                    options={**spec.options, **settings, "train.seed": seed},
                    config_file=spec.config_file,
                    overrides=spec.fixed,
                )
            except NavrlError as exc:
                described = ", ".join(f"{k}={_show(v)}" for k, v in point.items()) or "the base settings"
                raise NavrlError(f"sweep {name}, point {described}: {exc}") from None
            run = {
                **run_columns(cfg),
                "name": trial_name(name, point, index, seed, axes=bool(spec.axes)),
                "tags": (name,),
            }
            trials.append((index, seed, dict(point), run))
    return trials


def same_space(sweep: Sweep, spec: SweepSpec) -> bool:
    """Whether ``spec`` is the stored sweep's own (as the command that made it gives it again)."""

    def plain(data: Mapping[str, Any]) -> str:
        return json.dumps(data, sort_keys=True, default=list)

    return plain(sweep.spec) == plain(spec.to_dict())


def check_sweep(name: str, spec: SweepSpec) -> None:
    """Refuse (NavrlError) a sweep name or a trial's settings that :func:`create_sweep` would
    refuse, without a store: what can be checked before one is opened, or made."""
    _check_name(name)
    if spec.search == "optuna":
        _require_optuna()
        points = list(_optuna_examples(spec))
    else:
        points = spec.grid_points() if spec.search == "grid" else spec.random_points()
    _trial_runs(None, name, spec, list(enumerate(points)))


def create_sweep(store: Store, name: str, spec: SweepSpec) -> Sweep:
    """Store sweep ``name`` with the runs of its trials (a grid's or random search's every point;
    an optuna search's points are asked as the sweep runs). Refused, with nothing stored, when
    a trial's config is refused, a trial's run name is taken, or the name is a command's."""
    _check_name(name)
    if spec.search == "optuna":
        _require_optuna()
        # Check the base settings now: an optuna sweep's first points are asked only once it runs.
        _trial_runs(store, name, spec, list(enumerate(_optuna_examples(spec))))
        points = []
    else:
        points = spec.grid_points() if spec.search == "grid" else spec.random_points()
    trials = _trial_runs(store, name, spec, list(enumerate(points)))
    taken = {r.name for r in store.list_runs()} & {run["name"] for *_, run in trials}
    if taken:
        raise NavrlError(
            f"the store already has a run named {sorted(taken)[0]}: sweep {name!r} would name a trial so; "
            "choose another sweep name"
        )
    return store.create_sweep(name, spec.to_dict(), trials)


def _check_name(name: str) -> None:
    from navrl.store.sweeps import check_sweep_name

    check_sweep_name(name)
    if name in RESERVED_NAMES:
        raise NavrlError(f"'{name}' is a command of navrl sweep; name the sweep otherwise")


def _require_optuna() -> None:
    try:
        import optuna  # noqa: F401
    except ImportError:
        raise NavrlError("--search optuna needs Optuna: pip install 'navrl[sweep]'") from None


def _optuna_examples(spec: SweepSpec) -> list[dict[str, Any]]:
    """Points an optuna search may ask for, to check before storing it: each variant, each
    axis at its first value (a range at its ends)."""
    low = [
        (a.key, a.values[0] if not a.is_range else (round(a.low) if a.integer else a.low)) for a in spec.axes
    ]
    high = [
        (a.key, a.values[-1] if not a.is_range else (round(a.high) if a.integer else a.high))
        for a in spec.axes
    ]
    return [_point(variant, pairs) for variant in (spec.variants or (None,)) for pairs in (low, high)]


# -- scores and progress --------------------------------------------------------------------


def trial_state(trial: SweepTrial) -> str:
    """pending, running, interrupted (will resume), finished, failed, or missing (run deleted)."""
    run = trial.run
    if run is None:
        return "missing"
    if run.status == "created":
        return "failed" if trial.error else "pending"
    if run.status == "running":
        return "running" if run.owner_alive() else "interrupted"
    return run.status


@dataclass(frozen=True)
class PointSummary:
    """One point of a sweep over its seeds."""

    index: int
    settings: dict[str, Any]
    states: tuple[str, ...]
    scores: tuple[float, ...]
    """Each scored seed's best value of the sweep's metric."""
    test: tuple[float, ...]
    """Each tested seed's test success rate (``navrl eval``), when the sweep runs tests."""

    @property
    def score(self) -> float | None:
        return sum(self.scores) / len(self.scores) if self.scores else None

    def describe(self) -> str:
        label = self.settings.get("variant")
        pairs = ", ".join(f"{k}={_show(v)}" for k, v in self.settings.items() if k != "variant")
        return f"{label}: {pairs}" if label and pairs else (label or pairs or "base")


def trial_scores(store: Store, run: Run, metric: str) -> tuple[float | None, float | None]:
    """(the best value of ``metric`` in ``run``, its latest test success rate), None where absent."""
    from navrl.compare import is_test

    series = store.metric_history(run.id, metric)
    tested = [e for e in store.list_evaluations(run.id) if is_test(e)]
    return (max(series.values) if series.values else None, tested[-1].success_rate if tested else None)


def summarize(
    store: Store, sweep: Sweep, *, finished_only: bool = False, cache: dict | None = None
) -> list[PointSummary]:
    """Each point with its trials' states and scores, in point order. ``finished_only`` scores
    only finished trials, whose scores ``cache`` keeps (a live display asks every second)."""
    spec = SweepSpec.from_dict(sweep.spec)
    points: dict[int, list[SweepTrial]] = {}
    for trial in sweep.trials:
        points.setdefault(trial.point, []).append(trial)
    summaries = []
    for index, trials in sorted(points.items()):
        scores, tests = [], []
        for trial in trials:
            if trial.run is None or (finished_only and trial.run.status != "finished"):
                continue
            key = (trial.run.id, trial.run.finished_at)
            found = None if cache is None else cache.get(key)
            if found is None:
                found = trial_scores(store, trial.run, spec.metric)
                if cache is not None:
                    cache[key] = found
            score, test = found
            if score is not None:
                scores.append(score)
            if test is not None:
                tests.append(test)
        summaries.append(
            PointSummary(
                index,
                dict(trials[0].settings),
                tuple(trial_state(t) for t in trials),
                tuple(scores),
                tuple(tests),
            )
        )
    return summaries


def best_point(summaries: Sequence[PointSummary]) -> PointSummary | None:
    """The point with the highest mean score over the seeds that finished (all its seeds done)."""
    done = [p for p in summaries if p.score is not None and all(s == "finished" for s in p.states)]
    return max(done, key=lambda p: p.score, default=None)


# -- running a sweep on Ray -----------------------------------------------------------------


def run_trial(
    store_url: str, sweep: str, point: int, seed: int, run_id: int, cores: Sequence[int], test_episodes: int
) -> dict[str, Any]:
    """One trial, in a Ray worker: train (or resume) run ``run_id`` to its planned steps, then
    its test evaluation when the sweep asks for one. Returns {"ok": bool, "error": str | None}."""
    if cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cores)
    with Store.open(store_url, wait_for_server_s=OUTAGE_S) as store:  # a server restarting: wait
        store.record_trial_attempt(sweep, point, seed)
        try:
            if not _train_trial(store, run_id, test_episodes, SweepStop(store, sweep)):
                return {"ok": False, "error": "interrupted", "interrupted": True}
        except NavrlError as exc:
            message = first_line(exc) or type(exc).__name__
            with suppress(StoreError):  # the store is what failed; the driver reports the error
                store.record_trial_attempt(sweep, point, seed, error=message)
            return {"ok": False, "error": message}
    return {"ok": True, "error": None}


class SweepStop:
    """The stop flag of a trial: set once the sweep's driver asks its trials to stop (Ctrl-C),
    read from the store at most every ``every_s`` (the training loop asks at every step). A
    Ray worker's signals are Ray's, so the request comes through the store, which every
    worker of a cluster reaches."""

    def __init__(self, store: Store, sweep: str, every_s: float = STOP_POLL_S):
        self.store, self.sweep, self.every_s = store, sweep, every_s
        self.signal: int | None = None
        self._next = time.monotonic() + every_s

    def __bool__(self) -> bool:
        if self.signal is None and time.monotonic() >= self._next:
            self._next = time.monotonic() + self.every_s
            with suppress(StoreError):  # the store out of reach: the trial's next write says so
                if self.store.sweep_stop_requested(self.sweep):
                    self.signal = signal.SIGINT
        return self.signal is not None


def _train_trial(store: Store, run_id: int, test_episodes: int, stop: SweepStop) -> bool:
    """Train and test one trial's run; False when the sweep was stopped (checkpointed, interrupted)."""
    from navrl.compare import is_test
    from navrl.runs import start_training, train
    from navrl.store import LEASE_TIMEOUT_S, RunOwnedError

    run = store.get_run(run_id)
    if run.status != "finished" or run.steps_done < run.steps_planned:
        # A worker lost with its host holds the run's lease until the lease lapses; wait for it.
        deadline = time.monotonic() + LEASE_TIMEOUT_S + 60
        while True:
            try:
                trainer = start_training(store, run, resume=run.status != "created")
                break
            except RunOwnedError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(10)
                run = store.get_run(run_id)
        result = train(trainer, stop)  # stopped as Ctrl-C stops `navrl train`: checkpointed
        if result.status == "interrupted":
            return False
    if test_episodes and not any(is_test(e) for e in store.list_evaluations(run_id)):
        from navrl.evaluate import evaluate_checkpoint

        evaluate_checkpoint(store, run_id, which="best", episodes=test_episodes)
    return True


def _ray():
    try:
        import ray
    except ImportError:
        raise NavrlError(
            "navrl sweep runs trials on Ray, which is not installed: pip install 'navrl[sweep]'"
        ) from None
    return ray


def _check_address(address: str) -> None:
    """Fail at once, in one line, when a Ray address does not answer (Ray itself waits long)."""
    if address == "auto":
        return
    host_port = address.removeprefix("ray://").rsplit("/", 1)[0]
    host, sep, port = host_port.rpartition(":")
    if not sep or not port.isdigit():
        raise NavrlError(f"--address {address}: write auto, HOST:PORT or ray://HOST:PORT")
    try:
        speaks = _speaks_grpc(host or "127.0.0.1", int(port))
    except OSError as exc:
        raise NavrlError(
            f"--address {address}: no Ray cluster answers there ({exc.strerror or exc}); start one "
            "(`ray start --head`) or leave --address out to run on a local Ray"
        ) from None
    if not speaks and not _ray_tls():  # Ray would try to join it for minutes
        raise NavrlError(
            f"--address {address}: something answers there, but not Ray (a Ray head's port speaks "
            "gRPC; `ray status` on the head prints its address)"
        )


#: HTTP/2's client preface and an empty SETTINGS frame: a gRPC server answers with its SETTINGS.
_HTTP2_HELLO = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _ray_tls() -> bool:
    """Whether Ray talks TLS here (``RAY_USE_TLS``): its ports then answer no plaintext greeting."""
    return os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true", "yes")


def _speaks_grpc(host: str, port: int) -> bool:
    """Whether the server at host:port answers HTTP/2's preface with a SETTINGS frame, as the
    gRPC servers of a Ray head (GCS, Ray client) do; OSError when nothing listens there."""
    with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S) as connection:
        connection.sendall(_HTTP2_HELLO)
        reply = b""
        try:
            while len(reply) < 9:
                chunk = connection.recv(9 - len(reply))
                if not chunk:
                    break
                reply += chunk
        except (TimeoutError, ConnectionResetError):
            pass
    return len(reply) == 9 and reply[3] == 0x04  # frame header: length (3 bytes), type 4 = SETTINGS


def check_ray(address: str | None) -> None:
    """Ray is installed and, when given, the cluster at ``address`` answers (one-line errors),
    so that a sweep is not stored only to find it cannot run."""
    _ray()
    if address is not None:
        _check_address(address)


def start_ray(address: str | None, workers: int, cpus_per_trial: int) -> None:
    """Join the Ray cluster at ``address``, or start a local one with the CPUs ``workers``
    trials need (its dashboard off, its logs kept out of this terminal)."""
    import logging

    ray = _ray()
    if ray.is_initialized():
        return
    import warnings

    common = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR}
    if address is not None:
        _check_address(address)
    try:
        with warnings.catch_warnings():  # Ray warns on stderr before it raises; the error says it
            warnings.simplefilter("ignore")
            if address is None:
                # address="local": a new Ray of this command's own, even where `ray start` runs one.
                ray.init(
                    address="local",
                    num_cpus=workers * cpus_per_trial,
                    object_store_memory=256 * 1024 * 1024,
                    **common,
                )
            else:
                ray.init(address=address, **common)
    except Exception as exc:  # ConnectionError, a timeout, a version mismatch: Ray's own types vary
        first = first_line(exc) or type(exc).__name__
        where = (
            "cannot start a local Ray"
            if address is None
            else f"--address {address}: cannot join the Ray cluster"
        )
        raise NavrlError(f"{where} ({first})") from None


#: A local Ray runs at most this many trials per core at once (each holds a few hundred MB).
MAX_TRIALS_PER_CORE = 4


def check_workers(address: str | None, workers: int | None, cpus_per_trial: int) -> None:
    """Refuse, before anything starts, more than a local Ray on this machine can hold: a trial
    on more cores than the machine has, or more than MAX_TRIALS_PER_CORE trials a core (a
    cluster, at ``address``, is Ray's to schedule)."""
    if address is not None:
        return
    cores = len(local_cores())
    if cpus_per_trial > cores:
        raise NavrlError(f"--cpus-per-trial {cpus_per_trial}: this machine has {cores} cores for navrl")
    if workers is not None and workers * cpus_per_trial > MAX_TRIALS_PER_CORE * cores:
        raise NavrlError(
            f"--workers {workers}: a local Ray on {cores} cores runs at most "
            f"{MAX_TRIALS_PER_CORE * cores // cpus_per_trial} trials at once (each holds a few hundred MB); "
            "give fewer, or run on a cluster with --address"
        )


def local_cores() -> list[int]:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def local_slots(workers: int, cpus_per_trial: int) -> list[tuple[int, ...]]:
    """The cores of each of ``workers`` slots on this machine (a trial runs pinned to its slot's)."""
    cores = local_cores()
    return [
        tuple(cores[(k * cpus_per_trial + j) % len(cores)] for j in range(cpus_per_trial))
        for k in range(workers)
    ]


@dataclass
class SweepRun:
    """What :func:`run_sweep` did."""

    sweep: Sweep
    failed: list[tuple[str, str]] = field(default_factory=list)
    """(trial run name, why) of each trial that failed this time."""
    wall_s: float = 0.0


def run_sweep(
    store: Store,
    name: str,
    *,
    workers: int,
    cpus_per_trial: int = 1,
    address: str | None = None,
    retry_failed: bool = False,
    on_progress: Callable[[Sweep], None] | None = None,
    poll_s: float = 0.5,
) -> SweepRun:
    """Run sweep ``name``'s unfinished trials on Ray, ``workers`` at a time, until every trial
    has finished or failed (failed ones are tried again only with ``retry_failed``)."""
    start = time.perf_counter()
    store.claim_sweep_driver(name)  # one driver a sweep: a second one is refused, naming this one
    try:
        sweep = store.get_sweep(name)
        spec = SweepSpec.from_dict(sweep.spec)
        sweep = _remake_missing(store, sweep, spec)
        queue = [t for t in sweep.trials if _wants_work(store, t, spec, retry_failed)]
        asked = len({t.point for t in sweep.trials})
        if not queue and (spec.search != "optuna" or asked >= (spec.samples or 0)):
            return SweepRun(sweep, [], time.perf_counter() - start)  # nothing to do: no Ray to start
        return _drive(store, name, spec, queue, workers, cpus_per_trial, address, on_progress, poll_s, start)
    finally:
        with suppress(StoreError):  # the store out of reach: the lease lapses by itself
            store.release_sweep_driver(name)


def _drive(
    store: Store,
    name: str,
    spec: SweepSpec,
    queue: list[SweepTrial],
    workers: int,
    cpus_per_trial: int,
    address: str | None,
    on_progress: Callable[[Sweep], None] | None,
    poll_s: float,
    start: float,
) -> SweepRun:
    """:func:`run_sweep` once this process drives the sweep: its trials on Ray, the lease renewed."""
    store.request_sweep_stop(name, False)  # a stop asked of an earlier `navrl sweep NAME` is over
    start_ray(address, workers, cpus_per_trial)
    ray = _ray()
    task = ray.remote(run_trial).options(
        num_cpus=cpus_per_trial, max_retries=WORKER_RETRIES, retry_exceptions=False
    )
    free = local_slots(workers, cpus_per_trial) if address is None else [() for _ in range(workers)]
    searcher = _Searcher(store, name, spec) if spec.search == "optuna" else None
    running: dict[Any, tuple[SweepTrial, tuple[int, ...]]] = {}
    failed: list[tuple[str, str]] = []
    renewed = time.monotonic()
    try:
        with _signals_as_flag() as stop:
            while True:
                if stop:  # Ctrl-C, SIGTERM or SIGHUP, seen between Ray calls: Ray's waits may swallow them
                    raise KeyboardInterrupt
                if time.monotonic() - renewed > LEASE_RENEW_S:
                    store.renew_sweep_driver(name)
                    renewed = time.monotonic()
                if searcher is not None and not queue and len(running) < workers:
                    queue = searcher.next_trials(store.get_sweep(name))
                while queue and free:
                    trial = queue.pop(0)
                    cores = free.pop(0)
                    ref = task.remote(
                        store.url, name, trial.point, trial.seed, trial.run.id, cores, spec.test_episodes
                    )
                    running[ref] = (trial, cores)
                if not running:
                    break
                done, _ = ray.wait(list(running), num_returns=1, timeout=poll_s)
                for ref in done:
                    trial, cores = running.pop(ref)
                    free.append(cores)
                    outcome = _outcome(ray, ref)
                    if not outcome["ok"] and not outcome.get("interrupted"):
                        failed.append((trial.run.name, outcome["error"]))
                        if outcome.get("crashed"):  # the task could not say so itself
                            store.record_trial_attempt(name, trial.point, trial.seed, error=outcome["error"])
                if on_progress is not None:
                    on_progress(store.get_sweep(name))
    except BaseException as exc:  # the signals' handlers are back: a second Ctrl-C kills the trials at once
        if running:
            # Taken over (this driver's lease lapsed): its own tasks go, the sweep's stop request
            # would stop the new driver's trials too.
            _stop_trials(ray, store, name, running, ask=not isinstance(exc, SweepDrivenError))
        raise
    return SweepRun(store.get_sweep(name), failed, time.perf_counter() - start)


@contextmanager
def _signals_as_flag() -> Iterator[StopFlag]:
    """Inside, Ctrl-C, SIGTERM and SIGHUP set the flag instead of interrupting whatever runs
    (in the main thread; elsewhere signals are not ours and the flag stays down)."""
    if threading.current_thread() is not threading.main_thread():
        yield StopFlag()
        return
    with stop_on_signals() as flag:
        yield flag


def _stop_trials(ray, store: Store, name: str, running: Mapping[Any, Any], *, ask: bool = True) -> None:
    """Stop the running trials as Ctrl-C stops `navrl train`: ask them through the store
    (:class:`SweepStop`), give them up to ``STOP_WAIT_S`` to checkpoint and stop (their runs
    become `interrupted`); then — another Ctrl-C, or the store unreachable — Ray kills what is
    left, whose runs resume from their last checkpoints. Without ``ask``, Ray kills them now."""
    left = list(running)
    try:
        if ask:
            store.request_sweep_stop(name)
            _, left = ray.wait(left, num_returns=len(left), timeout=STOP_WAIT_S)
    except BaseException:  # a second Ctrl-C, or the store gone: kill them now
        pass
    for ref in left:  # only tasks still running: cancelling a finished one trips a check inside Ray
        with suppress(Exception):
            ray.cancel(ref, force=True)


def _outcome(ray, ref) -> dict[str, Any]:
    try:
        return ray.get(ref)
    except ray.exceptions.RayError as exc:  # its worker died WORKER_RETRIES + 1 times, or the task raised
        first = first_line(exc) or type(exc).__name__
        return {"ok": False, "error": f"the trial's worker failed: {first}", "crashed": True}


def _wants_work(store: Store, trial: SweepTrial, spec: SweepSpec, retry_failed: bool) -> bool:
    state = trial_state(trial)
    if state == "failed":
        return retry_failed
    if state == "finished":  # its test evaluation may be missing (the worker died after training)
        from navrl.compare import is_test

        return bool(spec.test_episodes) and not any(is_test(e) for e in store.list_evaluations(trial.run.id))
    return state != "running"  # pending, interrupted (resumes); a live owner elsewhere is left to it


def _remake_missing(store: Store, sweep: Sweep, spec: SweepSpec) -> Sweep:
    """The runs of trials that were deleted, made again (the same point and seed)."""
    from dataclasses import replace

    missing = [t for t in sweep.trials if t.run is None]
    trials = []
    for point in sorted({t.point for t in missing}):
        seeds = tuple(t.seed for t in missing if t.point == point)
        settings = next(t.settings for t in missing if t.point == point)
        trials += _trial_runs(store, sweep.name, replace(spec, seeds=seeds), [(point, settings)])
    return store.add_sweep_trials(sweep.name, trials) if trials else sweep


class _Searcher:
    """Optuna's sampler, asked for the sweep's next point once a worker is free and told every
    finished point's score (the mean over its seeds), again from the store when a sweep continues."""

    def __init__(self, store: Store, name: str, spec: SweepSpec):
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.store, self.name, self.spec = store, name, spec
        self.study = optuna.create_study(
            direction="maximize", sampler=optuna.samplers.TPESampler(seed=spec.search_seed)
        )
        self.distributions = self._distributions()
        self.told: set[int] = set()  # points whose score the sampler knows
        self.open: dict[int, Any] = {}  # point -> the optuna trial this process asked for it

    def _distributions(self) -> dict[str, Any]:
        from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

        out: dict[str, Any] = {}
        if self.spec.variants:
            out["variant"] = CategoricalDistribution([v.label for v in self.spec.variants])
        for axis in self.spec.axes:
            if not axis.is_range:
                out[axis.key] = CategoricalDistribution([json.dumps(v) for v in axis.values])
            elif axis.integer:
                out[axis.key] = IntDistribution(round(axis.low), round(axis.high), log=axis.log)
            else:
                out[axis.key] = FloatDistribution(axis.low, axis.high, log=axis.log)
        return out

    def _params(self, settings: Mapping[str, Any]) -> dict[str, Any]:
        """A stored point as the sampler's parameters (a listed value by its JSON text)."""
        listed = {a.key for a in self.spec.axes if not a.is_range}
        return {
            key: json.dumps(settings.get(key)) if key in listed else settings.get(key)
            for key in self.distributions
        }

    def _point(self, params: Mapping[str, Any]) -> dict[str, Any]:
        variant = next((v for v in self.spec.variants if v.label == params.get("variant")), None)
        pairs = []
        for axis in self.spec.axes:
            value = params[axis.key]
            if not axis.is_range:
                value = json.loads(value)
            pairs.append((axis.key, value))
        return _point(variant, pairs)

    def next_trials(self, sweep: Sweep) -> list[SweepTrial]:
        """Tell the sampler the points that finished since it was last asked, then ask it for
        the next point (its trials, one per seed, stored); [] once ``samples`` points were asked."""
        import optuna

        for summary in summarize(self.store, sweep):
            if summary.index in self.told or any(s not in ("finished", "failed") for s in summary.states):
                continue
            self.told.add(summary.index)
            state = (
                optuna.trial.TrialState.COMPLETE
                if summary.score is not None
                else optuna.trial.TrialState.FAIL
            )
            value = summary.score
            asked = self.open.pop(summary.index, None)
            if asked is not None:  # asked by this process
                self.study.tell(asked, value, state=state)
            else:  # asked before the sweep was interrupted: the sampler learns it as a finished trial
                self.study.add_trial(
                    optuna.trial.create_trial(
                        params=self._params(summary.settings),
                        distributions=self.distributions,
                        value=value,
                        state=state,
                    )
                )
        points = {t.point for t in sweep.trials}
        if len(points) >= (self.spec.samples or 0):
            return []
        asked = self.study.ask(self.distributions)
        index = max(points, default=-1) + 1
        self.open[index] = asked
        new = _trial_runs(self.store, self.name, self.spec, [(index, self._point(asked.params))])
        updated = self.store.add_sweep_trials(self.name, new)
        return [t for t in updated.trials if t.point == index]
