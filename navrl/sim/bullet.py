"""One pybullet DIRECT client: static boxes and cylinders, kinematic robots, batched rays.

Nothing here knows about robots' tasks or learning: it is the geometry engine. Bodies are
created once and moved by teleporting (creating and removing bodies leaks collision shapes).
Everything happens in a horizontal slice at :data:`SCAN_HEIGHT_M`: obstacles are tall
boxes and vertical capsules (a capsule reads like a cylinder at that height and traces rays
4x faster than pybullet's cylinder), and a robot is a sphere whose equator is the footprint.
"""

from __future__ import annotations

import contextlib
import math
import os

import numpy as np


def _import_pybullet():
    """pybullet, imported without the 'pybullet build time' banner it writes to stderr from C."""
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to protect
        import pybullet

        return pybullet
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


pb = _import_pybullet()


SCAN_HEIGHT_M = 0.25
"""Height of the lidar plane and of the robot's footprint disc (m)."""
OBSTACLE_HALF_HEIGHT_M = 0.5
"""Obstacles extend this far above and below the scan plane (m)."""
MAX_RAYS_PER_CALL = 16383
"""pybullet's limit: a rayTestBatch of 16384 rays silently returns nothing."""
PARKED_Z_M = -100.0
"""Height where unused bodies wait, out of reach of every ray and robot."""


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


class BulletWorld:
    """A pybullet DIRECT client holding one scene. ``close()`` may be called more than once."""

    def __init__(self, *, ray_threads: int = 0) -> None:
        self.cid = pb.connect(pb.DIRECT)
        self.ray_threads = ray_threads
        pb.setGravity(0, 0, 0, physicsClientId=self.cid)
        self._sphere_shapes: dict[float, int] = {}

    # -- bodies ------------------------------------------------------------------------

    def add_box(self, x: float, y: float, size_x: float, size_y: float, yaw: float = 0.0) -> int:
        """A static box of the given side lengths (m) centred at (x, y); returns its body id."""
        shape = pb.createCollisionShape(
            pb.GEOM_BOX,
            halfExtents=[size_x / 2, size_y / 2, OBSTACLE_HALF_HEIGHT_M],
            physicsClientId=self.cid,
        )
        return pb.createMultiBody(
            0, shape, -1, [x, y, SCAN_HEIGHT_M], _yaw_quaternion(yaw), physicsClientId=self.cid
        )

    def add_cylinder(self, x: float, y: float, radius: float) -> int:
        """A static vertical pillar of the given radius (m) centred at (x, y)."""
        shape = pb.createCollisionShape(
            pb.GEOM_CAPSULE, radius=radius, height=2 * OBSTACLE_HALF_HEIGHT_M, physicsClientId=self.cid
        )
        return pb.createMultiBody(0, shape, -1, [x, y, SCAN_HEIGHT_M], physicsClientId=self.cid)

    def add_robot(self, x: float, y: float, radius: float) -> int:
        """A robot body: a sphere of the footprint radius (m), moved only by teleporting.

        It has mass so that pybullet computes its contacts with the static obstacles; the
        simulation is never stepped, so mass and gravity play no part.
        """
        shape = self._sphere_shapes.get(radius)
        if shape is None:
            shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=self.cid)
            self._sphere_shapes[radius] = shape
        return pb.createMultiBody(1.0, shape, -1, [x, y, SCAN_HEIGHT_M], physicsClientId=self.cid)

    def move(self, body: int, x: float, y: float, yaw: float = 0.0) -> None:
        """Teleport a body to (x, y) on the scan plane with the given yaw (rad)."""
        pb.resetBasePositionAndOrientation(
            body, (x, y, SCAN_HEIGHT_M), _yaw_quaternion(yaw), physicsClientId=self.cid
        )

    def place_robots(self, bodies: list[int], x: np.ndarray, y: np.ndarray) -> None:
        """Teleport robot spheres to (x[i], y[i]) on the scan plane (m); a sphere needs no yaw."""
        reset, cid, z = pb.resetBasePositionAndOrientation, self.cid, SCAN_HEIGHT_M
        for body, xi, yi in zip(bodies, x.tolist(), y.tolist(), strict=True):
            reset(body, (xi, yi, z), (0.0, 0.0, 0.0, 1.0), physicsClientId=cid)

    def park(self, body: int) -> None:
        """Move a body far below the scene, where nothing can see or touch it."""
        pb.resetBasePositionAndOrientation(
            body, (0.0, 0.0, PARKED_Z_M), (0.0, 0.0, 0.0, 1.0), physicsClientId=self.cid
        )

    # -- queries -----------------------------------------------------------------------

    def update_contacts(self) -> None:
        """Recompute contacts after teleports; call before :meth:`touching`."""
        pb.performCollisionDetection(physicsClientId=self.cid)

    def touching(self, bodies: list[int]) -> np.ndarray:
        """(len(bodies),) True where a body overlaps or touches any other (as of update_contacts)."""
        contacts, cid = pb.getContactPoints, self.cid
        out = np.zeros(len(bodies), dtype=bool)
        for k, body in enumerate(bodies):
            for contact in contacts(bodyA=body, physicsClientId=cid):
                if contact[8] <= 0.0:  # the contact distance: negative is penetration, 0 touching
                    out[k] = True
                    break
        return out

    def cast_rays(self, origins: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Hit fractions in [0, 1] of the rays origins[i] -> ends[i], arrays (R, 3) in metres.

        A ray that hits nothing gives 1.0. Batches above pybullet's per-call limit are split.
        """
        n = len(origins)
        out = np.empty(n, dtype=np.float64)
        for start in range(0, n, MAX_RAYS_PER_CALL):
            stop = min(n, start + MAX_RAYS_PER_CALL)
            hits = pb.rayTestBatch(
                origins[start:stop],
                ends[start:stop],
                numThreads=self.ray_threads,
                physicsClientId=self.cid,
            )
            out[start:stop] = [h[2] for h in hits]  # (objectUid, linkIndex, hitFraction, pos, normal)
        return out

    def close(self) -> None:
        if self.cid >= 0:
            pb.disconnect(physicsClientId=self.cid)
            self.cid = -1

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at interpreter shutdown pybullet may be gone
            self.close()
