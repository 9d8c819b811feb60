"""Every rich table the commands print (and the sparkline), apart from the commands themselves."""

from __future__ import annotations

import json

from rich.markup import escape
from rich.table import Table

from navrl.cli.app import console


def print_evaluation(ev: dict, *, title: str) -> None:
    table = Table("metric", "value", "95% CI", title=title)
    from navrl.config import OUTCOMES

    for outcome in OUTCOMES:
        lo, hi = ev["ci95"][f"{outcome}_rate"]
        table.add_row(f"{outcome} rate", f"{ev[f'{outcome}_rate']:.1%}", f"{lo:.1%} – {hi:.1%}")
    table.add_row("mean return", f"{ev['mean_return']:.2f}", "")
    table.add_row("mean steps", f"{ev['mean_steps']:.1f}", "")
    table.add_row("mean path length", f"{ev['mean_path_length_m']:.2f} m", "")
    table.add_row("SPL", f"{ev['spl']:.3f}", "")
    console.print(table)
    console.print(
        f"{ev['episodes']} episode{'s' if ev['episodes'] != 1 else ''} in {ev['world']}, "
        f"eval seed {ev['eval_seed']}, "
        f"{'deterministic' if ev['deterministic'] else 'stochastic'} policy",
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


def print_comparison(c) -> None:
    """The tables of `navrl compare`: runs, the settings that differ, groups, pairs."""
    from navrl.compare import (
        direction,
        format_ci,
        format_mean_se,
        format_p_value,
        format_pair,
        group_ids,
        pair_heading,
        run_settings,
        scores_line,
    )
    from navrl.compare import format_value as fmt

    def table(*heads: str, title: str) -> Table:
        """Columns fold rather than cut: a narrow terminal or a pipe never loses a number."""
        t = Table(title=title)
        for head in heads:
            t.add_column(head, overflow="fold")
        return t

    def sct(e) -> str:
        """Success / collision / timeout in whole percent."""
        return "/".join(f"{100 * rate:.0f}" for rate in (e.success_rate, e.collision_rate, e.timeout_rate))

    def wall(seconds: float | None) -> str:
        if seconds is None:
            return "-"
        return f"{seconds:.0f} s" if seconds < 60 else f"{seconds / 60:.1f} min"

    m = c.metric
    gid = group_ids(c)
    where = {(r.run.algo, r.run.world) for r in c.runs}
    vary = len(where) > 1  # algorithm and world get a column when they vary, else the title says them
    title = "runs" if vary else "runs: {} in {}".format(*next(iter(where)))
    heads = ["id", "name", "group", *(["algo, world"] if vary else []), "seed", "steps", "wall", "sps"]
    runs = table(*heads, "final S/C/T % · R", "best S/C/T % · R @step", "test S/C/T %", "score", title=title)
    for r in c.runs:
        runs.add_row(
            str(r.run.id),
            escape(r.run.name),
            gid[r.group],
            *([f"{r.run.algo}, {escape(r.run.world)}"] if vary else []),
            str(r.run.seed),
            f"{r.run.steps_done:,}",
            wall(r.wall_s),
            "-" if r.sps is None else f"{r.sps:,.0f}",
            "-" if r.final is None else f"{sct(r.final)} · {r.final.mean_return:.1f}",
            "-" if r.best is None else f"{sct(r.best)} · {r.best.mean_return:.1f} @{r.best.step:,}",
            "-" if r.test is None else sct(r.test),
            fmt(m, r.score),
        )
    console.print(runs)
    if c.differing:
        settings = table("id", *c.differing, title="settings that differ between these runs")
        for r in c.runs:
            flat = run_settings(r.run)
            settings.add_row(
                str(r.run.id), *(escape(json.dumps(flat[k])) if k in flat else "-" for k in c.differing)
            )
        console.print(settings)
    groups = table(
        "group", "settings", "runs", f"IQM {m} [95% CI]", "mean ± SE", title=f"groups ({direction(c)})"
    )
    for g in c.groups:
        # the settings that tell the groups apart, one per line
        groups.add_row(
            gid[g.label],
            escape(g.label).replace(" ", "\n"),
            str(len(g.runs)),
            f"{fmt(m, g.iqm)} {format_ci(m, g.iqm_ci)}",
            format_mean_se(m, g),
        )
    console.print(groups)
    if c.pairs:
        pairs = table(
            "A", "B", f"{pair_heading(c)} [95% CI]", "Mann–Whitney p", title="probability of improvement"
        )
        for p in c.pairs:
            pairs.add_row(gid[p.a], gid[p.b], format_pair(p), format_p_value(p))
        console.print(pairs)
    hint = "" if c.source == "test" else "; `navrl eval RUN` scores runs on test episodes"
    console.print(escape(scores_line(c)) + hint, highlight=False)
