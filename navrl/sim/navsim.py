"""NavSim, the batched navigation engine: N robots, each in its own tile of one pybullet world,
all state in numpy arrays, all lidar rays of a step traced in one batched call. The gymnasium
envs (:mod:`navrl.sim.env`) are thin views over it.

Shapes: ``N`` robots, ``B`` beams, ``O`` observation size (``sim.obs_layout.size``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from navrl.config import SimConfig, apply_overrides
from navrl.sim.bullet import SCAN_HEIGHT_M, BulletWorld, box_outline
from navrl.sim.geodesic import DistanceField, grid_graph
from navrl.sim.robot import ActionMap, Lidar, ObsLayout, integrate_unicycle
from navrl.sim.snapshot import check_robots, generator, restore_arrays
from navrl.sim.task import (
    LAYOUT_ATTEMPTS,
    FreeSpace,
    check_task_fits,
    clearance_reach_m,
    free_space,
    no_room_error,
    reward,
    sample_start_goal,
)
from navrl.sim.worlds import (
    EMPTY_LAYOUT,
    GRID_RESOLUTION_M,
    WALL_THICKNESS_M,
    Layout,
    check_world_files,
    draw_layout,
    fixed_clearance,
    get_world,
    grid_centers,
    with_layout_clearance,
)

_NO_OUTCOME = None
TILE_GAP_M = 1.0
"""Extra space between neighbouring tiles, beyond the lidar's reach (m)."""


def make_config(
    config: SimConfig | None = None,
    *,
    world: str | None = None,
    action: str | None = None,
    overrides: dict[str, Any] | Sequence[str] | None = None,
) -> SimConfig:
    """A SimConfig from a base config, the two common choices, and dotted-key overrides."""
    cfg = config or SimConfig()
    quick = {k: v for k, v in (("world", world), ("action", action)) if v is not None}
    if quick:
        cfg = apply_overrides(cfg, quick)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    return cfg


class NavSim:
    """N robots in tiles of one pybullet world: the batched engine behind both envs.

    Each robot has its own generator (``rngs[i]``) for layouts, start/goal and sensor noise,
    so its trajectory does not depend on the others. With a mix of worlds (``config.mix``),
    each robot has a tile of every world of the mix and each of its episodes draws the world
    (and so the tile) it happens in; with one world nothing is drawn for it.
    """

    def __init__(self, config: SimConfig, num_robots: int) -> None:
        if num_robots < 1:
            raise ValueError(f"num_robots must be >= 1, got {num_robots}")
        self.config = config
        mix = config.mix
        check_world_files(config.world_files)  # the run's world files as they were when it was made
        self.worlds = [get_world(name) for name, _ in mix]
        weights = np.array([weight for _, weight in mix])
        self.world_odds = weights / weights.sum()
        """The chance that an episode happens in each world of the mix."""
        for world in self.worlds:
            check_task_fits(config, world)
        self.world_label = ",".join(world.name for world in self.worlds)
        """The world's name, or the mix's names joined by commas."""
        self.n = num_robots
        self.actions = ActionMap(config)
        self.lidar = Lidar(config.lidar)
        robot, task = config.robot, config.task
        self.obs_layout = ObsLayout.of(config)
        diagonal = max(math.hypot(*world.size_m) for world in self.worlds)
        self.observation_space = self.obs_layout.space(robot, diagonal)
        # Sub-steps keep every move shorter than half the footprint radius: no tunnelling.
        fastest = max(abs(robot.v_min_mps), robot.v_max_mps) * robot.control_period_s
        self.substeps = max(1, math.ceil(fastest / (0.5 * robot.radius_m)))
        self.rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(num_robots)]

        self.bullet = BulletWorld(ray_threads=config.ray_threads)
        k = len(self.worlds)
        largest = max(max(world.size_m) for world in self.worlds)
        pitch = largest + 2 * (WALL_THICKNESS_M + config.lidar.max_range_m) + TILE_GAP_M
        cols = math.ceil(math.sqrt(num_robots * k))
        tiles = range(num_robots * k)  # robot i's tile of world w: i * k + w
        self.tile_origins_NK2 = np.array([[(t % cols) * pitch, (t // cols) * pitch] for t in tiles]).reshape(
            num_robots, k, 2
        )
        self.world_N = np.zeros(num_robots, dtype=np.int64)
        """The index (in ``worlds``) of the world each robot's episode happens in."""
        self.origin_N2 = self.tile_origins_NK2[:, 0].copy()
        """Each robot's tile origin in the pybullet world: that of its episode's world."""
        self._build_tiles()

        # free_space compares clearances with at most this; farther cells need no exact value.
        self._clearance_reach_m = clearance_reach_m(config)
        self._fixed_clearance = []
        self._fixed_space = []
        for world in self.worlds:
            clearance = fixed_clearance(world, self._clearance_reach_m)
            self._fixed_clearance.append(clearance)
            self._fixed_space.append(free_space(clearance, world, robot.radius_m, task.clearance_m))
        reward_cfg = config.reward
        self._geodesic = reward_cfg.kind == "progress" and reward_cfg.progress.distance == "geodesic"
        self._last_clearance: tuple[int, Layout | None, Any] = (-1, None, None)
        """The last layout's clearance grid (world, layout, grid): a reset reads it twice."""
        self._fixed_graphs: dict[int, Any] = {}
        """A world's grid graph, where no random obstacle changes it between episodes."""
        self.fields: list[DistanceField | None] = [None] * num_robots
        """Each robot's geodesic distance field to its goal (reward.progress.distance='geodesic')."""

        n = num_robots
        self.x, self.y, self.yaw = np.zeros(n), np.zeros(n), np.zeros(n)
        self.goal_x, self.goal_y = np.zeros(n), np.zeros(n)
        self.last_v, self.last_w = np.zeros(n), np.zeros(n)
        self.dist = np.zeros(n)
        self.progress_dist = np.zeros(n)
        """The goal distance the progress reward pays on: ``dist``, or the geodesic distance."""
        self.path_m = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.ranges_NB = np.full((n, config.lidar.n_beams), config.lidar.max_range_m)
        self.true_ranges_NB = self.ranges_NB.copy()
        self.layouts: list[Layout | None] = [None] * n
        lay = self.obs_layout
        self.history_NKF = np.zeros((n, lay.history, lay.frame_size), np.float32)
        """Each robot's last ``history`` frames, newest first (observation.history > 1)."""
        self._init_conditions()

    def _init_conditions(self) -> None:
        """Each robot's sensor and drive imperfections: the fixed settings, which domain
        randomisation (``config.randomize``) replaces with per-episode draws."""
        n, lidar, robot, rand = self.n, self.config.lidar, self.config.robot, self.config.randomize
        self.noise_N = np.full(n, lidar.noise_std_m)
        self.dropout_N = np.full(n, lidar.dropout_prob)
        self.bias_N = np.full(n, lidar.range_bias_m)
        self.jitter_NB = np.zeros((n, lidar.n_beams))
        self.latency_N = np.full(n, robot.latency_steps, dtype=np.int64)
        self.act_noise_N = np.full(n, robot.actuation_noise)
        self.slip_N = np.full(n, robot.slip)
        self.speed_N = np.ones(n)
        longest = max(robot.latency_steps, rand.latency_steps[1] if rand.latency_steps else 0)
        self.past_v_NL = np.zeros((n, longest))
        """The commands of the last ``longest`` steps, newest first (what latency delays)."""
        self.past_w_NL = np.zeros((n, longest))
        self._jitter = rand.beam_jitter_rad > 0
        self._drive_perturbed = bool(
            longest
            or robot.actuation_noise
            or robot.slip
            or rand.actuation_noise
            or rand.slip
            or rand.speed_scale
        )

    def _draw_conditions(self, i: int, rng: np.random.Generator) -> None:
        """Robot i's imperfections for its new episode, drawn from the randomisation ranges."""
        lidar, robot, rand = self.config.lidar, self.config.robot, self.config.randomize

        def draw(span: tuple[float, float] | None, fixed: float) -> float:
            return fixed if span is None else float(rng.uniform(span[0], span[1]))

        self.noise_N[i] = draw(rand.noise_std_m, lidar.noise_std_m)
        self.dropout_N[i] = draw(rand.dropout_prob, lidar.dropout_prob)
        bias = rand.range_bias_m
        self.bias_N[i] = lidar.range_bias_m + (float(rng.uniform(-bias, bias)) if bias else 0.0)
        if self._jitter:
            self.jitter_NB[i] = rng.uniform(-rand.beam_jitter_rad, rand.beam_jitter_rad, size=lidar.n_beams)
        latency = rand.latency_steps
        self.latency_N[i] = (
            robot.latency_steps if latency is None else int(rng.integers(latency[0], latency[1] + 1))
        )
        self.act_noise_N[i] = draw(rand.actuation_noise, robot.actuation_noise)
        self.slip_N[i] = draw(rand.slip, robot.slip)
        self.speed_N[i] = draw(rand.speed_scale, 1.0)

    @property
    def world(self):
        """The world of a single-world engine (a mix has none: see :meth:`world_of`)."""
        if len(self.worlds) != 1:
            raise RuntimeError(f"this NavSim draws its worlds from {self.world_label}; ask world_of(robot)")
        return self.worlds[0]

    def world_of(self, i: int):
        """The world robot ``i``'s current episode happens in."""
        return self.worlds[int(self.world_N[i])]

    # -- construction ------------------------------------------------------------------

    def _build_tiles(self) -> None:
        """Per tile: one static mesh body for the walls and fixed boxes, a capsule per fixed
        cylinder, one body per random obstacle (parked until an episode places it); a robot
        per robot, in the tile of its episode's world."""
        b = self.bullet
        self.robot_ids: list[int] = []
        self.random_box_ids: list[list[list[int]]] = []
        """[robot][world]: the bodies of that tile's random boxes."""
        self.random_cyl_ids: list[list[list[int]]] = []
        for origins_K2 in self.tile_origins_NK2:
            boxes_K, cyls_K = [], []
            for w, (ox, oy) in zip(self.worlds, origins_K2, strict=True):
                fixed = [box_outline(*box.size_m, *box.center_m, box.yaw_rad) for box in (*w.walls, *w.boxes)]
                b.add_obstacles(fixed, float(ox), float(oy))
                for c in w.cylinders:
                    b.add_cylinder(c.radius_m, ox + c.center_m[0], oy + c.center_m[1])
                boxes = [b.add_obstacles([box_outline(*size)]) for size in w.random.boxes_m]
                cyls = [b.add_cylinder(r) for r in w.random.cylinders_m]
                for body in (*boxes, *cyls):
                    b.park(body)
                boxes_K.append(boxes)
                cyls_K.append(cyls)
            self.random_box_ids.append(boxes_K)
            self.random_cyl_ids.append(cyls_K)
            ox, oy = origins_K2[0]
            self.robot_ids.append(b.add_robot(float(ox), float(oy), self.config.robot.radius_m))

    # -- episodes ----------------------------------------------------------------------

    def _place_layout(self, i: int, layout: Layout) -> None:
        """Move the random obstacles of robot i's tile to the layout's poses; park those it
        leaves out."""
        ox, oy = self.origin_N2[i]
        w = int(self.world_N[i])
        for j, body in enumerate(self.random_box_ids[i][w]):
            if j < len(layout.box_xy):
                self.bullet.move(body, ox + layout.box_xy[j, 0], oy + layout.box_xy[j, 1], layout.box_yaw[j])
            else:
                self.bullet.park(body)
        for j, body in enumerate(self.random_cyl_ids[i][w]):
            if j < len(layout.cylinder_xy):
                self.bullet.move(body, ox + layout.cylinder_xy[j, 0], oy + layout.cylinder_xy[j, 1])
            else:
                self.bullet.park(body)

    def _layout_space(self, w: int, layout: Layout) -> FreeSpace:
        if layout.empty:
            return self._fixed_space[w]
        robot, task = self.config.robot, self.config.task
        return free_space(self._clearance(w, layout), self.worlds[w], robot.radius_m, task.clearance_m)

    def _clearance(self, w: int, layout: Layout) -> np.ndarray:
        """World ``w``'s clearance grid with the layout's random obstacles (exact near them only)."""
        if layout.empty:
            return self._fixed_clearance[w]
        last_w, last_layout, grid = self._last_clearance
        if last_layout is not layout or last_w != w:  # a reset asks twice (start and goal, field)
            fixed, world = self._fixed_clearance[w], self.worlds[w]
            grid = with_layout_clearance(fixed, world, layout, self._clearance_reach_m)
            self._last_clearance = (w, layout, grid)
        return grid

    def _distance_field(self, i: int) -> DistanceField:
        """Robot i's geodesic distance field to its goal, in its episode's layout."""
        w, layout = int(self.world_N[i]), self.layouts[i]
        assert layout is not None
        free = self._clearance(w, layout) > self.config.robot.radius_m  # where its centre may be
        graph = self._fixed_graphs.get(w) if layout.empty else None
        if graph is None:
            graph = grid_graph(free, GRID_RESOLUTION_M)
            if layout.empty:
                self._fixed_graphs[w] = graph
        xs, ys = grid_centers(self.worlds[w])
        return DistanceField(graph, free, xs, ys, (float(self.goal_x[i]), float(self.goal_y[i])))

    def _progress_distance(self, idx: np.ndarray | None) -> np.ndarray:
        """The goal distance the progress reward pays on, of robots idx (None: all)."""
        if not self._geodesic:
            return self.dist if idx is None else self.dist[idx]
        rows = range(self.n) if idx is None else idx.tolist()
        return np.array([self.fields[i].at(self.x[i], self.y[i]) for i in rows])  # type: ignore[union-attr]

    def _draw_episode(
        self, w: int, rng: np.random.Generator, options: dict[str, Any]
    ) -> tuple[Layout, tuple[float, float, float, float, float]]:
        """A layout of world ``w`` and a (start x, y, yaw, goal x, y) that fits it, from options
        or drawn."""
        world = self.worlds[w]
        for _ in range(LAYOUT_ATTEMPTS):
            layout = draw_layout(world, rng) if options.get("layout", True) else EMPTY_LAYOUT
            if "start" in options and "goal" in options:
                (sx, sy, syaw), (gx, gy) = options["start"], options["goal"]
                return layout, (float(sx), float(sy), float(syaw), float(gx), float(gy))
            sample = sample_start_goal(
                self._layout_space(w, layout), self.config.task.min_goal_distance_m, rng
            )
            if sample is not None:
                if "start" in options:
                    sample = (*(float(v) for v in options["start"]), sample[3], sample[4])
                if "goal" in options:
                    sample = (*sample[:3], *(float(v) for v in options["goal"]))
                return layout, sample
        raise no_room_error(world)

    def reset_robots(
        self, idx: Sequence[int] | np.ndarray, options: dict[str, Any] | None = None
    ) -> np.ndarray:
        """Start a new episode for robots ``idx``; returns their observations (len(idx), O).

        ``options`` (for scripted episodes; applied to every robot in idx): ``"start"``:
        (x, y, yaw) in the arena frame (m, rad); ``"goal"``: (x, y) (m); ``"layout": False``
        leaves the random obstacles out of the world. In a mix, the robot's generator first
        draws the episode's world.
        """
        options = options or {}
        idx = np.asarray(idx, dtype=np.int64)
        for i in idx:
            rng = self.rngs[i]
            if len(self.worlds) > 1:
                self.world_N[i] = w = int(rng.choice(len(self.worlds), p=self.world_odds))
                self.origin_N2[i] = self.tile_origins_NK2[i, w]
            layout, (sx, sy, syaw, gx, gy) = self._draw_episode(int(self.world_N[i]), rng, options)
            self._place_layout(i, layout)
            self.layouts[i] = layout
            self.x[i], self.y[i], self.yaw[i] = sx, sy, (syaw + math.pi) % (2 * math.pi) - math.pi
            self.goal_x[i], self.goal_y[i] = gx, gy
            if self._geodesic:
                self.fields[i] = self._distance_field(int(i))
            if self.config.randomize.active:  # after the episode's draws: the same episodes, another robot
                self._draw_conditions(int(i), rng)
            self.past_v_NL[i] = self.past_w_NL[i] = 0.0
            self.last_v[i] = self.last_w[i] = 0.0
            self.path_m[i] = 0.0
            self.steps[i] = 0
        self.bullet.place_robots(
            [self.robot_ids[i] for i in idx.tolist()],
            self.origin_N2[idx, 0] + self.x[idx],
            self.origin_N2[idx, 1] + self.y[idx],
        )
        self.dist[idx] = np.hypot(self.goal_x[idx] - self.x[idx], self.goal_y[idx] - self.y[idx])
        self.progress_dist[idx] = self._progress_distance(idx)
        self._scan(idx)
        return self._observe(idx, reset=True)

    # -- stepping ----------------------------------------------------------------------

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every robot one control period.

        Returns obs (N, O), reward, terminated, truncated (N,) and info arrays: ``outcome``
        (object: 'success' / 'collision' / 'timeout' / None), ``distance_to_goal_m``,
        ``path_length_m``.
        """
        v_N, w_N = self.actions.commands(actions)
        if len(v_N) != self.n:
            raise ValueError(f"expected {self.n} actions, got {len(v_N)}")
        collided = self._move(*self._applied(v_N, w_N)) if self._drive_perturbed else self._move(v_N, w_N)
        self.steps += 1
        w_prev_N = self.last_w
        self.last_v, self.last_w = v_N, w_N
        d_prev = self.progress_dist
        self.dist = np.hypot(self.goal_x - self.x, self.goal_y - self.y)
        self.progress_dist = self._progress_distance(None)
        self._scan(None)
        task = self.config.task
        success = ~collided & (self.dist <= task.goal_radius_m)
        terminated = collided | success
        truncated = ~terminated & (self.steps >= task.max_steps)
        r = reward(
            self.config.reward,
            d_prev_N=d_prev,
            d_now_N=self.progress_dist,
            min_range_N=self.true_ranges_NB.min(axis=1),
            v_N=v_N,
            w_N=w_N,
            w_prev_N=w_prev_N,
            omega_max_radps=self.config.robot.omega_max_radps,
            success_N=success,
            collision_N=collided,
            robot_radius_m=self.config.robot.radius_m,
        )
        outcome = np.empty(self.n, dtype=object)  # all None
        if terminated.any() or truncated.any():
            outcome[success] = "success"
            outcome[collided] = "collision"
            outcome[truncated] = "timeout"
        info = {
            "outcome": outcome,
            "distance_to_goal_m": self.dist.copy(),
            "path_length_m": self.path_m.copy(),
        }
        if len(self.worlds) > 1:
            info["world"] = self.world_N.copy()  # the index in worlds of each robot's episode's world
        return self._observe(None), r, terminated, truncated, info

    def _applied(self, v_N: np.ndarray, w_N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the drive does with the commands: the command of ``latency_N`` steps ago,
        within the robot's real speed limits, less the slip, with actuation noise."""
        if self.past_v_NL.shape[1]:
            v_hist = np.concatenate([v_N[:, None], self.past_v_NL], axis=1)  # [:, k]: k steps ago
            w_hist = np.concatenate([w_N[:, None], self.past_w_NL], axis=1)
            rows = np.arange(self.n)
            v_N, w_N = v_hist[rows, self.latency_N], w_hist[rows, self.latency_N]
            self.past_v_NL, self.past_w_NL = v_hist[:, :-1], w_hist[:, :-1]
        robot = self.config.robot
        v_N = np.clip(v_N, self.speed_N * robot.v_min_mps, self.speed_N * robot.v_max_mps)
        w_N = np.clip(w_N, -self.speed_N * robot.omega_max_radps, self.speed_N * robot.omega_max_radps)
        kept = 1.0 - self.slip_N
        v_N, w_N = v_N * kept, w_N * kept
        for i in np.flatnonzero(self.act_noise_N > 0):
            n_v, n_w = self.rngs[i].normal(0.0, self.act_noise_N[i], size=2)
            v_N[i] *= 1.0 + n_v
            w_N[i] *= 1.0 + n_w
        return v_N, w_N

    def _move(self, v_N: np.ndarray, w_N: np.ndarray) -> np.ndarray:
        """Drive every robot for one control period, in sub-steps; a robot stops where it
        first touches something. Returns which robots collided (N,)."""
        dt = self.config.robot.control_period_s / self.substeps
        collided = np.zeros(self.n, dtype=bool)
        for k in range(self.substeps):
            # Everyone moves in the first sub-step; afterwards only those still free.
            sel: slice | np.ndarray = slice(None) if k == 0 else np.flatnonzero(~collided)
            ids = self.robot_ids if k == 0 else [self.robot_ids[i] for i in sel.tolist()]  # type: ignore[union-attr]
            if not ids:
                break
            x, y = self.x[sel], self.y[sel]
            nx, ny, nyaw = integrate_unicycle(x, y, self.yaw[sel], v_N[sel], w_N[sel], dt)
            self.path_m[sel] += np.hypot(nx - x, ny - y)
            self.x[sel], self.y[sel], self.yaw[sel] = nx, ny, nyaw
            self.bullet.place_robots(ids, self.origin_N2[sel, 0] + nx, self.origin_N2[sel, 1] + ny)
            self.bullet.update_contacts()
            collided[sel] = self.bullet.touching(ids)
        return collided

    # -- sensing -----------------------------------------------------------------------

    def _scan(self, idx: np.ndarray | None) -> None:
        """Trace the lidar of robots idx (None: all); store true and measured ranges."""
        sel = slice(None) if idx is None else idx
        origins, ends = self.lidar.rays(
            self.origin_N2[sel, 0] + self.x[sel],
            self.origin_N2[sel, 1] + self.y[sel],
            self.yaw[sel],
            SCAN_HEIGHT_M,
            self.jitter_NB[sel] if self._jitter else None,
        )
        true = self.bullet.cast_rays(origins, ends).reshape(-1, self.config.lidar.n_beams)
        true *= self.lidar.max_range_m
        self.true_ranges_NB[sel] = true
        for row, i in enumerate(range(self.n) if idx is None else idx.tolist()):
            self.ranges_NB[i] = self.lidar.measure(
                true[row],
                self.rngs[i],
                noise_std_m=self.noise_N[i],
                dropout_prob=self.dropout_N[i],
                bias_m=self.bias_N[i],
            )

    def _observe(self, idx: np.ndarray | None, *, reset: bool = False) -> np.ndarray:
        """Observations (len(idx), O) of robots idx (None: all), laid out as ``obs_layout``: the
        current frame, and with a history the frames before it (at a reset: copies of the first)."""
        frames = self._frame(idx)
        if self.obs_layout.history == 1:
            return frames
        sel = slice(None) if idx is None else idx
        if reset:
            self.history_NKF[sel] = frames[:, None, :]
        else:  # a step: every robot's frames age by one
            self.history_NKF[:, 1:] = self.history_NKF[:, :-1].copy()
            self.history_NKF[:, 0] = frames
        return self.history_NKF[sel].reshape(len(frames), self.obs_layout.size).copy()  # never a view

    def _frame(self, idx: np.ndarray | None) -> np.ndarray:
        """The current frames (len(idx), frame_size) of robots idx (None: all)."""
        lay = self.obs_layout
        sel = slice(None) if idx is None else idx
        x, y, yaw = self.x[sel], self.y[sel], self.yaw[sel]
        obs = np.empty((len(x), lay.frame_size), dtype=np.float32)
        np.multiply(self.ranges_NB[sel], 1.0 / lay.max_range_m, out=obs[:, lay.lidar], casting="same_kind")
        bearing = np.arctan2(self.goal_y[sel] - y, self.goal_x[sel] - x) - yaw
        # The scalar features, in obs_layout order (goal_distance, goal_cos, goal_sin, [last command]).
        extra = obs[:, lay.goal_distance :].T
        extra[0] = self.dist[sel] * (1.0 / lay.goal_distance_scale_m)
        extra[1] = np.cos(bearing)
        extra[2] = np.sin(bearing)
        if lay.last_command:
            extra[3] = self.last_v[sel] * (1.0 / lay.v_max_mps)
            extra[4] = self.last_w[sel] * (1.0 / lay.omega_max_radps)
        return obs

    # -- saving and restoring ---------------------------------------------------------

    _ARRAYS = (
        "x",
        "y",
        "yaw",
        "goal_x",
        "goal_y",
        "last_v",
        "last_w",
        "dist",
        "progress_dist",
        "path_m",
        "steps",
        "ranges_NB",
        "true_ranges_NB",
        "world_N",
        "origin_N2",
        "noise_N",
        "dropout_N",
        "bias_N",
        "jitter_NB",
        "latency_N",
        "act_noise_N",
        "slip_N",
        "speed_N",
        "past_v_NL",
        "past_w_NL",
        "history_NKF",
    )
    """The arrays :meth:`state` saves; a state saved before some of them existed (an older
    navrl) leaves those as a fresh engine has them: one world, no imperfections drawn."""

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly: poses, goals, layouts, counters, sensor
        readings and every robot's generator. Plain data: numpy arrays, ints, strings."""
        if any(layout is None for layout in self.layouts):
            raise RuntimeError("NavSim.state() before every robot has been reset")
        return {
            "num_robots": self.n,
            "world": self.world_label,
            **{name: getattr(self, name).copy() for name in self._ARRAYS},
            "layouts": [
                {
                    "box_xy": lay.box_xy.copy(),
                    "box_yaw": lay.box_yaw.copy(),
                    "cylinder_xy": lay.cylinder_xy.copy(),
                }
                for lay in self.layouts  # type: ignore[union-attr]
            ],
            "rngs": [rng.bit_generator.state for rng in self.rngs],
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state` of a NavSim built with the same config."""
        check_robots(state, self.n, self.world_label)
        restore_arrays(self, state, [name for name in self._ARRAYS if name in state])
        for i, (lay, rng_state) in enumerate(zip(state["layouts"], state["rngs"], strict=True)):
            layout = Layout(
                np.asarray(lay["box_xy"], dtype=np.float64).reshape(-1, 2),
                np.asarray(lay["box_yaw"], dtype=np.float64).reshape(-1),
                np.asarray(lay["cylinder_xy"], dtype=np.float64).reshape(-1, 2),
            )
            self._place_layout(i, layout)
            self.layouts[i] = layout
            self.rngs[i] = generator(rng_state)
            if self._geodesic:  # a function of the layout and the goal: rebuilt, not saved
                self.fields[i] = self._distance_field(i)
        if "progress_dist" not in state:  # saved before the geodesic distance existed: straight
            self.progress_dist = self.dist.copy()
        self.bullet.place_robots(self.robot_ids, self.origin_N2[:, 0] + self.x, self.origin_N2[:, 1] + self.y)

    def observations(self) -> np.ndarray:
        """The current observation of every robot (N, O), as the last step or reset returned it."""
        if self.obs_layout.history > 1:
            return self.history_NKF.reshape(self.n, -1).copy()
        return self._frame(None)

    def close(self) -> None:
        self.bullet.close()
