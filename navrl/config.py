"""Every setting of navrl: frozen dataclasses, one field per setting, each with a docstring.

A field's docstring (the string literal under it) is its one-line help text. Configs are
built from plain dicts (stored as JSON, read from TOML), overridden by ``key=value``
strings with dotted keys (``lidar.n_beams=24``), and validated on construction: a bad
value raises :class:`~navrl.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import difflib
import functools
import hashlib
import inspect
import itertools
import math
import re
import textwrap
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from navrl.errors import ConfigError, require

C = TypeVar("C")

# ---------------------------------------------------------------------------------------
# Machinery: docstrings, dict round trip, overrides
# ---------------------------------------------------------------------------------------


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of dataclass ``cls``."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as plain JSON/TOML-friendly data (tuples become lists)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        return value

    return plain(cfg)


def describe(cls: type, prefix: str = "", defaults: Any = None) -> list[dict[str, Any]]:
    """Every leaf setting of dataclass ``cls``: dotted key, type, default and docstring.

    Nested defaults come from the parent's default instance, not the nested class: a
    RunConfig's DQN settings default to the navigation-tuned values of ``RunConfig().dqn``.
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    defaults = cls() if defaults is None else defaults
    rows: list[dict[str, Any]] = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            rows += describe(tp, f"{prefix}{f.name}.", getattr(defaults, f.name))
            continue
        rows.append(
            {
                "key": f"{prefix}{f.name}",
                "type": _type_name(tp),
                "default": to_dict(getattr(defaults, f.name)),
                "help": docs.get(f.name, ""),
            }
        )
    return rows


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested settings as {dotted key: value}."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _unknown_key(key: str, known: Iterable[str], where: str) -> ConfigError:
    close = difflib.get_close_matches(key, list(known), n=1)
    hint = f"; did you mean '{where}{close[0]}'?" if close else ""
    return ConfigError(f"unknown setting '{where}{key}'{hint}")


def _coerce_union(value: Any, tp: Any, path: str) -> Any:
    args = typing.get_args(tp)
    if type(None) in args and (
        value is None or (str not in args and isinstance(value, str) and value.lower() in ("none", "null"))
    ):
        return None  # TOML has no null: --set max_grad_norm=none means None
    errors = []
    for arg in args:
        if arg is type(None):
            continue
        try:
            return _coerce(value, arg, path)
        except ConfigError as exc:
            errors.append(str(exc))
    raise ConfigError(errors[0] if len(errors) == 1 else f"{path}: expected {_type_name(tp)}, got {value!r}")


def _coerce_tuple(value: Any, tp: Any, path: str) -> tuple:
    args = typing.get_args(tp)
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{path}: expected a list, got {value!r}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_coerce(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(f"{path}: expected a list of {len(args)} values, got {value!r}")
    return tuple(_coerce(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))


def _coerce(value: Any, tp: Any, path: str) -> Any:
    """Check ``value`` against the annotation ``tp``; convert lists to tuples, ints to floats."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a table of settings, got {value!r}")
        return from_dict(tp, value, prefix=f"{path}.")
    if origin in (typing.Union, types.UnionType):
        return _coerce_union(value, tp, path)
    if origin is tuple:
        return _coerce_tuple(value, tp, path)
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise ConfigError(f"{path}: must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        if not -(2**63) <= value < 2**63:  # what a 64-bit integer column (and numpy) holds
            raise ConfigError(f"{path}: {value:.3g} is too large (at most {2**63 - 1:,})")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        try:
            number = float(value)
        except OverflowError:  # an integer too large for a float (10**400)
            number = math.inf
        if not math.isfinite(number):
            raise ConfigError(f"{path}: expected a finite number, got {value!r}")
        return number
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{path}: unsupported annotation {tp!r}")  # a bug in navrl, not user input


def from_dict(cls: type[C], data: Mapping[str, Any], *, prefix: str = "") -> C:
    """Build dataclass ``cls`` from plain data; missing keys keep their defaults."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    kwargs = {}
    for key, value in data.items():
        if key not in names:
            raise _unknown_key(key, names, prefix)
        kwargs[key] = _coerce(value, hints[key], f"{prefix}{key}")
    required = [
        f.name
        for f in dataclasses.fields(cls)  # type: ignore[arg-type]
        if f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
        and f.name not in kwargs
    ]
    if required:
        raise ConfigError(f"{prefix}{required[0]}: required, but not given")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if prefix and not str(exc).startswith(prefix):
            raise ConfigError(f"{prefix}{exc}") from None
        raise


def file_sha256(path: str | Path) -> str:
    """The sha256 of a file's bytes, read a megabyte at a time (a world file the run keeps,
    an exported model)."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's pairs as a dict, refusing a key given twice (json keeps the last one
    silently; TOML refuses it itself)."""
    data: dict[str, Any] = {}
    for key, value in pairs:
        if key in data:
            raise ValueError(f"key {key!r} is given twice in one object")
        data[key] = value
    return data


def read_settings_file(path: Path, what: str) -> dict[str, Any]:
    """The table a settings file holds: JSON when its name ends in ``.json`` (any case), else
    TOML; a byte-order mark is skipped, a JSON key given twice and a file nested too deeply to
    be settings are refused. Every failure is one NavrlError that names ``what`` and the file."""
    import json

    from navrl.errors import NavrlError

    text = ""
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark, as some editors write, is skipped
        as_json = path.suffix.lower() == ".json"
        data = json.loads(text, object_pairs_hook=unique_keys) if as_json else tomllib.loads(text)
    except (OSError, UnicodeDecodeError) as exc:
        raise NavrlError(f"cannot read {what} '{path}': {exc}") from None
    except RecursionError:
        raise NavrlError(f"{what} '{path}' is nested too deeply to be settings") from None
    except json.JSONDecodeError as exc:
        raise NavrlError(f"{what} '{path}' is not valid JSON: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        hint = " (a JSON file must be named *.json)" if text.lstrip().startswith("{") else ""
        raise NavrlError(f"{what} '{path}' is not valid TOML: {exc}{hint}") from None
    except ValueError as exc:  # unique_keys: a JSON key given twice
        raise NavrlError(f"{what} '{path}' is not valid settings: {exc}") from None
    if not isinstance(data, dict):
        raise NavrlError(f"{what} '{path}' must hold a table of settings, got {type(data).__name__}")
    return data


def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML literal (``24``, ``0.5``, ``true``, ``[1, 2]``) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``key=value`` strings as {dotted key: parsed value} (values as :func:`parse_value`)."""
    pairs: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override '{item}' is not of the form key=value")
        if "\n" in item or "\r" in item:  # TOML would read the rest as settings of its own
            raise ConfigError(f"override {item!r}: one setting per --set, on one line")
        pairs[key.strip()] = parse_value(text.strip())
    return pairs


def _set_dotted(data: dict[str, Any], dotted: str, value: Any, prefix: str = "") -> None:
    """Set ``data[a][b][c] = value`` for ``a.b.c``; unknown keys raise with a suggestion.

    A table value (``dqn={lr=0.1}``) merges into the table it replaces: the keys it names
    change, the others keep the values they had (the run defaults, a config file's)."""
    node, parts = data, dotted.split(".")
    for depth, part in enumerate(parts):
        where = prefix + ".".join(parts[:depth]) + ("." if depth else "")
        if not isinstance(node, dict) or part not in node:
            raise _unknown_key(part, node if isinstance(node, dict) else (), where)
        if depth < len(parts) - 1:
            node = node[part]
        elif isinstance(value, Mapping) and isinstance(node[part], dict):
            _deep_update(node[part], copy.deepcopy(dict(value)))
        else:
            node[part] = value
    if prefix + dotted == "sim.world" and isinstance(node, dict) and node.get("worlds"):
        node["worlds"] = []  # one world named after a mix (--world over a config file's): it wins


def apply_overrides(cfg: C, overrides: Mapping[str, Any] | Iterable[str], *, prefix: str = "") -> C:
    """A copy of ``cfg`` with dotted-key overrides applied and validated.

    ``overrides`` is a mapping ``{"lidar.n_beams": 24}`` or ``key=value`` strings; ``prefix``
    (``"sim."``) is where ``cfg`` sits in a run's config, for the keys that errors name.
    """
    pairs = overrides if isinstance(overrides, Mapping) else parse_overrides(overrides)
    data = to_dict(cfg)
    for dotted, value in pairs.items():
        _set_dotted(data, dotted, value, prefix)
    return from_dict(type(cfg), data, prefix=prefix)


# ---------------------------------------------------------------------------------------
# The simulator
# ---------------------------------------------------------------------------------------

OUTCOMES = ("success", "collision", "timeout")
"""How an episode ends (the simulator's ``info["outcome"]``, the store's episode rows)."""

#: The default discrete action table, as (v / v_max, ω / ω_max): five turn rates at full
#: speed, then the tightest turns to the right and to the left at a fifth of it (0.1 m/s, a
#: 5 cm radius). Not on the spot: with (0, ±1) a greedy policy could stop for good, spinning
#: until the timeout — most of the DQN defaults' failures (tuning seeds 101 / 102 in boxes:
#: 96.5 / 97.5% test success with them, 99.5 / 99.5% without; in the maze most timeouts).
DEFAULT_DISCRETE_ACTIONS: tuple[tuple[float, float], ...] = (
    (1.0, -1.0),
    (1.0, -0.5),
    (1.0, 0.0),
    (1.0, 0.5),
    (1.0, 1.0),
    (0.2, -1.0),
    (0.2, 1.0),
)


MAX_LATENCY_STEPS = 20
"""The longest control latency navrl simulates (control periods)."""


@dataclass(frozen=True)
class RobotConfig:
    """A kinematic differential-drive robot with a round footprint."""

    radius_m: float = 0.15
    """Footprint radius (m); collision is contact of this disc with any wall or obstacle."""
    v_min_mps: float = 0.0
    """Lowest forward speed (m/s); negative allows reversing, above 0 the robot never stops (a
    deterministic TD3 policy can otherwise park for good: generalist.toml sets 0.1)."""
    v_max_mps: float = 0.5
    """Highest forward speed (m/s)."""
    omega_max_radps: float = 2.0
    """Highest turn rate (rad/s), both directions."""
    control_period_s: float = 0.1
    """Time one action is held (s): one env step."""
    latency_steps: int = 0
    """Control periods between a command and its effect (the robot keeps its previous command,
    standing still at an episode's start); 0: at once."""
    actuation_noise: float = 0.0
    """Relative standard deviation of Gaussian noise on the applied v and ω, drawn every step."""
    slip: float = 0.0
    """Fraction of the commanded motion lost to wheel slip (v and ω both scaled by 1 - slip)."""

    def __post_init__(self) -> None:
        require(self.radius_m > 0, "radius_m", f"must be > 0, got {self.radius_m}")
        require(
            0 <= self.latency_steps <= MAX_LATENCY_STEPS,
            "latency_steps",
            f"must be in 0..{MAX_LATENCY_STEPS}, got {self.latency_steps}",
        )
        require(
            0 <= self.actuation_noise <= 1,
            "actuation_noise",
            f"must be in [0, 1], got {self.actuation_noise}",
        )
        require(0 <= self.slip < 1, "slip", f"must be in [0, 1), got {self.slip}")
        require(self.v_max_mps > 0, "v_max_mps", f"must be > 0, got {self.v_max_mps}")
        require(
            self.v_min_mps < self.v_max_mps,
            "v_min_mps",
            f"must be below v_max_mps ({self.v_max_mps}), got {self.v_min_mps}",
        )
        require(self.omega_max_radps > 0, "omega_max_radps", f"must be > 0, got {self.omega_max_radps}")
        require(self.control_period_s > 0, "control_period_s", f"must be > 0, got {self.control_period_s}")


MAX_BEAMS = 4096
"""Most lidar beams: far more than a real 2D lidar's (360–3,600), and still a scan pybullet
traces in milliseconds."""


@dataclass(frozen=True)
class LidarConfig:
    """A planar scanning range finder at the robot's centre."""

    n_beams: int = 36
    """Number of beams, evenly spaced over the field of view."""
    fov_rad: float = 2 * math.pi
    """Field of view (rad), centred on the heading; 2π is a full circle."""
    max_range_m: float = 3.5
    """Maximum range (m); a beam that hits nothing reads this."""
    noise_std_m: float = 0.01
    """Standard deviation of Gaussian range noise (m); 0 for exact ranges."""
    dropout_prob: float = 0.0
    """Probability that a beam returns nothing (reads max_range_m)."""
    range_bias_m: float = 0.0
    """Added to every measured range (m): a miscalibrated sensor."""

    def __post_init__(self) -> None:
        require(self.n_beams > 0, "n_beams", f"must be > 0, got {self.n_beams}")
        require(
            self.n_beams <= MAX_BEAMS,
            "n_beams",
            f"must be at most {MAX_BEAMS:,} (a beam every {360 / MAX_BEAMS:.2f}°), got {self.n_beams:,}",
        )
        require(0 < self.fov_rad <= 2 * math.pi + 1e-9, "fov_rad", f"must be in (0, 2π], got {self.fov_rad}")
        require(self.max_range_m > 0, "max_range_m", f"must be > 0, got {self.max_range_m}")
        require(self.noise_std_m >= 0, "noise_std_m", f"must be >= 0, got {self.noise_std_m}")
        require(0 <= self.dropout_prob < 1, "dropout_prob", f"must be in [0, 1), got {self.dropout_prob}")

    def beam_angles(self) -> tuple[float, ...]:
        """The beams' directions in the robot frame (rad, CCW from the heading). A full circle
        starts behind the robot at -π and leaves out +π (the same direction); a narrower field
        of view spans [-fov/2, +fov/2] with both ends included."""
        n = self.n_beams
        if self.fov_rad >= 2 * math.pi - 1e-9:
            return tuple(-math.pi + k * (2 * math.pi / n) for k in range(n))
        if n == 1:
            return (0.0,)
        return tuple(-self.fov_rad / 2 + k * self.fov_rad / (n - 1) for k in range(n))


@dataclass(frozen=True)
class TaskConfig:
    """Where the robot starts, where it must go, and when an episode ends."""

    goal_radius_m: float = 0.3
    """The robot succeeds when its centre is this close to the goal (m)."""
    min_goal_distance_m: float = 1.5
    """Smallest straight-line start-to-goal distance when sampling an episode (m)."""
    clearance_m: float = 0.1
    """Free space required around the robot's footprint at the start and at the goal (m)."""
    max_steps: int = 500
    """Steps before the episode is truncated (a timeout, not a terminal state)."""
    goal_distance_scale_m: float = 10.0
    """The goal distance is divided by this in the observation (m)."""

    def __post_init__(self) -> None:
        require(self.goal_radius_m > 0, "goal_radius_m", f"must be > 0, got {self.goal_radius_m}")
        require(
            self.min_goal_distance_m >= 0,
            "min_goal_distance_m",
            f"must be >= 0, got {self.min_goal_distance_m}",
        )
        require(self.clearance_m >= 0, "clearance_m", f"must be >= 0, got {self.clearance_m}")
        require(self.max_steps > 0, "max_steps", f"must be > 0, got {self.max_steps}")
        require(
            self.goal_distance_scale_m > 0,
            "goal_distance_scale_m",
            f"must be > 0, got {self.goal_distance_scale_m}",
        )


@dataclass(frozen=True)
class ObservationConfig:
    """What the policy sees besides the lidar scan and the goal's distance and bearing."""

    last_command: bool = True
    """Append the last command (v / v_max, ω / ω_max). The simulated robot is kinematic, so it
    does not change what happens next."""
    history: int = 1
    """Frames the policy sees: the current one and the history - 1 before it (each frame the
    scan, the goal's distance and bearing and the last command; newest first). More than 1 is
    memory for a mapless policy, e.g. to leave a dead end it has seen."""

    def __post_init__(self) -> None:
        require(1 <= self.history <= 16, "history", f"must be in 1..16, got {self.history}")


@dataclass(frozen=True)
class ProgressReward:
    """navrl's default reward: progress toward the goal, terminal terms, a near-obstacle penalty."""

    progress_per_m: float = 10.0
    """Reward per metre the goal distance shrinks in a step (negative when it grows)."""
    goal: float = 20.0
    """Added on success."""
    collision: float = -20.0
    """Added on collision."""
    step: float = -0.01
    """Added every step (a time cost)."""
    obstacle_margin_m: float = 0.4
    """Gap between footprint and nearest obstacle below which the penalty applies (m)."""
    obstacle_penalty: float = 1.0
    """Penalty per step at contact, falling linearly to 0 at obstacle_margin_m (1.0 within 0.4 m
    cut DQN's collisions from 3-9% to 0-1% on the tuning seeds; 0.2 within 0.3 m was too weak)."""
    turn_change_penalty: float = 0.1
    """Penalty per step for changing the turn rate, times |ω - ω_prev| / ω_max: turning back and
    forth costs (without it a greedy DQN policy can spin left-right forever). The reward then
    depends on the last command, which the observation holds unless observation.last_command=false."""

    distance: str = "straight"
    """How the goal distance whose shrinking progress_per_m pays is measured: 'straight' (the
    line to the goal) or 'geodesic' (the shortest way around the walls and obstacles of the
    episode, on the world's 0.1 m grid, for this robot's footprint; Habitat's PointNav reward).
    Only the reward uses it: the policy still sees the scan and the straight goal vector."""

    def __post_init__(self) -> None:
        require(self.obstacle_margin_m > 0, "obstacle_margin_m", f"must be > 0, got {self.obstacle_margin_m}")
        require(
            self.distance in ("straight", "geodesic"),
            "distance",
            f"must be 'straight' or 'geodesic', got {self.distance!r}",
        )


@dataclass(frozen=True)
class DrlNavReward:
    """The reward of the DRL-robot-navigation project: ±100 at the end, else v/2 - |ω|/2 - r3/2."""

    goal: float = 100.0
    """Reward on success (replaces the step terms)."""
    collision: float = -100.0
    """Reward on collision (replaces the step terms)."""
    linear_gain: float = 0.5
    """Gain on the forward speed (per m/s)."""
    angular_gain: float = 0.5
    """Gain on the absolute turn rate (per rad/s), subtracted."""
    obstacle_gain: float = 0.5
    """Gain on r3 = max(0, obstacle_range_m - min lidar range), subtracted."""
    obstacle_range_m: float = 1.0
    """Minimum lidar range (from the robot's centre) below which r3 grows (m)."""


@dataclass(frozen=True)
class RewardConfig:
    """Which reward the task pays, and its terms."""

    kind: str = "progress"
    """Reward function: 'progress' (navrl default) or 'drlnav' (DRL-robot-navigation's)."""
    progress: ProgressReward = field(default_factory=ProgressReward)
    """Terms of the 'progress' reward."""
    drlnav: DrlNavReward = field(default_factory=DrlNavReward)
    """Terms of the 'drlnav' reward."""

    def __post_init__(self) -> None:
        require(
            self.kind in ("progress", "drlnav"), "kind", f"must be 'progress' or 'drlnav', got {self.kind!r}"
        )


Range = tuple[float, float] | None
"""A per-episode draw, uniform in [low, high]; none: the fixed setting."""


@dataclass(frozen=True)
class RandomizeConfig:
    """Domain randomisation: per episode, each robot draws its sensor's and its drive's
    imperfections from these ranges (uniformly), so a policy learns not to rely on one robot.
    Every range is off (none, or 0) by default; the fixed values stay in sim.lidar and sim.robot."""

    noise_std_m: Range = None
    """Lidar range noise standard deviation (m), [low, high]; none: lidar.noise_std_m."""
    dropout_prob: Range = None
    """Probability that a beam returns nothing, [low, high]; none: lidar.dropout_prob."""
    range_bias_m: float = 0.0
    """A range bias drawn in [-this, this] (m), added to lidar.range_bias_m."""
    beam_jitter_rad: float = 0.0
    """Each beam's angle error, drawn per beam in [-this, this] (rad): a miscalibrated scanner."""
    latency_steps: tuple[int, int] | None = None
    """Control latency in control periods, [low, high] (integers); none: robot.latency_steps."""
    actuation_noise: Range = None
    """Relative noise on the applied v and ω, [low, high]; none: robot.actuation_noise."""
    slip: Range = None
    """Wheel slip, [low, high]; none: robot.slip."""
    speed_scale: Range = None
    """The robot's real speed limits as a fraction of v_max and ω_max, [low, high] (commands
    beyond them are clipped); none: the limits the policy is told."""

    def __post_init__(self) -> None:
        bounds = {
            "noise_std_m": (0.0, math.inf),
            "dropout_prob": (0.0, 0.999),
            "latency_steps": (0, MAX_LATENCY_STEPS),
            "actuation_noise": (0.0, 1.0),
            "slip": (0.0, 0.999),
            "speed_scale": (0.05, 1.0),
        }
        for name, (low, high) in bounds.items():
            value = getattr(self, name)
            if value is None:
                continue
            require(
                len(value) == 2 and low <= value[0] <= value[1] <= high,
                name,
                f"must be [low, high] with {low:g} <= low <= high <= {high:g}, got {list(value)}",
            )
        require(self.range_bias_m >= 0, "range_bias_m", f"must be >= 0, got {self.range_bias_m}")
        require(
            0 <= self.beam_jitter_rad <= 0.5,
            "beam_jitter_rad",
            f"must be in [0, 0.5], got {self.beam_jitter_rad}",
        )

    @property
    def active(self) -> bool:
        """Whether any imperfection is drawn per episode."""
        return any(
            getattr(self, name) is not None
            for name in (
                "noise_std_m",
                "dropout_prob",
                "latency_steps",
                "actuation_noise",
                "slip",
                "speed_scale",
            )
        ) or bool(self.range_bias_m or self.beam_jitter_rad)


@dataclass(frozen=True)
class SimConfig:
    """The simulated world, robot, sensor and task."""

    world: str = "boxes"
    """A built-in world name (see `navrl worlds list`), the path of a world file (.toml/.json),
    or a mix of them separated by commas ('boxes,maze,warehouse': equal weights)."""
    worlds: tuple[tuple[str, float], ...] = ()
    """A weighted mix of worlds, (world, weight) pairs, e.g. [["boxes", 1], ["maze", 2]]: each
    episode of each robot draws its world with these odds. Set, it replaces world; a later
    sim.world (--world, a curriculum stage's) replaces the mix."""
    world_files: tuple[tuple[str, str], ...] = ()
    """Set by navrl when the run is created: (path, sha256) of each world file the run drives
    in, checked whenever its world is built (an edited file would make other episodes)."""
    action: str = "discrete"
    """Action space: 'discrete' (the discrete_actions table) or 'continuous' (Box [-1, 1]^2 → v, ω)."""
    discrete_actions: tuple[tuple[float, float], ...] = DEFAULT_DISCRETE_ACTIONS
    """Discrete actions as (v / v_max, ω / ω_max) pairs; v fractions in [v_min/v_max, 1], ω in [-1, 1]."""
    robot: RobotConfig = field(default_factory=RobotConfig)
    """The robot."""
    lidar: LidarConfig = field(default_factory=LidarConfig)
    """The lidar."""
    task: TaskConfig = field(default_factory=TaskConfig)
    """Start, goal and episode limits."""
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    """The observation vector."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """The reward."""
    randomize: RandomizeConfig = field(default_factory=RandomizeConfig)
    """Domain randomisation: sensor and drive imperfections drawn per episode (off by default)."""
    ray_threads: int = 1
    """Threads pybullet uses per batch of lidar rays (0: all cores). More than 1 helps only big
    VecNavEnv batches on an idle machine; on a busy one (parallel seeds) threads wait for cores."""

    def __post_init__(self) -> None:
        require(
            self.action in ("discrete", "continuous"),
            "action",
            f"must be 'discrete' or 'continuous', got {self.action!r}",
        )
        require(len(self.discrete_actions) >= 2, "discrete_actions", "needs at least 2 actions")
        v_low = self.robot.v_min_mps / self.robot.v_max_mps
        table = self.discrete_actions if self.action == "discrete" else ()  # unused when continuous
        for i, (v, w) in enumerate(table):
            require(
                v_low - 1e-9 <= v <= 1 + 1e-9,
                f"discrete_actions[{i}]",
                f"v fraction {v} is outside [{v_low:g}, 1]",
            )
            require(-1 <= w <= 1, f"discrete_actions[{i}]", f"ω fraction {w} is outside [-1, 1]")
        require(self.ray_threads >= 0, "ray_threads", f"must be >= 0, got {self.ray_threads}")
        key = "worlds" if self.worlds else "world"
        names = [name for name, _ in self.mix]
        require(all(names), key, f"names an empty world in {self.world_label!r}")
        require(len(set(names)) == len(names), key, f"names a world twice in {self.world_label!r}")
        for path, digest in self.world_files:
            require(
                re.fullmatch(r"[0-9a-f]{64}", str(digest)) is not None,
                "world_files",
                f"{path}: {digest!r} is not a sha256 (navrl sets these when a run is created)",
            )
        for name, weight in self.worlds:
            require(
                weight > 0 and math.isfinite(weight),
                "worlds",
                f"weight of {name!r} must be > 0, got {weight}",
            )
        total = sum(weight for _, weight in self.worlds)  # fsum raises on an overflow
        require(math.isfinite(total), "worlds", f"the weights must add up to a finite number, got {total}")

    @property
    def mix(self) -> tuple[tuple[str, float], ...]:
        """The worlds episodes draw from, with their weights (one world: weight 1)."""
        if self.worlds:
            return tuple((str(name).strip(), float(weight)) for name, weight in self.worlds)
        return tuple((name.strip(), 1.0) for name in self.world.split(","))

    @property
    def world_label(self) -> str:
        """The world, or the mix's worlds joined by commas (how runs list and compare name it)."""
        return ",".join(name for name, _ in self.mix)

    def single(self, world: str) -> SimConfig:
        """These settings in one world of the mix (or any world): its evaluations."""
        files = tuple(pair for pair in self.world_files if pair[0] == world)
        return dataclasses.replace(self, world=world, worlds=(), world_files=files)


# ---------------------------------------------------------------------------------------
# The cart-pole swing-up
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CartPoleConfig:
    """The cart-pole plant: a cart on a frictionless rail, a uniform rod on an unactuated hinge.

    The simulation (pybullet) and the model the optimal controllers plan with are both built
    from these numbers. θ = 0 is upright, θ = π hanging down; θ grows as the pole tips toward +x."""

    cart_mass_kg: float = 0.5
    """Mass of the cart (kg)."""
    pole_mass_kg: float = 0.5
    """Mass of the pole, a uniform rod (kg)."""
    pole_length_m: float = 0.6
    """Length of the pole from the hinge to its tip (m); its centre of mass is half way."""
    gravity_mps2: float = 9.81
    """Gravitational acceleration (m/s²)."""
    force_max_n: float = 10.0
    """Largest horizontal force on the cart, either way (N)."""
    dt_s: float = 0.02
    """Control period: the force is held for this long (s)."""
    substeps: int = 4
    """Physics steps per control period (the simulation's time step is dt_s / substeps)."""

    def __post_init__(self) -> None:
        for name in ("cart_mass_kg", "pole_mass_kg", "pole_length_m", "gravity_mps2", "force_max_n", "dt_s"):
            value = getattr(self, name)
            require(value > 0, name, f"must be > 0, got {value}")
        require(self.dt_s <= 0.1, "dt_s", f"must be at most 0.1 s, got {self.dt_s}")
        require(1 <= self.substeps <= 100, "substeps", f"must be in 1..100, got {self.substeps}")


@dataclass(frozen=True)
class ILQRConfig:
    """Iterative LQR on the plant's model: a quadratic cost on the state's distance from the
    target (upright, cart centred) and on the force, over a finite horizon."""

    horizon: int = 150
    """Control periods planned ahead (150 x 0.02 s = 3 s, time enough for a swing-up)."""
    q: tuple[float, float, float, float] = (1.0, 0.1, 4.0, 0.1)
    """Diagonal state cost per step on (x, ẋ, θ, θ̇) minus their targets."""
    r: float = 0.002
    """Cost per step on the force squared (per N²)."""
    q_final: tuple[float, float, float, float] = (50.0, 5.0, 200.0, 5.0)
    """Diagonal state cost at the end of the horizon."""
    max_iterations: int = 200
    """Iterations of the first (offline) optimisation, the run's "training"."""
    mpc_iterations: int = 2
    """Iterations per control step when re-planning in closed loop (warm-started)."""
    tolerance: float = 1e-7
    """Stop when an accepted iteration lowers the cost by less than this fraction."""
    mu_init: float = 1.0
    """Initial Levenberg-Marquardt regularisation μ added to V_xx in Q_uu and Q_ux."""
    mu_min: float = 1e-6
    """μ below this is taken as 0."""
    mu_max: float = 1e10
    """Give up (keep the best plan) when μ would grow past this."""
    mu_factor: float = 2.0
    """Δ₀: after a failed step Δ <- max(Δ₀, Δ·Δ₀), μ <- max(μ_min, μ·Δ); after a success
    Δ <- min(1, Δ/Δ₀), μ <- μ·Δ."""
    mode: str = "mpc"
    """Closed loop: 'mpc' (re-plan from the measured state every step) or 'feedback'
    (u + k + K δx along the stored plan, no re-planning)."""

    def __post_init__(self) -> None:
        require(1 <= self.horizon <= 10_000, "horizon", f"must be in 1..10,000 steps, got {self.horizon}")
        for name in ("q", "q_final"):
            weights = getattr(self, name)
            require(len(weights) == 4, name, f"needs 4 weights (x, ẋ, θ, θ̇), got {len(weights)}")
            require(all(w >= 0 for w in weights), name, f"weights must be >= 0, got {list(weights)}")
        require(self.r > 0, "r", f"must be > 0, got {self.r}")
        require(self.max_iterations >= 1, "max_iterations", f"must be >= 1, got {self.max_iterations}")
        require(self.mpc_iterations >= 1, "mpc_iterations", f"must be >= 1, got {self.mpc_iterations}")
        require(self.tolerance >= 0, "tolerance", f"must be >= 0, got {self.tolerance}")
        require(0 <= self.mu_min <= self.mu_init < self.mu_max, "mu_init", "needs mu_min <= mu_init < mu_max")
        require(self.mu_factor > 1, "mu_factor", f"must be > 1, got {self.mu_factor}")
        require(self.mode in ("mpc", "feedback"), "mode", f"must be 'mpc' or 'feedback', got {self.mode!r}")


#: The default force table of the DQN family on the swing-up (N): -10, -8, ..., +10.
DEFAULT_SWINGUP_FORCES: tuple[float, ...] = tuple(float(f) for f in range(-10, 11, 2))


@dataclass(frozen=True)
class SwingUpConfig:
    """The cart-pole swing-up task (``env = 'swingup'``): from hanging down to balanced upright.

    Observation (float32): x (m, ±track_limit_m), ẋ (m/s, ±10), sin θ, cos θ, θ̇ (rad/s, ±10),
    the velocities clipped to their range. Reward per step: −(1 − exp(−½ (s − s*) T⁻¹ (s − s*)ᵀ))
    with s = (x, sin θ, cos θ), s* = (0, 0, 1), T⁻¹ = [[1, l, 0], [l, l², 0], [0, 0, l²]]: the
    squared distance of the pole's tip from its upright position over the cart's centre."""

    plant: CartPoleConfig = field(default_factory=CartPoleConfig)
    """The cart-pole's masses, length, force limit and time step."""
    action: str = "discrete"
    """'discrete' (a force from discrete_forces_n) or 'continuous' (a force in [-1, 1] x force_max_n)."""
    discrete_forces_n: tuple[float, ...] = DEFAULT_SWINGUP_FORCES
    """The forces of the discrete actions (N), each within ±plant.force_max_n."""
    max_steps: int = 500
    """Control steps per episode (truncated after them)."""
    track_limit_m: float = 6.0
    """The episode ends (terminated) when the cart leaves |x| > this (m)."""
    off_track_reward: float = -100.0
    """Reward of the step that leaves the track (−1/(1−γ) at γ = 0.99: worse than any way of
    staying on it)."""
    start_noise: float = 0.05
    """Each of x (m), ẋ (m/s), θ − π (rad) and θ̇ (rad/s) starts uniform in ±this."""
    success_steps: int = 100
    """Success: the pole upright and the cart centred for this many last steps of the episode."""
    upright_deg: float = 12.0
    """Upright: |θ| within this of 0 (degrees)."""
    centre_m: float = 1.0
    """Centred: |x| within this (m)."""

    def __post_init__(self) -> None:
        require(
            self.action in ("discrete", "continuous"),
            "action",
            f"must be 'discrete' or 'continuous', got {self.action!r}",
        )
        require(len(self.discrete_forces_n) >= 2, "discrete_forces_n", "needs at least 2 forces")
        limit = self.plant.force_max_n
        for i, force in enumerate(self.discrete_forces_n):
            require(
                abs(force) <= limit + 1e-9,
                f"discrete_forces_n[{i}]",
                f"{force:g} N is outside the force limit ±{limit:g} N (plant.force_max_n)",
            )
        require(1 <= self.max_steps <= 100_000, "max_steps", f"must be in 1..100,000, got {self.max_steps}")
        require(self.track_limit_m > 0, "track_limit_m", f"must be > 0, got {self.track_limit_m}")
        require(self.start_noise >= 0, "start_noise", f"must be >= 0, got {self.start_noise}")
        require(
            1 <= self.success_steps <= self.max_steps,
            "success_steps",
            f"must be in 1..max_steps ({self.max_steps}), got {self.success_steps}",
        )
        require(0 < self.upright_deg < 180, "upright_deg", f"must be in (0, 180), got {self.upright_deg}")
        require(self.centre_m > 0, "centre_m", f"must be > 0, got {self.centre_m}")


# ---------------------------------------------------------------------------------------
# The learners
# ---------------------------------------------------------------------------------------

#: Named hidden-layer widths for the comparison users make: one wide layer against a deep stack.
NETWORK_PRESETS: dict[str, tuple[int, ...]] = {
    "shallow": (256,),
    "deep": (256, 256, 256),
}
_DEFAULT_HIDDEN_SIZES: tuple[int, ...] = (256, 256)
_ACTIVATIONS = ("relu", "tanh", "elu", "leaky_relu")


@dataclass(frozen=True)
class NetworkConfig:
    """A multilayer perceptron: explicit hidden widths or a named preset."""

    hidden_sizes: tuple[int, ...] = _DEFAULT_HIDDEN_SIZES
    """Widths of the hidden layers, input side first (used when preset is 'none')."""
    preset: str = "none"
    """A named architecture instead of hidden_sizes: 'shallow' (256), 'deep' (256, 256, 256) or 'none'."""
    activation: str = "relu"
    """Nonlinearity after each hidden layer: 'relu', 'tanh', 'elu' or 'leaky_relu'."""

    def __post_init__(self) -> None:
        presets = ", ".join(repr(p) for p in (*NETWORK_PRESETS, "none"))
        require(
            self.preset in NETWORK_PRESETS or self.preset == "none",
            "preset",
            f"must be one of {presets}, got {self.preset!r}",
        )
        require(
            self.preset == "none" or self.hidden_sizes == _DEFAULT_HIDDEN_SIZES,
            "hidden_sizes",
            f"set either hidden_sizes or preset, not both (preset is {self.preset!r}; set preset='none')",
        )
        require(len(self.hidden_sizes) >= 1, "hidden_sizes", "needs at least one hidden layer")
        require(
            all(w > 0 for w in self.hidden_sizes),
            "hidden_sizes",
            f"widths must be > 0, got {self.hidden_sizes}",
        )
        require(
            self.activation in _ACTIVATIONS,
            "activation",
            f"must be one of {', '.join(map(repr, _ACTIVATIONS))}, got {self.activation!r}",
        )

    @property
    def sizes(self) -> tuple[int, ...]:
        """The hidden widths in force: the preset's, or hidden_sizes."""
        return NETWORK_PRESETS.get(self.preset, self.hidden_sizes)


@dataclass(frozen=True)
class ScheduleConfig:
    """A value that decays with env steps: ε of ε-greedy, or σ of exploration noise."""

    kind: str = "linear"
    """Shape: 'linear' (start → end in decay_steps), 'exponential' (time constant decay_steps), 'constant'."""
    start: float = 1.0
    """Value at env step 0."""
    end: float = 0.05
    """Final value (linear) or asymptote (exponential)."""
    decay_steps: int = 100_000
    """Env steps to reach end (linear) or for the gap to end to shrink by e (exponential)."""

    def __post_init__(self) -> None:
        kinds = ("linear", "exponential", "constant")
        names = ", ".join(map(repr, kinds))
        require(self.kind in kinds, "kind", f"must be one of {names}, got {self.kind!r}")
        require(self.start >= 0, "start", f"must be >= 0, got {self.start}")
        require(self.end >= 0, "end", f"must be >= 0, got {self.end}")
        require(self.decay_steps > 0, "decay_steps", f"must be > 0, got {self.decay_steps}")

    def value(self, step: int) -> float:
        """The scheduled value after ``step`` env steps."""
        if self.kind == "constant":
            return self.start
        if self.kind == "linear":
            return self.start + (self.end - self.start) * min(1.0, step / self.decay_steps)
        return self.end + (self.start - self.end) * math.exp(-step / self.decay_steps)

    def step_at(self, value: float) -> int:
        """The first env step at which the schedule has come to ``value`` (0 at its start); a
        ValueError names why it never does (above its start, constant, rising, below its end)."""
        if value > self.start:
            raise ValueError(f"it starts at {self.start:g}, below {value:g} ('restart' enters at its start)")
        if value == self.start:
            return 0
        if self.kind == "constant" or self.end >= self.start:
            raise ValueError(f"it does not decay ({self.kind}, start {self.start:g}, end {self.end:g})")
        if value < self.end or (self.kind == "exponential" and value == self.end):
            raise ValueError(f"it never comes down to {value:g} (its end: {self.end:g})")
        if self.kind == "linear":
            step = (self.start - value) / (self.start - self.end) * self.decay_steps
        else:
            step = -self.decay_steps * math.log((value - self.end) / (self.start - self.end))
        return math.ceil(step - 1e-9)


@dataclass(frozen=True)
class PrioritizedReplayConfig:
    """Proportional prioritized replay (Schaul et al. 2016): P(i) ∝ (|δ_i| + ε)^α, IS weights ^β."""

    enabled: bool = False
    """Sample transitions in proportion to their TD error instead of uniformly."""
    alpha: float = 0.6
    """Priority exponent α in [0, 1]; 0 is uniform sampling."""
    beta_start: float = 0.4
    """Importance-sampling exponent β at env step 0, in [0, 1]."""
    beta_end: float = 1.0
    """β after beta_steps env steps (1 corrects the sampling bias fully), in [0, 1]."""
    beta_steps: int = 100_000
    """Env steps over which β anneals linearly from beta_start to beta_end."""
    epsilon: float = 1e-6
    """Added to |δ| so that no transition has zero priority."""

    def __post_init__(self) -> None:
        require(0 <= self.alpha <= 1, "alpha", f"must be in [0, 1], got {self.alpha}")
        require(0 <= self.beta_start <= 1, "beta_start", f"must be in [0, 1], got {self.beta_start}")
        require(0 <= self.beta_end <= 1, "beta_end", f"must be in [0, 1], got {self.beta_end}")
        require(self.beta_steps > 0, "beta_steps", f"must be > 0, got {self.beta_steps}")
        require(self.epsilon > 0, "epsilon", f"must be > 0, got {self.epsilon}")

    def beta(self, step: int) -> float:
        """The IS exponent β after ``step`` env steps."""
        return self.beta_start + (self.beta_end - self.beta_start) * min(1.0, step / self.beta_steps)


@dataclass(frozen=True)
class ReplayConfig:
    """Experience replay: capacity, n-step returns and prioritization."""

    enabled: bool = True
    """Learn from a replay buffer; false learns from each new transition once (the textbook ablation)."""
    capacity: int = 1_000_000
    """Transitions kept; the oldest are overwritten."""
    n_step: int = 1
    """Rewards summed into one transition (n-step return); episode ends cut it short."""
    prioritized: PrioritizedReplayConfig = field(default_factory=PrioritizedReplayConfig)
    """Prioritized replay."""

    def __post_init__(self) -> None:
        require(self.capacity > 0, "capacity", f"must be > 0, got {self.capacity}")
        require(self.n_step >= 1, "n_step", f"must be >= 1, got {self.n_step}")
        require(
            self.enabled or not self.prioritized.enabled,
            "prioritized.enabled",
            "prioritized replay needs replay (set enabled=true or prioritized.enabled=false)",
        )


@dataclass(frozen=True)
class DQNConfig:
    """DQN (Mnih et al. 2015) with switches for double, dueling, prioritized, n-step and target updates."""

    gamma: float = 0.99
    """Discount factor per env step, in [0, 1)."""
    lr: float = 1e-4
    """Adam learning rate."""
    batch_size: int = 32
    """Transitions per gradient step (ignored without replay: all new transitions form the batch)."""
    learning_starts: int = 1000
    """Env steps (all envs together) collected before training starts."""
    train_freq: int = 4
    """Env steps (all envs together) between training rounds, the first train_freq past learning_starts."""
    gradient_steps: int = 1
    """Gradient steps per training round (without replay: on the transitions since the last round)."""
    double: bool = True
    """Double Q-learning: the online net picks the next action, the target net values it."""
    dueling: bool = False
    """Dueling head: Q = V + A - mean(A)."""
    loss: str = "huber"
    """TD loss: 'huber' (δ = 1, the smooth L1 of DQN) or 'mse'."""
    max_grad_norm: float | None = 10.0
    """Clip the global gradient norm to this; none to not clip."""
    target_update: str = "hard"
    """Target network: 'hard' (copy every target_update_interval), 'soft' (Polyak τ), 'none' (online net)."""
    target_update_interval: int = 10_000
    """Gradient steps between hard target copies ('hard')."""
    tau: float = 0.005
    """Polyak rate per gradient step ('soft'): target ← (1 - τ) target + τ online."""
    policy_average_tau: float | None = None
    """The greedy policy (evaluations, export) is a Polyak average of the online network,
    average ← (1 - rate) average + rate online after every gradient step; none: the online network."""
    epsilon: ScheduleConfig = field(default_factory=ScheduleConfig)
    """ε of ε-greedy exploration, by env step."""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    """The Q network."""
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    """Experience replay."""

    def __post_init__(self) -> None:
        require(0 <= self.gamma < 1, "gamma", f"must be in [0, 1), got {self.gamma}")
        require(self.lr > 0, "lr", f"must be > 0, got {self.lr}")
        require(self.batch_size > 0, "batch_size", f"must be > 0, got {self.batch_size}")
        require(self.learning_starts >= 0, "learning_starts", f"must be >= 0, got {self.learning_starts}")
        require(self.train_freq > 0, "train_freq", f"must be > 0, got {self.train_freq}")
        require(self.gradient_steps > 0, "gradient_steps", f"must be > 0, got {self.gradient_steps}")
        require(self.loss in ("huber", "mse"), "loss", f"must be 'huber' or 'mse', got {self.loss!r}")
        require(
            self.max_grad_norm is None or self.max_grad_norm > 0,
            "max_grad_norm",
            f"must be > 0 or none, got {self.max_grad_norm}",
        )
        require(
            self.target_update in ("hard", "soft", "none"),
            "target_update",
            f"must be 'hard', 'soft' or 'none', got {self.target_update!r}",
        )
        require(
            self.target_update_interval > 0,
            "target_update_interval",
            f"must be > 0, got {self.target_update_interval}",
        )
        require(0 < self.tau <= 1, "tau", f"must be in (0, 1], got {self.tau}")
        require(
            self.policy_average_tau is None or 0 < self.policy_average_tau <= 1,
            "policy_average_tau",
            f"must be in (0, 1] or none, got {self.policy_average_tau}",
        )
        require(
            not (self.double and self.target_update == "none"),
            "double",
            "double Q-learning needs a target network (set double=false with target_update='none')",
        )
        require(self.epsilon.start <= 1, "epsilon.start", f"must be <= 1, got {self.epsilon.start}")
        require(self.epsilon.end <= 1, "epsilon.end", f"must be <= 1, got {self.epsilon.end}")


@dataclass(frozen=True)
class TD3Config:
    """TD3 (Fujimoto et al. 2018); DDPG is its ablation (twin=false, smoothing=false, policy_delay=1)."""

    gamma: float = 0.99
    """Discount factor per env step, in [0, 1)."""
    actor_lr: float = 1e-3
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critics."""
    batch_size: int = 100
    """Transitions per gradient step."""
    learning_starts: int = 10_000
    """Env steps (all envs together) of uniformly random actions before training starts."""
    train_freq: int = 1
    """Env steps (all envs together) between training rounds, the first train_freq past learning_starts."""
    gradient_steps: int = 1
    """Gradient steps (critic updates) per training round."""
    tau: float = 0.005
    """Polyak rate of the target actor and critics: target ← (1 - τ) target + τ online."""
    policy_average_tau: float | None = None
    """The deterministic policy (evaluations, export) is a Polyak average of the actor,
    average ← (1 - rate) average + rate actor after every actor step; none: the actor itself."""
    twin: bool = True
    """Twin critics with the clipped double-Q target min(Q1, Q2); false is DDPG's single critic."""
    smoothing: bool = True
    """Target policy smoothing: clipped Gaussian noise on the target action."""
    policy_noise: float = 0.2
    """Std of the target smoothing noise, in units of the [-1, 1] action."""
    noise_clip: float = 0.5
    """The target smoothing noise is clipped to ±this."""
    policy_delay: int = 2
    """Critic updates per actor and target update (1 for DDPG)."""
    max_grad_norm: float | None = None
    """Clip the global gradient norm of actor and critics to this; none to not clip."""
    exploration_noise: ScheduleConfig = field(
        default_factory=lambda: ScheduleConfig(kind="linear", start=1.0, end=0.1, decay_steps=500_000)
    )
    """Std of the Gaussian exploration noise on the [-1, 1] action, by env step."""
    actor: NetworkConfig = field(default_factory=NetworkConfig)
    """The actor network (its output passes through tanh)."""
    critic: NetworkConfig = field(default_factory=NetworkConfig)
    """Each critic network (input: observation and action)."""
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    """Experience replay."""

    def __post_init__(self) -> None:
        require(0 <= self.gamma < 1, "gamma", f"must be in [0, 1), got {self.gamma}")
        require(self.actor_lr > 0, "actor_lr", f"must be > 0, got {self.actor_lr}")
        require(self.critic_lr > 0, "critic_lr", f"must be > 0, got {self.critic_lr}")
        require(self.batch_size > 0, "batch_size", f"must be > 0, got {self.batch_size}")
        require(self.learning_starts >= 0, "learning_starts", f"must be >= 0, got {self.learning_starts}")
        require(self.train_freq > 0, "train_freq", f"must be > 0, got {self.train_freq}")
        require(self.gradient_steps > 0, "gradient_steps", f"must be > 0, got {self.gradient_steps}")
        require(0 < self.tau <= 1, "tau", f"must be in (0, 1], got {self.tau}")
        require(
            self.policy_average_tau is None or 0 < self.policy_average_tau <= 1,
            "policy_average_tau",
            f"must be in (0, 1] or none, got {self.policy_average_tau}",
        )
        require(self.policy_noise >= 0, "policy_noise", f"must be >= 0, got {self.policy_noise}")
        require(self.noise_clip >= 0, "noise_clip", f"must be >= 0, got {self.noise_clip}")
        require(self.policy_delay >= 1, "policy_delay", f"must be >= 1, got {self.policy_delay}")
        require(
            self.max_grad_norm is None or self.max_grad_norm > 0,
            "max_grad_norm",
            f"must be > 0 or none, got {self.max_grad_norm}",
        )
        require(
            self.replay.enabled,
            "replay.enabled",
            "TD3 learns off-policy from replay only (set replay.enabled=true)",
        )


@dataclass(frozen=True)
class DWAConfig:
    """The dynamic window approach (Fox, Burgard & Thrun 1997) on what the policy sees: every
    (v, ω) of a grid over the robot's limits is followed as an arc for ``horizon_s`` against
    the scan's obstacle points, and the admissible arc with the best weighted score is driven
    for one control period."""

    v_samples: int = 6
    """Forward speeds tried, evenly from v_min to v_max."""
    omega_samples: int = 11
    """Turn rates tried, evenly from -ω_max to +ω_max."""
    horizon_s: float = 1.5
    """How far ahead each arc is followed (s)."""
    arc_step_s: float = 0.2
    """Spacing of the points checked along an arc (s); at v_max 0.1 m, under the disc's radius."""
    margin_m: float = 0.05
    """Clearance kept beyond the robot's radius (m)."""
    min_free_s: float = 0.5
    """An arc is admissible when its first this many seconds are free (s)."""
    goal_weight: float = 1.0
    """Weight of the progress toward the goal along the arc (its share of v_max · horizon)."""
    heading_weight: float = 0.1
    """Weight of facing the goal at the arc's end (1 facing it, 0 facing away)."""
    clearance_weight: float = 1.0
    """Weight of the free share of the arc (1: no obstacle within the horizon)."""
    speed_weight: float = 0.4
    """Weight of the forward speed (its share of v_max)."""

    def __post_init__(self) -> None:
        require(self.v_samples >= 2, "v_samples", f"must be >= 2, got {self.v_samples}")
        require(self.omega_samples >= 3, "omega_samples", f"must be >= 3, got {self.omega_samples}")
        require(self.horizon_s > 0, "horizon_s", f"must be > 0, got {self.horizon_s}")
        require(
            0 < self.arc_step_s <= self.horizon_s,
            "arc_step_s",
            f"must be in (0, horizon_s], got {self.arc_step_s}",
        )
        require(self.margin_m >= 0, "margin_m", f"must be >= 0, got {self.margin_m}")
        require(
            0 <= self.min_free_s <= self.horizon_s,
            "min_free_s",
            f"must be in [0, horizon_s], got {self.min_free_s}",
        )
        for name in ("goal_weight", "heading_weight", "clearance_weight", "speed_weight"):
            value = getattr(self, name)
            require(value >= 0, name, f"must be >= 0, got {value}")


@dataclass(frozen=True)
class GapConfig:
    """Follow the gap: head for the free direction of the scan closest to the goal's bearing."""

    free_distance_m: float = 0.8
    """Returns closer than this block the directions that would bring the robot into them (m)."""
    margin_m: float = 0.05
    """Clearance kept beyond the robot's radius when blocking directions (m)."""
    erode: int = 0
    """Beams taken off each edge of a gap (keeps the robot off corners)."""
    turn_gain: float = 3.0
    """ω = turn_gain · heading error (1/s), clipped to ω_max."""
    slow_distance_m: float = 0.6
    """Full speed when the beam ahead is free this far; slower in proportion below (m)."""

    def __post_init__(self) -> None:
        require(self.free_distance_m > 0, "free_distance_m", f"must be > 0, got {self.free_distance_m}")
        require(self.margin_m >= 0, "margin_m", f"must be >= 0, got {self.margin_m}")
        require(self.erode >= 0, "erode", f"must be >= 0, got {self.erode}")
        require(self.turn_gain > 0, "turn_gain", f"must be > 0, got {self.turn_gain}")
        require(self.slow_distance_m > 0, "slow_distance_m", f"must be > 0, got {self.slow_distance_m}")


@dataclass(frozen=True)
class QLearningConfig:
    """Tabular Q-learning on a uniform grid over the observation's documented ranges (the
    swing-up's x, ẋ, sin θ, cos θ, θ̇): one Q-value per cell and discrete action, updated from
    every transition as it happens (no replay, no target table)."""

    gamma: float = 0.99
    """Discount factor."""
    alpha: float = 0.1
    """Step size of each update Q ← Q + α (r + γ max Q' − Q)."""
    bins: tuple[int, ...] = (3, 3, 12, 12, 12)
    """Cells per observation entry (x, ẋ, sin θ, cos θ, θ̇), uniform over its range."""
    limits: tuple[float, ...] | None = None
    """The grid's half-width per observation entry (values beyond fall in the edge cells);
    none: the observation's documented range."""
    initial_q: float = 0.0
    """Every Q-value before learning (0 is optimistic: every reward is at most 0)."""
    epsilon: ScheduleConfig = field(
        default_factory=lambda: ScheduleConfig(kind="linear", start=1.0, end=0.05, decay_steps=1_000_000)
    )
    """ε of ε-greedy exploration, by env step."""

    def __post_init__(self) -> None:
        require(0 <= self.gamma < 1, "gamma", f"must be in [0, 1), got {self.gamma}")
        require(0 < self.alpha <= 1, "alpha", f"must be in (0, 1], got {self.alpha}")
        require(all(b >= 1 for b in self.bins), "bins", f"each must be >= 1, got {list(self.bins)}")
        cells = math.prod(self.bins)
        require(cells <= 10_000_000, "bins", f"make at most 10,000,000 cells, got {cells:,}")
        require(
            self.limits is None or (len(self.limits) == len(self.bins) and all(v > 0 for v in self.limits)),
            "limits",
            f"needs one half-width > 0 per entry of bins ({len(self.bins)}), got {self.limits}",
        )


# ---------------------------------------------------------------------------------------
# A training run
# ---------------------------------------------------------------------------------------

MAX_STAGES = 8
"""Most stages a curriculum has (the robots of stage s are seeded s · MAX_ENVS above stage 0's,
inside the run's block of training seeds)."""


@dataclass(frozen=True)
class CurriculumStage:
    """One stage of a curriculum: settings of the task for this stage, and when it ends."""

    settings: tuple[str, ...] = ()
    """The stage's task as `--set` overrides of the run's sim settings, e.g. ["sim.world=empty",
    "sim.task.min_goal_distance_m=1.0"]; none: the run's own."""
    until_success: float | None = None
    """Promote once the validation success, pooled over the stage's last `window` periodic
    evaluations, reaches this (none: only the step budget ends the stage)."""
    window: int = 2
    """Periodic evaluations pooled by until_success."""
    max_steps: int | None = None
    """Promote after this many env steps in the stage at the latest (none: no budget)."""

    def __post_init__(self) -> None:
        require(
            self.until_success is None or 0 < self.until_success <= 1,
            "until_success",
            f"must be in (0, 1] or none, got {self.until_success}",
        )
        require(1 <= self.window <= 100, "window", f"must be in 1..100, got {self.window}")
        require(
            self.max_steps is None or self.max_steps > 0,
            "max_steps",
            f"must be > 0 or none, got {self.max_steps}",
        )
        for item in self.settings:
            key = item.partition("=")[0].strip()
            require("=" in item, "settings", f"{item!r} is not key=value")
            require(
                key.startswith("sim."),
                "settings",
                f"{key}: a stage changes the task (sim.* settings); the learner's settings stay the run's",
            )


MAX_RUN_SEED = 99_999
"""Run seeds are 0..99,999: training env seeds (seed · 10,000 + robot) stay below every eval seed."""
VALIDATION_SEEDS_PER_RUN = 1_000
"""Validation episodes of one run: its periodic evaluations drive consecutive blocks of them."""


@dataclass(frozen=True)
class TrainConfig:
    """How long to train and how often to evaluate, checkpoint and log."""

    steps: int = 150_000
    """Env steps to train for, all robots together (navrl resume --steps extends it)."""
    envs: int = 4
    """Robots trained side by side in one world (VecNavEnv); actions are chosen in one batch."""
    seed: int = 0
    """Run seed (0..99,999): network init, exploration, replay sampling and training episodes."""
    eval_every: int = 10_000
    """Env steps between evaluations."""
    eval_episodes: int = 50
    """Episodes per periodic evaluation (deterministic policy; in a mix of worlds, in each world),
    each evaluation the next block of the run's 1,000 validation episodes (they cycle once used up)."""
    checkpoint_every: int = 10_000
    """Env steps between resumable checkpoints; a kill -9 loses at most this many."""
    keep_checkpoints: int = 2
    """Resumable periodic checkpoints kept; older ones keep only their weights."""
    log_every: int = 1_000
    """Env steps per row of training metrics (episode returns, outcomes, losses, SPS)."""
    torch_threads: int = 1
    """Threads torch uses (1 is fastest on 2 cores: the other runs the lidar rays)."""
    mirror: bool = True
    """Also learn from the left-right mirror image of a random half of every batch (the
    task is symmetric: the mirrored robot, turning the other way, earns the same reward)."""
    stop_at_success: float | None = None
    """Stop early once the validation success rate, pooled over the last stop_window periodic
    evaluations, reaches this (none: always train all steps). Navigation's default, 1, ends a
    run once two evaluations in a row succeed in all of their 100 distinct validation
    episodes."""
    stop_window: int = 2
    """Periodic evaluations pooled by stop_at_success (their episodes are distinct: at most
    1,000 pooled)."""
    curriculum: tuple[CurriculumStage, ...] = ()
    """Ordered stages of the task (TOML: [[train.curriculum]] tables), each with its settings
    and its promotion rule; the last stage is the run's task and lasts to the end. None: one
    task throughout."""

    def __post_init__(self) -> None:
        for name in (
            "steps",
            "envs",
            "eval_every",
            "eval_episodes",
            "checkpoint_every",
            "log_every",
            "torch_threads",
        ):
            require(getattr(self, name) > 0, name, f"must be > 0, got {getattr(self, name)}")
        require(0 <= self.seed <= MAX_RUN_SEED, "seed", f"must be in 0..{MAX_RUN_SEED:,}, got {self.seed}")
        require(
            self.eval_episodes <= VALIDATION_SEEDS_PER_RUN,
            "eval_episodes",
            f"must be at most {VALIDATION_SEEDS_PER_RUN:,}, got {self.eval_episodes:,}",
        )
        require(self.keep_checkpoints >= 1, "keep_checkpoints", f"must be >= 1, got {self.keep_checkpoints}")
        require(self.envs <= MAX_ENVS, "envs", f"must be at most {MAX_ENVS:,} robots, got {self.envs:,}")
        require(
            self.torch_threads <= 1024, "torch_threads", f"must be at most 1,024, got {self.torch_threads:,}"
        )
        require(
            self.stop_at_success is None or 0 < self.stop_at_success <= 1,
            "stop_at_success",
            f"must be in (0, 1] or none, got {self.stop_at_success}",
        )
        require(self.stop_window >= 1, "stop_window", f"must be >= 1, got {self.stop_window}")
        require(
            len(self.curriculum) <= MAX_STAGES,
            "curriculum",
            f"has {len(self.curriculum)} stages; at most {MAX_STAGES}",
        )
        for k, stage in enumerate(self.curriculum[:-1]):
            require(
                stage.until_success is not None or stage.max_steps is not None,
                f"curriculum[{k}]",
                "never ends: give it until_success or max_steps (only the last stage lasts to the end)",
            )

    def require_distinct_pools(self) -> None:
        """Each rule that pools periodic evaluations (the stopping rule, a stage's promotion)
        pools distinct validation episodes: at most the run's 1,000 (a learner's runs; a
        planner is evaluated once and pools nothing)."""
        pooled = [("train.stop_window", self.stop_window)] if self.stop_at_success is not None else []
        pooled += [
            (f"train.curriculum[{k}].window", stage.window)
            for k, stage in enumerate(self.curriculum)
            if stage.until_success is not None
        ]
        for name, window in pooled:
            require(
                window * self.eval_episodes <= VALIDATION_SEEDS_PER_RUN,
                name,
                f"pools {window} evaluations of {self.eval_episodes:,} episodes, more than the "
                f"run's {VALIDATION_SEEDS_PER_RUN:,} validation episodes; pool fewer or shorter evaluations",
            )


@dataclass(frozen=True)
class InitConfig:
    """Where a run's networks start: freshly initialised from the run seed, or from another
    run's weights (fine-tuning; ``navrl train --init-from RUN[:CHECKPOINT]``)."""

    run: str | None = None
    """The run whose weights this run starts from (its id or name in the same store); none:
    fresh networks. navrl stores the run's id once it has checked the weights fit."""
    checkpoint: str = "last"
    """Which of its checkpoints: 'last' (every network: Q and target, or actor and critics),
    'best' (its policy network only; TD3 critics then start fresh) or a step number."""
    replay: bool = False
    """Also start with the source's replay transitions (needs a checkpoint with a training state,
    and the same reward, discount and n-step settings, which made them)."""
    exploration: str | float = "continue"
    """How the fine-tuned run explores, by where it enters its own ε or noise schedule:
    'continue' (where the source's stood at the checkpoint's step), 'restart' (at its start,
    as a fresh run) or a number (where the schedule comes down to that ε or σ: ε 1 → 0.05 over
    20k entered at 0.5 falls from 0.5 to 0.05 in the remaining 9,473 steps). Entered past
    its start, TD3 has no random warm-up: the trained policy acts from the first step."""
    checkpoint_id: int | None = None
    """Set by navrl when the run is created: the id of the checkpoint it starts from."""
    sha256: str | None = None
    """Set by navrl when the run is created: the sha256 of the checkpoint part the weights come
    from, checked again when training starts."""

    def __post_init__(self) -> None:
        text = self.checkpoint.strip()
        require(
            text in ("best", "last", "latest") or text.isdigit(),
            "checkpoint",
            f"must be best, last or a step number, got {self.checkpoint!r}",
        )
        require(
            self.run is None or self.run.strip() != "", "run", "must name a run (its id or name), or be none"
        )
        require(
            self.exploration in ("restart", "continue")
            if isinstance(self.exploration, str)
            else self.exploration >= 0,
            "exploration",
            f"must be 'restart', 'continue' or an ε / σ >= 0, got {self.exploration!r}",
        )
        if self.run is None:  # set, they would be stored and never used
            for key, what in (("exploration", "how a fine-tuned run explores"), ("checkpoint", "its source")):
                require(
                    getattr(self, key) == _INIT_DEFAULTS[key],
                    key,
                    f"says {what}, so it needs init.run (--init-from RUN)",
                )


_INIT_DEFAULTS = {"exploration": "continue", "checkpoint": "last"}


ALGORITHM_ACTIONS = {
    "dqn": "discrete",
    "td3": "continuous",
    "ilqr": "continuous",
    "qlearning": "discrete",
    "dwa": "continuous",
    "gap": "continuous",
}
"""The algorithms (each a config section of its name) and the actions each needs; the learners
behind them are declared in :mod:`navrl.learners.registry` (a test keeps the two in step)."""

PLANNING_ALGORITHMS = frozenset({"ilqr", "dwa", "gap"})
"""The algorithms that plan on a model or react to the scan instead of learning from
transitions (the registry's ``plans``; a test keeps the two in step): known without torch."""

ENV_ALGORITHMS = {"nav": ("dqn", "td3", "dwa", "gap"), "swingup": ("dqn", "td3", "ilqr", "qlearning")}
"""The tasks (``env``) and the algorithms that run on each."""

MAX_ENVS = 1024
"""Most robots one run trains side by side (each has its own tile of the pybullet world)."""


def _nav_dqn() -> DQNConfig:
    """DQN settings for lidar navigation (the defaults of `navrl train --algo dqn`)."""
    return DQNConfig(
        lr=5e-4,
        batch_size=256,
        learning_starts=2_000,
        train_freq=4,
        dueling=True,
        network=NetworkConfig(hidden_sizes=(192, 192)),
        target_update="soft",
        tau=0.005,
        policy_average_tau=0.001,
        epsilon=ScheduleConfig(kind="linear", start=1.0, end=0.05, decay_steps=20_000),
        replay=ReplayConfig(capacity=200_000, n_step=3),
    )


def _nav_td3() -> TD3Config:
    """TD3 settings for lidar navigation (the defaults of `navrl train --algo td3`)."""
    return TD3Config(
        batch_size=128,
        learning_starts=5_000,
        train_freq=2,
        policy_average_tau=0.002,
        exploration_noise=ScheduleConfig(kind="linear", start=0.6, end=0.1, decay_steps=100_000),
        actor=NetworkConfig(hidden_sizes=(128, 128)),
        critic=NetworkConfig(hidden_sizes=(128, 128)),
        replay=ReplayConfig(capacity=300_000),
    )


def _swingup_dqn() -> DQNConfig:
    """DQN settings for the cart-pole swing-up (the defaults of `navrl train --env swingup`)."""
    return DQNConfig(
        lr=1e-3,
        batch_size=128,
        learning_starts=2_000,
        train_freq=2,
        network=NetworkConfig(hidden_sizes=(128, 128)),
        target_update="soft",
        tau=0.005,
        epsilon=ScheduleConfig(kind="linear", start=1.0, end=0.05, decay_steps=20_000),
        replay=ReplayConfig(capacity=100_000, n_step=3),
    )


def _swingup_td3() -> TD3Config:
    """TD3 settings for the cart-pole swing-up."""
    return TD3Config(
        batch_size=128,
        learning_starts=2_000,
        train_freq=2,
        exploration_noise=ScheduleConfig(kind="constant", start=0.3),
        actor=NetworkConfig(hidden_sizes=(128, 128)),
        critic=NetworkConfig(hidden_sizes=(128, 128)),
        replay=ReplayConfig(capacity=100_000),
    )


def _nav_train() -> TrainConfig:
    """The schedule of a navigation run: 150,000 steps, ended early once 2 evaluations in a row
    (100 distinct validation episodes) all succeed."""
    return TrainConfig(stop_at_success=1.0, stop_window=2)


def _swingup_train() -> TrainConfig:
    """The schedule of a swing-up run: episodes are 500 steps, so evaluations are few and short."""
    return TrainConfig(steps=150_000, envs=4, eval_every=10_000, eval_episodes=20, mirror=False)


def _swingup_tabular_train() -> TrainConfig:
    """Tabular Q-learning's schedule on the swing-up: 2M steps (the course's budget), evaluated
    and checkpointed every 100,000 (a table's checkpoint is 1.4 MB: 200 of them would be 280 MB)."""
    return TrainConfig(
        steps=2_000_000, envs=4, eval_every=100_000, eval_episodes=20, checkpoint_every=100_000, mirror=False
    )


_SWINGUP_SCHEDULES = {"qlearning": _swingup_tabular_train}
"""The swing-up's schedules of their own, by algorithm (the others: :func:`_swingup_train`)."""


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines a run: the task, the algorithm, its settings, the schedule."""

    algo: str = "dqn"
    """Algorithm: 'dqn' or 'td3' (any task); 'dwa' or 'gap' (nav only); 'ilqr' or 'qlearning'
    (swingup only)."""
    env: str = "nav"
    """The task: 'nav' (lidar navigation, settings sim.*) or 'swingup' (cart-pole, settings swingup.*)."""
    sim: SimConfig = field(default_factory=SimConfig)
    """The navigation task: world, robot, lidar, goals and reward (env 'nav')."""
    swingup: SwingUpConfig = field(default_factory=SwingUpConfig)
    """The cart-pole swing-up task (env 'swingup')."""
    dqn: DQNConfig = field(default_factory=_nav_dqn)
    """DQN settings (used when algo is 'dqn')."""
    td3: TD3Config = field(default_factory=_nav_td3)
    """TD3 settings (used when algo is 'td3')."""
    ilqr: ILQRConfig = field(default_factory=ILQRConfig)
    """iLQR settings (used when algo is 'ilqr')."""
    qlearning: QLearningConfig = field(default_factory=QLearningConfig)
    """Tabular Q-learning settings (used when algo is 'qlearning')."""
    dwa: DWAConfig = field(default_factory=DWAConfig)
    """Dynamic window approach settings (used when algo is 'dwa')."""
    gap: GapConfig = field(default_factory=GapConfig)
    """Follow-the-gap settings (used when algo is 'gap')."""
    train: TrainConfig = field(default_factory=_nav_train)
    """Length, seeds and the cadence of evaluation, checkpoints and logs."""
    init: InitConfig = field(default_factory=InitConfig)
    """Where the networks start: fresh, or another run's weights (fine-tuning)."""

    def __post_init__(self) -> None:
        envs = ", ".join(repr(e) for e in ENV_ALGORITHMS)
        require(self.env in ENV_ALGORITHMS, "env", f"must be one of {envs}, got {self.env!r}")
        known = ", ".join(repr(a) for a in ALGORITHM_ACTIONS)
        require(self.algo in ALGORITHM_ACTIONS, "algo", f"must be one of {known}, got {self.algo!r}")
        allowed = ENV_ALGORITHMS[self.env]
        require(
            self.algo in allowed,
            "algo",
            f"{self.algo!r} does not run on env {self.env!r} (it runs {', '.join(map(repr, allowed))})",
        )
        needed = ALGORITHM_ACTIONS[self.algo]
        key = "sim.action" if self.env == "nav" else "swingup.action"
        require(
            self.action == needed,
            key,
            f"{self.algo} needs {needed} actions, got {self.action!r} (set {key}={needed})",
        )
        require(
            not (self.env == "swingup" and self.train.curriculum),
            "train.curriculum",
            "its stages change the navigation task (sim.* settings); env 'swingup' has no stages",
        )
        require(
            not (self.env == "swingup" and self.train.mirror),
            "train.mirror",
            "the mirror is the navigation robot's left-right symmetry; set train.mirror=false for swingup",
        )
        if self.algo not in PLANNING_ALGORITHMS:
            self.train.require_distinct_pools()

    @property
    def action(self) -> str:
        """The action kind of the run's task: 'discrete' or 'continuous'."""
        return self.sim.action if self.env == "nav" else self.swingup.action

    @property
    def task(self) -> SimConfig | SwingUpConfig:
        """The settings of the run's task: ``sim`` (nav; with a curriculum, its last stage's) or
        ``swingup``. What evaluation, export and pictures use."""
        if self.env != "nav":
            return self.swingup
        return self.stage_task(len(self.train.curriculum) - 1) if self.train.curriculum else self.sim

    def final(self) -> RunConfig:
        """This config with its curriculum's last stage as its ``sim`` and no curriculum: the
        run's task, as evaluation, export, pictures and recordings see it (itself without one)."""
        if self.env != "nav" or not self.train.curriculum:
            return self
        return dataclasses.replace(self, sim=self.task, train=dataclasses.replace(self.train, curriculum=()))

    def stage_task(self, stage: int) -> SimConfig:
        """The navigation settings of curriculum stage ``stage``: the run's sim with the stage's
        settings applied."""
        if not self.train.curriculum:
            return self.sim
        settings = self.train.curriculum[stage].settings
        return apply_overrides(self, settings).sim if settings else self.sim

    @property
    def world(self) -> str:
        """What the run's episodes happen in: the navigation world (a mix's worlds joined by
        commas; with a curriculum, the last stage's), or 'swingup'."""
        return self.task.world_label if self.env == "nav" else "swingup"


#: The sections only one task reads; set for the other task, they are an error, not ignored.
TASK_SECTIONS = {"nav": ("sim", "dwa", "gap"), "swingup": ("swingup", "ilqr", "qlearning")}


def task_defaults(env: str, algo: str | None = None) -> RunConfig:
    """The default config of a task (its own learner settings and schedule) for ``algo``
    (tabular Q-learning on the swing-up has a longer schedule of its own)."""
    if env == "swingup":
        train = _SWINGUP_SCHEDULES.get(algo, _swingup_train)()
        return RunConfig(env="swingup", dqn=_swingup_dqn(), td3=_swingup_td3(), train=train)
    return RunConfig()


def _deep_update(base: dict[str, Any], overlay: Mapping[str, Any]) -> dict[str, Any]:
    for key, value in overlay.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _deep_update(base[key], value)
        else:
            base[key] = value
    return base


SHIPPED_CONFIGS = Path(__file__).parent / "configs"
"""The config files navrl ships (``--config generalist.toml`` finds them by their bare name
when no such file is in the working folder)."""


def shipped_configs() -> list[str]:
    """The names of the config files navrl ships."""
    return sorted(p.name for p in SHIPPED_CONFIGS.glob("*.toml"))


def load_config_file(path: str) -> dict[str, Any]:
    """The settings in a config file: TOML (nested tables, e.g. ``[sim.lidar]``), or JSON
    (one object of objects) when the name ends in ``.json``."""
    from navrl.errors import NavrlError

    p = Path(path)
    if p.is_dir():
        raise NavrlError(f"config file '{p}' is a directory; give a .toml or .json file")
    if not p.is_file() and p.name == path and (SHIPPED_CONFIGS / path).is_file():
        p = SHIPPED_CONFIGS / path  # a config navrl ships, by its bare name
    if not p.is_file():
        shipped = ", ".join(shipped_configs())
        raise NavrlError(f"config file '{p}' does not exist (navrl ships: {shipped})")
    return read_settings_file(p, "config file")


def build_run_config(
    *,
    file: str | None = None,
    options: Mapping[str, Any] | None = None,
    overrides: Iterable[str] = (),
) -> RunConfig:
    """defaults < config file < command-line options < ``--set key=value``.

    ``options`` are dotted keys from named CLI options (``{"train.steps": 5000}``). The
    action space follows the algorithm (td3: continuous, dqn: discrete) unless
    ``sim.action`` is set explicitly.
    """
    from_file = load_config_file(file) if file is not None else {}
    pairs = {**(options or {}), **parse_overrides(overrides)}
    env = pairs.get("env", from_file.get("env", "nav"))
    for key, value in (("env", env), ("algo", pairs.get("algo", from_file.get("algo")))):
        if value is not None and not isinstance(value, str):  # a table or a list: unhashable below
            raise ConfigError(f"{key}: expected a name, got {value!r}")
    if env not in ENV_ALGORITHMS:
        raise ConfigError(f"env: must be one of {', '.join(map(repr, ENV_ALGORITHMS))}, got {env!r}")
    _check_task_keys(env, from_file, pairs)
    data = to_dict(task_defaults(env, pairs.get("algo", from_file.get("algo"))))
    _deep_update(data, from_file)
    for dotted, value in pairs.items():
        _set_dotted(data, dotted, value)
    section = "sim" if env == "nav" else "swingup"
    in_file = from_file.get(section, {})
    explicit_action = (isinstance(in_file, Mapping) and "action" in in_file) or f"{section}.action" in pairs
    if not explicit_action and isinstance(data[section], dict):  # not a table: from_dict says so
        data[section]["action"] = ALGORITHM_ACTIONS.get(data.get("algo"), "discrete")
    _let_presets_replace_default_widths(data, from_file, pairs)
    return from_dict(RunConfig, data)


def _check_task_keys(env: str, from_file: Mapping[str, Any], pairs: Mapping[str, Any]) -> None:
    """Refuse settings of the other task (``sim.lidar.n_beams`` for a swing-up, ``--world``
    included): they would be stored and silently ignored."""
    others = [s for e, sections in TASK_SECTIONS.items() if e != env for s in sections]
    keys = [*(f"{k}" for k in from_file), *pairs]
    for key in keys:
        head = key.split(".", 1)[0]
        if head in others:
            owner = next(e for e, sections in TASK_SECTIONS.items() if head in sections)
            what = "--world" if key == "sim.world" else key
            raise ConfigError(
                f"{what}: a setting of env {owner!r}, not of {env!r} (set env={owner} to use it)"
            )


def _let_presets_replace_default_widths(
    data: dict[str, Any], from_file: Mapping[str, Any], pairs: Mapping[str, Any]
) -> None:
    """A network ``preset`` chosen without ``hidden_sizes`` replaces the run default's widths
    (which need not be NetworkConfig's, e.g. TD3's (128, 128)); choosing both stays an error."""
    explicit = set(flatten(from_file))
    for dotted, value in pairs.items():
        explicit |= set(flatten({dotted: value})) if isinstance(value, Mapping) else {dotted}
    for key in explicit:
        head, _, leaf = key.rpartition(".")
        widths = f"{head}.hidden_sizes"
        if leaf != "preset" or widths in explicit:
            continue
        node: Any = data
        for part in head.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and node.get("preset") not in (None, "none"):
            node["hidden_sizes"] = list(NetworkConfig().hidden_sizes)
