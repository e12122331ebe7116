"""Observation and action conventions shared by :class:`DarkHoleEnv` and
:class:`PolicyController` (paper, "RL-based wavefront control").

Observation (float32 vector, in this order, every entry clipped to +-``observation_clip``):

1. science image on the dark-hole pixels divided by its measured dark-hole mean ``C_m``;
2. PWP estimate, real then imaginary parts on the dark-hole pixels, divided by ``sqrt(C_m)``
   (untrusted pixels are 0, as the estimator returns them);
3. change of the estimate since the previous step, same units (0 at the first step);
4. EFC increment in action units (the action that reproduces it in the ``plain``
   formulation, ``efc / (kappa rms(efc))`` in the ``residual`` one);
5. two scalars that restore the absolute scales removed above:
   ``(log10 C_m - LOG_CONTRAST_CENTRE) / LOG_SPAN`` and
   ``(log10(sqrt(C_m) / rms(efc)) - LOG_GAIN_CENTRE) / LOG_SPAN``.

Dividing by the measured contrast makes the entries O(1) at every depth (from 1e-4 to
1e-11), so one network serves every step; with the residual action scaled by the EFC
EFC increment's rms the whole map is invariant to the overall field amplitude.

``observation: compact`` keeps only blocks 4 and 5 (``n_act + 2`` entries): the pixels are
summarised by the EFC increment, which PWP and the model Jacobian already compute from them.
The paper "evaluated different observation representations"; this one makes a SAC update
about ten times cheaper on this CPU (issue 11's table: 13 vs 100-190 interactions/s).
"""

from __future__ import annotations

import numpy as np

from darkhole_ros.wfsc import FieldEstimate

from .config import RLConfig

__all__ = ["action_scale", "action_from_increment", "increment_from_action", "observation",
           "observation_size"]

LOG_CONTRAST_CENTRE = -7.0
LOG_GAIN_CENTRE = 6.0  # log10 of sqrt(contrast) per metre of the EFC increment, typical
LOG_SPAN = 3.0
_TINY_CONTRAST = 1e-30


def observation_size(n_dark_hole: int, n_actuators: int, config: RLConfig) -> int:
    """Length of the observation vector."""
    pixel_blocks = 5 * n_dark_hole if config.observation == "paper" else 0
    return pixel_blocks + n_actuators + 2


def _rms(vector: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(vector))))


def action_scale(efc_increment: np.ndarray, config: RLConfig) -> float:
    """OPD [m] of one action unit: ``stroke`` or ``kappa * max(rms(efc), min_scale)``."""
    if config.formulation == "plain":
        return config.stroke
    return config.kappa * max(_rms(efc_increment), config.min_scale)


def increment_from_action(action: np.ndarray, efc_increment: np.ndarray, config: RLConfig) -> np.ndarray:
    """DM increment [m] of an action in [-1, 1]^n (clipped to that box first)."""
    action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    increment = action_scale(efc_increment, config) * action
    return increment + efc_increment if config.formulation == "residual" else increment


def action_from_increment(increment: np.ndarray, efc_increment: np.ndarray, config: RLConfig) -> np.ndarray:
    """Action whose increment is closest to ``increment`` (inverse map, clipped to [-1, 1])."""
    target = increment - efc_increment if config.formulation == "residual" else increment
    return np.clip(target / action_scale(efc_increment, config), -1.0, 1.0)


def observation(science: np.ndarray, estimate: FieldEstimate, previous: FieldEstimate | None,
                efc_increment: np.ndarray, dark_hole: np.ndarray, config: RLConfig) -> np.ndarray:
    """Normalised observation vector (see the module docstring).

    Parameters
    ----------
    science : ndarray
        ``(m, m)`` science image [contrast] at the current DM state.
    estimate, previous : FieldEstimate
        PWP estimates at the current and the previous DM state (``None`` at the first step).
    efc_increment : ndarray
        ``(n_act,)`` EFC increment computed from ``estimate`` [m].
    dark_hole : ndarray
        ``(m, m)`` bool dark-hole map.
    config : RLConfig

    Returns
    -------
    ndarray
        ``(observation_size,)`` float32.
    """
    science = np.asarray(science, dtype=np.float64)
    if science.shape != dark_hole.shape or not np.all(np.isfinite(science)):
        raise ValueError(f"science_image: expected a finite {dark_hole.shape} image, got shape "
                         f"{science.shape}")
    efc_increment = np.asarray(efc_increment, dtype=np.float64)
    if efc_increment.ndim != 1 or not np.all(np.isfinite(efc_increment)):
        raise ValueError(f"efc_increment: expected a finite (n_act,) vector, got shape {efc_increment.shape}")
    pixels = science[dark_hole]
    contrast = max(float(pixels.mean()), _TINY_CONTRAST)
    amplitude = np.sqrt(contrast)
    efc_rms = max(_rms(efc_increment), config.min_scale)
    scalars = [(np.log10(contrast) - LOG_CONTRAST_CENTRE) / LOG_SPAN,
               (np.log10(amplitude / efc_rms) - LOG_GAIN_CENTRE) / LOG_SPAN]
    blocks = [efc_increment / action_scale(efc_increment, config), scalars]
    if config.observation == "paper":  # the pixel blocks, only when observed
        field = np.asarray(estimate.field)[dark_hole] / amplitude
        change = 0 * field if previous is None else field - np.asarray(previous.field)[dark_hole] / amplitude
        blocks = [pixels / contrast, field.real, field.imag, change.real, change.imag] + blocks
    vector = np.concatenate(blocks)
    return np.clip(vector, -config.observation_clip, config.observation_clip).astype(np.float32)

