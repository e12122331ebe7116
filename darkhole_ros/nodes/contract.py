"""The topic contract of ``msg_docs/README.md`` in code: names, types, QoS, conversions.

Every DM state is identified by one stamp (``header.stamp``): the surface, the exposure
taken under it and everything derived from that exposure carry the same stamp.
"""

from __future__ import annotations

import array
import math
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Header, UInt32

from darkhole_ros import roster
from darkhole_ros.driver import (
    IMAGE_ENCODINGS,
    actuator_names,
    check_actuator_values,
    decode_step,
    encode_step,
    image_to_array,
    nanoseconds,
    split_nanoseconds,
)

__all__ = [
    "COMMAND_QOS", "LATCHED_QOS", "LATCHED_READER_QOS", "STREAM_QOS", "Topic", "TOPICS", "IMAGE_ENCODINGS",
    "reader_qos",
    "actuator_names", "array_to_image", "frames_to_image", "image_to_array", "joint_state",
    "record_values", "stamp_key", "actuator_vector", "checked_image", "episode_seed", "step_message",
    "step_values", "stamp_nanoseconds", "stamp_from_nanoseconds",
]

# Commands and exposures: reliable and KEEP_ALL, every message matters to the handshake
# and to the bag. With KEEP_LAST a writer only repairs (at its next heartbeat) the samples
# still in its history: a recorder starved of CPU lost all but the last 10 probes.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Streams: one message per DM state. ``dm/surface`` is one too: a KEEP_LAST 1 writer
# replaces a state not yet delivered, so a recorder lost 340 of 2001 surfaces of a command
# burst even with a KEEP_ALL reader (its image, KEEP_ALL, was never lost).
STREAM_QOS = COMMAND_QOS
# Latched state: a late joiner (a restarted controller) gets the latest value. A deeper
# history would replay old steps to it; instead each write waits until the previous sample
# is acknowledged (``runtime.StateSender``): a KEEP_LAST 1 writer cannot repair an older one.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Subscribers of latched topics keep a deep history: a depth-1 reader would drop states
# arriving faster than its callbacks run (the publisher's depth only bounds late joiners).
LATCHED_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                                reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)

class Topic(NamedTuple):
    """One row of the topic table: message type, publisher QoS, the nodes that publish it
    (``run_loop``: the orchestrator, :class:`darkhole_ros.experiments.ros_client.LoopClient`)."""

    type: type
    qos: QoSProfile
    publishers: tuple[str, ...]


# The one table of topics (msg_docs/README.md describes it; test_contract_docs checks the two
# agree); relative names so that a namespace or remapping moves them all. The publishers are
# the roster's (darkhole_ros.roster.publishers_of).
_TYPES_AND_QOS = {
    "dm/correction": (JointState, COMMAND_QOS),
    "dm/probe": (JointState, COMMAND_QOS),
    "dm/surface": (JointState, STREAM_QOS),
    "dm/saturation": (JointState, STREAM_QOS),
    "camera/image": (Image, STREAM_QOS),
    "bench/reset": (UInt32, COMMAND_QOS),
    "bench/episode": (JointState, LATCHED_QOS),
    "wfsc/science": (Image, LATCHED_QOS),
    "wfsc/estimate": (Image, LATCHED_QOS),
    "wfsc/valid": (Image, LATCHED_QOS),
    "wfsc/conditioning": (Image, LATCHED_QOS),
    "wfsc/step": (JointState, LATCHED_QOS),
    "wfsc/probes": (Image, LATCHED_QOS),
    "efc/proposal": (JointState, LATCHED_QOS),
}
TOPICS: dict[str, Topic] = {topic: Topic(message_type, qos, roster.publishers_of(topic))
                            for topic, (message_type, qos) in _TYPES_AND_QOS.items()}

# Images whose infinite values carry meaning (the condition number outside the dark hole).
INFINITE_ALLOWED = frozenset({"wfsc/conditioning"})
def reader_qos(topic: str) -> QoSProfile:
    """Subscription QoS of a contract topic (compatible with its publisher's)."""
    qos = TOPICS[topic][1]
    return LATCHED_READER_QOS if qos is LATCHED_QOS else qos


def stamp_key(stamp: Time) -> tuple[int, int]:
    """Hashable identity of a DM state: its ``(sec, nanosec)`` stamp."""
    return (stamp.sec, stamp.nanosec)


def stamp_nanoseconds(stamp: Time) -> int:
    """A stamp as integer nanoseconds (:func:`darkhole_ros.driver.nanoseconds`)."""
    return nanoseconds(stamp.sec, stamp.nanosec)


def stamp_from_nanoseconds(value: int) -> Time:
    """The stamp of integer nanoseconds."""
    sec, nanosec = split_nanoseconds(value)
    return Time(sec=sec, nanosec=nanosec)


def joint_state(stamp: Time, names: list[str], values: Iterable[float], frame_id: str = "") -> JointState:
    """A stamped vector of named values (actuator OPD [m], or a record's fields)."""
    # the message takes an array.array('d') as is, a list element by element (24 us vs 50 here)
    vector = np.asarray(values if isinstance(values, np.ndarray) else list(values), dtype=np.float64)
    position = array.array("d", vector.tobytes())
    return JointState(header=_header(stamp, frame_id), name=names, position=position)


def record_values(message: JointState) -> dict[str, float]:
    """``{name: value}`` of a named record (``wfsc/step``, ``bench/episode``)."""
    return dict(zip(message.name, message.position, strict=False))


def array_to_image(array: np.ndarray, stamp: Time, encoding: str, frame_id: str = "camera") -> Image:
    """``sensor_msgs/Image`` of a 2-D (or 2-D x channels) array in one of :data:`IMAGE_ENCODINGS`
    (a stack of frames, ``(channels, height, width)``: :func:`frames_to_image`)."""
    dtype, channels = IMAGE_ENCODINGS[encoding]
    data = np.ascontiguousarray(array, dtype=dtype)
    height, width = data.shape[:2]
    return Image(header=_header(stamp, frame_id), height=height, width=width, encoding=encoding,
                 is_bigendian=0, step=width * channels * data.itemsize, data=data.tobytes())


def frames_to_image(frames: np.ndarray, stamp: Time) -> Image:
    """``64FC4`` Image of four ``(height, width)`` frames, channel ``k`` = frame ``k`` (lossless)."""
    return array_to_image(np.moveaxis(np.asarray(frames, dtype=np.float64), 0, -1), stamp, "64FC4")


def episode_seed(message: JointState) -> int:
    """The seed of a ``bench/episode`` marker.

    Raises
    ------
    ValueError
        If the marker has no ``seed`` field or the seed is not an integer in [0, 2**32).
    """
    seed = record_values(message).get("seed")
    if seed is None or not math.isfinite(seed) or seed != int(seed) or not 0 <= seed < 2**32:
        raise ValueError(f"not an episode marker: names {list(message.name)}, values "
                         f"{list(message.position)} (expected one integer 'seed' in [0, 2**32))")
    return int(seed)


def step_message(stamp: Time, step: int, contrast: float, surface: Iterable[float]) -> JointState:
    """The ``wfsc/step`` record (:func:`darkhole_ros.driver.encode_step`)."""
    return joint_state(stamp, *encode_step(step, contrast, list(surface)))


def step_values(message: JointState) -> tuple[int, float]:
    """``(step, contrast)`` of a ``wfsc/step`` record.

    Raises
    ------
    ValueError
        As :func:`darkhole_ros.driver.decode_step`.
    """
    record = decode_step(message.name, message.position)
    return record.step, record.contrast


def actuator_vector(message: JointState, n_actuators: int) -> np.ndarray:
    """The finite ``(n_actuators,)`` values of a DM-shaped message (names empty or ``act_00..``).

    Raises
    ------
    ValueError
        On a wrong length, wrong names or non-finite values.
    """
    return check_actuator_values(message.position, message.name, n_actuators)


def checked_image(topic: str, message: Image, encodings: tuple[str, ...],
                  shape: tuple[int, int]) -> np.ndarray:
    """The array of an image of ``topic``, checked for encoding, ``shape`` and values.

    Raises
    ------
    ValueError
        On another encoding or shape, a NaN, or an infinity (but in :data:`INFINITE_ALLOWED`).
    """
    array = image_to_array(message, encodings)
    if array.shape[-2:] != tuple(shape):
        raise ValueError(f"image is {array.shape[-1]}x{array.shape[-2]}, expected {shape[1]}x{shape[0]} "
                         "(the dark-hole camera frame)")
    finite = ~np.isnan(array) if topic in INFINITE_ALLOWED else np.isfinite(array)
    if not np.all(finite):
        raise ValueError("contains NaN or infinite values")
    return array


def _header(stamp: Time, frame_id: str) -> Header:
    return Header(stamp=stamp, frame_id=frame_id)
