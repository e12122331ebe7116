"""The closed loop across processes: same contrasts as the in-process loop, readable bags
with every message in order and tied by stamps, no episode but those asked for, and
``run_loop`` leaving no process behind and keeping the finished episodes when it
is aborted."""

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import (
    EFC_RUN_DOMAIN,
    EFC_RUN_SEEDS,
    EFC_RUN_STEPS,
    ROOT,
    RUN_LOOP_COMMANDS,
    assert_as_in_process,
    bags,
    domain,
    domain_processes,
    params_args,
    readme_command,
    readme_seeds,
    rounding_bound,
    run_readme_command,
)
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt32
from std_srvs.srv import Trigger

from darkhole_ros.experiments.kill_study import episode_counts, recorded_counts
from darkhole_ros.experiments.recover import recover_main
from darkhole_ros.nodes.contract import (
    TOPICS,
    actuator_names,
    array_to_image,
    joint_state,
    reader_qos,
    step_values,
)
from darkhole_ros.optics import Bench, load_config
from darkhole_ros.rl import DarkHoleEnv, PolicyController
from darkhole_ros.rl.config import load_rl_config, load_sac_config, sac_config_from_dict
from darkhole_ros.rl.episode import run_policy_episode
from darkhole_ros.rl.policy import attach_metadata
from darkhole_ros.rl.training import make_sac
from darkhole_ros.wfsc import load_wfsc_config, run_episode, synthetic_model

# efc_run (conftest): the README's PWP + EFC command, consecutive seeds from its --seed-start
STEPS, SEEDS, RUN_DOMAIN = EFC_RUN_STEPS, EFC_RUN_SEEDS, EFC_RUN_DOMAIN


def run_loop(out, domain_id, *extra, **kwargs):
    command = [sys.executable, "-m", "darkhole_ros.experiments.ros_run", "--out", str(out),
               "--domain-id", str(domain_id), *extra]
    kwargs.setdefault("cwd", ROOT)
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)


RL_STEPS = 2


@pytest.fixture(scope="module")
def rl_run(tmp_path_factory):
    """The README's ``--controller rl`` command (the shipped policy), one episode of ``RL_STEPS``."""
    out = tmp_path_factory.mktemp("ros_rl") / "out"
    run_readme_command(readme_command("rl"), out, domain(14), 1, RL_STEPS)
    return out


def test_ros_loop_matches_the_in_process_loop(efc_run):
    results = json.loads((efc_run / "results.json").read_text())
    assert results["controller"] == "efc" and results["steps"] == list(range(STEPS + 1))
    for seed, contrast in zip(results["seeds"], results["contrast"], strict=True):
        assert_as_in_process(contrast, load_config("config/bench.yaml"), seed, STEPS,
                             load_wfsc_config("config/wfsc.yaml"))
    assert np.all(np.diff(results["median"]) < 0) and results["median"][-1] < 1e-9
    np.testing.assert_allclose(results["median"], np.median(results["contrast"], axis=0))


def test_the_demo_figure_replays_the_ros_run_it_draws(efc_run):
    # the figure of make demo is the first episode replayed in process: it claims to be the
    # ROS run, so its difference to the contrasts that crossed ROS is within the rounding bound
    # (printed with two digits: 5 % more)
    import re

    from darkhole_ros.experiments.demo import demo_figure

    line = demo_figure(efc_run)
    difference = float(re.search(r"largest difference to the ROS run (\S+)\)", line).group(1))
    bound = rounding_bound(load_config("config/bench.yaml"), SEEDS[0], STEPS,
                           load_wfsc_config("config/wfsc.yaml"))
    assert line.startswith(f"seed {SEEDS[0]}:") and difference <= 1.05 * max(bound, 1e-12), (line, bound)


def test_a_perturbed_bench_sim_equals_the_in_process_perturbed_bench(tmp_path):
    # issue 13: the truth reaches bench_sim as parameters; the controllers stay nominal
    (tmp_path / "config").mkdir()
    bench_yaml = ((ROOT / "config" / "bench.yaml").read_text()
                  .replace("dm_shift_px: [0.0, 0.0] ", "dm_shift_px: [1.0, 0.0] ")
                  .replace("gain_rms: 0.0 ", "gain_rms: 0.1 ")
                  .replace("drift_rms: 0.0 ", "drift_rms: 0.001 "))
    (tmp_path / "config" / "bench.yaml").write_text(bench_yaml)
    params = [tmp_path / "config" / "bench.yaml", ROOT / "config" / "wfsc.yaml"]
    config = load_config(params[0])
    assert config.truth.gain_rms == 0.1 and config.truth.drift_rms == 0.001
    process = run_loop(tmp_path / "out", domain(16), "--episodes", "2", "--seed-start", "6", "--steps", "3",
                       "--timeout", "60", "--params", *map(str, params))
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 0, output
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    nominal = run_episode(Bench(load_config()), "pwp", 6, 3, load_wfsc_config()).contrast
    for seed, contrast in zip(results["seeds"], results["contrast"], strict=True):
        assert_as_in_process(contrast, config, seed, 3, load_wfsc_config(params[1]))
    assert results["contrast"][0][-1] > 10 * nominal[-1]  # the perturbation mattered


def test_the_bench_as_two_devices_gives_the_in_process_numbers(tmp_path):
    # issue 22: dm_sim and camera_sim, two processes, replace bench_sim (--bench split); the
    # DM state and its exposure now come from different processes, joined by stamp. Drift
    # (a bench step on every correction, in the camera) and gain errors (the truth, in the
    # camera's optics) make a wrong order, a missed step or a probe taken for a correction
    # move the contrasts by far more than the rounding bound.
    (tmp_path / "config").mkdir()
    bench_yaml = ((ROOT / "config" / "bench.yaml").read_text()
                  .replace("gain_rms: 0.0 ", "gain_rms: 0.1 ")
                  .replace("drift_rms: 0.0 ", "drift_rms: 0.001 "))
    (tmp_path / "config" / "bench.yaml").write_text(bench_yaml)
    params = [tmp_path / "config" / "bench.yaml", ROOT / "config" / "wfsc.yaml"]
    process = run_loop(tmp_path / "out", domain(10), "--bench", "split", "--episodes", "2",
                       "--seed-start", "4", "--steps", "3", "--timeout", "60", "--params", *map(str, params))
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 0, output
    nodes = json.loads((tmp_path / "out" / "run.json").read_text())["nodes"]
    assert list(nodes)[:2] == ["dm_sim", "camera_sim"] and "bench_sim" not in nodes
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    for seed, contrast in zip(results["seeds"], results["contrast"], strict=True):
        assert_as_in_process(contrast, load_config(params[0]), seed, 3, load_wfsc_config(params[1]))
    assert domain_processes(domain(10)) == []


def test_ros_loop_with_the_shipped_policy_matches_the_in_process_policy(rl_run):
    # --controller rl without --policy (the README's command): the rl_policy node's default, the
    # shipped policy (its observation's contrast scalar reads the 32FC1 science image that crossed
    # ROS), on the shipped configuration files, which are what it was trained on
    controller = PolicyController.load()
    params = [rl_run / "bench.yaml", rl_run / "wfsc.yaml"]  # the copies the nodes read
    assert controller.configuration_differences(load_config(params[0]), load_wfsc_config(params[1])) == []
    results = json.loads((rl_run / "results.json").read_text())
    [seed], [contrast] = results["seeds"], results["contrast"]
    assert results["controller"] == "rl" and results["steps"] == list(range(RL_STEPS + 1))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the node processes: float32 sums in the same order
    try:
        reference = run_policy_episode(Bench(load_config(params[0])), controller, seed, RL_STEPS,
                                       load_wfsc_config(params[1])).contrast
    finally:
        torch.set_num_threads(threads)
    np.testing.assert_allclose(contrast, reference, rtol=1e-6)
    assert contrast[1] < 1e-3 * contrast[0]


@pytest.mark.parametrize("sac_file, rl_changes, offset", [
    ("sac_lab.yaml", {}, 50),
    ("sac_plain.yaml", {"formulation": "plain", "action_basis": "field"}, 54)])
def test_ros_loop_with_a_local_policy_on_a_lab_bench_matches_the_in_process_policy(tmp_path, sac_file,
                                                                                   rl_changes, offset):
    # issue 21: a fine-tuned policy (here a local actor with random weights, so that every
    # actuator's action depends on its neighbours' EFC increment) on one fixed mismatched bench;
    # and a plain policy acting along the field basis, which the node rebuilds from the
    # policy's stored bench configuration (issue 19)
    params = [ROOT / "config" / name for name in ("bench.yaml", "wfsc.yaml", "lab_gain10.yaml")]
    bench_config, wfsc_config = load_config([params[0], params[2]]), load_wfsc_config(params[1])
    rl_config = load_rl_config().replace(**rl_changes)
    sac = load_sac_config(ROOT / "config" / sac_file).to_dict()
    sac.update(buffer_size=100, learning_starts=10)
    model = make_sac(DarkHoleEnv(bench_config, wfsc_config, rl_config), sac_config_from_dict(sac), rl_config,
                     seed=0)
    with torch.no_grad():
        model.actor.mu.weight.normal_(0.0, 0.05)
    attach_metadata(model, bench_config, wfsc_config, rl_config)
    model.save(tmp_path / "local.zip")
    process = run_loop(tmp_path / "out", domain(offset), "--controller", "rl", "--policy",
                       str(tmp_path / "local.zip"), "--episodes", "1", "--seed-start", "2", "--steps", "3",
                       "--timeout", "60", "--params", *map(str, params))
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 0, output
    contrast = json.loads((tmp_path / "out" / "results.json").read_text())["contrast"][0]
    controller = PolicyController.load(tmp_path / "local.zip")
    assert (controller.basis is not None) == (rl_changes.get("action_basis") == "field")

    def policy_episode(bench, seed, steps, config):
        return run_policy_episode(bench, controller, seed, steps, config).contrast

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the node processes: float32 sums in the same order
    try:
        assert_as_in_process(contrast, bench_config, 2, 3, wfsc_config, episode=policy_episode)
    finally:
        torch.set_num_threads(threads)
    nominal = run_episode(Bench(bench_config), "pwp", 2, 3, wfsc_config).contrast
    assert np.all(np.abs(np.array(contrast[1:]) / nominal[1:] - 1) > 1e-3)  # the actor acted


def read_bags(output):
    """Every message of every bag under ``output/bag``, by topic, bag after bag."""
    typestore = get_typestore(Stores.ROS2_KILTED)
    messages = defaultdict(list)
    for path in bags(output):
        with Reader(path) as reader:
            assert reader.connections[0].msgtype  # metadata.yaml complete
            for connection, _, raw in reader.messages():
                messages[connection.topic].append(typestore.deserialize_cdr(raw, connection.msgtype))
    return messages


def key(message):
    return (message.header.stamp.sec, message.header.stamp.nanosec)


def test_bag_holds_every_message_in_order_tied_by_stamps(efc_run):
    bag = read_bags(efc_run)
    episodes = len(SEEDS)
    counts = Counter({topic: len(messages) for topic, messages in bag.items()})
    assert counts["/bench/episode"] >= episodes  # plus the latched start-up marker
    assert counts["/dm/probe"] == 4 * STEPS * episodes
    assert counts["/dm/correction"] == counts["/efc/proposal"] == counts["/wfsc/estimate"] == STEPS * episodes
    assert counts["/wfsc/step"] == (STEPS + 1) * episodes
    images = bag["/camera/image"]
    assert len(images) == 5 * STEPS * episodes + episodes  # 4 probes + 1 science per step, + final
    stamps = [key(m) for m in images]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    # Each exposure has exactly one surface with its stamp; each command names its state.
    surfaces = {key(m) for m in bag["/dm/surface"]}
    assert set(stamps) <= surfaces
    commands = [key(m) for m in bag["/dm/probe"] + bag["/dm/correction"]]
    assert set(commands) <= set(stamps)
    science = {key(m) for m in bag["/wfsc/step"]}
    assert science <= set(stamps) and {key(m) for m in bag["/wfsc/estimate"]} <= science
    assert (efc_run / "episodes.yaml").exists() and (efc_run / "bench.yaml").exists()
    assert (efc_run / "run.json").exists()


def test_run_loop_left_no_process(efc_run):
    assert domain_processes(RUN_DOMAIN) == []


def test_run_loop_stops_everything_when_a_node_dies(tmp_path):
    # a zip that is no SB3 policy passes the command's checks and kills rl_policy at load
    import zipfile
    with zipfile.ZipFile(tmp_path / "broken.zip", "w") as archive:
        archive.writestr("data", "not a policy")
    process = run_loop(tmp_path / "out", domain(12), "--controller", "rl",
                       "--policy", str(tmp_path / "broken.zip"), "--timeout", "60")
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 1
    (error,) = [line for line in output.splitlines() if line.startswith("run_loop:")]
    assert "rl_policy exited with status 1" in error and "is not an SB3 SAC policy" in error, output
    assert domain_processes(domain(12)) == []


@pytest.mark.parametrize("arguments, message", [
    (["--episodes", "0"], "--episodes: must be >= 1"),
    (["--controller", "rl", "--policy", "missing.zip"], "--policy: missing.zip is not an SB3 policy zip"),
    (["--params", "bench.yaml"], "--params: no file holds a 'wfsc' section"),
    (["--bench", "lab"], "argument --bench: invalid choice: 'lab' (choose from"),
])
def test_run_loop_refuses_bad_arguments_before_starting_a_node(tmp_path, arguments, message):
    (tmp_path / "bench.yaml").write_text((ROOT / "config" / "bench.yaml").read_text())
    process = run_loop(tmp_path / "out", domain(15), *arguments, cwd=tmp_path)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 2 and message in output, output
    assert not (tmp_path / "out").exists()


def test_killed_run_loop_takes_its_nodes_with_it(tmp_path):
    process = run_loop(tmp_path / "out", domain(13), "--episodes", "50", "--timeout", "60")
    for line in process.stdout:  # the first episode proves that every node is up
        if line.startswith("seed 0:"):
            break
    assert len(domain_processes(domain(13))) == 4, line
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    deadline_polls = 0
    while domain_processes(domain(13)) and deadline_polls < 200:
        deadline_polls += 1
        subprocess.run(["sleep", "0.05"], check=True)
    assert domain_processes(domain(13)) == []


def node_pid(domain_id, node):
    """Pid of the live ``darkhole_ros.nodes.<node>`` process in ``domain_id``."""
    (pid,) = [pid for pid in domain_processes(domain_id)
              if f"darkhole_ros.nodes.{node}".encode() in Path(f"/proc/{pid}/cmdline").read_bytes()]
    return pid


@pytest.fixture
def long_run(tmp_path):
    """``start(domain_id)``: a run_loop of 500 short episodes, returned once its first episode
    has finished (killed at teardown if still running)."""
    processes = []

    def start(domain_id):
        process = run_loop(tmp_path, domain_id, "--episodes", "500", "--seed-start", "2", "--steps", "1",
                           "--timeout", "60")
        processes.append(process)
        for line in process.stdout:
            if line.startswith("seed 2:"):
                return process
        raise AssertionError(f"run_loop ended before its first episode: {process.wait()}")
    yield start
    for process in processes:
        process.kill()
        process.wait()


def finished_seeds(out):
    results = json.loads((out / "results.json").read_text())
    assert len(results["contrast"]) == len(results["seeds"]) and results["steps"] == [0, 1]
    return results["seeds"]


# A SIGKILL at a few moments of a run (scripts/kill_study.py measures 20 random ones)
@pytest.mark.parametrize("node, delay", [("pwp_estimator", 0.0), ("episode_recorder", 0.13),
                                         ("episode_recorder", 0.71)])
def test_run_loop_keeps_the_finished_episodes_when_a_node_is_killed(tmp_path, long_run, node, delay):
    domain_id = {0.0: domain(45), 0.13: domain(46), 0.71: domain(38)}[delay]
    process = long_run(domain_id)
    subprocess.run(["sleep", str(delay)], check=True)
    os.kill(node_pid(domain_id, node), signal.SIGKILL)
    output = process.stdout.read()
    assert process.wait(60) == 1
    (error,) = [line for line in output.splitlines() if line.startswith("run_loop:")]
    assert f"{node} was killed by SIGKILL" in error and "finished episode(s) in" in error, output
    seeds = finished_seeds(tmp_path)
    assert seeds[0] == 2 and len(seeds) < 500 and f"{len(seeds)} finished episode(s)" in error
    for seed in seeds:  # every finished episode: a complete bag with every message
        entry, counts = recorded_counts(tmp_path, seed)
        assert not entry["partial"], entry
        assert {topic: counts[topic] for topic in episode_counts(1)} == episode_counts(1), (seed, counts)
    assert domain_processes(domain_id) == []
    if node == "episode_recorder":  # the bag in progress: rebuilt up to its last step record
        assert recover_main([str(tmp_path)]) == 0
        for folder in bags(tmp_path):
            with Reader(folder) as reader:
                steps = Counter(c.topic for c, _, _ in reader.messages())["/wfsc/step"]
            assert steps <= 2


def test_interrupted_run_loop_exits_non_zero_and_keeps_the_finished_episodes(tmp_path, long_run):
    process = long_run(domain(47))
    process.send_signal(signal.SIGINT)
    output = process.stdout.read()
    assert process.wait(60) == 128 + signal.SIGINT
    (error,) = [line for line in output.splitlines() if line.startswith("run_loop:")]
    assert "interrupted by SIGINT" in error, output
    assert finished_seeds(tmp_path)[0] == 2
    assert domain_processes(domain(47)) == []


def test_run_loop_records_only_the_requested_episodes(efc_run):
    listed = yaml.safe_load((efc_run / "episodes.yaml").read_text())["episodes"]
    assert [entry["seed"] for entry in listed] == SEEDS
    # a straggler later than the recorder's close_settle (under load) opens a continuation bag
    names = [path.name.split("_part")[0] for path in bags(efc_run)]
    assert sorted(set(names)) in (
        [f"episode_{i:03d}_seed_{seed}" for i, seed in enumerate(SEEDS)],
        ["before_first_episode", *(f"episode_{i:03d}_seed_{seed}" for i, seed in enumerate(SEEDS))])
    assert all(not entry["partial"] for entry in listed)
    before = bags(efc_run)[0]
    if before.name == "before_first_episode":  # the first bench/reset, and a latched start-up marker
        with Reader(before) as reader:
            assert {c.topic for c, _, _ in reader.messages()} <= {"/bench/reset", "/bench/episode"}


@pytest.mark.parametrize("ros", [48], indirect=True)
def test_estimator_drops_bad_input_ignores_a_state_before_any_episode_and_reports_ready(ros):
    _, client = ros
    estimator = client.start("pwp_estimator", params_args())
    model = synthetic_model(load_config("config/bench.yaml"))
    names = actuator_names(model.n_actuators)
    publishers = {topic: client.create_publisher(TOPICS[topic][0], topic, TOPICS[topic][1])
                  for topic in ("dm/surface", "camera/image", "bench/episode")}
    probes = []
    client.create_subscription(JointState, "dm/probe", probes.append, reader_qos("dm/probe"))
    client.wait_matched()
    ready = client.create_client(Trigger, "pwp_estimator/ready")
    client.wait_for(ready.service_is_ready, 30, "pwp_estimator/ready")
    reply = ready.call_async(Trigger.Request())
    client.wait_for(reply.done, 30, "the ~/ready reply")
    answer = json.loads(reply.result().message)  # as msg_docs says (test_contract_docs.py)
    assert answer.keys() == {"inputs", "outputs"} and answer["inputs"]["camera/image"] == 1
    assert answer["outputs"]["dm/probe"] == 1

    def state(stamp):
        publishers["dm/surface"].publish(joint_state(stamp, names, np.zeros(len(names))))
        publishers["camera/image"].publish(array_to_image(np.full(model.dark_hole.shape, 1e-6), stamp,
                                                                   "32FC1"))
    bad = joint_state(client.get_clock().now().to_msg(), names[:-1], np.zeros(len(names) - 1))
    publishers["dm/surface"].publish(bad)  # a malformed surface: dropped, the node stays up
    dropped = f"dm/surface: surface dropped: expected {len(names)} values"
    client.wait_for(lambda: dropped in estimator.output(), 30, "the malformed surface")
    state(client.get_clock().now().to_msg())  # a stray state: no episode asked for
    client.wait_for(lambda: "before any bench/episode: ignored" in estimator.output(), 30, "the stray state")
    assert probes == []
    start = client.get_clock().now().to_msg()
    publishers["bench/episode"].publish(joint_state(start, ["seed"], [1]))
    state(start)
    client.wait_for(lambda: probes, 30, "the first probe of the episode")


def test_the_readme_run_loop_commands_run_as_written_with_small_counts(efc_run, rl_run, tmp_path):
    # the efc and rl commands are the runs of efc_run (2 episodes of 3 steps) and rl_run (1 of 2),
    # which the tests above check; every other one runs here (one episode of one step)
    assert len(RUN_LOOP_COMMANDS) >= 3
    shared = {"efc": efc_run, "rl": rl_run}
    for controller, out in shared.items():
        results = json.loads((out / "results.json").read_text())
        assert results["controller"] == controller
        assert results["seeds"] == readme_seeds(readme_command(controller), len(results["seeds"])), controller
    for index, command in enumerate(RUN_LOOP_COMMANDS):
        if command not in map(readme_command, shared):
            run_readme_command(command, tmp_path / f"run{index}", domain(27), 1, 1)


@pytest.mark.parametrize("ros", [53], indirect=True)
def test_the_orchestrator_keeps_every_step_record_of_a_long_episode_it_lags_behind(ros):
    # its wfsc/step reader keeps all (recorder_qos): with the latched readers' depth 50 this
    # process, not spinning while the loop ran 200 steps, kept only the last 50 records
    _, client = ros
    steps = 200
    client.start("bench_sim", params_args())
    client.start("pwp_estimator", params_args(f"wfsc.steps:={steps}"))
    client.start("efc_controller", params_args())
    reset = client.create_publisher(UInt32, "bench/reset", TOPICS["bench/reset"][1])
    client.wait_matched()
    client.wait_for(lambda: reset.get_subscription_count() > 0, 30, "bench/reset subscriber")  # this writer's
    reset.publish(UInt32(data=2))
    time.sleep(max(3.0, 0.1 * steps))  # no spin: the episode (about 10 ms a step) runs meanwhile
    client.wait_for(lambda: len(client.records) > steps, 60, f"{steps + 1} step records")
    assert [step_values(r)[0] for r in client.records] == list(range(steps + 1))  # none lost, none other
