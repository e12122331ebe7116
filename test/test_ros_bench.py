"""bench_sim over ROS: one stamped exposure per DM state, bad commands rejected with the
DM unchanged, clamping with a saturation report, lifecycle start-up and release, stamps
owned by the bench, no DM state before the first reset, and a consumer fed an image of
the wrong encoding; the same from ``dm_sim`` + ``camera_sim``, the bench as two devices."""

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from conftest import assert_as_in_process, change_state, domain, lifecycle_state, params_args
from lifecycle_msgs.msg import Transition
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import UInt32

from darkhole_ros.environment import ros_environment
from darkhole_ros.nodes.contract import (
    TOPICS,
    image_to_array,
    joint_state,
    reader_qos,
    record_values,
    stamp_key,
    stamp_nanoseconds,
)
from darkhole_ros.optics import Bench, load_config
from darkhole_ros.wfsc import load_wfsc_config

MAX_STROKE = load_config("config/bench.yaml").dm.max_stroke


class Listener(list):
    """Received messages of a topic (fills while the client spins)."""

    def __init__(self, client, topic, message_type):
        super().__init__()
        self.subscription = client.create_subscription(message_type, topic, self.append, reader_qos(topic))

    @property
    def matched(self) -> bool:
        """Whether this subscription is matched with a publisher (so none of its messages is lost)."""
        return self.subscription.get_publisher_count() > 0


def listen(client, topic, message_type):
    return Listener(client, topic, message_type)


def exposed(received, message):
    """Whether a message stamped like ``message`` (an exposure, a surface) has arrived."""
    return any(stamp_key(r.header.stamp) == stamp_key(message.header.stamp) for r in received)


def command(client, publisher, values, stamp=None):
    """Publish a correction stamped ``stamp`` (default: now) and return it."""
    message = joint_state(stamp or client.get_clock().now().to_msg(), [], values)
    publisher.publish(message)
    return message


def reset(client, surfaces, seed=0):
    """Reset the bench with ``seed`` and wait for the surface of the new state."""
    publisher = client.create_publisher(UInt32, "bench/reset", TOPICS["bench/reset"][1])
    client.wait_for(lambda: publisher.get_subscription_count() > 0, 30, "bench/reset subscriber")
    count = len(surfaces)
    publisher.publish(UInt32(data=seed))
    client.wait_for(lambda: len(surfaces) > count, 30, f"surface after the reset {seed}")
    client.destroy_publisher(publisher)
    return surfaces[-1]


@pytest.mark.parametrize("ros", [1], indirect=True)
def test_bad_commands_are_rejected_and_strokes_clamped(ros):
    group, client = ros
    bench = client.start("bench_sim", params_args())
    controller = client.start("efc_controller", params_args())
    images, surfaces = listen(client, "camera/image", Image), listen(client, "dm/surface", JointState)
    saturation = listen(client, "dm/saturation", JointState)
    correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
    client.wait_for(lambda: correction.get_subscription_count() > 0 and surfaces.matched
                    and images.matched and saturation.matched, 30, "bench topics")
    reset(client, surfaces)
    good = np.full(62, 1e-9)
    for _ in range(10):  # until the bench has matched our image subscription too
        first = command(client, correction, good)
        try:
            client.wait_for(lambda command=first: exposed(images, command), 3, "first exposure")
            break
        except TimeoutError:
            continue
    # Wrong length, NaN, wrong actuator names: logged, no exposure, DM unchanged.
    command(client, correction, good[:61])
    command(client, correction, np.where(np.arange(62) == 5, np.nan, good))
    correction.publish(JointState(name=[f"x{i}" for i in range(62)], position=list(good)))
    beyond = good.copy()
    beyond[[3, 7]] = [3 * MAX_STROKE, -2 * MAX_STROKE]
    clamped = command(client, correction, beyond)
    # Topics are not ordered relative to each other: wait for the image and the surface.
    client.wait_for(lambda: exposed(images, clamped) and exposed(surfaces, clamped) and saturation, 30,
                    "exposure and surface of the clamped state")
    log = bench.output()
    assert "command rejected, DM unchanged: expected 62 values" in log
    assert "command rejected, DM unchanged: contains NaN" in log
    assert "command rejected, DM unchanged: actuator names" in log
    assert "DM saturation: 2 actuator(s) clamped" in log
    # Exactly one exposure per accepted state, stamped like its command and its surface.
    keys = [stamp_key(i.header.stamp) for i in images]
    after = keys[keys.index(stamp_key(first.header.stamp)):]
    assert after == [stamp_key(first.header.stamp), stamp_key(clamped.header.stamp)]
    assert [stamp_key(s.header.stamp) for s in surfaces[-2:]] == after
    np.testing.assert_array_equal(surfaces[-2].position, good)
    np.testing.assert_array_equal(surfaces[-1].position, np.clip(beyond, -MAX_STROKE, MAX_STROKE))
    assert list(saturation[-1].name) == ["act_03", "act_07"]
    np.testing.assert_array_equal(saturation[-1].position, beyond[[3, 7]])
    # A consumer given an image of the wrong encoding logs it and stays up.
    wrong = client.create_publisher(Image, "wfsc/estimate", TOPICS["wfsc/estimate"][1])
    client.wait_for(lambda: wrong.get_subscription_count() > 0, 30, "controller estimate subscription")
    wrong.publish(Image(height=48, width=48, encoding="rgb8", step=144, data=bytes(48 * 144)))
    client.wait_for(lambda: "image encoding 'rgb8' not accepted" in controller.output(), 30, "log line")
    assert bench.alive and controller.alive


@pytest.mark.parametrize("ros", [20], indirect=True)
def test_the_two_devices_expose_each_dm_state_once_and_drop_what_they_cannot_use(ros):
    _, client = ros
    dm = client.start("dm_sim", params_args())
    camera = client.start("camera_sim", params_args())
    images, surfaces = listen(client, "camera/image", Image), listen(client, "dm/surface", JointState)
    probe = client.create_publisher(JointState, "dm/probe", TOPICS["dm/probe"][1])
    client.wait_matched(30)  # both sides of every pair: no reply is lost to a writer not yet matched
    client.wait_for(lambda: probe.get_subscription_count() > 0, 30, "dm_sim's dm/probe reader")
    flat = reset(client, surfaces, seed=3)
    offset = np.full(62, 2e-9)
    probed = command(client, probe, offset)
    command(client, probe, offset[:61])  # rejected by dm_sim: no DM state, no exposure
    client.wait_for(lambda: exposed(images, flat) and exposed(images, probed) and exposed(surfaces, probed),
                    30, "the exposures of the reset and of the probe")
    # one exposure per DM state, stamped like the surface (from the other process), which names its cause
    assert [stamp_key(i.header.stamp) for i in images] == [stamp_key(s.header.stamp) for s in surfaces]
    assert [s.header.frame_id for s in surfaces] == ["reset", "probe"]
    bench = Bench(load_config("config/bench.yaml"))
    bench.reset(seed=3)
    for image, surface in zip(images, (np.zeros(62), offset), strict=True):
        np.testing.assert_allclose(image_to_array(image, ["32FC1"]), bench.image(surface), rtol=1e-6)
    # a surface whose frame_id names no cause is dropped by camera_sim with one line
    stray = client.create_publisher(JointState, "dm/surface", TOPICS["dm/surface"][1])
    client.wait_for(lambda: stray.get_subscription_count() > 1, 30, "camera_sim's dm/surface reader")
    stray.publish(joint_state(client.get_clock().now().to_msg(), [], offset, frame_id="bogus"))
    client.wait_for(lambda: "dm/surface: message dropped: frame_id 'bogus'" in camera.output(), 30,
                    "camera_sim's log line")
    assert "dm/probe: command rejected, DM unchanged: expected 62 values" in dm.output()
    assert len(images) == 2 and dm.alive and camera.alive


@pytest.mark.parametrize("ros", [2], indirect=True)
def test_lifecycle_without_autostart_waits_for_activation(ros):
    group, client = ros
    bench = group.start("bench_sim", params_args("autostart:=false"))
    surfaces = listen(client, "dm/surface", JointState)
    correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
    assert lifecycle_state(client, "bench_sim") == "unconfigured"
    assert not surfaces  # unconfigured: no DM state published
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        assert change_state(client, "bench_sim", transition)
    np.testing.assert_array_equal(reset(client, surfaces).position, np.zeros(62))
    assert change_state(client, "bench_sim", Transition.TRANSITION_DEACTIVATE)
    client.wait_for(lambda: correction.get_subscription_count() > 0, 30, "bench subscription")
    correction.publish(joint_state(client.get_clock().now().to_msg(), [], np.full(62, 1e-9)))
    client.wait_for(lambda: "command ignored, bench_sim is not active" in bench.output(), 30, "inactive log")
    assert len(surfaces) == 1


def released(client):
    """Whether no node drives the DM or the camera: no command or reset subscriber, no
    surface or image publisher in the graph."""
    inputs, outputs = ("dm/correction", "dm/probe", "bench/reset"), ("dm/surface", "camera/image")
    return all(client.count_subscribers(topic) == 0 for topic in inputs) \
        and all(client.count_publishers(topic) == 0 for topic in outputs)


@pytest.mark.parametrize("ros", [30], indirect=True)
def test_cleanup_and_shutdown_from_active_release_the_dm_and_camera(ros):
    group, client = ros
    bench = group.start("bench_sim", params_args("autostart:=false"))
    surfaces = listen(client, "dm/surface", JointState)
    for transition in ("CONFIGURE", "ACTIVATE", "DEACTIVATE", "CLEANUP"):
        assert change_state(client, "bench_sim", getattr(Transition, f"TRANSITION_{transition}"))
        if transition == "ACTIVATE":
            reset(client, surfaces, seed=1)
    client.wait_for(lambda: released(client), 30, "the DM and camera released by cleanup")
    assert lifecycle_state(client, "bench_sim") == "unconfigured"
    # Configure again (a new model), activate, a new episode, then shut down from active.
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        assert change_state(client, "bench_sim", transition)
    reset(client, surfaces, seed=2)
    assert change_state(client, "bench_sim", Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert lifecycle_state(client, "bench_sim") == "finalized"
    client.wait_for(lambda: released(client), 30, "the DM and camera released by shutdown")
    assert "finalized: DM and camera released" in bench.output() and bench.alive


@pytest.mark.parametrize("ros", [34], indirect=True)
def test_a_command_stamp_never_moves_the_bench_stamps(ros):
    _, client = ros
    bench = client.start("bench_sim", params_args())
    surfaces = listen(client, "dm/surface", JointState)
    correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
    client.wait_for(lambda: correction.get_subscription_count() > 0 and surfaces.matched, 30, "bench topics")
    first = reset(client, surfaces, seed=1)
    count = len(surfaces)
    command(client, correction, np.zeros(62), stamp=Time(sec=2**31 - 1))  # far ahead of the bench clock
    client.wait_for(lambda: len(surfaces) > count, 30, "surface of the far-future command")
    ahead = surfaces[-1]
    assert stamp_nanoseconds(first.header.stamp) < stamp_nanoseconds(ahead.header.stamp) \
        <= client.get_clock().now().nanoseconds
    # A command on the bench's clock still names its state (the probe handshake) ...
    named = command(client, correction, np.full(62, 1e-9))
    client.wait_for(lambda: exposed(surfaces, named), 30, "surface stamped like the command")
    # ... and a reset starts at the bench's clock, not behind the future stamp.
    before = client.get_clock().now().nanoseconds
    after_reset = reset(client, surfaces, seed=2)
    assert before <= stamp_nanoseconds(after_reset.header.stamp) <= client.get_clock().now().nanoseconds
    assert "is ahead of the bench clock" in bench.output()


@pytest.mark.parametrize("ros", [37], indirect=True)
def test_the_loop_after_a_far_future_command_matches_the_in_process_loop(ros):
    _, client = ros
    client.start("bench_sim", params_args())
    client.start("pwp_estimator", params_args("wfsc.steps:=2"))  # then idle: no probe, no estimate
    client.start("efc_controller", params_args())
    client.run_episode(seed=1, steps=2)
    correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
    client.wait_for(lambda: correction.get_subscription_count() > 0, 30, "bench command subscription")
    count = len(client.records)
    command(client, correction, np.zeros(62), stamp=Time(sec=2**31 - 1))
    client.wait_for(lambda: len(client.records) > count, 30, "record of the far-future state")
    contrast = client.run_episode(seed=2, steps=2)
    assert_as_in_process(contrast, load_config("config/bench.yaml"), 2, 2,
                         load_wfsc_config("config/wfsc.yaml"))


@pytest.mark.parametrize("ros", [36], indirect=True)
def test_activation_publishes_no_dm_state_before_the_first_reset(ros):
    _, client = ros
    surfaces = listen(client, "dm/surface", JointState)
    correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
    bench = client.start("bench_sim", params_args())  # autostart: configured and active
    assert lifecycle_state(client, "bench_sim") == "active"
    client.wait_for(lambda: correction.get_subscription_count() > 0, 30, "bench command subscription")
    command(client, correction, np.full(62, 1e-9))
    client.wait_for(lambda: "command ignored, no DM state yet" in bench.output(), 30, "log line")
    state = reset(client, surfaces, seed=5)
    client.wait_for(lambda: client.episodes, 30, "bench/episode of the reset")
    # The latched topics deliver in publication order: an earlier state would come first.
    assert [record_values(e)["seed"] for e in client.episodes] == [5]
    assert [stamp_key(s.header.stamp) for s in surfaces] == [stamp_key(client.episodes[0].header.stamp)]
    np.testing.assert_array_equal(state.position, np.zeros(62))


HAND_RESET = ('ros2 topic pub --once -w 2 --keep-alive 3 --max-wait-time-secs 30 '
              '/bench/reset std_msgs/msg/UInt32 "{data: 3}"')


def test_every_document_gives_the_same_waiting_hand_reset():
    # a plain ``--once`` sends when the first subscriber (often the recorder) matches: lost
    from conftest import ROOT

    for path in ("README.md", "msg_docs/README.md", "launch/darkhole.launch.py"):
        text = " ".join((ROOT / path).read_text().replace("\\\n", " ").replace("`", " ").split())
        assert HAND_RESET in text, path
        assert "ros2 topic pub --once /bench/reset" not in text, path


@pytest.mark.parametrize("ros", [3], indirect=True)
def test_the_documented_hand_reset_reaches_bench_sim(ros, tmp_path):
    pytest.importorskip("ros2topic", reason="ros2cli is not installed (no PyPI wheel)")
    import shlex
    import subprocess
    import sys

    group, client = ros
    bench = client.start("bench_sim", params_args())
    client.start("episode_recorder", ["-p", f"output:={tmp_path / 'rec'}"])
    command = [sys.executable, "-c", "import sys; from ros2cli.cli import main; sys.exit(main())",
               *shlex.split(HAND_RESET)[1:]]
    done = subprocess.run(command, env=ros_environment(domain(3)), capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    client.wait_for(lambda: "reset: seed 3" in bench.output(), 30, "bench_sim's reset log line")


@pytest.mark.parametrize("ros", [7], indirect=True)
def test_a_node_the_project_starts_discovers_on_loopback_whatever_the_shell_says(ros, tmp_path, monkeypatch):
    """run_loop's processes get LOCALHOST (darkhole_ros.environment.ros_environment); a node started
    by hand keeps the range the user set (run_node)."""
    import os
    import time
    from pathlib import Path

    import rclpy

    from darkhole_ros.environment import DISCOVERY_RANGE
    from darkhole_ros.experiments.processes import ProcessGroup

    _, client = ros
    # the user's shell says OFF: a node that kept it would discover no peer at all (measured: no
    # match in 15 s, where a loopback node matches in under a second)
    monkeypatch.setenv(DISCOVERY_RANGE, "OFF")
    with ProcessGroup(ros_environment(domain(7)), tmp_path / "project") as project, \
            ProcessGroup(dict(os.environ, ROS_DOMAIN_ID=str(domain(7))), tmp_path / "by_hand") as by_hand:
        started = project.start("bench_sim", params_args())  # as run_loop starts it
        by_hand.start("camera_sim", params_args())  # as a user starts it: the shell's range kept
        client.wait_for(lambda: client.subscribed("bench_sim", "bench/reset"), 30, "bench_sim on loopback")
        environ = (Path("/proc") / str(started.popen.pid) / "environ").read_bytes().split(b"\0")
        assert f"{DISCOVERY_RANGE}=LOCALHOST".encode() in environ
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            rclpy.spin_once(client, timeout_sec=0.1)
        assert not client.subscribed("camera_sim", "dm/surface")  # the node started by hand kept OFF
        assert by_hand.processes["camera_sim"].alive
