"""Sampling grids, apertures and the matrix Fourier transform.

Conventions: arrays are indexed ``[row, column] = [y, x]``; an n-pixel axis has its
origin between pixels ``n/2 - 1`` and ``n/2`` when n is even (pixel centres at
``k - (n - 1) / 2``), so pupils and detectors are "centred between pixels".
"""

from __future__ import annotations

import numpy as np

from .config import DarkHoleConfig

__all__ = ["centred_axis", "circular_aperture", "mft_matrix", "dark_hole_mask"]


def centred_axis(n: int, pixels_per_unit: float = 1.0) -> np.ndarray:
    """Pixel-centre coordinates of an ``n``-pixel axis, origin at the array centre."""
    return (np.arange(n) - (n - 1) / 2) / pixels_per_unit


def circular_aperture(n: int, diameter_px: float) -> np.ndarray:
    """Binary disc of ``diameter_px`` centred on an ``n x n`` grid (pixel-centre test)."""
    axis = centred_axis(n)
    return (np.hypot(*np.meshgrid(axis, axis)) <= diameter_px / 2).astype(float)


def mft_matrix(n_pupil: int, pupil_diameter_px: float, focal_coords: np.ndarray) -> np.ndarray:
    """One axis of the matrix Fourier transform (Soummer et al. 2007, Opt. Express 15, 15935).

    ``W[k, j] = exp(-2 i pi u_k x_j)`` with ``x_j`` in pupil diameters and ``u_k``
    (``focal_coords``) in lambda/D, so ``W @ E @ W.T`` is the far field of ``E`` sampled
    at ``(u_k, u_l)``, unnormalised.
    """
    x = centred_axis(n_pupil, pupil_diameter_px)
    return np.exp(-2j * np.pi * np.outer(focal_coords, x))


def dark_hole_mask(config: DarkHoleConfig, size_px: int, sampling: float) -> np.ndarray:
    """Boolean map of the dark hole on the detector, from its lambda/D description."""
    axis = centred_axis(size_px, sampling)
    x, y = np.meshgrid(axis, axis)
    if config.shape == "square":
        radius = np.maximum(np.abs(x), np.abs(y))
    else:
        radius = np.hypot(x, y)
    mask = (radius <= config.outer_radius) & (radius >= config.inner_radius)
    if config.side == "right":
        mask &= x > 0
    elif config.side == "left":
        mask &= x < 0
    return mask

