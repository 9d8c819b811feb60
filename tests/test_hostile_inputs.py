"""What a hostile but realistic user types: each case ends in one line and a non-zero exit,
and the store, the inputs and the outputs stay as they were.

Each test here failed before its fix (issue 11); the fixes live in the shared mechanisms:
``cli.guard_outputs`` (every user-named output), the config validator, the run lease, the
store's error translation.
"""

from __future__ import annotations

import hashlib
import json
import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import typer

from navrl.cli import app
from navrl.config import build_run_config
from navrl.errors import ConfigError
from navrl.store import Store
from tests.helpers import cli, stored_run

TINY = """
[train]
steps = 400
eval_every = 400
eval_episodes = 2
checkpoint_every = 200
log_every = 100

[dqn]
learning_starts = 100
batch_size = 16
[dqn.network]
hidden_sizes = [16]
"""


def refused(*args: str, needle: str, env: dict[str, str] | None = None) -> str:
    """Run a command that must fail with one line containing ``needle`` (no traceback)."""
    code, out = cli(*args, env=env)
    assert code != 0, out
    assert needle in out, out
    assert "Traceback" not in out and len(out.strip().splitlines()) == 1, out
    return out


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store with one tiny finished DQN run ('t'), stored without training."""
    folder = tmp_path_factory.mktemp("hostile")
    (folder / "tiny.toml").write_text(TINY)
    db = folder / "runs.db"
    stored_run(str(db), config=folder / "tiny.toml", name="t")
    return db


# -- 1. one output check for every file a command writes --------------------------------

#: Every option that names a file, by command: what it is. A new file option fails
#: test_every_file_option_is_known until it is listed here (and, if an output, tested below).
FILE_OPTIONS = {
    ("worlds", "show", "-o"): "output",
    ("eval", "--record"): "output",
    ("compare", "--plot"): "output",
    ("plot", "-o"): "output",
    ("export", "checkpoint", "-o"): "output",
    ("render", "-o"): "output",
    ("create", "--config"): "input",
    ("train", "--config"): "input",
    ("sweep", "--config"): "input",
}


def file_options() -> set[tuple[str, ...]]:
    """(command..., option) of every option that looks like a file: named -o / --output /
    --record / --plot, typed as a path, or with a FILE metavar. (Typer vendors click, so
    this walks the command tree by its attributes.)"""

    def walk(command, path: tuple[str, ...]):
        if hasattr(command, "commands"):
            for name, sub in command.commands.items():
                yield from walk(sub, (*path, name))
            return
        for param in command.params:
            if param.param_type_name != "option":
                continue
            named = set(param.opts) & {"-o", "--output", "--record", "--plot"}
            declared = getattr(getattr(param, "type_descriptor", None), "annotation", None)  # typer >= 0.25
            typed = declared is Path or type(getattr(param, "type", None)).__name__ == "Path"
            if named or typed or "FILE" in (param.metavar or ""):
                yield (*path, min(param.opts, key=len))

    return set(walk(typer.main.get_command(app), ()))


def test_every_file_option_is_known():
    assert file_options() == set(FILE_OPTIONS)


def output_invocations(target: str, world_file: Path) -> dict[tuple[str, ...], list[str]]:
    """For every output option, a command line that writes ``target`` through it (with the
    world file as an input where the command takes one)."""
    world = str(world_file)
    return {
        ("worlds", "show", "-o"): ["worlds", "show", world, "-o", target],
        ("eval", "--record"): ["eval", "t", "--world", world, "--episodes", "1", "--record", target],
        ("compare", "--plot"): ["compare", "t", "--plot", target],
        ("plot", "-o"): ["plot", "t", "--metric", "eval/success_rate", "-o", target],
        ("export", "checkpoint", "-o"): ["export", "checkpoint", "t", "-o", target],
        ("render", "-o"): ["render", "t", "--world", world, "--episodes", "1", "-o", target],
    }


#: The kind of file each output option writes (a store named like one must still be refused).
SUFFIX = {
    ("worlds", "show", "-o"): ".png",
    ("eval", "--record"): ".mcap",
    ("compare", "--plot"): ".png",
    ("plot", "-o"): ".png",
    ("export", "checkpoint", "-o"): ".onnx",
    ("render", "-o"): ".png",
}


def test_no_output_option_overwrites_the_store_or_an_input(trained, tmp_path):
    world_file = tmp_path / "lab.toml"
    world_file.write_text("size_m = [6.0, 4.0]\nboxes = [{ center_m = [1.0, 0.5], size_m = [1.2, 0.6] }]\n")
    outputs = {key for key, kind in FILE_OPTIONS.items() if kind == "output"}
    assert set(SUFFIX) == outputs
    for key, suffix in SUFFIX.items():
        store = tmp_path / f"store{suffix}"  # a store whose name is a plausible output name
        store.write_bytes(trained.read_bytes())
        env = {"NAVRL_STORE": str(store)}  # the store is named by the environment only
        before = digest(store)
        lines = output_invocations(str(store), world_file)
        assert set(lines) == outputs
        out = refused(*lines[key], needle="cannot write", env=env)
        assert "uses that file itself" in out and digest(store) == before, (key, out)
        if key not in (("compare", "--plot"), ("export", "checkpoint", "-o")):  # those take no world
            out = refused(
                *output_invocations(str(world_file), world_file)[key], needle="cannot write", env=env
            )
            assert world_file.read_text().startswith("size_m"), (key, out)
        store.unlink()


def test_an_output_of_the_wrong_kind_is_refused(trained, tmp_path):
    refused("render", "t", "-o", str(tmp_path / "out.jpg"), "--store", str(trained), needle="name it *.png")
    refused("worlds", "show", "boxes", "-o", str(tmp_path / "w.svg"), needle="name it *.png")
    refused(
        "eval", "t", "--record", str(tmp_path / "r.bag"), "--store", str(trained), needle="name it *.mcap"
    )
    assert list(tmp_path.iterdir()) == []


# -- 3. and 4. --set tables merge; non-finite and oversized numbers are refused ----------


def test_a_set_table_merges_into_the_run_defaults():
    default = build_run_config()
    merged = build_run_config(overrides=["dqn={lr=0.1}"])
    assert merged.dqn.lr == 0.1 and merged.dqn.batch_size == default.dqn.batch_size
    assert merged.dqn.replay == default.dqn.replay and merged.dqn.dueling == default.dqn.dueling
    eps = build_run_config(overrides=["dqn.epsilon={start=0.5}"]).dqn.epsilon
    assert eps.start == 0.5 and eps.decay_steps == default.dqn.epsilon.decay_steps
    with pytest.raises(ConfigError, match=r"unknown setting 'dqn\.lrr'"):
        build_run_config(overrides=["dqn={lrr=0.1}"])


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--set", "sim=3"], "sim: expected a table of settings, got 3"),
        (["--env", "swingup", "--set", "swingup=3"], "swingup: expected a table of settings, got 3"),
        (["--config", "FILE"], "sim: expected a table of settings, got 3"),
    ],
)
def test_a_task_section_that_is_not_a_table_is_one_line(args, needle, tmp_path):
    (tmp_path / "c.toml").write_text("sim = 3\n")
    db = tmp_path / "s.db"
    refused(
        "create",
        *[str(tmp_path / "c.toml") if a == "FILE" else a for a in args],
        "--store",
        str(db),
        needle=needle,
    )
    assert not db.exists() or Store.open(str(db)).list_runs() == []


@pytest.mark.parametrize("value", ["1e400", "inf", "-inf", "nan"])
def test_non_finite_numbers_are_refused(value, tmp_path):
    db = tmp_path / "s.db"
    refused(
        "create", "--set", f"dqn.lr={value}", "--store", str(db), needle="dqn.lr: expected a finite number"
    )
    assert not db.exists() or Store.open(str(db)).list_runs() == []


def test_sizes_beyond_the_store_or_the_machine_are_refused(tmp_path):
    db = str(tmp_path / "s.db")
    refused("create", "--steps", str(10**30), "--store", db, needle="train.steps: 1e+30 is too large")
    refused("create", "--set", "dqn.replay.capacity=1000000000000", "--store", db, needle="GiB of memory")
    refused("create", "--envs", "100000", "--store", db, needle="train.envs: must be at most 1,024")
    code, out = cli("eval", "t", "--episodes", str(10**12), "--store", db)
    assert code == 2 and "--episodes" in out  # a usage error (at most 1,000,000), before any work
    with Store.open(db) as st:
        assert st.list_runs() == []


def test_a_diverging_learner_stops_the_run_with_a_message(tmp_path, monkeypatch):
    from navrl.learners import DQN

    real = DQN.update

    def update(self):
        out = real(self)
        return {**out, "loss": math.nan} if out and self.updates > 3 else out

    monkeypatch.setattr(DQN, "update", update)
    (tmp_path / "tiny.toml").write_text(TINY)
    db = str(tmp_path / "s.db")
    code, out = cli("train", "--config", str(tmp_path / "tiny.toml"), "--name", "nan", "--store", db)
    last = out.strip().splitlines()[-1]  # after the progress lines
    assert code == 1 and "Traceback" not in out, out
    assert "learner/loss became nan" in last and "diverged" in last and "marked failed" in last, out
    with Store.open(db) as st:
        run = st.get_run("nan")
        assert run.status == "failed" and "diverged at step" in run.notes


# -- 5. a failed command changes nothing -------------------------------------------------


def test_a_failed_resume_changes_nothing(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    db = tmp_path / "s.db"
    stored_run(str(db), config=tmp_path / "tiny.toml", name="c")
    with sqlite3.connect(db) as connection:  # corrupt the latest resumable state
        connection.execute(
            "UPDATE checkpoint_blobs SET data = zeroblob(length(data)) WHERE part = 'state' "
            "AND checkpoint_id = (SELECT max(checkpoint_id) FROM checkpoint_blobs WHERE part = 'state')"
        )
    with Store.open(str(db)) as st:
        before = st.get_run("c")
    out = refused("resume", "c", "--steps", "800", "--store", str(db), needle="is corrupt")
    assert "--checkpoint" not in out and "navrl runs delete" in out
    with Store.open(str(db)) as st:
        after = st.get_run("c")
    assert (after.status, after.steps_planned, after.steps_done) == (before.status, 400, before.steps_done)


def test_hints_name_commands_that_exist(trained):
    out = refused("train", "t", "--store", str(trained), needle="has already trained")
    assert "`navrl resume 1 --steps N`" in out
    out = refused("resume", "t", "--store", str(trained), needle="finished at 400 steps")
    assert "`navrl resume 1 --steps N`" in out


# -- 6. no tracebacks from damaged data or huge worlds -----------------------------------


def test_a_damaged_config_row_does_not_hide_the_other_runs(trained, tmp_path):
    db = tmp_path / "copy.db"
    db.write_bytes(trained.read_bytes())
    with Store.open(str(db)) as st:
        st.create_run(algo="dqn", world="boxes", config={"algo": "dqn"}, seed=2, steps_planned=10, name="ok")
    with sqlite3.connect(db) as connection:
        connection.execute("UPDATE runs SET config = '{not json' WHERE name = 't'")
    code, out = cli("runs", "list", "--store", str(db))
    assert code == 0 and "ok" in out and "(damaged)" in out and "not valid JSON" in out, out
    code, out = cli("runs", "show", "t", "--store", str(db))
    assert code == 0 and "not valid JSON" in out, out
    refused("eval", "t", "--store", str(db), needle="its stored config is not valid JSON")


def test_a_world_too_large_for_memory_is_refused_before_anything_is_stored(tmp_path):
    huge = tmp_path / "huge.toml"
    huge.write_text("size_m = [100000.0, 100000.0]\n")
    db = str(tmp_path / "s.db")
    for args in (("worlds", "show", str(huge)), ("train", "--world", str(huge), "--store", db)):
        refused(*args, needle="size_m: sides must be at most 200 m")
    with Store.open(db) as st:
        assert st.list_runs() == []


# -- 7. messages that say what is wrong --------------------------------------------------


def test_config_files_json_folders_and_empty_worlds(tmp_path):
    db = str(tmp_path / "s.db")
    (tmp_path / "c.json").write_text(json.dumps({"dqn": {"lr": 0.002}}))
    assert cli("create", "--config", str(tmp_path / "c.json"), "--name", "j", "--store", db)[0] == 0
    with Store.open(db) as st:
        assert st.get_run("j").config["dqn"]["lr"] == 0.002
    (tmp_path / "c.toml").write_text(json.dumps({"dqn": {"lr": 0.002}}))
    refused(
        "create",
        "--config",
        str(tmp_path / "c.toml"),
        "--store",
        db,
        needle="a JSON file must be named *.json",
    )
    refused("create", "--config", str(tmp_path), "--store", db, needle="is a directory")
    refused("worlds", "show", str(tmp_path), needle="is a directory; give a world name or a .toml/.json")
    refused("render", str(tmp_path / "c.json"), "-o", str(tmp_path / "x.png"), needle="is not a recording")
    assert not (tmp_path / "x.png").exists()
    (tmp_path / "empty.toml").write_text("")
    refused("worlds", "show", str(tmp_path / "empty.toml"), needle="size_m: required, but not given")
    (tmp_path / "far.toml").write_text(
        "size_m = [6.0, 4.0]\ncylinders = [{ center_m = [9.0, 0.0], radius_m = 0.2 }]\n"
    )
    refused("worlds", "show", str(tmp_path / "far.toml"), needle="cylinders[0].center_m: (9, 0) is outside")


def test_store_messages(tmp_path, trained):
    truncated = tmp_path / "t.db"
    truncated.write_bytes(trained.read_bytes()[:5000])
    refused("runs", "list", "--store", str(truncated), needle="is damaged: truncated or overwritten")
    (tmp_path / "short.toml").write_text("a = 1\n")  # a small file that never was a store
    out = refused("runs", "list", "--store", str(tmp_path / "short.toml"), needle="file is not a database")
    assert "damaged" not in out and (tmp_path / "short.toml").read_text() == "a = 1\n"
    zero = tmp_path / "z.db"
    zero.write_bytes(trained.read_bytes())
    with sqlite3.connect(zero) as connection:
        connection.execute("UPDATE alembic_version SET version_num = '0000'")
    refused("runs", "list", "--store", str(zero), needle="is not one navrl ever made")
    refused("runs", "list", "--store", "mysql://u@localhost/db", needle="pip install mysqlclient")
    refused("runs", "list", "--store", "sqlite://", needle="in-memory database")
    ro = f"sqlite:///file:{trained}?mode=ro&uri=true"
    refused("eval", "t", "--episodes", "1000000", "--store", ro, needle="cannot be written")  # at once


def test_simulator_messages_name_the_full_key(tmp_path):
    refused("rollout", "--set", "dqn.lr=0.1", needle="'dqn.lr' is not a simulator setting")
    refused("rollout", "--set", "lidar.n_beams=0", needle="sim.lidar.n_beams: must be > 0")
    (tmp_path / "e.mcap").write_bytes(b"")
    refused("render", str(tmp_path / "e.mcap"), "-o", str(tmp_path / "e.png"), needle="is empty")


def test_help_shows_brackets():
    code, out = cli("train", "--help")
    assert code == 0 and "[sim.lidar]" in out


# -- 8. a signal after the work is done does not change the exit code --------------------


def test_sigterm_after_the_command_is_done_exits_zero():
    script = (
        "import os, signal, sys, time\n"
        "from navrl.cli import app\n"
        "try:\n"
        "    app(['worlds', 'list', '--json'])\n"
        "except SystemExit as exc:\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    time.sleep(0.2)\n"
        "    raise\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, (proc.returncode, proc.stderr)


@pytest.mark.parametrize(
    "args",
    [
        ["train", "--algo", "foo"],
        ["train", "--set", "dqn.lrr=1"],
        ["create", "--set", "sim.lidar.n_beams=0"],
        ["train", "--init-from", "nowhere"],
    ],
)
def test_a_mistake_in_a_new_runs_settings_leaves_no_store_behind(args, tmp_path):
    db = tmp_path / "new.db"
    code, out = cli(*args, "--store", str(db))
    assert code == 1 and "Traceback" not in out and len(out.strip().splitlines()) == 1, out
    assert not db.exists() and list(tmp_path.iterdir()) == []


HOSTILE_FILES = {
    "list.json": "[1, 2, 3]",
    "gap.toml": "size_m = [6.0, 6.0]\n[random]\nboxes_m = [[0.5, 0.5]]\nwall_gap_m = 100\n",
    "markup.toml": 'name = "[/oops]"\nsize_m = [6.0, 6.0]\n',
    "lab.toml": 'name = "lab"\nsize_m = [6.0, 6.0]\n',
    "lab2.toml": 'name = "lab"\nsize_m = [7.0, 7.0]\n',
    "crowded.json": json.dumps(
        {"size_m": [100, 100], "boxes": [{"center_m": [0, 0], "size_m": [0.1, 0.1]}] * 10_001}
    ),
    "deep.json": "[" * 5000 + "]" * 5000,
    "mixbig.toml": 'sim.worlds = [["boxes", 1e308], ["maze", 1e308]]\n',
    "full.toml": "size_m = [3.0, 3.0]\nboxes = [{ center_m = [0.0, 0.0], size_m = [2.9, 2.9] }]\n",
    "dup.json": '{"train": {"steps": 600}, "train": {"envs": 2}}',
    "wdup.json": '{"size_m": [6, 6], "size_m": [7, 7]}',
}


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["worlds", "show", "list.json"], "must hold a table of settings, got list"),
        (["create", "--world", "list.json"], "must hold a table of settings, got list"),
        (["create", "--world", "gap.toml"], "random.wall_gap_m: 100 m leaves no room"),
        (["worlds", "show", "markup.toml"], "'[/oops]' is not a world name"),
        (["create", "--world", "lab.toml,lab2.toml"], "are both named 'lab'"),
        (["create", "--world", "crowded.json"], "10,001 obstacles; a world holds at most 10,000"),
        (["create", "--config", "deep.json"], "nested too deeply"),
        (["create", "--set", "algo={x=1}"], "algo: expected a name"),
        (["create", "--set", "env=[1]"], "env: expected a name"),
        (["create", "--config", "mixbig.toml"], "must add up to a finite number"),
        (["create", "--set", "sim.lidar.n_beams=1000000"], "must be at most 4,096"),
        (["create", "--world", "full.toml"], "found no start and goal with enough room"),
        (["create", "--config", "dup.json"], "key 'train' is given twice in one object"),
        (["create", "--world", "wdup.json"], "key 'size_m' is given twice in one object"),
        (["create", "--set", 'train.steps=600\nalgo="td3"'], "one setting per --set, on one line"),
        (["train", "--world", "full.toml", "--steps", "100"], "found no start and goal with enough room"),
    ],
)
def test_hostile_world_and_config_files_are_one_line(args, needle, tmp_path, monkeypatch):
    """Each of these was a traceback (or a run stored that could never train) before."""
    for name, text in HOSTILE_FILES.items():
        (tmp_path / name).write_text(text)
    monkeypatch.chdir(tmp_path)
    store = ["--store", str(tmp_path / "s.db")] if args[0] in ("create", "train") else []
    code, out = cli(*args, *store)
    assert code == 1 and needle in out and out.count("\n") == 1, out
    assert not (tmp_path / "s.db").exists()


def test_a_byte_order_mark_and_an_upper_case_suffix_are_read(tmp_path, monkeypatch):
    (tmp_path / "bom.toml").write_bytes(b"\xef\xbb\xbf[train]\nsteps = 600\n")
    (tmp_path / "Cap.TOML").write_text('name = "cap"\nsize_m = [6.0, 6.0]\n')
    monkeypatch.chdir(tmp_path)
    code, out = cli(
        "create", "--config", "bom.toml", "--world", "Cap.TOML", "--store", str(tmp_path / "s.db")
    )
    joined = "".join(out.split())  # the console wraps the long path where the terminal ends, mid-word too
    assert code == 0 and "600steps" in joined and "Cap.TOML" in joined, out
