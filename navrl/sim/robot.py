"""Differential-drive kinematics, the action spaces, and the lidar model — batched over robots.

Shapes: ``N`` robots, ``B`` lidar beams. Poses are arrays ``x_N, y_N, yaw_N`` (m, rad; yaw
CCW from +x). Nothing here calls pybullet: the lidar model turns poses into rays and hit
fractions into ranges; :mod:`navrl.sim.bullet` traces them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from navrl.config import LidarConfig, RobotConfig, SimConfig
from navrl.errors import ConfigError


def integrate_unicycle(
    x_N: np.ndarray, y_N: np.ndarray, yaw_N: np.ndarray, v_N: np.ndarray, w_N: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact pose after holding (v, ω) for dt_s.

    The robot follows an arc whose chord has length v·dt·sinc(ω·dt/2) and points along the
    mean heading yaw + ω·dt/2; for ω = 0 this is the straight line of length v·dt.
    """
    half_turn = (0.5 * dt_s) * w_N
    # sin(h) / h without dividing by zero: h ± 1e-300 is h for any h != 0, and gives 1 at h = 0.
    h = half_turn + np.copysign(1e-300, half_turn)
    chord = (v_N * dt_s) * (np.sin(h) / h)
    mid = yaw_N + half_turn
    return x_N + chord * np.cos(mid), y_N + chord * np.sin(mid), wrap_angle(mid + half_turn)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-π, π)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class ActionMap:
    """Maps policy actions to wheel commands (v m/s, ω rad/s), for either action mode.

    * discrete: an index into ``config.discrete_actions`` (fractions of v_max and ω_max).
    * continuous: a in [-1, 1]^2; v = v_min + (a0 + 1)/2 (v_max - v_min), ω = a1 ω_max.
    """

    def __init__(self, config: SimConfig) -> None:
        robot = config.robot
        self.mode = config.action
        self.v_min, self.v_max, self.w_max = robot.v_min_mps, robot.v_max_mps, robot.omega_max_radps
        table = np.asarray(config.discrete_actions, dtype=np.float64)
        self.table_v = table[:, 0] * self.v_max
        self.table_w = table[:, 1] * self.w_max
        if self.mode == "discrete":
            self.space: gym.Space = gym.spaces.Discrete(len(table))
        else:
            self.space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def commands(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v_N, ω_N) for a batch of actions: (N,) ints or (N, 2) floats."""
        if self.mode == "discrete":
            idx = np.asarray(actions, dtype=np.int64).reshape(-1)
            try:
                if idx.size and idx.min() < 0:
                    raise IndexError
                return self.table_v[idx], self.table_w[idx]
            except IndexError:
                raise ValueError(
                    f"discrete action out of range [0, {len(self.table_v)}): {actions}"
                ) from None
        a = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
        a = np.minimum(np.maximum(a, -1.0), 1.0)
        v = self.v_min + (a[:, 0] + 1.0) * 0.5 * (self.v_max - self.v_min)
        return v, a[:, 1] * self.w_max

    def table(self) -> list[tuple[float, float]]:
        """The discrete table in physical units, [(v m/s, ω rad/s), ...]."""
        return [(float(v), float(w)) for v, w in zip(self.table_v, self.table_w, strict=True)]

    def mirror(self) -> dict[str, tuple]:
        """The mirror image of each action (ω negated): ``action_index`` (discrete: the index
        of each entry's mirror in the table) or ``action_sign`` (continuous: (1, -1))."""
        if self.mode == "continuous":
            return {"action_sign": (1.0, -1.0)}
        index = []
        for k, (v, w) in enumerate(zip(self.table_v, self.table_w, strict=True)):
            match = np.flatnonzero(np.isclose(self.table_v, v) & np.isclose(self.table_w, -w))
            if match.size == 0:
                raise ConfigError(
                    f"sim.discrete_actions[{k}] ({v / self.v_max:g}, {w / self.w_max:g}) has no mirror "
                    f"image ({v / self.v_max:g}, {-w / self.w_max:g}) in the table; add it, or set "
                    "train.mirror=false"
                )
            index.append(int(match[0]))
        return {"action_index": tuple(index)}


def beam_angles(lidar: LidarConfig) -> np.ndarray:
    """(B,) beam angles in the robot frame (rad, CCW from the heading): see
    :meth:`~navrl.config.LidarConfig.beam_angles`."""
    return np.asarray(lidar.beam_angles(), dtype=np.float64)


class Lidar:
    """Ray geometry for a batch of robots, and the sensor model applied to true ranges."""

    def __init__(self, lidar: LidarConfig) -> None:
        self.config = lidar
        self.angles_B = beam_angles(lidar)
        self.max_range_m = lidar.max_range_m

    def rays(
        self,
        x_N: np.ndarray,
        y_N: np.ndarray,
        yaw_N: np.ndarray,
        z: float,
        jitter_NB: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and ends, each (N·B, 3), robot-major (all of robot 0's beams first);
        ``jitter_NB``: each robot's beam angle errors (rad), added to the beams' angles."""
        n, b = len(x_N), len(self.angles_B)
        theta_NB = yaw_N[:, None] + self.angles_B
        if jitter_NB is not None:
            theta_NB = theta_NB + jitter_NB
        origins = np.empty((n, b, 3))
        origins[..., 0] = x_N[:, None]
        origins[..., 1] = y_N[:, None]
        origins[..., 2] = z
        ends = np.empty((n, b, 3))
        np.multiply(np.cos(theta_NB), self.max_range_m, out=ends[..., 0])
        np.multiply(np.sin(theta_NB), self.max_range_m, out=ends[..., 1])
        ends[..., 2] = 0.0
        ends += origins
        return origins.reshape(-1, 3), ends.reshape(-1, 3)

    def measure(
        self,
        true_B: np.ndarray,
        rng: np.random.Generator,
        *,
        noise_std_m: float | None = None,
        dropout_prob: float | None = None,
        bias_m: float | None = None,
    ) -> np.ndarray:
        """What the sensor reports for one robot's true ranges: a bias on the beams that hit
        something, noise, dropouts, clipping. The figures default to the sensor's config; a
        robot's own (domain randomisation) replace them."""
        cfg = self.config
        noise = cfg.noise_std_m if noise_std_m is None else noise_std_m
        dropout = cfg.dropout_prob if dropout_prob is None else dropout_prob
        bias = cfg.range_bias_m if bias_m is None else bias_m
        ranges = true_B
        if bias:
            ranges = np.where(ranges < self.max_range_m, ranges + bias, ranges)
        if noise > 0:
            ranges = ranges + rng.normal(0.0, noise, size=ranges.shape)
        if dropout > 0:
            ranges = np.where(rng.random(ranges.shape) < dropout, self.max_range_m, ranges)
        return np.minimum(np.maximum(ranges, 0.0), self.max_range_m)


@dataclass(frozen=True)
class ObsLayout:
    """Where each quantity sits in the flat float32 observation vector, and its scaling.

    ``obs[lidar]`` = range / max_range_m for each beam (angles in ``beam_angles_rad``);
    ``obs[goal_distance]`` = distance to goal / goal_distance_scale_m;
    ``obs[goal_cos]``, ``obs[goal_sin]`` = cos and sin of the goal bearing in the robot frame;
    ``obs[last_v]`` = previous v / v_max; ``obs[last_omega]`` = previous ω / ω_max, only with
    ``last_command`` (else ``last_v`` and ``last_omega`` are None and the frame ends at goal_sin).

    These fields make one frame (``frame_size`` values); with ``history`` k > 1 the vector is k
    frames, the current one first, then the k - 1 before it, each laid out the same way
    (``frame(j)``: the slice of frame j). The fields' indices are the current frame's.
    """

    n_beams: int
    beam_angles_rad: tuple[float, ...]
    max_range_m: float
    goal_distance_scale_m: float
    v_max_mps: float
    omega_max_radps: float
    last_command: bool = True
    history: int = 1

    @classmethod
    def of(cls, config: SimConfig) -> ObsLayout:
        """The layout of the observations of ``config``."""
        return cls(
            n_beams=config.lidar.n_beams,
            beam_angles_rad=tuple(float(a) for a in beam_angles(config.lidar)),
            max_range_m=config.lidar.max_range_m,
            goal_distance_scale_m=config.task.goal_distance_scale_m,
            v_max_mps=config.robot.v_max_mps,
            omega_max_radps=config.robot.omega_max_radps,
            last_command=config.observation.last_command,
            history=config.observation.history,
        )

    def mirror(self) -> dict[str, tuple]:
        """The observation of the mirror-image scene (left and right swapped):
        ``mirrored[i] = obs_sign[i] * obs[obs_index[i]]``. The beam at angle θ reads what the
        beam at -θ read, the goal bearing's sine and the turn rate change sign."""
        angles = np.asarray(self.beam_angles_rad)
        index = list(range(self.frame_size))
        for k, theta in enumerate(angles):
            match = np.flatnonzero(
                np.isclose(np.cos(angles), math.cos(theta)) & np.isclose(np.sin(angles), -math.sin(theta))
            )
            if match.size == 0:
                raise ConfigError(
                    f"the lidar has a beam at {theta:.4g} rad but none at {-theta:.4g} rad, so its scan "
                    "has no mirror image; set train.mirror=false"
                )
            index[k] = int(match[0])
        sign = [1.0] * self.frame_size
        sign[self.goal_sin] = -1.0
        if self.last_omega is not None:
            sign[self.last_omega] = -1.0
        return {  # every earlier frame mirrors the same way, in its own slice
            "obs_index": tuple(j * self.frame_size + i for j in range(self.history) for i in index),
            "obs_sign": tuple(sign * self.history),
        }

    @property
    def lidar(self) -> slice:
        return slice(0, self.n_beams)

    @property
    def goal_distance(self) -> int:
        return self.n_beams

    @property
    def goal_cos(self) -> int:
        return self.n_beams + 1

    @property
    def goal_sin(self) -> int:
        return self.n_beams + 2

    @property
    def last_v(self) -> int | None:
        return self.n_beams + 3 if self.last_command else None

    @property
    def last_omega(self) -> int | None:
        return self.n_beams + 4 if self.last_command else None

    @property
    def frame_size(self) -> int:
        """The values of one frame: the scan, the goal's distance and bearing, the last command."""
        return self.n_beams + 3 + 2 * self.last_command

    @property
    def size(self) -> int:
        return self.frame_size * self.history

    def frame(self, j: int) -> slice:
        """The slice of frame ``j`` (0: the current one, j: j steps before)."""
        return slice(j * self.frame_size, (j + 1) * self.frame_size)

    def to_dict(self) -> dict:
        """The layout as plain data, for export sidecars and recordings."""
        fields = {
            "lidar": [self.lidar.start, self.lidar.stop],
            "goal_distance": self.goal_distance,
            "goal_cos": self.goal_cos,
            "goal_sin": self.goal_sin,
        }
        out = {
            "size": self.size,
            "frame_size": self.frame_size,
            "history": self.history,
            "history_order": "frame j, values j·frame_size to (j+1)·frame_size - 1, is j steps old; "
            "fields index frame 0",
            "fields": fields,
            "lidar_beam_angles_rad": list(self.beam_angles_rad),
            "lidar_normalisation": f"range_m / {self.max_range_m}",
            "goal_distance_normalisation": f"distance_m / {self.goal_distance_scale_m}",
        }
        if self.last_command:
            fields |= {"last_v": self.last_v, "last_omega": self.last_omega}
            out |= {
                "last_v_normalisation": f"v_mps / {self.v_max_mps}",
                "last_omega_normalisation": f"omega_radps / {self.omega_max_radps}",
            }
        return out

    def space(self, robot: RobotConfig, max_goal_distance_m: float) -> gym.spaces.Box:
        """The observation Box; the goal distance is bounded by the arena's diagonal."""
        low = np.zeros(self.frame_size, dtype=np.float32)
        high = np.ones(self.frame_size, dtype=np.float32)
        high[self.goal_distance] = max_goal_distance_m / self.goal_distance_scale_m
        low[self.goal_cos : self.goal_sin + 1] = -1.0
        if self.last_command:
            low[self.last_v] = min(0.0, robot.v_min_mps / robot.v_max_mps)
            low[self.last_omega] = -1.0
        return gym.spaces.Box(np.tile(low, self.history), np.tile(high, self.history), dtype=np.float32)


def mirror_symmetry(config: SimConfig) -> dict[str, tuple]:
    """The task's left-right mirror symmetry as index maps and signs on observations and
    actions (the fields of :class:`navrl.learners.mirror.Mirror`). Rewards, outcomes and
    episode lengths are the same in the mirror image. Raises ConfigError when the lidar's
    beams or the discrete action table are not symmetric."""
    return {**ObsLayout.of(config).mirror(), **ActionMap(config).mirror()}
