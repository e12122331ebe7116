"""bench_sim over ROS: one stamped exposure per DM state, bad commands rejected with the
DM unchanged, clamping with a saturation report, lifecycle start-up, and a consumer fed
an image of the wrong encoding."""

import numpy as np
import pytest
from conftest import domain, params_args
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from sensor_msgs.msg import Image, JointState

from darkhole_ros.nodes.contract import TOPICS, joint_state, reader_qos, stamp_key
from darkhole_ros.optics import load_config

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


def command(client, publisher, values):
    """Publish a stamped correction and return it."""
    message = joint_state(client.get_clock().now().to_msg(), [], values)
    publisher.publish(message)
    return message


@pytest.mark.parametrize("ros", [domain(1)], indirect=True)
def test_bad_commands_are_rejected_and_strokes_clamped(ros):
    group, client = ros
    bench = client.start("bench_sim", params_args())
    controller = client.start("efc_controller", params_args())
    images, surfaces = listen(client, "camera/image", Image), listen(client, "dm/surface", JointState)
    saturation = listen(client, "dm/saturation", JointState)
    correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
    client.wait_for(lambda: correction.get_subscription_count() > 0 and surfaces.matched
                    and images.matched and saturation.matched, 30,
                    "bench surface")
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


@pytest.mark.parametrize("ros", [domain(2)], indirect=True)
def test_lifecycle_without_autostart_waits_for_activation(ros):
    group, client = ros
    bench = group.start("bench_sim", params_args("autostart:=false"))
    surfaces = listen(client, "dm/surface", JointState)
    correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
    change = client.create_client(ChangeState, "bench_sim/change_state")
    client.wait_for(change.service_is_ready, 30, "lifecycle service")
    assert not surfaces  # unconfigured: no DM state published
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        future = change.call_async(ChangeState.Request(transition=Transition(id=transition)))
        client.wait_for(future.done, 30, f"transition {transition}")
        assert future.result().success
    client.wait_for(lambda: surfaces, 30, "surface after activation")
    np.testing.assert_array_equal(surfaces[-1].position, np.zeros(62))
    deactivate = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE))
    future = change.call_async(deactivate)
    client.wait_for(future.done, 30, "deactivation")
    client.wait_for(lambda: correction.get_subscription_count() > 0, 30, "bench subscription")
    correction.publish(joint_state(client.get_clock().now().to_msg(), [], np.full(62, 1e-9)))
    client.wait_for(lambda: "command ignored, bench_sim is not active" in bench.output(), 30, "inactive log")
    assert len(surfaces) == 1
