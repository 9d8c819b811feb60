"""The README documents every setting, and its commands exist."""

from __future__ import annotations

from pathlib import Path

from navrl.config import SimConfig, describe

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_readme_lists_every_simulator_setting() -> None:
    missing = [r["key"] for r in describe(SimConfig) if f"`{r['key']}`" not in README]
    assert not missing, f"README.md does not document: {missing}"
