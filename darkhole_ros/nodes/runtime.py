"""Process entry point shared by the nodes: init, spin, clean shutdown on SIGINT/SIGTERM."""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable

import rclpy
from builtin_interfaces.msg import Time
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

__all__ = ["run_node", "later_stamp"]

_DRAIN_ROUNDS = 10  # spins of 20 ms after a stop signal for nodes with ``drain_on_shutdown``


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Create the node with ``factory`` and spin it until SIGINT/SIGTERM.

    After the signal, a node whose ``drain_on_shutdown`` is true first handles the
    messages already received (the recorder: they belong in the bag); then
    ``node.close()`` (when defined) runs before the node is destroyed. Returns the
    process exit status.
    """
    # DDS must not multicast off the machine unless the user asked for it.
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda received, frame: stop.append(received))
    node = None
    status = 0
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        for _ in range(_DRAIN_ROUNDS if getattr(node, "drain_on_shutdown", False) else 0):
            executor.spin_once(timeout_sec=0.02)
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


def later_stamp(candidate: Time, previous: Time, now: Time) -> Time:
    """``candidate`` when set and later than ``previous``, else the later of ``now`` and
    ``previous`` + 1 ns: DM-state stamps are unique and increasing."""
    def ns(stamp: Time) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    if ns(candidate) > ns(previous):
        return candidate
    value = max(ns(now), ns(previous) + 1)
    return Time(sec=value // 1_000_000_000, nanosec=value % 1_000_000_000)
