"""Writing results: paths checked before any work, JSON written atomically, FITS frames."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from darkhole_ros.optics import Bench
from darkhole_ros.wfsc import EpisodeRecord

__all__ = ["check_output_file", "check_output_dir", "check_new_result", "write_json", "read_results",
           "save_fits"]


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
    """Write ``data`` to ``path`` through a temporary file: a reader never sees half a file.

    The file gets the permissions of a plain ``open`` (0644 under the usual umask 022).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w") as stream:
            json.dump(data, stream, indent=1)
        os.chmod(temporary, 0o666 & ~_umask())  # what open() gives (mkstemp makes it 0600)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def read_results(paths: Sequence[Path], required: Sequence[str]) -> list[dict]:
    """Result JSONs (``evaluate``/``run_loop`` schema), each checked for ``required`` keys.

    Raises
    ------
    ValueError
        Naming the file that is missing, not JSON, or not a result.
    """
    results = []
    for path in paths:
        try:
            result = json.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ValueError(f"{path}: no such file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path}: not a result JSON ({type(error).__name__})") from None
        missing = [key for key in required if not isinstance(result, dict) or key not in result]
        if missing:
            raise ValueError(f"{path}: not an evaluation result (no {missing[0]!r})")
        results.append(result)
    return results


def save_fits(bench: Bench, record: EpisodeRecord, path: Path) -> None:
    """Final science image, field estimate (real, imaginary, valid) and DM commands."""
    from astropy.io import fits
    final = record.final_estimate if record.final_estimate is not None else record.estimates[-1]
    primary = fits.PrimaryHDU(record.science_images[-1].astype(np.float64))
    primary.header["SEED"] = record.seed
    primary.header["ESTIMAT"] = record.estimator
    primary.header["CONTROL"] = record.controller
    primary.header["CORONA"] = bench.config.coronagraph.model
    primary.header["CONTR0"] = (float(record.contrast[0]), "initial dark-hole contrast")
    primary.header["CONTRN"] = (float(record.contrast[-1]), "final dark-hole contrast")
    primary.header["BUNIT"] = "contrast"
    hdus = [primary,
            fits.ImageHDU(final.field.real, name="EST_REAL"),
            fits.ImageHDU(final.field.imag, name="EST_IMAG"),
            fits.ImageHDU(final.valid.astype(np.uint8), name="EST_VALID"),
            fits.ImageHDU(record.commands, name="DM_CMDS"),
            fits.ImageHDU(record.science_images, name="SCIENCE")]
    hdus[4].header["BUNIT"] = "m"
    path.parent.mkdir(parents=True, exist_ok=True)
    fits.HDUList(hdus).writeto(path, overwrite=True)
