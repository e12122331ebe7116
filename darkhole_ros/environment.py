"""The environment of this project's ROS processes: DDS discovery on loopback only, and the
project's Fast DDS profile (``darkhole_ros/data/fastdds.xml``: reliable writers repair a
missed sample after 100 ms, not Fast DDS's default 3 s heartbeat).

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
from pathlib import Path

__all__ = ["DDS_PROFILE", "DISCOVERY_RANGE", "LOCALHOST", "PROFILES_FILE", "SUBNET", "prepare_dds",
           "ros_environment"]

DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"  # the variable rmw reads
LOCALHOST = "LOCALHOST"  # loopback only: every process of this project, unless told otherwise
SUBNET = "SUBNET"  # the namespaces' subnet of ``run_loop --hosts`` (multicast on that link only)
PROFILES_FILE = "FASTDDS_DEFAULT_PROFILES_FILE"  # the variable Fast DDS reads its profiles from
DDS_PROFILE = Path(__file__).resolve().parent / "data" / "fastdds.xml"


def ros_environment(domain_id: int | None = None, discovery: str = LOCALHOST) -> dict[str, str]:
    """The environment of a ROS process this project starts: this process's, with ``discovery``
    as the discovery range (whatever the user's shell set), BLAS on one thread, the venv as
    ``AMENT_PREFIX_PATH`` and :data:`DDS_PROFILE` as the Fast DDS profile unless set, and
    ``ROS_DOMAIN_ID`` when given.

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
    env.setdefault(PROFILES_FILE, str(DDS_PROFILE))
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


def prepare_dds(keep_users: bool) -> None:
    """Put this process's DDS discovery on loopback, before ``rclpy.init``, and give it
    :data:`DDS_PROFILE` unless the user names a Fast DDS profile file of their own.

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
    os.environ.setdefault(PROFILES_FILE, str(DDS_PROFILE))
