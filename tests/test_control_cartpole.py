"""The cart-pole model against pybullet, and iLQR on it (open loop and in closed loop)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from navrl.config import CartPoleConfig, ILQRConfig, from_dict
from navrl.control.cartpole import CartPoleModel
from navrl.control.ilqr import ILQRController, QuadraticCost, optimize, wrap_angle
from navrl.errors import ConfigError
from navrl.sim.cartpole import CartPoleSim

HANGING = np.array([0.0, 0.0, np.pi, 0.0])
UPRIGHT = np.zeros(4)


def test_the_jacobians_are_those_of_the_discrete_step() -> None:
    model = CartPoleModel(CartPoleConfig())
    rng = np.random.default_rng(0)
    s_TS, u_T = rng.normal(size=(12, 4)) * [1, 2, 3, 4], rng.uniform(-10, 10, 12)
    A_TSS, B_TS = model.jacobians(s_TS, u_T)
    eps = 1e-6
    for t in range(len(u_T)):
        for j in range(4):
            d = np.eye(4)[j] * eps
            numeric = (model.step(s_TS[t] + d, u_T[t]) - model.step(s_TS[t] - d, u_T[t])) / (2 * eps)
            np.testing.assert_allclose(A_TSS[t, :, j], numeric, atol=1e-7)
        numeric = (model.step(s_TS[t], u_T[t] + eps) - model.step(s_TS[t], u_T[t] - eps)) / (2 * eps)
        np.testing.assert_allclose(B_TS[t], numeric, atol=1e-7)


@pytest.mark.parametrize("substeps", [1, 4])
def test_the_model_matches_pybullet_over_a_second(substeps: int) -> None:
    """Same equations, same integrator: within 1e-9 after 50 control steps of random forces."""
    config = CartPoleConfig(substeps=substeps, pole_mass_kg=0.3, pole_length_m=0.8)
    model, sim = CartPoleModel(config), CartPoleSim(config)
    rng = np.random.default_rng(1)
    try:
        for _ in range(3):
            s = rng.uniform(-1, 1, 4) * [1, 1, np.pi, 3]
            sim.reset(s)
            for _ in range(50):
                u = rng.uniform(-config.force_max_n, config.force_max_n)
                s = model.step(s, u)
                np.testing.assert_allclose(sim.step(u), s, atol=1e-9)
    finally:
        sim.close()


def test_ilqr_lowers_the_cost_at_every_accepted_iteration_and_swings_the_pole_up() -> None:
    cart, config = CartPoleConfig(), ILQRConfig()

    def swing_up(iterations: int):
        """The swing-up from hanging, optimised for up to ``iterations``."""
        return optimize(
            CartPoleModel(cart),
            HANGING,
            np.zeros(config.horizon),
            QuadraticCost.from_config(config, UPRIGHT),
            config,
            u_max=cart.force_max_n,
            iterations=iterations,
        )

    result = swing_up(config.max_iterations)
    costs = result.costs
    assert len(costs) > 10 and all(a > b for a, b in itertools.pairwise(costs)), costs
    # Each cost is the plan's after the iteration it is filed under: stopping the same
    # optimisation there ends on that cost (checked where rejected iterations left a gap).
    at = result.cost_iterations
    assert at[0] == 0 and all(a < b for a, b in itertools.pairwise(at)) and at[-1] <= result.iterations
    after_gaps = [j for j in range(1, len(at)) if at[j] > at[j - 1] + 1][:3]
    assert after_gaps, at  # the default swing-up rejects some iterations
    for j in after_gaps:
        again = swing_up(at[j])
        assert again.costs[-1] == costs[j] and again.cost_iterations[-1] == at[j]
    plan = result.plan
    assert np.abs(plan.u_T).max() <= cart.force_max_n
    end = plan.s_TS[-1]
    assert abs(end[2]) < np.radians(12) and abs(end[0]) < 1.0, end
    assert np.abs(plan.s_TS[:, 2]).min() < np.radians(12)  # upright before the horizon ends


def test_mpc_swings_up_and_holds_the_pybullet_cart_pole() -> None:
    cart, config = CartPoleConfig(), ILQRConfig(mode="mpc")
    controller = ILQRController(
        CartPoleModel(cart), config, target_S=UPRIGHT, u_max=cart.force_max_n, angle_index=2
    )
    controller.plan(HANGING)
    sim = CartPoleSim(cart)
    try:
        s = HANGING + np.array([0.02, -0.03, 0.04, -0.02])
        sim.reset(s)
        controller.reset()
        states = []
        for _ in range(300):
            u = controller.act(s)
            assert abs(u) <= cart.force_max_n
            s = sim.step(u)
            states.append(s)
    finally:
        sim.close()
    last = np.array(states[-100:])
    assert np.all(np.abs([wrap_angle(th) for th in last[:, 2]]) < np.radians(12))
    assert np.all(np.abs(last[:, 0]) < 1.0)
    assert len(controller.planning_s) == 300


def test_wrap_angle_picks_the_nearest_upright() -> None:
    assert wrap_angle(2 * np.pi + 0.1) == pytest.approx(0.1)
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


@pytest.mark.parametrize(
    "cls, data, message",
    [
        (ILQRConfig, {"horizon": 0}, "horizon: must be in 1..10,000 steps, got 0"),
        (ILQRConfig, {"q": [1, 2, 3]}, "q: expected a list of 4 values"),
        (ILQRConfig, {"r": 0}, "r: must be > 0"),
        (ILQRConfig, {"mode": "open"}, "mode: must be 'mpc' or 'feedback'"),
        (CartPoleConfig, {"pole_length_m": 0}, "pole_length_m: must be > 0"),
        (CartPoleConfig, {"substeps": 0}, "substeps: must be in 1..100"),
    ],
)
def test_bad_settings_are_named(cls, data, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        from_dict(cls, data)
