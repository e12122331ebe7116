"""The environment of this project's ROS processes: DDS discovery on loopback only.

Kilted's default discovery range sends DDS multicast out of the network interface, and
``ROS_LOCALHOST_ONLY=1`` is silently ignored; with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
nothing leaves loopback and the nodes of one machine still talk. This module is the one
place Python spells it: the nodes (:func:`darkhole_ros.nodes.runtime.run_node`), the launch
file, ``run_loop`` and the processes it starts, the benchmarks and the tests read it. The
Makefile and ``.ci/run`` export the same value for the commands they run (one line each).

Only the standard library is imported: the launch file reads this module too.
"""

from __future__ import annotations

import os
import sys

__all__ = ["DISCOVERY_RANGE", "LOCALHOST", "SUBNET", "ros_environment", "stay_on_loopback"]

DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"  # the variable rmw reads
LOCALHOST = "LOCALHOST"  # loopback only: every process of this project, unless told otherwise
SUBNET = "SUBNET"  # the namespaces' subnet of ``run_loop --hosts`` (multicast on that link only)


def ros_environment(domain_id: int | None = None, discovery: str = LOCALHOST) -> dict[str, str]:
    """The environment of a ROS process this project starts: this process's, with ``discovery``
    as the discovery range (whatever the user's shell set), BLAS on one thread and the venv as
    ``AMENT_PREFIX_PATH`` unless set, and ``ROS_DOMAIN_ID`` when given.

    Parameters
    ----------
    domain_id : int, optional
        The DDS domain (this process's ``ROS_DOMAIN_ID`` when omitted).
    discovery : str
        :data:`LOCALHOST`, or :data:`SUBNET` inside the namespaces of ``run_loop --hosts``.
    """
    env = dict(os.environ, **{DISCOVERY_RANGE: discovery})
    # Several node processes share the cores: BLAS worker threads spinning in each of them
    # cost far more latency than the small per-node matrix products gain.
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(name, "1")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


def stay_on_loopback(keep_users: bool) -> None:
    """Put this process's DDS discovery on loopback, before ``rclpy.init``.

    Parameters
    ----------
    keep_users : bool
        Keep a discovery range the user has set (a node or the launch file started by hand,
        which a lab may run across machines with ``SUBNET``); otherwise replace it
        (``run_loop``, the tests: they start every node themselves).
    """
    if keep_users:
        os.environ.setdefault(DISCOVERY_RANGE, LOCALHOST)
    else:
        os.environ[DISCOVERY_RANGE] = LOCALHOST
