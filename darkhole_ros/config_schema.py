"""Typed configuration sections read from ROS 2 parameter files (no ROS dependency).

Each core (optics, wfsc, rl) describes its settings as frozen dataclasses with a
``validate(prefix)`` method; this module turns the YAML mapping into those dataclasses,
checking every field's type against its annotation, so that a bad value raises a
``ValueError`` whose message starts with the dotted name of the field
(``bench.coronagraph.model: ...``). The YAML files are ROS 2 parameter files
(``/**: ros__parameters: <section>: {...}``), which the nodes load as parameters.

What a field means is written once, as its comment in the shipped file
(:func:`parameter_comments`): the ROS parameter descriptions are those comments, and so is
the numpydoc ``Attributes`` section of each configuration dataclass (:func:`documented`).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import os
import re
import sys
import textwrap
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

__all__ = ["require", "build_section", "section_to_dict", "replace_fields", "read_parameter_file",
           "read_parameters", "require_complete", "merge_parameter_files", "shipped_config",
           "parameter_comments", "attributes_section", "documented"]

Section = TypeVar("Section")


class _ParameterLoader(yaml.SafeLoader):
    """YAML as ROS 2 reads a parameter file: ``1.0e6`` and ``1e-7`` are numbers.

    PyYAML follows YAML 1.1, where an exponent needs a sign and a mantissa a dot, so
    ``1.0e6`` would be the string ``'1.0e6'``; rcl's parameter parser (strtod) reads it as
    the double 1e6, and so do we.
    """


_ParameterLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9_]+|[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)?$"
               r"|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$"),
    list("-+0123456789."))


def require(condition: bool, field: str, message: str, value: Any) -> None:
    """Raise ``ValueError("<field>: <message>, got <value>")`` unless ``condition``."""
    if not condition:
        raise ValueError(f"{field}: {message}, got {value!r}")


def _coerce(value: Any, annotation: Any, field: str) -> Any:
    """Convert a YAML value to the annotated type, or raise naming the field."""
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        return build_section(annotation, value, field)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{field}: must be a list, got {value!r}")
        items = typing.get_args(annotation)
        if len(items) == 2 and items[1] is Ellipsis:
            items = (items[0],) * len(value)
        elif len(items) != len(value):
            raise ValueError(f"{field}: must have {len(items)} entries, got {value!r}")
        return tuple(_coerce(v, item, field) for v, item in zip(value, items, strict=True))
    if annotation is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{field}: must be true or false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
            raise ValueError(f"{field}: must be an integer, got {value!r}")
        return int(value)
    if annotation is float:
        # NaN passes here (it can mean "unset"); every range check in validate() rejects it.
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{field}: must be a number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ValueError(f"{field}: must be a string, got {value!r}")
        return value
    raise TypeError(f"{field}: unsupported annotation {annotation!r}")  # programming error


def build_section(cls: type[Section], data: Any, prefix: str) -> Section:
    """Dataclass ``cls`` from a mapping; unknown keys and wrong types raise ``ValueError``.

    Missing keys take the dataclass defaults. Ranges are checked by ``validate``. A section
    with nothing under its header (YAML reads ``pupil:`` alone as ``None``) is an empty one, so
    :func:`require_complete` names the first key it lacks.
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{prefix}: must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        raise ValueError(f"{prefix}.{unknown[0]}: unknown configuration field")
    return cls(**{name: _coerce(value, hints[name], f"{prefix}.{name}") for name, value in data.items()})


def section_to_dict(config: Any) -> dict[str, Any]:
    """Nested plain-Python mapping of a section (tuples become lists), YAML-ready."""
    def plain(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    return plain(dataclasses.asdict(config))


def replace_fields(config: Section, changes: Mapping[str, Any], prefix: str) -> Section:
    """Validated copy of ``config`` with dotted fields changed (``{"noise.snr": 30.0}``)."""
    data = section_to_dict(config)
    for dotted, value in changes.items():
        node = data
        *parents, leaf = dotted.split(".")
        for name in parents:
            if not isinstance(node.get(name), dict):
                raise ValueError(f"{prefix}.{dotted}: unknown configuration field")
            node = node[name]
        if leaf not in node:
            raise ValueError(f"{prefix}.{dotted}: unknown configuration field")
        node[leaf] = value
    new = build_section(type(config), data, prefix)
    new.validate(prefix)
    return new


def shipped_config(name: str) -> Path:
    """The configuration file ``name`` (e.g. ``bench.yaml``) shipped with the package.

    Found in the source tree (a checkout or an editable install), else in the install
    prefix's ``share/darkhole_ros/config`` (``pip install .``, colcon), so commands run
    from any directory.

    Raises
    ------
    ValueError
        If no installed copy exists.
    """
    prefixes = [Path(__file__).resolve().parents[1], Path(sys.prefix) / "share" / "darkhole_ros"]
    ament_prefixes = os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
    prefixes += [Path(prefix) / "share" / "darkhole_ros" for prefix in ament_prefixes if prefix]
    for prefix in prefixes:
        if (prefix / "config" / name).is_file():
            return prefix / "config" / name
    raise ValueError(f"{name}: no shipped configuration file found (looked in {prefixes[0]}/config and "
                     f"{prefixes[1]}/config)")


_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][\w-]*):(?P<rest>.*)$")  # DarkHole-v0: too
# a parameter a file leaves out, written commented out: ``# dead_actuators: [3, 17]  # what it is``
_LEFT_OUT = re.compile(r"^(?P<indent> *)# *(?P<key>[A-Za-z_]\w*): +\S.*? +# +(?P<text>.+)$")


def parameter_comments(path: Path) -> dict[str, str]:
    """What a YAML parameter file says of each parameter: ``{dotted name: comment}``.

    In the shipped files (``config/bench.yaml``, ``config/wfsc.yaml``) a parameter's comment,
    with its unit, follows its value on its line or, for a long one, fills the comment lines
    right above it; a parameter the file leaves out (``truth.dead_actuators``) is a
    commented-out line ``# name: example  # comment``. The ROS parameter descriptors are
    these comments (:mod:`darkhole_ros.nodes.params`), and so are the ``Attributes`` of the
    configuration dataclasses (:func:`documented`).
    Names are dotted from the section down (``bench.dm.max_stroke``; ``DarkHole-v0.training.n_envs``
    in ``config/sac.yaml``); a mapping's own comment (``truth:  # ...``) names no parameter, and a
    commented-out line is not part of the comment of the key below it.
    """
    comments: dict[str, str] = {}
    parents: list[tuple[int, str]] = []  # (indentation, key) of the mappings the line is in
    above: list[str] = []

    def dotted(indent: int, key: str) -> str:
        keys = [name for level, name in parents if level < indent]
        return ".".join([*keys, key]).removeprefix("ros__parameters.")

    for line in path.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith("#"):
            left_out = _LEFT_OUT.match(line)
            if left_out:
                comments[dotted(len(left_out["indent"]), left_out["key"])] = left_out["text"].strip()
                above = []
            else:
                above.append(line.lstrip().lstrip("#").strip())
            continue
        match = _KEY_LINE.match(line)
        if match:
            indent = len(match["indent"])
            parents = [(level, name) for level, name in parents if level < indent]
            value, _, comment = match["rest"].partition(" #")
            if value.strip():
                comments[dotted(indent, match["key"])] = comment.strip() or " ".join(above)
            else:
                parents.append((indent, match["key"]))
        above = []
    return comments


def _type_name(annotation: Any) -> str:
    """A field's annotation as numpydoc writes it: ``int``, ``(float, float)``, ``tuple of int``."""
    if typing.get_origin(annotation) is tuple:
        items = typing.get_args(annotation)
        if len(items) == 2 and items[1] is Ellipsis:
            return f"tuple of {_type_name(items[0])}"
        return f"({', '.join(map(_type_name, items))})"
    return getattr(annotation, "__name__", str(annotation))


def attributes_section(cls: type, comments: Mapping[str, str], section: str, source: str | Path) -> str:
    """The numpydoc ``Attributes`` section of configuration dataclass ``cls``, from its file's comments.

    Parameters
    ----------
    cls : type
        A dataclass whose fields are the parameters ``<section>.<field>``.
    comments : Mapping
        ``{dotted name: comment}`` of the file (:func:`parameter_comments`).
    section : str
        The dotted name of ``cls``'s section in the file (``bench.truth``).
    source : str or Path
        The file, for the error message.

    Returns
    -------
    str
        One entry per field, in field order: ``name : type`` (from the annotation), then the
        comment's text, or for a nested dataclass a pointer to its class and its own section.

    Raises
    ------
    ValueError
        One line naming the first field that has no comment in the file, or the first
        commented name under ``section`` that is no field of ``cls``.
    """
    hints = typing.get_type_hints(cls)
    names = [field.name for field in dataclasses.fields(cls)]
    for name in comments:
        if name.startswith(f"{section}.") and name.removeprefix(f"{section}.").split(".")[0] not in names:
            raise ValueError(f"{name}: described in {source} but no field of {cls.__name__}")
    lines = ["Attributes", "----------"]
    for name in names:
        hint, dotted = hints[name], f"{section}.{name}"
        if dataclasses.is_dataclass(hint):
            text = f"The ``{dotted}`` parameters: see :class:`{hint.__name__}`."
        elif comments.get(dotted, "").strip():
            text = " ".join(comments[dotted].split())
        else:
            raise ValueError(f"{dotted}: no comment in {source} (a configuration field's meaning is its "
                             f"comment there: on its line, on the lines right above it, or, left out of the "
                             f"file, as '# {name}: example  # comment')")
        lines.append(f"{name} : {_type_name(hint)}")
        lines += textwrap.wrap(text, 96, initial_indent="    ", subsequent_indent="    ",
                               break_long_words=False, break_on_hyphens=False)
    return "\n".join(lines)


@functools.cache
def _shipped_comments(name: str) -> tuple[Path, dict[str, str]]:
    path = shipped_config(name)
    return path, parameter_comments(path)


# the classes :func:`documented` has decorated: ``{class: (shipped file, section)}``
DOCUMENTED: dict[type, tuple[str, str]] = {}


def documented(config_file: str, section: str) -> Callable[[type[Section]], type[Section]]:
    """Class decorator: ``cls``'s docstring gets its ``Attributes`` from ``config_file``'s comments.

    ``@documented("bench.yaml", "bench.truth")`` above ``@dataclasses.dataclass`` appends
    :func:`attributes_section` of the shipped ``config_file`` (:func:`shipped_config`) to the
    class's own docstring, at import, so ``help(TruthConfig)`` and ``TruthConfig.__doc__`` say
    what the ROS parameter descriptions say, from the same text. A field the file does not
    describe stops the import with :func:`attributes_section`'s one-line ``ValueError``: the
    shipped file is part of the package (its keys are the complete set every configuration
    needs), so a field it does not describe is a broken package, caught by the first import
    of a test or a node rather than shipped as a hole in ``help()``.
    """
    def document(cls: type[Section]) -> type[Section]:
        path, comments = _shipped_comments(config_file)
        own = inspect.cleandoc(cls.__doc__ or "").rstrip()
        if "\nAttributes\n----------" in own:
            raise TypeError(f"{cls.__name__}: its Attributes section is written from {path}, not by hand")
        cls.__doc__ = f"{own}\n\n{attributes_section(cls, comments, section, path)}\n"
        DOCUMENTED[cls] = (config_file, section)
        return cls

    return document



def _ros_parameters(path: Path) -> dict[str, Any]:
    """The ``/**: ros__parameters`` mapping of one parameter file, or ``ValueError`` naming it."""
    try:
        document = yaml.load(path.read_text(encoding="utf-8"), Loader=_ParameterLoader)
    except FileNotFoundError:
        raise ValueError(f"configuration file not found: {path}") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, expected a YAML parameter file") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file, expected a YAML parameter file") from None
    except OSError as error:
        raise ValueError(f"{path}: cannot be read ({error.strerror})") from None
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: not valid YAML ({str(error).splitlines()[0]})") from None
    try:
        parameters = document["/**"]["ros__parameters"]
    except (TypeError, KeyError):
        raise ValueError(f"{path}: expected a ROS 2 parameter file with '/**: ros__parameters:'") from None
    if not isinstance(parameters, Mapping):
        raise ValueError(f"{path}: expected a ROS 2 parameter file with '/**: ros__parameters:'")
    return dict(parameters)


def _merge(base: dict[str, Any], layer: Mapping[str, Any]) -> dict[str, Any]:
    """``layer`` over ``base``, parameter by parameter (nested mappings merged, leaves replaced)."""
    merged = dict(base)
    for name, value in layer.items():
        if isinstance(value, Mapping) and isinstance(merged.get(name), Mapping):
            merged[name] = _merge(merged[name], value)
        else:
            merged[name] = value
    return merged


def merge_parameter_files(paths: Sequence[str | Path]) -> dict[str, Any]:
    """The parameters a node started with ``--params-file`` for each of ``paths`` sees.

    As rcl does: the files are read in order and a later file's value of a parameter
    replaces an earlier one's (``bench.truth.gain_rms`` of the second file wins; the
    first file's other ``bench.*`` stay). This is the one merge every reader of the
    parameter files (run record, checks, in-process runs) goes through.
    """
    merged: dict[str, Any] = {}
    for path in paths:
        merged = _merge(merged, _ros_parameters(Path(path)))
    return merged


def first_missing(data: Mapping[str, Any], reference: Mapping[str, Any], prefix: str) -> str | None:
    """The first dotted key of ``reference`` that ``data`` lacks (mappings searched in file order;
    a section left empty, as a file cut right after its header reads, lacks all its keys)."""
    for name, value in reference.items():
        if name not in data:
            return f"{prefix}.{name}"
        inner = {} if data[name] is None else data[name]
        if isinstance(value, Mapping) and value and isinstance(inner, Mapping):
            missing = first_missing(inner, value, f"{prefix}.{name}")
            if missing is not None:
                return missing
    return None


def _sources(paths: str | Path | Sequence[str | Path] | None, section: str) -> list[Path]:
    if paths is None:
        return [shipped_config(f"{section}.yaml")]
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(path) for path in paths]


def read_parameters(paths: str | Path | Sequence[str | Path] | None, section: str) -> dict[str, Any]:
    """One section of ROS 2 parameter files merged as rcl merges them (:func:`merge_parameter_files`).

    ``None`` reads the shipped ``<section>.yaml``. The files have the shape
    ``{"/**": {"ros__parameters": {section: {...}}}}``; the wildcard node name means every
    node started with ``--params-file`` sees them. :func:`require_complete` checks the result.

    Raises
    ------
    ValueError
        Naming the file that cannot be read, or the section no file holds.
    """
    sources = _sources(paths, section)
    parameters = merge_parameter_files(sources)
    if section not in parameters:
        raise ValueError(f"{', '.join(map(str, sources))}: no '{section}' section under ros__parameters")
    return parameters[section]


def require_complete(data: Any, paths: str | Path | Sequence[str | Path] | None, section: str) -> None:
    """Raise ``ValueError`` unless ``data`` holds every key of the shipped ``<section>.yaml``.

    Keys the shipped file leaves out (the empty ``truth.dead_actuators``) stay optional. A
    file cut short at a line boundary loses its last keys, so it is refused, naming the
    first key lost, instead of running on defaults; a partial file of overrides is listed
    after a complete one (``config/bench.yaml gain.yaml``), as the nodes read them.
    """
    reference = _ros_parameters(shipped_config(f"{section}.yaml")).get(section, {})
    missing = first_missing(data, reference, section) if isinstance(data, Mapping) else None
    if missing is not None:
        raise ValueError(f"{', '.join(map(str, _sources(paths, section)))}: no '{missing}' (cut short?): a "
                         f"configuration holds every key of the shipped {section}.yaml; list a partial "
                         "file of overrides after a complete one")


def read_parameter_file(path: str | Path | None, section: str) -> dict[str, Any]:
    """One section of one complete ROS 2 parameter file (:func:`read_parameters`, then
    :func:`require_complete`)."""
    data = read_parameters(path, section)
    require_complete(data, path, section)
    return data
