"""An adaptive model: the DM's per-actuator gains identified from the loop's own data.

Each correction step applies a known increment ``du`` and PWP estimates the field before
and after it. To first order ``dE = G diag(g) du = (G diag(du)) g``: 576 complex equations
in the 62 unknown gains ``g``, with no calibration exposure. The gains are the regularised
least-squares fit over every step seen so far, pulled towards the model's ``g = 1``,

    g = argmin sum_t |dE_t - G diag(du_t) g|^2 + lambda |g - 1|^2,

re-fitted after each step; PWP's probe fields and EFC's Jacobian then use ``G diag(g)``.
Sun, Kasdin & Vanderbei (2018, JATIS 4(4), 049006) identify the model online by
expectation-maximisation over the same data; this is its simplest, least-squares form.
Both estimates of a pair are made with the current model (the probe images are kept), so
a change of the probe gains does not enter ``dE``.
"""

from __future__ import annotations

import numpy as np

from darkhole_ros.optics import Bench

from .config import WfscConfig
from .control import EFC
from .estimation import PairwiseProbing
from .jacobian import dark_hole_jacobian
from .loop import EpisodeRecord, apply_increment, synthetic_model, within_stroke

__all__ = ["GainIdentifier", "run_adaptive_episode"]


class GainIdentifier:
    """Running regularised least-squares fit of the DM gains (module docstring).

    Parameters
    ----------
    jacobian : ndarray
        ``(n_dh, n_act)`` the model's dark-hole Jacobian at flat DM [sqrt(contrast) / m].
    regularisation : float
        ``lambda`` relative to the mean diagonal of the first step's normal matrix (the
        weight of the prior ``g = 1`` against one step of data).
    """

    def __init__(self, jacobian: np.ndarray, regularisation: float) -> None:
        if not regularisation > 0:
            raise ValueError(f"regularisation: must be > 0, got {regularisation!r}")
        self.jacobian, self.regularisation = jacobian, regularisation
        n_act = jacobian.shape[1]
        self._normal, self._rhs = np.zeros((n_act, n_act)), np.zeros(n_act)
        self._prior = 0.0
        self.steps = 0

    def update(self, field_change: np.ndarray, increment: np.ndarray) -> None:
        """Add one step: the dark-hole field change ``(n_dh,)`` produced by ``increment`` [m]."""
        design = self.jacobian * increment[None, :]
        real = np.concatenate([design.real, design.imag])
        self._normal += real.T @ real
        self._rhs += real.T @ np.concatenate([field_change.real, field_change.imag])
        if self.steps == 0:
            self._prior = self.regularisation * float(np.mean(np.diag(self._normal)))
        self.steps += 1

    @property
    def gains(self) -> np.ndarray:
        """``(n_act,)`` current gain estimate (the model's ones before any step)."""
        if self.steps == 0:
            return np.ones(self.jacobian.shape[1])
        n_act = self.jacobian.shape[1]
        return np.linalg.solve(self._normal + self._prior * np.eye(n_act), self._rhs + self._prior)


def _controllers(model: Bench, jacobian: np.ndarray, config: WfscConfig) -> tuple[PairwiseProbing, EFC]:
    return PairwiseProbing(model, config.pwp, jacobian), EFC(model, config.efc, jacobian)


def run_adaptive_episode(bench: Bench, seed: int, steps: int, config: WfscConfig,
                         identifier: GainIdentifier | None = None) -> EpisodeRecord:
    """PWP + EFC on the adaptive model (module docstring) from a flat DM.

    Parameters
    ----------
    identifier : GainIdentifier, optional
        The fit to continue (a lab's one DM: what earlier episodes learnt carries over);
        a fresh one on the model's Jacobian when omitted. It is updated in place.
    """
    model = synthetic_model(bench.config)
    nominal = dark_hole_jacobian(model)
    identifier = GainIdentifier(nominal, config.adaptive.regularisation) if identifier is None else identifier
    bench.reset(seed=seed)
    command = np.zeros(bench.n_actuators)
    pwp, efc = _controllers(model, nominal * identifier.gains, config)
    commands, increments, images, estimates, contrasts = [command], [], [], [], []
    previous = None  # (probe images, command, increment) of the step before
    for step in range(steps + 1):
        contrasts.append(bench.noiseless_contrast(command))
        images.append(bench.image(command))
        probe_images = np.stack([bench.image(within_stroke(bench, command + p)) for p in pwp.probe_commands])
        if previous is not None:
            before, after = (pwp.estimate(frames, at) for frames, at in
                             ((previous[0], previous[1]), (probe_images, command)))
            identifier.update((after.field - before.field)[bench.dark_hole], previous[2])
            pwp, efc = _controllers(model, nominal * identifier.gains, config)
        if step == steps:
            break
        estimate = pwp.estimate(probe_images, command)
        increment = efc.correction(estimate, command, step)
        previous = (probe_images, command, increment)
        command = apply_increment(bench, command, increment)
        estimates.append(estimate)
        increments.append(increment)
        commands.append(command)
    return EpisodeRecord(
        seed=seed, estimator="pwp", controller="adaptive", contrast=np.array(contrasts),
        measured_contrast=np.asarray(bench.contrast(np.array(images)), dtype=np.float64),
        science_images=np.array(images), estimates=estimates, commands=np.array(commands),
        increments=np.array(increments).reshape(steps, bench.n_actuators),
        entrance_phase=bench.entrance_phase.copy())
