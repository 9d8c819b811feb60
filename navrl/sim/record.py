"""Evaluation episodes as MCAP files that Foxglove plays, and read back for pictures.

A recording is one MCAP file (zstd-compressed chunks) of JSON messages, each channel with a
``jsonschema`` schema; the Foxglove ones use Foxglove's well-known schema names, so its 3D,
plot and raw-message panels understand them without configuration:

=============  =========================  ==================================================
topic          schema                     what it holds
=============  =========================  ==================================================
/scene         foxglove.SceneUpdate       the map of an episode at its start: walls, obstacles
                                          (cubes, cylinders), goal disk, start, a label, the
                                          robot body (locked to base_link); it deletes the
                                          previous episode's entities
/path          foxglove.SceneUpdate       the trajectory so far, as line strips of up to
                                          PATH_CHUNK_STEPS steps (entities path/0, path/1 …)
/tf            foxglove.FrameTransform    world → base_link: the robot's pose
/pose          foxglove.PoseInFrame       the same pose in the world frame
/scan          foxglove.LaserScan         the lidar as the policy saw it (m, base_link frame)
/navrl/step    navrl.Step                 per step: episode, seed, action, command, reward,
                                          Q-values or actor output; the outcome on the last
=============  =========================  ==================================================

Time is simulated time: one step is ``robot.control_period_s``; episodes follow one another
in episode order, :data:`EPISODE_GAP_S` apart, from time 0; log and publish times are that
time in ns. A metadata record ``navrl`` names the run, checkpoint, world and settings.

The file is written beside its path under a temporary name and appears, renamed, only when
the recording is committed (:mod:`navrl.outputs`). This module takes plain data (a config,
arrays, a NavSim's state); it knows nothing of learners or the store.
"""

from __future__ import annotations

import json
import math
from bisect import bisect_right
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from navrl.config import SimConfig
from navrl.errors import NavrlError
from navrl.outputs import PathLike, atomic_output, cannot_write
from navrl.sim.bullet import OBSTACLE_HALF_HEIGHT_M, SCAN_HEIGHT_M
from navrl.sim.robot import beam_angles
from navrl.sim.worlds import Box, Cylinder, World, get_world, layout_shapes

if TYPE_CHECKING:
    from navrl.sim.env import NavSim

EPISODE_GAP_S = 1.0
"""Simulated time between the last step of an episode and the start of the next (s)."""
PATH_CHUNK_STEPS = 25
"""Steps per /path line strip; each step republishes only its strip, so a recording grows
linearly with episode length."""
WALL_HEIGHT_M = 0.5
"""Height the walls are drawn with (m)."""
OBSTACLE_HEIGHT_M = 2 * OBSTACLE_HALF_HEIGHT_M
"""Height the obstacles are drawn with (m)."""
ROBOT_HEIGHT_M = 0.2
"""Height the robot body is drawn with (m)."""
WORLD_FRAME = "world"
ROBOT_FRAME = "base_link"
SCENE, PATH, TF, POSE, SCAN, STEP = "/scene", "/path", "/tf", "/pose", "/scan", "/navrl/step"
METADATA_NAME = "navrl"
STEP_SCHEMA = "navrl.Step"

_WALL_RGBA = (0.23, 0.23, 0.23, 1.0)
_OBSTACLE_RGBA = (0.55, 0.43, 0.27, 1.0)
_GOAL_RGBA = (0.17, 0.63, 0.17, 0.5)
_START_RGBA = (0.5, 0.5, 0.5, 0.8)
_ROBOT_RGBA = (0.12, 0.47, 0.71, 1.0)
_TEXT_RGBA = (1.0, 1.0, 1.0, 1.0)

# ---------------------------------------------------------------------------------------
# Schemas: JSON Schema documents with Foxglove's field names; every field is required.
# ---------------------------------------------------------------------------------------

_NUMBER: dict[str, Any] = {"type": "number"}
_INTEGER: dict[str, Any] = {"type": "integer"}
_BOOLEAN: dict[str, Any] = {"type": "boolean"}
_STRING: dict[str, Any] = {"type": "string"}


def _object(title: str | None, properties: dict[str, Any], description: str = "") -> dict[str, Any]:
    """An object schema whose properties are all required."""
    schema: dict[str, Any] = {"type": "object"}
    if title:
        schema["title"] = title
    if description:
        schema["description"] = description
    schema["properties"] = properties
    schema["required"] = list(properties)
    return schema


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


def _enum(title: str, *names: str) -> dict[str, Any]:
    """An enum as Foxglove's schemas write one: ``oneOf`` numeric constants 0, 1, … with their
    names (Foxglove turns them into the named constants its panels show)."""
    return {"title": title, "oneOf": [{"title": name, "const": i} for i, name in enumerate(names)]}


_TIME = _object(
    "time",
    {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
)
_DURATION = _object(
    "duration", {"sec": _INTEGER, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}
)
_VECTOR3 = _object("foxglove.Vector3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
_POINT3 = _object("foxglove.Point3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
_QUATERNION = _object("foxglove.Quaternion", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER, "w": _NUMBER})
_POSE = _object("foxglove.Pose", {"position": _VECTOR3, "orientation": _QUATERNION})
_COLOR = _object("foxglove.Color", {"r": _NUMBER, "g": _NUMBER, "b": _NUMBER, "a": _NUMBER})
_KEY_VALUE = _object("foxglove.KeyValuePair", {"key": _STRING, "value": _STRING})
_ARROW = _object(
    "foxglove.ArrowPrimitive",
    {
        "pose": _POSE,
        "shaft_length": _NUMBER,
        "shaft_diameter": _NUMBER,
        "head_length": _NUMBER,
        "head_diameter": _NUMBER,
        "color": _COLOR,
    },
)
_CUBE = _object("foxglove.CubePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
_SPHERE = _object("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
_CYLINDER = _object(
    "foxglove.CylinderPrimitive",
    {"pose": _POSE, "size": _VECTOR3, "bottom_scale": _NUMBER, "top_scale": _NUMBER, "color": _COLOR},
)
_LINE = _object(
    "foxglove.LinePrimitive",
    {
        "type": _enum("foxglove.LineType", "LINE_STRIP", "LINE_LOOP", "LINE_LIST"),
        "pose": _POSE,
        "thickness": _NUMBER,
        "scale_invariant": _BOOLEAN,
        "points": _array(_POINT3),
        "color": _COLOR,
        "colors": _array(_COLOR),
        "indices": _array({"type": "integer", "minimum": 0}),
    },
)
_TRIANGLES = _object(
    "foxglove.TriangleListPrimitive",
    {
        "pose": _POSE,
        "points": _array(_POINT3),
        "color": _COLOR,
        "colors": _array(_COLOR),
        "indices": _array({"type": "integer", "minimum": 0}),
    },
)
_TEXT = _object(
    "foxglove.TextPrimitive",
    {
        "pose": _POSE,
        "billboard": _BOOLEAN,
        "font_size": _NUMBER,
        "scale_invariant": _BOOLEAN,
        "color": _COLOR,
        "text": _STRING,
    },
)
_MODEL = _object(
    "foxglove.ModelPrimitive",
    {
        "pose": _POSE,
        "scale": _VECTOR3,
        "color": _COLOR,
        "override_color": _BOOLEAN,
        "url": _STRING,
        "media_type": _STRING,
        "data": {"type": "string", "contentEncoding": "base64"},
    },
)
_PRIMITIVES = {
    "arrows": _ARROW,
    "cubes": _CUBE,
    "spheres": _SPHERE,
    "cylinders": _CYLINDER,
    "lines": _LINE,
    "triangles": _TRIANGLES,
    "texts": _TEXT,
    "models": _MODEL,
}
_ENTITY = _object(
    "foxglove.SceneEntity",
    {
        "timestamp": _TIME,
        "frame_id": _STRING,
        "id": _STRING,
        "lifetime": _DURATION,
        "frame_locked": _BOOLEAN,
        "metadata": _array(_KEY_VALUE),
        **{name: _array(item) for name, item in _PRIMITIVES.items()},
    },
)
_DELETION = _object(
    "foxglove.SceneEntityDeletion",
    {
        "timestamp": _TIME,
        "type": _enum("foxglove.SceneEntityDeletionType", "MATCHING_ID", "ALL"),
        "id": _STRING,
    },
)
SCENE_UPDATE_SCHEMA = _object(
    "foxglove.SceneUpdate",
    {"deletions": _array(_DELETION), "entities": _array(_ENTITY)},
    "An update to the entities displayed in a 3D scene",
)
FRAME_TRANSFORM_SCHEMA = _object(
    "foxglove.FrameTransform",
    {
        "timestamp": _TIME,
        "parent_frame_id": _STRING,
        "child_frame_id": _STRING,
        "translation": _VECTOR3,
        "rotation": _QUATERNION,
    },
    "A transform between two reference frames in 3D space",
)
POSE_IN_FRAME_SCHEMA = _object(
    "foxglove.PoseInFrame",
    {"timestamp": _TIME, "frame_id": _STRING, "pose": _POSE},
    "A timestamped pose for an object or reference frame in 3D space",
)
LASER_SCAN_SCHEMA = _object(
    "foxglove.LaserScan",
    {
        "timestamp": _TIME,
        "frame_id": _STRING,
        "pose": _POSE,
        "start_angle": _NUMBER,
        "end_angle": _NUMBER,
        "ranges": _array({"type": "number", "minimum": 0}),
        "intensities": _array(_NUMBER),
    },
    "A single scan from a planar laser range-finder (angles CCW about +z, ranges in m)",
)


def step_schema(action: str, extras: dict[str, str]) -> dict[str, Any]:
    """The navrl.Step schema for an action mode ('discrete' / 'continuous') and the policy's
    extras (name -> description, each an array of numbers)."""
    if action == "discrete":
        action_schema: dict[str, Any] = {
            "type": "integer",
            "minimum": 0,
            "description": "Index into the discrete action table (metadata discrete_actions)",
        }
    else:
        action_schema = {
            "type": "array",
            "items": {"type": "number", "minimum": -1, "maximum": 1},
            "description": "The [-1, 1]^2 action: (a0 + 1) / 2 picks v in [v_min, v_max], a1 · ω_max is ω",
        }
    schema = _object(
        STEP_SCHEMA,
        {
            "timestamp": _TIME,
            "episode": {"type": "integer", "minimum": 0, "description": "Episode index in the evaluation"},
            "seed": {"type": "integer", "minimum": 0, "description": "The episode's env seed"},
            "step": {"type": "integer", "minimum": 1, "description": "Steps taken so far in the episode"},
            "action": action_schema,
            "command": _object(
                None,
                {"v_mps": _NUMBER, "omega_radps": _NUMBER},
                "The wheel command the action gave: forward speed (m/s), turn rate (rad/s, CCW)",
            ),
            "reward": {"type": "number", "description": "Reward of this step"},
            "cumulative_return": {"type": "number", "description": "Sum of the rewards so far"},
            "distance_to_goal_m": {"type": "number", "minimum": 0, "description": "After this step (m)"},
            "done": {"type": "boolean", "description": "Whether this step ended the episode"},
            **{
                name: {"type": "array", "items": _NUMBER, "description": description}
                for name, description in extras.items()
            },
        },
        "One control step of an evaluation episode: the action taken from the observation one "
        "control period earlier (the extras were computed from that observation) and its result",
    )
    schema["properties"].update(
        {
            "outcome": {"type": "string", "description": "Last step only: success, collision or timeout"},
            "episode_return": {"type": "number", "description": "Last step only: the episode's return"},
            "path_length_m": {"type": "number", "minimum": 0, "description": "Last step only (m)"},
        }
    )
    return schema


# ---------------------------------------------------------------------------------------
# Episodes as plain data
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeTrace:
    """One evaluation episode, step by step (arena frame, m and rad). Shapes: ``T`` steps."""

    index: int
    """Episode index in the evaluation (episode k uses env seed eval_seed + k)."""
    seed: int
    boxes: tuple[Box, ...]
    """The episode's box obstacles, fixed and random (not the perimeter walls)."""
    cylinders: tuple[Cylinder, ...]
    goal_m: tuple[float, float]
    poses: np.ndarray
    """(T + 1, 3) x, y, yaw; row 0 is the start."""
    outcome: str
    episode_return: float
    path_length_m: float
    ranges_m: np.ndarray | None = None
    """(T + 1, B) measured lidar ranges (what the policy saw); None when not kept."""
    actions: np.ndarray | None = None
    """(T,) action indices or (T, 2) [-1, 1] actions."""
    commands: np.ndarray | None = None
    """(T, 2) v (m/s), ω (rad/s)."""
    rewards: np.ndarray | None = None
    """(T,)."""
    distances_m: np.ndarray | None = None
    """(T,) distance to the goal after each step."""
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    """Policy outputs per step, name -> (T, K): q_values (DQN) or actor_output (TD3)."""

    @property
    def steps(self) -> int:
        return len(self.poses) - 1


class _TraceBuilder:
    def __init__(self, index: int, seed: int, sim: NavSim, robot: int) -> None:
        boxes, cylinders = layout_shapes(sim.world, sim.layouts[robot])  # type: ignore[arg-type]
        self.index, self.seed = index, seed
        self.boxes = tuple(boxes[len(sim.world.walls) :])
        self.cylinders = tuple(cylinders)
        self.goal = (float(sim.goal_x[robot]), float(sim.goal_y[robot]))
        self.poses = [(float(sim.x[robot]), float(sim.y[robot]), float(sim.yaw[robot]))]
        self.ranges = [sim.ranges_NB[robot].copy()]
        self.actions: list[Any] = []
        self.commands: list[tuple[float, float]] = []
        self.rewards: list[float] = []
        self.distances: list[float] = []
        self.extras: dict[str, list[np.ndarray]] = {}

    def step(
        self, sim: NavSim, robot: int, action: Any, extras: dict[str, np.ndarray], reward: float
    ) -> None:
        self.poses.append((float(sim.x[robot]), float(sim.y[robot]), float(sim.yaw[robot])))
        self.ranges.append(sim.ranges_NB[robot].copy())
        self.actions.append(np.asarray(action).copy())
        self.commands.append((float(sim.last_v[robot]), float(sim.last_w[robot])))
        self.rewards.append(float(reward))
        self.distances.append(float(sim.dist[robot]))
        for name, value in extras.items():
            self.extras.setdefault(name, []).append(np.asarray(value, dtype=np.float64).reshape(-1))

    def build(self, outcome: str, episode_return: float, path_length_m: float) -> EpisodeTrace:
        return EpisodeTrace(
            index=self.index,
            seed=self.seed,
            boxes=self.boxes,
            cylinders=self.cylinders,
            goal_m=self.goal,
            poses=np.asarray(self.poses, dtype=np.float64),
            outcome=outcome,
            episode_return=episode_return,
            path_length_m=path_length_m,
            ranges_m=np.asarray(self.ranges, dtype=np.float64),
            actions=np.asarray(self.actions),
            commands=np.asarray(self.commands, dtype=np.float64).reshape(-1, 2),
            rewards=np.asarray(self.rewards, dtype=np.float64),
            distances_m=np.asarray(self.distances, dtype=np.float64),
            extras={name: np.asarray(rows) for name, rows in self.extras.items()},
        )


class TraceCollector:
    """Builds an :class:`EpisodeTrace` of every episode while ``evaluate_policy`` runs it.

    It is a ``navrl.evaluate.EpisodeObserver``: it reads the NavSim's arrays at each reset
    and step. Episodes finish out of order (16 run side by side); finished traces are handed
    to ``sink`` in episode order as soon as all earlier ones are done, or kept in
    ``traces`` when there is no sink.
    """

    def __init__(self, sink: Callable[[EpisodeTrace], None] | None = None) -> None:
        self.sink = sink
        self.traces: list[EpisodeTrace] = []
        self._running: dict[int, _TraceBuilder] = {}
        self._finished: dict[int, EpisodeTrace] = {}
        self._next = 0

    def episode_started(self, episode: int, seed: int, sim: NavSim, robot: int) -> None:
        self._running[episode] = _TraceBuilder(episode, seed, sim, robot)

    def stepped(
        self, episode: int, sim: NavSim, robot: int, action: Any, extras: dict[str, np.ndarray], reward: float
    ) -> None:
        self._running[episode].step(sim, robot, action, extras, reward)

    def episode_ended(self, episode: int, outcome: str, episode_return: float, path_length_m: float) -> None:
        self._finished[episode] = self._running.pop(episode).build(outcome, episode_return, path_length_m)
        while self._next in self._finished:
            trace = self._finished.pop(self._next)
            self._next += 1
            if self.sink is None:
                self.traces.append(trace)
            else:
                self.sink(trace)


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


class McapRecording:
    """An MCAP recording being written, episode by episode, in episode order.

    Opening checks ``path`` and creates the temporary file (:func:`navrl.outputs.atomic_output`),
    so a path that cannot be written fails before any episode runs; ``protect`` names the files
    the recording must not replace (the run store). Use it as a context manager: on a clean
    exit the file is finished and renamed onto ``path``; on an error the temporary file is
    removed and ``path`` untouched.
    ``metadata`` (plain values) goes into the ``navrl`` metadata record beside the settings
    the recording reads from ``sim_config``; ``extras`` names the policy outputs each step
    carries (name -> description).
    """

    def __init__(
        self,
        path: PathLike,
        sim_config: SimConfig,
        *,
        metadata: dict[str, Any] | None = None,
        extras: dict[str, str] | None = None,
        protect: Iterable[PathLike] = (),
    ) -> None:
        from mcap.writer import CompressionType, Writer

        from navrl import __version__

        self.path = Path(path)
        self.config = sim_config
        self.world = get_world(sim_config.world)
        self.episodes = 0
        self.extras = dict(extras or {})
        self._dt_ns = round(sim_config.robot.control_period_s * 1e9)
        self._gap_ns = round(EPISODE_GAP_S * 1e9)
        self._next_ns = 0
        self._finished = False
        angles = beam_angles(sim_config.lidar)
        self._angles = (float(angles[0]), float(angles[-1]))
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
            for topic, schema in (
                (SCENE, SCENE_UPDATE_SCHEMA),
                (PATH, SCENE_UPDATE_SCHEMA),
                (TF, FRAME_TRANSFORM_SCHEMA),
                (POSE, POSE_IN_FRAME_SCHEMA),
                (SCAN, LASER_SCAN_SCHEMA),
                (STEP, step_schema(sim_config.action, self.extras)),
            ):
                self._channels[topic] = self._channel(topic, schema)
                self._sequence[topic] = 0
            info = {
                "navrl_version": __version__,
                **(metadata or {}),
                "world": self.world.name,
                "world_size_m": list(self.world.size_m),
                "random_obstacles": self.world.n_random,
                "action": sim_config.action,
                "discrete_actions": [list(a) for a in sim_config.discrete_actions],
                "control_period_s": sim_config.robot.control_period_s,
                "episode_gap_s": EPISODE_GAP_S,
                "robot_radius_m": sim_config.robot.radius_m,
                "goal_radius_m": sim_config.task.goal_radius_m,
                "max_steps": sim_config.task.max_steps,
                "lidar_beams": sim_config.lidar.n_beams,
                "lidar_fov_rad": sim_config.lidar.fov_rad,
                "lidar_max_range_m": sim_config.lidar.max_range_m,
                "lidar_noise_std_m": sim_config.lidar.noise_std_m,
            }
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

    def __enter__(self) -> McapRecording:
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
        if not self._stream.closed:
            self._stream.close()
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

    def write_episode(self, trace: EpisodeTrace) -> None:
        """Append one episode (episodes must come in index order, without gaps)."""
        if trace.index != self.episodes:
            raise ValueError(
                f"episodes are recorded in order: expected episode {self.episodes}, got {trace.index}"
            )
        if trace.ranges_m is None or trace.actions is None or trace.commands is None or trace.rewards is None:
            raise ValueError("a recorded trace needs ranges, actions, commands and rewards")
        t0 = self._next_ns
        self._add(SCENE, t0, self._scene(trace, t0))
        self._add(PATH, t0, {"deletions": [_delete_all(t0)], "entities": []})
        cumulative = 0.0
        for j in range(trace.steps + 1):
            t = t0 + j * self._dt_ns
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
        self._next_ns = t0 + trace.steps * self._dt_ns + self._gap_ns
        self.episodes += 1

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
            _entity(
                "start",
                t,
                metadata=meta,
                cylinders=[_cylinder(sx, sy, r, 0.01, _START_RGBA)],
                cubes=[
                    {
                        "pose": _pose(
                            sx + 0.6 * r * math.cos(syaw), sy + 0.6 * r * math.sin(syaw), 0.01, syaw
                        ),
                        "size": _xyz(0.8 * r, 0.1 * r, 0.02),
                        "color": _rgba(_START_RGBA),
                    }
                ],
            ),
            _entity("label", t, metadata=meta, texts=[label]),
            _entity(
                "robot",
                t,
                frame_id=ROBOT_FRAME,
                cylinders=[_cylinder(0.0, 0.0, r, ROBOT_HEIGHT_M, _ROBOT_RGBA)],
                cubes=[
                    {
                        "pose": _pose(0.6 * r, 0.0, ROBOT_HEIGHT_M + 0.01),
                        "size": _xyz(0.8 * r, 0.2 * r, 0.02),
                        "color": _rgba(_TEXT_RGBA),
                    }
                ],
            ),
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


# ---------------------------------------------------------------------------------------
# Reading back
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Recording:
    """What :func:`read_recording` gets back from a file: its metadata, world and episodes."""

    metadata: dict[str, str]
    world: World
    """The arena (its size and walls); obstacles are in each trace."""
    goal_radius_m: float
    traces: list[EpisodeTrace]


def _yaw_of(q: dict[str, float]) -> float:
    return 2.0 * math.atan2(float(q["z"]), float(q["w"]))


_MCAP_MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes every MCAP file starts (and ends) with."""


def read_recording(path: str | Path, *, max_episodes: int | None = None) -> Recording:
    """Episodes back from a file written by :class:`McapRecording` (/scene, /tf, /navrl/step).

    Traces carry poses, obstacles, goal, actions, rewards and outcome (not the scans).
    A missing file, or one that is not a navrl MCAP recording, raises NavrlError.
    """
    p = Path(path)
    if p.is_dir():
        raise NavrlError(f"recording '{p}' is a directory; give a .mcap file")
    if not p.is_file():
        raise NavrlError(f"recording '{p}' does not exist")
    size = p.stat().st_size
    try:
        with p.open("rb") as f:
            head = f.read(len(_MCAP_MAGIC))
    except OSError as exc:
        raise NavrlError(f"cannot read recording '{p}': {exc.strerror or exc}") from None
    if head != _MCAP_MAGIC:
        what = "is empty" if size == 0 else "does not start like an MCAP file"
        raise NavrlError(f"recording '{p}' {what}: it is not a navrl MCAP recording")
    try:
        return _read(p, max_episodes)
    except NavrlError:
        raise
    except Exception as exc:  # the mcap reader and malformed JSON raise many types
        detail = str(exc) or type(exc).__name__
        raise NavrlError(f"cannot read '{p}' as a navrl MCAP recording: {detail}") from None


def _read(p: Path, max_episodes: int | None) -> Recording:
    from mcap.reader import make_reader

    with p.open("rb") as stream:
        reader = make_reader(stream)
        metadata = next((dict(m.metadata) for m in reader.iter_metadata() if m.name == METADATA_NAME), None)
        if metadata is None:
            raise NavrlError(f"'{p}' is an MCAP file but not a navrl recording (no navrl metadata)")
        starts: list[int] = []
        scenes: list[dict[str, Any]] = []
        poses: list[tuple[int, float, float, float]] = []
        steps: dict[int, list[dict[str, Any]]] = {}
        for _, channel, message in reader.iter_messages(topics=[SCENE, TF, STEP]):
            data = json.loads(message.data)
            if channel.topic == SCENE:
                starts.append(message.log_time)
                scenes.append(data)
            elif channel.topic == TF:
                t = data["translation"]
                poses.append((message.log_time, float(t["x"]), float(t["y"]), _yaw_of(data["rotation"])))
            else:
                steps.setdefault(int(data["episode"]), []).append(data)
    if not scenes:
        raise NavrlError(f"'{p}' holds no episodes")
    world = World(name=metadata.get("world", "?"), size_m=tuple(json.loads(metadata["world_size_m"])))
    by_episode: list[list[tuple[float, float, float]]] = [[] for _ in scenes]
    order = sorted(range(len(starts)), key=starts.__getitem__)
    sorted_starts = [starts[i] for i in order]
    for t, x, y, yaw in sorted(poses):
        k = bisect_right(sorted_starts, t) - 1
        if k >= 0:
            by_episode[order[k]].append((x, y, yaw))
    traces = []
    for scene, path in zip(scenes, by_episode, strict=True):
        trace = _trace_from(scene, path, steps)
        traces.append(trace)
        if max_episodes is not None and len(traces) >= max_episodes:
            break
    return Recording(
        metadata=metadata,
        world=world,
        goal_radius_m=float(json.loads(metadata.get("goal_radius_m", "0.3"))),
        traces=traces,
    )


def _trace_from(
    scene: dict[str, Any], path: list[tuple[float, float, float]], steps: dict[int, list[dict[str, Any]]]
) -> EpisodeTrace:
    entities = {e["id"]: e for e in scene["entities"]}
    obstacles, goal = entities["obstacles"], entities["goal"]
    meta = {kv["key"]: kv["value"] for kv in obstacles["metadata"]}
    index = int(meta["episode"])
    boxes = tuple(
        Box(
            (float(c["pose"]["position"]["x"]), float(c["pose"]["position"]["y"])),
            (float(c["size"]["x"]), float(c["size"]["y"])),
            _yaw_of(c["pose"]["orientation"]),
        )
        for c in obstacles["cubes"]
    )
    cylinders = tuple(
        Cylinder(
            (float(c["pose"]["position"]["x"]), float(c["pose"]["position"]["y"])), float(c["size"]["x"]) / 2
        )
        for c in obstacles["cylinders"]
    )
    g = goal["cylinders"][0]["pose"]["position"]
    rows = sorted(steps.get(index, []), key=lambda s: s["step"])
    last = rows[-1] if rows else {}
    return EpisodeTrace(
        index=index,
        seed=int(meta["seed"]),
        boxes=boxes,
        cylinders=cylinders,
        goal_m=(float(g["x"]), float(g["y"])),
        poses=np.asarray(path, dtype=np.float64).reshape(-1, 3),
        outcome=str(last.get("outcome", "unknown")),
        episode_return=float(last.get("episode_return", math.nan)),
        path_length_m=float(last.get("path_length_m", math.nan)),
        actions=np.asarray([s["action"] for s in rows]) if rows else None,
        commands=np.asarray([[s["command"]["v_mps"], s["command"]["omega_radps"]] for s in rows]).reshape(
            -1, 2
        ),
        rewards=np.asarray([s["reward"] for s in rows], dtype=np.float64),
    )
