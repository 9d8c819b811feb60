"""Iterative LQR (Li & Todorov 2004; regularisation and line search after Tassa, Erez & Todorov 2012)
for a plant with one bounded control input, on a quadratic cost.

    cost = Σ_t ½ (s_t − s*)ᵀ Q (s_t − s*) + ½ r u_t²  +  ½ (s_T − s*)ᵀ Q_f (s_T − s*)

Each iteration linearises the model along the current plan (s_t, u_t), runs the backward pass
for the feed-forward terms k_t and the gains K_t, with μ added to V_xx in Q_uu and Q_ux
(Levenberg-Marquardt), and a forward pass u_t + α k_t + K_t (ŝ_t − s_t) from the same start,
trying α = 1, ½, ¼, … until the cost drops. A step that cannot make Q_uu positive or lower the
cost raises μ; an accepted one lowers it. The force bound is kept exactly: where the
feed-forward step would cross it, it is clipped and that step's gain is zero (the 1-D case of
box-constrained DDP).

Shape suffixes: T steps, S state entries.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.linalg import solve_discrete_are

from navrl.config import ILQRConfig

LINE_SEARCH = tuple(0.5**i for i in range(10))
"""Step sizes α the forward pass tries, largest first."""
MIN_REDUCTION_RATIO = 1e-4
"""An α is accepted when the cost drops by at least this fraction of the predicted drop."""


class Model(Protocol):
    def step(self, s_S: np.ndarray, u: float) -> np.ndarray: ...

    def rollout(self, s0_S: np.ndarray, u_T: np.ndarray) -> np.ndarray: ...

    def jacobians(self, s_TS: np.ndarray, u_T: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class QuadraticCost:
    """½ eᵀ diag(q) e + ½ r u² a step, ½ eᵀ diag(q_final) e at the end; e = s − target."""

    q_S: np.ndarray
    r: float
    q_final_S: np.ndarray
    target_S: np.ndarray

    @classmethod
    def from_config(cls, config: ILQRConfig, target_S: Sequence[float]) -> QuadraticCost:
        return cls(
            np.asarray(config.q, np.float64),
            float(config.r),
            np.asarray(config.q_final, np.float64),
            np.asarray(target_S, np.float64),
        )

    def total(self, s_TS: np.ndarray, u_T: np.ndarray) -> float:
        e = s_TS - self.target_S
        running = 0.5 * float(np.sum(e[:-1] ** 2 * self.q_S)) + 0.5 * self.r * float(np.sum(u_T**2))
        return running + 0.5 * float(np.sum(e[-1] ** 2 * self.q_final_S))


@dataclass
class Plan:
    """A trajectory and its local feedback law: u = u_t + k_t·α + K_t (s − s_t)."""

    s_TS: np.ndarray
    """States (T + 1, S), from the start the plan was made for."""
    u_T: np.ndarray
    """Forces (T,)."""
    K_TS: np.ndarray
    """Feedback gains (T, S) of the last backward pass."""
    cost: float
    """The plan's cost."""

    def mirrored(self, flip_S: np.ndarray) -> Plan:
        """The plan of the mirror-image plant: s → F s, u → −u for a symmetry F = diag(flip_S)
        of the dynamics and the cost (u = u_t + K (s − s_t) becomes −u_t + (−K F)(s' − F s_t))."""
        return Plan(self.s_TS * flip_S, -self.u_T, -self.K_TS * flip_S, self.cost)

    def shifted(self, steps: int) -> Plan:
        """The plan ``steps`` steps on, its last step repeated to keep the horizon."""
        if steps == 0:
            return self
        pad = lambda a: np.concatenate([a[steps:], np.repeat(a[-1:], steps, axis=0)])  # noqa: E731
        return Plan(pad(self.s_TS), pad(self.u_T), pad(self.K_TS), self.cost)

    def control(self, t: int, s_S: np.ndarray, u_max: float) -> float:
        """The time-varying feedback law's force at step t for the measured state."""
        u = self.u_T[t] + float(self.K_TS[t] @ (s_S - self.s_TS[t]))
        return float(np.clip(u, -u_max, u_max))


@dataclass
class Regularisation:
    """μ and its growth rate Δ, carried from one optimisation to the next when warm-starting."""

    mu: float
    delta: float = 1.0

    def succeeded(self, config: ILQRConfig) -> None:
        self.delta = min(1.0, self.delta / config.mu_factor)
        self.mu *= self.delta
        if self.mu < config.mu_min:
            self.mu = 0.0

    def failed(self, config: ILQRConfig) -> None:
        self.delta = max(config.mu_factor, self.delta * config.mu_factor)
        self.mu = max(config.mu_min, self.mu * self.delta)


@dataclass
class Result:
    plan: Plan
    costs: list[float] = field(default_factory=list)
    """The cost of the initial plan, then after each accepted iteration (strictly falling)."""
    cost_iterations: list[int] = field(default_factory=list)
    """The iteration after which each of ``costs`` was reached (0: the initial plan)."""
    iterations: int = 0
    """Iterations run (accepted or not)."""
    converged: bool = False


def optimize(
    model: Model,
    s0_S: np.ndarray,
    u_init_T: np.ndarray,
    cost: QuadraticCost,
    config: ILQRConfig,
    *,
    u_max: float,
    iterations: int,
    regularisation: Regularisation | None = None,
) -> Result:
    """Improve the force sequence ``u_init_T`` from the start ``s0_S`` for up to ``iterations``."""
    reg = regularisation if regularisation is not None else Regularisation(config.mu_init)
    u_T = np.clip(np.asarray(u_init_T, np.float64), -u_max, u_max)
    s_TS = model.rollout(s0_S, u_T)
    current = cost.total(s_TS, u_T)
    result = Result(Plan(s_TS, u_T, np.zeros((len(u_T), s_TS.shape[1])), current), [current], [0])
    for _ in range(iterations):
        result.iterations += 1
        A_TSS, B_TS = model.jacobians(s_TS[:-1], u_T)
        backward = _backward(A_TSS, B_TS, s_TS, u_T, cost, reg.mu, u_max)
        accepted = None
        if backward is not None:  # else Q_uu was not positive
            k_T, gains_TS, dv1, dv2 = backward
            if -(dv1 + dv2) <= config.tolerance * abs(current):
                # the full step promises less than the tolerance: the plan is (locally) optimal;
                # keep it with this pass's gains, and μ as it is
                result.plan = Plan(s_TS, u_T, gains_TS, current)
                result.converged = True
                break
            accepted = _line_search(model, s0_S, s_TS, u_T, k_T, gains_TS, cost, current, dv1, dv2, u_max)
        if accepted is None:  # regularise more
            reg.failed(config)
            if reg.mu > config.mu_max:
                break
            continue
        s_TS, u_T, new = accepted
        reg.succeeded(config)
        drop = (current - new) / max(abs(current), 1e-12)
        current = new
        result.plan = Plan(s_TS, u_T, gains_TS, current)
        result.costs.append(current)
        result.cost_iterations.append(result.iterations)
        if drop < config.tolerance:
            result.converged = True
            break
    return result


def _backward(A_TSS, B_TS, s_TS, u_T, cost: QuadraticCost, mu: float, u_max: float):
    """k (T,), K (T, S) and the predicted cost change's terms, or None if Q_uu is not positive.

    Q_uu and Q_ux are regularised as with V_xx + μI: Q_uu + μ bᵀb, Q_ux + μ bᵀA. The terms that
    do not depend on V are computed for all steps at once before the (sequential) recursion."""
    n, size = B_TS.shape
    q_SS = np.diag(cost.q_S)
    e_TS = s_TS - cost.target_S
    qx_TS = cost.q_S * e_TS[:-1]
    qu_T = (cost.r * np.asarray(u_T, dtype=np.float64)).tolist()
    bA_TS = np.einsum("ti,tij->tj", B_TS, A_TSS)
    bb_T = np.einsum("ti,ti->t", B_TS, B_TS).tolist()
    u_list = np.asarray(u_T, dtype=np.float64).tolist()
    v_S = cost.q_final_S * e_TS[-1]
    v_SS = np.diag(cost.q_final_S)
    k_T = np.zeros(n)
    K_TS = np.zeros((n, size))
    zeros = np.zeros(size)
    dv1 = dv2 = 0.0
    r = cost.r
    for t in range(n - 1, -1, -1):
        A, b = A_TSS[t], B_TS[t]
        M = v_SS @ A
        q_x = qx_TS[t] + v_S @ A
        q_u = qu_T[t] + float(b @ v_S)
        q_xx = q_SS + A.T @ M
        q_uu = r + float(b @ v_SS @ b)
        q_ux = b @ M
        q_uu_reg = q_uu + mu * bb_T[t]
        if q_uu_reg <= 0:
            return None
        k = -q_u / q_uu_reg
        u = u_list[t]
        lo, hi = -u_max - u, u_max - u
        if k < lo or k > hi:  # the bound is active: clip the step, no feedback through it
            k = min(max(k, lo), hi)
            K = zeros
        else:
            K = (q_ux + mu * bA_TS[t]) * (-1.0 / q_uu_reg)
        k_T[t] = k
        K_TS[t] = K
        dv1 += k * q_u
        dv2 += 0.5 * k * k * q_uu
        v_S = q_x + K * (q_uu * k + q_u) + q_ux * k
        # q_xx + q_uu K Kᵀ + K q_uxᵀ + q_ux Kᵀ, kept symmetric
        half = np.multiply.outer(K, 0.5 * q_uu * K + q_ux)
        v_SS = q_xx + half + half.T
    return k_T, K_TS, dv1, dv2


def _line_search(model, s0_S, s_TS, u_T, k_T, K_TS, cost, current, dv1, dv2, u_max):
    """The first α whose forward pass lowers the cost enough: (states, forces, cost), or None."""
    # python floats in the loop: a 4-vector in numpy costs more in overhead than in arithmetic
    ref, forces, steps, gains = s_TS.tolist(), u_T.tolist(), k_T.tolist(), K_TS.tolist()
    step = model.step_floats
    for alpha in LINE_SEARCH:
        s = tuple(float(value) for value in s0_S)
        states, new_forces = [s], []
        for r, u0, k, g in zip(ref, forces, steps, gains, strict=False):
            u = (
                u0
                + alpha * k
                + g[0] * (s[0] - r[0])
                + g[1] * (s[1] - r[1])
                + g[2] * (s[2] - r[2])
                + g[3] * (s[3] - r[3])
            )
            u = min(max(u, -u_max), u_max)
            new_forces.append(u)
            s = step(*s, u)
            states.append(s)
        new_s, new_u = np.array(states), np.array(new_forces)
        new = cost.total(new_s, new_u)
        predicted = -(alpha * dv1 + alpha * alpha * dv2)
        if new < current and (predicted <= 0 or (current - new) >= MIN_REDUCTION_RATIO * predicted):
            return new_s, new_u, new
    return None


def wrap_angle(theta: float) -> float:
    """θ in (−π, π]: the upright target is then the nearest one, 0, not a full turn away."""
    return float(np.pi - (np.pi - theta) % (2 * np.pi))


class ILQRController:
    """iLQR in closed loop on a plant whose state entry ``angle_index`` is an angle.

    :meth:`plan` optimises a trajectory from a start (the run's "training"); :meth:`act` then
    either re-plans from each measured state, warm-started from the last plan shifted by one
    step (``mode = 'mpc'``), or follows the stored plan's time-varying feedback law
    (``'feedback'``)."""

    def __init__(
        self,
        model: Model,
        config: ILQRConfig,
        *,
        target_S,
        u_max: float,
        angle_index: int,
        mirror_S: Sequence[float] | None = None,
    ) -> None:
        self.model = model
        self.mirror_S = None if mirror_S is None else np.asarray(mirror_S, dtype=np.float64)
        """A symmetry of the plant (s → diag(mirror_S) s with u → −u): an episode then starts
        from whichever of the plan and its mirror image suits its first state better."""
        self.config = config
        self.cost = QuadraticCost.from_config(config, target_S)
        self.u_max = u_max
        self.angle_index = angle_index
        self.nominal: Plan | None = None
        """The offline plan (what a checkpoint stores)."""
        self._plan: Plan | None = None
        self._t = 0
        self._reg = Regularisation(config.mu_init)
        self._lqr: np.ndarray | None = None
        self.planning_s: list[float] = []
        """Seconds each :meth:`act` spent planning (MPC), for the report."""

    def plan(self, s0_S: np.ndarray) -> Result:
        """Optimise from ``s0_S`` (its angle wrapped to (−π, π]) for up to max_iterations,
        starting from zero force."""
        s0_S = self._aligned(s0_S, np.zeros_like(s0_S))
        result = optimize(
            self.model,
            s0_S,
            np.zeros(self.config.horizon),
            self.cost,
            self.config,
            u_max=self.u_max,
            iterations=self.config.max_iterations,
        )
        self.nominal = result.plan
        self.reset()
        return result

    def reset(self) -> None:
        """Start a new episode from the nominal plan."""
        self._plan, self._t = self.nominal, 0
        self._reg = Regularisation(self.config.mu_init)

    def act(self, s_S: np.ndarray) -> float:
        """The force for the measured state ``s_S``."""
        assert self._plan is not None, "plan() first, or set nominal and reset()"
        if self._t == 0 and self.mirror_S is not None:
            self._plan = self._better_start(s_S)
        plan, t = self._plan, self._t
        self._t += 1
        if self.config.mode == "feedback":
            if t >= len(plan.u_T):  # past the plan: LQR about the target
                s_S = self._aligned(s_S, self.cost.target_S)
                u = -float(self._hold_gain() @ (s_S - self.cost.target_S))
                return float(np.clip(u, -self.u_max, self.u_max))
            return plan.control(t, self._aligned(s_S, plan.s_TS[t]), self.u_max)
        started = time.perf_counter()
        s_S = self._aligned(s_S, plan.s_TS[1 if t else 0])  # where the last plan put us now
        warm = plan.u_T if t == 0 else np.append(plan.u_T[1:], plan.u_T[-1])
        result = optimize(
            self.model,
            s_S,
            warm,
            self.cost,
            self.config,
            u_max=self.u_max,
            iterations=self.config.mpc_iterations,
            regularisation=self._reg,
        )
        if len(result.costs) > 1 or result.converged:
            self._plan = result.plan
            force = float(self._plan.u_T[0])
        else:  # no step was accepted: follow the last plan's feedback law, one step on
            now = 1 if t else 0
            force = plan.control(now, self._aligned(s_S, plan.s_TS[now]), self.u_max)
            self._plan = plan.shifted(now)
        self.planning_s.append(time.perf_counter() - started)
        return force

    def _better_start(self, s_S: np.ndarray) -> Plan:
        """The nominal plan or its mirror image, whichever its feedback law follows from ``s_S``
        at the lower cost (a start perturbed past the plan's side swings up the other way)."""
        assert self.nominal is not None and self.mirror_S is not None
        best, best_cost = self.nominal, math.inf
        for plan in (self.nominal, self.nominal.mirrored(self.mirror_S)):
            s = self._aligned(s_S, plan.s_TS[0])
            states, forces = [s], []
            for t in range(len(plan.u_T)):
                u = plan.control(t, self._aligned(states[-1], plan.s_TS[t]), self.u_max)
                forces.append(u)
                states.append(self.model.step(states[-1], u))
            cost = self.cost.total(np.array(states), np.array(forces))
            if cost < best_cost:
                best, best_cost = plan, cost
        return best

    def _aligned(self, s_S: np.ndarray, reference_S: np.ndarray) -> np.ndarray:
        """``s_S`` with its angle moved by whole turns to lie within π of the reference's."""
        s = np.array(s_S, dtype=np.float64)
        i = self.angle_index
        s[i] = reference_S[i] + wrap_angle(s[i] - reference_S[i])
        return s

    def _hold_gain(self) -> np.ndarray:
        """The infinite-horizon discrete LQR gain (S,) about the target, with the cost's Q and r."""
        if self._lqr is None:
            target = self.cost.target_S
            A_1SS, B_1S = self.model.jacobians(target[None, :], np.zeros(1))
            A, B = A_1SS[0], B_1S[0][:, None]
            Q, R = np.diag(self.cost.q_S), np.array([[self.cost.r]])
            P = solve_discrete_are(A, B, Q, R)
            self._lqr = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)[0]
        return self._lqr
