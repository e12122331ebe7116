"""Simulated coronagraphic bench (no ROS dependency).

>>> from darkhole_ros.optics import Bench, load_config
>>> bench = Bench(load_config("config/bench.yaml"))
>>> bench.reset(seed=0)
"""

from .bench import Bench
from .config import BenchConfig, config_from_dict, load_config

__all__ = ["Bench", "BenchConfig", "config_from_dict", "load_config"]
