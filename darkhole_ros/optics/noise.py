"""Photon noise with the paper's constant-SNR exposure rule."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PhotonNoise"]

# numpy's Poisson sampler refuses rates above ~1e19; far below that a Gaussian with the
# same mean and variance is indistinguishable from it.
_GAUSSIAN_RATE = 1.0e12


class PhotonNoise:
    """Poisson photon noise in contrast units (paper, Sec. "Optical simulation").

    ``photons_per_contrast`` is ``beta * N_tel``: the expected count in a pixel of unit
    contrast. At calibration it is set so that the mean dark-hole Poisson SNR
    ``<sqrt(I_i beta N_tel)>_DH`` equals ``snr``; after each correction step it follows
    ``N_tel(t) = N_tel(0) C(0) / C(t)`` (the exposure time grows as the hole deepens).

    Parameters
    ----------
    snr : float
        Requested mean dark-hole SNR; ``inf`` disables the noise.
    """

    def __init__(self, snr: float) -> None:
        self.snr = float(snr)
        self.photons_per_contrast = math.inf
        self._initial_photons = math.inf
        self._initial_contrast = math.nan

    @property
    def enabled(self) -> bool:
        return math.isfinite(self.snr)

    def calibrate(self, dark_hole_intensity: np.ndarray) -> None:
        """Set ``beta N_tel`` from the noiseless dark-hole intensities of the first image."""
        if not self.enabled:
            return
        mean_root = float(np.mean(np.sqrt(dark_hole_intensity)))
        if not mean_root > 0:
            raise ValueError("bench.noise.snr: cannot calibrate the exposure on a dark hole "
                             "with no light; use snr .inf for a perfect bench")
        self.photons_per_contrast = (self.snr / mean_root) ** 2
        self._initial_photons = self.photons_per_contrast
        self._initial_contrast = float(np.mean(dark_hole_intensity))

    def adapt(self, contrast: float) -> None:
        """Scale the exposure to a new noiseless dark-hole mean contrast ``C(t)``."""
        if not self.enabled:
            return
        contrast = max(float(contrast), np.finfo(float).tiny)
        self.photons_per_contrast = self._initial_photons * self._initial_contrast / contrast

    def apply(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy copy of a noiseless contrast image (unchanged when disabled)."""
        if not self.enabled:
            return image
        rate = np.clip(image, 0.0, None) * self.photons_per_contrast
        bright = rate > _GAUSSIAN_RATE
        counts = rng.poisson(np.where(bright, 0.0, rate)).astype(float)
        if bright.any():
            counts[bright] = rng.normal(rate[bright], np.sqrt(rate[bright]))
        return counts / self.photons_per_contrast
