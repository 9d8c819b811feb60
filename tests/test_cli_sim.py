"""The CLI's simulator commands: worlds list/show, rollout, --version, and their errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from navrl import __version__
from navrl.cli import app
from tests.helpers import runner


def test_version() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == __version__


def test_worlds_list_table_and_json() -> None:
    result = runner.invoke(app, ["worlds", "list"])
    assert result.exit_code == 0
    for name in ("empty", "pillars", "boxes", "maze", "corridor", "warehouse"):
        assert name in result.output
    rows = json.loads(runner.invoke(app, ["worlds", "list", "--json"]).output)
    assert {r["name"] for r in rows} >= {"boxes", "warehouse"}


def test_worlds_show_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "world.png"
    result = runner.invoke(app, ["worlds", "show", "boxes", "-o", str(out), "--seed", "3"])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_worlds_show_unknown_world_is_one_line_exit_1() -> None:
    result = runner.invoke(app, ["worlds", "show", "moon"])
    assert result.exit_code == 1
    assert "unknown world 'moon'" in result.output and "boxes" in result.output
    assert "Traceback" not in result.output


def test_rollout_json_reports_outcomes() -> None:
    result = runner.invoke(app, ["rollout", "--world", "pillars", "--episodes", "3", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert len(data["episodes"]) == 3
    assert all(ep["outcome"] in ("success", "collision", "timeout") for ep in data["episodes"])
    assert sum(data["rates"].values()) == 1.0


def test_rollout_bad_override_is_one_line_exit_1() -> None:
    result = runner.invoke(app, ["rollout", "--set", "lidar.n_beams=-4"])
    assert result.exit_code == 1
    assert "lidar.n_beams" in result.output and "Traceback" not in result.output


def test_real_process_json_output_is_clean() -> None:
    """stdout of --json is pure JSON (no pybullet banner), and errors go to stderr."""
    ok = subprocess.run(
        [sys.executable, "-m", "navrl.cli", "rollout", "--episodes", "1", "--json"],
        capture_output=True,
        text=True,
    )
    assert ok.returncode == 0, ok.stderr
    json.loads(ok.stdout)
    assert "pybullet build time" not in ok.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "navrl.cli", "rollout", "--world", "moon"], capture_output=True, text=True
    )
    assert bad.returncode == 1 and "unknown world" in bad.stderr and "Traceback" not in bad.stderr
