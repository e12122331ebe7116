"""Shared shell of the controller nodes: gather one step's inputs by stamp, command the DM.

A controller node acts once per estimate stamp. When its ``active`` parameter is true
it sends ``u_t + increment`` on ``dm/correction``, where ``u_t`` is the applied surface
of the science state (from the step record), so a clamped DM never winds the loop up.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from darkhole_ros.driver import StampJoin, StepRecord, decode_step
from darkhole_ros.wfsc import FieldEstimate

from .contract import (
    TOPICS,
    actuator_vector,
    checked_image,
    joint_state,
    reader_qos,
    stamp_key,
)
from .params import declare_value
from .runtime import CommandSender

__all__ = ["ControllerNode", "estimate_from_parts"]

ESTIMATE_PARTS = {"wfsc/estimate": ("64FC2",), "wfsc/valid": ("mono8",), "wfsc/conditioning": ("64FC1",)}


def estimate_from_parts(parts: dict[str, Any]) -> FieldEstimate:
    """:class:`FieldEstimate` from the decoded ``wfsc/estimate``, ``valid`` and ``conditioning`` images."""
    return FieldEstimate(field=parts["wfsc/estimate"], valid=parts["wfsc/valid"] > 0,
                         conditioning=parts["wfsc/conditioning"])


class ControllerNode(Node):
    """Base class: subclasses set up their core and implement :meth:`increment`.

    Parameters
    ----------
    name : str
        Node name.
    active : bool
        Default of the ``active`` parameter (whether the node commands the DM).
    extra_images : dict
        Further Image topics to join, with their accepted encodings.
    extra_records : tuple of str
        Further JointState topics to join (stamped like the estimate), actuator vectors
        (checked with :func:`actuator_vector`).

    Attributes
    ----------
    n_actuators : int
        Length of every DM vector it accepts (set by the subclass's constructor: callbacks
        run only once the node spins).
    image_shape : tuple of int
        Shape of every image it accepts (idem).

    Every input is checked on arrival and dropped with an ERROR log line when malformed,
    so a bad (or latched bad) message never reaches the core.
    """

    n_actuators: int
    image_shape: tuple[int, int]

    def __init__(self, name: str, active: bool, extra_images: dict[str, tuple[str, ...]] | None = None,
                 extra_records: tuple[str, ...] = ()) -> None:
        super().__init__(name)
        declare_value(self, "active", active, "command dm/correction (false: compute and publish only)")
        images = {**ESTIMATE_PARTS, **(extra_images or {})}
        self._join = StampJoin((*images, "wfsc/step", *extra_records), self._on_step)
        self._correction = CommandSender(
            self, self.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1]))
        for topic, encodings in images.items():
            self.create_subscription(Image, topic, self._image_callback(topic, encodings), reader_qos(topic))
        for topic in ("wfsc/step", *extra_records):
            self.create_subscription(JointState, topic, self._record_callback(topic), reader_qos(topic))

    @property
    def active(self) -> bool:
        """Current value of the ``active`` parameter."""
        return bool(self.get_parameter("active").value)

    def _image_callback(self, topic: str, encodings: tuple[str, ...]):
        def callback(message: Image) -> None:
            try:
                array = checked_image(topic, message, encodings, self.image_shape)
            except ValueError as error:
                self.get_logger().error(f"{topic}: message dropped: {error}")
                return
            self._join.add(topic, stamp_key(message.header.stamp), array)
        return callback

    def _record_callback(self, topic: str):
        def callback(message: JointState) -> None:
            try:
                value = (decode_step(message.name, message.position, self.n_actuators) if topic == "wfsc/step"
                         else actuator_vector(message, self.n_actuators))
            except ValueError as error:
                self.get_logger().error(f"{topic}: message dropped: {error}")
                return
            self._join.add(topic, stamp_key(message.header.stamp), value)
        return callback

    def _on_step(self, key: tuple[int, int], parts: dict[str, Any]) -> None:
        record: StepRecord = parts["wfsc/step"]
        try:
            increment = self.increment(record.step, record.surface, estimate_from_parts(parts), parts,
                                       Time(sec=key[0], nanosec=key[1]))
        except ValueError as error:
            self.get_logger().error(f"step {record.step}: no increment: {error}")
            return
        if increment is not None and self.active:
            message = joint_state(self.get_clock().now().to_msg(), [], record.surface + increment)
            self._correction.send(message)
        self.after_command(Time(sec=key[0], nanosec=key[1]), increment)

    def after_command(self, stamp: Time, increment: np.ndarray | None) -> None:
        """Runs once the step's correction is sent (or not: inactive, no increment), off the
        loop's critical path: where a controller publishes what only others read (subclasses)."""

    def increment(self, step: int, command: np.ndarray, estimate: FieldEstimate, parts: dict[str, Any],
                  stamp: Any) -> np.ndarray | None:
        """DM increment [m] for this step, or None (subclasses)."""
        raise NotImplementedError
