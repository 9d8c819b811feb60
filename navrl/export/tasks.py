"""What each task's exported policy commands: the command's components and units, the discrete
table or the continuous scaling, the observation's layout, and the env's own mapping from an
action to the command (the reference of the parity check).

Navigation commands ``[v_mps, omega_radps]`` (B, 2) from an observation whose lidar slots the
graph makes finite first; the swing-up commands ``[force_n]`` (B, 1), the horizontal force on
the cart. A continuous action a ∈ [-1, 1]^C becomes ``centre + clip(a, -1, 1) * half_range``,
component by component, which is the env's mapping written once for both tasks.

Shape suffixes: B batch, A discrete actions, C command components.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from navrl.config import RunConfig, to_dict
from navrl.export.heads import LIDAR_INVALID_INPUT
from navrl.sim.robot import ObsLayout

NAV_COMMAND_MEANING = "[v_mps, omega_radps]: linear (m/s) and angular (rad/s, CCW) velocity"
FORCE_COMMAND_MEANING = "[force_n]: the horizontal force on the cart (N; + pushes toward +x)"
NAN_STOPS = "where the policy output is NaN (a NaN among the other features), command = {zero}: {what}"


@dataclass(frozen=True)
class CommandSpec:
    """A task's exported command, and how the env turns an action into it."""

    names: tuple[str, ...]
    """The command's components, units in the name (``v_mps``, ``force_n``)."""
    meaning: str
    obs_size: int
    lidar: tuple[tuple[int, int], ...]
    """(start, stop) of the lidar slots of each frame of the observation, in order; (): none."""
    table_AC: np.ndarray
    """The discrete actions' commands, in physical units."""
    centre_C: np.ndarray
    """Continuous actions: command = centre_C + clip(a, -1, 1) * half_range_C."""
    half_range_C: np.ndarray
    discrete: bool
    control_period_s: float
    observation: dict[str, Any]
    """The sidecar's description of the observation."""
    invalid_input: dict[str, str]
    limits: dict[str, float] = field(default_factory=dict)
    """The command's limits by name, for the sidecar of a continuous action."""
    task: dict[str, Any] = field(default_factory=dict)
    """The sidecar's description of where the policy acts (world, or plant)."""

    def commands(self, env_action: np.ndarray) -> np.ndarray:
        """(B, C) float64 commands of a batch of env actions, as the env computes them."""
        if self.discrete:
            return self.table_AC[np.asarray(env_action, dtype=np.int64).reshape(-1)]
        a_BC = np.clip(np.asarray(env_action, dtype=np.float64).reshape(-1, len(self.names)), -1.0, 1.0)
        return self.centre_C + a_BC * self.half_range_C

    def action(self) -> dict[str, Any]:
        """The sidecar's description of the action and of how the command follows from it."""
        if self.discrete:
            rows = [
                {"index": i, **dict(zip(self.names, map(float, row), strict=True))}
                for i, row in enumerate(self.table_AC)
            ]
            return {
                "kind": "discrete",
                "command": f"command = table[argmax(q_values)]; {self.invalid_input['command']}",
                "table": rows,
            }
        low, high = self.centre_C - self.half_range_C, self.centre_C + self.half_range_C
        return {
            "kind": "continuous",
            "command": (
                "a = clip(action, -1, 1); command = centre + a * half_range, component by component, "
                f"so a = -1 gives {list(map(float, low))} and a = +1 {list(map(float, high))}; "
                f"{self.invalid_input['command']}"
            ),
            "centre": [float(c) for c in self.centre_C],
            "half_range": [float(h) for h in self.half_range_C],
            **self.limits,
        }


def _nav_observation(layout: ObsLayout) -> dict[str, Any]:
    return {
        **layout.to_dict(),
        "dtype": "float32",
        "lidar_beams": layout.n_beams,
        "lidar_max_range_m": layout.max_range_m,
        "goal_distance_scale_m": layout.goal_distance_scale_m,
        "v_max_mps": layout.v_max_mps,
        "omega_max_radps": layout.omega_max_radps,
    }


def nav_spec(cfg: RunConfig, sim) -> CommandSpec:
    """Navigation: (v, ω) from the lidar, the goal and the last command (a NavSim ``sim``)."""
    actions, layout = sim.actions, sim.obs_layout
    return CommandSpec(
        names=("v_mps", "omega_radps"),
        meaning=NAV_COMMAND_MEANING,
        obs_size=layout.size,
        lidar=tuple(
            (layout.frame(j).start + layout.lidar.start, layout.frame(j).start + layout.lidar.stop)
            for j in range(layout.history)
        ),
        table_AC=np.asarray(actions.table(), dtype=np.float64).reshape(-1, 2),
        centre_C=np.array([(actions.v_min + actions.v_max) / 2, 0.0]),
        half_range_C=np.array([(actions.v_max - actions.v_min) / 2, actions.w_max]),
        discrete=cfg.action == "discrete",
        control_period_s=cfg.sim.robot.control_period_s,
        observation=_nav_observation(layout),
        invalid_input={
            "lidar": LIDAR_INVALID_INPUT,
            "command": NAN_STOPS.format(zero="[0, 0]", what="stop"),
        },
        limits={"v_min_mps": actions.v_min, "v_max_mps": actions.v_max, "omega_max_radps": actions.w_max},
        task={"world": cfg.sim.world_label},
    )


def swingup_spec(cfg: RunConfig, sim) -> CommandSpec:
    """The swing-up: the force on the cart from (x, ẋ, sin θ, cos θ, θ̇) (a SwingUpSim ``sim``)."""
    from navrl.sim.swingup import OBS_SIZE, VELOCITY_LIMIT

    plant = cfg.swingup.plant
    force = plant.force_max_n
    fields = ("x_m", "x_dot_mps", "sin_theta", "cos_theta", "theta_dot_radps")
    return CommandSpec(
        names=("force_n",),
        meaning=FORCE_COMMAND_MEANING,
        obs_size=OBS_SIZE,
        lidar=(),
        table_AC=np.asarray(sim.forces, dtype=np.float64).reshape(-1, 1),
        centre_C=np.array([0.0]),
        half_range_C=np.array([force]),
        discrete=cfg.action == "discrete",
        control_period_s=plant.dt_s,
        observation={
            "size": OBS_SIZE,
            "dtype": "float32",
            "fields": {name: [i, i + 1] for i, name in enumerate(fields)},
            "theta": "the pole's angle: 0 upright, pi hanging down, growing as the pole tips toward +x",
            "ranges": {
                "x_m": [-cfg.swingup.track_limit_m, cfg.swingup.track_limit_m],
                "x_dot_mps": [-VELOCITY_LIMIT, VELOCITY_LIMIT],
                "sin_theta": [-1.0, 1.0],
                "cos_theta": [-1.0, 1.0],
                "theta_dot_radps": [-VELOCITY_LIMIT, VELOCITY_LIMIT],
            },
            "clipped": "x_dot_mps and theta_dot_radps are clipped to their ranges, as the env does",
        },
        invalid_input={"command": NAN_STOPS.format(zero="[0]", what="no force")},
        limits={"force_max_n": force},
        task={"plant": to_dict(plant)},
    )


def command_spec(cfg: RunConfig, sim) -> CommandSpec:
    """The command of the run's task, with ``sim`` the task's engine (:func:`navrl.sim.tasks.make_sim`)."""
    return swingup_spec(cfg, sim) if cfg.env == "swingup" else nav_spec(cfg, sim)
