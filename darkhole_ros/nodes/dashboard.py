"""``dashboard``: the live web page of the loop, read-only (it publishes nothing, commands nothing).

A thin shell over :mod:`darkhole_ros.dashboard`: it converts the contract's messages to
arrays and hands them to :class:`~darkhole_ros.dashboard.live.LiveView`, whose server
pushes them to the page on ``http://127.0.0.1:<port>/`` (parameter ``port``, default
8765; 0: any free port, logged). Once a second it asks every node of the loop for its
``~/ready`` answer (the DM + camera driver's nodes, role ``bench`` of the roster, also for their
lifecycle state, the controllers for ``active``) for the page's node table and its warnings.

Streams (``camera/image``, ``dm/surface``) are read best-effort: a reader that lags or
hangs can never hold up the bench's reliable writers. The latched topics (the step
records, the science frames, the estimates) are read reliably, as any late joiner reads
them, so that every step record reaches the contrast plot and the last state of an
episode is always shown. Arrays are taken as serialized bytes and decoded (and checked:
a malformed one is dropped with one ERROR line per topic and reason) only when a page
draws them, a few tens of times a second however fast the loop runs.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

import numpy as np
from rcl_interfaces.srv import GetParameters
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, JointState
from std_srvs.srv import Trigger

from darkhole_ros import roster
from darkhole_ros.dashboard.frames import PageLayout, saturated_actuators
from darkhole_ros.dashboard.live import LiveView, NodeStatus
from darkhole_ros.dashboard.server import DEFAULT_PORT, DashboardServer
from darkhole_ros.driver import decode_step

from .contract import TOPICS, actuator_vector, checked_image, episode_seed, stamp_nanoseconds
from .episode_recorder import header_stamp
from .params import bench_config, declare_section, declare_value, wfsc_config
from .runtime import run_node

__all__ = ["CONTROLLERS", "DRIVERS", "Dashboard", "WATCHED", "main", "node_table"]

# controller label (the --controller choice it commands for) -> node: efc -> efc_controller
CONTROLLERS = {choice: node.name for node in roster.NODES if node.role == "controller"
               for choice, commands in node.serves.items() if commands}
# The nodes of every DM + camera driver of the roster (role bench: lifecycle nodes, their state is shown)
DRIVERS = tuple(node.name for node in roster.NODES if node.role == "bench")
# The loop's nodes, as the page lists them, in roster order: the drivers', the estimator, the
# controllers, the recorder (the monitors, this node among them, are not the loop).
WATCHED = tuple(node.name for node in roster.NODES if node.role != "monitor")
CAMERA_ENCODINGS = ("32FC1", "64FC1")
_BEST_EFFORT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
# The latched topics best effort too: a latched writer waits for its reliable readers'
# acknowledgements (nodes.runtime.StateSender), and a viewer starved of CPU (a browser on the
# loop's cores) stalled the loop for seconds, long enough to split the recorder's bags.
_LATCHED_BEST_EFFORT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                  reliability=ReliabilityPolicy.BEST_EFFORT,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
_POLL = 1.0  # [s] node table period
_ANSWER_WINDOW = 2.5  # [s] a node is up while its last ~/ready answer is this recent


def node_table(statuses: dict[str, NodeStatus], seen: set[str]) -> dict[str, NodeStatus]:
    """The rows of the page's node table: every watched node but the drivers of the other benches.

    The roster lists every bench (``bench_sim``; ``dm_sim`` + ``camera_sim``; a lab's driver), a
    loop runs one: once a driver node has been in the graph (``seen``), the driver nodes never
    seen are left out; before that, all are listed (not running).
    """
    running = {name for name in DRIVERS if name in seen}
    return {name: status for name, status in statuses.items()
            if not running or name not in DRIVERS or name in running}


class _Watch:
    """The service calls that tell how one node is: ``~/ready``, ``get_state``, ``active``."""

    def __init__(self, node: Node, name: str) -> None:
        self.name = name
        self.answered: float | None = None
        self.lifecycle: str | None = None
        self.active: bool | None = None
        self._calls = [(node.create_client(Trigger, f"{name}/ready"), Trigger.Request(), self._on_ready)]
        if name in DRIVERS:
            from lifecycle_msgs.srv import GetState

            self._calls.append((node.create_client(GetState, f"{name}/get_state"), GetState.Request(),
                                self._on_state))
        if name in CONTROLLERS.values():
            self._calls.append((node.create_client(GetParameters, f"{name}/get_parameters"),
                                GetParameters.Request(names=["active"]), self._on_active))
        self._pending: dict[int, tuple[object, float]] = {}

    def poll(self, present: bool) -> NodeStatus:
        """Collect the answers to the last calls, make the next ones; the node's status."""
        now = time.monotonic()
        for index, (client, request, on_answer) in enumerate(self._calls):
            if index in self._pending:
                future, sent = self._pending[index]
                if future.done():
                    del self._pending[index]
                    if future.result() is not None:
                        on_answer(future.result(), now)
                elif now - sent > _ANSWER_WINDOW:  # a killed node still advertises its services a while
                    client.remove_pending_request(future)
                    del self._pending[index]
            if index not in self._pending and present and client.service_is_ready():
                self._pending[index] = (client.call_async(request), now)
        answering = present and self.answered is not None and now - self.answered < _ANSWER_WINDOW
        return NodeStatus(present, answering, self.lifecycle if answering else None,
                          self.active if answering else None)

    def _on_ready(self, response: Trigger.Response, now: float) -> None:
        self.answered = now

    def _on_state(self, response: object, now: float) -> None:
        self.lifecycle = response.current_state.label

    def _on_active(self, response: GetParameters.Response, now: float) -> None:
        values = response.values
        self.active = bool(values[0].bool_value) if values and values[0].type == 1 else None  # PARAMETER_BOOL


class Dashboard(Node):
    """ROS shell over :class:`darkhole_ros.dashboard.live.LiveView` (see module docstring)."""

    def __init__(self) -> None:
        super().__init__("dashboard")
        declare_section(self, "bench")
        declare_section(self, "wfsc")
        port = declare_value(self, "port", DEFAULT_PORT, "TCP port of the page on 127.0.0.1 (0: any free "
                             "one)", read_only=True)
        stall_after = declare_value(self, "stall_after", 5.0, "seconds without a message, an episode in "
                                    "progress, before the page says the loop stalled", read_only=True)
        bench = bench_config(self)
        self._layout = PageLayout.from_bench(bench, wfsc_config(self).steps)
        self._server = DashboardServer(port)
        publishers = {topic: " or ".join(entry.publishers) for topic, entry in TOPICS.items()}
        self._view = LiveView(self._layout, self._server.publish, self._server.touch, bench.noise.snr,
                              publishers, CONTROLLERS, stall_after)
        url = self._server.start(self._view)
        self._watches = [_Watch(self, name) for name in WATCHED]
        self._seen: set[str] = set()  # the nodes that have been in the graph
        self._errors: set[tuple[str, str]] = set()
        # The marker first: callbacks ready together run in subscription order.
        self.create_subscription(JointState, "bench/episode", self._on_episode, _LATCHED_BEST_EFFORT)
        self.create_subscription(JointState, "wfsc/step", self._on_step, _LATCHED_BEST_EFFORT)
        self.create_subscription(Image, "camera/image", self._on_camera, _BEST_EFFORT, raw=True)
        self.create_subscription(Image, "wfsc/science", self._on_science, _LATCHED_BEST_EFFORT,
                                 raw=True)
        self.create_subscription(JointState, "dm/surface", self._on_surface, _BEST_EFFORT, raw=True)
        self.create_subscription(JointState, "dm/saturation", self._on_saturation,
                                 _BEST_EFFORT)
        self.create_subscription(Image, "wfsc/estimate", self._on_estimate, _LATCHED_BEST_EFFORT,
                                 raw=True)
        self.create_subscription(JointState, "efc/proposal", self._on_proposal, _LATCHED_BEST_EFFORT,
                                 raw=True)
        self.create_timer(_POLL, self._poll)
        self.get_logger().info(f"serving {url} (read-only view of the loop)")

    def close(self) -> None:
        """Stop the web server (called on shutdown)."""
        self._server.close()

    def _dropped(self, topic: str, error: ValueError) -> None:
        """One ERROR line per topic and reason: a stream of bad messages does not flood the log."""
        if (topic, str(error)) not in self._errors:
            self._errors.add((topic, str(error)))
            self.get_logger().error(f"{topic}: message dropped: {error}")

    def _on_episode(self, message: JointState) -> None:
        try:
            self._view.on_episode(episode_seed(message), stamp_nanoseconds(message.header.stamp))
        except ValueError as error:
            self._dropped("bench/episode", error)

    def _on_step(self, message: JointState) -> None:
        try:
            record = decode_step(message.name, message.position, self._layout.n_actuators)
        except ValueError as error:
            self._dropped("wfsc/step", error)
            return
        stamp = stamp_nanoseconds(message.header.stamp)
        self._view.on_step(record.step, record.contrast, stamp)
        # the state's surface, reliably
        self._view.on_surface(stamp, lambda: record.surface, topic="wfsc/step")

    def _on_camera(self, data: bytes) -> None:
        received = time.time_ns()
        self._offer(data, "camera/image", lambda stamp, load: self._view.on_image(stamp, load, received))

    def _on_science(self, data: bytes) -> None:
        self._offer(data, "wfsc/science", self._view.on_science)

    def _on_surface(self, data: bytes) -> None:
        self._offer(data, "dm/surface", self._view.on_surface)

    def _on_estimate(self, data: bytes) -> None:
        self._offer(data, "wfsc/estimate", self._view.on_estimate)

    def _offer(self, data: bytes, topic: str, offer: Callable[[int, Callable[[], np.ndarray]], None]) -> None:
        """Hand the view a serialized message with its stamp and the function that decodes it."""
        try:
            stamp = header_stamp(data)
        except (struct.error, IndexError):
            self._dropped(topic, ValueError(f"{len(data)} bytes: not a stamped message"))
            return
        offer(stamp, lambda: self._decode(topic, data))

    def _decode(self, topic: str, data: bytes) -> np.ndarray:
        """The checked array of a serialized message of ``topic`` (run when a page draws it).

        Raises
        ------
        ValueError
            When it is malformed (logged once per reason).
        """
        try:
            message = deserialize_message(data, TOPICS[topic].type)
        except (RuntimeError, TypeError, ValueError) as error:  # bytes that are not this type's CDR
            self._dropped(topic, ValueError(f"does not deserialize: {error}"))
            raise ValueError(str(error)) from None
        try:
            if topic == "dm/surface":
                return actuator_vector(message, self._layout.n_actuators)
            encodings = ("64FC2",) if topic == "wfsc/estimate" else CAMERA_ENCODINGS
            return checked_image(topic, message, encodings, self._layout.dark_hole.shape)
        except ValueError as error:
            self._dropped(topic, error)
            raise

    def _on_saturation(self, message: JointState) -> None:
        try:
            indices, requested = saturated_actuators(message.name, message.position, self._layout.n_actuators)
        except ValueError as error:
            self._dropped("dm/saturation", error)
            return
        self._view.on_saturation(indices, requested, stamp_nanoseconds(message.header.stamp))

    def _on_proposal(self, data: bytes) -> None:
        self._view.heard("efc/proposal")

    def _poll(self) -> None:
        namespace = self.get_namespace()
        present = {name for name, space in self.get_node_names_and_namespaces() if space == namespace}
        self._seen |= present & set(WATCHED)
        statuses = {watch.name: watch.poll(watch.name in present) for watch in self._watches}
        self._view.set_nodes(node_table(statuses, self._seen))


def main(args: list[str] | None = None) -> int:
    """Console script ``dashboard``."""
    return run_node(Dashboard, args)


if __name__ == "__main__":
    raise SystemExit(main())
