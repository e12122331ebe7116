"""PWP + EFC configuration: typed, validated, read from ``config/wfsc.yaml``.

Same pattern as :mod:`darkhole_ros.optics.config`: the YAML file is a ROS 2 parameter
file (``/**: ros__parameters: wfsc: {...}``), every field is SI, and a bad value raises
a ``ValueError`` whose message starts with the dotted name of the field.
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

__all__ = ["PwpConfig", "EfcConfig", "IefcConfig", "AdaptiveConfig", "WfscConfig", "load_wfsc_config",
           "wfsc_config_from_dict",
           "PROBE_MODELS", "REGULARISATIONS"]

PROBE_MODELS = ("flat", "relinearised")
REGULARISATIONS = ("tikhonov", "truncation")


@documented("wfsc.yaml", "wfsc.pwp")
@dataclasses.dataclass(frozen=True)
class PwpConfig:
    """Pair-wise probing (paper, "PWP + EFC"; Potier et al. 2020)."""

    probe_actuators: tuple[int, ...] = (27, 35)
    probe_amplitude: float = 20e-9
    probe_model: str = "flat"
    max_condition: float = 100.0

    def validate(self, prefix: str) -> None:
        require(len(self.probe_actuators) == 2, f"{prefix}.probe_actuators",
                 "must name exactly two actuators (4 probe images)", self.probe_actuators)
        require(len(set(self.probe_actuators)) == len(self.probe_actuators),
                 f"{prefix}.probe_actuators", "must be distinct (a repeated probe is singular)",
                 self.probe_actuators)
        require(all(a >= 0 for a in self.probe_actuators), f"{prefix}.probe_actuators",
                 "must be non-negative actuator indices", self.probe_actuators)
        require(0.0 < self.probe_amplitude < 1e-6 and math.isfinite(self.probe_amplitude),
                 f"{prefix}.probe_amplitude", "must be a positive OPD below 1 micron, in metres",
                 self.probe_amplitude)
        require(self.probe_model in PROBE_MODELS, f"{prefix}.probe_model",
                 f"must be one of {PROBE_MODELS}", self.probe_model)
        require(self.max_condition >= 1.0, f"{prefix}.max_condition", "must be >= 1",
                 self.max_condition)


@documented("wfsc.yaml", "wfsc.efc")
@dataclasses.dataclass(frozen=True)
class EfcConfig:
    """Electric field conjugation (paper, Eq. efc_correction; Groff et al. 2016)."""

    regularisation: str = "tikhonov"
    schedule: tuple[float, ...] = (-6.0,)
    gain: float = 1.0
    relinearise: bool = False

    def validate(self, prefix: str) -> None:
        require(self.regularisation in REGULARISATIONS, f"{prefix}.regularisation",
                 f"must be one of {REGULARISATIONS}", self.regularisation)
        require(len(self.schedule) >= 1 and all(math.isfinite(v) and v <= 0.0 for v in self.schedule),
                 f"{prefix}.schedule", "must be a non-empty list of finite log10 values <= 0",
                 self.schedule)
        require(0.0 < self.gain <= 2.0, f"{prefix}.gain", "must be in (0, 2]", self.gain)

    def log10_regularisation(self, step: int) -> float:
        """Schedule entry of ``step`` (the last entry repeats)."""
        return self.schedule[min(step, len(self.schedule) - 1)]


def _schedule_ok(schedule: tuple[float, ...]) -> bool:
    return len(schedule) >= 1 and all(math.isfinite(v) and v <= 0.0 for v in schedule)


@documented("wfsc.yaml", "wfsc.iefc")
@dataclasses.dataclass(frozen=True)
class IefcConfig:
    """Implicit EFC (:mod:`darkhole_ros.wfsc.iefc`; Haffert et al. 2023), on the PWP probes."""

    poke_amplitude: float = 20e-9
    calibration_rounds: int = 3
    calibration_steps: int = 5
    calibration_schedule: tuple[float, ...] = (-3.5,)
    schedule: tuple[float, ...] = (-3.0, -4.0)
    gain: float = 1.0

    def validate(self, prefix: str) -> None:
        require(0.0 < self.poke_amplitude < 1e-6, f"{prefix}.poke_amplitude",
                 "must be a positive OPD below 1 micron, in metres", self.poke_amplitude)
        require(self.calibration_rounds >= 1, f"{prefix}.calibration_rounds", "must be >= 1",
                 self.calibration_rounds)
        require(self.calibration_steps >= 1, f"{prefix}.calibration_steps", "must be >= 1",
                 self.calibration_steps)
        for name in ("calibration_schedule", "schedule"):
            require(_schedule_ok(getattr(self, name)), f"{prefix}.{name}",
                     "must be a non-empty list of finite log10 values <= 0", getattr(self, name))
        require(0.0 < self.gain <= 2.0, f"{prefix}.gain", "must be in (0, 2]", self.gain)

    def efc(self, calibration: bool = False) -> EfcConfig:
        """The regularisation of the loop (or of the calibration digs) as an :class:`EfcConfig`."""
        return EfcConfig(schedule=self.calibration_schedule if calibration else self.schedule, gain=self.gain)


@documented("wfsc.yaml", "wfsc.adaptive")
@dataclasses.dataclass(frozen=True)
class AdaptiveConfig:
    """The adaptive model (:mod:`darkhole_ros.wfsc.adaptive`): DM gains fitted online."""

    regularisation: float = 0.1

    def validate(self, prefix: str) -> None:
        require(0.0 < self.regularisation < math.inf, f"{prefix}.regularisation",
                 "must be positive and finite", self.regularisation)


@documented("wfsc.yaml", "wfsc")
@dataclasses.dataclass(frozen=True)
class WfscConfig:
    """Everything that defines the PWP + EFC loop (and the iEFC alternative)."""

    steps: int = 5
    pwp: PwpConfig = dataclasses.field(default_factory=PwpConfig)
    efc: EfcConfig = dataclasses.field(default_factory=EfcConfig)
    iefc: IefcConfig = dataclasses.field(default_factory=IefcConfig)
    adaptive: AdaptiveConfig = dataclasses.field(default_factory=AdaptiveConfig)

    def validate(self, prefix: str = "wfsc") -> None:
        require(self.steps >= 1, f"{prefix}.steps", "must be >= 1", self.steps)
        self.pwp.validate(f"{prefix}.pwp")
        self.efc.validate(f"{prefix}.efc")
        self.iefc.validate(f"{prefix}.iefc")
        self.adaptive.validate(f"{prefix}.adaptive")

    def replace(self, **changes: Any) -> WfscConfig:
        """Validated copy with dotted fields changed.

        ``config.replace(**{"pwp.probe_model": "relinearised"})``.
        """
        return replace_fields(self, changes, "wfsc")


def wfsc_config_from_dict(data: Mapping[str, Any]) -> WfscConfig:
    """Build and validate a :class:`WfscConfig` from a nested mapping.

    Raises
    ------
    ValueError
        On an unknown field, a wrong type or an out-of-range value; the message starts
        with the dotted field name (``wfsc.efc.gain: ...``).
    """
    config = build_section(WfscConfig, data, "wfsc")
    config.validate()
    return config


def load_wfsc_config(path: str | Path | Sequence[str | Path] | None = None) -> WfscConfig:
    """Read and validate the PWP + EFC configuration from ROS 2 parameter files.

    Parameters
    ----------
    path : str, Path or sequence of them, optional
        ROS 2 parameter files with a ``wfsc`` section, merged as the nodes merge them (a
        later file's value wins); the shipped ``config/wfsc.yaml`` when omitted. Together
        they hold every key of the shipped file (:func:`darkhole_ros.config_schema.require_complete`).

    Returns
    -------
    WfscConfig
    """
    data = read_parameters(path, "wfsc")
    config = build_section(WfscConfig, data, "wfsc")  # unknown keys and types first, then what is missing
    require_complete(data, path, "wfsc")
    config.validate()
    return config
