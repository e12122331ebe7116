"""Shared shell of the controller nodes: gather one step's inputs by stamp, command the DM.

A controller node acts once per estimate stamp. When its ``active`` parameter is true
it sends ``u_t + increment`` on ``dm/correction``, where ``u_t`` is the applied surface
of the science state (from the step record), so a clamped DM never winds the loop up.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from darkhole_ros.wfsc import FieldEstimate

from .contract import TOPICS, StampJoin, image_to_array, joint_state, reader_qos, record_values, stamp_key
from .params import declare_value
from .runtime import publish_when_matched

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
        Further JointState topics to join (stamped like the estimate).
    """

    def __init__(self, name: str, active: bool, extra_images: dict[str, tuple[str, ...]] | None = None,
                 extra_records: tuple[str, ...] = ()) -> None:
        super().__init__(name)
        declare_value(self, "active", active, "command dm/correction (false: compute and publish only)")
        images = {**ESTIMATE_PARTS, **(extra_images or {})}
        self._join = StampJoin((*images, "wfsc/step", *extra_records), self._on_step)
        self._correction = self.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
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
                self._join.add(topic, stamp_key(message.header.stamp), image_to_array(message, encodings))
            except ValueError as error:
                self.get_logger().error(f"{topic}: message dropped: {error}")
        return callback

    def _record_callback(self, topic: str):
        def callback(message: JointState) -> None:
            self._join.add(topic, stamp_key(message.header.stamp), message)
        return callback

    def _on_step(self, key: tuple[int, int], parts: dict[str, Any]) -> None:
        record = parts["wfsc/step"]
        values = record_values(record)
        step = int(values["step"])
        command = np.asarray(record.position[2:], dtype=np.float64)
        try:
            delta = self.increment(step, command, estimate_from_parts(parts), parts, record.header.stamp)
        except ValueError as error:
            self.get_logger().error(f"step {step}: no increment: {error}")
            return
        if delta is not None and self.active:
            message = joint_state(self.get_clock().now().to_msg(), [], command + delta)
            publish_when_matched(self, self._correction, message)

    def increment(self, step: int, command: np.ndarray, estimate: FieldEstimate, parts: dict[str, Any],
                  stamp: Any) -> np.ndarray | None:
        """DM increment [m] for this step, or None (subclasses)."""
        raise NotImplementedError
