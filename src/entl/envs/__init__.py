"""Simulator and scenes: MiniWorld houses, the paper's actions, PointNav and ObjectNav envs.

``make_env(task, split, seed, resolution, noise)`` builds a task env; the same envs are
registered with gymnasium as ``entl/PointNav-v0`` and ``entl/ObjectNav-v0``. Importing this
package does not start OpenGL: MiniWorld is loaded when the first env is made.
"""

import gymnasium as gym

from entl.envs.house import CATEGORY_NAMES, SPLITS, HouseSpec, generate_house
from entl.envs.tasks import TASKS, make_env

for _id, _cls in (("entl/PointNav-v0", "PointNavEnv"), ("entl/ObjectNav-v0", "ObjectNavEnv")):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=f"entl.envs.tasks:{_cls}", disable_env_checker=False)

__all__ = ["CATEGORY_NAMES", "SPLITS", "TASKS", "HouseSpec", "generate_house", "make_env"]
