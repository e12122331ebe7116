"""Electric field conjugation (paper, Eq. efc_correction; Give'on et al. 2007;
Groff et al. 2016).

EFC minimises ``|E_hat + G u|^2`` over the dark hole. With real DM commands the problem
is the real least-squares ``[Re G; Im G] u = -[Re E_hat; Im E_hat]``, solved with a
regularised SVD pseudo-inverse ``G^+ = V diag(f(s)) U^T``:

- Tikhonov: ``f(s) = s / (s^2 + alpha^2)`` (Groff et al. 2016, Eq. 19),
- truncation: ``f(s) = 1/s`` for ``s^2 >= alpha^2``, 0 otherwise,

with ``alpha^2 = 10^beta s_max^2`` and ``beta`` taken per step from a schedule, the
relative form of FALCO's ``log10reg`` (FALCO normalises by max(diag(G^T G)) instead).
"""

from __future__ import annotations

import numpy as np

from darkhole_ros.optics import Bench

from .config import EfcConfig
from .estimation import FieldEstimate
from .jacobian import dark_hole_jacobian

__all__ = ["EFC", "control_matrix"]


def _real_form(jacobian: np.ndarray) -> np.ndarray:
    return np.concatenate([jacobian.real, jacobian.imag], axis=0)


def control_matrix(singular: tuple[np.ndarray, np.ndarray, np.ndarray], regularisation: str,
                   log10_regularisation: float) -> np.ndarray:
    """Regularised pseudo-inverse ``(n_act, 2 n_dh)`` from the SVD ``(U, s, Vt)`` of [Re G; Im G].

    Parameters
    ----------
    singular : tuple of ndarray
        Thin SVD of the real-form Jacobian.
    regularisation : str
        ``tikhonov`` or ``truncation``.
    log10_regularisation : float
        ``beta`` in ``alpha^2 = 10^beta s_max^2``.
    """
    u, s, vt = singular
    alpha2 = 10.0**log10_regularisation * s[0] ** 2
    if regularisation == "tikhonov":
        filtered = s / (s**2 + alpha2)
    elif regularisation == "truncation":
        filtered = np.where(s**2 >= alpha2, 1.0 / s, 0.0)
    else:
        raise ValueError(f"regularisation: must be tikhonov or truncation, got {regularisation!r}")
    return (vt.T * filtered) @ u.T


class EFC:
    """EFC controller on the synthetic model's dark-hole Jacobian.

    The SVD and the control matrix of each schedule entry are computed once (flat DM);
    a step is then one ``(n_act x 2 n_dh)`` matrix-vector product.

    Parameters
    ----------
    model : Bench
        Synthetic model (same configuration as the bench; its aberration is not used).
    config : EfcConfig
    jacobian : ndarray, optional
        ``(n_dh, n_act)`` dark-hole Jacobian to control with instead of the model's, e.g.
        one measured on the bench (:func:`darkhole_ros.wfsc.calibration.measure_jacobian`).
    """

    def __init__(self, model: Bench, config: EfcConfig, jacobian: np.ndarray | None = None) -> None:
        config.validate("wfsc.efc")
        self.model, self.config = model, config
        self._dark_hole = model.dark_hole
        jacobian = dark_hole_jacobian(model) if jacobian is None else jacobian
        self._flat_svd = np.linalg.svd(_real_form(jacobian), full_matrices=False)
        self._matrices: dict[float, np.ndarray] = {}

    @property
    def singular_values(self) -> np.ndarray:
        """Singular values of [Re G; Im G] at flat DM [sqrt(contrast) per metre]."""
        return self._flat_svd[1]

    def _control_matrix(self, command: np.ndarray, step: int) -> np.ndarray:
        beta = self.config.log10_regularisation(step)
        if self.config.relinearise:
            svd = np.linalg.svd(_real_form(dark_hole_jacobian(self.model, command)), full_matrices=False)
            return control_matrix(svd, self.config.regularisation, beta)
        if beta not in self._matrices:
            self._matrices[beta] = control_matrix(self._flat_svd, self.config.regularisation, beta)
        return self._matrices[beta]

    def increment(self, estimate: FieldEstimate, command: np.ndarray, step: int = 0) -> np.ndarray:
        """DM increment that conjugates the estimated dark-hole field.

        Parameters
        ----------
        estimate : FieldEstimate
            Field estimate at DM state ``command``; only its dark-hole pixels are used
            (invalid pixels carry zero, i.e. are not driven).
        command : ndarray
            ``(n_act,)`` current DM correction state [m] (operating point when
            ``relinearise``).
        step : int
            Correction step, selects the regularisation schedule entry.

        Returns
        -------
        ndarray
            ``(n_act,)`` DM increment, OPD [m]; the new state is ``command + increment``.
        """
        command = self.model.check_command(command)
        field = self._check_estimate(estimate)
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
            raise ValueError(f"step: must be a non-negative integer, got {step!r}")
        values = field[self._dark_hole]
        target = np.concatenate([values.real, values.imag])
        return -self.config.gain * (self._control_matrix(command, int(step)) @ target)

    def _check_estimate(self, estimate: FieldEstimate) -> np.ndarray:
        if not isinstance(estimate, FieldEstimate):
            raise ValueError(f"estimate: expected a FieldEstimate, got {type(estimate).__name__}")
        field = np.asarray(estimate.field)
        if field.shape != self._dark_hole.shape:
            raise ValueError(f"estimate: field must have shape {self._dark_hole.shape}, got {field.shape}")
        if not np.all(np.isfinite(field)):
            raise ValueError("estimate: field contains NaN or infinite values")
        return field.astype(np.complex128, copy=False)
