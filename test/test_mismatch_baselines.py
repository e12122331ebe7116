"""Where the bench is not the model (issue 20): implicit EFC (calibrated on the bench, no
optical model) and the adaptive model (DM gains fitted from the loop's own data)."""

import numpy as np
import pytest

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.wfsc import PairwiseProbing, WfscConfig, dark_hole_jacobian, run_episode, synthetic_model
from darkhole_ros.wfsc.adaptive import GainIdentifier, run_adaptive_episode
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
    assert calibration.exposures == 3 * one + 2 * 5 * 5  # three calibrations and two 5-step digs
    calibration.save(tmp_path / "iefc.npz")
    loaded = IefcCalibration.load(tmp_path / "iefc.npz")
    assert loaded.exposures == calibration.exposures
    np.testing.assert_array_equal(loaded.response, calibration.response)
    again, first = (run_iefc_episode(bench, ImplicitEFC(used, LOOP), 3, 2).contrast
                    for used in (loaded, calibration))
    np.testing.assert_array_equal(again, first)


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
