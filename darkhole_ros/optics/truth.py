"""The bench that is not its model (issue 13): the true DM and the drift of the aberration.

:class:`TruthConfig` describes the perturbation; these functions turn one episode's draw of
it into arrays the :class:`~darkhole_ros.optics.Bench` uses.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .config import TruthConfig
from .dm import DeformableMirror, _gaussian
from .geometry import centred_axis

__all__ = ["TruthDraw", "draw_truth", "true_influence_functions", "TRUTH_STREAM", "DRIFT_STREAM",
           "DETECTOR_STREAM", "JITTER_STREAM"]

# SeedSequence spawn keys of the truth's random streams: a seed's aberration and photon
# noise are drawn from other streams and stay those of the unperturbed bench.
TRUTH_STREAM, DRIFT_STREAM, DETECTOR_STREAM, JITTER_STREAM = 13, 14, 15, 16


@dataclasses.dataclass(frozen=True)
class TruthDraw:
    """One episode's true DM: geometry and per-actuator gains."""

    shift_px: tuple[float, float]
    rotation_deg: float
    magnification: float
    coupling: float
    gains: np.ndarray


def draw_truth(truth: TruthConfig, model_coupling: float, n_actuators: int, seed: int | None) -> TruthDraw:
    """The perturbation of the episode of ``seed`` (see :class:`TruthConfig`)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(TRUTH_STREAM,)))
    factors = rng.uniform(-1.0, 1.0, 5) if truth.randomise else np.ones(5)
    coupling = truth.dm_coupling or model_coupling
    # factors[4] scales the gain errors: their rms is uniform in [0, gain_rms] when randomised
    gains = 1.0 + truth.gain_rms * factors[4] * rng.standard_normal(n_actuators)
    if truth.dead_actuators:
        if max(truth.dead_actuators) >= n_actuators:
            raise ValueError(f"bench.truth.dead_actuators: indices must be < {n_actuators}, "
                             f"got {max(truth.dead_actuators)}")
        gains[list(truth.dead_actuators)] = 0.0
    return TruthDraw(shift_px=(truth.dm_shift_px[0] * factors[0], truth.dm_shift_px[1] * factors[0]),
                     rotation_deg=truth.dm_rotation_deg * factors[1],
                     magnification=1.0 + (truth.dm_magnification - 1.0) * factors[2],
                     coupling=model_coupling + (coupling - model_coupling) * factors[3], gains=gains)


def true_influence_functions(dm: DeformableMirror, draw: TruthDraw, n_pupil: int) -> np.ndarray:
    """``(n_actuators, n, n)`` true OPD per metre of command of the model's active actuators.

    The model's actuator positions are rotated about the pupil centre, scaled and shifted;
    the Gaussian width follows the scaled pitch and the true coupling; gains multiply.
    """
    rows, cols = np.nonzero(dm.active)
    x, y = dm.actuator_x[cols], dm.actuator_y[rows]
    angle = np.deg2rad(draw.rotation_deg)
    true_x = draw.magnification * (np.cos(angle) * x - np.sin(angle) * y) + draw.shift_px[0]
    true_y = draw.magnification * (np.sin(angle) * x + np.cos(angle) * y) + draw.shift_px[1]
    sigma = draw.magnification * dm.pitch_px / np.sqrt(-2.0 * np.log(draw.coupling))
    axis = centred_axis(n_pupil)
    profile_x = _gaussian(axis[None, :] - true_x[:, None], sigma)  # (n_act, n): along x (columns)
    profile_y = _gaussian(axis[None, :] - true_y[:, None], sigma)  # along y (rows)
    return draw.gains[:, None, None] * profile_y[:, :, None] * profile_x[:, None, :]
