"""Deep-RL learners for any gymnasium env with a Box observation space.

:class:`DQN` (Discrete actions) and :class:`TD3` (Box actions) share one interface:
``act(obs_BO, explore)``, ``observe(obs, action, reward, next_obs, terminated, truncated)``
for a step of N envs, ``update() -> diagnostics``, ``state()`` / ``load_state()``, and
``policy`` (the module to export). They know nothing of pybullet, the store or the CLI.
"""

from navrl.learners.dqn import DQN
from navrl.learners.td3 import TD3

__all__ = ["DQN", "TD3"]
