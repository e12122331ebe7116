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

``rl.action_basis: field`` (plain formulation) turns the action's axes from actuators to
directions of the dark-hole field: ``increment = stroke T a`` with

    T = s_max (G^T G + alpha^2)^(-1/2) = s_max V diag(1 / sqrt(s^2 + alpha^2)) V^T

for the model's real dark-hole Jacobian ``G = U diag(s) V^T`` and ``alpha^2 = 10^beta s_max^2``,
``beta = rl.field_regularisation`` (the Tikhonov form of EFC's filter, Groff et al. 2016).
Along any direction stronger than ``alpha`` one action unit moves the field by ``stroke
s_max``, so isotropic exploration probes every such direction alike, and a relative error of a
learnt map costs contrast in proportion to it. In the actuator basis it does not: from the
second step on, the EFC increment lies almost wholly in the four weakest directions (singular
values below 1 % of the largest; they carry 60 % of its norm at step 1, 99-100 % after), and
a small error of the map that leaks it into the strong directions costs far more than EFC's
step (:func:`darkhole_ros.rl.diagnostics.map_error_cost`). ``T`` depends on ``G^T G`` alone,
not on how the SVD picks its vectors. Block 4 is then ``T^-1 efc / stroke``, still the action
that reproduces the EFC increment.

``observation: compact`` keeps only blocks 4 and 5 (``n_act + 2`` entries): the pixels are
summarised by the EFC increment, which PWP and the model Jacobian already compute from them.
The paper "evaluated different observation representations"; this one makes a SAC update
about ten times cheaper on this CPU (issue 11's table: 13 vs 100-190 interactions/s).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from darkhole_ros.optics import Bench
from darkhole_ros.wfsc import FieldEstimate, dark_hole_jacobian

from .config import RLConfig

__all__ = ["FieldBasis", "action_basis", "action_from_increment", "action_scale", "check_basis",
           "increment_from_action", "observation", "observation_size"]

LOG_CONTRAST_CENTRE = -7.0
LOG_GAIN_CENTRE = 6.0  # log10 of sqrt(contrast) per metre of the EFC increment, typical
LOG_SPAN = 3.0
_TINY_CONTRAST = 1e-30


@dataclasses.dataclass(frozen=True)
class FieldBasis:
    """The action axes of ``rl.action_basis: field`` (module docstring).

    Attributes
    ----------
    to_increment : ndarray
        ``(n_act, n_act)`` ``T``: increment [stroke units] of an action.
    to_action : ndarray
        ``(n_act, n_act)`` ``T^-1``: action of an increment [stroke units].
    """

    to_increment: np.ndarray
    to_action: np.ndarray

    @classmethod
    def from_jacobian(cls, jacobian: np.ndarray, log10_regularisation: float) -> FieldBasis:
        """``T`` and ``T^-1`` of a complex ``(n_dh, n_act)`` dark-hole Jacobian and
        ``beta = log10(alpha^2 / s_max^2)``."""
        real = np.concatenate([jacobian.real, jacobian.imag])
        _, singular, vt = np.linalg.svd(real, full_matrices=False)
        # T = s_max (G^T G + alpha^2)^-1/2, alpha^2 = 10^beta s_max^2 (EFC's Tikhonov filter, control.py)
        relative = np.sqrt((singular / singular[0]) ** 2 + 10.0**log10_regularisation)
        return cls((vt.T / relative) @ vt, (vt.T * relative) @ vt)


def action_basis(config: RLConfig, model: Bench) -> FieldBasis | None:
    """The :class:`FieldBasis` of ``config`` on the synthetic ``model`` (``None``: actuators)."""
    if config.action_basis == "actuators":
        return None
    return FieldBasis.from_jacobian(dark_hole_jacobian(model), config.field_regularisation)


def check_basis(config: RLConfig, basis: FieldBasis | None) -> None:
    """``ValueError`` (one line) unless ``basis`` is given exactly when ``config`` uses the field basis."""
    if (basis is not None) != (config.action_basis == "field"):
        raise ValueError(f"rl.action_basis: {config.action_basis} "
                         f"{'needs' if basis is None else 'takes no'} FieldBasis (action_basis())")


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


def increment_from_action(action: np.ndarray, efc_increment: np.ndarray, config: RLConfig,
                          basis: FieldBasis | None = None) -> np.ndarray:
    """DM increment [m] of an action in [-1, 1]^n (clipped to that box first); ``basis``: the
    :class:`FieldBasis` of ``rl.action_basis: field`` (:func:`action_basis`)."""
    check_basis(config, basis)
    action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    if basis is not None:
        action = basis.to_increment @ action
    increment = action_scale(efc_increment, config) * action
    return increment + efc_increment if config.formulation == "residual" else increment


def _in_action_units(vector: np.ndarray, efc_increment: np.ndarray, config: RLConfig,
                     basis: FieldBasis | None) -> np.ndarray:
    """An OPD vector [m] in action units at this EFC increment (no offset, no clipping)."""
    check_basis(config, basis)
    scaled = vector / action_scale(efc_increment, config)
    return scaled if basis is None else basis.to_action @ scaled


def action_from_increment(increment: np.ndarray, efc_increment: np.ndarray, config: RLConfig,
                          basis: FieldBasis | None = None, clip: bool = True) -> np.ndarray:
    """Action whose increment is ``increment`` (the inverse map; clipped to [-1, 1] unless
    ``clip`` is false, when it may lie outside the action box)."""
    target = increment - efc_increment if config.formulation == "residual" else increment
    action = _in_action_units(target, efc_increment, config, basis)
    return np.clip(action, -1.0, 1.0) if clip else action


def observation(science: np.ndarray, estimate: FieldEstimate, previous: FieldEstimate | None,
                efc_increment: np.ndarray, dark_hole: np.ndarray, config: RLConfig,
                basis: FieldBasis | None = None) -> np.ndarray:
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
    basis : FieldBasis, optional
        Needed by, and only by, ``rl.action_basis: field``.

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
    blocks = [_in_action_units(efc_increment, efc_increment, config, basis), scalars]
    if config.observation == "paper":  # the pixel blocks, only when observed
        field = np.asarray(estimate.field)[dark_hole] / amplitude
        change = 0 * field if previous is None else field - np.asarray(previous.field)[dark_hole] / amplitude
        blocks = [pixels / contrast, field.real, field.imag, change.real, change.imag] + blocks
    vector = np.concatenate(blocks)
    return np.clip(vector, -config.observation_clip, config.observation_clip).astype(np.float32)

