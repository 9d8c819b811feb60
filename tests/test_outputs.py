"""navrl.outputs: what an output option refuses, symbolic links, modes, and nothing half-written."""

from __future__ import annotations

import os
import re
import sqlite3
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

import navrl.outputs
from navrl.errors import NavrlError
from navrl.outputs import atomic_output, atomic_outputs, check_output
from navrl.store.urls import store_files

pytestmark = pytest.mark.skipif(os.name != "posix", reason="FIFOs, devices and modes are POSIX")

TEMP_NAME = re.compile(r"^\..+\.navrl-[0-9a-f]{8}\.part$")


@pytest.fixture
def umask_022() -> Iterator[None]:
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def refused(path: str | Path, *needles: str, protect: list[Path] | None = None) -> str:
    with pytest.raises(NavrlError) as info:
        check_output(path, protect=protect or [])
    message = str(info.value)
    assert message.startswith(f"cannot write {path}") and "\n" not in message, message
    for needle in needles:
        assert needle in message, message
    return message


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# --- refusals -----------------------------------------------------------------------------


def test_refuses_the_store_and_its_companion_files(tmp_path: Path) -> None:
    db = tmp_path / "s.db"
    with sqlite3.connect(db) as conn:
        conn.execute("create table t (x)")
    files = store_files(f"sqlite:///{db}")
    assert files == [db, tmp_path / "s.db-wal", tmp_path / "s.db-shm", tmp_path / "s.db-journal"]
    for name in ("s.db", "s.db-wal", "s.db-shm", "s.db-journal"):  # whether they exist or not
        refused(tmp_path / name, "the command uses that file itself", protect=files)
    # The same file by another spelling, a symbolic link or a hard link.
    refused(f"{tmp_path}/./s.db", protect=files)
    (tmp_path / "link").symlink_to(db)
    refused(tmp_path / "link", "a link to", "uses that file itself", protect=files)
    os.link(db, tmp_path / "hard")
    refused(tmp_path / "hard", "uses that file itself", protect=files)
    assert check_output(tmp_path / "s.db.png", protect=files) == tmp_path / "s.db.png"


def test_store_files_of_other_databases() -> None:
    assert store_files("sqlite://") == []
    assert store_files("sqlite:///:memory:") == []
    assert store_files("sqlite:///file::memory:?uri=true") == []
    assert store_files("postgresql://me@dbhost/navrl") == []
    assert store_files("sqlite:///file:runs.db?mode=ro&uri=true")[0] == Path("runs.db")
    assert store_files("not a url") == []


def test_refuses_the_input_file(tmp_path: Path) -> None:
    recording = tmp_path / "x.mcap"
    recording.write_bytes(b"mcap")
    refused(recording, "uses that file itself", protect=[recording])
    assert recording.read_bytes() == b"mcap"


def test_refuses_directories_missing_folders_and_a_trailing_slash(tmp_path: Path) -> None:
    refused(tmp_path, "it is a directory")
    refused(f"{tmp_path}/", "it is a directory")
    refused(tmp_path / "missing" / "a.png", f"the directory {tmp_path / 'missing'} does not exist")
    (tmp_path / "plain").write_text("x")
    refused(tmp_path / "plain" / "a.png", f"{tmp_path / 'plain'} is not a directory")
    refused(f"{tmp_path}/x.onnx/", "a name ending in '/' is a directory")
    refused(f"{tmp_path}/plain/", "a name ending in '/'")
    with pytest.raises(NavrlError, match="empty file name"):
        check_output("")
    assert names(tmp_path) == ["plain"]


def test_refuses_devices_and_fifos(tmp_path: Path) -> None:
    if Path("/dev/null").exists():
        refused("/dev/null", "it is not a regular file (a character device)")
        assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    refused(fifo, "it is not a regular file (a FIFO)")
    with pytest.raises(NavrlError, match="FIFO"), atomic_output(fifo):
        pytest.fail("the block must not run")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and names(tmp_path) == ["fifo"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes read-only files")
def test_refuses_a_read_only_file(tmp_path: Path) -> None:
    path = tmp_path / "keep.png"
    path.write_text("x")
    path.chmod(0o444)
    refused(path, "permission denied")


# --- symbolic links -----------------------------------------------------------------------


def test_a_link_is_followed_and_stays_a_link(tmp_path: Path) -> None:
    real = tmp_path / "out" / "real.png"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "link.png"
    link.symlink_to(real)
    assert check_output(link) == real
    with atomic_output(link) as temp:
        assert temp.parent == real.parent and TEMP_NAME.match(temp.name)
        temp.write_text("new")
    assert link.is_symlink() and real.read_text() == "new"
    assert names(real.parent) == ["real.png"]

    dangling = tmp_path / "dangling.png"
    dangling.symlink_to(tmp_path / "out" / "new.png")
    with atomic_output(dangling) as temp:
        temp.write_text("made")
    assert dangling.is_symlink() and (tmp_path / "out" / "new.png").read_text() == "made"

    (tmp_path / "nowhere.png").symlink_to(tmp_path / "gone" / "x.png")
    refused(tmp_path / "nowhere.png", "a link to", "does not exist")
    if Path("/dev/null").exists():
        (tmp_path / "null").symlink_to("/dev/null")
        refused(tmp_path / "null", "a link to /dev/null", "a character device")


# --- writing ------------------------------------------------------------------------------


def test_a_new_file_gets_the_mode_of_a_plain_open(tmp_path: Path, umask_022: None) -> None:
    with atomic_output(tmp_path / "a.png") as temp:
        temp.write_bytes(b"png")
        temp.chmod(0o600)  # as a writer that makes its own 0600 file would
    assert stat.S_IMODE((tmp_path / "a.png").stat().st_mode) == 0o644
    with open(tmp_path / "plain", "w"):
        pass
    assert stat.S_IMODE((tmp_path / "plain").stat().st_mode) == 0o644


def test_a_replaced_file_keeps_its_mode(tmp_path: Path, umask_022: None) -> None:
    path = tmp_path / "private.onnx"
    path.write_text("old")
    path.chmod(0o600)
    with atomic_output(path) as temp:
        temp.write_text("new")
    assert path.read_text() == "new" and stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_a_failed_write_removes_the_temp_and_keeps_the_file(tmp_path: Path, error: type) -> None:
    path = tmp_path / "a.png"
    path.write_text("old")
    with pytest.raises(error), atomic_output(path) as temp:
        temp.write_text("half")
        raise error()
    assert names(tmp_path) == ["a.png"] and path.read_text() == "old"

    with pytest.raises(error), atomic_outputs([tmp_path / "m.onnx", tmp_path / "m.onnx.json"]) as temps:
        for temp in temps:
            temp.write_text("half")
        raise error()
    assert names(tmp_path) == ["a.png"]


def test_a_failed_rename_removes_the_temp_and_keeps_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "a.png"
    path.write_text("old")

    def full_disk(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(navrl.outputs.os, "replace", full_disk)
    with (
        pytest.raises(NavrlError, match=f"^cannot write {path}: No space left on device$"),
        atomic_output(path) as temp,
    ):
        temp.write_text("new")
    assert names(tmp_path) == ["a.png"] and path.read_text() == "old"


def test_two_files_are_both_checked_before_any_work(tmp_path: Path) -> None:
    (tmp_path / "y.onnx").write_text("old model")
    (tmp_path / "y.onnx.json").mkdir()
    ran = False
    with (
        pytest.raises(NavrlError, match=r"y\.onnx\.json: it is a directory"),
        atomic_outputs([tmp_path / "y.onnx", tmp_path / "y.onnx.json"]),
    ):
        ran = True
    assert not ran and names(tmp_path) == ["y.onnx", "y.onnx.json"]
    assert (tmp_path / "y.onnx").read_text() == "old model"


def test_two_files_are_replaced_together_or_not_at_all(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    model, sidecar = tmp_path / "y.onnx", tmp_path / "y.onnx.json"
    model.write_text("old model")
    sidecar.write_text("old sidecar")
    with atomic_outputs([model, sidecar]) as (model_tmp, sidecar_tmp):
        model_tmp.write_text("model 1")
        sidecar_tmp.write_text("sidecar 1")
    assert (model.read_text(), sidecar.read_text()) == ("model 1", "sidecar 1")
    assert names(tmp_path) == ["y.onnx", "y.onnx.json"]

    replace = os.replace

    def second_fails(src: str | Path, dst: str | Path) -> None:
        if Path(dst) == sidecar:
            raise OSError(28, "No space left on device")
        replace(src, dst)

    monkeypatch.setattr(navrl.outputs.os, "replace", second_fails)
    with (
        pytest.raises(NavrlError, match="No space left on device"),
        atomic_outputs([model, sidecar]) as (model_tmp, sidecar_tmp),
    ):
        model_tmp.write_text("model 2")
        sidecar_tmp.write_text("sidecar 2")
    # The model had been replaced; it is put back, so the pair still matches.
    assert (model.read_text(), sidecar.read_text()) == ("model 1", "sidecar 1")
    assert names(tmp_path) == ["y.onnx", "y.onnx.json"]

    model.unlink()
    sidecar.unlink()
    with (
        pytest.raises(NavrlError, match="No space left on device"),
        atomic_outputs([model, sidecar]) as temps,
    ):
        for temp in temps:
            temp.write_text("new")
    assert names(tmp_path) == []  # no model without its sidecar


def test_the_same_file_twice_is_refused(tmp_path: Path) -> None:
    with (
        pytest.raises(NavrlError, match="the same file is named twice"),
        atomic_outputs([tmp_path / "a", tmp_path / "." / "a"]),
    ):
        pass
    assert names(tmp_path) == []
