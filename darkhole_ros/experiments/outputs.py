"""Reading results and writing FITS frames (paths and JSON: :mod:`darkhole_ros.outputs`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from darkhole_ros.optics import Bench
from darkhole_ros.wfsc import EpisodeRecord

__all__ = ["read_results", "save_fits"]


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
