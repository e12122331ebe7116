"""RL configuration: typed, validated, read from ``config/rl.yaml``.

Same pattern as the bench and PWP+EFC configurations: a ROS 2 parameter file
(``/**: ros__parameters: rl: {...}``) and a ``ValueError`` naming the bad field.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from darkhole_ros.config_schema import build_section, read_parameter_file, replace_fields

__all__ = ["FORMULATIONS", "RLConfig", "load_rl_config", "rl_config_from_dict"]

FORMULATIONS = ("residual", "plain")


def _positive(value: float) -> bool:
    return value > 0.0 and math.isfinite(value)


@dataclasses.dataclass(frozen=True)
class RLConfig:
    """Environment and action conventions of the RL controller.

    Attributes
    ----------
    formulation : str
        ``residual``: increment = EFC proposal + ``kappa * max(rms(EFC), min_scale) * action``;
        ``plain``: increment = ``stroke * action`` (the paper).
    kappa : float
        Residual action scale in units of the rms of the EFC proposal.
    stroke : float
        Plain action scale per actuator [m].
    min_scale : float
        Floor of the residual action scale [m].
    episode_steps : int
        Correction steps per episode (paper: 5); the episode is truncated after them.
    divergence_factor : float
        The episode terminates early when the true dark-hole contrast exceeds this
        factor times its initial value.
    observation_clip : float
        Bound of every normalised observation entry.
    snr : float
        Photon-noise SNR of the episodes; NaN keeps the bench configuration's.
    """

    formulation: str = "residual"
    kappa: float = 2.0
    stroke: float = 1.0e-8
    min_scale: float = 1.0e-13
    episode_steps: int = 5
    divergence_factor: float = 10.0
    observation_clip: float = 100.0
    snr: float = math.nan

    def validate(self, prefix: str = "rl") -> None:
        """Raise ``ValueError`` naming the first out-of-range field."""
        checks = [
            ("formulation", self.formulation in FORMULATIONS, f"must be one of {FORMULATIONS}"),
            ("kappa", _positive(self.kappa), "must be positive and finite"),
            ("stroke", _positive(self.stroke), "must be a positive finite OPD in metres"),
            ("min_scale", _positive(self.min_scale), "must be a positive finite OPD in metres"),
            ("episode_steps", self.episode_steps >= 1, "must be >= 1"),
            ("divergence_factor", self.divergence_factor > 1.0, "must be > 1"),
            ("observation_clip", _positive(self.observation_clip), "must be positive and finite"),
            ("snr", math.isnan(self.snr) or self.snr > 0.0, "must be > 0, .inf or .nan"),
        ]
        for name, ok, message in checks:
            if not ok:
                raise ValueError(f"{prefix}.{name}: {message}, got {getattr(self, name)!r}")

    def replace(self, **changes: Any) -> RLConfig:
        """Validated copy with some fields changed."""
        return replace_fields(self, changes, "rl")


def rl_config_from_dict(data: Mapping[str, Any]) -> RLConfig:
    """Build and validate an :class:`RLConfig` from a mapping.

    Raises
    ------
    ValueError
        On an unknown field, a wrong type or an out-of-range value.
    """
    config = build_section(RLConfig, data, "rl")
    config.validate()
    return config


def load_rl_config(path: str | Path | None = None) -> RLConfig:
    """Read and validate the RL configuration from a ROS 2 parameter file.

    Parameters
    ----------
    path : str or Path, optional
        A ROS 2 parameter file with a ``rl`` section; the shipped ``config/rl.yaml`` when omitted.

    Returns
    -------
    RLConfig
    """
    return rl_config_from_dict(read_parameter_file(path, "rl"))
