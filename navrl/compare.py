"""Runs side by side: which config is better, with numbers that survive seed noise.

:func:`compare` picks runs (by id/name and ``--where`` filters), scores each by one metric
of one of its evaluations, groups the runs (default: identical config but the seed) and
aggregates each group across seeds with the statistics of :mod:`navrl.stats`: IQM with a
95% stratified-bootstrap interval, mean ± standard error, and P(A better than B) for every
pair of groups. It warns where the scores are not comparable: different evaluation
protocols, navrl versions, training lengths, unfinished runs.

Which evaluation scores a run (``source``):

- ``test``: its latest `navrl eval` in its own world (test episodes, never used in training);
- ``final``: the last periodic evaluation during training (validation episodes);
- ``best``: the best periodic evaluation (the one that picked the best checkpoint, so an
  optimistic figure);
- ``auto`` (default): ``test`` when every run has one, else ``final``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from navrl.config import ALGORITHM_ACTIONS, TASK_SECTIONS, flatten, parse_value
from navrl.errors import NavrlError
from navrl.evaluate import EVAL_SEED_OFFSET, VALIDATION_SEED_OFFSET
from navrl.stats import Improvement, bootstrap_ci, iqm, mean_se, probability_of_improvement
from navrl.store import Evaluation, MetricSeries, Run, Store

METRICS: dict[str, bool | None] = {
    "success_rate": True,
    "collision_rate": False,
    "timeout_rate": False,
    "mean_return": True,
    "spl": True,
    "mean_steps": None,
    "mean_path_length_m": None,
}
"""Evaluation metrics a comparison can rank by, and whether higher is better (None: neither —
fewer steps or a shorter path also come from crashing early)."""
SOURCES = ("auto", "test", "final", "best")
RUN_KEYS = ("status", "name", "tag", "world", "seed", "sweep")
"""Filter keys besides the settings (the dotted keys of `navrl config keys`): a run's status,
name, a tag, short forms of sim.world and train.seed, and the sweep whose trial it is."""
SEED_KEY = "train.seed"
WORKING_SUCCESS = 0.9
"""A run has a working controller from its first periodic evaluation at this success or better."""
MAX_PAIR_GROUPS = 20
"""P(A better than B) is computed for every pair of up to this many groups (190 pairs)."""


def run_settings(run: Run) -> dict[str, Any]:
    """A run's settings as dotted keys, without the sections of the algorithms and the task it
    does not use (a TD3 run's ``dqn.*`` keys, a swing-up's ``sim.*``: defaults nobody chose,
    they neither match nor differ)."""
    env = run.config.get("env", "nav")
    other_tasks = [s for e, sections in TASK_SECTIONS.items() if e != env for s in sections]
    unused = tuple(f"{name}." for name in (*ALGORITHM_ACTIONS, *other_tasks) if name != run.algo)
    return with_derived({k: v for k, v in flatten(run.config).items() if not k.startswith(unused)})


FINE_TUNED_KEY = "init.fine_tuned"
"""A setting every run has for grouping: whether it started from another run's weights
(``init.run`` names which; seed-matched sources differ, so compare groups by this instead)."""


def with_derived(flat: dict[str, Any]) -> dict[str, Any]:
    """Flat settings (dotted keys) with the settings derived from them (FINE_TUNED_KEY)."""
    return {**flat, FINE_TUNED_KEY: flat.get("init.run") is not None}


@dataclass(frozen=True)
class RunScore:
    """One run in a comparison: its evaluations, training speed and score."""

    run: Run
    group: str
    score: float
    scored_by: Evaluation
    final: Evaluation | None
    best: Evaluation | None
    test: Evaluation | None
    wall_s: float | None
    curve: MetricSeries
    working_s: float | None = None
    """Training wall time until its first periodic evaluation at WORKING_SUCCESS or better
    (None: none got there)."""

    @property
    def sps(self) -> float | None:
        return self.run.steps_done / self.wall_s if self.wall_s else None

    @property
    def mean_abs_force_n(self) -> float | None:
        """The scoring evaluation's mean |force| (swing-up runs; None elsewhere)."""
        value = self.scored_by.task_metrics.get("mean_abs_force_n")
        return None if value is None else float(value)


@dataclass(frozen=True)
class Group:
    """Runs with the same settings (but the seed), aggregated across seeds."""

    label: str
    settings: dict[str, Any]
    runs: list[RunScore]
    iqm: float = field(init=False)
    iqm_ci: tuple[float, float] | None = field(init=False)
    """None for a group of one run (there is nothing to resample)."""
    mean: float = field(init=False)
    se: float = field(init=False)

    @property
    def working_s(self) -> tuple[float | None, int]:
        """(median training wall time to a working controller over the runs that got one, how
        many did)."""
        times = sorted(r.working_s for r in self.runs if r.working_s is not None)
        return (float(statistics.median(times)) if times else None, len(times))

    @property
    def mean_abs_force_n(self) -> float | None:
        """Mean over the runs of their scoring evaluation's mean |force| (None: not a swing-up)."""
        forces = [r.mean_abs_force_n for r in self.runs if r.mean_abs_force_n is not None]
        return float(sum(forces) / len(forces)) if forces else None

    def __post_init__(self) -> None:
        scores = [r.score for r in self.runs]
        tasks = [r.scored_by.world for r in self.runs]
        object.__setattr__(self, "iqm", iqm(scores))
        object.__setattr__(self, "iqm_ci", bootstrap_ci(scores, tasks=tasks) if len(scores) > 1 else None)
        mean, se = mean_se(scores)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "se", se)


@dataclass(frozen=True)
class Pair:
    """P(a better than b) between two groups; None when they share no world."""

    a: str
    b: str
    improvement: Improvement | None

    @property
    def ci(self) -> tuple[float, float] | None:
        return None if self.improvement is None else self.improvement.ci


@dataclass(frozen=True)
class Comparison:
    metric: str
    higher_is_better: bool | None
    source: str
    runs: list[RunScore]
    differing: list[str]
    """Setting keys whose values differ between the runs (the seed excluded)."""
    groups: list[Group]
    pairs: list[Pair]
    warnings: list[str]

    def to_dict(self) -> dict[str, Any]:
        def evaluation(e: Evaluation | None) -> dict[str, Any] | None:
            if e is None:
                return None
            keys = ("step", "world", "episodes", "eval_seed", "deterministic", "success_rate")
            keys += (
                "collision_rate",
                "timeout_rate",
                "mean_return",
                "mean_steps",
                "mean_path_length_m",
                "spl",
            )
            return {**{k: getattr(e, k) for k in keys}, "task_metrics": e.task_metrics}

        return {
            "metric": self.metric,
            "higher_is_better": self.higher_is_better,
            "source": self.source,
            "differing_settings": self.differing,
            "runs": [
                {
                    "id": r.run.id,
                    "name": r.run.name,
                    "group": r.group,
                    "algo": r.run.algo,
                    "world": r.run.world,
                    "seed": r.run.seed,
                    "status": r.run.status,
                    "steps": r.run.steps_done,
                    "wall_s": r.wall_s,
                    "sps": r.sps,
                    "working_s": r.working_s,
                    "mean_abs_force_n": r.mean_abs_force_n,
                    "score": r.score,
                    "settings": {k: run_settings(r.run).get(k) for k in self.differing},
                    "final": evaluation(r.final),
                    "best": evaluation(r.best),
                    "test": evaluation(r.test),
                }
                for r in self.runs
            ],
            "groups": [
                {
                    "label": g.label,
                    "settings": g.settings,
                    "runs": [r.run.id for r in g.runs],
                    "n": len(g.runs),
                    "iqm": g.iqm,
                    "iqm_ci95": None if g.iqm_ci is None else list(g.iqm_ci),
                    "mean": g.mean,
                    "se": None if math.isnan(g.se) else g.se,
                    "working_s_median": g.working_s[0],
                    "working_runs": g.working_s[1],
                    "mean_abs_force_n": g.mean_abs_force_n,
                }
                for g in self.groups
            ],
            "pairs": [
                {
                    "a": p.a,
                    "b": p.b,
                    "p_a_better": None if p.improvement is None else p.improvement.probability,
                    "ci95": None if p.ci is None else list(p.ci),
                    "mann_whitney_p": None if p.improvement is None else p.improvement.p_value,
                }
                for p in self.pairs
            ],
            "warnings": self.warnings,
        }


def group_ids(comparison: Comparison) -> dict[str, str]:
    """Short names of the groups, in order: G1, G2, ... (the plot uses them too)."""
    return {g.label: f"G{i + 1}" for i, g in enumerate(comparison.groups)}


@dataclass(frozen=True)
class Filter:
    key: str
    value: Any
    negate: bool

    def matches(self, run: Run, sweep_runs: Mapping[str, set[int]] | None = None) -> bool:
        if self.key == "sweep":
            found = run.id in (sweep_runs or {}).get(str(self.value), set())
        elif self.key == "tag":
            found = any(_equal(t, self.value) for t in run.tags)
        else:
            found = _equal(self.stored(run), self.value)
        return found != self.negate

    def stored(self, run: Run) -> Any:
        """The run's value of this filter's key (a column or a setting; _ABSENT: none)."""
        return getattr(run, self.key) if self.key in RUN_KEYS else run_settings(run).get(self.key, _ABSENT)

    def mistyped(self, runs: Sequence[Run]) -> str | None:
        """Why no run can match: a word where every run holds a number (``seed=abc``)."""
        if (
            self.key in ("sweep", "tag")
            or not isinstance(self.value, str)
            or self.value.lower() in _NONE_WORDS
        ):
            return None
        held = [v for v in (self.stored(r) for r in runs) if v is not _ABSENT]
        if held and all(isinstance(v, int | float) and not isinstance(v, bool) for v in held):
            return f"{self.key} holds numbers (e.g. {held[0]}), not the word {self.value!r}"
        return None


_ABSENT = object()
"""A setting the run does not have (the other algorithm's section)."""
_NONE_WORDS = ("none", "null")


def _equal(stored: Any, wanted: Any) -> bool:
    """``--where`` values are TOML literals or bare words: 3e-4 matches 0.0003, soft matches
    'soft', none (or null) matches an unset optional setting."""
    if stored is _ABSENT:
        return False
    if stored is None or (isinstance(wanted, str) and wanted.lower() in _NONE_WORDS):
        return stored is None and isinstance(wanted, str) and wanted.lower() in _NONE_WORDS
    if isinstance(stored, bool) or isinstance(wanted, bool):
        return stored is wanted
    if isinstance(stored, int | float) and isinstance(wanted, int | float):
        return math.isclose(stored, wanted, rel_tol=1e-12, abs_tol=0.0)
    return stored == wanted or str(stored) == str(wanted)


def _unknown_key(option: str, key: str, known: Sequence[str]) -> NavrlError:
    """``--where: unknown key 'x' (did you mean 'y'?)``, for an option naming a setting."""
    close = difflib.get_close_matches(key, list(known), n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else " (see navrl config keys)"
    return NavrlError(f"{option}: unknown key '{key}'{hint}")


def parse_filters(items: Iterable[str], known_keys: Iterable[str]) -> list[Filter]:
    """``key=value`` / ``key!=value`` strings; keys are settings or :data:`RUN_KEYS`."""
    known = sorted(set(known_keys) | set(RUN_KEYS))
    filters = []
    for item in items:
        negate = "!=" in item
        key, sep, text = item.partition("!=" if negate else "=")
        key = key.strip()
        if not sep or not key:
            raise NavrlError(f"--where '{item}' is not of the form key=value or key!=value")
        if key not in known:
            raise _unknown_key("--where", key, known)
        filters.append(Filter(key, parse_value(text.strip()), negate))
    return filters


def select_runs(
    store: Store, refs: Sequence[str], where: Sequence[str], *, purpose: str = "compare"
) -> list[Run]:
    """Runs named in ``refs`` (all runs when none), kept where every ``--where`` filter holds;
    none is an error ("nothing to ``purpose``")."""
    runs = [store.get_run(ref) for ref in dict.fromkeys(refs)] if refs else store.list_runs()
    if refs:
        runs = list({r.id: r for r in runs}.values())  # an id and a name of the same run
    keys = {k for r in runs for k in flatten(r.config)}
    filters = parse_filters(where, keys)
    sweep_runs = {  # an unknown sweep is an error naming the sweeps there are
        str(f.value): {t.run.id for t in store.get_sweep(str(f.value)).trials if t.run is not None}
        for f in filters
        if f.key == "sweep"
    }
    chosen = [r for r in runs if all(f.matches(r, sweep_runs) for f in filters)]
    if not chosen:
        what = "the store has no runs" if not runs else "no run matches " + " and ".join(where)
        why = [reason for f in filters if (reason := f.mistyped(runs)) is not None]
        raise NavrlError(f"nothing to {purpose}: {what}" + "".join(f"; {reason}" for reason in why))
    return chosen


# -- scoring ------------------------------------------------------------------------------


def is_validation(e: Evaluation) -> bool:
    """Whether ``e`` ran on validation episodes: a periodic evaluation during training."""
    return e.eval_seed >= VALIDATION_SEED_OFFSET


def is_test(e: Evaluation) -> bool:
    """Whether ``e`` ran on test episodes (`navrl eval`) rather than validation episodes,
    under the run's own settings (not a perturbation of `navrl eval --robustness`)."""
    return EVAL_SEED_OFFSET <= e.eval_seed < VALIDATION_SEED_OFFSET and e.conditions is None


def _wall_s(series: MetricSeries) -> float | None:
    """Training wall time: the sum of ``time/wall_s``, the seconds of each logging window
    (evaluations and checkpoints included; process start-up and time between sessions not)."""
    return float(sum(series.values)) if series.values else None


def _working_s(wall: MetricSeries, success: MetricSeries, after: float = -1) -> float | None:
    """The training wall time (the ``time/wall_s`` windows, from the start) up to the first
    periodic evaluation after step ``after`` whose success rate is at least
    :data:`WORKING_SUCCESS` (a curriculum run's earlier stages validate other tasks)."""
    step = next(
        (s for s, v in zip(success.steps, success.values, strict=True) if s > after and v >= WORKING_SUCCESS),
        None,
    )
    if step is None:
        return None
    return float(sum(v for s, v in zip(wall.steps, wall.values, strict=True) if s <= step))


def _before_last_stage(store: Store, run: Run) -> float:
    """The last step a curriculum run logged in an earlier stage than its last (its periodic
    evaluations up to there validate other tasks, even in the same world); -1 without a
    curriculum, infinity when the run never reached its last stage."""
    stages = len((run.config.get("train") or {}).get("curriculum") or ())
    if stages < 2:
        return -1
    series = store.metric_history(run.id, "curriculum/stage")
    earlier = [step for step, stage in zip(series.steps, series.values, strict=True) if stage < stages]
    if series.values and max(series.values) < stages:
        return math.inf
    return max(earlier, default=-1)


def _score_run(store: Store, run: Run, metric: str) -> dict[str, Any]:
    evaluations = store.list_evaluations(run.id)
    periodic = [e for e in evaluations if is_validation(e)]
    # The world's name as evaluations store it (a run made from a world file stores the file's
    # path as its world), from the last periodic evaluation: with a curriculum, the run's task is
    # its last stage's.
    own = periodic[-1].world if periodic else run.world
    after = _before_last_stage(store, run)
    periodic = [e for e in periodic if e.world == own and e.step > after]
    tests = [e for e in evaluations if is_test(e) and e.world == own]
    wall = store.metric_history(run.id, "time/wall_s")
    return {
        "working_s": _working_s(wall, store.metric_history(run.id, "eval/success_rate"), after),
        "final": max(periodic, key=lambda e: (e.step, e.id), default=None),
        "best": max(periodic, key=lambda e: (e.success_rate, e.mean_return, -e.step), default=None),
        "test": max(tests, key=lambda e: e.id, default=None),
        "wall_s": _wall_s(wall),
        "curve": store.metric_history(run.id, f"eval/{metric}"),
    }


def _protocol(e: Evaluation) -> tuple[Any, ...]:
    # Validation episodes depend on the run's seed and on the evaluation's place in the run by
    # design (each periodic evaluation drives the next block of them): any are the protocol.
    seed = "validation" if is_validation(e) else e.eval_seed
    return (e.episodes, seed, e.world, e.deterministic)


def _warnings(runs: list[RunScore], groups: list[Group], keys: Sequence[str]) -> list[str]:
    out = []
    protocols = {_protocol(r.scored_by) for r in runs}
    if len(protocols) > 1:
        parts = []
        for i, name in enumerate(("episodes", "eval seed", "world", "deterministic")):
            values = sorted({str(p[i]) for p in protocols})
            if len(values) > 1:
                parts.append(f"{name} {' / '.join(values)}")
        out.append("runs were evaluated under different protocols: " + "; ".join(parts))
    versions = sorted({r.run.navrl_version for r in runs} | {r.scored_by.navrl_version for r in runs})
    if len(versions) > 1:
        out.append(f"runs were trained or evaluated by different navrl versions: {', '.join(versions)}")
    unfinished = [r.run for r in runs if r.run.status != "finished"]
    if unfinished:
        listed = ", ".join(f"{r.id} ({r.status})" for r in unfinished)
        out.append(f"runs not finished: {listed}")
    for g in groups:
        steps = sorted({r.run.steps_done for r in g.runs})
        if len(steps) > 1:
            out.append(
                f"group {g.label}: runs trained for different numbers of steps ({steps[0]:,}–{steps[-1]:,})"
            )
        seeds = [(r.run.seed, r.scored_by.world) for r in g.runs]
        if SEED_KEY not in keys and len(set(seeds)) < len(seeds):
            repeated = sorted({s for s, w in seeds if seeds.count((s, w)) > 1})
            out.append(f"group {g.label}: several runs in one world share a seed ({repeated})")
    return out


# -- grouping -----------------------------------------------------------------------------


_FOLLOWERS = (SEED_KEY, "init.run", "init.checkpoint_id", "init.sha256")
"""Keys left out of the automatic grouping: the seed, and a fine-tuning source's identity
(grouped by init.fine_tuned instead)."""


def _differing(runs: Sequence[Run]) -> list[str]:
    """Setting keys on which the runs that have them disagree (the seed and the pinned
    details of a fine-tuning source excluded)."""
    flat = [run_settings(r) for r in runs]
    keys = dict.fromkeys(k for f in flat for k in f)
    return [k for k in keys if k not in _FOLLOWERS and len({json.dumps(f[k]) for f in flat if k in f}) > 1]


def grouping_keys(runs: Sequence[Run], group_by: Sequence[str]) -> list[str]:
    if not group_by:
        return _differing(runs)
    group_by = [SEED_KEY if key == "seed" else key for key in group_by]
    known = sorted({k for r in runs for k in flatten(r.config)} | {"status", "world", "seed", FINE_TUNED_KEY})
    for key in group_by:
        if key not in known:
            raise _unknown_key("--group-by", key, known)
    return list(dict.fromkeys(group_by))


def settings_of(run: Run, keys: Sequence[str]) -> dict[str, Any]:
    """The run's values of ``keys`` (leaving out the settings of the algorithm it does not use)."""
    flat = run_settings(run)
    return {
        k: getattr(run, k) if k in ("status", "world") else flat[k]
        for k in keys
        if k in flat or k in ("status", "world")
    }


def short_label(settings: dict[str, Any]) -> str:
    """The label without the key prefix every key shares (``dqn.double`` -> ``double``)."""
    keys = [k.split(".") for k in settings]
    common = 0
    while keys and all(len(k) > common + 1 and k[common] == keys[0][common] for k in keys):
        common += 1
    return settings_label({".".join(k.split(".")[common:]): v for k, v in settings.items()})


def settings_label(settings: dict[str, Any]) -> str:
    if not settings:
        return "all"

    def text(v: Any) -> str:
        return v if isinstance(v, str) else json.dumps(v, separators=(",", ":"))  # no spaces: one word

    return " ".join(f"{k}={text(v)}" for k, v in settings.items())


# -- the comparison -----------------------------------------------------------------------


def compare(
    store: Store,
    refs: Sequence[str] = (),
    *,
    where: Sequence[str] = (),
    group_by: Sequence[str] = (),
    metric: str = "success_rate",
    source: str = "auto",
) -> Comparison:
    """Score, group and aggregate the chosen runs (see the module docstring)."""
    if metric not in METRICS:
        close = difflib.get_close_matches(metric, list(METRICS), n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise NavrlError(f"--metric: unknown metric '{metric}' ({hint}one of {', '.join(METRICS)})")
    if source not in SOURCES:
        raise NavrlError(f"--eval must be one of {', '.join(SOURCES)}, got '{source}'")
    chosen = select_runs(store, refs, where)
    found = {r.id: _score_run(store, r, metric) for r in chosen}
    warnings: list[str] = []
    chosen = _evaluated(chosen, found, named=bool(refs), warnings=warnings)
    if source == "auto":
        source = "test" if all(found[r.id]["test"] is not None for r in chosen) else "final"
    lacking = [r for r in chosen if found[r.id][source] is None]
    if lacking:
        r = lacking[0]
        fix = f"evaluate it with `navrl eval {r.id}`" if source == "test" else "it has no periodic evaluation"
        raise NavrlError(f"run {r.id} ({r.name}) has no {source} evaluation; {fix}")
    keys = grouping_keys(chosen, group_by)
    scores, groups = _grouped(chosen, found, keys, metric, source)
    higher = METRICS[metric]
    if len(groups) > MAX_PAIR_GROUPS:
        warnings.append(
            f"{len(groups)} groups: P(A better than B) is computed for at most {MAX_PAIR_GROUPS}; "
            "narrow the selection (--where) or group coarser (--group-by)"
        )
        pairs: list[Pair] = []
    else:
        pairs = [_pair(a, b, higher, warnings) for i, a in enumerate(groups) for b in groups[i + 1 :]]
    return Comparison(
        metric=metric,
        higher_is_better=higher,
        source=source,
        runs=scores,
        differing=_differing(chosen),
        groups=groups,
        pairs=pairs,
        warnings=warnings + _warnings(scores, groups, keys),
    )


def _evaluated(
    chosen: list[Run], found: dict[int, dict[str, Any]], *, named: bool, warnings: list[str]
) -> list[Run]:
    """The runs that have an evaluation to compare. A run named on the command line without one
    is an error; one that only matched a filter is left out with a warning."""
    missing = [r for r in chosen if found[r.id]["final"] is None and found[r.id]["test"] is None]
    if missing and named:
        r = missing[0]
        if r.steps_done == 0:
            raise NavrlError(
                f"run {r.id} ({r.name}) has not been trained; train it with `navrl train {r.id}`"
            )
        raise NavrlError(
            f"run {r.id} ({r.name}) has no evaluation to compare; evaluate it with `navrl eval {r.id}`"
        )
    if missing:
        warnings.append("left out, no evaluation: " + ", ".join(f"{r.id} ({r.name})" for r in missing))
        chosen = [r for r in chosen if r not in missing]
        if not chosen:
            raise NavrlError("nothing to compare: none of the matching runs has an evaluation")
    return chosen


def _grouped(
    chosen: list[Run], found: dict[int, dict[str, Any]], keys: list[str], metric: str, source: str
) -> tuple[list[RunScore], list[Group]]:
    """Each run's score, and the runs grouped by the settings ``keys`` (in run order)."""
    by_label: dict[str, tuple[dict[str, Any], list[RunScore]]] = {}
    scores: list[RunScore] = []
    for run in chosen:
        settings = settings_of(run, keys)
        label = settings_label(settings)
        f = found[run.id]
        score = RunScore(
            run=run,
            group=label,
            score=float(getattr(f[source], metric)),
            scored_by=f[source],
            final=f["final"],
            best=f["best"],
            test=f["test"],
            wall_s=f["wall_s"],
            curve=f["curve"],
            working_s=f["working_s"],
        )
        scores.append(score)
        by_label.setdefault(label, (settings, []))[1].append(score)
    return scores, [Group(label, settings, runs) for label, (settings, runs) in by_label.items()]


def _pair(a: Group, b: Group, higher: bool | None, warnings: list[str]) -> Pair:
    """P(a better than b) on the worlds both groups were scored in (a warning when they differ)."""
    sign = -1.0 if higher is False else 1.0  # "better" is lower for the failure rates
    a_worlds = [r.scored_by.world for r in a.runs]
    b_worlds = [r.scored_by.world for r in b.runs]
    shared = set(a_worlds) & set(b_worlds)
    if not shared:
        warnings.append(f"{a.label} and {b.label} were scored in no common world: no P(A better than B)")
        return Pair(a.label, b.label, None)
    if shared != set(a_worlds) | set(b_worlds):
        warnings.append(
            f"P({a.label} better than {b.label}) uses only the runs in {', '.join(sorted(shared))}"
        )
    improvement = probability_of_improvement(
        [sign * r.score for r in a.runs],
        [sign * r.score for r in b.runs],
        x_tasks=a_worlds,
        y_tasks=b_worlds,
    )
    if min(a_worlds.count(w) for w in shared) < 2 and min(b_worlds.count(w) for w in shared) < 2:
        improvement = dataclasses.replace(improvement, ci=None)  # one run a side: nothing to resample
    return Pair(a.label, b.label, improvement)
