"""Declare the core configurations (``bench.*``, ``wfsc.*``) as ROS 2 parameters.

The nodes read the same parameter files as the in-process core (``--params-file
config/bench.yaml``): each field of the core's dataclass becomes one nested parameter
with a descriptor, and the values read back go through the core's own validation
(``config_from_dict``), so there is one definition of every number.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import BenchConfig, config_from_dict
from darkhole_ros.wfsc import WfscConfig, wfsc_config_from_dict

__all__ = ["declare_section", "bench_config", "wfsc_config", "declare_value"]

_INF = math.inf
# dotted name -> (description, numeric range or None); the dataclass docstrings say more.
DESCRIPTIONS: dict[str, tuple[str, tuple[float, float] | None]] = {
    "bench.wavelength": ("monochromatic wavelength [m]", (1e-8, 1e-4)),
    "bench.precision": ("propagation precision: single | double", None),
    "bench.pupil.diameter_px": ("pupil diameter [px]", (8, 8192)),
    "bench.pupil.lyot_stop_ratio": ("Lyot-stop / pupil diameter", (0.0, 1.0)),
    "bench.dm.actuators_across": ("DM actuators per side of the square grid", (2, 256)),
    "bench.dm.coupling": ("Gaussian influence function at one pitch", (0.0, 1.0)),
    "bench.dm.grid_offset_px": ("(x, y) actuator-grid registration offset [px]", None),
    "bench.dm.active_threshold": ("in-pupil influence volume / largest, for an active actuator",
                                  (0.0, 1.0)),
    "bench.dm.max_stroke": ("OPD limit per actuator [m]; bench_sim clamps to it", (0.0, 1e-5)),
    "bench.coronagraph.model": ("coronagraph: fqpm | ideal | physical", None),
    "bench.coronagraph.fqpm_sampling": ("FQPM focal-plane samples per lambda/D", (1.0, 256.0)),
    "bench.coronagraph.fqpm_field_radius": ("FQPM focal-plane half-width [lambda/D]", (0.0, 1e4)),
    "bench.detector.size_px": ("camera width and height [px]", (2, 8192)),
    "bench.detector.sampling": ("camera sampling [px per lambda/D]", (0.0, 1e3)),
    "bench.dark_hole.shape": ("dark-hole shape: square | circle", None),
    "bench.dark_hole.outer_radius": ("dark-hole outer radius [lambda/D]", (0.0, 1e4)),
    "bench.dark_hole.inner_radius": ("dark-hole inner radius [lambda/D]", (0.0, 1e4)),
    "bench.dark_hole.side": ("dark-hole side: both | left | right", None),
    "bench.aberration.rms": ("static aberration RMS over the pupil [rad]", (0.0, 100.0)),
    "bench.aberration.psd_knee": ("aberration PSD knee [FFT bins of the actuator grid]", (0.0, 1e4)),
    "bench.aberration.basis": ("aberration basis: all (paper, 8x8 IFs) | active (62 controlled IFs)", None),
    "bench.noise.snr": ("mean dark-hole photon SNR; .inf = noiseless", (0.0, _INF)),
    "wfsc.steps": ("correction steps per episode", (1, 100000)),
    "wfsc.pwp.probe_actuators": ("active-actuator index of each of the two probes", None),
    "wfsc.pwp.probe_amplitude": ("OPD of each signed probe [m]", (0.0, 1e-6)),
    "wfsc.pwp.probe_model": ("probe model: flat | relinearised", None),
    "wfsc.pwp.max_condition": ("largest trusted per-pixel probe-matrix condition number", (1.0, _INF)),
    "wfsc.efc.regularisation": ("EFC regularisation: tikhonov | truncation", None),
    "wfsc.efc.schedule": ("log10(alpha^2 / s_max^2) per step, the last repeating", None),
    "wfsc.efc.gain": ("EFC loop gain", (0.0, 2.0)),
    "wfsc.efc.relinearise": ("rebuild the Jacobian at the current DM state every step", None),
}


def _descriptor(description: str, value: Any, bounds: tuple[float, float] | None) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=description)
    if bounds is None or isinstance(value, bool):
        return descriptor
    if isinstance(value, int):
        descriptor.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=1)]
    elif isinstance(value, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                              to_value=float(bounds[1]), step=0.0)]
    return descriptor


def declare_value(node: Node, name: str, default: Any, description: str,
                  bounds: tuple[float, float] | None = None) -> Any:
    """Declare one parameter with a descriptor and return its (possibly overridden) value."""
    value = node.declare_parameter(name, default, _descriptor(description, default, bounds)).value
    return list(value) if isinstance(value, (tuple, list)) or hasattr(value, "tolist") else value


def declare_section(node: Node, prefix: str, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """Declare ``prefix.<field>...`` for every leaf of ``defaults``; return the nested values."""
    values: dict[str, Any] = {}
    for key, default in defaults.items():
        name = f"{prefix}.{key}"
        if isinstance(default, Mapping):
            values[key] = declare_section(node, name, default)
        else:
            description, bounds = DESCRIPTIONS.get(name, (name, None))
            values[key] = declare_value(node, name, default, description, bounds)
    return values


def bench_config(node: Node) -> BenchConfig:
    """Declare ``bench.*`` and build the validated bench configuration from it.

    Raises
    ------
    ValueError
        On a value the core rejects (message names the parameter).
    """
    return config_from_dict(declare_section(node, "bench", section_to_dict(BenchConfig())))


def wfsc_config(node: Node) -> WfscConfig:
    """Declare ``wfsc.*`` and build the validated PWP + EFC configuration from it."""
    return wfsc_config_from_dict(declare_section(node, "wfsc", section_to_dict(WfscConfig())))
