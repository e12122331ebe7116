"""Process entry point shared by the nodes: init, spin, clean shutdown on SIGINT/SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable

import rclpy
from builtin_interfaces.msg import Time
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from .params import check_overrides, check_parameter_files

__all__ = ["run_node", "later_stamp", "publish_when_matched", "add_ready_service"]

_RCLError = rclpy_implementation.RCLError  # what rclpy.init raises on a params file rcl cannot parse
_DRAIN_QUIET = 0.2  # [s] a node with ``drain_on_shutdown`` stops once it records nothing for this long
_DRAIN_LIMIT = 8.0  # [s] ... or after this (run_loop and the tests SIGKILL after 10 s)


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Create the node with ``factory`` and spin it until SIGINT/SIGTERM.

    After the signal, a node whose ``drain_on_shutdown`` is true first handles the
    messages already received, until its ``recorded`` count stays unchanged for
    ``_DRAIN_QUIET`` s (the recorder: they belong in the bag); then
    ``node.close()`` (when defined) runs before the node is destroyed. Returns the
    process exit status.
    """
    # DDS must not multicast off the machine unless the user asked for it.
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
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
        executor = SingleThreadedExecutor()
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


def _drain(executor: SingleThreadedExecutor, node: Node) -> None:
    """Spin until ``node.recorded`` stays unchanged for ``_DRAIN_QUIET`` s (at most ``_DRAIN_LIMIT`` s)."""
    deadline = time.monotonic() + _DRAIN_LIMIT
    while time.monotonic() < deadline:
        before = node.recorded
        quiet_until = time.monotonic() + _DRAIN_QUIET
        while time.monotonic() < quiet_until:
            executor.spin_once(timeout_sec=0.05)
        if node.recorded == before:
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


def later_stamp(requested: Time, previous: Time, now: Time) -> Time:
    """Stamp of a new DM state, owned by the bench: ``requested`` (a command's stamp) when
    it is later than ``previous`` and not ahead of ``now``, the bench's clock; else the
    later of ``now`` and ``previous`` + 1 ns. DM-state stamps are unique, increasing and
    never ahead of the bench's clock, so no command stamp can hold them up."""
    def ns(stamp: Time) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    if ns(previous) < ns(requested) <= ns(now):
        return requested
    value = max(ns(now), ns(previous) + 1)
    return Time(sec=value // 1_000_000_000, nanosec=value % 1_000_000_000)


def publish_when_matched(node: Node, publisher: Publisher, message: object, period: float = 0.01) -> None:
    """Publish ``message`` now if ``publisher`` has a matched subscriber, else as soon as it has.

    A volatile command sent before discovery has matched the bench would be lost and the
    loop would wait forever for its exposure; waiting for the match costs nothing after it.
    """
    if publisher.get_subscription_count() > 0:
        publisher.publish(message)
        return

    def retry() -> None:
        if publisher.get_subscription_count() > 0:
            timer.cancel()
            node.destroy_timer(timer)
            publisher.publish(message)

    timer = node.create_timer(period, retry)
