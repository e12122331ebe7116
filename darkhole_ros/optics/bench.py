"""The simulated bench: aberrated pupil, DM, coronagraph and camera in one object."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np

from .aberration import phase_screen, psd_coefficients
from .config import BenchConfig
from .coronagraph import make_coronagraph
from .dm import DeformableMirror
from .geometry import centred_axis, circular_aperture, dark_hole_mask, mft_matrix
from .noise import PhotonNoise
from .stacks import Workspace, left, matmul, right, rows, transmission_pairs, transmit
from .truth import DETECTOR_STREAM, DRIFT_STREAM, JITTER_STREAM, draw_truth, true_influence_functions

__all__ = ["Bench"]

_DTYPES = {"single": (np.float32, np.complex64), "double": (np.float64, np.complex128)}
_CHUNK = 64  # batch slice: the work arrays hold (n, chunk, n) fields


class Bench:
    """Coronagraphic testbed simulator (paper, "Optical simulation").

    A monochromatic wave with the static entrance phase ``entrance_phase`` reflects on
    a pupil-plane DM, crosses the coronagraph and the Lyot stop and is imaged on the
    detector. Fields are in sqrt-contrast units: the non-coronagraphic PSF (same pupil
    and Lyot stop, no mask) is 1 on axis, so ``|field|**2`` is contrast.

    Parameters
    ----------
    config : BenchConfig, optional
        Validated configuration; defaults reproduce the paper.

    Attributes
    ----------
    pupil, lyot_stop : ndarray
        ``(n, n)`` transmissions on the pupil grid.
    dark_hole : ndarray
        ``(m, m)`` bool map of the controlled detector pixels.
    dm : DeformableMirror
    n_actuators : int
        Number of active actuators (62 by default); commands are their OPD [m].
    """

    def __init__(self, config: BenchConfig | None = None) -> None:
        self.config = config = config if config is not None else BenchConfig()
        config.validate()
        self._real, self._complex = _DTYPES[config.precision]
        n = config.pupil.diameter_px
        self.pupil = circular_aperture(n, n)
        self.lyot_stop = circular_aperture(n, n * config.pupil.lyot_stop_ratio)
        self.dm = DeformableMirror(config.dm, n, self.pupil)
        self.n_actuators = self.dm.n_actuators
        truth = config.truth
        coronagraph = config.coronagraph
        if truth.coronagraph:  # the bench's own coronagraph, not the model's
            coronagraph = dataclasses.replace(coronagraph, model=truth.coronagraph)
        self._coronagraph = make_coronagraph(coronagraph, self.pupil, self.lyot_stop, n, self._complex,
                                             truth.fqpm_phase_error)
        detector = config.detector
        focal = centred_axis(detector.size_px, detector.sampling)
        # Normalise so that the unmasked, Lyot-stopped pupil gives a field of 1 on axis.
        mft = mft_matrix(n, n, focal)
        self._mft_rows = (mft / np.sum(self.lyot_stop * self.pupil)).astype(self._complex)
        self._mft_cols = mft.T.astype(self._complex)
        self._radians_per_metre = 2.0 * np.pi / config.wavelength
        # DM OPD -> phase as the separable product rows @ grid @ cols, in working precision.
        self._phase_rows = (self._radians_per_metre * self.dm.gy).astype(self._real)
        self._phase_cols = self.dm.gx.T.astype(self._real)
        self._active_rows, self._active_cols = np.nonzero(self.dm.active)
        self._pupil_pairs = transmission_pairs(self.pupil, self._real)
        self._work = Workspace()
        self.dark_hole = dark_hole_mask(config.dark_hole, detector.size_px, detector.sampling)
        if not self.dark_hole.any():
            raise ValueError(f"bench.dark_hole: contains no detector pixel (pixel centres lie at "
                             f"odd multiples of {0.5 / detector.sampling:g} lambda/D)")
        self._set_entrance_phase(np.zeros((n, n)))
        self._noise = PhotonNoise(config.noise.snr)
        self._noise_rng = np.random.default_rng()
        self._drift_rng = self._detector_rng = self._jitter_rng = np.random.default_rng()
        self._true_phase: np.ndarray | None = None  # (n_act, n*n) true DM phase per metre
        self.truth_draw = None  # this episode's true DM (TruthDraw) when the truth moves it
        self._draw_truth(seed=None)

    # ------------------------------------------------------------------ state
    @property
    def entrance_phase(self) -> np.ndarray:
        """``(n, n)`` static entrance phase on the pupil grid [rad]."""
        return self._entrance_phase

    @entrance_phase.setter
    def entrance_phase(self, phase: np.ndarray) -> None:
        self._set_entrance_phase(self._check_phase(phase, batched=False).copy())

    def _set_entrance_phase(self, phase: np.ndarray) -> None:
        self._entrance_phase = phase
        self._entrance_real = phase.astype(self._real)

    @property
    def photons_per_contrast(self) -> float:
        """``beta * N_tel`` of the current exposure (inf when noiseless)."""
        return self._noise.photons_per_contrast

    def reset(self, seed: int | None = None, command: np.ndarray | None = None) -> None:
        """Draw a new static aberration and calibrate the exposure on its first image.

        Parameters
        ----------
        seed : int, optional
            Seeds the aberration and the photon-noise sequence; same seed, same episode.
        command : ndarray, optional
            DM state of the first image (flat when omitted), where the photon budget is
            calibrated to the requested dark-hole SNR.
        """
        rng = np.random.default_rng(seed)
        aberration = self.config.aberration
        coefficients = psd_coefficients(rng, self.config.dm.actuators_across, aberration.psd_knee)
        if aberration.basis == "active":
            coefficients = np.where(self.dm.active, coefficients, 0.0)
        self._set_entrance_phase(phase_screen(coefficients, self.dm.surface_from_grid, self.pupil,
                                              aberration.rms))
        self._noise_rng = np.random.default_rng(rng.integers(2**63))
        self._draw_truth(seed)
        self.calibrate_exposure(np.zeros(self.n_actuators) if command is None else command)

    def _draw_truth(self, seed: int | None) -> None:
        """This episode's true DM (when ``truth`` moves it) and drift stream."""
        truth = self.config.truth
        self._drift_rng, self._detector_rng, self._jitter_rng = (
            np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream,)))
            for stream in (DRIFT_STREAM, DETECTOR_STREAM, JITTER_STREAM))
        if not truth.moves_the_dm:
            return
        truth_seed = seed if truth.seed < 0 else truth.seed
        self.truth_draw = draw_truth(truth, self.config.dm.coupling, self.n_actuators, truth_seed)
        influence = true_influence_functions(self.dm, self.truth_draw, self.pupil.shape[0])
        per_metre = self._radians_per_metre * influence.reshape(self.n_actuators, -1)
        self._true_phase = per_metre.astype(self._real)

    def calibrated_model(self) -> Bench:
        """A model that knows this episode's true DM: what perfect calibration would give.

        Same optics and true DM as the bench now, no aberration, no noise; the reference a
        PWP+EFC loop reaches when its model is right (issue 13).
        """
        model = copy.copy(self)
        model._set_entrance_phase(np.zeros(self.pupil.shape))
        model._noise = PhotonNoise(math.inf)
        return model

    def step(self, command: np.ndarray) -> None:
        """One correction step to ``command`` has been applied: the aberration drifts by
        ``truth.drift_rms``, then the exposure follows the contrast (:meth:`adapt_exposure`)."""
        drift = self.config.truth.drift_rms
        if drift > 0.0:
            coefficients = psd_coefficients(self._drift_rng, self.config.dm.actuators_across,
                                            self.config.aberration.psd_knee)
            self._set_entrance_phase(self._entrance_phase + phase_screen(
                coefficients, self.dm.surface_from_grid, self.pupil, drift))
        self.adapt_exposure(command)

    def calibrate_exposure(self, command: np.ndarray) -> None:
        """Set the photon budget so that the image at ``command`` has the requested SNR."""
        self._noise = PhotonNoise(self.config.noise.snr)
        if not self._noise.enabled:  # nothing to calibrate: check the command, spare the propagation
            self._check_commands(command, batched=False)
            return
        self._noise.calibrate((np.abs(self.field(command)) ** 2)[self.dark_hole])

    def adapt_exposure(self, command: np.ndarray) -> None:
        """Follow ``N_tel(t) = N_tel(0) C(0) / C(t)`` after a correction step to ``command``.

        ``C(t)`` is the noiseless dark-hole contrast, which only a simulator knows.
        """
        if not self._noise.enabled:  # the exposure never changes: check the command, spare the propagation
            self._check_commands(command, batched=False)
            return
        self._noise.adapt(self.noiseless_contrast(command))

    def noiseless_contrast(self, command: np.ndarray) -> float:
        """Noiseless dark-hole mean contrast at ``command`` (no photon noise, float64)."""
        return self.contrast(np.abs(self.field(command)).astype(np.float64) ** 2)

    # ------------------------------------------------------------ propagation
    def pupil_field(self, commands: np.ndarray, entrance_phase: np.ndarray | None = None) -> np.ndarray:
        """Pupil-plane field ``P exp(i (phi + 2 pi OPD / lambda))``.

        Parameters
        ----------
        commands : ndarray
            ``(n_act,)`` or ``(batch, n_act)`` OPD [m].
        entrance_phase : ndarray, optional
            ``(n, n)`` or ``(batch, n, n)`` [rad]; the bench's own when omitted.

        Returns
        -------
        ndarray
            ``(n, n)`` or ``(batch, n, n)`` complex.
        """
        array = np.asarray(commands)
        commands = self._check_commands(array, batched=array.ndim == 2)
        if entrance_phase is not None:
            entrance_phase = self._check_phase(entrance_phase, batched=array.ndim == 2)
        field = self._pupil_field(commands, entrance_phase)
        return field.copy() if array.ndim == 1 else _unstack(field)

    # The private propagation works on one field (n, n) or a row-stacked batch (n, B, n)
    # (darkhole_ros.optics.stacks) and returns arrays of the bench's workspace, valid until
    # the next call: the public calls copy what they hand out.
    def _pupil_field(self, commands: np.ndarray, entrance_phase: np.ndarray | None = None) -> np.ndarray:
        """Pupil fields ``(n, n)`` or ``(n, B, n)`` of checked commands ``(n_act,)`` or ``(B, n_act)``."""
        n = self.pupil.shape[0]
        shape = (n,) + commands.shape[:-1] + (n,)
        phase = self._dm_phase(commands.astype(self._real), self._work.out("phase", shape, self._real))
        if entrance_phase is not None:
            phase += rows(_stack(entrance_phase.astype(self._real)), phase)
        else:
            phase += rows(self._entrance_real, phase)
        field = self._work.array("pupil field", shape, self._complex)
        np.cos(phase, out=field.real)
        np.sin(phase, out=field.imag)
        transmit(field, self._pupil_pairs)
        return field

    def _dm_phase(self, commands: np.ndarray, out: np.ndarray | None) -> np.ndarray:
        """DM phase [rad] of commands ``(n_act,)`` or ``(B, n_act)`` [m] as ``(n, n)`` or
        ``(n, B, n)``, in ``out`` when given or (the true DM) in a view of a work array."""
        n, batch = self.pupil.shape[0], commands.shape[:-1]
        if self._true_phase is not None:  # the true DM: influence functions off the model's grid
            flat = self._work.out("true phase", batch + self._true_phase.shape[1:], self._real)
            return _stack(matmul(commands, self._true_phase, flat).reshape(batch + self.pupil.shape))
        # The separable product rows @ grid @ cols, in working precision.
        size = self.config.dm.actuators_across
        grid = np.zeros((size,) + batch + (size,), self._real)
        grid[self._active_rows, ..., self._active_cols] = commands.T
        by_row = left(self._phase_rows, grid, self._work.out("dm rows", (n,) + batch + (size,), self._real))
        return right(by_row, self._phase_cols, out)

    def propagate(self, pupil_field: np.ndarray) -> np.ndarray:
        """Detector field ``(..., m, m)`` of pupil fields ``(..., n, n)`` (a linear map)."""
        if pupil_field.shape[-2:] != self.pupil.shape:
            raise ValueError(f"pupil_field: expected (..., {self.pupil.shape[0]}, "
                             f"{self.pupil.shape[1]}), got {pupil_field.shape}")
        fields = pupil_field.reshape((-1,) + self.pupil.shape)
        out = np.empty((len(fields),) + self.dark_hole.shape, np.result_type(self._complex, fields))
        for start in range(0, len(fields), _CHUNK):
            chunk = slice(start, start + _CHUNK)
            out[chunk] = _unstack_view(self._propagate(np.ascontiguousarray(_stack(fields[chunk]))))
        return out.reshape(pupil_field.shape[:-2] + self.dark_hole.shape)

    def _propagate(self, stack: np.ndarray) -> np.ndarray:
        """Detector fields ``(m, m)`` or ``(m, B, m)`` of pupil fields ``(n, n)`` or ``(n, B, n)``."""
        lyot = self._work.out("lyot field", stack.shape, self._complex, stack)
        return self._detector(self._coronagraph.lyot_field(stack, lyot))

    def _detector(self, lyot: np.ndarray) -> np.ndarray:
        """Detector fields ``(m, m)`` or ``(m, B, m)`` of Lyot-plane fields ``(n, n)`` or ``(n, B, n)``."""
        m = self._mft_rows.shape[0]
        by_row = left(self._mft_rows, lyot, self._work.out("detector rows", (m,) + lyot.shape[1:],
                                                           self._mft_rows, lyot))
        out = self._work.out("detector field", (m,) + lyot.shape[1:-1] + (m,), by_row)
        return right(by_row, self._mft_cols, out)

    def direct_field(self, command: np.ndarray) -> np.ndarray:
        """Non-coronagraphic detector field (mask removed, same pupil and Lyot stop).

        Its on-axis value is 1 for a flat wavefront: the contrast normalisation.
        """
        command = self._check_commands(command, batched=False)
        return self._detector(self.lyot_stop * self._pupil_field(command)).copy()

    def field(self, command: np.ndarray) -> np.ndarray:
        """Noiseless detector field [sqrt(contrast)] for one command ``(n_act,)`` [m]."""
        command = self._check_commands(command, batched=False)
        return self._propagate(self._pupil_field(command)).copy()

    def fields(self, commands: np.ndarray, entrance_phases: np.ndarray | None = None) -> np.ndarray:
        """Batched :meth:`field`.

        Parameters
        ----------
        commands : ndarray
            ``(batch, n_act)`` OPD commands [m].
        entrance_phases : ndarray, optional
            ``(n, n)`` or ``(batch, n, n)`` entrance phases [rad]; the current one if omitted.

        Returns
        -------
        ndarray
            ``(batch, m, m)`` complex fields.
        """
        commands, phases = self._check_batch(commands, entrance_phases)
        out = np.empty((len(commands),) + self.dark_hole.shape, self._complex)
        for chunk, field in self._chunks(commands, phases):
            out[chunk] = _unstack_view(field)
        return out

    def _chunks(self, commands: np.ndarray, phases: np.ndarray | None):
        """``(slice, detector fields (m, chunk, m))`` over a checked batch, ``_CHUNK`` at a time."""
        for start in range(0, len(commands), _CHUNK):
            chunk = slice(start, start + _CHUNK)
            chunk_phase = phases[chunk] if phases is not None and phases.ndim == 3 else phases
            yield chunk, self._propagate(self._pupil_field(commands[chunk], chunk_phase))

    def field_jacobian(self, command: np.ndarray, entrance_phase: np.ndarray | None = None) -> np.ndarray:
        """Exact derivative of the detector field with respect to each actuator.

        ``dE/du_k = C[i (2 pi / lambda) IF_k E_pupil(u)]`` since the coronagraph C is
        linear in the pupil field.

        Returns
        -------
        ndarray
            ``(n_act, m, m)`` complex, in sqrt(contrast) per metre of OPD.
        """
        command = self._check_commands(command, batched=False)
        phase = self._entrance_phase if entrance_phase is None else self._check_phase(
            entrance_phase, batched=False)
        pupil_field = self._pupil_field(command, phase)
        if self._true_phase is None:
            pokes = (1j * self._radians_per_metre * self.dm.influence_functions()).astype(self._complex)
        else:
            shape = (self.n_actuators,) + self.pupil.shape
            pokes = (1j * self._true_phase.reshape(shape)).astype(self._complex)
        stack = np.multiply(_stack(pokes), rows(pupil_field, pokes), order="C")
        return _unstack(self._propagate(stack))

    # ---------------------------------------------------------------- imaging
    def image(self, command: np.ndarray) -> np.ndarray:
        """Detector frame [contrast] at ``command``, with photon noise when configured.

        Frames are float32, the camera's format (``32FC1`` on ROS), so an image carried
        over a topic is bit-identical to the one the in-process loop uses.
        """
        command = self._check_commands(command, batched=False)
        phase = self._entrance_phase + self._jitter() if self.config.truth.jitter_rms > 0.0 else None
        intensity = np.empty(self.dark_hole.shape, self._intensity_dtype())
        _intensity(self._propagate(self._pupil_field(command, phase)), intensity)
        return self._detect(intensity)

    def images(self, commands: np.ndarray, entrance_phases: np.ndarray | None = None) -> np.ndarray:
        """Batched :meth:`image` (noise drawn independently for each frame)."""
        if self.config.truth.jitter_rms > 0.0:
            base = self._entrance_phase if entrance_phases is None else np.asarray(entrance_phases)
            entrance_phases = base + np.stack([self._jitter() for _ in range(len(commands))])
        commands, phases = self._check_batch(commands, entrance_phases)
        intensity = np.empty((len(commands),) + self.dark_hole.shape, self._intensity_dtype())
        for chunk, field in self._chunks(commands, phases):
            _intensity(field, _stack(intensity[chunk]))
        return self._detect(intensity)

    def _intensity_dtype(self) -> type:
        """The frames' type before detection: the working precision, float64 when noise is drawn."""
        truth = self.config.truth
        noisy = self._noise.enabled or truth.read_noise or truth.dark_current
        return np.float64 if noisy else self._real

    def _detect(self, intensity: np.ndarray) -> np.ndarray:
        """Photon noise, then the true detector's read noise and dark-current noise [contrast]."""
        image = self._noise.apply(intensity, self._noise_rng)
        truth = self.config.truth
        if truth.read_noise or truth.dark_current:
            rng = self._detector_rng
            electrons = rng.normal(0.0, truth.read_noise, image.shape) if truth.read_noise else 0.0
            if truth.dark_current:  # dark-subtracted: its Poisson noise remains
                electrons = electrons + rng.poisson(truth.dark_current, image.shape) - truth.dark_current
            image = image + electrons / self._noise.photons_per_contrast
        return image.astype(np.float32, copy=False)

    def _jitter(self) -> np.ndarray:
        """Tip-tilt phase of one exposure: ``truth.jitter_rms`` lambda/D rms per axis [rad]."""
        tilt = self._jitter_rng.normal(0.0, self.config.truth.jitter_rms, 2)
        n = self.pupil.shape[0]
        axis = (np.arange(n) - (n - 1) / 2) / self.config.pupil.diameter_px  # [D]
        return 2 * np.pi * (tilt[0] * axis[None, :] + tilt[1] * axis[:, None])

    def contrast(self, image: np.ndarray) -> float | np.ndarray:
        """Dark-hole mean of an image ``(m, m)`` or of a stack ``(..., m, m)``."""
        image = np.asarray(image)
        if image.shape[-2:] != self.dark_hole.shape:
            raise ValueError(f"image: expected (..., {self.dark_hole.shape[0]}, "
                             f"{self.dark_hole.shape[1]}), got {image.shape}")
        values = image[..., self.dark_hole].mean(axis=-1)
        return float(values) if values.ndim == 0 else values

    # ------------------------------------------------------------- validation
    def check_command(self, command: np.ndarray) -> np.ndarray:
        """``command`` as a finite float64 ``(n_actuators,)`` OPD vector [m].

        Raises
        ------
        ValueError
            On a wrong shape or non-finite values, naming ``command``.
        """
        return self._check_commands(command, batched=False)

    def _check_commands(self, commands: np.ndarray, batched: bool) -> np.ndarray:
        array = np.asarray(commands, dtype=np.float64)
        expected = "(batch, {0})" if batched else "({0},)"
        if array.ndim != (2 if batched else 1) or array.shape[-1] != self.n_actuators:
            raise ValueError(f"command: expected shape {expected.format(self.n_actuators)} "
                             f"(OPD per active actuator in metres), got {array.shape}")
        if not np.isfinite(array).all():
            raise ValueError("command: contains NaN or infinite values")
        return array

    def _check_batch(self, commands: np.ndarray, entrance_phases: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray | None]:
        """Checked ``(batch, n_act)`` commands and ``(n, n)`` or ``(batch, n, n)`` phases (or None)."""
        commands = self._check_commands(commands, batched=True)
        if entrance_phases is None:
            return commands, None
        phases = self._check_phase(entrance_phases, batched=True)
        if phases.ndim == 3 and phases.shape[0] != commands.shape[0]:
            raise ValueError(f"entrance_phases: batch of {phases.shape[0]} does not match "
                             f"{commands.shape[0]} commands")
        return commands, phases

    def _check_phase(self, phase: np.ndarray, batched: bool) -> np.ndarray:
        array = np.asarray(phase, dtype=np.float64)
        shape = self.pupil.shape
        if array.shape[-2:] != shape or array.ndim not in ((2, 3) if batched else (2,)):
            raise ValueError(f"entrance_phase: expected shape {shape} in radians, got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError("entrance_phase: contains NaN or infinite values")
        return array


def _stack(images: np.ndarray) -> np.ndarray:
    """Row-stacked view ``(n, B, n)`` of images ``(B, n, n)``; one image ``(n, n)`` as it is."""
    return images if images.ndim == 2 else images.transpose(1, 0, 2)


def _unstack_view(stack: np.ndarray) -> np.ndarray:
    """``(B, n, n)`` view of a row-stacked ``(n, B, n)`` array."""
    return stack.transpose(1, 0, 2)


def _unstack(stack: np.ndarray) -> np.ndarray:
    """C-contiguous ``(B, n, n)`` copy of a row-stacked ``(n, B, n)`` array."""
    return np.array(_unstack_view(stack), order="C")


def _intensity(field: np.ndarray, out: np.ndarray) -> None:
    """``|E|^2`` of detector fields into ``out``, laid out as ``field`` and of a type at
    least as wide as its parts.

    ``|E|`` in the field's precision, squared in ``out``'s: a float32 square rounds
    ``|E|**2`` once, as a square in double rounded to a float32 frame would.
    """
    np.abs(field, out=out)
    np.square(out, out=out)
