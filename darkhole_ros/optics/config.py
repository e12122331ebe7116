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
    documented,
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


@documented("bench.yaml", "bench.pupil")
@dataclasses.dataclass(frozen=True)
class PupilConfig:
    """Entrance pupil and Lyot stop."""

    diameter_px: int = 80
    lyot_stop_ratio: float = 1.0

    def validate(self, prefix: str) -> None:
        require(self.diameter_px >= 8, f"{prefix}.diameter_px", "must be >= 8", self.diameter_px)
        require(0.0 < self.lyot_stop_ratio <= 1.0, f"{prefix}.lyot_stop_ratio",
                 "must be in (0, 1]", self.lyot_stop_ratio)


@documented("bench.yaml", "bench.dm")
@dataclasses.dataclass(frozen=True)
class DMConfig:
    """Deformable mirror in the pupil plane."""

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


@documented("bench.yaml", "bench.coronagraph")
@dataclasses.dataclass(frozen=True)
class CoronagraphConfig:
    """Four-quadrant phase mask coronagraph."""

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


@documented("bench.yaml", "bench.detector")
@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """Science camera, centred between its four central pixels."""

    size_px: int = 48
    sampling: float = 3.0

    def validate(self, prefix: str) -> None:
        require(self.size_px >= 2, f"{prefix}.size_px", "must be >= 2", self.size_px)
        require(self.sampling > 0.0, f"{prefix}.sampling", "must be > 0", self.sampling)


DARK_HOLE_SHAPES = ("square", "circle")


@documented("bench.yaml", "bench.dark_hole")
@dataclasses.dataclass(frozen=True)
class DarkHoleConfig:
    """Controlled region of the detector, in lambda/D."""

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


@documented("bench.yaml", "bench.aberration")
@dataclasses.dataclass(frozen=True)
class AberrationConfig:
    """Static entrance phase screen (paper, "Training and Evaluation Setup").
    """

    rms: float = 0.1
    psd_knee: float = 4.3
    basis: str = "all"

    def validate(self, prefix: str) -> None:
        require(self.rms >= 0.0 and math.isfinite(self.rms), f"{prefix}.rms",
                 "must be finite and >= 0", self.rms)
        require(self.psd_knee > 0.0, f"{prefix}.psd_knee", "must be > 0", self.psd_knee)
        require(self.basis in ABERRATION_BASES, f"{prefix}.basis", "must be all or active", self.basis)


@documented("bench.yaml", "bench.noise")
@dataclasses.dataclass(frozen=True)
class NoiseConfig:
    """Photon noise."""

    snr: float = math.inf

    def validate(self, prefix: str) -> None:
        require(self.snr > 0.0, f"{prefix}.snr", "must be > 0 (use .inf for no noise)", self.snr)


@documented("bench.yaml", "bench.truth")
@dataclasses.dataclass(frozen=True)
class TruthConfig:
    """How the simulated bench differs from the model the controllers use (issue 13).

    Applied by :class:`Bench` only; every controller's synthetic model
    (:func:`darkhole_ros.wfsc.synthetic_model`) drops it. The defaults are a bench that
    is its model. The same 62 actuators are commanded: a misregistration moves their
    influence functions, it does not change which ones are active.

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


@documented("bench.yaml", "bench")
@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Everything that defines the simulated bench."""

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
