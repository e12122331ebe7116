"""Bench configuration: typed, validated, read from ``config/bench.yaml``.

The YAML file is also a ROS 2 parameter file (``/**: ros__parameters:``), so the
in-process core and the ROS nodes read the very same numbers. All quantities are SI
(REP-103) unless the field name says otherwise (``_px``: pixels, ``lambda/D``: angular
units of the focal plane).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from darkhole_ros.config_schema import (
    build_section,
    read_parameters,
    replace_fields,
    require,
    require_complete,
)

__all__ = [
    "PupilConfig",
    "DMConfig",
    "CoronagraphConfig",
    "TruthConfig",
    "DetectorConfig",
    "DarkHoleConfig",
    "AberrationConfig",
    "NoiseConfig",
    "BenchConfig",
    "load_config",
    "config_from_dict",
]


@dataclasses.dataclass(frozen=True)
class PupilConfig:
    """Entrance pupil and Lyot stop.

    Attributes
    ----------
    diameter_px : int
        Pupil diameter in pupil-plane pixels; the array is exactly this wide and the
        pupil is centred between the four central pixels.
    lyot_stop_ratio : float
        Lyot-stop diameter over pupil diameter. The paper is silent; 1.0 (a stop the
        size of the pupil) is the default.
    """

    diameter_px: int = 80
    lyot_stop_ratio: float = 1.0

    def validate(self, prefix: str) -> None:
        require(self.diameter_px >= 8, f"{prefix}.diameter_px", "must be >= 8", self.diameter_px)
        require(0.0 < self.lyot_stop_ratio <= 1.0, f"{prefix}.lyot_stop_ratio",
                 "must be in (0, 1]", self.lyot_stop_ratio)


@dataclasses.dataclass(frozen=True)
class DMConfig:
    """Deformable mirror in the pupil plane.

    Attributes
    ----------
    actuators_across : int
        Actuators per side of the square grid; the grid spans the pupil diameter.
    coupling : float
        Gaussian influence function value at one pitch from its actuator.
    grid_offset_px : tuple of float
        (x, y) shift of the actuator grid with respect to the pupil centre, in pupil
        pixels. A centred 8x8 grid is four-fold symmetric and can only give 60 or 64
        active actuators; the paper's 62 needs a registration offset (see docs).
    active_threshold : float
        An actuator is active when the volume of its influence function inside the
        pupil exceeds this fraction of the largest such volume.
    max_stroke : float
        Largest absolute OPD a single actuator may be commanded to [m]; drivers clamp.
    """

    actuators_across: int = 8
    coupling: float = 0.15
    grid_offset_px: tuple[float, float] = (1.0, 0.0)
    active_threshold: float = 0.03
    max_stroke: float = 1.0e-7

    def validate(self, prefix: str) -> None:
        require(self.actuators_across >= 2, f"{prefix}.actuators_across", "must be >= 2",
                 self.actuators_across)
        require(0.0 < self.coupling < 1.0, f"{prefix}.coupling", "must be in (0, 1)", self.coupling)
        require(len(self.grid_offset_px) == 2 and all(math.isfinite(v) for v in self.grid_offset_px),
                 f"{prefix}.grid_offset_px", "must be two finite numbers", self.grid_offset_px)
        require(0.0 < self.active_threshold < 1.0, f"{prefix}.active_threshold",
                 "must be in (0, 1)", self.active_threshold)
        require(self.max_stroke > 0.0 and math.isfinite(self.max_stroke), f"{prefix}.max_stroke",
                 "must be a positive finite OPD in metres", self.max_stroke)


CORONAGRAPH_MODELS = ("fqpm", "ideal", "physical")
ABERRATION_BASES = ("all", "active")


@dataclasses.dataclass(frozen=True)
class CoronagraphConfig:
    """Four-quadrant phase mask coronagraph.

    Attributes
    ----------
    model : str
        ``fqpm`` (default, the paper's simulator): the sampled FQPM and Lyot stop applied
        to the field minus its projection on the unaberrated pupil mode, so a flat
        wavefront gives exactly no light while the mask still acts on the aberrated light;
        ``ideal`` removes that projection and applies no mask at all;
        ``physical`` propagates the whole field through the sampled FQPM (its own
        diffraction residual sets a floor).
    fqpm_sampling : float
        Samples per lambda/D of the intermediate focal plane (``fqpm``, ``physical``).
    fqpm_field_radius : float
        Half-width of the intermediate focal plane in lambda/D (``fqpm``, ``physical``);
        at most half the pupil diameter in pixels, the full band of the sampled pupil
        (beyond it the sampled pupil's spectrum repeats).
    """

    model: str = "fqpm"
    fqpm_sampling: float = 32.0
    fqpm_field_radius: float = 40.0

    def validate(self, prefix: str) -> None:
        require(self.model in CORONAGRAPH_MODELS, f"{prefix}.model",
                 f"must be one of {CORONAGRAPH_MODELS}", self.model)
        require(self.fqpm_sampling >= 1.0 and math.isfinite(self.fqpm_sampling),
                 f"{prefix}.fqpm_sampling", "must be finite and >= 1", self.fqpm_sampling)
        require(self.fqpm_field_radius > 0.0, f"{prefix}.fqpm_field_radius", "must be > 0",
                 self.fqpm_field_radius)


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """Science camera: ``size_px`` square pixels at ``sampling`` pixels per lambda/D,
    centred between the four central pixels."""

    size_px: int = 48
    sampling: float = 3.0

    def validate(self, prefix: str) -> None:
        require(self.size_px >= 2, f"{prefix}.size_px", "must be >= 2", self.size_px)
        require(self.sampling > 0.0, f"{prefix}.sampling", "must be > 0", self.sampling)


DARK_HOLE_SHAPES = ("square", "circle")


@dataclasses.dataclass(frozen=True)
class DarkHoleConfig:
    """Controlled region of the detector, in lambda/D.

    ``square``: max(|x|, |y|) <= outer_radius; ``circle``: hypot(x, y) <= outer_radius.
    Pixels closer than ``inner_radius`` (same metric) are excluded. ``side`` keeps the
    whole region (``both``) or the half with x > 0 (``right``) or x < 0 (``left``).
    """

    shape: str = "square"
    outer_radius: float = 4.0
    inner_radius: float = 0.0
    side: str = "both"

    def validate(self, prefix: str) -> None:
        require(self.shape in DARK_HOLE_SHAPES, f"{prefix}.shape",
                 f"must be one of {DARK_HOLE_SHAPES}", self.shape)
        require(self.outer_radius > 0.0, f"{prefix}.outer_radius", "must be > 0", self.outer_radius)
        require(0.0 <= self.inner_radius < self.outer_radius, f"{prefix}.inner_radius",
                 "must be in [0, outer_radius)", self.inner_radius)
        require(self.side in ("both", "left", "right"), f"{prefix}.side",
                 "must be both, left or right", self.side)


@dataclasses.dataclass(frozen=True)
class AberrationConfig:
    """Static entrance phase screen (paper, "Training and Evaluation Setup").

    Attributes
    ----------
    rms : float
        Phase RMS over the pupil after piston removal [rad].
    psd_knee : float
        rho_c of PSD(rho) ~ 1 / (1 + (rho / rho_c)^2), in FFT bins of the actuator grid.
    basis : str
        Influence functions the screen is synthesised on: ``all`` (the paper's "8x8 actuator
        influence-function basis", active or not) or ``active`` (only the controlled ones).
        With ``all``, the in-pupil tails of the inactive actuators are a phase the DM cannot
        fully cancel: the loop's floor is then a median 1.4e-11 with the ``fqpm``
        coronagraph (7.9e-11 with ``ideal``); with ``active`` every aberration is in the
        DM's span and there is no such floor.
    """

    rms: float = 0.1
    psd_knee: float = 4.3
    basis: str = "all"

    def validate(self, prefix: str) -> None:
        require(self.rms >= 0.0 and math.isfinite(self.rms), f"{prefix}.rms",
                 "must be finite and >= 0", self.rms)
        require(self.psd_knee > 0.0, f"{prefix}.psd_knee", "must be > 0", self.psd_knee)
        require(self.basis in ABERRATION_BASES, f"{prefix}.basis", "must be all or active", self.basis)


@dataclasses.dataclass(frozen=True)
class NoiseConfig:
    """Photon noise. ``snr`` is the requested mean Poisson SNR over the dark hole,
    ``<sqrt(I beta N_tel)>_DH`` (paper, noise section); ``.inf`` is noiseless."""

    snr: float = math.inf

    def validate(self, prefix: str) -> None:
        require(self.snr > 0.0, f"{prefix}.snr", "must be > 0 (use .inf for no noise)", self.snr)


@dataclasses.dataclass(frozen=True)
class TruthConfig:
    """How the simulated bench differs from the model the controllers use (issue 13).

    Applied by :class:`Bench` only; every controller's synthetic model
    (:func:`darkhole_ros.wfsc.synthetic_model`) drops it. The defaults are a bench that
    is its model. The same 62 actuators are commanded: a misregistration moves their
    influence functions, it does not change which ones are active.

    Attributes
    ----------
    dm_shift_px : (float, float)
        ``(x, y)`` position of the true actuator grid minus the model's [px].
    dm_rotation_deg : float
        Rotation of the true grid about the pupil centre [deg].
    dm_magnification : float
        True actuator pitch / the model's (the influence functions scale with it).
    dm_coupling : float
        True influence at one pitch; 0 keeps the model's ``dm.coupling``.
    gain_rms : float
        RMS of the per-actuator relative gain errors (true OPD = ``(1 + e_k) u_k``).
    dead_actuators : tuple of int
        Active-actuator indices that do not move (gain 0).
    drift_rms : float
        RMS over the pupil of the aberration added after each correction step [rad]
        (same PSD as the static aberration; a random walk).
    randomise : bool
        Domain randomisation: at each reset the shift, rotation, magnification error,
        coupling error and gain errors are each multiplied by a factor drawn uniformly in
        [-1, 1] (the gain errors' rms is then uniform in [0, ``gain_rms``]).
    coronagraph : str
        The true coronagraph model (``fqpm``, ``ideal``, ``physical``); empty: the model's.
    fqpm_phase_error : float
        Error of the true mask's pi phase step [rad] (``fqpm``, ``physical``).
    read_noise : float
        Detector read noise [photo-electrons rms per pixel per exposure]; needs a finite
        ``noise.snr`` (the photon budget that converts electrons to contrast).
    dark_current : float
        Dark signal [photo-electrons per pixel per exposure], dark-subtracted: it adds its
        Poisson noise; needs a finite ``noise.snr``.
    jitter_rms : float
        Tip-tilt of each exposure [lambda/D rms per axis], drawn per image.
    seed : int
        Where the true DM (gains, geometry, randomised factors) is drawn from: -1, from each
        episode's reset seed (a new DM every episode: domain randomisation); >= 0, from this
        seed once for every episode (a lab's one bench, calibrated once). The drift, jitter
        and detector streams stay those of the episode.

    Every draw comes from the reset seed (its own streams, so the aberration and the
    photon noise of a seed do not change): the same seed gives the same perturbed bench
    to every controller.
    """

    dm_shift_px: tuple[float, float] = (0.0, 0.0)
    dm_rotation_deg: float = 0.0
    dm_magnification: float = 1.0
    dm_coupling: float = 0.0
    gain_rms: float = 0.0
    dead_actuators: tuple[int, ...] = ()
    drift_rms: float = 0.0
    randomise: bool = False
    coronagraph: str = ""
    fqpm_phase_error: float = 0.0
    read_noise: float = 0.0
    dark_current: float = 0.0
    jitter_rms: float = 0.0
    seed: int = -1

    @property
    def moves_the_dm(self) -> bool:
        """Whether the true influence functions differ from the model's."""
        return (self.dm_shift_px != (0.0, 0.0) or self.dm_rotation_deg != 0.0 or self.dm_magnification != 1.0
                or self.dm_coupling != 0.0 or self.gain_rms > 0.0 or bool(self.dead_actuators))

    def validate(self, prefix: str) -> None:
        require(all(math.isfinite(v) for v in self.dm_shift_px), f"{prefix}.dm_shift_px",
                 "must be two finite numbers [px]", self.dm_shift_px)
        require(abs(self.dm_rotation_deg) <= 45.0, f"{prefix}.dm_rotation_deg", "must be in [-45, 45]",
                 self.dm_rotation_deg)
        require(0.5 <= self.dm_magnification <= 2.0, f"{prefix}.dm_magnification", "must be in [0.5, 2]",
                 self.dm_magnification)
        require(0.0 <= self.dm_coupling < 1.0, f"{prefix}.dm_coupling",
                 "must be in (0, 1), or 0 for the model's", self.dm_coupling)
        require(0.0 <= self.gain_rms < 1.0, f"{prefix}.gain_rms", "must be in [0, 1)", self.gain_rms)
        require(all(i >= 0 for i in self.dead_actuators) and len(set(self.dead_actuators))
                == len(self.dead_actuators), f"{prefix}.dead_actuators", "must be distinct indices >= 0",
                 self.dead_actuators)
        require(0.0 <= self.drift_rms < math.inf, f"{prefix}.drift_rms", "must be finite and >= 0 [rad]",
                 self.drift_rms)
        require(self.coronagraph in ("", *CORONAGRAPH_MODELS), f"{prefix}.coronagraph",
                 f"must be empty (the model's) or one of {CORONAGRAPH_MODELS}", self.coronagraph)
        require(abs(self.fqpm_phase_error) < math.pi, f"{prefix}.fqpm_phase_error",
                 "must be in (-pi, pi) [rad]", self.fqpm_phase_error)
        require(-1 <= self.seed < 2**32, f"{prefix}.seed", "must be -1 (per episode) or a seed in "
                 "[0, 2**32)", self.seed)
        for name in ("read_noise", "dark_current", "jitter_rms"):
            value = getattr(self, name)
            require(0.0 <= value < math.inf, f"{prefix}.{name}", "must be finite and >= 0", value)


PRECISIONS = ("single", "double")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Everything that defines the simulated bench.

    Attributes
    ----------
    wavelength : float
        Monochromatic wavelength [m].
    precision : str
        Floating-point precision of the propagation: ``single`` (complex64, fast) or
        ``double`` (complex128).
    truth : TruthConfig
        How the bench differs from the controllers' model (nothing by default).
    """

    wavelength: float = 500e-9
    precision: str = "single"
    pupil: PupilConfig = dataclasses.field(default_factory=PupilConfig)
    dm: DMConfig = dataclasses.field(default_factory=DMConfig)
    coronagraph: CoronagraphConfig = dataclasses.field(default_factory=CoronagraphConfig)
    detector: DetectorConfig = dataclasses.field(default_factory=DetectorConfig)
    dark_hole: DarkHoleConfig = dataclasses.field(default_factory=DarkHoleConfig)
    aberration: AberrationConfig = dataclasses.field(default_factory=AberrationConfig)
    noise: NoiseConfig = dataclasses.field(default_factory=NoiseConfig)
    truth: TruthConfig = dataclasses.field(default_factory=TruthConfig)

    def validate(self, prefix: str = "bench") -> None:
        require(self.wavelength > 0.0 and math.isfinite(self.wavelength), f"{prefix}.wavelength",
                 "must be a positive finite length in metres", self.wavelength)
        require(self.precision in PRECISIONS, f"{prefix}.precision",
                 f"must be one of {PRECISIONS}", self.precision)
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if dataclasses.is_dataclass(value):
                value.validate(f"{prefix}.{field.name}")
        half_field = self.detector.size_px / (2 * self.detector.sampling)
        require(self.dark_hole.outer_radius <= half_field, f"{prefix}.dark_hole.outer_radius",
                 f"must be <= {half_field:g} lambda/D, half the detector's field of view",
                 self.dark_hole.outer_radius)
        require(math.isfinite(self.noise.snr) or not (self.truth.read_noise or self.truth.dark_current),
                 f"{prefix}.truth.read_noise", "detector noise needs a finite noise.snr (the photon budget)",
                 (self.truth.read_noise, self.truth.dark_current))
        band = self.pupil.diameter_px / 2
        require(self.coronagraph.fqpm_field_radius <= band, f"{prefix}.coronagraph.fqpm_field_radius",
                 f"must be <= {band:g} lambda/D, the band of a {self.pupil.diameter_px}-px pupil",
                 self.coronagraph.fqpm_field_radius)

    def nominal(self) -> BenchConfig:
        """The controllers' model of this bench: the same configuration without its truth."""
        return dataclasses.replace(self, truth=TruthConfig())

    def replace(self, **changes: Any) -> BenchConfig:
        """Validated copy with dotted fields changed.

        ``config.replace(**{"noise.snr": 30.0, "coronagraph.model": "physical"})``.
        """
        return replace_fields(self, changes, "bench")


def config_from_dict(data: Mapping[str, Any]) -> BenchConfig:
    """Build and validate a :class:`BenchConfig` from a (nested) mapping.

    Raises
    ------
    ValueError
        On an unknown field, a value of the wrong type or out of range; the message
        starts with the dotted name of the offending field.
    """
    config = build_section(BenchConfig, data, "bench")
    config.validate()
    return config


def load_config(path: str | Path | Sequence[str | Path] | None = None) -> BenchConfig:
    """Read and validate the bench configuration from YAML parameter files.

    Parameters
    ----------
    path : str, Path or sequence of them, optional
        ROS 2 parameter files with a ``bench`` section, merged as the nodes merge them (a
        later file's value wins); the shipped ``config/bench.yaml`` when omitted. Together
        they hold every key of the shipped file (:func:`darkhole_ros.config_schema.require_complete`).

    Returns
    -------
    BenchConfig
    """
    data = read_parameters(path, "bench")
    config = build_section(BenchConfig, data, "bench")  # unknown keys and types first, then what is missing
    require_complete(data, path, "bench")
    config.validate()
    return config
