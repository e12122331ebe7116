"""RL dark-hole control: gymnasium environment, SAC policy controller (no ROS dependency).

>>> from darkhole_ros.rl import PolicyController
>>> controller = PolicyController.load()          # the shipped SAC policy
>>> controller.reset()
>>> increment = controller.increment(science_image, estimate, efc_increment)
"""

import gymnasium

from .config import FORMULATIONS, RLConfig, load_rl_config, rl_config_from_dict
from .env import ENV_ID, DarkHoleEnv, make_vec_env, reward
from .observation import action_from_increment, increment_from_action, observation
from .policy import PolicyController

if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="darkhole_ros.rl.env:DarkHoleEnv")

__all__ = [
    "ENV_ID",
    "FORMULATIONS",
    "DarkHoleEnv",
    "PolicyController",
    "RLConfig",
    "action_from_increment",
    "increment_from_action",
    "load_rl_config",
    "make_vec_env",
    "observation",
    "reward",
    "rl_config_from_dict",
]
