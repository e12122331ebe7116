"""Deformable mirror: a square actuator grid with separable Gaussian influence functions."""

from __future__ import annotations

import numpy as np

from .config import DMConfig
from .geometry import centred_axis

__all__ = ["DeformableMirror", "clamp_to_stroke"]


class DeformableMirror:
    """Pupil-plane DM whose commands are optical path differences in metres.

    The influence function of actuator (i, j) is ``g(y - y_i) g(x - x_j)`` with
    ``g(t) = exp(-t^2 / (2 sigma^2))`` and ``g(pitch) = coupling``, so the surface of
    any command grid ``C`` is the separable product ``Gy @ C @ Gx.T``: 8x8 actuators
    cost two small matrix products, not a 64-map sum.

    The grid spans the pupil diameter (pitch = diameter / actuators_across) and is
    shifted by ``grid_offset_px``. Actuators are *active* when the volume of their
    influence function inside the pupil exceeds ``active_threshold`` of the largest
    one (Asterix's ``MinimumSurfaceRatioInThePupil`` rule). With the defaults this gives
    62 actuators: a centred 8x8 grid is four-fold symmetric, so its count can only be
    60 or 64; the 1-px shift along x (a tenth of a pitch) lets the two corners on the
    -x side in and keeps the two on the +x side out, as the paper's registration did.

    Parameters
    ----------
    config : DMConfig
    n_pupil : int
        Pupil-plane array width [px]; the pupil diameter equals it.
    pupil : ndarray
        (n_pupil, n_pupil) pupil transmission used to select active actuators.
    """

    def __init__(self, config: DMConfig, n_pupil: int, pupil: np.ndarray) -> None:
        self.config = config
        n = config.actuators_across
        self.pitch_px = n_pupil / n
        sigma = self.pitch_px / np.sqrt(-2.0 * np.log(config.coupling))
        axis = centred_axis(n_pupil)
        offset_x, offset_y = config.grid_offset_px
        self.actuator_x = centred_axis(n) * self.pitch_px + offset_x
        self.actuator_y = centred_axis(n) * self.pitch_px + offset_y
        self.gx = _gaussian(axis[:, None] - self.actuator_x[None, :], sigma)
        self.gy = _gaussian(axis[:, None] - self.actuator_y[None, :], sigma)
        volume_in_pupil = self.gy.T @ pupil @ self.gx
        self.active = volume_in_pupil > config.active_threshold * volume_in_pupil.max()
        self.n_actuators = int(self.active.sum())

    def grid(self, commands: np.ndarray) -> np.ndarray:
        """Scatter active-actuator commands ``(..., n_actuators)`` onto the full grid."""
        n = self.config.actuators_across
        grid = np.zeros(commands.shape[:-1] + (n, n), dtype=commands.dtype)
        grid[..., self.active] = commands
        return grid

    def surface_from_grid(self, grid: np.ndarray) -> np.ndarray:
        """OPD map ``(..., n_pupil, n_pupil)`` of a full ``(..., n, n)`` command grid."""
        return self.gy @ grid @ self.gx.T

    def surface(self, commands: np.ndarray) -> np.ndarray:
        """OPD map [m] of active-actuator commands ``(..., n_actuators)`` [m]."""
        return self.surface_from_grid(self.grid(commands))

    def neighbourhood(self, radius: float) -> np.ndarray:
        """``(n_actuators, n_actuators)`` bool: active actuators at most ``radius`` pitches
        apart on the grid (0: each actuator alone; 1.5: itself and its 8 neighbours)."""
        rows, cols = np.nonzero(self.active)
        distance = np.hypot(rows[:, None] - rows[None, :], cols[:, None] - cols[None, :])
        return distance <= radius + 1e-9

    def influence_functions(self) -> np.ndarray:
        """``(n_actuators, n_pupil, n_pupil)`` unit influence maps of the active actuators."""
        rows, cols = np.nonzero(self.active)
        return self.gy[:, rows].T[:, :, None] * self.gx[:, cols].T[:, None, :]


def clamp_to_stroke(command: np.ndarray, max_stroke: float) -> np.ndarray:
    """The DM state a command reaches: each actuator held within ``+-max_stroke`` [m]."""
    return np.clip(command, -max_stroke, max_stroke)


# Influence below this is set to zero (Asterix cuts at 1e-4): the far Gaussian tails
# are physically meaningless and, in single precision, underflow into denormal numbers
# that make every matrix product ten times slower.
_INFLUENCE_CUTOFF = 1e-7


def _gaussian(offset: np.ndarray, sigma: float) -> np.ndarray:
    profile = np.exp(-(offset**2) / (2 * sigma**2))
    profile[profile < _INFLUENCE_CUTOFF] = 0.0
    return profile
