"""Every rich table the commands print (and the sparkline), apart from the commands themselves."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING

from rich.markup import escape
from rich.table import Table

from navrl.cli.app import console, err_console

if TYPE_CHECKING:  # navrl.compare loads the evaluation and the simulator: only when comparing
    from navrl.compare import Comparison, Group, Pair


SWINGUP_OUTCOMES = {"success": "success", "collision": "off track", "timeout": "not balanced"}
"""What the store's outcome names mean on the swing-up (success: balanced for the last steps)."""
TASK_METRIC_ROWS = {
    "time_to_upright_s": ("time to upright", "{:.2f} s"),
    "mean_abs_force_n": ("mean |force|", "{:.2f} N"),
    "planning_ms_median": ("planning per step (median)", "{:.2f} ms"),
    "planning_ms_p95": ("planning per step (95th pct)", "{:.2f} ms"),
    "decision_ms_median": ("time per decision (median)", "{:.3f} ms"),
    "decision_ms_p95": ("time per decision (95th pct)", "{:.3f} ms"),
}


def outcome_label(world: str, outcome: str) -> str:
    """An outcome's name as the task's users say it."""
    return SWINGUP_OUTCOMES[outcome] if world == "swingup" else outcome


def print_evaluation(ev: dict, *, title: str) -> None:
    table = Table("metric", "value", "95% CI", title=title)
    from navrl.config import OUTCOMES

    swingup = ev["world"] == "swingup"
    for outcome in OUTCOMES:
        lo, hi = ev["ci95"][f"{outcome}_rate"]
        label = outcome_label(ev["world"], outcome)
        table.add_row(f"{label} rate", f"{ev[f'{outcome}_rate']:.1%}", f"{lo:.1%} – {hi:.1%}")
    table.add_row("mean return", f"{ev['mean_return']:.2f}", "")
    table.add_row("mean steps", f"{ev['mean_steps']:.1f}", "")
    if swingup:
        table.add_row("cart travel", f"{ev['mean_path_length_m']:.2f} m", "")
    else:
        table.add_row("mean path length", f"{ev['mean_path_length_m']:.2f} m", "")
        table.add_row("SPL", f"{ev['spl']:.3f}", "")
    for name, value in ev.get("task_metrics", {}).items():
        label, fmt = TASK_METRIC_ROWS.get(name, (name, "{:.3g}"))
        table.add_row(label, "never" if value is None or value != value else fmt.format(value), "")
    console.print(table)
    console.print(
        f"{ev['episodes']} episode{'s' if ev['episodes'] != 1 else ''} in {ev['world']}, "
        f"eval seed {ev['eval_seed']}, "
        f"{'deterministic' if ev['deterministic'] else 'stochastic'} policy",
        highlight=False,
    )
    if ev.get("per_world"):
        table = Table(
            "world", "episodes", "success", "collision", "timeout", "mean return", "SPL", title="per world"
        )
        for world, part in ev["per_world"].items():
            table.add_row(
                escape(world),
                str(part["episodes"]),
                *(f"{part[f'{o}_rate']:.1%}" for o in OUTCOMES),
                f"{part['mean_return']:.2f}",
                f"{part['spl']:.3f}",
            )
        console.print(table)


def print_robustness(rows: list[dict], *, title: str) -> None:
    """`navrl eval --robustness`: success and its drop under each perturbation."""
    table = Table(title=title)
    table.add_column("condition", no_wrap=True)
    for head in ("success (95% CI)", "vs nominal", "collision", "timeout", "SPL"):
        table.add_column(head)
    for r in rows:
        lo, hi = r["ci95"]["success_rate"]
        change = -100 * r["success_drop"] + 0.0  # + 0.0: no "-0.0"
        drop = "" if r["name"] == "nominal" else f"{0.0 if abs(change) < 0.05 else change:+.1f} pt"
        table.add_row(
            escape(r["name"]),
            f"{r['success_rate']:.1%} ({lo:.1%} – {hi:.1%})",
            drop,
            f"{r['collision_rate']:.1%}",
            f"{r['timeout_rate']:.1%}",
            f"{r['spl']:.3f}",
        )
    console.print(table)
    first = rows[0]
    console.print(
        f"{first['episodes']} test episodes in {first['world']} per condition, eval seed "
        f"{first['eval_seed']}; vs nominal: the change in success (points)",
        highlight=False,
    )


SPARK = "▁▂▃▄▅▆▇█"


def sparkline(values: list[float], lo: float | None = None, hi: float | None = None) -> str:
    """A one-line chart of values (lo..hi, default their range)."""
    if not values:
        return ""
    lo = min(values) if lo is None else lo
    hi = max(values) if hi is None else hi
    span = hi - lo or 1.0
    return "".join(
        SPARK[min(len(SPARK) - 1, max(0, int((v - lo) / span * (len(SPARK) - 1) + 0.5)))] for v in values
    )


def _folding_table(*heads: str, title: str) -> Table:
    """Columns fold rather than cut: a narrow terminal or a pipe never loses a number."""
    t = Table(title=title)
    for head in heads:
        t.add_column(head, overflow="fold")
    return t


def _sct(e) -> str:
    """Success / collision / timeout in whole percent."""
    return "/".join(f"{100 * rate:.0f}" for rate in (e.success_rate, e.collision_rate, e.timeout_rate))


def _wall(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    if seconds < 10:
        return f"{seconds:.1f} s"
    return f"{seconds:.0f} s" if seconds < 60 else f"{seconds / 60:.1f} min"


def print_comparison(c) -> None:
    """The tables of `navrl compare`: runs, the settings that differ, groups, pairs."""
    from navrl.compare import group_ids

    gid = group_ids(c)
    console.print(_runs_table(c, gid))
    if c.differing:
        console.print(_settings_table(c))
    console.print(_groups_table(c, gid))
    working = _working_table(c, gid)
    if working is not None:
        console.print(working)
    if c.pairs:
        pairs = _folding_table(
            "A", "B", f"{pair_heading(c)} [95% CI]", "Mann–Whitney p", title="probability of improvement"
        )
        for p in c.pairs:
            pairs.add_row(gid[p.a], gid[p.b], format_pair(p), format_p_value(p))
        console.print(pairs)
    hint = "" if c.source == "test" else "; `navrl eval RUN` scores runs on test episodes"
    console.print(escape(scores_line(c)) + hint, highlight=False)


def _runs_table(c, gid: dict[str, str]) -> Table:
    m = c.metric
    where = {(r.run.algo, r.run.world) for r in c.runs}
    vary = len(where) > 1  # algorithm and world get a column when they vary, else the title says them
    title = "runs" if vary else "runs: {} in {}".format(*next(iter(where)))
    heads = ["id", "name", "group", *(["algo, world"] if vary else []), "seed", "steps", "wall", "sps"]
    runs = _folding_table(
        *heads, "final S/C/T % · R", "best S/C/T % · R @step", "test S/C/T %", "score", title=title
    )
    for r in c.runs:
        runs.add_row(
            str(r.run.id),
            escape(r.run.name),
            gid[r.group],
            *([f"{r.run.algo}, {escape(r.run.world)}"] if vary else []),
            str(r.run.seed),
            f"{r.run.steps_done:,}",
            _wall(r.wall_s),
            "-" if r.sps is None else f"{r.sps:,.0f}",
            "-" if r.final is None else f"{_sct(r.final)} · {r.final.mean_return:.1f}",
            "-" if r.best is None else f"{_sct(r.best)} · {r.best.mean_return:.1f} @{r.best.step:,}",
            "-" if r.test is None else _sct(r.test),
            format_value(m, r.score),
        )
    return runs


def _settings_table(c) -> Table:
    from navrl.compare import run_settings

    settings = _folding_table("id", *c.differing, title="settings that differ between these runs")
    for r in c.runs:
        flat = run_settings(r.run)
        settings.add_row(
            str(r.run.id), *(escape(json.dumps(flat[k])) if k in flat else "-" for k in c.differing)
        )
    return settings


def _groups_table(c, gid: dict[str, str]) -> Table:
    m = c.metric
    groups = _folding_table(
        "group", "settings", "runs", f"IQM {m} [95% CI]", "mean ± SE", title=f"groups ({direction(c)})"
    )
    for g in c.groups:
        # the settings that tell the groups apart, one per line
        groups.add_row(
            gid[g.label],
            escape(g.label).replace(" ", "\n"),
            str(len(g.runs)),
            f"{format_value(m, g.iqm)} {format_ci(m, g.iqm_ci)}",
            format_mean_se(m, g),
        )
    return groups


def _working_rows(c, gid: dict[str, str]) -> tuple[list[str], list[list[str]]] | None:
    """How soon each group had a working controller, and (swing-up) how hard it pushed:
    (heads, rows); None when no run has worked yet and no run has a force."""
    from navrl.compare import WORKING_SUCCESS

    forces = any(g.mean_abs_force_n is not None for g in c.groups)
    if not forces and not any(g.working_s[1] for g in c.groups):
        return None
    heads = ["group", f"runs at ≥{WORKING_SUCCESS:.0%} validation", "training time to it (median)"]
    rows = []
    for g in c.groups:
        working, got = g.working_s
        force = g.mean_abs_force_n
        rows.append(
            [
                gid[g.label],
                f"{got}/{len(g.runs)}",
                _wall(working),
                *([("-" if force is None else f"{force:.2f} N")] if forces else []),
            ]
        )
    return [*heads, *(["mean |force|"] if forces else [])], rows


def _working_table(c, gid: dict[str, str]) -> Table | None:
    found = _working_rows(c, gid)
    if found is None:
        return None
    heads, rows = found
    table = _folding_table(*heads, title="time to a working controller")
    for row in rows:
        table.add_row(*row)
    return table


def print_runs(rows: list[dict]) -> None:
    """`navrl runs list`: one row per run."""
    table = Table("id", "name", "algo", "world", "status", "seed", "steps", "last eval success")
    for row in rows:
        success = "-" if row["last_success_rate"] is None else f"{row['last_success_rate']:.0%}"
        table.add_row(
            str(row["id"]),
            row["name"],
            row["algo"],
            row["world"],
            row["status"]
            + (" (owner gone)" if row["owner_gone"] else "")
            + (" (damaged)" if row["damaged"] else ""),
            str(row["seed"]),
            f"{row['steps_done']:,}/{row['steps_planned']:,}",
            success,
        )
    console.print(table)


def warn_damaged(runs) -> None:
    """One warning line on stderr for each run whose stored row is damaged."""
    for run in runs:
        if run.damaged:
            err_console.print(
                f"[yellow]warning:[/] run {run.id} ({escape(run.name)}): {escape(run.damaged)}",
                highlight=False,
                soft_wrap=True,
            )


def print_run(run, checkpoints, evaluations, curve, returns, source=None, stages=None) -> None:
    """`navrl runs show`: the run, the settings that differ from the defaults, its checkpoints,
    its last evaluation and sparklines of its learning curve; ``source``: the run it started
    from (fine-tuning), None when it started fresh or that run is gone."""
    from navrl.compare import run_settings, with_derived
    from navrl.config import ENV_ALGORITHMS, flatten, task_defaults, to_dict

    curriculum = (run.config.get("train") or {}).get("curriculum") or []

    console.print(
        f"run [bold]{run.id}[/] [bold]{escape(run.name)}[/]: {run.algo} in {escape(run.world)}, "
        f"{run.status}, {run.steps_done:,}/{run.steps_planned:,} steps, seed {run.seed}",
        highlight=False,
    )
    warn_damaged([run])
    init = run.config.get("init") or {}
    if init.get("run") is not None:
        named = f" ({escape(source.name)})" if source is not None else " (no longer in the store)"
        console.print(
            f"started from run {escape(str(init['run']))}{named}, its "
            f"{escape(str(init.get('checkpoint', 'last')))} checkpoint "
            f"(id {init.get('checkpoint_id')}, sha256 {str(init.get('sha256'))[:12]}…)"
            + (" with its replay" if init.get("replay") else ""),
            highlight=False,
        )
    if curriculum:
        if stages is not None and stages.values:
            stage = int(stages.values[-1])
            since = next(step for step, v in zip(stages.steps, stages.values, strict=True) if int(v) == stage)
            where = f"in stage {stage} of {len(curriculum)} (logged from step {since:,})"
        else:
            where = f"of {len(curriculum)} stages, not started"
        rules = "; ".join(
            f"{k + 1}: {' '.join(s.get('settings') or ['(the run’s own)'])}" for k, s in enumerate(curriculum)
        )
        console.print(f"curriculum {where} — {escape(rules)}", highlight=False)
    env = run.config.get("env", "nav")  # the defaults of the run's own task
    defaults = with_derived(
        flatten(to_dict(task_defaults(env if env in ENV_ALGORITHMS else "nav", run.algo)))
    )
    changed = {k: v for k, v in run_settings(run).items() if defaults.get(k) != v}
    if changed:
        table = Table("setting", "value", "default", title="settings that differ from the defaults")
        for k, v in changed.items():
            table.add_row(k, json.dumps(v), json.dumps(defaults.get(k)))
        console.print(table)
    if checkpoints:
        table = Table("step", "kind", "resumable", "size", title="checkpoints")
        for c in checkpoints:
            table.add_row(
                f"{c.step:,}",
                c.kind,
                "yes" if c.resumable else "weights only",
                f"{c.size_bytes / 1e6:.1f} MB",
            )
        console.print(table)
    if evaluations:
        e = evaluations[-1]
        console.print(
            f"last evaluation at {e.step:,} steps ({e.episodes} episodes in {e.world}): success "
            f"{e.success_rate:.0%}, {outcome_label(e.world, 'collision')} {e.collision_rate:.0%}, "
            f"{outcome_label(e.world, 'timeout')} {e.timeout_rate:.0%}, return {e.mean_return:.1f}",
            highlight=False,
        )
    if len(curve.values) > 1:
        console.print(
            f"eval success  {sparkline(list(curve.values), 0.0, 1.0)}  "
            f"({curve.steps[0]:,} → {curve.steps[-1]:,} steps)",
            highlight=False,
        )
    if len(returns.values) > 1:
        console.print(
            f"train return  {sparkline(list(returns.values))}  "
            f"({min(returns.values):.1f} … {max(returns.values):.1f})",
            highlight=False,
        )


def print_worlds(rows: list[dict]) -> None:
    """`navrl worlds list`: one row per built-in world."""
    table = Table("name", "size (m)", "difficulty", "fixed", "random", "description")
    for r in rows:
        table.add_row(
            r["name"],
            f"{r['size_m'][0]:g} × {r['size_m'][1]:g}",
            str(r["difficulty"]),
            str(r["fixed_obstacles"]),
            str(r["random_obstacles"]),
            r["description"],
        )
    console.print(table)


# -- navrl compare --markdown, and the pieces of its text ----------------------------------


def format_value(metric: str, value: float | None) -> str:
    """A metric's value as the tables print it: rates in %, SPL to 3 places, the rest to 2."""
    if value is None or math.isnan(value):
        return "-"
    if metric.endswith("_rate"):
        return f"{value:.1%}"
    return f"{value:.3f}" if metric == "spl" else f"{value:.2f}"


def to_markdown(comparison: Comparison) -> str:
    """The group and pair tables as GitHub markdown (for a README or a paper's notes)."""
    from navrl.compare import group_ids

    c, m = comparison, comparison.metric
    gid = group_ids(c)
    lines = [
        f"| group | settings | runs | IQM {m} [95% CI] | mean ± SE |",
        "|---|---|---:|---|---|",
    ]
    for g in c.groups:
        settings = " ".join(f"`{part}`" for part in g.label.split(" "))
        lines.append(
            f"| {gid[g.label]} | {settings} | {len(g.runs)} | "
            f"{format_value(m, g.iqm)} {format_ci(m, g.iqm_ci)} | {format_mean_se(m, g)} |"
        )
    working = _working_rows(c, gid)
    if working is not None:
        heads, rows = working
        lines += ["", "| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
    if c.pairs:
        lines += ["", f"| A | B | {pair_heading(c)} [95% CI] | Mann–Whitney p |", "|---|---|---|---:|"]
        for p in c.pairs:
            lines.append(f"| {gid[p.a]} | {gid[p.b]} | {format_pair(p)} | {format_p_value(p)} |")
    runs = f"{len(c.runs)} run{'s' if len(c.runs) != 1 else ''}"
    lines += ["", f"{scores_line(c)}; {runs}, {direction(c)}."]
    return "\n".join(lines)


def direction(c: Comparison) -> str:
    if c.higher_is_better is None:
        return "neither higher nor lower is better"
    return f"{'higher' if c.higher_is_better else 'lower'} is better"


def pair_heading(c: Comparison) -> str:
    return "P(A higher than B)" if c.higher_is_better is None else "P(A better than B)"


def format_ci(metric: str, ci: tuple[float, float] | None) -> str:
    return "[-]" if ci is None else f"[{format_value(metric, ci[0])}, {format_value(metric, ci[1])}]"


def format_mean_se(metric: str, g: Group) -> str:
    se = "" if math.isnan(g.se) else f" ± {format_value(metric, g.se)}"
    return f"{format_value(metric, g.mean)}{se}"


def format_pair(p: Pair) -> str:
    if p.improvement is None:
        return "- (no world in common)"
    ci = "[-]" if p.ci is None else f"[{p.ci[0]:.2f}, {p.ci[1]:.2f}]"
    return f"{p.improvement.probability:.2f} {ci}"


def format_p_value(p: Pair) -> str:
    return "-" if p.improvement is None else f"{p.improvement.p_value:.3f}"


def scores_line(c: Comparison) -> str:
    """Which evaluations the scores come from, and how many episodes they had."""
    kind = {"test": "test (navrl eval)", "final": "final periodic (validation)", "best": "best periodic"}
    episodes = sorted({r.scored_by.episodes for r in c.runs})
    counts = "/".join(map(str, episodes))
    return f"scores: {c.metric} of each run's {kind[c.source]} evaluation, {counts} episodes"


# -- choosing runs ------------------------------------------------------------------------


def print_picture_summary(summary: dict) -> None:
    """`navrl render`: what the picture holds."""
    from navrl.pictures import counted

    world = summary["world"]
    counts = ", ".join(f"{n} {outcome_label(world, outcome)}" for outcome, n in summary["counts"].items())
    if world == "swingup":
        layout = "θ, x and force against time"
    else:
        layout = "one panel per episode" if summary["layout"] == "panels" else "one map"
    console.print(
        f"wrote {escape(summary['output'])}: {counted(summary['episodes'])} in {escape(world)} "
        f"({counts}; {layout})",
        highlight=False,
        soft_wrap=True,
    )


def training_progress(run, completed: int, *, quiet: bool):
    """The progress bar of `navrl train` / `resume` (on stderr; off with --json) and the
    callback that moves it; a planner's run, which takes no steps, gets a clock."""
    from rich.progress import (
        BarColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from navrl.config import PLANNING_ALGORITHMS

    columns = (
        (SpinnerColumn(), TextColumn("planning, then validating"), TimeElapsedColumn())
        if run.algo in PLANNING_ALGORITHMS
        else (
            BarColumn(bar_width=24),
            TextColumn("{task.completed:,}/{task.total:,}"),
            TextColumn("{task.fields[sps]:,.0f} sps"),
            TextColumn("eval {task.fields[success]}"),
            TimeRemainingColumn(),
        )
    )
    bar = Progress(TextColumn("[bold]{task.description}"), *columns, console=err_console, disable=quiet)
    task = bar.add_task(run.name, total=run.steps_planned, completed=completed, sps=0.0, success="-")

    def show(p) -> None:
        success = "-" if p.last_success is None else f"{p.last_success:.0%}"
        name = run.name if p.stage is None else f"{run.name} (stage {p.stage})"
        bar.update(task, completed=p.step, sps=p.sps, success=success, description=name)

    return bar, show


def print_training_result(run, result, train_cfg, recent_success: list[float]) -> None:
    """What `navrl train` prints when the run is done: steps and time, the stopping rule if it
    ended the run, the last validation."""
    from navrl.config import PLANNING_ALGORITHMS

    done = "planned" if run.algo in PLANNING_ALGORITHMS else f"finished {result.step:,} steps"
    console.print(f"{done} in {result.wall_s:.0f} s")
    if result.stopped_early:
        tc = train_cfg
        console.print(
            f"stopped early: validation success {sum(recent_success) / tc.stop_window:.0%} "
            f"over the last {tc.stop_window} evaluations reached train.stop_at_success "
            f"({tc.stop_at_success:.0%})",
            highlight=False,
        )
    if result.evaluation is not None:
        print_evaluation(
            result.evaluation.to_dict(),
            title=f"validation at {result.step:,} steps (navrl eval {run.id} reports on test episodes)",
        )


SWEEP_STATES = ("running", "pending", "interrupted", "finished", "failed", "missing")


def _state_counts(states, sep: str = ", ") -> str:
    """``2 running, 3 finished``: how many trials are in each state, in SWEEP_STATES order."""
    return sep.join(f"{states.count(s)} {s}" for s in SWEEP_STATES if s in states)


def _sweep_points_table(summaries, best) -> Table:
    table = Table("point", "settings", "seeds", "score (mean)", "test success")
    for p in summaries:
        seeds = _state_counts(p.states, " ")
        score = "" if p.score is None else f"{p.score:.3f} (n={len(p.scores)})"
        test = "" if not p.test else f"{sum(p.test) / len(p.test):.1%} (n={len(p.test)})"
        mark = " ★" if best is not None and p.index == best.index else ""
        table.add_row(f"{p.index}{mark}", escape(p.describe()), seeds, score, test)
    return table


def _sweep_counts(summaries) -> str:
    return _state_counts([s for p in summaries for s in p.states]) or "no trials yet"


def sweep_progress(summaries, name: str, workers: int):
    """The live display of a running sweep: its trials' states and the best point so far."""
    from rich.console import Group as RichGroup
    from rich.text import Text

    from navrl.sweep import best_point

    best = best_point(summaries)
    line = f"sweep {name}: {_sweep_counts(summaries)}; {workers} at a time"
    if best is not None:
        line += f"; best so far: {best.describe()} ({best.score:.3f})"
    return RichGroup(Text(line), _sweep_points_table(summaries, best))


def print_sweep(sw, summaries, best) -> None:
    spec = sw.spec
    console.print(
        f"sweep [bold]{escape(sw.name)}[/] ({spec['search']}, seeds {', '.join(map(str, spec['seeds']))}; "
        f"score: best {escape(spec['metric'])}): {_sweep_counts(summaries)}",
        highlight=False,
        soft_wrap=True,
    )
    console.print(_sweep_points_table(summaries, best))
    if best is not None:
        console.print(f"best settings: {escape(best.describe())} (score {best.score:.3f})", highlight=False)
    console.print(f"compare the trials: navrl compare --where sweep={escape(sw.name)}", highlight=False)


def print_sweep_list(rows) -> None:
    table = Table("sweep", "search", "trials", "states", "created")
    for sw, states in rows:
        table.add_row(
            escape(sw.name),
            sw.spec["search"],
            str(len(states)),
            _state_counts(states),
            f"{sw.created_at:%Y-%m-%d %H:%M}",
        )
    console.print(table)
