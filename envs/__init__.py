"""Gymnasium environments on PyBullet: ``import envs`` registers every scene.

>>> import gymnasium as gym, envs
>>> env = gym.make("ConveyorGrasp-v0", obs_mode="state")
"""

from gymnasium.envs.registration import register, registry

from .config import ConfigError
from .core import GraspEnv, obs_to_frame
from .scenes import ClutterGraspEnv, ConveyorGraspEnv, HandoverGraspEnv

ENV_IDS: list[str] = []

for _name in ("ConveyorGrasp", "HandoverGrasp", "ClutterGrasp"):
    _id = f"{_name}-v0"
    if _id not in registry:
        register(id=_id, entry_point=f"envs.scenes:{_name}Env")
    ENV_IDS.append(_id)

__all__ = ["ENV_IDS", "GraspEnv", "ConveyorGraspEnv", "HandoverGraspEnv", "ClutterGraspEnv", "ConfigError",
           "obs_to_frame"]
