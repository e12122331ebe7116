"""The recorder over ROS: every ``dm/surface`` of a command burst kept, one complete bag per
episode that survives a SIGKILL of the recorder, the publishers' QoS in the metadata, and
malformed episode markers recorded without a crash."""

import os
import signal
import time
from collections import Counter

import numpy as np
import pytest
import yaml
from conftest import bags, domain, params_args, ros_domain
from rclpy.duration import Duration
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import UInt32

from darkhole_ros.nodes.contract import (
    TOPICS,
    array_to_image,
    joint_state,
    reader_qos,
    record_values,
    stamp_nanoseconds,
    step_message,
)
from darkhole_ros.nodes.runtime import StateSender

BURST = 2000


def topic_counts(path):
    with Reader(path) as reader:
        return Counter(connection.topic for connection, _, _ in reader.messages())


def reset(client, seed):
    """Publish ``bench/reset`` and wait for the episode marker it causes."""
    publisher = client.create_publisher(UInt32, "bench/reset", TOPICS["bench/reset"][1])
    requested = client.get_clock().now().nanoseconds
    client.wait_for(lambda: publisher.get_subscription_count() > 0, 30, "bench/reset subscriber")
    publisher.publish(UInt32(data=seed))

    def started():
        return any(record_values(m)["seed"] == seed and stamp_nanoseconds(m.header.stamp) >= requested
                   for m in client.episodes)
    client.wait_for(started, 30, f"episode marker of seed {seed}")


def recorder_and_writer(client, output, topic):
    """The recorder, started into ``output``, and a contract writer of ``topic`` in the client,
    matched on both sides: a latched writer keeps one sample, so what it sent before the
    recorder's reader matched it would be lost (under load the sides match seconds apart)."""
    recorder = client.start("episode_recorder", ["-p", f"output:={output}"])
    writer = client.create_publisher(TOPICS[topic][0], topic, TOPICS[topic][1])
    client.wait_matched()
    return recorder, writer


@pytest.fixture(scope="module")
def burst(tmp_path_factory):
    """bench_sim and the recorder, a reset, then ``BURST`` corrections as fast as the test
    process can publish, all exposed; the recorder stopped: ``(its output, its exit status)``."""
    output = tmp_path_factory.mktemp("burst")
    with ros_domain(domain(40), output / "logs") as (_, client):
        client.start("bench_sim", params_args())
        recorder = client.start("episode_recorder", ["-p", f"output:={output}"])
        images = []
        client.create_subscription(Image, "camera/image", images.append, reader_qos("camera/image"))
        correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
        client.wait_matched()
        reset(client, 1)
        first = client.get_clock().now().to_msg()
        for index in range(BURST):
            values = np.full(62, 1e-10 * (index % 7))
            correction.publish(joint_state(client.get_clock().now().to_msg(), [], values))
        client.wait_for(lambda: sum(stamp_nanoseconds(m.header.stamp) >= stamp_nanoseconds(first)
                                    for m in images) == BURST, 60, f"{BURST} exposures")
        return output, recorder.stop()


def test_recorder_keeps_every_surface_of_a_command_burst(burst):
    output, status = burst
    assert status == 0
    counts = sum((topic_counts(path) for path in bags(output)), Counter())
    assert counts["/dm/correction"] == BURST
    assert counts["/dm/surface"] == counts["/camera/image"] >= BURST + 1, counts  # + the reset state


@pytest.mark.parametrize("ros", [41], indirect=True)
def test_finished_episodes_survive_a_sigkill_of_the_recorder(ros, tmp_path):
    _, client = ros
    steps = 2
    client.start("bench_sim", params_args())
    client.start("pwp_estimator", params_args(f"wfsc.steps:={steps}"))
    client.start("efc_controller", params_args())
    recorder = client.start("episode_recorder", ["-p", f"output:={tmp_path}"])
    for seed in (3, 4):
        client.run_episode(seed, steps)
    client.run_episode(5, 0)  # the third episode is under way: the first two are finished
    second = tmp_path / "bag" / "episode_001_seed_4"
    client.wait_for(lambda: (second / "metadata.yaml").exists(), 30, "the second episode's bag closed")
    recorder.kill()
    listed = yaml.safe_load((tmp_path / "episodes.yaml").read_text())["episodes"]
    assert [(e["seed"], e["bags"]) for e in listed] == [
        (3, ["bag/episode_000_seed_3"]), (4, ["bag/episode_001_seed_4"]), (5, ["bag/episode_002_seed_5"])]
    for entry in listed[:2]:
        counts = topic_counts(tmp_path / entry["bags"][0])
        assert counts["/bench/episode"] == 1 and counts["/wfsc/step"] == steps + 1, counts
        assert counts["/camera/image"] == counts["/dm/surface"] == 5 * steps + 1, counts
        assert counts["/dm/probe"] == 4 * steps and counts["/dm/correction"] == steps, counts
    # the episode in progress at the kill is the only bag without its metadata
    assert [path.name for path in bags(tmp_path) if not (path / "metadata.yaml").exists()] == [
        "episode_002_seed_5"]


def test_bags_carry_the_publishers_qos(burst):
    # the burst's recording: bench_sim's topics and the contract's others, one connection each
    output, status = burst
    assert status == 0
    with Reader(bags(output)[-1]) as reader:
        offered = {c.topic.lstrip("/"): c.ext.offered_qos_profiles for c in reader.connections}
    assert offered.keys() == TOPICS.keys()
    for topic, (_, qos, _) in TOPICS.items():
        (profile,) = offered[topic]
        assert (profile.history.name, profile.depth, profile.reliability.name, profile.durability.name) == (
            qos.history.name, qos.depth, qos.reliability.name, qos.durability.name), topic
    assert offered["bench/episode"][0].durability.name == "TRANSIENT_LOCAL"


@pytest.mark.parametrize("ros", [43], indirect=True)
def test_recorder_records_malformed_markers_and_refuses_an_existing_bag(ros, tmp_path):
    group, client = ros
    recorder, marker = recorder_and_writer(client, tmp_path, "bench/episode")
    now = client.get_clock().now().to_msg()
    for names, values in ((["seed"], [float("nan")]), ([], []), (["seed"], [-1.0]), (["seed"], [2.5])):
        marker.publish(joint_state(now, names, values))
    marker.publish(joint_state(client.get_clock().now().to_msg(), ["seed"], [6.0]))
    client.wait_for(lambda: (tmp_path / "episodes.yaml").exists(), 30, "the valid marker listed")
    assert recorder.alive and recorder.stop() == 0
    assert [path.name for path in bags(tmp_path)] == ["before_first_episode", "episode_000_seed_6"]
    assert topic_counts(bags(tmp_path)[0])["/bench/episode"] == 4
    assert "no new episode" in recorder.output()
    again = group.start("episode_recorder", ["-p", f"output:={tmp_path}"])
    assert again.popen.wait(30) == 1
    assert "exists; give a new folder" in again.output() and "Traceback" not in again.output()


@pytest.mark.parametrize("ros", [61], indirect=True)
def test_the_reset_state_taken_before_its_marker_goes_into_the_new_episode(ros, tmp_path):
    """The recorder takes each writer's samples as they come: the reset state's surface and
    image (the marker's stamp) may be taken before the marker itself (here 0.5 s before), and
    even before the recorder takes the reset (its callbacks lag); a late image of the episode
    before, taken meanwhile, still goes into that episode's bag."""
    _, client = ros
    recorder = client.start("episode_recorder", ["-p", f"output:={tmp_path}", "-p", "marker_wait:=2.0",
                                                 "-p", "idle_close:=30.0"])
    publishers = {topic: client.create_publisher(TOPICS[topic][0], topic, TOPICS[topic][1])
                  for topic in ("bench/reset", "bench/episode", "dm/surface", "camera/image")}
    client.wait_matched()
    now = client.get_clock().now

    def episode(seed, state_before_reset):
        """A reset, the reset state, its marker 0.5 s later. With ``state_before_reset`` the
        state is stamped before the reset is sent (so before the recorder takes it), and an
        image of the episode before is stamped just before it and sent after the reset."""
        late, state = now().to_msg(), (now() + Duration(nanoseconds=1000)).to_msg()
        publishers["bench/reset"].publish(UInt32(data=seed))
        time.sleep(0.2)  # the bench receives the reset before it makes the state
        if state_before_reset:
            publishers["camera/image"].publish(array_to_image(np.zeros((48, 48)), late, "32FC1"))
        else:
            state = now().to_msg()
        publishers["dm/surface"].publish(joint_state(state, [], np.zeros(62), "reset"))
        publishers["camera/image"].publish(array_to_image(np.zeros((48, 48)), state, "32FC1"))
        time.sleep(0.5)  # the marker well after its state
        publishers["bench/episode"].publish(joint_state(state, ["seed"], [float(seed)]))
        listed = tmp_path / "episodes.yaml"
        client.wait_for(lambda: listed.exists() and f"seed: {seed}" in listed.read_text(), 30,
                        f"episode {seed} listed")

    episode(9, state_before_reset=False)
    episode(11, state_before_reset=True)
    # a reset the bench ignores (no marker): what follows it is filed after marker_wait
    publishers["bench/reset"].publish(UInt32(data=10))
    publishers["dm/surface"].publish(joint_state(now().to_msg(), [], np.zeros(62)))
    time.sleep(3.0)  # past marker_wait
    assert recorder.stop() == 0
    assert [path.name for path in bags(tmp_path)] == ["episode_000_seed_9", "episode_001_seed_11"]
    counts = [topic_counts(path) for path in bags(tmp_path)]
    assert counts[0] == {"/bench/reset": 1, "/bench/episode": 1, "/dm/surface": 1, "/camera/image": 2}, counts
    assert counts[1] == {"/bench/reset": 2, "/bench/episode": 1, "/dm/surface": 2, "/camera/image": 1}, counts


LATCHED_BURST = 500


@pytest.mark.parametrize("ros", [45], indirect=True)
def test_recorder_keeps_every_latched_state_of_a_burst(ros, tmp_path):
    # Written with a bare publish, 4 of 6 such bursts lost 7 to 215 of the 500 states: the
    # KEEP_LAST 1 writer replaces a state before the recorder has it
    _, client = ros
    recorder, writer = recorder_and_writer(client, tmp_path, "wfsc/step")
    states = StateSender(client)
    for step in range(LATCHED_BURST):
        states.publish(writer, step_message(client.get_clock().now().to_msg(), step, 1e-8, np.zeros(62)))
    assert recorder.stop() == 0
    counts = sum((topic_counts(path) for path in bags(tmp_path)), Counter())
    assert counts["/wfsc/step"] == LATCHED_BURST, counts


@pytest.mark.parametrize("ros", [46], indirect=True)
def test_a_stopped_reader_stalls_latched_writes_once_per_change_of_readers(ros, tmp_path):
    _, client = ros
    recorder, writer = recorder_and_writer(client, tmp_path, "wfsc/step")
    waits = []
    wait = writer.wait_for_all_acked
    writer.wait_for_all_acked = lambda timeout: waits.append(wait(timeout)) or waits[-1]
    states = StateSender(client, ack_wait=0.5)

    def publish(count):
        for step in range(count):
            states.publish(writer, step_message(client.get_clock().now().to_msg(), step, 1e-8, np.zeros(62)))

    os.kill(recorder.popen.pid, signal.SIGSTOP)  # matched, but acknowledges nothing
    try:
        publish(4)
        assert waits == [True, False]  # nothing to wait for, then one timeout, then no wait
        readers = writer.get_subscription_count()  # the recorder and the client's own
        client.create_subscription(JointState, "wfsc/step", lambda message: None, reader_qos("wfsc/step"))
        client.wait_for(lambda: writer.get_subscription_count() == readers + 1, 30, "one more reader matched")
        publish(2)
        assert waits == [True, False, False]  # a new reader: waited again, the stopped one still silent
    finally:
        os.kill(recorder.popen.pid, signal.SIGCONT)


@pytest.mark.parametrize("ros", [52], indirect=True)
def test_states_a_stopped_recorder_missed_are_repaired_before_it_would_close_its_bag(ros, tmp_path):
    # The project's Fast DDS profile (environment.DDS_PROFILE): a reliable writer repairs a missed
    # sample at its next heartbeat, 100 ms there; at Fast DDS's default 3 s the same repair took
    # 2.4 s here, longer than the recorder's idle_close (2 s), so its bag split and the loop stalled
    _, client = ros
    recorder, writer = recorder_and_writer(client, tmp_path, "wfsc/conditioning")
    os.kill(recorder.popen.pid, signal.SIGSTOP)
    try:
        for _ in range(2000):  # more than its shared-memory segment holds: samples are dropped
            writer.publish(array_to_image(np.ones((48, 48)), client.get_clock().now().to_msg(), "64FC1"))
    finally:
        os.kill(recorder.popen.pid, signal.SIGCONT)
    idle_close = 2.0  # the recorder's default
    assert writer.wait_for_all_acked(Duration(seconds=idle_close))
    assert recorder.stop() == 0
