"""End to end: navrl learns to reach goals (slow; run in CI)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from navrl.cli import app
from tests.helpers import runner


@pytest.mark.slow
def test_dqn_learns_to_reach_goals_in_the_pillars_world(tmp_path: Path) -> None:
    db = str(tmp_path / "runs.db")
    result = runner.invoke(
        app,
        [
            "train",
            "--algo",
            "dqn",
            "--world",
            "pillars",
            "--steps",
            "30000",
            "--seed",
            "1",
            "--store",
            db,
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    result = runner.invoke(
        app, ["eval", "1", "--episodes", "100", "--checkpoint", "last", "--store", db, "--json"]
    )
    assert result.exit_code == 0, result.output
    evaluation = json.loads(result.output)
    assert evaluation["success_rate"] >= 0.8, evaluation
