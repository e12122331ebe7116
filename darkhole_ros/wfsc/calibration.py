"""Calibrating the model on the bench: the Jacobian a lab measures (issue 13).

Each actuator is poked by ``+-amplitude`` from the current DM state and the field is
estimated by pair-wise probing at both pokes; the central difference is that actuator's
column of the dark-hole Jacobian, static aberration cancelled to first order. It costs
``2 x 4`` probe exposures per actuator (496 for 62), taken on the bench itself, with its
photon noise; the probe model of those estimates is the nominal one.
"""

from __future__ import annotations

import numpy as np

from darkhole_ros.optics import Bench

from .estimation import PairwiseProbing
from .loop import estimate_at

__all__ = ["measure_jacobian", "calibration_exposures"]


def calibration_exposures(n_actuators: int, n_probe_images: int = 4) -> int:
    """Exposures :func:`measure_jacobian` takes: two pokes per actuator, probed each."""
    return 2 * n_actuators * n_probe_images


def measure_jacobian(bench: Bench, pwp: PairwiseProbing, amplitude: float,
                     command: np.ndarray | None = None) -> np.ndarray:
    """``(n_dh, n_act)`` dark-hole Jacobian [sqrt(contrast) per metre] measured on ``bench``.

    Parameters
    ----------
    bench : Bench
        The (true, aberrated) bench, at its current aberration and exposure.
    pwp : PairwiseProbing
        The estimator used for every measurement.
    amplitude : float
        Poke OPD [m] (each sign).
    command : ndarray, optional
        DM state around which to poke (flat when omitted).
    """
    if not amplitude > 0:
        raise ValueError(f"amplitude: must be > 0, got {amplitude!r}")
    command = np.zeros(bench.n_actuators) if command is None else bench.check_command(command)
    columns = []
    for actuator in range(bench.n_actuators):
        poke = np.zeros(bench.n_actuators)
        poke[actuator] = amplitude
        plus, minus = (estimate_at(bench, "pwp", pwp, signed).field[bench.dark_hole]  # invalid pixels: 0
                       for signed in (command + poke, command - poke))
        columns.append((plus - minus) / (2 * amplitude))
    return np.array(columns).T
