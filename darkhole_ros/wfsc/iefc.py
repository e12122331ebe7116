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
  that calibration, and calibrates again around the dig's darkest state (``E ~ 0``; chosen
  by its science frame, as a lab sees it), as Haffert et al. calibrate in the dark hole.

Every measurement goes through the DM + camera driver contract of ``msg_docs/README.md``
(:class:`DmCamera`): a reset, a correction (the DM moves, one exposure) or a probe (an
offset on the probe channel around the correction, one exposure). :class:`SimulatedDriver`
is that contract on an in-process bench (:class:`~darkhole_ros.wfsc.bench_interface.BenchDevice`:
the simulator, or a lab's devices behind it), as ``bench_sim`` implements it, so a calibration
measured over ROS (``darkhole_ros.experiments.ros_client.RosDriver``, which works with a
hardware driver too) takes the same exposures in the same order as in process.

Exposures: a calibration round ``n_modes x 2 signs x n_probe_images`` plus the probe
intensities (``n_probe_images + 1``): 62 x 2 x 4 + 5 = 501 on this bench; each loop step
``n_probe_images`` (4) plus the science frame. :attr:`IefcCalibration.exposures` counts
every exposure the driver took, resets and digs included.
"""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path
from typing import Protocol

import numpy as np

from darkhole_ros.driver import DMChannels
from darkhole_ros.optics import BenchConfig

from .bench_interface import BenchDevice
from .config import EfcConfig, IefcConfig
from .control import control_matrix
from .loop import EpisodeRecord, episode_record, noiseless_contrast_or_none

__all__ = ["CALIBRATION_SEED", "DmCamera", "IefcCalibration", "IefcDig", "ImplicitEFC", "SimulatedDriver",
           "calibrate_iefc", "calibrate_in_dark_hole", "calibration_offsets", "image_differences", "iefc_dig",
           "require_one_bench", "run_iefc_episode"]

CALIBRATION_SEED = 2**32 - 1  # the aberration iEFC calibrates on (bench/reset's largest seed)


class DmCamera(Protocol):
    """The DM + camera driver contract (``msg_docs/README.md``) as calls: each call is one
    DM state and returns its one exposure ``(m, m)`` [contrast].

    Attributes
    ----------
    n_actuators : int
        Length of every DM vector.
    dark_hole : ndarray
        ``(m, m)`` bool, the dark-hole pixels.
    surface : ndarray
        ``(n_actuators,)`` applied correction surface [m] (probe channel excluded) of the
        current state.
    exposures : int
        Exposures taken so far.
    """

    n_actuators: int
    dark_hole: np.ndarray
    surface: np.ndarray
    exposures: int

    def reset(self, seed: int) -> np.ndarray:
        """``bench/reset``: flat DM (both channels zero), new aberration on a simulator."""

    def correct(self, command: np.ndarray) -> np.ndarray:
        """``dm/correction``: correction channel ``command`` [m], probe channel zeroed."""

    def probe(self, offset: np.ndarray) -> np.ndarray:
        """``dm/probe``: probe channel ``offset`` [m], added to the correction."""


class SimulatedDriver:
    """:class:`DmCamera` on an in-process bench
    (:class:`~darkhole_ros.wfsc.bench_interface.BenchDevice`: the simulator, or a lab's devices
    behind it), as ``bench_sim`` drives it: the channels are
    :class:`darkhole_ros.driver.DMChannels` (summed, clamped to the stroke limit), a correction
    is a bench step (drift, exposure adaptation).

    Parameters
    ----------
    bench : BenchDevice

    Attributes
    ----------
    noiseless_contrasts : list of float or None
        Noiseless dark-hole contrast of every reset and correction state, when exposed
        (:func:`~darkhole_ros.wfsc.loop.noiseless_contrast_or_none`: ``None`` on a bench without
        :class:`~darkhole_ros.wfsc.bench_interface.BenchTruth`).
    """

    def __init__(self, bench: BenchDevice) -> None:
        self.bench, self.n_actuators, self.dark_hole = bench, bench.n_actuators, bench.dark_hole
        self.channels = DMChannels(bench.n_actuators, bench.config.dm.max_stroke)
        self.surface = np.zeros(bench.n_actuators)
        self.exposures = 0
        self.noiseless_contrasts: list[float | None] = []

    def reset(self, seed: int) -> np.ndarray:
        """Flat DM, ``bench.reset(seed)``; its exposure."""
        self.bench.reset(seed=seed)
        self.channels.clear()
        return self._state()

    def correct(self, command: np.ndarray) -> np.ndarray:
        """Correction channel ``command``, probe channel zero, ``bench.step``; its exposure."""
        self.channels.command("correction", command)  # checked there, as bench_sim checks it
        return self._state(step=True)

    def probe(self, offset: np.ndarray) -> np.ndarray:
        """Probe channel ``offset`` around the correction; its exposure."""
        self.channels.command("probe", offset)
        self.exposures += 1
        return self.bench.image(self.channels.applied()[0])

    def _state(self, step: bool = False) -> np.ndarray:
        self.surface = self.channels.applied()[0]
        if step:
            self.bench.step(self.surface)
        self.noiseless_contrasts.append(noiseless_contrast_or_none(self.bench, self.surface))
        self.exposures += 1
        return self.bench.image(self.surface)


def _driver(bench: BenchDevice | DmCamera) -> DmCamera:
    return SimulatedDriver(bench) if isinstance(bench, BenchDevice) else bench


def image_differences(images: np.ndarray, dark_hole: np.ndarray) -> np.ndarray:
    """``(n_pairs * n_dh,)`` probe-difference images on the dark hole [contrast].

    ``images`` are ``(2 n_pairs, m, m)``, exposed with the probes ``+p1, -p1, +p2, -p2, ...``
    (:attr:`PairwiseProbing.probe_commands`).
    """
    frames = np.asarray(images)[:, dark_hole].astype(np.float64)
    return (frames[0::2] - frames[1::2]).ravel()


def calibration_offsets(probe_commands: np.ndarray, amplitude: float, modes: np.ndarray) -> np.ndarray:
    """``(2 n_modes n_probes + n_probes + 1, n_act)`` probe-channel offsets [m] a calibration
    round exposes, in order: for each mode ``m_j``, ``+a m_j + p_k`` for every probe, then
    ``-a m_j + p_k``; the probes alone; nothing (the state itself)."""
    probes = np.asarray(probe_commands, dtype=np.float64)
    pokes = [sign * amplitude * mode + probe for mode in modes for sign in (1.0, -1.0) for probe in probes]
    return np.array([*pokes, *probes, np.zeros(probes.shape[1])])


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
            When the file cannot be read, is no ``.npz``, lacks a field or its shapes disagree
            (one line, naming the file).
        """
        try:
            data = np.load(path)
        except OSError as error:
            raise ValueError(f"{path}: iEFC calibration not readable ({error.strerror or error})") from None
        except (ValueError, EOFError, zipfile.BadZipFile):  # a pickle, text, or a file cut short
            raise ValueError(f"{path}: not an iEFC calibration (not an .npz file)") from None
        if not isinstance(data, np.lib.npyio.NpzFile):  # a bare .npy array
            raise ValueError(f"{path}: not an iEFC calibration (not an .npz file)")
        with data:
            missing = {field.name for field in dataclasses.fields(cls)} - set(data.files)
            if missing:
                raise ValueError(f"{path}: not an iEFC calibration (missing {sorted(missing)})")
            try:
                calibration = cls(data["response"], data["modes"], data["probe_commands"],
                                  float(data["amplitude"]), data["weights"], int(data["exposures"]))
            except (ValueError, TypeError, EOFError, zipfile.BadZipFile) as error:
                raise ValueError(f"{path}: not an iEFC calibration ({error})") from None
        if calibration.response.ndim != 2 or calibration.modes.ndim != 2 or \
                calibration.response.shape[1] != calibration.modes.shape[0] or \
                calibration.probe_commands.ndim != 2 or \
                calibration.modes.shape[1] != calibration.probe_commands.shape[1] or \
                calibration.weights.shape != calibration.response.shape[:1]:
            raise ValueError(f"{path}: response, modes and probes have inconsistent shapes")
        return calibration

    def check_bench(self, probe_commands: np.ndarray, dark_hole_pixels: int, source: str) -> None:
        """Refuse a calibration measured with other probes or another dark hole.

        Parameters
        ----------
        probe_commands : ndarray
            ``(2 n_pairs, n_act)`` the probes the loop will apply (``wfsc.pwp``) [m].
        dark_hole_pixels : int
            Pixels of the loop's dark hole.
        source : str
            What to name in the message (the file).

        Raises
        ------
        ValueError
            Naming what differs.
        """
        probes = np.asarray(probe_commands)
        if self.probe_commands.shape != probes.shape or not np.array_equal(self.probe_commands, probes):
            raise ValueError(f"{source}: measured with other probes ({self.probe_commands.shape[0]} x "
                             f"{self.probe_commands.shape[1]}) than wfsc.pwp's ({probes.shape[0]} x "
                             f"{probes.shape[1]}, actuators and amplitude must agree): calibrate again")
        pairs = len(probes) // 2
        if self.response.shape[0] != pairs * dark_hole_pixels:
            raise ValueError(f"{source}: measured on a dark hole of {self.response.shape[0] // pairs} "
                             f"pixels, the bench's has {dark_hole_pixels}: calibrate again")


def calibrate_iefc(bench: BenchDevice | DmCamera, probe_commands: np.ndarray, amplitude: float,
                   modes: np.ndarray | None = None) -> IefcCalibration:
    """Measure the iEFC response around the current DM state (module docstring).

    The difference images respond to a mode through the field's change *and* through the
    probe field's change weighted by the field itself, ``4 Re(conj(E) d(dE_k)/du)``: around
    an undug state that second term is as large as the first and belongs to that state's
    aberration only. Calibrating around a dug state (``E ~ 0``) leaves the first term,
    the same for every aberration of the bench, as Haffert et al. calibrate in the dark hole.

    Parameters
    ----------
    bench : BenchDevice or DmCamera
        The driver, in the state to poke around (its aberration cancels in the central
        difference); an in-process bench (reset) is driven at flat DM.
    probe_commands : ndarray
        ``(2 n_pairs, n_act)`` probes, ``+p1, -p1, ...`` [m].
    amplitude : float
        Poke OPD of each sign [m].
    modes : ndarray, optional
        ``(n_modes, n_act)`` DM modes (default: one per actuator).
    """
    if not amplitude > 0:
        raise ValueError(f"amplitude: must be > 0 m, got {amplitude!r}")
    driver = _driver(bench)
    modes = np.eye(driver.n_actuators) if modes is None else np.asarray(modes, dtype=np.float64)
    probes = np.asarray(probe_commands, dtype=np.float64)
    before = driver.exposures
    images = np.array([driver.probe(offset) for offset in calibration_offsets(probes, amplitude, modes)])
    n_pokes = 2 * len(probes)
    differences = np.array([image_differences(images[start:start + len(probes)], driver.dark_hole)
                            for start in range(0, n_pokes * len(modes), len(probes))])
    response = (differences[0::2] - differences[1::2]).T / (2 * amplitude)
    frames = images[n_pokes * len(modes):, driver.dark_hole].astype(np.float64)
    return IefcCalibration(response, modes, probes, amplitude, _probe_weights(frames[:-1], frames[-1]),
                           exposures=driver.exposures - before)


def _probe_weights(probed: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``1 / sqrt(sum_k |dE_k|^2)`` per dark-hole pixel, repeated for each probe pair's rows, from the
    ``(2 n_pairs, n_dh)`` probe images and the ``(n_dh,)`` image of the state itself."""
    intensity = sum((plus + minus - 2.0 * centre) / 2.0 for plus, minus in zip(probed[::2], probed[1::2],
                                                                               strict=True))
    # a pixel the probes barely reach (or noise pushes negative) must not dominate
    intensity = np.maximum(intensity, 1e-3 * np.median(intensity))
    return np.tile(1.0 / np.sqrt(intensity), len(probed) // 2)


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


@dataclasses.dataclass(frozen=True)
class IefcDig:
    """What an iEFC dig measured: index ``t`` is the DM state ``u_t``.

    Attributes
    ----------
    science : ndarray
        ``(N+1, m, m)`` science frames [contrast].
    commands : ndarray
        ``(N+1, n_act)`` applied DM surfaces [m].
    increments : ndarray
        ``(N, n_act)`` increments [m].
    """

    science: np.ndarray
    commands: np.ndarray
    increments: np.ndarray


def iefc_dig(bench: BenchDevice | DmCamera, controller: ImplicitEFC, seed: int, steps: int) -> IefcDig:
    """Reset with ``seed`` and run ``steps`` iEFC corrections from a flat DM.

    Each step: the probe images around ``u_t`` (4 exposures), the increment, the correction
    to ``u_t + increment`` (its exposure is the next science frame): the calls of
    :func:`darkhole_ros.wfsc.run_episode`, in its order.

    Parameters
    ----------
    bench : BenchDevice or DmCamera
        The driver (an in-process bench is driven by a :class:`SimulatedDriver`).
    controller : ImplicitEFC
    seed : int
        The reset's seed (aberration and noise on a simulator).
    steps : int
        Corrections.
    """
    driver = _driver(bench)
    science, commands, increments = [driver.reset(seed)], [driver.surface], []
    probes = controller.calibration.probe_commands
    for step in range(steps):
        images = np.array([driver.probe(probe) for probe in probes])
        increment = controller.increment(image_differences(images, driver.dark_hole), step)
        science.append(driver.correct(commands[-1] + increment))
        commands.append(driver.surface)
        increments.append(increment)
    return IefcDig(np.array(science), np.array(commands),
                   np.array(increments).reshape(steps, driver.n_actuators))


def calibrate_in_dark_hole(bench: BenchDevice | DmCamera, probe_commands: np.ndarray, config: IefcConfig,
                           seed: int) -> IefcCalibration:
    """Calibrate at flat, then ``config.calibration_rounds - 1`` times: dig
    ``config.calibration_steps`` iEFC steps on the aberration of ``seed``, move the DM to the
    state whose science frame was darkest and calibrate again around it (module docstring).

    Parameters
    ----------
    bench : BenchDevice or DmCamera
        The driver (an in-process bench is driven by a :class:`SimulatedDriver`).
    probe_commands : ndarray
        ``(2 n_pairs, n_act)`` the loop's probes, ``+p1, -p1, ...`` [m].
    config : IefcConfig
        Poke amplitude, rounds, dig steps and their regularisation.
    seed : int
        The aberration calibrated on (:data:`CALIBRATION_SEED` in the study and ``run_loop``).

    Returns
    -------
    IefcCalibration
        The last round's, its ``exposures`` counting every exposure: resets, rounds, digs
        and the moves to their darkest states.
    """
    driver = _driver(bench)
    before = driver.exposures
    driver.reset(seed)
    calibration = calibrate_iefc(driver, probe_commands, config.poke_amplitude)
    for _ in range(config.calibration_rounds - 1):
        dug = iefc_dig(driver, ImplicitEFC(calibration, config.efc(calibration=True)), seed,
                       config.calibration_steps)
        measured = dug.science[:, driver.dark_hole].astype(np.float64).mean(axis=1)  # what a lab sees
        driver.correct(dug.commands[int(np.argmin(measured))])
        calibration = calibrate_iefc(driver, probe_commands, config.poke_amplitude)
    return dataclasses.replace(calibration, exposures=driver.exposures - before)


def run_iefc_episode(bench: BenchDevice, controller: ImplicitEFC, seed: int, steps: int) -> EpisodeRecord:
    """:func:`iefc_dig` on ``bench`` in process, with the noiseless contrast of every state
    (the measured one on a bench without :class:`~darkhole_ros.wfsc.bench_interface.BenchTruth`)."""
    driver = SimulatedDriver(bench)
    dug = iefc_dig(driver, controller, seed, steps)
    return episode_record(bench, driver.noiseless_contrasts, list(dug.science), steps, seed=seed,
                          estimator="iefc", controller="iefc", estimates=[], commands=dug.commands,
                          increments=dug.increments)


def require_one_bench(config: BenchConfig, who: str) -> None:
    """Refuse iEFC on a simulated bench whose true DM changes every episode.

    A calibration belongs to one DM; with ``bench.truth.seed`` -1 and a truth that moves
    the DM, each episode's DM is drawn anew.

    Raises
    ------
    ValueError
        Starting with ``who``.
    """
    truth = config.truth
    if (truth.moves_the_dm or truth.randomise) and truth.seed < 0:
        raise ValueError(f"{who}: calibrates one bench, but bench.truth.seed is -1 (a new true DM every "
                         "episode): give a fixed truth, bench.truth.seed >= 0")
