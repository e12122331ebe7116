"""Coronagraph models: linear maps from the pupil field to the Lyot-stop field.

All three are linear in the pupil field, which is what makes the Jacobian exact and cheap:
the derivative of the detector field is the coronagraph applied to the derivative of
the pupil field. Each ``lyot_field`` takes one field ``(n, n)`` or a row-stacked batch
``(n, B, n)`` (:mod:`.stacks`), leaves it unchanged and writes into ``out`` when given (an
array of the result's size and type that does not overlap the input).
"""

from __future__ import annotations

import numpy as np

from .config import CoronagraphConfig
from .geometry import centred_axis
from .stacks import Workspace, left, right, rows, transmission_pairs, transmit

__all__ = ["IdealCoronagraph", "PhysicalFQPM", "SubtractedFQPM", "make_coronagraph"]


class IdealCoronagraph:
    """Perfect coronagraph: removes the projection of the field on the unaberrated pupil
    mode (Cavarroc et al. 2006, A&A 447, 397), then applies the Lyot stop.

    ``E_L = L (E - <E, P> / <P, P> P)``: a flat wavefront gives exactly no light and a
    global phase factor leaves every intensity unchanged.
    """

    def __init__(self, pupil: np.ndarray, lyot_stop: np.ndarray, dtype: np.dtype) -> None:
        self._pupil_columns = pupil.astype(dtype)[:, :, None]
        self._pupil_energy = float(np.sum(pupil**2))
        self._stopped_pupil = (lyot_stop * pupil).astype(dtype)
        # Fields are already zero outside the pupil: a stop at least as large is a no-op.
        self._lyot_stop = None if np.all(lyot_stop >= (pupil > 0)) else lyot_stop.astype(dtype)

    def mode_amplitude(self, field: np.ndarray) -> np.ndarray:
        """``<E, P> / <P, P>`` of one field ``(n, n)`` or of row-stacked ``(n, B, n)``, as
        ``(1, 1)`` or ``(B, 1)``: shapes that broadcast against the fields.

        Each pupil row's ``n`` terms are summed in working precision, the ``n`` row sums in
        double: 4e-8 relative at most (measured, complex64), the rounding of the result; a
        one-pass single-precision sum over the ~5000 pupil pixels leaves 2.6e-7.
        """
        n = field.shape[0]
        by_row = np.matmul(field.reshape(n, -1, n), self._pupil_columns)  # a sum: not a timed product
        amplitude = np.add.reduce(by_row, axis=0, dtype=np.complex128) / self._pupil_energy
        return amplitude.astype(field.dtype)

    def lyot_field(self, field: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Lyot-plane field of pupil fields ``(n, n)`` or ``(n, B, n)``."""
        removed = np.multiply(self.mode_amplitude(field), rows(self._stopped_pupil, field), out=out)
        stopped = field if self._lyot_stop is None else field * rows(self._lyot_stop, field)
        return np.subtract(stopped, removed, out=removed)


class PhysicalFQPM:
    """Four-quadrant phase mask (Rouan et al. 2000, PASP 112, 1479) by honest propagation.

    Pupil -> focal plane sampled at ``fqpm_sampling`` points per lambda/D over
    ``|u|, |v| <= fqpm_field_radius`` (no sample on the mask centre) -> mask
    ``sign(u) sign(v)`` -> back to the pupil plane -> Lyot stop. The mask is an outer
    product of signs and the Fourier transform is separable, so the whole round trip is
    ``K @ E @ K.T`` with one small ``(n, n)`` matrix
    ``K = (du dx) W^H diag(sign(u)) W``; for the full band of the sampled pupil
    (radius = n/2) and fine sampling, K tends to the discrete Hilbert transform.
    """

    def __init__(self, config: CoronagraphConfig, n_pupil: int, pupil_diameter_px: float,
                 lyot_stop: np.ndarray, dtype: np.dtype, phase_error: float = 0.0) -> None:
        n_focal = 2 * int(round(config.fqpm_field_radius * config.fqpm_sampling))
        u = centred_axis(n_focal, config.fqpm_sampling)
        x = centred_axis(n_pupil, pupil_diameter_px)
        forward = np.exp(-2j * np.pi * np.outer(u, x))
        step = 1.0 / (config.fqpm_sampling * pupil_diameter_px)
        self.transfer = (step * forward.conj().T @ (np.sign(u)[:, None] * forward)).astype(dtype)
        self._transfer_t = np.ascontiguousarray(self.transfer.T)
        self._stop_pairs = transmission_pairs(lyot_stop, np.finfo(dtype).dtype)
        # A phase step of pi + e: the mask is 1 and -exp(i e), i.e. a + b sign(u) sign(v) with
        # a = (1 - exp(i e)) / 2 passing the field unmasked (the full-band identity).
        leak = -complex(np.exp(1j * phase_error))
        self._unmasked, self._masked = (1 + leak) / 2, (1 - leak) / 2
        self._work = Workspace()

    def lyot_field(self, field: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Lyot-plane field of pupil fields ``(n, n)`` or ``(n, B, n)``."""
        half = left(self.transfer, field, self._work.out("half", field.shape, self.transfer, field))
        lyot = right(half, self._transfer_t, out)  # K E K^T
        if self._unmasked != 0:
            lyot *= self._masked
            lyot += self._unmasked * field
        transmit(lyot, self._stop_pairs)
        return lyot


class SubtractedFQPM:
    """The FQPM acting on the aberrated light only: model ``fqpm``, the paper's simulator.

    ``E_L = L K (E - <E, P> / <P, P> P) K^T``: the unaberrated pupil mode is removed
    exactly, as by a perfect coronagraph (Cavarroc et al. 2006), and what is left crosses
    the sampled four-quadrant mask of :class:`PhysicalFQPM` and the Lyot stop; this equals
    ``physical(E) - a physical(P)`` with ``a = <E, P> / <P, P>``. Asterix, the paper's
    simulator, subtracts ``physical(P)`` itself (``a = 1``, its "perfect coronagraph"
    option of the FQPM), which is not invariant to a global phase. A flat wavefront gives
    exactly zero, a global phase changes no intensity, and the mask still attenuates the
    light near its transition lines, where the dark hole lies.
    """

    def __init__(self, config: CoronagraphConfig, pupil: np.ndarray, lyot_stop: np.ndarray,
                 pupil_diameter_px: float, dtype: np.dtype, phase_error: float = 0.0) -> None:
        self.subtraction = IdealCoronagraph(pupil, np.ones_like(pupil), dtype)
        self.fqpm = PhysicalFQPM(config, pupil.shape[0], pupil_diameter_px, lyot_stop, dtype, phase_error)
        self._work = Workspace()

    def lyot_field(self, field: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Lyot-plane field of pupil fields ``(n, n)`` or ``(n, B, n)``."""
        residual = self._work.out("residual", field.shape, field, self.fqpm.transfer)
        return self.fqpm.lyot_field(self.subtraction.lyot_field(field, residual), out)


Coronagraph = IdealCoronagraph | PhysicalFQPM | SubtractedFQPM


def make_coronagraph(config: CoronagraphConfig, pupil: np.ndarray, lyot_stop: np.ndarray,
                     pupil_diameter_px: float, dtype: np.dtype, phase_error: float = 0.0) -> Coronagraph:
    """Build the coronagraph model named by ``config.model`` (its mask's pi step off by
    ``phase_error`` rad: a true bench's, ``bench.truth.fqpm_phase_error``)."""
    if config.model == "fqpm":
        return SubtractedFQPM(config, pupil, lyot_stop, pupil_diameter_px, dtype, phase_error)
    if config.model == "ideal":
        return IdealCoronagraph(pupil, lyot_stop, dtype)
    if config.model == "physical":
        return PhysicalFQPM(config, pupil.shape[0], pupil_diameter_px, lyot_stop, dtype, phase_error)
    raise ValueError(f"bench.coronagraph.model: unknown coronagraph {config.model!r}")
