"""Implicit electric field conjugation (iEFC; Haffert et al. 2023, A&A 673, A28).

iEFC needs no optical model. With probe pairs ``+-p_k`` around the DM state ``u``, the
probe-difference images ``D_k(u) = I(u + p_k) - I(u - p_k) = 4 Re(conj(E(u)) dE_k)`` are
linear in the field, hence (to first order) in ``u``. Calibration measures that linear map
on the bench: each DM mode ``m_j`` is poked by ``+-a`` around a dug DM state and the central
difference
``R_j = (D(a m_j) - D(-a m_j)) / (2 a)`` is one column of the response matrix; the static
aberration cancels. The loop then drives the measured differences to zero by regularised
least squares, ``du = -gain M R^+ D(u)`` (``M``: the modes), with the EFC configuration's
Tikhonov schedule (:func:`darkhole_ros.wfsc.control.control_matrix`).

Two measured refinements (no model either):

- Whitening. Least squares on ``D`` weights each pixel by its probe intensity ``|dE_k|^2``,
  which spans two decades over the dark hole here, so weakly probed pixels converge slowly
  (step 5: 2e-10 against calibrated EFC's 1e-11). Each row is divided by the measured
  ``sqrt(sum_k |dE_k|^2)``, ``|dE_k|^2 = (I(u + p_k) + I(u - p_k) - 2 I(u)) / 2`` at the
  calibration state (one more exposure), which weights the field uniformly as PWP's
  per-pixel inverse does: 3e-11 at step 5 on the same states.
- Calibration in the dark hole. ``D`` also responds through the probe field's change,
  ``4 Re(conj(E) d(dE_k)/du)``: around an undug state that term is as large as the
  wanted one and belongs to that state's aberration, and a loop on it diverged after two
  steps at 10 % gain errors. :func:`calibrate_in_dark_hole` calibrates at flat, digs with
  that calibration, and calibrates again around the state reached (``E ~ 0``), as
  Haffert et al. calibrate in the dark hole.

Exposures: calibration ``n_modes x 2 signs x n_probe_images`` (62 x 2 x 4 = 496 on this
bench), each step ``n_probe_images`` (4) plus the science frame.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from darkhole_ros.optics import Bench

from .config import EfcConfig, IefcConfig
from .control import control_matrix
from .loop import EpisodeRecord, apply_increment, within_stroke

__all__ = ["IefcCalibration", "ImplicitEFC", "calibrate_iefc", "calibrate_in_dark_hole", "probe_differences",
           "run_iefc_episode"]


def probe_differences(bench: Bench, command: np.ndarray, probe_commands: np.ndarray) -> np.ndarray:
    """``(n_pairs * n_dh,)`` probe-difference images on the dark hole [contrast] at ``command``.

    ``probe_commands`` are ordered ``+p1, -p1, +p2, -p2, ...`` (as
    :attr:`PairwiseProbing.probe_commands`); one exposure each, stroke-limited like the DM.
    """
    images = [bench.image(within_stroke(bench, command + probe))[bench.dark_hole].astype(np.float64)
              for probe in probe_commands]
    return np.concatenate([plus - minus for plus, minus in zip(images[::2], images[1::2], strict=True)])


@dataclasses.dataclass(frozen=True)
class IefcCalibration:
    """A measured iEFC response, reusable for every episode on the same bench.

    Attributes
    ----------
    response : ndarray
        ``(n_pairs * n_dh, n_modes)`` probe-difference change per unit mode [contrast / m].
    modes : ndarray
        ``(n_modes, n_act)`` DM modes, unitless (the actuator basis by default).
    probe_commands : ndarray
        ``(2 n_pairs, n_act)`` probes [m] the response was measured with.
    amplitude : float
        Poke OPD [m] of each sign.
    weights : ndarray
        ``(n_pairs * n_dh,)`` row weights, ``1 / sqrt(sum_k |dE_k|^2)`` measured at the
        calibration state [1 / sqrt(contrast)].
    exposures : int
        Bench exposures the calibration took.
    """

    response: np.ndarray
    modes: np.ndarray
    probe_commands: np.ndarray
    amplitude: float
    weights: np.ndarray
    exposures: int

    def save(self, path: str | Path) -> None:
        """Write the calibration as ``.npz`` (what a lab keeps and reuses)."""
        np.savez(path, **{field.name: getattr(self, field.name) for field in dataclasses.fields(self)})

    @classmethod
    def load(cls, path: str | Path) -> IefcCalibration:
        """Read a calibration written by :meth:`save`.

        Raises
        ------
        ValueError
            When the file lacks a field or its shapes disagree.
        """
        with np.load(path) as data:
            missing = {field.name for field in dataclasses.fields(cls)} - set(data.files)
            if missing:
                raise ValueError(f"{path}: not an iEFC calibration (missing {sorted(missing)})")
            calibration = cls(data["response"], data["modes"], data["probe_commands"],
                              float(data["amplitude"]), data["weights"], int(data["exposures"]))
        if calibration.response.shape[1] != calibration.modes.shape[0] or \
                calibration.modes.shape[1] != calibration.probe_commands.shape[1] or \
                calibration.weights.shape != calibration.response.shape[:1]:
            raise ValueError(f"{path}: response, modes and probes have inconsistent shapes")
        return calibration


def calibrate_iefc(bench: Bench, probe_commands: np.ndarray, amplitude: float,
                   modes: np.ndarray | None = None, command: np.ndarray | None = None) -> IefcCalibration:
    """Measure the iEFC response on ``bench`` around the DM state ``command`` (module docstring).

    The difference images respond to a mode through the field's change *and* through the
    probe field's change weighted by the field itself, ``4 Re(conj(E) d(dE_k)/du)``: around
    an undug state that second term is as large as the first and belongs to that state's
    aberration only. Calibrating around a dug state (``E ~ 0``) leaves the first term,
    the same for every aberration of the bench, as Haffert et al. calibrate in the dark hole.

    Parameters
    ----------
    bench : Bench
        The bench, reset (its aberration cancels in the central difference).
    probe_commands : ndarray
        ``(2 n_pairs, n_act)`` probes, ``+p1, -p1, ...`` [m].
    amplitude : float
        Poke OPD of each sign [m].
    modes : ndarray, optional
        ``(n_modes, n_act)`` DM modes (default: one per actuator).
    command : ndarray, optional
        DM state [m] to poke around (flat when omitted).
    """
    if not amplitude > 0:
        raise ValueError(f"amplitude: must be > 0 m, got {amplitude!r}")
    modes = np.eye(bench.n_actuators) if modes is None else np.asarray(modes, dtype=np.float64)
    centre = np.zeros(bench.n_actuators) if command is None else bench.check_command(command)
    columns = [(probe_differences(bench, centre + amplitude * mode, probe_commands)
                - probe_differences(bench, centre - amplitude * mode, probe_commands)) / (2 * amplitude)
               for mode in modes]
    return IefcCalibration(np.array(columns).T, modes, np.asarray(probe_commands), amplitude,
                           _probe_weights(bench, centre, probe_commands),
                           exposures=2 * len(modes) * len(probe_commands) + len(probe_commands) + 1)


def _probe_weights(bench: Bench, command: np.ndarray, probe_commands: np.ndarray) -> np.ndarray:
    """``1 / sqrt(sum_k |dE_k|^2)`` per dark-hole pixel, repeated for each probe pair's rows."""
    def frame(offset: np.ndarray) -> np.ndarray:
        return bench.image(within_stroke(bench, command + offset))[bench.dark_hole].astype(np.float64)

    images = [frame(probe) for probe in probe_commands]
    centre = frame(np.zeros_like(command))
    intensity = sum((plus + minus - 2.0 * centre) / 2.0 for plus, minus in zip(images[::2], images[1::2],
                                                                               strict=True))
    # a pixel the probes barely reach (or noise pushes negative) must not dominate
    intensity = np.maximum(intensity, 1e-3 * np.median(intensity))
    return np.tile(1.0 / np.sqrt(intensity), len(probe_commands) // 2)


class ImplicitEFC:
    """The iEFC controller of a calibration (module docstring).

    Parameters
    ----------
    calibration : IefcCalibration
    config : EfcConfig
        Regularisation (kind and per-step schedule) and loop gain, as for EFC
        (:meth:`IefcConfig.efc`).
    """

    def __init__(self, calibration: IefcCalibration, config: EfcConfig) -> None:
        config.validate("wfsc.efc")
        self.calibration, self.config = calibration, config
        self._svd = np.linalg.svd(calibration.weights[:, None] * calibration.response, full_matrices=False)
        self._matrices: dict[float, np.ndarray] = {}

    def increment(self, differences: np.ndarray, step: int = 0) -> np.ndarray:
        """DM increment [m] that cancels the measured probe differences of step ``step``."""
        beta = self.config.log10_regularisation(step)
        if beta not in self._matrices:
            self._matrices[beta] = self.calibration.modes.T @ control_matrix(
                self._svd, self.config.regularisation, beta)
        return -self.config.gain * (self._matrices[beta] @ (self.calibration.weights * differences))


def calibrate_in_dark_hole(bench: Bench, probe_commands: np.ndarray, config: IefcConfig,
                           seed: int) -> IefcCalibration:
    """Calibrate at flat, then ``config.calibration_rounds - 1`` times: dig
    ``config.calibration_steps`` iEFC steps on the aberration of ``seed`` and calibrate again
    around the deepest state reached (module docstring). The returned calibration's
    ``exposures`` counts every round, digs included."""
    bench.reset(seed=seed)
    calibration = calibrate_iefc(bench, probe_commands, config.poke_amplitude)
    spent = calibration.exposures
    steps = config.calibration_steps
    for _ in range(config.calibration_rounds - 1):
        dug = run_iefc_episode(bench, ImplicitEFC(calibration, config.efc(calibration=True)), seed, steps)
        spent += steps * (len(probe_commands) + 1)
        calibration = calibrate_iefc(bench, probe_commands, config.poke_amplitude,
                                     command=dug.commands[int(np.argmin(dug.contrast))])
        spent += calibration.exposures
    return dataclasses.replace(calibration, exposures=spent)


def run_iefc_episode(bench: Bench, controller: ImplicitEFC, seed: int, steps: int) -> EpisodeRecord:
    """Reset ``bench`` with ``seed`` and run ``steps`` iEFC corrections from a flat DM.

    Each step: the science frame at ``u_t``, the probe differences (4 exposures), the
    increment, then ``bench.step`` (as :func:`darkhole_ros.wfsc.run_episode` does).
    """
    bench.reset(seed=seed)
    command = np.zeros(bench.n_actuators)
    commands, increments, images, contrasts = [command], [], [], []
    probes = controller.calibration.probe_commands
    for step in range(steps):
        contrasts.append(bench.noiseless_contrast(command))
        images.append(bench.image(command))
        increment = controller.increment(probe_differences(bench, command, probes), step)
        command = apply_increment(bench, command, increment)
        increments.append(increment)
        commands.append(command)
    contrasts.append(bench.noiseless_contrast(command))
    images.append(bench.image(command))
    return EpisodeRecord(
        seed=seed, estimator="iefc", controller="iefc", contrast=np.array(contrasts),
        measured_contrast=np.asarray(bench.contrast(np.array(images)), dtype=np.float64),
        science_images=np.array(images), estimates=[], commands=np.array(commands),
        increments=np.array(increments).reshape(steps, bench.n_actuators),
        entrance_phase=bench.entrance_phase.copy())
