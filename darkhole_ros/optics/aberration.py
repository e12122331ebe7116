"""Static entrance phase screens with the paper's power spectral density."""

from __future__ import annotations

import numpy as np

__all__ = ["psd_coefficients", "psd_model", "phase_screen"]


def psd_model(n: int, knee: float) -> np.ndarray:
    """``PSD(rho) = 1 / (1 + (rho / rho_c)^2)`` on an ``n x n`` FFT grid, rho in FFT bins
    (paper, "Training and Evaluation Setup"; numpy's FFT frequency order)."""
    k = np.fft.fftfreq(n) * n
    rho = np.hypot(*np.meshgrid(k, k))
    return 1.0 / (1.0 + (rho / knee) ** 2)


def psd_coefficients(rng: np.random.Generator, n: int, knee: float) -> np.ndarray:
    """Real zero-mean Gaussian ``n x n`` field whose expected periodogram is ``psd_model``.

    The real part of the inverse FFT of complex white noise shaped by sqrt(PSD) has
    spectrum (PSD(k) + PSD(-k)) / 2 = PSD(k), since the PSD is even.
    """
    white = rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))
    return np.fft.ifft2(white * np.sqrt(psd_model(n, knee))).real


def phase_screen(coefficients: np.ndarray, surface_from_grid, pupil: np.ndarray,
                 rms: float) -> np.ndarray:
    """Phase screen [rad] synthesised in the influence-function basis.

    Parameters
    ----------
    coefficients : ndarray
        (n, n) weights of every actuator's influence function (active or not).
    surface_from_grid : callable
        Maps an (n, n) grid to the pupil-plane map (``DeformableMirror.surface_from_grid``).
    pupil : ndarray
        Pupil transmission; piston and RMS are taken over it.
    rms : float
        Target RMS over the pupil after piston removal [rad].
    """
    screen = surface_from_grid(coefficients)
    inside = pupil > 0
    screen = screen - screen[inside].mean()
    spread = np.sqrt(np.mean(screen[inside] ** 2))
    return np.where(inside, screen * (rms / spread if spread > 0 else 0.0), 0.0)
