"""Process entry point shared by the nodes: init, spin, clean shutdown on SIGINT/SIGTERM."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

import rclpy
from builtin_interfaces.msg import Time
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

__all__ = ["run_node", "later_stamp"]


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Create the node with ``factory`` and spin it until SIGINT/SIGTERM.

    ``node.close()`` (when defined) runs before the node is destroyed, also on a signal,
    so that files (bags) are always flushed. Returns the process exit status.
    """
    # DDS must not multicast off the machine unless the user asked for it.
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    status = 0
    try:
        node = factory()
        rclpy.spin(node)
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
