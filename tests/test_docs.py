"""The README documents every setting."""

from __future__ import annotations

from pathlib import Path

from navrl.config import RunConfig, describe

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_readme_lists_every_setting() -> None:
    missing = [r["key"] for r in describe(RunConfig) if f"`{r['key']}`" not in README]
    assert not missing, f"README.md does not document: {missing} (scripts/config_tables.py prints the tables)"


def test_readme_settings_tables_match_the_code() -> None:
    """Each row (key, default, meaning) is what scripts/config_tables.py prints today."""
    import contextlib
    import io
    import runpy

    script = runpy.run_path(str(ROOT / "scripts" / "config_tables.py"))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        script["tables"]()
    stale = [line for line in out.getvalue().splitlines() if line.startswith("| `") and line not in README]
    assert not stale, f"README.md settings rows out of date (rerun scripts/config_tables.py): {stale[:5]}"


def test_described_defaults_are_the_run_defaults() -> None:
    from navrl.config import flatten, to_dict

    defaults = flatten(to_dict(RunConfig()))
    assert {r["key"]: r["default"] for r in describe(RunConfig)} == defaults
