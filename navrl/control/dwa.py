"""The dynamic window approach (Fox, Burgard & Thrun 1997) on a lidar scan and a goal bearing.

The controller sees what a learned navigation policy sees — the scan, the goal's distance
and bearing (and the last command) — and commands (v, ω) within the robot's limits. Every
candidate (v, ω) of a grid over [v_min, v_max] × [-ω_max, ω_max] is followed as a circular
arc, in the robot's frame, for ``horizon_s``; the scan's returns (beams short of max range)
are the obstacles. An arc is admissible when its first ``min_free_s`` keep the robot's disc
(radius + margin) off every return; among the admissible arcs the one with the best score

    goal_weight · progress + heading_weight · heading + clearance_weight · free + speed_weight · v / v_max

is driven for one control period: ``progress`` is the reduction of the distance to the goal
along the arc (its nearest point to the goal) over v_max · horizon, ``heading`` is
1 − |bearing of the goal from the arc's end| / π, ``free`` is the share of the arc before its
first contact. Turning on the spot never collides (the robot is a disc), so with v_min = 0
some arc is always admissible; where none is (v_min > 0, every arc blocked) the robot drives
the best scored of the arcs that stay free longest. Reversing arcs (v_min < 0) are traced
backwards and checked like the others. The arcs are the same every step: their points are computed once, and a
step is one matrix product of arc points against scan points per robot.

Shape suffixes: B robots, C candidates, K points per arc, L beams.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navrl.config import DWAConfig, SimConfig


@dataclass(frozen=True)
class Sensing:
    """Where the controller finds what it needs in a navigation observation, and the robot."""

    beam_angles_L: np.ndarray
    max_range_m: float
    goal_distance_scale_m: float
    v_min_mps: float
    v_max_mps: float
    omega_max_radps: float
    radius_m: float

    @classmethod
    def of(cls, sim: SimConfig) -> Sensing:
        return cls(
            beam_angles_L=np.asarray(sim.lidar.beam_angles()),
            max_range_m=sim.lidar.max_range_m,
            goal_distance_scale_m=sim.task.goal_distance_scale_m,
            v_min_mps=sim.robot.v_min_mps,
            v_max_mps=sim.robot.v_max_mps,
            omega_max_radps=sim.robot.omega_max_radps,
            radius_m=sim.robot.radius_m,
        )

    def decode(self, obs_BO: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ranges_BL in m, goal_B2 in the robot frame in m) from observations: the layout is
        lidar / max_range, goal distance / scale, cos and sin of the goal bearing, ..."""
        n = len(self.beam_angles_L)
        obs = np.asarray(obs_BO, dtype=np.float64)
        ranges_BL = np.clip(obs[:, :n], 0.0, 1.0) * self.max_range_m
        distance_B = obs[:, n] * self.goal_distance_scale_m
        goal_B2 = distance_B[:, None] * obs[:, n + 1 : n + 3]
        return ranges_BL, goal_B2


def arcs(config: DWAConfig, sensing: Sensing) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The candidates (v_C, ω_C) and the points (C, K, 3) = x, y, heading of each arc after
    k · arc_step_s, k = 1..K."""
    v = np.linspace(sensing.v_min_mps, sensing.v_max_mps, config.v_samples)
    w = np.linspace(-sensing.omega_max_radps, sensing.omega_max_radps, config.omega_samples)
    v_C, w_C = (a.reshape(-1) for a in np.meshgrid(v, w, indexing="ij"))
    k = max(1, round(config.horizon_s / config.arc_step_s))
    t_K = np.arange(1, k + 1) * config.arc_step_s
    theta_CK = w_C[:, None] * t_K[None, :]
    straight = np.abs(w_C) < 1e-9
    safe_w = np.where(straight, 1.0, w_C)[:, None]
    x_CK = np.where(straight[:, None], v_C[:, None] * t_K, v_C[:, None] * np.sin(theta_CK) / safe_w)
    y_CK = np.where(straight[:, None], 0.0, v_C[:, None] * (1.0 - np.cos(theta_CK)) / safe_w)
    return v_C, w_C, np.stack([x_CK, y_CK, theta_CK], axis=-1)


class DWAController:
    """(v, ω) for a batch of navigation observations; see the module docstring."""

    def __init__(self, config: DWAConfig, sensing: Sensing) -> None:
        self.config, self.sensing = config, sensing
        self.v_C, self.w_C, arc_CK3 = arcs(config, sensing)
        self.points_CK2 = arc_CK3[..., :2]
        self.heading_CK = arc_CK3[..., 2]
        c, k = self.points_CK2.shape[:2]
        self._flat_P2 = self.points_CK2.reshape(c * k, 2)
        self._sq_P = (self._flat_P2**2).sum(axis=1)
        self._cos_L = np.cos(sensing.beam_angles_L)
        self._sin_L = np.sin(sensing.beam_angles_L)
        self._free_k = max(1, math.ceil(config.min_free_s / config.arc_step_s - 1e-9))
        self._reach_m = sensing.v_max_mps * config.horizon_s

    def first_contact(self, ranges_BL: np.ndarray) -> np.ndarray:
        """(B, C) the index of each arc's first point within radius + margin of a return (K: none)."""
        b = len(ranges_BL)
        c, k = self.points_CK2.shape[:2]
        reach = self.sensing.radius_m + self.config.margin_m
        # Only returns an arc can touch matter: those within the arcs' reach plus the disc.
        near_BL = ranges_BL < min(self._reach_m + reach, self.sensing.max_range_m * (1 - 1e-6))
        m = int(near_BL.sum(axis=1).max(initial=0))
        if m == 0:
            return np.full((b, c), k)
        keep_BM = np.argsort(~near_BL, axis=1, kind="stable")[:, :m]  # the near returns first
        r_BM = np.take_along_axis(ranges_BL, keep_BM, axis=1)
        hit_BM = np.take_along_axis(near_BL, keep_BM, axis=1)
        far = 1e6
        ox_BL = np.where(hit_BM, r_BM * self._cos_L[keep_BM], far)
        oy_BL = np.where(hit_BM, r_BM * self._sin_L[keep_BM], far)
        # |p - o|² = |p|² + |o|² - 2 p·o, all arc points against all returns of each robot
        px_P, py_P = self._flat_P2[:, 0], self._flat_P2[:, 1]
        dot_BPL = px_P[None, :, None] * ox_BL[:, None, :] + py_P[None, :, None] * oy_BL[:, None, :]
        d2_BPL = self._sq_P[None, :, None] + (ox_BL**2 + oy_BL**2)[:, None, :] - 2 * dot_BPL
        touching_BCK = (d2_BPL.min(axis=2) < reach * reach).reshape(b, c, k)
        return np.where(touching_BCK.any(axis=2), touching_BCK.argmax(axis=2), k)

    def scores(self, obs_BO: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(score_BC, with -inf for the inadmissible arcs; first contact index_BC)."""
        score_BC, contact_BC, admissible_BC = self._scored(obs_BO)
        return np.where(admissible_BC, score_BC, -np.inf), contact_BC

    def _scored(self, obs_BO: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(score_BC of every arc, first contact index_BC, admissible_BC)."""
        cfg = self.config
        ranges_BL, goal_B2 = self.sensing.decode(obs_BO)
        contact_BC = self.first_contact(ranges_BL)
        k = self.points_CK2.shape[1]
        # Progress: the goal distance now against the arc's nearest approach before contact.
        d0_B = np.hypot(goal_B2[:, 0], goal_B2[:, 1])
        diff_BCK2 = self.points_CK2[None] - goal_B2[:, None, None, :]
        d_BCK = np.hypot(diff_BCK2[..., 0], diff_BCK2[..., 1])
        before_BCK = np.arange(k)[None, None, :] < contact_BC[..., None]
        nearest_BC = np.where(before_BCK, d_BCK, d0_B[:, None, None]).min(axis=2)
        progress_BC = (d0_B[:, None] - nearest_BC) / max(self._reach_m, 1e-9)
        # Heading: the goal's bearing seen from the last free point of the arc.
        last_BC = np.maximum(contact_BC - 1, 0)
        c_idx = np.arange(len(self.v_C))[None, :]
        end_BC2 = self.points_CK2[c_idx, last_BC]
        end_heading_BC = self.heading_CK[c_idx, last_BC]
        to_goal_BC2 = goal_B2[:, None, :] - end_BC2
        bearing_BC = np.arctan2(to_goal_BC2[..., 1], to_goal_BC2[..., 0]) - end_heading_BC
        bearing_BC = np.abs(np.arctan2(np.sin(bearing_BC), np.cos(bearing_BC)))
        heading_BC = 1.0 - bearing_BC / math.pi
        free_BC = contact_BC / k
        speed_C = self.v_C / max(self.sensing.v_max_mps, 1e-9)
        score_BC = (
            cfg.goal_weight * progress_BC
            + cfg.heading_weight * heading_BC
            + cfg.clearance_weight * free_BC
            + cfg.speed_weight * speed_C[None, :]
        )
        on_the_spot_C = np.abs(self.v_C) < 1e-12  # a disc turning in place touches nothing new
        return score_BC, contact_BC, (contact_BC >= self._free_k) | on_the_spot_C[None, :]

    def commands(self, obs_BO: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v_B, ω_B): the best admissible arc of each robot; with none admissible, the best
        scored of the arcs whose first contact comes latest."""
        score_BC, contact_BC, admissible_BC = self._scored(obs_BO)
        latest_BC = contact_BC == contact_BC.max(axis=1, keepdims=True)
        blocked_B = ~admissible_BC.any(axis=1)
        choice_BC = np.where(blocked_B[:, None], latest_BC, admissible_BC)
        best_B = np.where(choice_BC, score_BC, -np.inf).argmax(axis=1)
        return self.v_C[best_B], self.w_C[best_B]
