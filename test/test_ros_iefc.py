"""Implicit EFC through ROS (issue 20): ``run_loop --controller iefc`` measures its calibration
over the DM + camera driver's topics (the same exposures, in the same order, as in process),
runs the loop with ``iefc_controller`` as the in-process loop does, reuses a calibration
file, and refuses a file or a bench it cannot use in one line."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, assert_as_in_process, domain, params_args

from darkhole_ros.environment import ros_environment
from darkhole_ros.experiments.kill_study import recorded_counts
from darkhole_ros.optics import Bench, load_config
from darkhole_ros.wfsc import PairwiseProbing, load_wfsc_config, synthetic_model
from darkhole_ros.wfsc.iefc import (
    CALIBRATION_SEED,
    IefcCalibration,
    ImplicitEFC,
    calibrate_in_dark_hole,
    run_iefc_episode,
)

STEPS, SEEDS = 3, [4, 5]
# two short calibration rounds (the shipped three of five steps cost 1558 exposures)
FAST = ("/**:\n  ros__parameters:\n    wfsc:\n      iefc:\n        calibration_rounds: 2\n"
        "        calibration_steps: 2\n")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Parameter files of one perturbed lab bench (10 % gain errors, one fixed true DM)."""
    folder = tmp_path_factory.mktemp("lab")
    bench_yaml = re.sub(r"(?m)^( +gain_rms:) 0\.0\b", r"\1 0.1", (ROOT / "config" / "bench.yaml").read_text())
    bench_yaml = re.sub(r"(?m)^( +seed:) -1\b", r"\1 424242", bench_yaml)
    assert "gain_rms: 0.1" in bench_yaml and bench_yaml.count("seed: 424242") == 1  # both lines found
    (folder / "bench.yaml").write_text(bench_yaml)
    (folder / "fast.yaml").write_text(FAST)
    params = [folder / "bench.yaml", ROOT / "config" / "wfsc.yaml", folder / "fast.yaml"]
    return params, load_config(params[0]), load_wfsc_config(params[1:])


def run_loop(out, domain_id, *extra, **kwargs):
    command = [sys.executable, "-m", "darkhole_ros.experiments.ros_run", "--out", str(out),
               "--domain-id", str(domain_id), *extra]
    kwargs.setdefault("cwd", ROOT)
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)


def iefc_episode(calibration):
    """The in-process iEFC episode of ``calibration`` (for :func:`assert_as_in_process`)."""
    return lambda bench, seed, steps, wfsc: run_iefc_episode(
        bench, ImplicitEFC(calibration, wfsc.iefc.efc()), seed, steps).contrast


@pytest.fixture(scope="module")
def iefc_run(lab, tmp_path_factory):
    params, _, _ = lab
    out = tmp_path_factory.mktemp("ros_iefc") / "out"
    process = run_loop(out, domain(8), "--controller", "iefc", "--episodes", str(len(SEEDS)), "--seed-start",
                       str(SEEDS[0]), "--steps", str(STEPS), "--timeout", "60", "--params", *map(str, params))
    output, _ = process.communicate(timeout=180)
    assert process.returncode == 0, output
    return out, output


def test_the_calibration_measured_over_ros_is_the_in_process_one(lab, iefc_run):
    _, bench_config, wfsc = lab
    out, output = iefc_run
    measured = IefcCalibration.load(out / "iefc_calibration.npz")
    probes = PairwiseProbing(synthetic_model(bench_config), wfsc.pwp).probe_commands
    reference = calibrate_in_dark_hole(Bench(bench_config), probes, wfsc.iefc, CALIBRATION_SEED)
    # reset, 501, a dig of 1 + 2 x 5, the move to its darkest state, 501
    assert measured.exposures == reference.exposures == 1 + 501 + 11 + 1 + 501
    for name in ("response", "weights", "modes", "probe_commands"):
        np.testing.assert_array_equal(getattr(measured, name), getattr(reference, name), err_msg=name)
    assert f"iEFC calibration: {measured.exposures} exposures over ROS" in output


def test_an_iefc_episode_through_ros_gives_the_in_process_numbers(lab, iefc_run):
    _, bench_config, wfsc = lab
    out, output = iefc_run
    results = json.loads((out / "results.json").read_text())
    calibration = IefcCalibration.load(out / "iefc_calibration.npz")
    assert results["controller"] == "iefc" and results["seeds"] == SEEDS
    for seed, contrast in zip(results["seeds"], results["contrast"], strict=True):
        assert_as_in_process(contrast, bench_config, seed, STEPS, wfsc, episode=iefc_episode(calibration))
        assert contrast[-1] < 1e-4 * contrast[0]
    assert results["exposures"] == {"calibration": 1015, "loop_per_episode": 16, "loop": 32,
                                    "calibration_source": "measured over ROS at the start of this run"}
    assert "exposures: calibration 1015, loop 16 per episode (32 in all)" in output
    for seed in SEEDS:  # the calibration ran before the recorder: no calibration state in an episode's bag
        entry, counts = recorded_counts(out, seed)
        assert not entry["partial"]
        assert counts["/wfsc/probes"] == STEPS and counts["/dm/probe"] == 4 * STEPS
        assert counts["/dm/correction"] == STEPS and counts["/camera/image"] == 5 * STEPS + 1


def test_a_calibration_file_is_reused_for_another_run(lab, iefc_run, tmp_path):
    params, bench_config, wfsc = lab
    source = iefc_run[0] / "iefc_calibration.npz"
    process = run_loop(tmp_path / "out", domain(9), "--controller", "iefc", "--iefc-calibration", str(source),
                       "--episodes", "1", "--seed-start", "7", "--steps", "2", "--timeout", "60",
                       "--params", *map(str, params))
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 0, output
    assert "measuring the iEFC calibration" not in output
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["exposures"] == {"calibration": 1015, "calibration_source": f"{source} (reused)",
                                    "loop_per_episode": 11, "loop": 11}
    calibration = IefcCalibration.load(tmp_path / "out" / "iefc_calibration.npz")  # the copy the loop used
    np.testing.assert_array_equal(calibration.response, IefcCalibration.load(source).response)
    assert_as_in_process(results["contrast"][0], bench_config, 7, 2, wfsc, episode=iefc_episode(calibration))


def other_probes(tmp_path):
    """A well-formed calibration file measured with 30 nm probes (the loop's are 20 nm)."""
    model = synthetic_model(load_config())
    probes = 1.5 * PairwiseProbing(model, load_wfsc_config().pwp).probe_commands
    pixels = 2 * int(model.dark_hole.sum())
    IefcCalibration(np.zeros((pixels, 62)), np.eye(62), probes, 2e-8, np.ones(pixels), 501).save(
        tmp_path / "other.npz")
    return tmp_path / "other.npz"


@pytest.mark.parametrize("arguments, message", [
    (["--iefc-calibration", "x.npz"], "--iefc-calibration: only with --controller iefc"),
    (["--controller", "iefc", "--iefc-calibration", "missing.npz"],
     "missing.npz: iEFC calibration not readable (No such file or directory)"),
    (["--controller", "iefc", "--iefc-calibration", "bench.yaml"], "bench.yaml: not an iEFC calibration"),
    (["--controller", "iefc", "--iefc-calibration", "other.npz"],
     "other.npz: measured with other probes (4 x 62) than wfsc.pwp's"),
    (["--controller", "iefc", "--params", "drawn.yaml", str(ROOT / "config" / "wfsc.yaml")],
     "--controller iefc: calibrates one bench, but bench.truth.seed is -1"),
])
def test_run_loop_refuses_what_iefc_cannot_use_before_starting_a_node(tmp_path, arguments, message):
    (tmp_path / "bench.yaml").write_text((ROOT / "config" / "bench.yaml").read_text())
    (tmp_path / "drawn.yaml").write_text((ROOT / "config" / "bench.yaml").read_text().replace(
        "gain_rms: 0.0 ", "gain_rms: 0.1 "))
    other_probes(tmp_path)
    process = run_loop(tmp_path / "out", domain(9), *arguments, cwd=tmp_path)
    output, _ = process.communicate(timeout=60)
    lines = output.strip().splitlines()
    assert process.returncode == 2 and message in lines[-1] and "Traceback" not in output, output
    assert not (tmp_path / "out").exists()


def test_iefc_controller_without_a_calibration_stops_with_one_line(tmp_path):
    process = subprocess.run([sys.executable, "-m", "darkhole_ros.nodes.iefc_controller", "--ros-args",
                              *params_args()], env=ros_environment(domain(9)), capture_output=True, text=True,
                             timeout=60)
    assert process.returncode == 1, process.stderr
    assert process.stderr.strip() == ("[ERROR] calibration: no iEFC calibration file given (-p calibration:="
                                      "<file.npz>; run_loop --controller iefc measures one)")
