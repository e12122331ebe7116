"""Writing a command's outputs: paths checked before any work, JSON written atomically,
figures on the non-interactive backend. Below every core and experiment (no darkhole_ros import)."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

__all__ = ["FIGURE_SUFFIXES", "check_new_result", "check_output_dir", "check_output_file", "pyplot",
           "save_figure", "write_json", "write_text"]

FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend (figures go to files)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(figure, path: Path, dpi: int) -> None:
    """Write ``figure`` to ``path`` (folders made) and close it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi)
    pyplot().close(figure)


def _creatable_dir(path: Path, name: str, output: Path) -> None:
    """Raise (naming ``name`` and ``output``) unless ``path`` exists as a directory, or can be made,
    and files can be created in it.

    The deepest existing folder is probed by creating (and removing) a file in it: a
    permission bit says nothing for root, for ``/proc`` or for a read-only mount.
    """
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{name}: {existing} is not a directory")
    try:
        handle, probe = tempfile.mkstemp(dir=existing, prefix=".darkhole-write-check-")
    except OSError as error:
        raise ValueError(f"{name}: cannot write {output}: no file can be created in {existing} "
                         f"({error.strerror})") from None
    os.close(handle)
    os.unlink(probe)


def check_output_file(path: Path | None, name: str, suffixes: Sequence[str]) -> None:
    """Raise ``ValueError`` (naming ``name``) unless ``path`` can be written as a new file."""
    if path is None:
        return
    if path.suffix.lower() not in suffixes:
        raise ValueError(f"{name}: {path} must end with one of {', '.join(suffixes)}")
    if path.is_dir():
        raise ValueError(f"{name}: {path} is a directory")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{name}: {path} is not writable")
    _creatable_dir(path.parent, name, path)


def check_output_dir(path: Path | None, name: str) -> None:
    """Raise ``ValueError`` unless ``path`` is, or can be made, a writable directory."""
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise ValueError(f"{name}: {path} exists and is not a directory")
    _creatable_dir(path, name, path)


def check_new_result(path: Path | None, name: str) -> None:
    """Raise ``ValueError`` when ``path`` exists: no command overwrites a result (JSON, bags)."""
    if path is not None and path.exists():
        raise ValueError(f"{name}: {path} exists: give a new {name} (a result is never overwritten)")


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as JSON to ``path`` whole (:func:`write_text`)."""
    write_text(path, json.dumps(data, indent=1))


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file: a reader never sees half a file.

    The file gets the permissions of a plain ``open`` (0644 under the usual umask 022).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
        os.chmod(temporary, 0o666 & ~_umask())  # what open() gives (mkstemp makes it 0600)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
