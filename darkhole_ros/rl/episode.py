"""A closed-loop episode of a :class:`PolicyController` on a bench, recorded like PWP+EFC's.

The bench calls are those of :func:`darkhole_ros.wfsc.run_episode` in the same order (see
``darkhole_ros/wfsc/loop.py``); only the increment differs: the policy's, computed from the
science image, the PWP estimate and the EFC increment of the step.
"""

from __future__ import annotations

from darkhole_ros.optics import Bench
from darkhole_ros.wfsc import EpisodeRecord, WfscConfig, run_episode

from .policy import PolicyController

__all__ = ["run_policy_episode"]


def run_policy_episode(bench: Bench, controller: PolicyController, seed: int, steps: int,
                       config: WfscConfig, final_estimate: bool = False) -> EpisodeRecord:
    """Reset the bench with ``seed`` and run ``steps`` policy corrections.

    Returns
    -------
    EpisodeRecord
        ``controller`` is ``"rl"``; ``increments`` are the policy's.
    """
    controller.reset()
    return run_episode(bench, "pwp", seed, steps, config, final_estimate=final_estimate,
                       policy=controller.increment, controller="rl")
