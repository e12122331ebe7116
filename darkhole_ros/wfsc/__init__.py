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
from .loop import EpisodeRecord, estimator_and_efc, run_episode, synthetic_model

__all__ = [
    "EFC",
    "EfcConfig",
    "EpisodeRecord",
    "FieldEstimate",
    "PairwiseProbing",
    "PerfectEstimator",
    "PwpConfig",
    "WfscConfig",
    "dark_hole_jacobian",
    "estimator_and_efc",
    "load_wfsc_config",
    "run_episode",
    "synthetic_model",
    "wfsc_config_from_dict",
]
