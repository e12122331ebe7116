"""Where the bench is not the model (issue 20): implicit EFC (calibrated on the bench, no
optical model) and the adaptive model (DM gains fitted from the loop's own data)."""

import numpy as np
import pytest
from conftest import ROOT, LabDevices

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.wfsc import PairwiseProbing, WfscConfig, dark_hole_jacobian, run_episode, synthetic_model
from darkhole_ros.wfsc.adaptive import AdaptiveModel, GainIdentifier, run_adaptive_episode
from darkhole_ros.wfsc.iefc import IefcCalibration, ImplicitEFC, calibrate_in_dark_hole, run_iefc_episode

CONFIG = WfscConfig()
LOOP = CONFIG.iefc.efc()
TRUTH_SEED = 424242


def lab_bench(gain_rms: float) -> Bench:
    """One bench with fixed per-actuator gain errors (the same DM in every episode)."""
    return Bench(BenchConfig().replace(**{"truth.gain_rms": gain_rms, "truth.seed": TRUTH_SEED}))


@pytest.fixture(scope="module")
def bad_gains():
    bench = lab_bench(0.2)
    probes = PairwiseProbing(synthetic_model(bench.config), CONFIG.pwp).probe_commands
    return bench, calibrate_in_dark_hole(bench, probes, CONFIG.iefc, TRUTH_SEED)


def test_iefc_digs_where_the_model_based_loop_diverges(bad_gains):
    bench, calibration = bad_gains
    for seed in (0, 1, 2):  # held-out aberrations: not the calibration's
        nominal = run_episode(bench, "pwp", seed, 5, WfscConfig()).contrast
        iefc = run_iefc_episode(bench, ImplicitEFC(calibration, LOOP), seed, 5).contrast
        assert nominal[-1] > 1e-6 and iefc[-1] < 1e-9, (seed, nominal, iefc)


def test_a_calibration_counts_its_exposures_and_is_reused_from_its_file(bad_gains, tmp_path):
    bench, calibration = bad_gains
    one = 2 * 62 * 4 + 4 + 1  # +-poke x 4 probe images per actuator, then the probe intensities
    dig = 1 + 5 * 5  # the reset's frame, then 4 probes and the correction's frame per step
    # the reset, three calibrations, two digs, each followed by the move to its darkest state
    assert calibration.exposures == 1 + 3 * one + 2 * (dig + 1)
    calibration.save(tmp_path / "iefc.npz")
    loaded = IefcCalibration.load(tmp_path / "iefc.npz")
    assert loaded.exposures == calibration.exposures
    np.testing.assert_array_equal(loaded.response, calibration.response)
    again, first = (run_iefc_episode(bench, ImplicitEFC(used, LOOP), 3, 2).contrast
                    for used in (loaded, calibration))
    np.testing.assert_array_equal(again, first)



def test_iefc_and_the_adaptive_model_run_on_a_bench_that_has_only_its_devices(bad_gains):
    bench, calibration = bad_gains
    lab = LabDevices(Bench(bench.config))
    probes = PairwiseProbing(synthetic_model(bench.config), CONFIG.pwp).probe_commands
    again = calibrate_in_dark_hole(lab, probes, CONFIG.iefc, TRUTH_SEED)  # the same exposures, in order
    np.testing.assert_array_equal(again.response, calibration.response)
    record = run_iefc_episode(lab, ImplicitEFC(again, LOOP), 1, 3)
    simulated = run_iefc_episode(Bench(bench.config), ImplicitEFC(calibration, LOOP), 1, 3)
    np.testing.assert_array_equal(record.measured_contrast, simulated.measured_contrast)
    np.testing.assert_array_equal(record.contrast, record.measured_contrast)  # scored by what it sees
    adaptive = run_adaptive_episode(LabDevices(Bench(bench.config)), 1, 3, CONFIG)
    np.testing.assert_array_equal(adaptive.measured_contrast,
                                  run_adaptive_episode(Bench(bench.config), 1, 3, CONFIG).measured_contrast)

def test_a_file_that_is_no_calibration_is_refused_in_one_line(tmp_path):
    np.savez(tmp_path / "other.npz", response=np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"not an iEFC calibration \(missing \['amplitude'"):
        IefcCalibration.load(tmp_path / "other.npz")


def test_the_study_refuses_iefc_on_a_dm_that_changes_every_episode():
    from darkhole_ros.experiments.robustness import robustness_study

    with pytest.raises(ValueError, match=r"baseline iefc: calibrates one bench.*bench\.truth\.seed >= 0"):
        robustness_study(BenchConfig(), CONFIG, "gain", [0.1], seeds=[0], baselines=("iefc",))


def test_the_adaptive_model_learns_the_gains_from_the_loop_and_digs_past_the_nominal_model():
    bench = lab_bench(0.1)
    jacobian = dark_hole_jacobian(synthetic_model(bench.config))
    identifier = GainIdentifier(jacobian, CONFIG.adaptive.regularisation)
    episodes = [run_adaptive_episode(bench, seed, 5, CONFIG, identifier).contrast for seed in range(8)]
    true_gains = bench.truth_draw.gains
    # the model's error 0.084 rms; after 8 episodes the fit's 0.026 (3 episodes: 0.046)
    assert np.std(identifier.gains - true_gains) < 0.5 * np.std(true_gains - 1.0)
    assert identifier.steps == 40  # every step of every episode, no calibration exposure
    nominal = run_episode(bench, "pwp", 7, 5, CONFIG).contrast
    assert episodes[-1][-1] < 1e-2 * nominal[-1], (episodes[-1], nominal)


def test_the_study_writes_every_number_as_json_and_the_contrast_per_step_figure(tmp_path, capsys):
    import json

    from darkhole_ros.experiments.robustness import BASELINES, robustness_main

    out = tmp_path / "gain.json"
    assert robustness_main(["--perturbation", "gain", "--levels", "0", "0.1", "--seeds", "2", "--steps", "2",
                            "--json", str(out), "--step-plot", str(tmp_path / "steps.png")]) == 0
    study = json.loads(out.read_text())
    assert study["levels"] == [0.0, 0.1] and study["baselines"] == list(BASELINES)
    assert study["seeds"] == [0, 1] and study["steps"] == [0, 1, 2]
    assert study["truth"] == {"seed": TRUTH_SEED, "base": "",
                              "drawn": f"one true DM for every episode (bench.truth.seed {TRUTH_SEED})"}
    results = {(entry["level"], entry["baseline"]): entry for entry in study["results"]}
    assert len(results) == 2 * len(BASELINES)
    for (level, baseline), entry in results.items():
        contrast = np.array(entry["contrast"])
        assert contrast.shape == (2, 3), (level, baseline)
        np.testing.assert_allclose(entry["median"], np.median(contrast, axis=0))
        np.testing.assert_allclose(entry["q25"], np.quantile(contrast, 0.25, axis=0))
        assert entry["truth"] == ("" if level == 0 else f"gain_rms 0.1, seed {TRUTH_SEED}")
        calibration = {"measured": 2 * 2 * 62 * 4, "iefc": 1558}.get(baseline, 0)
        assert entry["exposures"] == {"calibration": calibration, "loop_per_episode": 11, "loop": 22,
                                      "total": calibration + 22}, (level, baseline)
    # each seed's row is that seed's episode on the level's bench
    nominal = run_episode(lab_bench(0.1), "pwp", 1, 2, CONFIG).contrast
    np.testing.assert_array_equal(results[(0.1, "nominal")]["contrast"][1], nominal)
    assert (tmp_path / "steps.png").stat().st_size > 0
    assert "| 0.1 | iefc | 1558 | 11 |" in capsys.readouterr().out
    with pytest.raises(SystemExit) as refused:  # a result is never overwritten: refused before any work
        robustness_main(["--perturbation", "gain", "--levels", "0", "--json", str(out)])
    assert refused.value.code == 2 and f"--json: {out} exists" in capsys.readouterr().err


def test_an_adaptive_fit_that_leaves_the_probes_singular_is_not_applied(monkeypatch):
    bench = lab_bench(0.1)
    adaptive = AdaptiveModel(bench.config, CONFIG)
    bench.reset(seed=0)
    command = np.zeros(bench.n_actuators)
    first = adaptive.measure(bench, command, 0)
    pwp = adaptive.pwp
    dead_probes = np.ones(bench.n_actuators)
    dead_probes[list(CONFIG.pwp.probe_actuators)] = 0.0  # a fit gone wrong: the probes do not move
    monkeypatch.setattr(GainIdentifier, "gains", property(lambda self: dead_probes))
    adaptive.commanded(first.efc_increment)
    command = command + first.efc_increment
    bench.step(command)
    adaptive.measure(bench, command, 1)
    assert adaptive.refused_fits == 1 and adaptive.pwp is pwp  # the last model that could probe


def test_the_fresh_adaptive_baseline_forgets_what_the_lab_fit_carries_over(tmp_path):
    import json

    from darkhole_ros.experiments.robustness import robustness_main

    overlay = tmp_path / "strong_prior.yaml"
    overlay.write_text("/**:\n  ros__parameters:\n    wfsc:\n      adaptive:\n        regularisation: 10.0\n")
    strong = ["--wfsc-config", str(ROOT / "config" / "wfsc.yaml"), str(overlay)]
    for name, extra in (("default.json", []), ("strong.json", strong)):
        assert robustness_main(["--perturbation", "gain", "--levels", "0.1", "--seeds", "2", "--steps", "2",
                                "--baselines", "adaptive", "adaptive_fresh", "--json", str(tmp_path / name),
                                *extra]) == 0
    runs = {name: {entry["baseline"]: np.array(entry["contrast"])
                   for entry in json.loads((tmp_path / name).read_text())["results"]}
            for name in ("default.json", "strong.json")}
    carried, fresh = runs["default.json"]["adaptive"], runs["default.json"]["adaptive_fresh"]
    np.testing.assert_array_equal(carried[0], fresh[0])  # the first episode: both fits start at the model
    assert not np.array_equal(carried[1], fresh[1])  # the second: the carried fit knows the DM already
    assert not np.array_equal(runs["strong.json"]["adaptive_fresh"], fresh)  # --wfsc-config applied
    recorded = json.loads((tmp_path / "strong.json").read_text())["wfsc_config"]
    assert recorded["adaptive"]["regularisation"] == 10.0
