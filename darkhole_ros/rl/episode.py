"""A closed-loop episode of a :class:`PolicyController` on a bench, recorded like PWP+EFC's.

The bench calls are those of :func:`darkhole_ros.wfsc.run_episode` in the same order (see
``darkhole_ros/wfsc/loop.py``); only the increment differs: the policy's, computed from the
science image, the PWP estimate and the EFC proposal of the step.
"""

from __future__ import annotations

import numpy as np

from darkhole_ros.optics import Bench
from darkhole_ros.wfsc import EpisodeRecord, WfscConfig, controllers_for

from .env import true_contrast
from .policy import PolicyController

__all__ = ["PolicyEpisodes", "run_policy_episode"]


def run_policy_episode(bench: Bench, controller: PolicyController, seed: int, steps: int,
                       config: WfscConfig, final_estimate: bool = False) -> EpisodeRecord:
    """Reset the bench with ``seed`` and run ``steps`` policy corrections.

    Returns
    -------
    EpisodeRecord
        ``estimator`` is ``"rl"``; ``increments`` are the policy's.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise ValueError(f"steps: must be a non-negative integer, got {steps!r}")
    pwp, efc = controllers_for(bench.config, config)
    bench.reset(seed=seed)
    controller.reset()
    command = np.zeros(bench.n_actuators)
    commands, increments, estimates, images = [command], [], [], []

    def measure(command: np.ndarray):
        probes = np.stack([bench.image(command + probe) for probe in pwp.probe_commands])
        return pwp.estimate(probes, command)

    for step in range(steps):
        images.append(bench.image(command))
        estimate = measure(command)
        increment = controller.increment(images[-1], estimate, efc.correction(estimate, command, step))
        command = command + increment
        bench.adapt_exposure(command)
        estimates.append(estimate)
        increments.append(increment)
        commands.append(command)
    images.append(bench.image(command))
    last = measure(command) if final_estimate else None
    return EpisodeRecord(
        seed=seed, estimator="rl", contrast=np.array([true_contrast(bench, u) for u in commands]),
        measured_contrast=np.asarray(bench.contrast(np.array(images)), dtype=np.float64),
        science_images=np.array(images), estimates=estimates, commands=np.array(commands),
        increments=np.array(increments).reshape(steps, bench.n_actuators),
        entrance_phase=bench.entrance_phase.copy(), final_estimate=last)


class PolicyEpisodes:
    """``scripts/evaluate.py`` controller: ``run(seed, steps, final_estimate)`` episodes of a policy.

    Parameters
    ----------
    bench : Bench
    config : WfscConfig
        PWP+EFC configuration of the observations (should be the policy's training one).
    controller : PolicyController
    """

    def __init__(self, bench: Bench, config: WfscConfig, controller: PolicyController) -> None:
        self.bench, self.config, self.controller = bench, config, controller

    def run(self, seed: int, steps: int, final_estimate: bool) -> EpisodeRecord:
        return run_policy_episode(self.bench, self.controller, seed, steps, self.config, final_estimate)
