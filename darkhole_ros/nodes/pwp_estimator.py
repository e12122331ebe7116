"""``pwp_estimator``: drives the probe sequence and publishes one field estimate per step.

For every science state (a DM state that is not one of its own probes: a reset or a
correction) it publishes the science image and the step record, then applies the four
probes through ``dm/probe``, one exposure each, and publishes the four probe images
(``wfsc/probes``, what implicit EFC reads) and the PWP estimate. Images are paired with
their DM surface by stamp.
"""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from darkhole_ros.driver import StampJoin
from darkhole_ros.wfsc import FieldEstimate, PairwiseProbing, synthetic_model

from .contract import (
    TOPICS,
    actuator_vector,
    array_to_image,
    checked_image,
    frames_to_image,
    joint_state,
    reader_qos,
    stamp_key,
    step_message,
)
from .params import bench_config, declare_section, guard_parameters, wfsc_config
from .runtime import CommandSender, StateSender, run_node

__all__ = ["PwpEstimator", "main"]

CAMERA_ENCODINGS = ("32FC1", "64FC1")
# Applied at run time (the others are read-only: the model and the probes are built at start-up).
LIVE = ("wfsc.steps",)
OUTPUTS = ("dm/probe", "wfsc/science", "wfsc/probes", "wfsc/estimate", "wfsc/valid", "wfsc/conditioning",
           "wfsc/step")


class PwpEstimator(Node):
    """ROS shell over :class:`darkhole_ros.wfsc.PairwiseProbing` (see module docstring)."""

    def __init__(self) -> None:
        super().__init__("pwp_estimator")
        declare_section(self, "bench")
        declare_section(self, "wfsc", live=LIVE)
        bench = bench_config(self)
        self._config = wfsc_config(self)
        self._model = synthetic_model(bench)
        self._pwp = PairwiseProbing(self._model, self._config.pwp)
        self._pubs = {topic: self.create_publisher(TOPICS[topic][0], topic, TOPICS[topic][1])
                      for topic in OUTPUTS}
        self._probe = CommandSender(self, self._pubs["dm/probe"])
        self._states = StateSender(self)
        self._join = StampJoin(("image", "surface"), self._on_state)
        self._episodes: set[tuple[int, int]] = set()
        self._step = -1
        self._science: tuple | None = None  # (stamp, science Image, applied surface) being probed
        self._probes: list[np.ndarray] = []
        self._waiting: tuple[int, int] | None = None
        self.create_subscription(JointState, "bench/episode", self._on_episode, reader_qos("bench/episode"))
        self.create_subscription(JointState, "dm/surface", self._on_surface, reader_qos("dm/surface"))
        self.create_subscription(Image, "camera/image", self._on_image, reader_qos("camera/image"))
        guard_parameters(self, on_change=self._on_parameters)

    def _on_parameters(self, names: set[str]) -> None:
        self._config = wfsc_config(self)
        self.get_logger().info(f"wfsc.steps {self._config.steps} from the next science state")

    def _on_episode(self, message: JointState) -> None:
        self._episodes.add(stamp_key(message.header.stamp))

    def _on_surface(self, message: JointState) -> None:
        try:
            surface = actuator_vector(message, self._model.n_actuators)
        except ValueError as error:
            self.get_logger().error(f"dm/surface: surface dropped: {error}")
            return
        self._join.add("surface", stamp_key(message.header.stamp), surface)

    def _on_image(self, message: Image) -> None:
        try:
            image = checked_image("camera/image", message, CAMERA_ENCODINGS, self._model.dark_hole.shape)
        except ValueError as error:
            self.get_logger().error(f"camera/image: image dropped: {error}")
            return
        key = stamp_key(message.header.stamp)
        if key == self._waiting:  # a probe reply needs no surface: its state is known
            self._probes.append(image)
            self._next_probe()
            return
        self._join.add("image", key, (message, image))

    def _on_state(self, key: tuple[int, int], parts: dict) -> None:
        (message, image), command = parts["image"], parts["surface"]
        if not self._episodes:
            self.get_logger().warning("a DM state before any bench/episode: ignored (no episode asked for)")
            return
        if self._waiting is not None:
            self.get_logger().warning("probe sequence interrupted by a new DM state; restarting it")
        self._step = 0 if key in self._episodes else self._step + 1
        self._science = (message.header.stamp, message, command)
        self._probes, self._waiting = [], None
        if self._step < self._config.steps:  # the bench exposes the probe while the records go out
            self._next_probe()
        self._publish_science(message, image, command)

    def _publish(self, topic: str, message: object) -> None:
        self._states.publish(self._pubs[topic], message)

    def _publish_science(self, message: Image, image: np.ndarray, command: np.ndarray) -> None:
        contrast = self._model.contrast(image)
        self._publish("wfsc/science", message)
        self._publish("wfsc/step", step_message(message.header.stamp, self._step, contrast, command))

    def _next_probe(self) -> None:
        stamp, science, command = self._science
        if len(self._probes) < len(self._pwp.probe_commands):
            probe = self._pwp.probe_commands[len(self._probes)]
            request = self.get_clock().now().to_msg()
            self._waiting = stamp_key(request)
            self._probe.send(joint_state(request, [], probe))
            return
        self._waiting = None
        probes = np.stack(self._probes)
        try:
            estimate = self._pwp.estimate(probes, command)
        except ValueError as error:
            self.get_logger().error(f"estimate failed at step {self._step}: {error}")
        else:
            self._publish_estimate(stamp, estimate)  # first: the controllers wait for it
        self._publish("wfsc/probes", frames_to_image(probes, stamp))

    def _publish_estimate(self, stamp, estimate: FieldEstimate) -> None:
        field = np.stack([estimate.field.real, estimate.field.imag], axis=-1)
        self._publish("wfsc/estimate", array_to_image(field, stamp, "64FC2"))
        self._publish("wfsc/valid", array_to_image(estimate.valid * 255, stamp, "mono8"))
        self._publish("wfsc/conditioning", array_to_image(estimate.conditioning, stamp, "64FC1"))


def main(args: list[str] | None = None) -> int:
    """Console script ``pwp_estimator``."""
    return run_node(PwpEstimator, args)


if __name__ == "__main__":
    raise SystemExit(main())
