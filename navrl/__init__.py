"""navrl: deep-RL mapless lidar navigation in pybullet, with every run kept in a SQL store."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("navrl")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from gymnasium.envs.registration import register as _register

_register(id="navrl/Nav-v0", entry_point="navrl.sim.env:NavEnv")
_register(id="navrl/VecNav-v0", vector_entry_point="navrl.sim.env:VecNavEnv")
