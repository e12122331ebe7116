"""Controllers over ROS: switching the active controller between episodes (EFC, then the
SAC policy, each matching its in-process loop), and killing the active controller
mid-episode (the bench stays up, the restarted controller resumes, the bag reads back)."""

from collections import Counter

import numpy as np
import pytest
import torch
from conftest import domain, params_args
from rosbags.rosbag2 import Reader

from darkhole_ros.nodes.contract import record_values
from darkhole_ros.optics import Bench, BenchConfig, load_config
from darkhole_ros.rl import DarkHoleEnv, PolicyController, RLConfig
from darkhole_ros.rl.episode import run_policy_episode
from darkhole_ros.rl.policy import attach_metadata
from darkhole_ros.rl.training import load_sac_config, make_sac
from darkhole_ros.wfsc import WfscConfig, load_wfsc_config, run_episode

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
    config = load_sac_config("config/sac.yaml")
    config.update(buffer_size=400, learning_starts=60, batch_size=32)
    model = make_sac(DarkHoleEnv(), config, seed=0)
    with torch.no_grad():
        model.actor.mu.bias.fill_(0.05)
    attach_metadata(model, BenchConfig(), WfscConfig(), RLConfig())
    model.save(tmp_path / "policy.zip")
    return tmp_path / "policy.zip"


@pytest.mark.parametrize("ros", [domain(21)], indirect=True)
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


@pytest.mark.parametrize("ros", [domain(22)], indirect=True)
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
    recorder.stop()
    with Reader(tmp_path / "rec" / "bag") as reader:
        counts = Counter(connection.topic for connection, _, _ in reader.messages())
    # Readable, with every step; the restarted controller's first corrections may precede
    # the recorder's discovery of that new process, so they are not all required.
    assert counts["/wfsc/step"] >= steps + 1 and counts["/dm/correction"] >= 1
