"""The README documents every setting."""

from __future__ import annotations

from pathlib import Path

from navrl.config import RunConfig, describe

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_readme_lists_every_setting() -> None:
    missing = [r["key"] for r in describe(RunConfig) if f"`{r['key']}`" not in README]
    assert not missing, f"README.md does not document: {missing} (scripts/config_tables.py prints the tables)"
