"""Episode traces: what a recording or a picture needs of an evaluation episode, collected
step by step from a NavSim."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from navrl.sim.worlds import Box, Cylinder, layout_shapes

if TYPE_CHECKING:
    from navrl.sim.env import NavSim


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
        world = sim.world_of(robot)
        boxes, cylinders = layout_shapes(world, sim.layouts[robot])  # type: ignore[arg-type]
        self.index, self.seed = index, seed
        self.boxes = tuple(boxes[len(world.walls) :])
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


class InOrder:
    """Traces handed on in episode order: episodes finish out of order (many run side by side),
    so a finished trace waits until all earlier ones are done, then goes to ``sink``, or into
    ``traces`` when there is no sink."""

    def __init__(self, sink: Callable[[Any], None] | None = None) -> None:
        self.sink = sink
        self.traces: list[Any] = []
        self._finished: dict[int, Any] = {}
        self._next = 0

    def _finish(self, episode: int, trace: Any) -> None:
        self._finished[episode] = trace
        while self._next in self._finished:
            ready = self._finished.pop(self._next)
            self._next += 1
            if self.sink is None:
                self.traces.append(ready)
            else:
                self.sink(ready)


class TraceCollector(InOrder):
    """Builds an :class:`EpisodeTrace` of every episode while ``evaluate_policy`` runs it.

    It is a ``navrl.evaluate.EpisodeObserver``: it reads the NavSim's arrays at each reset
    and step. Episodes finish out of order (16 run side by side); finished traces are handed
    to ``sink`` in episode order as soon as all earlier ones are done, or kept in
    ``traces`` when there is no sink.
    """

    def __init__(self, sink: Callable[[EpisodeTrace], None] | None = None) -> None:
        super().__init__(sink)
        self._running: dict[int, _TraceBuilder] = {}

    def episode_started(self, episode: int, seed: int, sim: NavSim, robot: int) -> None:
        self._running[episode] = _TraceBuilder(episode, seed, sim, robot)

    def stepped(
        self, episode: int, sim: NavSim, robot: int, action: Any, extras: dict[str, np.ndarray], reward: float
    ) -> None:
        self._running[episode].step(sim, robot, action, extras, reward)

    def episode_ended(self, episode: int, outcome: str, episode_return: float, path_length_m: float) -> None:
        self._finish(episode, self._running.pop(episode).build(outcome, episode_return, path_length_m))
