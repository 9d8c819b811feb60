"""McapRecording: evaluation episodes written as an MCAP file, committed into place when complete."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

import numpy as np

from navrl.config import SimConfig
from navrl.outputs import PathLike, atomic_output, cannot_write
from navrl.recording.schemas import (
    _GOAL_RGBA,
    _OBSTACLE_RGBA,
    _PRIMITIVES,
    _ROBOT_RGBA,
    _START_RGBA,
    _TEXT_RGBA,
    _WALL_RGBA,
    EPISODE_GAP_S,
    FRAME_TRANSFORM_SCHEMA,
    LASER_SCAN_SCHEMA,
    METADATA_NAME,
    OBSTACLE_HEIGHT_M,
    PATH,
    PATH_CHUNK_STEPS,
    POSE,
    POSE_IN_FRAME_SCHEMA,
    ROBOT_FRAME,
    ROBOT_HEIGHT_M,
    SCAN,
    SCENE,
    SCENE_UPDATE_SCHEMA,
    STEP,
    TF,
    WALL_HEIGHT_M,
    WORLD_FRAME,
    step_schema,
)
from navrl.recording.trace import EpisodeTrace
from navrl.sim.bullet import SCAN_HEIGHT_M
from navrl.sim.robot import beam_angles
from navrl.sim.worlds import Box, World, get_world

# ---------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------


def _time(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _r(v: float, digits: int = 4) -> float:
    return round(float(v), digits)


def _xyz(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": _r(x), "y": _r(y), "z": _r(z)}


def _yaw_quaternion(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": _r(math.sin(yaw / 2), 6), "w": _r(math.cos(yaw / 2), 6)}


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> dict[str, Any]:
    return {"position": _xyz(x, y, z), "orientation": _yaw_quaternion(yaw)}


def _rgba(c: tuple[float, float, float, float]) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


def _cube(b: Box, height: float, color: tuple[float, float, float, float]) -> dict[str, Any]:
    return {
        "pose": _pose(b.center_m[0], b.center_m[1], height / 2, b.yaw_rad),
        "size": _xyz(b.size_m[0], b.size_m[1], height),
        "color": _rgba(color),
    }


def _cube_at(
    center: tuple[float, float, float],
    size: tuple[float, float, float],
    color: tuple[float, float, float, float],
) -> dict[str, Any]:
    """An axis-aligned cube of ``size`` (m) centred at ``center`` in its entity's frame."""
    return {"pose": _pose(*center), "size": _xyz(*size), "color": _rgba(color)}


def _cylinder(
    x: float, y: float, radius: float, height: float, color: tuple[float, float, float, float], z: float = 0.0
) -> dict[str, Any]:
    return {
        "pose": _pose(x, y, z + height / 2),
        "size": _xyz(2 * radius, 2 * radius, height),
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": _rgba(color),
    }


def _entity(
    entity_id: str, t_ns: int, *, frame_id: str = WORLD_FRAME, metadata: dict[str, str] | None = None, **prims
) -> dict[str, Any]:
    entity: dict[str, Any] = {
        "timestamp": _time(t_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": frame_id != WORLD_FRAME,
        "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
    }
    for name in _PRIMITIVES:
        entity[name] = prims.get(name, [])
    return entity


def _delete_all(t_ns: int) -> dict[str, Any]:
    return {"timestamp": _time(t_ns), "type": 1, "id": ""}


def _sim_metadata(sim_config: SimConfig, world: World) -> dict[str, Any]:
    """What a recording's metadata says of the world, the robot, the task and the lidar."""
    return {
        "world": world.name,
        "world_size_m": list(world.size_m),
        "random_obstacles": world.n_random,
        "action": sim_config.action,
        "discrete_actions": [list(a) for a in sim_config.discrete_actions],
        "control_period_s": sim_config.robot.control_period_s,
        "robot_radius_m": sim_config.robot.radius_m,
        "goal_radius_m": sim_config.task.goal_radius_m,
        "max_steps": sim_config.task.max_steps,
        "lidar_beams": sim_config.lidar.n_beams,
        "lidar_fov_rad": sim_config.lidar.fov_rad,
        "lidar_max_range_m": sim_config.lidar.max_range_m,
        "lidar_noise_std_m": sim_config.lidar.noise_std_m,
    }


def _start_entity(x: float, y: float, yaw: float, r: float, t: int, meta: dict[str, str]) -> dict[str, Any]:
    """The start pose: a disc of the robot's size and a tick along its heading."""
    tick = {
        "pose": _pose(x + 0.6 * r * math.cos(yaw), y + 0.6 * r * math.sin(yaw), 0.01, yaw),
        "size": _xyz(0.8 * r, 0.1 * r, 0.02),
        "color": _rgba(_START_RGBA),
    }
    return _entity("start", t, metadata=meta, cylinders=[_cylinder(x, y, r, 0.01, _START_RGBA)], cubes=[tick])


def _robot_entity(r: float, t: int) -> dict[str, Any]:
    """The robot's body, locked to its own frame, with a white stripe forward."""
    stripe = {
        "pose": _pose(0.6 * r, 0.0, ROBOT_HEIGHT_M + 0.01),
        "size": _xyz(0.8 * r, 0.2 * r, 0.02),
        "color": _rgba(_TEXT_RGBA),
    }
    body = _cylinder(0.0, 0.0, r, ROBOT_HEIGHT_M, _ROBOT_RGBA)
    return _entity("robot", t, frame_id=ROBOT_FRAME, cylinders=[body], cubes=[stripe])


class McapFile:
    """An MCAP file being written, episode by episode, committed into place when complete.

    Opening checks ``path`` and creates the temporary file (:func:`navrl.outputs.atomic_output`),
    so a path that cannot be written fails before any episode runs; ``protect`` names the files
    the recording must not replace (the run store). Use it as a context manager: on a clean
    exit the file is finished and renamed onto ``path``; on an error the temporary file is
    removed and ``path`` untouched. ``channels`` are (topic, JSON schema) pairs; ``info``
    (plain values) is the ``navrl`` metadata record. Subclasses write episodes with
    :meth:`_add`, at simulated times that :meth:`_episode_times` hands out.
    """

    def __init__(
        self,
        path: PathLike,
        channels: Iterable[tuple[str, dict[str, Any]]],
        info: dict[str, Any],
        *,
        dt_s: float,
        protect: Iterable[PathLike] = (),
    ) -> None:
        from mcap.writer import CompressionType, Writer

        from navrl import __version__

        self.path = Path(path)
        self.episodes = 0
        self._dt_ns = round(dt_s * 1e9)
        self._gap_ns = round(EPISODE_GAP_S * 1e9)
        self._next_ns = 0
        self._finished = False
        self._output = atomic_output(path, protect=protect)
        try:
            self._stream: IO[bytes] = open(self._output.temp, "wb")  # noqa: SIM115 (finish or discard closes it)
        except OSError as exc:
            self._output.discard()
            raise cannot_write(self.path, exc) from None
        try:
            self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library=f"navrl {__version__}")
            self._schema_ids: dict[str, int] = {}
            self._channels: dict[str, int] = {}
            self._sequence: dict[str, int] = {}
            for topic, schema in channels:
                self._channels[topic] = self._channel(topic, schema)
                self._sequence[topic] = 0
            info = {"navrl_version": __version__, **info, "episode_gap_s": EPISODE_GAP_S}
            self._writer.add_metadata(METADATA_NAME, {k: _text(v) for k, v in info.items()})
        except BaseException:
            self.discard()
            raise

    def _channel(self, topic: str, schema: dict[str, Any]) -> int:
        name = schema["title"]
        if name not in self._schema_ids:
            self._schema_ids[name] = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
        return self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=self._schema_ids[name]
        )

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.discard()
            return
        try:
            self.finish()
        except BaseException:
            self.discard()
            raise
        self._output.commit()

    def discard(self) -> None:
        """Remove the temporary file; ``path`` stays as it was."""
        try:
            if not self._stream.closed:
                self._stream.close()  # flushes what is buffered: fails again on a full disk
        except OSError:
            pass  # the file goes anyway
        self._output.discard()

    def finish(self) -> None:
        """Write the summary and close the temporary file (the rename waits for the exit)."""
        if self._finished:
            return
        try:
            self._writer.finish()
            self._stream.close()
        except OSError as exc:
            raise cannot_write(self.path, exc) from None
        self._finished = True

    def _add(self, topic: str, t_ns: int, message: dict[str, Any]) -> None:
        data = json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
        seq = self._sequence[topic]
        self._sequence[topic] = seq + 1
        try:
            self._writer.add_message(
                self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns, sequence=seq
            )
        except OSError as exc:
            raise cannot_write(self.path, exc) from None

    def _episode_times(self, index: int, steps: int) -> list[int]:
        """The times (ns) of the ``steps + 1`` states of episode ``index``, which must be the
        next one; the one after it starts :data:`EPISODE_GAP_S` after its last step."""
        if index != self.episodes:
            raise ValueError(f"episodes are recorded in order: expected episode {self.episodes}, got {index}")
        t0 = self._next_ns
        self._next_ns = t0 + steps * self._dt_ns + self._gap_ns
        self.episodes += 1
        return [t0 + j * self._dt_ns for j in range(steps + 1)]


class McapRecording(McapFile):
    """Navigation episodes (:class:`~navrl.recording.trace.EpisodeTrace`) as an MCAP file: the
    topics of :mod:`navrl.recording`. ``metadata`` (plain values) goes into the ``navrl``
    metadata record beside the settings the recording reads from ``sim_config``; ``extras``
    names the policy outputs each step carries (name -> description)."""

    def __init__(
        self,
        path: PathLike,
        sim_config: SimConfig,
        *,
        metadata: dict[str, Any] | None = None,
        extras: dict[str, str] | None = None,
        protect: Iterable[PathLike] = (),
    ) -> None:
        self.config = sim_config
        self.world = get_world(sim_config.world)
        self.extras = dict(extras or {})
        angles = beam_angles(sim_config.lidar)
        self._angles = (float(angles[0]), float(angles[-1]))
        channels = (
            (SCENE, SCENE_UPDATE_SCHEMA),
            (PATH, SCENE_UPDATE_SCHEMA),
            (TF, FRAME_TRANSFORM_SCHEMA),
            (POSE, POSE_IN_FRAME_SCHEMA),
            (SCAN, LASER_SCAN_SCHEMA),
            (STEP, step_schema(sim_config.action, self.extras)),
        )
        info = {**(metadata or {}), **_sim_metadata(sim_config, self.world)}
        super().__init__(path, channels, info, dt_s=sim_config.robot.control_period_s, protect=protect)

    def write_episode(self, trace: EpisodeTrace) -> None:
        """Append one episode (episodes must come in index order, without gaps)."""
        if trace.ranges_m is None or trace.actions is None or trace.commands is None or trace.rewards is None:
            raise ValueError("a recorded trace needs ranges, actions, commands and rewards")
        times = self._episode_times(trace.index, trace.steps)
        t0 = times[0]
        self._add(SCENE, t0, self._scene(trace, t0))
        self._add(PATH, t0, {"deletions": [_delete_all(t0)], "entities": []})
        cumulative = 0.0
        for j, t in enumerate(times):
            x, y, yaw = (float(v) for v in trace.poses[j])
            stamp = _time(t)
            self._add(
                TF,
                t,
                {
                    "timestamp": stamp,
                    "parent_frame_id": WORLD_FRAME,
                    "child_frame_id": ROBOT_FRAME,
                    "translation": _xyz(x, y, 0.0),
                    "rotation": _yaw_quaternion(yaw),
                },
            )
            self._add(POSE, t, {"timestamp": stamp, "frame_id": WORLD_FRAME, "pose": _pose(x, y, 0.0, yaw)})
            self._add(SCAN, t, self._scan(trace.ranges_m[j], stamp))
            if j == 0:
                continue
            self._add(PATH, t, self._path(trace, j, t))
            cumulative += float(trace.rewards[j - 1])
            self._add(STEP, t, self._step(trace, j, stamp, cumulative))

    def _scene(self, trace: EpisodeTrace, t: int) -> dict[str, Any]:
        cfg = self.config
        meta = {"episode": str(trace.index), "seed": str(trace.seed)}
        sx, sy, syaw = (float(v) for v in trace.poses[0])
        gx, gy = trace.goal_m
        h = self.world.size_m[1]
        r = cfg.robot.radius_m
        label = {
            "pose": _pose(0.0, h / 2 + 0.4, 0.5),
            "billboard": True,
            "font_size": 0.3,
            "scale_invariant": False,
            "color": _rgba(_TEXT_RGBA),
            "text": f"episode {trace.index} (seed {trace.seed})",
        }
        entities = [
            _entity("walls", t, cubes=[_cube(b, WALL_HEIGHT_M, _WALL_RGBA) for b in self.world.walls]),
            _entity(
                "obstacles",
                t,
                metadata=meta,
                cubes=[_cube(b, OBSTACLE_HEIGHT_M, _OBSTACLE_RGBA) for b in trace.boxes],
                cylinders=[
                    _cylinder(c.center_m[0], c.center_m[1], c.radius_m, OBSTACLE_HEIGHT_M, _OBSTACLE_RGBA)
                    for c in trace.cylinders
                ],
            ),
            _entity(
                "goal",
                t,
                metadata=meta,
                cylinders=[_cylinder(gx, gy, cfg.task.goal_radius_m, 0.02, _GOAL_RGBA)],
                spheres=[
                    {"pose": _pose(gx, gy, 0.3), "size": _xyz(0.12, 0.12, 0.12), "color": _rgba(_GOAL_RGBA)}
                ],
            ),
            _start_entity(sx, sy, syaw, r, t, meta),
            _entity("label", t, metadata=meta, texts=[label]),
            _robot_entity(r, t),
        ]
        return {"deletions": [_delete_all(t)], "entities": entities}

    def _scan(self, ranges_B: np.ndarray, stamp: dict[str, int]) -> dict[str, Any]:
        top = self.config.lidar.max_range_m
        ranges = np.round(np.clip(np.nan_to_num(ranges_B, nan=top, posinf=top, neginf=0.0), 0.0, top), 3)
        return {
            "timestamp": stamp,
            "frame_id": ROBOT_FRAME,
            "pose": _pose(0.0, 0.0, SCAN_HEIGHT_M),
            "start_angle": self._angles[0],
            "end_angle": self._angles[1],
            "ranges": ranges.tolist(),
            "intensities": [],
        }

    def _path(self, trace: EpisodeTrace, j: int, t: int) -> dict[str, Any]:
        chunk = (j - 1) // PATH_CHUNK_STEPS
        points = trace.poses[chunk * PATH_CHUNK_STEPS : j + 1]
        line = {
            "type": 0,
            "pose": _pose(0.0, 0.0, 0.0),
            "thickness": 0.03,
            "scale_invariant": False,
            "points": [_xyz(px, py, 0.02) for px, py, _ in points.tolist()],
            "color": _rgba(_ROBOT_RGBA),
            "colors": [],
            "indices": [],
        }
        return {"deletions": [], "entities": [_entity(f"path/{chunk}", t, lines=[line])]}

    def _step(self, trace: EpisodeTrace, j: int, stamp: dict[str, int], cumulative: float) -> dict[str, Any]:
        action = trace.actions[j - 1]  # type: ignore[index]
        v, w = trace.commands[j - 1]  # type: ignore[index]
        done = j == trace.steps
        message: dict[str, Any] = {
            "timestamp": stamp,
            "episode": trace.index,
            "seed": trace.seed,
            "step": j,
            "action": int(action)
            if self.config.action == "discrete"
            else [_r(a, 6) for a in np.ravel(action)],
            "command": {"v_mps": _r(v, 6), "omega_radps": _r(w, 6)},
            "reward": float(trace.rewards[j - 1]),  # type: ignore[index]
            "cumulative_return": cumulative,
            "distance_to_goal_m": _r(trace.distances_m[j - 1], 6) if trace.distances_m is not None else 0.0,
            "done": done,
        }
        for name in self.extras:
            values = trace.extras.get(name)
            message[name] = [] if values is None else [_r(q, 6) for q in values[j - 1]]
        if done:
            message["outcome"] = trace.outcome
            message["episode_return"] = trace.episode_return
            message["path_length_m"] = trace.path_length_m
        return message


def _text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)
