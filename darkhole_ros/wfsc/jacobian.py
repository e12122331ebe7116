"""The interaction matrix G of the synthetic model (paper, Eq. efc_correction)."""

from __future__ import annotations

import weakref

import numpy as np

from darkhole_ros.optics import Bench

__all__ = ["clear_jacobian_cache", "dark_hole_jacobian", "model_field_jacobian"]

# One cache per model bench, keyed by the operating point: G is built once per episode
# set, not once per step. Weak keys so that dropping a model frees its matrices.
_CACHE: weakref.WeakKeyDictionary[Bench, dict[bytes, np.ndarray]] = weakref.WeakKeyDictionary()
_CACHE_SIZE = 8


def clear_jacobian_cache(model: Bench | None = None) -> None:
    """Forget the cached Jacobians of ``model`` (of every model when omitted)."""
    if model is None:
        _CACHE.clear()
    else:
        _CACHE.pop(model, None)


def model_field_jacobian(model: Bench, command: np.ndarray | None = None) -> np.ndarray:
    """Full-detector Jacobian ``dE/du_k`` of the synthetic model (no aberration).

    Parameters
    ----------
    model : Bench
        Bench of the same configuration; its own entrance phase is ignored, the
        synthetic model knows no aberration (as Asterix's).
    command : ndarray, optional
        DM operating point ``(n_act,)`` [m]; flat when omitted.

    Returns
    -------
    ndarray
        ``(n_act, m, m)`` complex128 [sqrt(contrast) per metre], read-only, cached.
    """
    command = np.zeros(model.n_actuators) if command is None else model.check_command(command)
    per_model = _CACHE.setdefault(model, {})
    key = command.tobytes()
    if key not in per_model:
        if len(per_model) >= _CACHE_SIZE:
            per_model.pop(next(iter(per_model)))
        zero_phase = np.zeros(model.pupil.shape)
        jacobian = model.field_jacobian(command, entrance_phase=zero_phase).astype(np.complex128)
        jacobian.setflags(write=False)
        per_model[key] = jacobian
    return per_model[key]


def dark_hole_jacobian(model: Bench, command: np.ndarray | None = None) -> np.ndarray:
    """Interaction matrix G: response of the dark-hole field to each actuator.

    ``G[i, k] = dE_i/du_k`` at the operating point ``command`` of the synthetic model
    (zero aberration), i.e. ``C[i (2 pi / lambda) IF_k A exp(i phi_DM)]`` (paper,
    "PWP + EFC"; Give'on et al. 2007), dark-hole pixels in row-major order.

    Parameters
    ----------
    model : Bench
        Synthetic model bench (its entrance phase is not used).
    command : ndarray, optional
        DM operating point ``(n_act,)`` [m]; flat when omitted.

    Returns
    -------
    ndarray
        ``(n_dh, n_act)`` complex128 [sqrt(contrast) per metre].
    """
    return model_field_jacobian(model, command)[:, model.dark_hole].T
