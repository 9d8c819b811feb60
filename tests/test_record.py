"""Recording evaluations to MCAP (navrl eval --record) and drawing trajectories (navrl render)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from navrl.config import SimConfig, apply_overrides
from navrl.evaluate import eval_seed, evaluate_policy
from navrl.pictures import OUTCOME_COLORS
from navrl.recording import EPISODE_GAP_S, EpisodeTrace, TraceCollector
from navrl.store import Store
from tests.helpers import FAST, cli, full_disk, stored_run

SWINGUP_TOPICS = {
    "/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/force": "foxglove.SceneUpdate",
    "/navrl/step": "navrl.SwingUpStep",
}
FOXGLOVE = {
    "/scene": "foxglove.SceneUpdate",
    "/path": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/pose": "foxglove.PoseInFrame",
    "/scan": "foxglove.LaserScan",
    "/navrl/step": "navrl.Step",
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, str]:
    """A finished dqn run in boxes (layout re-drawn every episode) and a td3 run in pillars
    (fixed), stored without training: recording and rendering need checkpoints, not skill."""
    root = tmp_path_factory.mktemp("runs")
    (root / "fast.toml").write_text(FAST)
    db = str(root / "runs.db")
    for algo, world in (("dqn", "boxes"), ("td3", "pillars")):
        stored_run(db, algo=algo, world=world, steps=1000, name=algo, config=root / "fast.toml")
    return {"db": db}


# -- a small checker for the schema documents: required fields, types, bounds ---------------

_TYPES: dict[str, Any] = {
    "object": dict,
    "array": list,
    "string": str,
    "boolean": bool,
    "integer": int,
    "number": (int, float),
}


def violations(value: Any, schema: dict[str, Any], where: str = "$") -> list[str]:
    if "oneOf" in schema:  # an enum as Foxglove writes one: numeric constants
        constants = [alternative["const"] for alternative in schema["oneOf"]]
        ok = isinstance(value, int) and not isinstance(value, bool) and value in constants
        return [] if ok else [f"{where}: {value!r} is not one of {constants}"]
    kind = schema.get("type")
    wrong = kind is not None and (
        not isinstance(value, _TYPES[kind]) or (kind in ("integer", "number") and isinstance(value, bool))
    )
    if wrong:
        return [f"{where}: expected {kind}, got {type(value).__name__}"]
    found = []
    if "minimum" in schema and value < schema["minimum"]:
        found.append(f"{where}: {value} < {schema['minimum']}")
    if "maximum" in schema and value > schema["maximum"]:
        found.append(f"{where}: {value} > {schema['maximum']}")
    if kind == "object":
        found += [f"{where}.{key}: missing" for key in schema.get("required", []) if key not in value]
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                found += violations(value[key], sub, f"{where}.{key}")
    if kind == "array":
        for i, item in enumerate(value):
            found += violations(item, schema["items"], f"{where}[{i}]")
    return found


def test_the_schema_checker_finds_missing_and_mistyped_fields() -> None:
    from navrl.recording import LASER_SCAN_SCHEMA, SCENE_UPDATE_SCHEMA, step_schema

    scan = {
        "timestamp": {"sec": 1, "nsec": 5},
        "frame_id": "base_link",
        "pose": {"position": {"x": 0, "y": 0, "z": 0.25}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
        "start_angle": -3.14,
        "end_angle": 3.0,
        "ranges": [1.0, 2.5],
        "intensities": [],
    }
    assert violations(scan, LASER_SCAN_SCHEMA) == []
    broken = {**scan, "ranges": [1.0, "far"], "timestamp": {"sec": 1}}
    del broken["frame_id"]
    assert sorted(violations(broken, LASER_SCAN_SCHEMA)) == [
        "$.frame_id: missing",
        "$.ranges[1]: expected number, got str",
        "$.timestamp.nsec: missing",
    ]
    deletion = SCENE_UPDATE_SCHEMA["properties"]["deletions"]["items"]
    delete_all = {"timestamp": {"sec": 0, "nsec": 0}, "type": 1, "id": ""}
    assert violations(delete_all, deletion) == []
    assert violations({**delete_all, "type": 2}, deletion) == ["$.type: 2 is not one of [0, 1]"]
    assert violations({**delete_all, "type": True}, deletion) == ["$.type: True is not one of [0, 1]"]
    schema = step_schema("discrete", {"q_values": "Q"})
    assert "q_values" in schema["required"] and schema["properties"]["action"]["type"] == "integer"
    assert "outcome" not in schema["required"] and "outcome" in schema["properties"]


def _strict_json(data: bytes) -> Any:
    def refuse(name: str) -> None:
        raise ValueError(f"{name} is not JSON")

    return json.loads(data, parse_constant=refuse)


def read_back(path: Path, topics: dict[str, str] = FOXGLOVE) -> dict[str, Any]:
    """Every channel, schema, message and the metadata of a recording, checked as it is read."""
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        channels = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            document = json.loads(schema.data)
            assert document["title"] == schema.name and document["type"] == "object"
            channels[channel.topic] = (schema.name, document)
        assert {topic: name for topic, (name, _) in channels.items()} == topics
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages: dict[str, list[tuple[int, dict]]] = {topic: [] for topic in channels}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            assert message.log_time == message.publish_time
            data = _strict_json(message.data)
            problems = violations(data, channels[channel.topic][1])
            assert not problems, (channel.topic, problems[:5])
            messages[channel.topic].append((message.log_time, data))
    return {"metadata": metadata["navrl"], "messages": messages}


def _eval(db: str, run: str, *extra: str) -> dict[str, Any]:
    code, out = cli("eval", run, "--episodes", "5", "--checkpoint", "last", "--store", db, "--json", *extra)
    assert code == 0, out
    return json.loads(out)


@pytest.mark.parametrize(("run", "extra_name", "width"), [("dqn", "q_values", 7), ("td3", "actor_output", 2)])
def test_a_recording_holds_exactly_the_evaluated_episodes(
    runs: dict[str, str], tmp_path: Path, run: str, extra_name: str, width: int
) -> None:
    db = runs["db"]
    plain = _eval(db, run)
    path = tmp_path / f"{run}.mcap"
    recorded = _eval(db, run, "--record", str(path))
    assert recorded.pop("record") == {"path": str(path), "bytes": path.stat().st_size}
    assert recorded == plain  # recording changes no result
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left behind

    with Store.open(db) as st:
        stored = st.episodes(st.list_evaluations(run)[-1])
    back = read_back(path)
    meta = back["metadata"]
    assert meta["run_name"] == run and meta["checkpoint_step"] == "1000" and meta["navrl_version"]
    assert meta["world"] == ("boxes" if run == "dqn" else "pillars")
    sim = apply_overrides(SimConfig(), {"world": meta["world"]})
    dt_ns = round(sim.robot.control_period_s * 1e9)

    msgs = back["messages"]
    scenes = msgs["/scene"]
    assert len(scenes) == len(stored) == 5
    for _, scene in scenes:
        assert scene["deletions"][0]["type"] == 1  # the previous episode's entities go away
        assert {"walls", "obstacles", "goal", "robot"} <= {e["id"] for e in scene["entities"]}
    steps: dict[int, list[tuple[int, dict]]] = {}
    for t, step in msgs["/navrl/step"]:
        steps.setdefault(step["episode"], []).append((t, step))
    assert sorted(steps) == list(range(len(stored)))
    starts = [t for t, _ in scenes]
    assert starts == sorted(starts) and starts[0] == 0
    tf_times = [t for t, _ in msgs["/tf"]]
    for k, episode in enumerate(stored):
        rows = steps[k]
        t0 = starts[k]
        assert [t for t, _ in rows] == [t0 + j * dt_ns for j in range(1, episode.steps + 1)]
        assert [s["step"] for _, s in rows] == list(range(1, episode.steps + 1))
        last = rows[-1][1]
        assert last["done"] and not any(s["done"] for _, s in rows[:-1])
        assert last["seed"] == episode.seed == eval_seed(0) + k
        assert last["outcome"] == episode.outcome
        assert last["episode_return"] == pytest.approx(episode.episode_return, abs=1e-9)
        assert last["path_length_m"] == pytest.approx(episode.path_length_m, abs=1e-9)
        assert sum(s["reward"] for _, s in rows) == pytest.approx(episode.episode_return, abs=1e-6)
        assert all(len(s[extra_name]) == width for _, s in rows)
        end = t0 + episode.steps * dt_ns
        assert [t for t in tf_times if t0 <= t <= end] == [t0 + j * dt_ns for j in range(episode.steps + 1)]
        if k + 1 < len(stored):
            assert starts[k + 1] == end + round(EPISODE_GAP_S * 1e9)
    for _, scan in msgs["/scan"]:
        assert scan["frame_id"] == "base_link" and len(scan["ranges"]) == sim.lidar.n_beams
        assert min(scan["ranges"]) >= 0.0 and max(scan["ranges"]) <= sim.lidar.max_range_m
    assert len(msgs["/scan"]) == len(msgs["/tf"]) == len(msgs["/pose"]) == sum(e.steps + 1 for e in stored)
    tf = msgs["/tf"][0][1]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "base_link")
    q = tf["rotation"]
    assert q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0, abs=1e-5)


def test_recording_a_stochastic_evaluation_changes_nothing(runs: dict[str, str], tmp_path: Path) -> None:
    plain = _eval(runs["db"], "dqn", "--stochastic")
    recorded = _eval(runs["db"], "dqn", "--stochastic", "--record", str(tmp_path / "s.mcap"))
    recorded.pop("record")
    assert recorded == plain


def test_episodes_are_collected_in_index_order_whichever_robot_ends_first() -> None:
    from navrl.sim import NavEnv
    from tests.helpers import heading_policy

    cfg = apply_overrides(SimConfig(), {"world": "empty"})
    policy = heading_policy(NavEnv(world="empty").obs_layout)
    kept: list[EpisodeTrace] = []
    collector = TraceCollector(sink=kept.append)
    seen = evaluate_policy(policy, cfg, episodes=7, seed=eval_seed(2), parallel=3, observer=collector)
    plain = evaluate_policy(policy, cfg, episodes=7, seed=eval_seed(2), parallel=3)
    assert seen.summary() == plain.summary() and seen.episodes == plain.episodes
    assert [trace.index for trace in kept] == list(range(7))  # robots finish out of order
    for trace, episode in zip(kept, plain.episodes, strict=True):
        assert trace.seed == episode.seed and trace.outcome == episode.outcome
        assert trace.steps == episode.steps and len(trace.ranges_m) == episode.steps + 1
        assert float(np.sum(trace.rewards)) == pytest.approx(episode.episode_return)
        assert np.hypot(*np.diff(trace.poses[:, :2], axis=0).T).sum() == pytest.approx(
            episode.path_length_m, rel=1e-6
        )


# -- navrl render ------------------------------------------------------------------------------


def _has_color(image: np.ndarray, hex_color: str, tol: float = 0.04) -> bool:
    rgb = np.array([int(hex_color[i : i + 2], 16) / 255 for i in (1, 3, 5)])
    return bool((np.abs(image[..., :3] - rgb).max(axis=-1) < tol).any())


def _check_png(path: Path, counts: dict[str, int]) -> None:
    from matplotlib.image import imread

    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    for outcome, n in counts.items():
        if n:
            assert _has_color(image, OUTCOME_COLORS[outcome]), outcome


def test_render_a_run_and_a_recording(runs: dict[str, str], tmp_path: Path) -> None:
    db = runs["db"]
    with Store.open(db) as st:
        before = len(st.list_evaluations("dqn"))
    code, out = cli(
        "render", "dqn", "-o", str(tmp_path / "dqn.png"), "--episodes", "4", "--store", db, "--json"
    )
    assert code == 0, out
    summary = json.loads(out)
    assert summary["layout"] == "panels" and summary["episodes"] == 4 and sum(summary["counts"].values()) == 4
    _check_png(tmp_path / "dqn.png", summary["counts"])
    with Store.open(db) as st:
        assert len(st.list_evaluations("dqn")) == before  # render stores nothing

    recording = tmp_path / "td3.mcap"
    _eval(db, "td3", "--record", str(recording))
    code, out = cli("render", str(recording), "-o", str(tmp_path / "td3.png"), "--json")
    assert code == 0, out
    summary = json.loads(out)
    assert summary["layout"] == "overlay" and summary["episodes"] == 5 and summary["world"] == "pillars"
    _check_png(tmp_path / "td3.png", summary["counts"])
    code, out = cli("render", str(recording), "-o", str(tmp_path / "two.png"), "--episodes", "2")
    assert code == 0 and "wrote" in out and "2 episodes in pillars" in out


# -- bad input -------------------------------------------------------------------------------


def _unwritable_dir(tmp_path: Path) -> Path:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    if not _cannot_create_in(ro):  # root ignores permissions: try a read-only system directory
        if os.path.isdir("/sys") and _cannot_create_in(Path("/sys")):
            return Path("/sys")
        pytest.skip("no unwritable directory for this user")
    return ro


def _cannot_create_in(directory: Path) -> bool:
    probe = directory / ".navrl-probe"
    try:
        probe.touch()
    except OSError:
        return True
    probe.unlink()
    return False


@pytest.mark.parametrize("where", ["missing", "file", "readonly"])
def test_an_unwritable_record_path_fails_first_and_stores_nothing(
    runs: dict[str, str], tmp_path: Path, where: str
) -> None:
    db = runs["db"]
    if where == "missing":
        target = tmp_path / "nowhere" / "ep.mcap"
    elif where == "file":
        (tmp_path / "plain").write_text("x")
        target = tmp_path / "plain" / "ep.mcap"
    else:
        target = _unwritable_dir(tmp_path) / "ep.mcap"
    with Store.open(db) as st:
        before = len(st.list_evaluations("dqn"))
    code, out = cli("eval", "dqn", "--episodes", "2", "--record", str(target), "--store", db)
    assert code == 1, out
    assert "cannot write" in out and "Traceback" not in out and len(out.strip().splitlines()) == 1
    assert not target.exists()
    with Store.open(db) as st:
        assert len(st.list_evaluations("dqn")) == before
    if target.parent.is_dir() and target.parent != Path("/sys"):
        assert not any(p.name.endswith(".part") for p in target.parent.iterdir())


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (None, "does not exist"),
        (b"definitely not an mcap file", "not a navrl MCAP recording"),
        (b"\x89MCAP0\r\n" + b"\x00" * 40, "cannot read"),
    ],
)
def test_render_refuses_a_missing_or_broken_recording(
    tmp_path: Path, make: bytes | None, message: str
) -> None:
    path = tmp_path / "in.mcap"
    if make is not None:
        path.write_bytes(make)
    code, out = cli("render", str(path), "-o", str(tmp_path / "out.png"))
    assert code == 1, out
    assert message in out and "Traceback" not in out and len(out.strip().splitlines()) == 1
    assert not (tmp_path / "out.png").exists()
    assert [p.name for p in tmp_path.iterdir()] == ([] if make is None else ["in.mcap"])


def test_render_refuses_an_unknown_run_and_run_options_for_a_recording(
    runs: dict[str, str], tmp_path: Path
) -> None:
    code, out = cli("render", "nobody", "-o", str(tmp_path / "x.png"), "--store", runs["db"])
    assert code == 1 and "nobody" in out and len(out.strip().splitlines()) == 1
    code, out = cli("render", "x.mcap", "-o", str(tmp_path / "x.png"), "--world", "maze")
    assert code == 1 and "--world" in out and len(out.strip().splitlines()) == 1


def test_a_failure_after_the_episodes_leaves_no_file_and_no_evaluation(
    runs: dict[str, str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from navrl.errors import NavrlError
    from navrl.evaluate import evaluate_checkpoint

    def refuse(*args: Any, **kwargs: Any) -> None:
        raise NavrlError("the store is busy")

    target = tmp_path / "ep.mcap"
    with Store.open(runs["db"]) as st:
        before = len(st.list_evaluations("dqn"))
        monkeypatch.setattr(st, "add_evaluation", refuse)
        with pytest.raises(NavrlError, match="busy"):
            evaluate_checkpoint(st, "dqn", which="last", episodes=2, record=target)
        monkeypatch.undo()
        assert len(st.list_evaluations("dqn")) == before
    assert list(tmp_path.iterdir()) == []


def test_an_evaluation_the_store_refuses_is_shown_then_refused_in_one_line(
    runs: dict[str, str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from navrl.store import StoreFullError

    def full(*args: Any, **kwargs: Any) -> None:
        raise StoreFullError("store x: the disk that holds it is full")

    with Store.open(runs["db"]) as st:
        before = len(st.list_evaluations("dqn"))
    monkeypatch.setattr(Store, "add_evaluation", full)
    code, out = cli("eval", "dqn", "--episodes", "2", "--json", "--store", runs["db"])
    assert code == 1 and out.strip().splitlines()[-1].startswith(
        "error: this evaluation is not stored: store x"
    )
    shown = json.loads(out[: out.rindex("error:")])
    assert shown["episodes"] == 2 and 0.0 <= shown["success_rate"] <= 1.0
    code, out = cli(
        "eval", "dqn", "--episodes", "2", "--record", str(tmp_path / "ep.mcap"), "--store", runs["db"]
    )
    assert code == 1 and "success rate" in out and f"nor is the recording {tmp_path / 'ep.mcap'}" in out
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    with Store.open(runs["db"]) as st:
        assert len(st.list_evaluations("dqn")) == before


def test_a_recording_onto_a_full_disk_is_one_line_and_leaves_nothing(
    runs: dict[str, str], tmp_path: Path
) -> None:
    with Store.open(runs["db"]) as st:
        before = len(st.list_evaluations("dqn"))
    with full_disk(tmp_path / "disk") as disk:
        code, out = cli(
            "eval", "dqn", "--episodes", "2", "--record", str(disk / "ep.mcap"), "--store", runs["db"]
        )
        assert code == 1 and "No space left on device" in out and len(out.strip().splitlines()) == 1, out
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]
    with Store.open(runs["db"]) as st:
        assert len(st.list_evaluations("dqn")) == before


# -- outputs that must not be written ----------------------------------------------------------


def test_no_output_replaces_the_store_or_the_recording(runs: dict[str, str], tmp_path: Path) -> None:
    db = runs["db"]
    with Store.open(db) as st:
        before = len(st.list_evaluations("dqn"))
    store_bytes = Path(db).read_bytes()
    for output in (db, f"{db}-wal", f"{db}-shm"):
        code, out = cli("eval", "dqn", "--episodes", "1", "--record", output, "--store", db)
        assert code == 1 and "the command uses that file itself" in out and len(out.strip().splitlines()) == 1
        code, out = cli("render", "dqn", "--episodes", "1", "-o", output, "--store", db)
        assert code == 1 and "the command uses that file itself" in out, out
    assert Path(db).read_bytes() == store_bytes
    with Store.open(db) as st:
        assert len(st.list_evaluations("dqn")) == before

    recording = tmp_path / "x.mcap"
    code, out = cli("eval", "td3", "--episodes", "1", "--record", str(recording), "--store", db)
    assert code == 0 and f"recorded 1 episode to {recording}" in out, out
    kept, store_bytes = recording.read_bytes(), Path(db).read_bytes()  # that evaluation is stored
    code, out = cli("render", str(recording), "-o", str(recording))
    assert code == 1 and "the command uses that file itself" in out, out
    (tmp_path / "link.png").symlink_to(recording)
    code, out = cli("render", str(recording), "-o", str(tmp_path / "link.png"))
    assert code == 1 and "a link to" in out and "uses that file itself" in out, out
    code, out = cli("render", str(recording), "-o", db, "--store", db)  # the store, though unused
    assert code == 1 and "the command uses that file itself" in out, out
    code, out = cli("render", str(recording), "-o", str(tmp_path / "one.png"))
    assert code == 0 and "1 episode in pillars" in out, out
    assert recording.read_bytes() == kept and Path(db).read_bytes() == store_bytes


@pytest.mark.parametrize("output", ["dir/", "fifo", "/dev/null"])
def test_a_special_record_path_is_refused(runs: dict[str, str], tmp_path: Path, output: str) -> None:
    if output == "fifo":
        os.mkfifo(tmp_path / "fifo")
    if output == "/dev/null" and not Path(output).exists():
        pytest.skip("no /dev/null")
    target = output if output.startswith("/") else f"{tmp_path}/{output}"
    code, out = cli("eval", "dqn", "--episodes", "1", "--record", target, "--store", runs["db"])
    assert code == 1 and "cannot write" in out and len(out.strip().splitlines()) == 1, out
    assert sorted(p.name for p in tmp_path.iterdir()) == (["fifo"] if output == "fifo" else [])


def _synthetic_traces(n: int) -> list[EpisodeTrace]:
    from navrl.sim.worlds import Box

    return [
        EpisodeTrace(
            index=k,
            seed=k,
            boxes=(Box((0.3 * k, 0.0), (0.3, 0.3)),),  # a layout per episode: one panel each
            cylinders=(),
            goal_m=(1.0, 0.0),
            poses=np.array([[-1.0, 0.0, 0.0], [0.0, 0.2, 0.0]]),
            outcome="success",
            episode_return=1.0,
            path_length_m=1.0,
        )
        for k in range(n)
    ]


def _assert_inside_and_clear(fig, artists: list[Any]) -> None:
    """Each artist lies within the figure and overlaps no map."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    maps = [ax.get_window_extent(renderer) for ax in fig.axes if ax.has_data()]
    for artist in artists:
        box = artist.get_window_extent(renderer)
        assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1, (artist, box, fig.bbox)
        assert fig.bbox.y0 <= box.y0 and box.y1 <= fig.bbox.y1, (artist, box, fig.bbox)
        assert not any(box.overlaps(m) for m in maps), artist


TITLE = "run 12 (a-long-run-name-here), checkpoint at 100,000 steps: 2 test episodes in the world"


@pytest.mark.parametrize(
    ("world", "episodes"), [("corridor", 2), ("corridor", 5), ("boxes", 2), ("boxes", 9)]
)
def test_panels_keep_the_title_and_the_legend_inside_the_figure(world: str, episodes: int) -> None:
    import matplotlib.pyplot as plt

    from navrl.pictures import trajectories_figure
    from navrl.sim.worlds import get_world

    fig = trajectories_figure(get_world(world), _synthetic_traces(episodes), goal_radius_m=0.3, title=TITLE)
    try:
        assert len(fig.legends) == 1
        _assert_inside_and_clear(fig, [fig._suptitle, fig.legends[0]])
    finally:
        plt.close(fig)


def test_a_tall_world_keeps_its_title_inside_the_figure() -> None:
    import dataclasses

    import matplotlib.pyplot as plt

    from navrl.pictures import trajectories_figure
    from navrl.sim.worlds import get_world

    tall = dataclasses.replace(
        get_world("corridor"), size_m=(2.4, 10.0), boxes=()
    )  # as a world file could be
    fig = trajectories_figure(tall, _synthetic_traces(1), goal_radius_m=0.3, title=TITLE)
    try:
        _assert_inside_and_clear(fig, [fig.axes[0].title])
    finally:
        plt.close(fig)


def test_a_swingup_recording_shows_cart_pole_and_force_and_draws_back(tmp_path: Path) -> None:
    db = str(tmp_path / "s.db")
    stored_run(db, algo="dqn", steps=500, name="swing", env="swingup", overrides=["train.eval_episodes=1"])
    plain = _eval(db, "swing")
    path = tmp_path / "swing.mcap"
    recorded = _eval(db, "swing", "--record", str(path))
    assert recorded.pop("record")["path"] == str(path) and recorded == plain
    with Store.open(db) as st:
        stored = st.episodes(st.list_evaluations("swing")[-1])
        cfg = st.get_run("swing").config["swingup"]
    back = read_back(path, SWINGUP_TOPICS)
    meta, msgs = back["metadata"], back["messages"]
    assert meta["env"] == "swingup" and json.loads(meta["plant"])["dt_s"] == 0.02
    dt_ns = 20_000_000
    scenes = msgs["/scene"]
    assert len(scenes) == len(stored) == 5
    for _, scene in scenes:
        entities = {e["id"]: e for e in scene["entities"]}
        assert entities["cart"]["frame_id"] == "cart" and entities["pole"]["frame_id"] == "pole"
        assert entities["cart"]["frame_locked"] and entities["pole"]["frame_locked"]
    steps: dict[int, list[dict]] = {}
    for _, step in msgs["/navrl/step"]:
        steps.setdefault(step["episode"], []).append(step)
    forces = cfg["discrete_forces_n"]
    tf = msgs["/tf"]
    for k, episode in enumerate(stored):
        rows = steps[k]
        assert len(rows) == episode.steps and rows[-1]["outcome"] == episode.outcome
        assert sum(s["reward"] for s in rows) == pytest.approx(episode.episode_return, abs=1e-6)
        assert all(s["force_n"] == forces[s["action"]] for s in rows)
        assert all(-math.pi < s["theta_rad"] <= math.pi for s in rows)
    # Two transforms per state: world -> cart (x) and cart -> pole (θ about +y).
    cart = [(t, m) for t, m in tf if m["child_frame_id"] == "cart"]
    pole = [(t, m) for t, m in tf if m["child_frame_id"] == "pole"]
    assert len(cart) == len(pole) == sum(e.steps + 1 for e in stored)
    first = steps[0][0]
    t1 = scenes[0][0] + dt_ns
    (cart_1,) = [m for t, m in cart if t == t1]
    (pole_1,) = [m for t, m in pole if t == t1]
    assert cart_1["translation"]["x"] == pytest.approx(first["x_m"], abs=1e-4)
    q = pole_1["rotation"]
    assert q["x"] == q["z"] == 0.0
    assert math.cos(2 * math.atan2(q["y"], q["w"]) - first["theta_rad"]) == pytest.approx(1.0, abs=1e-9)
    arrows = [m["entities"][0]["arrows"] for _, m in msgs["/force"]]
    assert len(arrows) == len(cart) and any(arrows)

    png = tmp_path / "swing.png"
    code, out = cli("render", str(path), "-o", str(png), "--episodes", "3")
    assert code == 0, out
    assert "3 episodes in swingup" in out and png.stat().st_size > 10_000
