"""Controllers over ROS: switching the active controller between episodes (EFC, then the
SAC policy, each matching its in-process loop), killing the active controller
mid-episode (the bench stays up, the restarted controller resumes, the bag reads back), and
malformed inputs (dropped with a log line, never a crash, even latched after a restart)."""

from collections import Counter

import numpy as np
import pytest
import torch
from conftest import bags, params_args
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import JointState

from darkhole_ros.nodes.contract import (
    TOPICS,
    actuator_names,
    array_to_image,
    joint_state,
    reader_qos,
    record_values,
    stamp_key,
)
from darkhole_ros.optics import Bench, BenchConfig, load_config
from darkhole_ros.rl import DarkHoleEnv, PolicyController, RLConfig
from darkhole_ros.rl.config import load_sac_config, sac_config_from_dict
from darkhole_ros.rl.episode import run_policy_episode
from darkhole_ros.rl.policy import attach_metadata
from darkhole_ros.rl.training import make_sac
from darkhole_ros.wfsc import WfscConfig, load_wfsc_config, run_episode, synthetic_model

STEPS = 3


def in_process(controller=None, seed=0):
    bench = Bench(load_config("config/bench.yaml"))
    config = load_wfsc_config("config/wfsc.yaml")
    if controller is None:
        return run_episode(bench, "pwp", seed, STEPS, config).contrast
    return run_policy_episode(bench, controller, seed, STEPS, config).contrast


@pytest.fixture
def policy_file(tmp_path):
    """A small SAC policy whose actor is nudged away from 'exactly EFC'."""
    data = load_sac_config("config/sac.yaml").to_dict()
    data.update(buffer_size=400, learning_starts=60, batch_size=32)
    model = make_sac(DarkHoleEnv(), sac_config_from_dict(data), RLConfig(), seed=0)
    with torch.no_grad():
        model.actor.mu.bias.fill_(0.05)
    attach_metadata(model, BenchConfig(), WfscConfig(), RLConfig())
    model.save(tmp_path / "policy.zip")
    return tmp_path / "policy.zip"


@pytest.mark.parametrize("ros", [21], indirect=True)
def test_switching_the_active_controller_between_episodes(ros, policy_file):
    _, client = ros
    client.start("bench_sim", params_args())
    client.start("pwp_estimator", params_args(f"wfsc.steps:={STEPS}"))
    client.start("efc_controller", params_args("active:=true"))
    client.start("rl_policy", params_args("active:=false", f"policy:={policy_file}"))
    efc = client.run_episode(seed=7, steps=STEPS)
    client.set_active("efc_controller", False)
    client.set_active("rl_policy", True)
    rl = client.run_episode(seed=7, steps=STEPS)
    np.testing.assert_allclose(efc, in_process(seed=7), rtol=1e-6)
    reference = in_process(PolicyController.load(policy_file), seed=7)
    np.testing.assert_allclose(rl, reference, rtol=1e-6)
    assert not np.allclose(rl, efc, rtol=1e-3)  # the policy, not EFC, drove episode 2


@pytest.mark.parametrize("ros", [22], indirect=True)
def test_killing_the_active_controller_mid_episode(ros, tmp_path):
    group, client = ros
    steps = 5
    bench = client.start("bench_sim", params_args())
    client.start("pwp_estimator", params_args(f"wfsc.steps:={steps}"))
    controller = client.start("efc_controller", params_args())
    recorder = client.start("episode_recorder", ["-p", f"output:={tmp_path / 'rec'}"])
    # Step 1's record proves the controller has acted once; kill it from there on.
    records = client.records
    client.run_episode(seed=3, steps=0)  # returns at step 0; the loop goes on
    client.wait_for(lambda: any(record_values(r)["step"] == 1 for r in records), 60, "step 1")
    controller.kill()
    assert bench.alive
    client.start("efc_controller", params_args())
    client.wait_for(lambda: record_values(records[-1])["step"] == steps, 60, "final step")
    history = [(record_values(r)["step"], record_values(r)["contrast"]) for r in records]
    assert record_values(records[-1])["contrast"] < 1e-9 and bench.alive, history  # (step, contrast)
    client.close_bags()  # as run_loop does: the recorder first takes what is still in flight
    recorder.stop()
    counts = Counter()
    for path in bags(tmp_path / "rec"):
        with Reader(path) as reader:
            counts.update(connection.topic for connection, _, _ in reader.messages())
    # Readable, with every step; the restarted controller's first corrections may precede
    # the recorder's discovery of that new process, so they are not all required.
    assert counts["/wfsc/step"] >= steps + 1 and counts["/dm/correction"] >= 1


@pytest.mark.parametrize("ros", [23], indirect=True)
def test_a_correction_waits_for_the_dm_driver_not_for_any_listener(ros):
    """A restarted controller's writer may match the recorder seconds before the bench: a
    command published then would reach the recorder only and the loop would stall."""
    group, client = ros
    model = synthetic_model(load_config("config/bench.yaml"))
    shape, n = model.dark_hole.shape, model.n_actuators
    efc = client.start("efc_controller", params_args())
    publishers, corrections, proposals = upstream(client)
    client.wait_matched()
    step_names = ["step", "contrast", *actuator_names(n)]
    estimate_set(client, publishers, shape, step_names, [0, 1e-6, *np.zeros(n)], np.zeros(n))
    client.wait_for(lambda: len(proposals) == 1, 30, "the controller's proposal")
    client.wait_for(lambda: "no DM driver" in efc.output(), 30, "the held command's warning")
    assert corrections == []  # a listener, not the driver: the command is held
    client.create_publisher(JointState, "dm/surface", TOPICS["dm/surface"][1])  # the driver appears
    client.wait_for(lambda: len(corrections) == 1, 30, "the held correction")
    assert efc.alive


def upstream(client):
    """The client in the estimator's place: publishers of what pwp_estimator and efc_controller
    publish, and the lists the controllers' corrections and proposals arrive in."""
    topics = ("wfsc/estimate", "wfsc/valid", "wfsc/conditioning", "wfsc/science", "efc/proposal", "wfsc/step")
    publishers = {topic: client.create_publisher(TOPICS[topic][0], topic, TOPICS[topic][1])
                  for topic in topics}
    corrections, proposals = [], []
    client.create_subscription(JointState, "dm/correction", corrections.append, reader_qos("dm/correction"))
    client.create_subscription(JointState, "efc/proposal", proposals.append, reader_qos("efc/proposal"))
    return publishers, corrections, proposals


def estimate_set(client, publishers, shape, step_names, step_values, proposal):
    """Publish one stamp's estimate, valid map, conditioning, science image, step record and
    EFC increment (what pwp_estimator and efc_controller publish) and return the stamp."""
    stamp = client.get_clock().now().to_msg()
    images = {"wfsc/estimate": (np.zeros((*shape, 2)), "64FC2"), "wfsc/valid": (np.full(shape, 255), "mono8"),
              "wfsc/conditioning": (np.ones(shape), "64FC1"), "wfsc/science": (np.full(shape, 1e-6), "32FC1")}
    for topic, (array, encoding) in images.items():
        publishers[topic].publish(array_to_image(array, stamp, encoding))
    publishers["efc/proposal"].publish(joint_state(stamp, [], proposal))
    publishers["wfsc/step"].publish(joint_state(stamp, step_names, step_values))
    return stamp


@pytest.mark.parametrize("ros", [44], indirect=True)
def test_controllers_drop_malformed_inputs_even_latched_after_a_restart(ros):
    group, client = ros
    model = synthetic_model(load_config("config/bench.yaml"))
    shape, n = model.dark_hole.shape, model.n_actuators
    step_names = ["step", "contrast", *actuator_names(n)]
    efc = client.start("efc_controller", params_args())
    rl = client.start("rl_policy", params_args("active:=true"))
    publishers, corrections, proposals = upstream(client)
    client.create_publisher(JointState, "dm/surface", TOPICS["dm/surface"][1])  # the client is the DM driver
    client.wait_matched()
    bad = [((10, 10), step_names, [0, 1e-6, *np.zeros(n)], np.zeros(n)),  # a 10x10 estimate
           (shape, step_names, [float("nan"), 1e-6, *np.zeros(n)], np.zeros(n)),  # a NaN step
           (shape, step_names, [1.5, 1e-6, *np.zeros(n)], np.zeros(n)),  # a fractional step
           (shape, [], [], np.full(n, np.nan))]  # no names (and a NaN proposal)
    for case in bad:
        estimate_set(client, publishers, *case)

    def dropped(process, count):
        return lambda: process.output().count("message dropped") >= count
    client.wait_for(dropped(efc, 3), 30, "efc_controller to drop the bad step records")
    client.wait_for(dropped(rl, 4 + 3), 30, "rl_policy to drop the bad images, records and proposal")
    assert efc.alive and rl.alive
    # restarted, the controller first receives the latched bad record, and survives it
    efc.kill()
    efc = client.start("efc_controller", params_args())
    client.wait_for(dropped(efc, 4), 30, "the restarted efc_controller to drop the latched bad record")
    good = estimate_set(client, publishers, shape, step_names, [0, 1e-6, *np.zeros(n)], np.zeros(n))
    client.wait_for(lambda: any(stamp_key(p.header.stamp) == stamp_key(good) for p in proposals), 30,
                    "the proposal of a good estimate")
    client.wait_for(lambda: len(corrections) >= 2, 30, "a correction from each controller")
    assert efc.alive and rl.alive and "Traceback" not in efc.output() + rl.output()


@pytest.mark.parametrize("ros", [6], indirect=True)
def test_rl_policy_says_the_shipped_policy_is_pwp_efc(ros, policy_file):
    _, client = ros
    shipped = client.start("rl_policy", params_args())
    line = "its actor is zero, so every increment is exactly PWP+EFC's"
    client.wait_for(lambda: "policy loaded: shipped default" in shipped.output(), 30, "the start line")
    assert line in shipped.output()
    assert PolicyController.load(None).model.actor.mu.weight.abs().max() == 0  # what the line claims
    output = shipped.output()
    shipped.stop()  # the same node name and log file: one at a time
    nudged = ros[0].start("rl_policy", params_args(f"policy:={policy_file}"))
    loaded = f"policy loaded: {policy_file}"
    client.wait_for(lambda: loaded in nudged.output(), 60, "the nudged policy's start line")
    assert line in output and line not in nudged.output().split(loaded)[1].splitlines()[0]
