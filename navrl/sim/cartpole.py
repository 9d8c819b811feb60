"""The cart-pole in pybullet: a cart on a prismatic joint along x, a uniform rod on a free hinge.

Built from :class:`~navrl.config.CartPoleConfig` (the same numbers the controllers' model
uses): the rail has no mass and no collision shape, the cart translates only, the pole's
inertia is that of a uniform rod about its centre, every damping and joint motor is off, and
pybullet steps ``substeps`` times per control period with the force re-applied each step.
State s = (x, ẋ, θ, θ̇) with θ = 0 upright and θ growing as the pole tips toward +x (pybullet's
rotation about +y); θ is not wrapped.
"""

from __future__ import annotations

import contextlib
import os
import tempfile

import numpy as np

from navrl.config import CartPoleConfig
from navrl.sim.bullet import pb

CART_JOINT, POLE_JOINT = 0, 1

_URDF = """<?xml version="1.0"?>
<robot name="cartpole">
  <link name="rail"><inertial><mass value="0"/>
    <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <link name="cart"><inertial><mass value="{cart}"/>
    <inertia ixx="{cart_i}" ixy="0" ixz="0" iyy="{cart_i}" iyz="0" izz="{cart_i}"/></inertial></link>
  <joint name="rail_to_cart" type="prismatic">
    <axis xyz="1 0 0"/><parent link="rail"/><child link="cart"/>
    <limit effort="0" lower="-1e9" upper="1e9" velocity="1e9"/>
  </joint>
  <link name="pole"><inertial><origin xyz="0 0 {half}"/><mass value="{pole}"/>
    <inertia ixx="{rod}" ixy="0" ixz="0" iyy="{rod}" iyz="0" izz="{spin}"/></inertial></link>
  <joint name="cart_to_pole" type="continuous">
    <axis xyz="0 1 0"/><parent link="cart"/><child link="pole"/>
  </joint>
</robot>
"""
"""No collision or visual shapes (nothing touches; pictures are drawn from the state), so
the inertias are exactly these: the pole a uniform rod about its centre."""


def _load(config: CartPoleConfig, cid: int) -> int:
    """The cart-pole body, from a URDF written for these parameters (its inertias as given)."""
    length = config.pole_length_m
    rod = config.pole_mass_kg * length**2 / 12
    text = _URDF.format(
        cart=config.cart_mass_kg,
        cart_i=config.cart_mass_kg * 0.01,  # the cart only translates: its rotational inertia is moot
        pole=config.pole_mass_kg,
        half=length / 2,
        rod=rod,
        spin=rod * 1e-6,
    )
    with tempfile.TemporaryDirectory(prefix="navrl-cartpole-") as folder:
        path = os.path.join(folder, "cartpole.urdf")
        with open(path, "w") as f:
            f.write(text)
        return pb.loadURDF(path, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)


class CartPoleSim:
    """One pybullet DIRECT client holding one cart-pole."""

    def __init__(self, config: CartPoleConfig) -> None:
        self.config = config
        self.cid = pb.connect(pb.DIRECT)
        c = self.cid
        pb.setGravity(0, 0, -config.gravity_mps2, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=config.dt_s / config.substeps, numSubSteps=0, physicsClientId=c
        )
        self.body = _load(config, c)
        for joint in (CART_JOINT, POLE_JOINT):
            pb.changeDynamics(
                self.body, joint, linearDamping=0, angularDamping=0, jointDamping=0, physicsClientId=c
            )
            pb.setJointMotorControl2(self.body, joint, pb.VELOCITY_CONTROL, force=0, physicsClientId=c)

    def reset(self, s_S: np.ndarray) -> None:
        """Place the cart-pole at state (x, ẋ, θ, θ̇)."""
        x, v, th, w = (float(value) for value in s_S)
        pb.resetJointState(self.body, CART_JOINT, x, v, physicsClientId=self.cid)
        pb.resetJointState(self.body, POLE_JOINT, th, w, physicsClientId=self.cid)

    def step(self, force_n: float) -> np.ndarray:
        """Hold ``force_n`` on the cart for one control period; the new state."""
        for _ in range(self.config.substeps):
            pb.setJointMotorControl2(
                self.body, CART_JOINT, pb.TORQUE_CONTROL, force=float(force_n), physicsClientId=self.cid
            )
            pb.stepSimulation(physicsClientId=self.cid)
        return self.state()

    def state(self) -> np.ndarray:
        cart, pole = pb.getJointStates(self.body, [CART_JOINT, POLE_JOINT], physicsClientId=self.cid)
        (x, v, *_), (th, w, *_) = cart, pole
        return np.array((x, v, th, w))

    def close(self) -> None:
        if self.cid is not None and pb.isConnected(physicsClientId=self.cid):
            pb.disconnect(physicsClientId=self.cid)
        self.cid = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: pybullet may be gone
            self.close()
