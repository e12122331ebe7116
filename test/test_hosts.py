"""Hosts as network namespaces (issue 14): discovery across them by multicast on the subnet
and by unicast to named peers, a pulled link, and nothing left behind."""

import json
import os
import subprocess
import sys
import textwrap

import pytest
from conftest import EFC_RUN_SEEDS, EFC_RUN_STEPS, assert_as_in_process, domain

from darkhole_ros.environment import DISCOVERY_RANGE, LOCALHOST, SUBNET, ros_environment
from darkhole_ros.experiments.hosts import PREFIX, VirtualHosts, can_make_hosts

REASON = can_make_hosts()
# slow (about 1.5 min: four runs across namespaces, one with a link down for 3 s, one down past
# its 4-s timeout): run by `make test-slow` (and .ci/run), not by `make test`
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(REASON is not None, reason=f"no network namespaces here: {REASON}")]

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
            env_a = env_b = host_environment(domain(17), **{DISCOVERY_RANGE: SUBNET})
        else:  # a network that blocks multicast: multicast stays on each host, unicast to the named peer
            env_a = host_environment(domain(18), **{DISCOVERY_RANGE: LOCALHOST},
                                     ROS_STATIC_PEERS=hosts.address("control"))
            env_b = host_environment(domain(18), **{DISCOVERY_RANGE: LOCALHOST},
                                     ROS_STATIC_PEERS=hosts.address("bench"))
        assert exchange(hosts, env_a, env_b) == "across hosts"


def test_a_pulled_link_stops_the_traffic():
    with VirtualHosts(["bench", "control"]) as hosts:
        hosts.link("control", up=False)
        env = host_environment(domain(19), **{DISCOVERY_RANGE: SUBNET})
        assert exchange(hosts, env, env, seconds=4.0) == "nothing"


def test_no_namespace_is_left_behind_even_when_the_body_fails():
    with pytest.raises(RuntimeError), VirtualHosts(["bench", "control"]) as hosts:
        made = hosts.namespaces()
        raise RuntimeError("a failing test")
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    assert not any(name in listed for name in made)
    assert PREFIX not in listed


def bag_counts(out) -> dict:
    """Messages per topic over every bag of a run_loop output."""
    from collections import Counter

    from rosbags.rosbag2 import Reader

    counts = Counter()
    for bag in sorted((out / "bag").iterdir()):
        with Reader(bag) as reader:
            counts.update(connection.topic for connection, _, _ in reader.messages())
    return dict(counts)


def test_the_loop_across_two_hosts_equals_the_in_process_loop_and_loses_nothing(tmp_path, efc_run):
    from darkhole_ros.optics import load_config
    from darkhole_ros.wfsc import load_wfsc_config

    # on one host: efc_run (conftest), the same episodes on the shipped configuration
    out = tmp_path / "bench_control"
    command = [sys.executable, "-m", "darkhole_ros.experiments.ros_run", "--out", str(out),
               "--domain-id", str(domain(24)), "--episodes", str(len(EFC_RUN_SEEDS)), "--seed-start",
               str(EFC_RUN_SEEDS[0]), "--steps", str(EFC_RUN_STEPS), "--timeout", "60",
               "--hosts", "bench,control"]
    process = subprocess.run(command, capture_output=True, text=True, timeout=180,
                             env=ros_environment())
    assert process.returncode == 0, process.stdout + process.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["seeds"] == EFC_RUN_SEEDS
    for seed, contrast in zip(results["seeds"], results["contrast"], strict=True):
        assert_as_in_process(contrast, load_config(), seed, EFC_RUN_STEPS, load_wfsc_config())
    assert bag_counts(out) == bag_counts(efc_run)
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    assert PREFIX not in listed


def test_the_dm_and_the_camera_on_two_hosts_give_the_in_process_numbers(tmp_path):
    # issue 22: --bench split --hosts devices,control: dm_sim and camera_sim each on a host of
    # its own, the estimator, the controller and the recorder on a third
    from darkhole_ros.optics import load_config
    from darkhole_ros.wfsc import load_wfsc_config

    command = [sys.executable, "-m", "darkhole_ros.experiments.ros_run", "--out", str(tmp_path / "out"),
               "--domain-id", str(domain(28)), "--bench", "split", "--hosts", "devices,control",
               "--episodes", "1", "--seed-start", "4", "--steps", "3", "--timeout", "60"]
    process = subprocess.run(command, capture_output=True, text=True, timeout=180,
                             env=ros_environment())
    assert process.returncode == 0, process.stdout + process.stderr
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert_as_in_process(results["contrast"][0], load_config(), 4, 3, load_wfsc_config())
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    assert PREFIX not in listed


def run_across(hosts: VirtualHosts, out, domain_id: int, *arguments: str) -> subprocess.Popen:
    """``run_loop`` on the ``control`` host with bench_sim on ``bench`` (what ``--hosts`` does)."""
    from darkhole_ros.experiments.processes import HOSTS_ENV

    layout = {"discovery": SUBNET, "prefixes": {"bench_sim": hosts.exec_prefix("bench")}}
    env = dict(os.environ, **{DISCOVERY_RANGE: SUBNET, HOSTS_ENV: json.dumps(layout)})
    command = [*hosts.exec_prefix("control"), sys.executable, "-m", "darkhole_ros.experiments.ros_run",
               "--out", str(out), "--domain-id", str(domain_id), *arguments]
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_a_link_down_for_seconds_mid_run_delays_but_changes_nothing(tmp_path):
    import time

    from darkhole_ros.optics import load_config
    from darkhole_ros.wfsc import load_wfsc_config

    with VirtualHosts(["bench", "control"]) as hosts:
        process = run_across(hosts, tmp_path / "out", domain(25), "--episodes", "4", "--seed-start", "2",
                             "--steps", "30", "--timeout", "60")
        lines = []
        for line in process.stdout:
            lines.append(line)
            if line.startswith("seed 2:"):  # the first episode is done: pull the cable for 3 s
                hosts.link("bench", up=False)
                time.sleep(3.0)
                hosts.link("bench", up=True)
                break
        output = "".join(lines) + process.communicate(timeout=180)[0]
    assert process.returncode == 0, output
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["seeds"] == [2, 3, 4, 5]
    for seed, contrast in zip(results["seeds"], results["contrast"], strict=True):
        # no DM state twice, none out of order
        assert_as_in_process(contrast, load_config(), seed, 30, load_wfsc_config())


def test_a_link_down_longer_than_the_timeout_ends_the_run_with_one_line(tmp_path):
    with VirtualHosts(["bench", "control"]) as hosts:
        process = run_across(hosts, tmp_path / "out", domain(26), "--episodes", "50", "--steps", "30",
                             "--timeout", "4")
        for line in process.stdout:
            if line.startswith("seed 0:"):
                hosts.link("bench", up=False)
                break
        output = process.communicate(timeout=120)[0]
    assert process.returncode == 1, output
    (error,) = [line for line in output.splitlines() if line.startswith("run_loop: aborted")]
    assert "timed out" in error and "finished episode(s)" in error, error
    assert json.loads((tmp_path / "out" / "results.json").read_text())["seeds"][0] == 0
