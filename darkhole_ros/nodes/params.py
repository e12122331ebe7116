"""The core configurations (``bench.*``, ``wfsc.*``) as ROS 2 parameters, checked by the core.

The nodes read the same parameter files as the in-process core (``--params-file
config/bench.yaml``): each field of the core's dataclass becomes one nested parameter.
The core alone decides what is valid, so there is one definition of every rule: the
parameters are declared with dynamic typing and no ranges, and every reading goes
through ``config_from_dict`` / ``wfsc_config_from_dict``, including the overrides of a
section that the node did not declare (a misspelt key fails as in ``load_config``). A
change at run time (``ros2 param set``) is checked by :func:`guard_parameters`, which
builds the candidate configuration the same way and refuses with the core's message. Each
parameter's description is its comment in the shipped parameter file (:func:`descriptions`).

Two exceptions, where a ROS tool would otherwise mistype the value: the stroke limit
``bench.dm.max_stroke`` must be a float with a documented range (:data:`FLOAT_RANGES`,
also in its descriptor), so that ``5e-8`` (text to YAML) and ``1`` (an integer, 1 m) are
refused with a hint; ``bench.truth.dead_actuators`` is declared as an integer array
(:data:`ARRAY_TYPES`), an empty list of any type being taken as an empty integer array.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any

import yaml
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from darkhole_ros.config_schema import parameter_comments, section_to_dict, shipped_config
from darkhole_ros.optics import BenchConfig, config_from_dict
from darkhole_ros.wfsc import WfscConfig, wfsc_config_from_dict

__all__ = ["FLOAT_RANGES", "ARRAY_TYPES", "declare_section", "descriptions", "section_names",
           "section_config", "bench_config", "wfsc_config", "declare_value", "guard_parameters",
           "check_overrides", "check_parameter_files"]

# section -> (core dataclass, the core's validating constructor from a nested mapping)
SECTIONS: dict[str, tuple[type, Callable[[Mapping[str, Any]], Any]]] = {
    "bench": (BenchConfig, config_from_dict),
    "wfsc": (WfscConfig, wfsc_config_from_dict),
}


@functools.cache
def descriptions(section: str) -> dict[str, str]:
    """``{dotted name: description}`` of every parameter of ``section``: its comment, with its
    unit, in the shipped parameter file (:func:`darkhole_ros.config_schema.parameter_comments`)."""
    return parameter_comments(shipped_config(f"{section}.yaml"))


# Floats with a documented range [m]: name -> (lowest, excluded; highest, included). The stroke
# limit of an 8x8 DM: the largest OPD a MEMS DM of that size reaches is about 2 x 5.5 um of
# surface stroke, 1e-5 m (20 waves at 500 nm, far outside the small-phase regime of PWP and
# EFC); anything larger is a unit error (1 for 1 um, or an integer 1 taken as 1 m).
FLOAT_RANGES: dict[str, tuple[float, float]] = {"bench.dm.max_stroke": (0.0, 1.0e-5)}
# Arrays with a declared element type (ROS cannot infer the type of an empty list).
ARRAY_TYPES: dict[str, Parameter.Type] = {"bench.truth.dead_actuators": Parameter.Type.INTEGER_ARRAY}
_ARRAYS = frozenset({Parameter.Type.BYTE_ARRAY, Parameter.Type.BOOL_ARRAY, Parameter.Type.INTEGER_ARRAY,
                     Parameter.Type.DOUBLE_ARRAY, Parameter.Type.STRING_ARRAY})


def _plain(value: Any) -> Any:
    """A parameter value as YAML would give it (arrays as lists)."""
    return list(value) if isinstance(value, (tuple, list)) or hasattr(value, "tolist") else value


def declare_value(node: Node, name: str, default: Any, description: str, read_only: bool = False) -> Any:
    """Declare one node parameter (typed like ``default``) and return its (possibly overridden) value."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    return _plain(node.declare_parameter(name, default, descriptor).value)


def _defaults(section: str) -> dict[str, Any]:
    """``{dotted name: core default}`` of every field of ``section``."""
    def leaves(mapping: Mapping[str, Any], prefix: str) -> dict[str, Any]:
        flat: dict[str, Any] = {}
        for key, value in mapping.items():
            name = f"{prefix}.{key}"
            flat.update(leaves(value, name) if isinstance(value, Mapping) else {name: value})
        return flat

    return leaves(section_to_dict(SECTIONS[section][0]()), section)


def section_names(section: str) -> list[str]:
    """Dotted parameter names of every field of ``section`` (``bench.dm.max_stroke``, ...)."""
    return list(_defaults(section))


def declare_section(node: Node, section: str, live: Collection[str] = ()) -> None:
    """Declare ``section.<field>...`` with the core's defaults; read-only unless named in ``live``.

    Dynamically typed: the core's validation, not the descriptor, checks types and ranges,
    except for :data:`FLOAT_RANGES` (a range in the descriptor too) and :data:`ARRAY_TYPES`
    (statically typed).
    """
    for name, default in _defaults(section).items():
        descriptor = ParameterDescriptor(description=descriptions(section)[name], dynamic_typing=True,
                                         read_only=name not in live)
        if name in ARRAY_TYPES:
            _declare_array(node, name, default, descriptor)
        elif name in FLOAT_RANGES:
            _declare_ranged(node, name, default, descriptor)
        else:
            node.declare_parameter(name, default, descriptor)
    if any(name.startswith(f"{section}.") for name in ARRAY_TYPES):
        node.add_pre_set_parameters_callback(_typed_empty_arrays)


def _declare_ranged(node: Node, name: str, default: float, descriptor: ParameterDescriptor) -> None:
    """Declare a :data:`FLOAT_RANGES` parameter with its range in the descriptor.

    A start-up value outside the range (or NaN) is kept without the range, so that the
    core's check names it at configure (``configuration rejected: ...``) and it can be fixed.
    """
    low, high = FLOAT_RANGES[name]
    ranged = ParameterDescriptor(description=descriptor.description, dynamic_typing=True,
                                 read_only=descriptor.read_only,
                                 floating_point_range=[FloatingPointRange(from_value=low, to_value=high)])
    try:
        node.declare_parameter(name, default, ranged)
    except InvalidParameterValueException:
        node.declare_parameter(name, default, descriptor)


def _declare_array(node: Node, name: str, default: list, descriptor: ParameterDescriptor) -> None:
    """Declare an :data:`ARRAY_TYPES` parameter statically typed, empty unless overridden."""
    kind = ARRAY_TYPES[name]
    typed = ParameterDescriptor(description=descriptor.description)
    if node.declare_parameter(name, kind, typed).type_ == Parameter.Type.NOT_SET:
        node.set_parameters([Parameter(name, kind, list(default))])  # no override (or an untyped [])
    if descriptor.read_only:
        node.set_descriptor(name, ParameterDescriptor(description=descriptor.description, type=kind.value,
                                                      read_only=True))


def _typed_empty_arrays(parameters: list[Parameter]) -> list[Parameter]:
    """Pre-set callback: an empty array of any type (``ros2 param set ... "[]"`` sends a
    bool array) becomes the empty array of the type :data:`ARRAY_TYPES` declares."""
    return [Parameter(p.name, ARRAY_TYPES[p.name], []) if p.name in ARRAY_TYPES and p.type_ in _ARRAYS
            and len(p.value) == 0 else p for p in parameters]


def _float_error(name: str, value: Any) -> str | None:
    """Why ``value`` is not a float for the :data:`FLOAT_RANGES` parameter ``name``, or None."""
    if isinstance(value, float):
        return None
    low, high = FLOAT_RANGES[name]
    if isinstance(value, str):
        mantissa, mark, exponent = value.strip().lower().partition("e")
        hint = f"{mantissa}.0e{exponent}" if mark and "." not in mantissa else "e.g. 5.0e-8"
        return (f"{name}: must be a number in ({low:g}, {high:g}] m, got the text {value!r} "
                f"(YAML reads an exponent without a decimal point as text: write {hint})")
    return (f"{name}: must be a float in ({low:g}, {high:g}] m, got {type(value).__name__} {value!r} "
            "(write a decimal point, e.g. 5.0e-8: an integer is refused, 1 would mean 1 m)")


def _range_error(name: str, value: float) -> str | None:
    """Why ``value`` is outside the range of the :data:`FLOAT_RANGES` parameter ``name``, or None."""
    low, high = FLOAT_RANGES[name]
    if low < value <= high:
        return None
    return f"{name}: must be in ({low:g}, {high:g}] m, got {value:g}"


def _flat_values(node: Node, section: str, changes: Mapping[str, Any]) -> dict[str, Any]:
    """``{dotted name: value}`` of ``section``: declared values, then undeclared overrides
    (rclpy offers no public accessor to them), then ``changes``."""
    prefix = f"{section}."
    flat = {f"{prefix}{name}": _plain(p.value) for name, p in node.get_parameters_by_prefix(section).items()}
    flat.update({name: _plain(p.value) for name, p in node._parameter_overrides.items()
                 if name.startswith(prefix) and not node.has_parameter(name)})
    flat.update(changes)
    return flat


def _nested(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Nested ``{field: value}`` of a section's ``{dotted name: value}``."""
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        *parents, leaf = name.split(".")[1:]
        level = nested
        for key in parents:
            level = level.setdefault(key, {})
            if not isinstance(level, dict):
                raise ValueError(f"{name}: unknown configuration field")
        level[leaf] = value
    return nested


def section_config(node: Node, section: str, changes: Mapping[str, Any] | None = None) -> Any:
    """The core configuration of ``section`` from the node's parameters, with ``changes``.

    Raises
    ------
    ValueError
        On a value the core rejects, an unknown field, or a :data:`FLOAT_RANGES` value that
        is not a float in its range (the message names the parameter).
    """
    flat = _flat_values(node, section, changes or {})
    ranged = {name: flat[name] for name in FLOAT_RANGES if name in flat}
    for name, value in ranged.items():  # before the core, whose message gives no hint
        if (reason := _float_error(name, value)) is not None:
            raise ValueError(reason)
    config = SECTIONS[section][1](_nested(flat))
    for name, value in ranged.items():
        if (reason := _range_error(name, value)) is not None:
            raise ValueError(reason)
    return config


def bench_config(node: Node) -> BenchConfig:
    """The validated bench configuration of the node's ``bench.*`` parameters (see :func:`section_config`)."""
    return section_config(node, "bench")


def wfsc_config(node: Node) -> WfscConfig:
    """The validated PWP + EFC configuration of the node's ``wfsc.*`` parameters."""
    return section_config(node, "wfsc")


def _section_error(node: Node, section: str, changes: Mapping[str, Any]) -> str | None:
    """Why the core rejects ``section`` with ``changes``, or None.

    When the current values are themselves invalid (after a failed configure), a change
    is only refused for an error that names one of its own parameters, so that the
    fields can be fixed one at a time; the next configure checks the whole section.
    """
    try:
        section_config(node, section, changes)
        return None
    except ValueError as error:
        reason = str(error)
    if any(reason.startswith(f"{name}:") for name in changes):
        return reason
    try:
        section_config(node, section)
    except ValueError:
        return None
    return reason


def guard_parameters(node: Node, on_change: Callable[[set[str]], None] | None = None,
                     refuse: Callable[[set[str]], str | None] | None = None) -> None:
    """Check every change of a section parameter with the core before it is stored.

    Parameters
    ----------
    node : Node
        Node that has declared its sections (register after :func:`declare_section`).
    on_change : callable, optional
        ``on_change(names)`` after the section parameters ``names`` were stored: apply them.
    refuse : callable, optional
        ``refuse(names)``: a reason to refuse changing ``names`` in the node's current
        state (e.g. optics that need a new model), or None.
    """
    sections = [s for s in SECTIONS if node.get_parameters_by_prefix(s)]

    def check(parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: _plain(p.value) for p in parameters if p.name.split(".")[0] in sections}
        deleted = [p.name for p in parameters if p.name in changes and p.type_ == Parameter.Type.NOT_SET]
        reason = f"{deleted[0]}: cannot be deleted" if deleted else None
        for section in sections:
            if reason is None and any(name.startswith(f"{section}.") for name in changes):
                reason = _section_error(node, section, {n: v for n, v in changes.items()
                                                        if n.startswith(f"{section}.")})
        if changes and reason is None and refuse is not None:
            reason = refuse(set(changes))
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def applied(parameters: list[Parameter]) -> None:
        names = {p.name for p in parameters if p.name.split(".")[0] in sections}
        if names and on_change is not None:
            on_change(names)

    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(applied)


def check_overrides(node: Node) -> None:
    """Refuse parameter overrides that name no parameter of ``node`` (a misspelt key).

    Overrides under a section the node does not read (``bench.*`` given to the recorder
    through a ``/**`` file) belong to other nodes and are left alone.

    Raises
    ------
    ValueError
        Naming the first unknown override.
    """
    for name in sorted(node._parameter_overrides):
        head = name.split(".")[0]
        if not node.has_parameter(name) and ("." not in name or node.get_parameters_by_prefix(head)):
            if head in SECTIONS:
                raise ValueError(f"{name}: unknown configuration field")
            raise ValueError(f"{name}: not a parameter of {node.get_name()}")


def check_parameter_files(args: list[str]) -> None:
    """Refuse a ``--params-file`` that cannot be read, is not YAML, or is empty.

    rcl takes an empty file as "no parameters", and the node would silently run on its
    defaults; run without the file for that.

    Raises
    ------
    ValueError
        Naming the file.
    """
    for flag, path in zip(args, args[1:], strict=False):
        if flag != "--params-file":
            continue
        try:
            document = yaml.safe_load(Path(path).read_text())
        except OSError as error:
            raise ValueError(f"{path}: parameter file not readable ({error.strerror})") from None
        except yaml.YAMLError as error:
            raise ValueError(f"{path}: not valid YAML ({' '.join(str(error).split())})") from None
        if not document:
            raise ValueError(f"{path}: empty parameter file (give no file to run on the defaults)")
