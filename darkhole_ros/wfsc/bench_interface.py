"""What the in-process loop needs of a bench, and what only a simulator can add.

:class:`BenchDevice` is a lab's DM and camera seen from the loop: reset to a flat DM, one
exposure under a DM command, the step that applies a correction, the dark hole and the
contrast of an image. :class:`~darkhole_ros.optics.Bench` implements it, and so can a
wrapper of a real camera and DM driver; :func:`darkhole_ros.wfsc.run_episode` then runs
unchanged on it.

:class:`BenchTruth` is what only a simulator knows, used for scoring and never for
control: the noiseless dark-hole contrast of a command, the true field (the ``perfect``
estimator) and the episode's aberration. On a bench without it an episode records the
measured contrast as its contrast.

iEFC drives a bench through the calls of the DM + camera driver contract instead
(:class:`darkhole_ros.wfsc.iefc.DmCamera`: reset, correct, probe, each one exposure), because
over ROS that is all a driver offers; in process :class:`darkhole_ros.wfsc.iefc.SimulatedDriver`
gives those calls on any :class:`BenchDevice`, as ``bench_sim`` does on the simulator.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from darkhole_ros.optics import BenchConfig

__all__ = ["BenchDevice", "BenchTruth"]


@runtime_checkable
class BenchDevice(Protocol):
    """A bench as the loop drives it (module docstring).

    Attributes
    ----------
    config : BenchConfig
        The configuration the controllers' model is built from (optics, DM geometry,
        ``dm.max_stroke``, dark hole).
    n_actuators : int
        Commanded actuators.
    dark_hole : ndarray
        ``(m, m)`` bool dark-hole pixels of the camera frame.
    """

    config: BenchConfig
    n_actuators: int
    dark_hole: np.ndarray

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: flat DM (a simulator also draws the aberration of ``seed``)."""

    def image(self, command: np.ndarray) -> np.ndarray:
        """One exposure ``(m, m)`` [contrast] with the DM at ``command`` [m]."""

    def step(self, command: np.ndarray) -> None:
        """A correction step has set the DM to ``command`` (exposure time, drift)."""

    def contrast(self, image: np.ndarray) -> float | np.ndarray:
        """Dark-hole mean contrast of an image (or of a stack of them)."""


@runtime_checkable
class BenchTruth(Protocol):
    """What only a simulated bench knows (module docstring)."""

    entrance_phase: np.ndarray

    def noiseless_contrast(self, command: np.ndarray) -> float:
        """Noiseless dark-hole mean contrast at ``command``."""

    def field(self, command: np.ndarray) -> np.ndarray:
        """True complex focal-plane field ``(m, m)`` [sqrt(contrast)] at ``command``."""
