"""The driver kit: what every DM + camera driver of the topic contract (``msg_docs/README.md``)
does, without ROS, so that the simulated drivers (``bench_sim``, ``dm_sim``, ``camera_sim``,
:class:`darkhole_ros.wfsc.iefc.SimulatedDriver`) and a lab's hardware drivers import the same
code instead of copying it.

- :class:`DMChannels`: the ``correction`` and ``probe`` channels, their sum clamped to the
  stroke limit, the probe channel zeroed by a correction, the saturation report;
- :func:`later_stamp`: the DM-state stamp rule, on integer nanoseconds
  (:func:`nanoseconds`, :func:`split_nanoseconds` convert a ``(sec, nanosec)`` stamp);
- :func:`encode_step`, :func:`decode_step`: the ``wfsc/step`` record;
- :class:`StampJoin`: messages of several topics joined by the stamp of their DM state.

``darkhole_ros.nodes.contract`` turns these into and out of ROS messages.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np

from darkhole_ros.optics.dm import clamp_to_stroke

__all__ = ["CHANNELS", "IMAGE_ENCODINGS", "DMChannels", "StampJoin", "StepRecord", "actuator_names",
           "check_actuator_values", "decode_step", "encode_step", "image_to_array", "later_stamp",
           "nanoseconds", "split_nanoseconds"]

CHANNELS = ("correction", "probe")  # the DM's command channels (topics dm/correction, dm/probe)
NS_PER_S = 1_000_000_000
STEP_FIELDS = ("step", "contrast")  # a wfsc/step record's first names, then the actuators'


def nanoseconds(sec: int, nanosec: int) -> int:
    """A ``(sec, nanosec)`` stamp as integer nanoseconds."""
    return sec * NS_PER_S + nanosec


def split_nanoseconds(value: int) -> tuple[int, int]:
    """Integer nanoseconds as a ``(sec, nanosec)`` stamp."""
    return value // NS_PER_S, value % NS_PER_S


def later_stamp(requested: int, previous: int, now: int) -> int:
    """Stamp [ns] of a new DM state, owned by the DM driver.

    Parameters
    ----------
    requested : int
        The command's stamp (0 for a reset: the driver's clock).
    previous : int
        The current DM state's stamp.
    now : int
        The driver's clock.

    Returns
    -------
    int
        ``requested`` when it is later than ``previous`` and not ahead of ``now``; else the
        later of ``now`` and ``previous`` + 1. DM-state stamps are unique, increasing and never
        ahead of the driver's clock, so no command stamp can hold them up.
    """
    if previous < requested <= now:
        return requested
    return max(now, previous + 1)


def actuator_names(count: int) -> list[str]:
    """``act_00`` .. : the names of the active actuators, in command-vector order."""
    return [f"act_{index:02d}" for index in range(count)]


def check_actuator_values(values: Sequence[float], names: Sequence[str], n_actuators: int) -> np.ndarray:
    """The finite ``(n_actuators,)`` float64 values of a DM vector (``names`` empty or ``act_00..``),
    as a new array.

    Raises
    ------
    ValueError
        On a wrong length, wrong names or non-finite values.
    """
    array = np.array(values, dtype=np.float64)
    if array.shape != (n_actuators,):
        raise ValueError(f"expected {n_actuators} values (OPD per active actuator, m), got {array.size}")
    if len(names) and list(names) != actuator_names(n_actuators):
        raise ValueError("actuator names must be empty or act_00.. in order")
    if not np.all(np.isfinite(array)):
        raise ValueError("contains NaN or infinite values")
    return array


class DMChannels:
    """The DM's command channels, summed into the applied surface and clamped to the stroke limit.

    A correction command also zeroes the probe channel: probes are transient offsets
    around the current correction (the PWP sequence), so the state after a correction
    never carries a stale probe and costs one exposure, not two.

    Parameters
    ----------
    n_actuators : int
        Length of every command.
    max_stroke : float
        Largest absolute OPD of the applied surface [m].

    Attributes
    ----------
    names : list of str
        ``act_00..``: the actuator names, in command-vector order.
    values : dict
        ``{channel: (n_actuators,) requested OPD [m]}``.
    """

    def __init__(self, n_actuators: int, max_stroke: float) -> None:
        self.names, self.max_stroke = actuator_names(n_actuators), max_stroke
        self.values = {channel: np.zeros(n_actuators) for channel in CHANNELS}

    def command(self, channel: str, values: Sequence[float], names: Sequence[str] = ()) -> None:
        """Set ``channel`` (``correction`` also zeroes ``probe``).

        Raises
        ------
        ValueError
            As :func:`check_actuator_values`; the channels are then unchanged.
        """
        self.values[channel] = check_actuator_values(values, names, len(self.names))
        if channel == "correction":
            self.values["probe"] = np.zeros(len(self.names))

    def clear(self) -> None:
        """Flat DM: every channel zero."""
        for values in self.values.values():
            values[:] = 0.0

    def requested(self) -> np.ndarray:
        """The channels' sum [m], before the clamp."""
        return self.values["correction"] + self.values["probe"]

    def applied(self) -> tuple[np.ndarray, np.ndarray]:
        """Applied surface [m] and the indices of the actuators clamped to the stroke limit
        (``dm/saturation`` reports their names and :meth:`requested` values)."""
        total = self.requested()
        surface = clamp_to_stroke(total, self.max_stroke)
        return surface, np.flatnonzero(surface != total)


class StepRecord(NamedTuple):
    """A decoded ``wfsc/step`` record."""

    step: int
    contrast: float  # dark-hole mean of the science image
    surface: np.ndarray  # applied surface u_t [m]


def encode_step(step: int, contrast: float, surface: Sequence[float]) -> tuple[list[str], list[float]]:
    """Names and values of a ``wfsc/step`` record: ``step``, ``contrast``, then ``act_00..``."""
    surface = [float(value) for value in surface]
    return [*STEP_FIELDS, *actuator_names(len(surface))], [float(step), float(contrast), *surface]


def decode_step(names: Sequence[str], values: Sequence[float], n_actuators: int | None = None) -> StepRecord:
    """The fields of a ``wfsc/step`` record.

    Parameters
    ----------
    names, values : sequence
        The record's names and values.
    n_actuators : int, optional
        The actuators the record must carry (default: as many as it names).

    Raises
    ------
    ValueError
        Unless the names are ``step, contrast, act_00..`` with one finite value each and the
        step is a non-negative integer.
    """
    count = len(names) - len(STEP_FIELDS) if n_actuators is None else n_actuators
    expected = [*STEP_FIELDS, *actuator_names(max(count, 0))]
    if list(names) != expected or len(values) != len(expected):
        raise ValueError(f"not a step record: expected the names step, contrast, act_00.. ({len(expected)}) "
                         f"with one value each, got {len(names)} names ({list(names)[:3]}...) and "
                         f"{len(values)} values")
    array = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError("not a step record: contains NaN or infinite values")
    if array[0] < 0 or array[0] != math.floor(array[0]):
        raise ValueError(f"not a step record: step must be a non-negative integer, got {array[0]}")
    return StepRecord(int(array[0]), float(array[1]), array[2:])


class StampJoin:
    """Collect messages of several topics by stamp and call back once a stamp has them all.

    Topics published by different nodes reach a subscriber in no guaranteed relative
    order, so a consumer that needs e.g. the estimate *and* the step record of one DM
    state waits for both. Stamps still incomplete after ``max_pending`` newer ones are
    dropped (a lost or superseded state).

    Parameters
    ----------
    parts : iterable of str
        Names of the parts a stamp needs.
    callback : callable
        ``callback(key, {part: value})`` for each complete stamp, once.
    max_pending : int
        Incomplete stamps kept.
    """

    def __init__(self, parts: Sequence[str], callback: Callable[[Hashable, dict[str, Any]], None],
                 max_pending: int = 16) -> None:
        self._parts = frozenset(parts)
        self._callback = callback
        self._max_pending = max_pending
        self._pending: OrderedDict[Hashable, dict[str, Any]] = OrderedDict()
        self._done: OrderedDict[Hashable, None] = OrderedDict()

    def add(self, part: str, key: Hashable, value: Any) -> None:
        """Store ``value`` as ``part`` of stamp ``key``; fire when the stamp is complete."""
        if key in self._done:
            return
        entry = self._pending.setdefault(key, {})
        entry[part] = value
        if self._parts <= entry.keys():
            del self._pending[key]
            self._remember(key)
            self._callback(key, entry)
        while len(self._pending) > self._max_pending:
            self._pending.popitem(last=False)

    def _remember(self, key: Hashable) -> None:
        self._done[key] = None
        while len(self._done) > self._max_pending:
            self._done.popitem(last=False)


# encoding -> (numpy dtype, channels); 64-bit encodings are lossless for float64 data.
IMAGE_ENCODINGS: dict[str, tuple[type, int]] = {
    "32FC1": (np.float32, 1), "64FC1": (np.float64, 1), "64FC2": (np.float64, 2), "64FC4": (np.float64, 4),
    "mono8": (np.uint8, 1),
}


def image_to_array(message: Any, accepted: Iterable[str]) -> np.ndarray:
    """Float64 array of a ``sensor_msgs/Image`` (an rclpy or a rosbags message): ``(height,
    width)``, complex128 for ``64FC2``, and ``(channels, height, width)`` for ``64FC4``.

    Raises
    ------
    ValueError
        If the encoding is not in ``accepted`` or the buffer does not match the header.
    """
    accepted = tuple(accepted)
    if message.encoding not in accepted:
        raise ValueError(f"image encoding {message.encoding!r} not accepted (expected one of {accepted})")
    dtype, channels = IMAGE_ENCODINGS[message.encoding]
    row = message.width * channels * np.dtype(dtype).itemsize
    if message.is_bigendian or message.step != row or len(message.data) != row * message.height:
        raise ValueError(f"image {message.width}x{message.height} {message.encoding}: step {message.step} "
                         f"and {len(message.data)} data bytes do not match (little-endian, packed rows)")
    array = np.frombuffer(bytes(message.data), dtype=dtype).reshape(message.height, message.width, channels)
    if message.encoding == "64FC2":
        return array[..., 0] + 1j * array[..., 1]
    if channels > 1:
        return array.transpose(2, 0, 1).copy()
    return array[..., 0].astype(np.float64)
