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

from darkhole_ros.optics import BenchConfig

from .bench_interface import BenchDevice
from .config import WfscConfig
from .control import EFC
from .estimation import PairwiseProbing
from .jacobian import dark_hole_jacobian
from .loop import (
    EpisodeRecord,
    StepMeasurement,
    apply_increment,
    episode_record,
    noiseless_contrast_or_none,
    synthetic_model,
    within_stroke,
)

__all__ = ["AdaptiveModel", "GainIdentifier", "run_adaptive_episode"]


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


class AdaptiveModel:
    """PWP and EFC on the model whose DM gains :class:`GainIdentifier` fits, step by step.

    :meth:`measure` is calls 1-4 of the step sequence (:mod:`darkhole_ros.wfsc.loop`) with
    the fit in between: the probe images at ``u_t`` and those kept from ``u_{t-1}`` are both
    estimated with the current model, their difference and the increment commanded in
    between (:meth:`commanded`) update the fit, and the estimate and EFC increment at ``u_t``
    use the updated model.

    Parameters
    ----------
    bench_config : BenchConfig
        The bench whose synthetic model (:func:`~darkhole_ros.wfsc.loop.synthetic_model`)
        is adapted.
    config : WfscConfig
        PWP, EFC and ``adaptive.regularisation``.
    identifier : GainIdentifier, optional
        The fit to continue (a lab's one DM: what earlier episodes learnt carries over);
        a fresh one on the model's Jacobian when omitted. It is updated in place.
    """

    def __init__(self, bench_config: BenchConfig, config: WfscConfig,
                 identifier: GainIdentifier | None = None) -> None:
        self.model, self.config = synthetic_model(bench_config), config
        self.nominal = dark_hole_jacobian(self.model)
        self.identifier = (GainIdentifier(self.nominal, config.adaptive.regularisation)
                           if identifier is None else identifier)
        self.refused_fits = 0
        self.pwp, self.efc = self._controllers()
        self._pending: tuple[np.ndarray, np.ndarray] | None = None  # probes and state of u_t
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # ... and delta_t

    def _controllers(self) -> tuple[PairwiseProbing, EFC]:
        """PWP and EFC on the fitted gains (``ValueError`` when the probe set is singular)."""
        jacobian = self.nominal * self.identifier.gains
        pwp = PairwiseProbing(self.model, self.config.pwp, jacobian)
        return pwp, EFC(self.model, self.config.efc, jacobian)

    def _refit(self) -> None:
        """The controllers on the updated fit. A fit that leaves the probe set singular (a
        probe actuator's fitted gain near 0, after steps far from linear) is not applied:
        the model stays the last one that could probe, and ``refused_fits`` counts it."""
        try:
            self.pwp, self.efc = self._controllers()
        except ValueError:
            self.refused_fits += 1

    def restart(self, forget: bool = False) -> None:
        """A new episode: the next :meth:`measure` has no step before it; the fit is kept
        (one DM), or with ``forget`` started afresh (a DM that may be another)."""
        self._pending = self._previous = None
        if forget:
            self.identifier = GainIdentifier(self.nominal, self.config.adaptive.regularisation)
            self.pwp, self.efc = self._controllers()

    def commanded(self, increment: np.ndarray) -> None:
        """The increment commanded after the last :meth:`measure` [m]."""
        if self._pending is None:
            raise RuntimeError("AdaptiveModel.commanded called before measure")
        self._previous = (*self._pending, np.asarray(increment, dtype=np.float64))
        self._pending = None

    def measure(self, bench: BenchDevice, command: np.ndarray, step: int) -> StepMeasurement:
        """Science frame, probe frames, the fit's update and the estimate and EFC increment at
        ``command`` (class docstring)."""
        science = bench.image(command)
        probes = self.pwp.probe_commands
        probe_images = np.stack([bench.image(within_stroke(bench, command + probe)) for probe in probes])
        if self._previous is not None:
            frames, at, increment = self._previous
            before, after = self.pwp.estimate(frames, at), self.pwp.estimate(probe_images, command)
            self.identifier.update((after.field - before.field)[bench.dark_hole], increment)
            self._refit()
            self._previous = None
        self._pending = (probe_images, command)
        estimate = self.pwp.estimate(probe_images, command)
        return StepMeasurement(science, estimate, self.efc.increment(estimate, command, step))


def run_adaptive_episode(bench: BenchDevice, seed: int, steps: int, config: WfscConfig,
                         identifier: GainIdentifier | None = None) -> EpisodeRecord:
    """PWP + EFC on the adaptive model (:class:`AdaptiveModel`) from a flat DM.

    Parameters
    ----------
    identifier : GainIdentifier, optional
        The fit to continue (see :class:`AdaptiveModel`).
    """
    adaptive = AdaptiveModel(bench.config, config, identifier)
    bench.reset(seed=seed)
    command = np.zeros(bench.n_actuators)
    commands, increments, images, estimates, contrasts = [command], [], [], [], []
    for step in range(steps + 1):
        contrasts.append(noiseless_contrast_or_none(bench, command))
        measured = adaptive.measure(bench, command, step)
        images.append(measured.science)
        if step == steps:
            break
        adaptive.commanded(measured.efc_increment)
        command = apply_increment(bench, command, measured.efc_increment)
        estimates.append(measured.estimate)
        increments.append(measured.efc_increment)
        commands.append(command)
    return episode_record(bench, contrasts, images, steps, seed=seed, estimator="pwp", controller="adaptive",
                          estimates=estimates, commands=np.array(commands), increments=increments)
