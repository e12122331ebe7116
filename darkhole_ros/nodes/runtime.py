"""Process entry point shared by the nodes: init, spin, clean shutdown on SIGINT/SIGTERM."""

from __future__ import annotations

import json
import signal
import sys
import time
from collections import deque
from collections.abc import Callable

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from darkhole_ros.environment import prepare_dds

from .params import check_overrides, check_parameter_files

__all__ = ["CommandSender", "StateSender", "add_ready_service", "run_node"]

_RCLError = rclpy_implementation.RCLError  # what rclpy.init raises on a params file rcl cannot parse
# [s] a node with ``drain_on_shutdown`` stops once it records nothing for this long. Longer
# than Fast DDS's default heartbeat period of a reliable writer (``WriterTimes::
# heartbeat_period``, 3 s in the eProsima Fast DDS API reference): a sample a lagging
# reader missed (its shared-memory port full) is repaired only after the writer's next
# heartbeat, so a shorter quiet stopped a recorder with repairs still to come (a clean-clone
# run lost every dm/correction of an episode, another 111 of 2001 surfaces of a burst).
_DRAIN_QUIET = 3.5
# [s] a latched write waits at most this long for the previous sample's acknowledgements:
# longer than the heartbeat period after which a missed sample is repaired (100 ms in the
# project's profile, environment.DDS_PROFILE; 3 s, Fast DDS's default, in a user's own)
ACK_WAIT = 4.0
_DRAIN_LIMIT = 8.0  # [s] ... or after this (run_loop and the tests SIGKILL after 10 s)


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Create the node with ``factory`` and spin it until SIGINT/SIGTERM.

    After the signal, a node whose ``drain_on_shutdown`` is true first handles the
    messages already received, until its ``recorded`` count stays unchanged for
    ``_DRAIN_QUIET`` s (the recorder: they belong in the bag); then
    ``node.close()`` (when defined) runs before the node is destroyed. Returns the
    process exit status.
    """
    prepare_dds(keep_users=True)  # loopback discovery unless the user set a range; the project profile
    args = sys.argv if args is None else args
    try:
        check_parameter_files(args)
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except (ValueError, _RCLError) as error:  # a parameter file rcl or this check cannot use
        print(f"[ERROR] {error}", file=sys.stderr, flush=True)
        return 1
    stop: list[int] = []
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda received, frame: stop.append(received))
    node = None
    status = 0
    try:
        node = factory()
        check_overrides(node)
        add_ready_service(node)
        # rclpy's C++ events executor: a ROS closed-loop step took 8-11 ms with it against
        # 15-20 ms with SingleThreadedExecutor, whose Python wait-set rebuild every
        # spin_once dominated each of the step's 12 hops (benchmark_ros, loaded 2-core VM)
        executor = EventsExecutor()
        executor.add_node(node)
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        if getattr(node, "drain_on_shutdown", False):
            _drain(executor, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, InvalidParameterTypeException, InvalidParameterValueException) as error:
        # a configuration the core or a parameter descriptor rejects
        print(f"[ERROR] {error}", file=sys.stderr, flush=True)
        status = 1
    finally:
        if node is not None:
            getattr(node, "close", lambda: None)()
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _drain(executor: EventsExecutor, node: Node) -> None:
    """Spin until ``node.recorded`` has stayed unchanged for ``_DRAIN_QUIET`` s since its last
    message (``node.last_message`` when it keeps one), over at least two spins that found
    nothing to record (at most ``_DRAIN_LIMIT`` s).

    Quiet is counted in idle spins, not in wall time alone: a process descheduled for longer
    than ``_DRAIN_QUIET`` (a loaded machine) would otherwise see no change across a window it
    never spun in and stop with messages still waiting in its readers.
    """
    deadline = time.monotonic() + _DRAIN_LIMIT
    idle_since, idle_spins = getattr(node, "last_message", time.monotonic()), 0
    while time.monotonic() < deadline:
        before = node.recorded
        executor.spin_once(timeout_sec=0.05)
        if node.recorded != before:
            idle_since, idle_spins = time.monotonic(), 0
            continue
        idle_spins += 1
        if idle_spins >= 2 and time.monotonic() - idle_since >= _DRAIN_QUIET:
            return


def add_ready_service(node: Node) -> None:
    """``~/ready`` (std_srvs/Trigger): the message is JSON
    ``{"inputs": {topic: matched publishers}, "outputs": {topic: matched subscribers}}``,
    so that an orchestrator can wait until every pair of endpoints is matched. Discovery
    completes pair by pair and, per pair, on the reader and the writer side separately
    (under load, seconds apart); a volatile message is only delivered once the *writer*
    has matched the reader."""
    def ready(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        inputs = {s.topic_name.lstrip("/"): s.get_publisher_count() for s in node.subscriptions}
        outputs = {p.topic_name.lstrip("/"): p.get_subscription_count() for p in node.publishers}
        response.success, response.message = True, json.dumps({"inputs": inputs, "outputs": outputs})
        return response

    node.create_service(Trigger, "~/ready", ready)


class CommandSender:
    """Publish DM commands in order, each only once the DM driver can receive it.

    Commands are volatile: a reader that the writer has not yet matched never gets them.
    Discovery completes pair by pair, so after a restart a command writer may match the
    recorder (or any other listener) seconds before the DM driver, and a command sent then
    would be lost and the loop would wait forever. A command is therefore held until the
    writer has matched every compatible subscription the ROS graph lists for its topic and
    one of them belongs to the DM driver, the node that publishes ``driver_topic``.

    Parameters
    ----------
    node : Node
    publisher : Publisher
        The command writer (``dm/correction`` or ``dm/probe``).
    driver_topic : str
        The topic only the DM driver publishes (the contract: ``dm/surface``).
    warn_after : float
        [s] a held command logs one WARN line after this long.
    """

    def __init__(self, node: Node, publisher: Publisher, driver_topic: str = "dm/surface",
                 warn_after: float = 5.0) -> None:
        self._node, self._publisher, self._warn_after = node, publisher, warn_after
        self._driver_topic = node.resolve_topic_name(driver_topic)
        self._held: deque = deque()
        self._held_since: float | None = None
        self._warned = False
        self._verified_count: int | None = None
        self._timer = node.create_timer(0.01, self._flush)
        self._timer.cancel()

    def send(self, message: object) -> None:
        """Publish ``message`` now if the DM driver is matched, else as soon as it is."""
        self._held.append(message)
        self._flush()

    def destroy(self) -> None:
        """Destroy the timer that flushes held commands (the publisher stays the caller's)."""
        self._node.destroy_timer(self._timer)

    def driver_matched(self) -> bool:
        """Whether the writer has matched the DM driver (see the class docstring).

        The graph is read (0.2 ms here, five times a loop step) only when the writer's
        matched count differs from the one last found to include the driver (so a reader
        swapped for another between two commands, the count unchanged, goes unnoticed).
        """
        node, publisher = self._node, self._publisher
        count = publisher.get_subscription_count()
        if count == self._verified_count:
            return True
        drivers = {(info.node_namespace, info.node_name)
                   for info in node.get_publishers_info_by_topic(self._driver_topic)}
        readers = [info for info in node.get_subscriptions_info_by_topic(publisher.topic_name)
                   if _may_match(publisher.qos_profile, info.qos_profile)]
        driver_listed = any((info.node_namespace, info.node_name) in drivers for info in readers)
        if driver_listed and count >= len(readers):
            self._verified_count = count
            return True
        self._verified_count = None
        return False

    def _flush(self) -> None:
        if self._held and not self.driver_matched():
            self._hold()
            return
        while self._held:
            self._publisher.publish(self._held.popleft())
        self._timer.cancel()
        self._held_since, self._warned = None, False

    def _hold(self) -> None:
        now = time.monotonic()
        if self._held_since is None:
            self._held_since = now
            self._timer.reset()
        elif not self._warned and now - self._held_since > self._warn_after:
            self._warned = True
            self._node.get_logger().warning(
                f"{self._publisher.topic_name}: {len(self._held)} command(s) held for "
                f"{self._warn_after:.0f} s: no DM driver (the publisher of {self._driver_topic}) matched yet")


class StateSender:
    """Publish a node's latched states (``LATCHED_QOS``: KEEP_LAST 1, transient local) so that
    no matched reader misses one.

    A KEEP_LAST 1 writer holds only its newest sample for repairs: a reader that missed the
    previous one (its shared-memory port full on a loaded machine) never gets it once the
    next is written. A recorder lost every ``wfsc/*`` state of an episode that way (the same
    loss that made ``dm/surface`` KEEP_ALL, ``contract.py``), while a deeper history would
    replay old steps to a restarted controller. So each write first waits until every
    matched reader has acknowledged the writer's previous sample, at most ``ack_wait`` s:
    back-pressure from a slow reader instead of a loss. On loopback the acknowledgement
    comes about 5 ms after a write (the reader's response delay), before a loop step's next
    state. A reader that lets ``ack_wait`` pass (stopped, or killed and not yet dropped by
    discovery) gets one WARN line, and the node's writes stop waiting until one of its
    latched writers' matched-reader counts changes: a dead reader stalls the loop once, not
    at every write.

    Parameters
    ----------
    node : Node
    ack_wait : float
        [s] longest wait for the previous sample's acknowledgements.
    """

    def __init__(self, node: Node, ack_wait: float = ACK_WAIT) -> None:
        self._node, self._ack_wait = node, Duration(seconds=ack_wait)
        self._publishers: dict[str, Publisher] = {}
        self._stalled: dict[str, int] | None = None  # matched counts when a wait timed out

    def publish(self, publisher: Publisher, message: object) -> None:
        """Publish ``message`` once ``publisher``'s previous sample is acknowledged (or the wait
        timed out)."""
        self._publishers[publisher.topic_name] = publisher
        if self._stalled is not None and any(self._publishers[topic].get_subscription_count() != count
                                             for topic, count in self._stalled.items()):
            self._stalled = None
        if self._stalled is None and not publisher.wait_for_all_acked(self._ack_wait):
            self._stalled = {topic: writer.get_subscription_count()
                             for topic, writer in self._publishers.items()}
            self._node.get_logger().warning(
                f"{publisher.topic_name}: a reader did not acknowledge the previous state in "
                f"{self._ack_wait.nanoseconds / 1e9:.1f} s (stopped or gone?); writing on, unacknowledged "
                "states may be lost to it, until a reader joins or leaves")
        publisher.publish(message)


def _may_match(writer: QoSProfile, reader: QoSProfile) -> bool:
    """Whether a reader with QoS ``reader`` can match a writer with ``writer``, on the two
    policies the contract sets (rclpy's ``qos_check_compatible`` reads the unset deadline and
    liveliness of a graph endpoint as set and calls every pair incompatible)."""
    reliable_asked = reader.reliability == ReliabilityPolicy.RELIABLE
    latched_asked = reader.durability == DurabilityPolicy.TRANSIENT_LOCAL
    return not ((reliable_asked and writer.reliability == ReliabilityPolicy.BEST_EFFORT)
                or (latched_asked and writer.durability == DurabilityPolicy.VOLATILE))
