"""Hosts as network namespaces (issue 14): discovery across them by multicast on the subnet
and by unicast to named peers, a pulled link, and nothing left behind."""

import os
import subprocess
import sys
import textwrap

import pytest
from conftest import domain

from darkhole_ros.experiments.hosts import PREFIX, VirtualHosts, can_make_hosts

REASON = can_make_hosts()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"no network namespaces here: {REASON}")

TALKER = textwrap.dedent("""
    import sys, time, rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("talker")
    pub = node.create_publisher(String, "chatter", 10)
    end = time.time() + float(sys.argv[1])
    while time.time() < end:
        pub.publish(String(data="across hosts"))
        rclpy.spin_once(node, timeout_sec=0.1)
""")
LISTENER = textwrap.dedent("""
    import sys, time, rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("listener")
    got = []
    node.create_subscription(String, "chatter", lambda m: got.append(m.data), 10)
    end = time.time() + float(sys.argv[1])
    while time.time() < end and not got:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(got[0] if got else "nothing")
""")


def host_environment(domain_id: int, **discovery: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_")}
    return {**env, "ROS_DOMAIN_ID": str(domain_id), **discovery}


def exchange(hosts: VirtualHosts, env_talker: dict, env_listener: dict, seconds: float = 15.0) -> str:
    talker = subprocess.Popen([*hosts.exec_prefix("bench"), sys.executable, "-c", TALKER, str(seconds)],
                              env=env_talker, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        command = [*hosts.exec_prefix("control"), sys.executable, "-c", LISTENER, str(seconds)]
        listener = subprocess.run(command, env=env_listener, capture_output=True, text=True,
                                  timeout=seconds + 30)
    finally:
        talker.kill()
        talker.wait()
    return listener.stdout.strip()


@pytest.mark.parametrize("discovery", ["multicast", "static peers"])
def test_nodes_on_two_hosts_discover_each_other(discovery):
    with VirtualHosts(["bench", "control"]) as hosts:
        if discovery == "multicast":
            env_a = env_b = host_environment(domain(45), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
        else:  # a network that blocks multicast: multicast stays on each host, unicast to the named peer
            env_a = host_environment(domain(46), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                                     ROS_STATIC_PEERS=hosts.address("control"))
            env_b = host_environment(domain(46), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                                     ROS_STATIC_PEERS=hosts.address("bench"))
        assert exchange(hosts, env_a, env_b) == "across hosts"


def test_a_pulled_link_stops_the_traffic():
    with VirtualHosts(["bench", "control"]) as hosts:
        hosts.link("control", up=False)
        env = host_environment(domain(47), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
        assert exchange(hosts, env, env, seconds=4.0) == "nothing"


def test_no_namespace_is_left_behind_even_when_the_body_fails():
    with pytest.raises(RuntimeError), VirtualHosts(["bench", "control"]) as hosts:
        made = hosts.namespaces()
        raise RuntimeError("a failing test")
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    assert not any(name in listed for name in made)
    assert PREFIX not in listed
