"""One pybullet DIRECT client: static obstacles, kinematic robots, batched rays.

Nothing here knows about robots' tasks or learning: it is the geometry engine. Bodies are
created once and moved by teleporting (creating and removing bodies leaks collision shapes).
Everything happens in a horizontal slice at :data:`SCAN_HEIGHT_M`. Box obstacles are
vertical prisms over their outline, stored as triangle meshes: pybullet traces a ray against
a triangle mesh analytically, measured 1.8x faster than against its box shape (which it
casts with GJK), with identical ranges. Round obstacles are vertical capsules: exactly round,
and 4x faster to trace than pybullet's cylinder (a polygon would misread grazing rays by
centimetres). A robot is a sphere whose equator is the footprint.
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


def box_outline(size_x: float, size_y: float, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """(4, 2) corners, counter-clockwise, of a rectangle of the given sides (m) at (x, y, yaw)."""
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * (size_x / 2, size_y / 2)
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


def prism_mesh(outlines: list[np.ndarray]) -> tuple[list[list[float]], list[int]]:
    """Vertices and triangle indices of the side walls of vertical prisms over the outlines.

    The prisms reach OBSTACLE_HALF_HEIGHT_M above and below the body's origin. They have no
    caps: rays are horizontal and the robot stays on the scan plane, so nothing meets them.
    """
    h = OBSTACLE_HALF_HEIGHT_M
    vertices: list[list[float]] = []
    indices: list[int] = []
    for outline in outlines:
        base, k = len(vertices), len(outline)
        for px, py in outline:
            vertices += [[float(px), float(py), -h], [float(px), float(py), h]]
        for i in range(k):
            j = (i + 1) % k
            lo_i, hi_i, lo_j, hi_j = base + 2 * i, base + 2 * i + 1, base + 2 * j, base + 2 * j + 1
            indices += [lo_i, lo_j, hi_j, lo_i, hi_j, hi_i]
    return vertices, indices


class BulletWorld:
    """A pybullet DIRECT client holding one scene. ``close()`` may be called more than once."""

    def __init__(self, *, ray_threads: int = 0) -> None:
        self.cid = pb.connect(pb.DIRECT)
        self.ray_threads = ray_threads
        pb.setGravity(0, 0, 0, physicsClientId=self.cid)
        self._shapes: dict[object, int] = {}

    # -- bodies ------------------------------------------------------------------------

    def add_obstacles(
        self, outlines: list[np.ndarray], x: float = 0.0, y: float = 0.0, yaw: float = 0.0
    ) -> int:
        """A static body of vertical prisms over ``outlines`` ((K, 2) arrays in the body frame,
        m), placed at (x, y, yaw); it can be moved later. Returns its body id.

        Bodies with the same outlines share one collision shape.
        """
        key = tuple(np.round(o, 9).tobytes() for o in outlines)
        shape = self._shapes.get(key)
        if shape is None:
            vertices, indices = prism_mesh(outlines)
            shape = pb.createCollisionShape(
                pb.GEOM_MESH,
                vertices=vertices,
                indices=indices,
                flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
                physicsClientId=self.cid,
            )
            self._shapes[key] = shape
        return pb.createMultiBody(
            0, shape, -1, [x, y, SCAN_HEIGHT_M], _yaw_quaternion(yaw), physicsClientId=self.cid
        )

    def add_cylinder(self, radius: float, x: float = 0.0, y: float = 0.0) -> int:
        """A static vertical pillar of the given radius (m) at (x, y); it can be moved later."""
        shape = self._shapes.get(("capsule", radius))
        if shape is None:
            shape = pb.createCollisionShape(
                pb.GEOM_CAPSULE, radius=radius, height=2 * OBSTACLE_HALF_HEIGHT_M, physicsClientId=self.cid
            )
            self._shapes["capsule", radius] = shape
        return pb.createMultiBody(0, shape, -1, [x, y, SCAN_HEIGHT_M], physicsClientId=self.cid)

    def add_robot(self, x: float, y: float, radius: float) -> int:
        """A robot body: a sphere of the footprint radius (m), moved only by teleporting.

        It has mass so that pybullet computes its contacts with the static obstacles; the
        simulation is never stepped, so mass and gravity play no part.
        """
        shape = self._shapes.get(("sphere", radius))
        if shape is None:
            shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=self.cid)
            self._shapes["sphere", radius] = shape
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
