"""What the dashboard page is sent: frames, and the geometry of the page's panels.

A frame is one WebSocket message. Small state (a step record, the node table) is a JSON
text frame ``{"kind": ..., ...}``. Arrays (the camera frame, the field estimate, the DM
surface) are binary frames, never JSON lists: a little-endian ``uint32`` header length
``n``, ``n`` bytes of JSON header (space-padded so that the data starts on a multiple of
4 bytes), then the values as little-endian float32, row-major (``[y, x]``), in the shape
the header gives. Stamps travel as text ``"<sec>.<nanosec, 9 digits>"``: the identity of a
DM state (a JavaScript number cannot hold nanoseconds since 1970), compared for equality.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from darkhole_ros.driver import actuator_names, split_nanoseconds
from darkhole_ros.optics import BenchConfig
from darkhole_ros.optics.dm import DeformableMirror
from darkhole_ros.optics.geometry import circular_aperture, dark_hole_mask

__all__ = ["Frame", "PageLayout", "array_frame", "saturated_actuators", "text_frame", "stamp_text",
           "finite_or_none", "LOG_CONTRAST_RANGE"]

# [log10 contrast] colour range of the image panels: from a dug dark hole to the bright field.
LOG_CONTRAST_RANGE = (-12.0, -2.0)


@dataclass(frozen=True)
class Frame:
    """One WebSocket message, encoded once for every page it is sent to.

    Attributes
    ----------
    kind : str
        What it carries (``image``, ``step``, ``status``, ...).
    wire : str or bytes
        The message: JSON text, or a binary frame (see the module docstring).
    """

    kind: str
    wire: str | bytes

    @property
    def binary(self) -> bool:
        """Whether the frame carries arrays (binary) rather than JSON text."""
        return isinstance(self.wire, bytes)


def text_frame(kind: str, **fields: object) -> Frame:
    """A JSON text frame ``{"kind": kind, **fields}`` (finite numbers only: NaN is not JSON)."""
    return Frame(kind, json.dumps({"kind": kind, **fields}, allow_nan=False))


def array_frame(kind: str, array: np.ndarray, **fields: object) -> Frame:
    """A binary frame of ``array`` (sent as float32) with a JSON header ``{"kind", "shape", **fields}``."""
    values = np.ascontiguousarray(array, dtype="<f4")
    header = json.dumps({"kind": kind, "shape": list(values.shape), **fields}, allow_nan=False).encode()
    header += b" " * (-(len(header) + 4) % 4)
    return Frame(kind, struct.pack("<I", len(header)) + header + values.tobytes())


def stamp_text(stamp: int) -> str:
    """``"<sec>.<nanosec>"`` of a stamp in nanoseconds: its exact identity on the page."""
    sec, nanosec = split_nanoseconds(stamp)
    return f"{sec}.{nanosec:09d}"


def finite_or_none(value: float) -> float | None:
    """``value``, or None for an infinity or NaN (an infinite SNR is noiseless: JSON has no inf)."""
    return value if math.isfinite(value) else None


def saturated_actuators(names: Sequence[str], values: Sequence[float],
                        count: int) -> tuple[list[int], list[float]]:
    """The clamped actuators of a ``dm/saturation`` message: their command indices (names ``act_00..``,
    :func:`darkhole_ros.driver.actuator_names`, of a DM of ``count`` active actuators) and their
    requested OPD [m].

    Raises
    ------
    ValueError
        For a name that is not an actuator's, or not one value per name.
    """
    index = {name: position for position, name in enumerate(actuator_names(count))}
    unknown = [name for name in names if name not in index]
    if unknown:
        raise ValueError(f"{unknown[0]!r} is not an actuator name (act_00..act_{count - 1:02d})")
    if len(names) != len(values):
        raise ValueError(f"{len(names)} names and {len(values)} values")
    return [index[name] for name in names], [float(value) for value in values]


@dataclass(frozen=True)
class PageLayout:
    """Geometry of the panels, from the bench configuration the loop runs.

    Attributes
    ----------
    size_px : int
        Detector side [px].
    sampling : float
        Detector pixels per lambda/D.
    dark_hole : ndarray
        ``(size_px, size_px)`` bool map of the dark hole, ``[y, x]``.
    active : ndarray
        ``(n, n)`` bool map of the active actuators on the DM grid, ``[y, x]``; commands
        run over its True cells in row-major order.
    max_stroke : float
        The DM's stroke limit [m].
    steps : int
        Corrections per episode (``wfsc.steps``).
    """

    size_px: int
    sampling: float
    dark_hole: np.ndarray
    active: np.ndarray
    max_stroke: float
    steps: int

    @classmethod
    def from_bench(cls, config: BenchConfig, steps: int) -> PageLayout:
        """The layout of a bench configuration (no optical model is built)."""
        n = config.pupil.diameter_px
        dm = DeformableMirror(config.dm, n, circular_aperture(n, n))
        detector = config.detector
        return cls(detector.size_px, detector.sampling,
                   dark_hole_mask(config.dark_hole, detector.size_px, detector.sampling),
                   dm.active, config.dm.max_stroke, steps)

    @property
    def n_actuators(self) -> int:
        """Number of active actuators (length of a DM command)."""
        return int(self.active.sum())

    def frame(self, mode: str, **fields: object) -> Frame:
        """The ``layout`` text frame that starts every page: ``mode`` is ``live`` or ``replay``."""
        rows, cols = np.nonzero(self.active)
        half = self.size_px / (2 * self.sampling)
        return text_frame(
            "layout", mode=mode, size=self.size_px, extent=half, outline=self.outline(),
            dark_hole=np.flatnonzero(self.dark_hole).tolist(), grid=int(self.active.shape[0]),
            actuators=[[int(r), int(c)] for r, c in zip(rows, cols, strict=True)],
            max_stroke_nm=self.max_stroke * 1e9, steps=self.steps, log_range=list(LOG_CONTRAST_RANGE),
            **fields)

    def outline(self) -> list[list[float]]:
        """The dark hole's border as segments ``[x0, y0, x1, y1]`` in lambda/D (pixel edges,
        collinear neighbours merged)."""
        padded = np.pad(self.dark_hole, 1)
        # edge e of an axis lies at (e - size/2) / sampling lambda/D; pixel k spans edges k, k + 1
        horizontal = padded[1:, 1:-1] != padded[:-1, 1:-1]  # (size + 1, size): edge row, pixel column
        vertical = (padded[1:-1, 1:] != padded[1:-1, :-1]).T  # (size + 1, size): edge column, pixel row
        scale = 1.0 / self.sampling
        centre = self.size_px / 2
        segments = []
        for edge, line in enumerate(horizontal):
            for start, end in _runs(line):
                segments.append([(start - centre) * scale, (edge - centre) * scale,
                                 (end - centre) * scale, (edge - centre) * scale])
        for edge, line in enumerate(vertical):
            for start, end in _runs(line):
                segments.append([(edge - centre) * scale, (start - centre) * scale,
                                 (edge - centre) * scale, (end - centre) * scale])
        return segments


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """``(start, end)`` of every run of True in ``flags`` (end exclusive)."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    changes = np.flatnonzero(np.diff(padded))
    return list(zip(changes[::2].tolist(), changes[1::2].tolist(), strict=True))
