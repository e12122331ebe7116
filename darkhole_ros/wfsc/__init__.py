"""Pair-wise probing + electric field conjugation (no ROS dependency).

>>> from darkhole_ros.optics import Bench, load_config
>>> from darkhole_ros.wfsc import load_wfsc_config, run_episode
>>> bench = Bench(load_config("config/bench.yaml"))
>>> record = run_episode(bench, "pwp", seed=0, steps=5, config=load_wfsc_config())
"""

from .config import EfcConfig, PwpConfig, WfscConfig, load_wfsc_config, wfsc_config_from_dict
from .control import EFC
from .estimation import FieldEstimate, PairwiseProbing, PerfectEstimator
from .jacobian import dark_hole_jacobian
from .loop import EpisodeRecord, controllers_for, run_episode, synthetic_model

__all__ = [
    "EFC",
    "EfcConfig",
    "EpisodeRecord",
    "FieldEstimate",
    "PairwiseProbing",
    "PerfectEstimator",
    "PwpConfig",
    "WfscConfig",
    "controllers_for",
    "dark_hole_jacobian",
    "load_wfsc_config",
    "run_episode",
    "synthetic_model",
    "wfsc_config_from_dict",
]
