"""Focal-plane field estimators: pair-wise probing and the "perfect" estimator.

Pair-wise probing (paper, "PWP + EFC"; Potier et al. 2020, A&A 635, A192). Each probe
``k`` is applied with both signs around the DM correction state ``u``. To first order
``I_k^+- = |E +- dE_k|^2`` with the probe field ``dE_k = iC[A phi_k]`` of the synthetic
model, so

    I_k^+ - I_k^- = 4 (Re E Re dE_k + Im E Im dE_k)

and two probes with independent focal-plane modulation give, at every pixel, a real
2x2 linear system ``M x = d`` for ``x = (Re E, Im E)``, with rows ``4 (Re dE_k, Im dE_k)``.

Probe shapes. Two single-actuator pokes of 20 nm OPD (paper) near the pupil centre,
as the Asterix default: a single poke lights the whole 0-4 lambda/D hole almost
uniformly (its influence function is much smaller than the pupil). The two probe fields
of actuators one pitch apart differ by the phase ramp ``exp(2 i pi f . d)`` (``d``: the
pitch vector, one eighth of the pupil), so the probe matrix is singular where
``f . d`` is an integer multiple of 1/2 in pupil units: for a vertical pair, the line
``f_y = 0`` and the far edge ``|f_y| = 4 lambda/D``. The detector is centred between
pixels, so no pixel lies exactly on ``f_y = 0`` (the closest at 1/6 lambda/D, where the
matrix is merely poorly conditioned). The default pair (27, 35), vertically adjacent
just right of the centre, converged fastest in a sweep of the central pairs (8 seeds,
flat probe model): median 6.7e-8, 9.1e-11, 4.9e-11 (the perfect-estimation floor) at
steps 1-3; the other adjacent pairs reach the floor one or two steps later and the
diagonal pairs (26, 35), (27, 34) are 30x worse at step 1.

Probe model. ``flat`` (default, the paper's): ``dE_k = iC[A phi_k]`` at flat DM, one
fixed per-pixel inverse. ``relinearised``: the synthetic model's central difference
``(E(u + p) - E(u - p)) / 2`` around the current command. On this bench the
relinearised model is better at step 1 (finite-amplitude probes) but worse afterwards:
once the DM cancels the aberration (``u ~ -phi``) the true probe field is that of a flat
wavefront, which the flat model is, while the aberration-blind relinearised model sees
the DM phase ``u`` alone.

Validity: ``conditioning`` is the condition number ``s_max / s_min`` of the per-pixel
probe matrix M (1 is perfect, inf singular). Pixels above ``max_condition`` are
flagged invalid and their estimate is set to zero rather than trusted. Zero is a
strong statement to EFC ("this pixel is dark"): with a threshold of 20 the 16 flagged
pixels of the default probes held the loop 100x above its floor, so the default (100)
keeps every pixel of the flat-model matrix (largest condition number 80) and only
flags genuinely singular pixels.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from darkhole_ros.optics import Bench

from .config import PwpConfig
from .jacobian import model_field_jacobian

__all__ = ["FieldEstimate", "PairwiseProbing", "PerfectEstimator"]

_MIN_VALID_FRACTION = 0.5  # a probe set leaving less of the dark hole usable is "singular"


@dataclasses.dataclass
class FieldEstimate:
    """Complex focal-plane field estimate of one DM state.

    Attributes
    ----------
    field : ndarray
        ``(m, m)`` complex [sqrt(contrast)]; estimate on the dark hole, 0 elsewhere and
        at invalid pixels.
    valid : ndarray
        ``(m, m)`` bool; pixels where the estimate is trusted (a subset of the dark hole).
    conditioning : ndarray
        ``(m, m)`` float; condition number ``s_max / s_min`` of the per-pixel probe
        matrix (1 for the perfect estimator, inf outside the dark hole or where singular).
    """

    field: np.ndarray
    valid: np.ndarray
    conditioning: np.ndarray


def _per_pixel_inverse(probe_fields: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-inverse and condition number of the per-pixel PWP matrices.

    ``probe_fields`` is ``(K, n)`` complex (K probes, n pixels); the matrix of pixel j is
    ``M_j = 4 [Re dE_kj, Im dE_kj]_k`` (K x 2). Returns ``(n, 2, K)`` and ``(n,)``.
    """
    matrix = 4.0 * np.stack([probe_fields.real, probe_fields.imag], axis=-1).transpose(1, 0, 2)
    # Closed-form 2x2 normal equations: no LAPACK call per pixel.
    a = np.einsum("nk,nk->n", matrix[..., 0], matrix[..., 0])
    b = np.einsum("nk,nk->n", matrix[..., 0], matrix[..., 1])
    c = np.einsum("nk,nk->n", matrix[..., 1], matrix[..., 1])
    half_trace = 0.5 * (a + c)
    spread = np.sqrt(0.25 * (a - c) ** 2 + b**2)
    largest, smallest = half_trace + spread, np.maximum(half_trace - spread, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        conditioning = np.sqrt(largest / smallest)
        determinant = a * c - b**2
        adjugate = np.stack([np.stack([c, -b], -1), np.stack([-b, a], -1)], -2)
        inverse_normal = adjugate / determinant[:, None, None]
    conditioning[~np.isfinite(conditioning)] = np.inf
    inverse_normal[~np.isfinite(conditioning)] = 0.0
    return inverse_normal @ matrix.transpose(0, 2, 1), conditioning


class PairwiseProbing:
    """Pair-wise probing estimator (Potier et al. 2020) on the synthetic model.

    Parameters
    ----------
    model : Bench
        Synthetic model: a bench of the same configuration; its aberration is not used.
    config : PwpConfig
    jacobian : ndarray, optional
        ``(n_dh, n_act)`` dark-hole Jacobian whose probe-actuator columns give the flat
        probe model instead of the model's (e.g. one measured on the bench).

    Attributes
    ----------
    probe_commands : ndarray
        ``(4, n_act)`` OPD [m] ``[+p1, -p1, +p2, -p2]``, added to the current DM command.

    Raises
    ------
    ValueError
        If a probe actuator does not exist or the probe set is singular (less than half
        of the dark hole within ``max_condition``).
    """

    def __init__(self, model: Bench, config: PwpConfig, jacobian: np.ndarray | None = None) -> None:
        config.validate("wfsc.pwp")
        if max(config.probe_actuators) >= model.n_actuators:
            raise ValueError(f"wfsc.pwp.probe_actuators: indices must be < {model.n_actuators}, "
                             f"got {config.probe_actuators}")
        self.model, self.config = model, config
        self._dark_hole = model.dark_hole
        probes = np.zeros((len(config.probe_actuators), model.n_actuators))
        probes[np.arange(len(probes)), list(config.probe_actuators)] = config.probe_amplitude
        self.probes = probes
        self.probe_commands = np.stack([sign * p for p in probes for sign in (1.0, -1.0)])
        self.probe_commands.setflags(write=False)
        # Paper's probe model iC[A phi_k]: the flat-DM Jacobian applied to the probe.
        flat = model_field_jacobian(model)[:, self._dark_hole] if jacobian is None else jacobian.T
        self._flat_probe_fields = probes @ flat
        self._flat_inverse, self._flat_conditioning = _per_pixel_inverse(self._flat_probe_fields)
        valid_fraction = np.mean(self._flat_conditioning <= config.max_condition)
        if valid_fraction < _MIN_VALID_FRACTION:
            raise ValueError(f"wfsc.pwp.probe_actuators: probe set {config.probe_actuators} is singular: "
                             f"only {valid_fraction:.0%} of the dark hole has condition <= "
                             f"{config.max_condition}")

    def modelled_probe_fields(self, command: np.ndarray) -> np.ndarray:
        """``(2, n_dh)`` modelled probe fields dE_k on the dark hole at DM state ``command``."""
        if self.config.probe_model == "flat":
            return self._flat_probe_fields
        # Around u the model's first-order probe field is the central difference
        # (E(u + p) - E(u - p)) / 2, exact up to third order in p.
        zero_phase = np.zeros(self.model.pupil.shape)
        signed = self.model.fields(command + self.probe_commands, entrance_phases=zero_phase)
        signed = signed[:, self._dark_hole].astype(np.complex128)
        return 0.5 * (signed[0::2] - signed[1::2])

    def estimate(self, probe_images: np.ndarray, command: np.ndarray) -> FieldEstimate:
        """Estimate the dark-hole field from the four probe images.

        Parameters
        ----------
        probe_images : ndarray
            ``(4, m, m)`` images [contrast] taken at ``command + probe_commands[i]``.
        command : ndarray
            ``(n_act,)`` DM correction state [m] around which the probes were applied.

        Returns
        -------
        FieldEstimate
        """
        command = self.model.check_command(command)
        images = self._check_images(probe_images)
        dh = images[:, self._dark_hole]
        differences = dh[0::2] - dh[1::2]  # (K, n_dh): I_k^+ - I_k^-
        if self.config.probe_model == "flat":
            inverse, conditioning = self._flat_inverse, self._flat_conditioning
        else:
            inverse, conditioning = _per_pixel_inverse(self.modelled_probe_fields(command))
        solution = np.einsum("nik,kn->ni", inverse, differences)
        return _assemble(self._dark_hole, solution[:, 0] + 1j * solution[:, 1], conditioning,
                         self.config.max_condition)

    def _check_images(self, probe_images: np.ndarray) -> np.ndarray:
        images = np.asarray(probe_images, dtype=np.float64)
        expected = (len(self.probe_commands),) + self._dark_hole.shape
        if images.shape != expected:
            raise ValueError(f"probe_images: expected shape {expected} in the order of probe_commands, "
                             f"got {images.shape}")
        if not np.all(np.isfinite(images)):
            raise ValueError("probe_images: contains NaN or infinite values")
        return images


def _assemble(dark_hole: np.ndarray, values: np.ndarray, conditioning: np.ndarray,
              max_condition: float) -> FieldEstimate:
    """Scatter dark-hole values into full frames, zeroing untrusted pixels."""
    trusted = conditioning <= max_condition
    field = np.zeros(dark_hole.shape, np.complex128)
    field[dark_hole] = np.where(trusted, values, 0.0)
    valid = np.zeros(dark_hole.shape, bool)
    valid[dark_hole] = trusted
    condition_map = np.full(dark_hole.shape, np.inf)
    condition_map[dark_hole] = conditioning
    return FieldEstimate(field=field, valid=valid, conditioning=condition_map)


class PerfectEstimator:
    """"Perfect estimation": the true noiseless field of the bench, to separate
    estimation errors from control errors.

    Parameters
    ----------
    bench : Bench
        The bench being corrected (with its aberration).
    """

    def __init__(self, bench: Bench) -> None:
        self.bench = bench

    def estimate(self, command: np.ndarray) -> FieldEstimate:
        """True dark-hole field at DM state ``command`` ``(n_act,)`` [m]."""
        command = self.bench.check_command(command)
        dark_hole = self.bench.dark_hole
        values = self.bench.field(command)[dark_hole].astype(np.complex128)
        return _assemble(dark_hole, values, np.ones(values.shape), 1.0)
