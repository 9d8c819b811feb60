"""The simulator: a lidar differential-drive robot in pybullet arenas.

It knows nothing of learning or storage.
"""

from navrl.sim.env import NavEnv, NavSim, VecNavEnv
from navrl.sim.worlds import WORLDS, World, get_world

__all__ = ["WORLDS", "NavEnv", "NavSim", "VecNavEnv", "World", "get_world"]
