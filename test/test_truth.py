"""The bench that is not its model (issue 13): the true DM, its draws, the drift, and the
controllers' model that knows none of it."""

import numpy as np
import pytest

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.optics.config import TruthConfig
from darkhole_ros.optics.truth import draw_truth
from darkhole_ros.wfsc import WfscConfig, run_episode, synthetic_model


def truth_bench(precision: str = "double", **truth) -> Bench:
    config = BenchConfig().replace(precision=precision, **{f"truth.{k}": v for k, v in truth.items()})
    return Bench(config)


def centroids(bench: Bench) -> np.ndarray:
    """(n_act, 2) (x, y) first moments of the true influence functions [px, centred]."""
    n = bench.pupil.shape[0]
    influence = bench._true_phase.reshape(bench.n_actuators, n, n)
    axis = np.arange(n) - (n - 1) / 2
    weight = influence.sum(axis=(1, 2))
    x, y = (influence.sum(axis=1) @ axis) / weight, (influence.sum(axis=2) @ axis) / weight
    return np.stack([x, y], axis=1)


def test_the_dense_true_dm_equals_the_model_when_nothing_is_perturbed():
    nominal = Bench(BenchConfig().replace(precision="double"))
    same = truth_bench(dm_coupling=nominal.config.dm.coupling)  # a truth equal to the model
    for bench in (nominal, same):
        bench.reset(seed=3)
    command = np.random.default_rng(0).normal(scale=5e-9, size=nominal.n_actuators)
    np.testing.assert_allclose(same.field(command), nominal.field(command), atol=1e-12)


def test_misregistration_moves_every_influence_function_as_configured():
    reference = centroids(truth_bench(dm_coupling=0.15))
    inner = np.all(np.abs(reference) < 22, axis=1)  # influence held whole by the 80-px grid
    assert inner.sum() >= 16
    reference = reference[inner]
    shifted = centroids(truth_bench(dm_shift_px=(1.0, -0.5)))[inner]
    np.testing.assert_allclose(shifted - reference, np.broadcast_to([1.0, -0.5], reference.shape), atol=0.01)
    rotated = centroids(truth_bench(dm_rotation_deg=10.0))[inner]
    angle = np.deg2rad(10.0)
    expected = reference @ np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
    np.testing.assert_allclose(rotated, expected, atol=0.01)
    magnified = centroids(truth_bench(dm_magnification=1.1))[inner]
    np.testing.assert_allclose(magnified, 1.1 * reference, atol=0.01)


def test_gains_are_drawn_per_episode_from_the_seed_and_dead_actuators_do_not_move():
    bench = truth_bench(gain_rms=0.2, dead_actuators=(5, 40))
    bench.reset(seed=1)
    first = bench.truth_draw.gains.copy()
    assert first[5] == first[40] == 0.0
    alive = np.delete(first, [5, 40])
    assert 0.1 < alive.std() < 0.3 and abs(alive.mean() - 1.0) < 0.1
    bench.reset(seed=1)
    np.testing.assert_array_equal(bench.truth_draw.gains, first)
    bench.reset(seed=2)
    assert not np.array_equal(bench.truth_draw.gains, first)
    poke = np.zeros(bench.n_actuators)
    poke[40] = 2e-8
    np.testing.assert_array_equal(bench.field(poke), bench.field(np.zeros(bench.n_actuators)))


def test_a_fixed_truth_is_one_dm_for_every_episode_and_leaves_the_episode_streams_alone():
    bench = truth_bench(gain_rms=0.1, drift_rms=1e-3, seed=424242)
    bench.reset(seed=1)
    first = bench.truth_draw.gains.copy()
    bench.reset(seed=2)
    np.testing.assert_array_equal(bench.truth_draw.gains, first)  # a lab's one DM
    per_episode = truth_bench(gain_rms=0.1)
    per_episode.reset(seed=424242)
    np.testing.assert_array_equal(per_episode.truth_draw.gains, first)  # drawn as seed 424242's
    drifts = []
    for seed in (1, 2):
        bench.reset(seed=seed)
        before = bench.entrance_phase.copy()
        bench.step(np.zeros(bench.n_actuators))
        drifts.append(bench.entrance_phase - before)
    assert not np.allclose(drifts[0], drifts[1])  # the drift still follows the episode's seed


def test_the_truth_leaves_a_seeds_aberration_and_noise_untouched():
    nominal = Bench(BenchConfig().replace(**{"noise.snr": 30.0}))
    perturbed = Bench(BenchConfig().replace(**{"noise.snr": 30.0, "truth.gain_rms": 0.1,
                                               "truth.randomise": True, "truth.dm_shift_px": (1.0, 0.0)}))
    for bench in (nominal, perturbed):
        bench.reset(seed=4)
    np.testing.assert_array_equal(perturbed.entrance_phase, nominal.entrance_phase)
    flat = np.zeros(nominal.n_actuators)
    # a flat DM is flat whatever its registration: the same image, the same noise draw
    np.testing.assert_array_equal(perturbed.image(flat), nominal.image(flat))


def test_randomised_draws_differ_between_seeds_and_repeat_for_a_seed():
    bench = truth_bench(dm_shift_px=(2.0, 0.0), dm_rotation_deg=5.0, randomise=True)
    draws = []
    for seed in (1, 2, 1):
        bench.reset(seed=seed)
        draws.append((bench.truth_draw.shift_px, bench.truth_draw.rotation_deg))
    assert draws[0] == draws[2] and draws[0] != draws[1]
    assert abs(draws[0][0][0]) <= 2.0 and abs(draws[0][1]) <= 5.0



def test_randomised_gain_errors_have_an_rms_spread_over_zero_to_gain_rms():
    """A DM's rms of 62 normal draws is within +-5 sigma (sigma = 1/sqrt(2 * 62) = 0.09) of its
    scale; 200 seeds put 100 +- 21 (3 sigma, binomial) of the randomised scales below half."""
    def rms(randomise: bool) -> np.ndarray:
        truth = TruthConfig(gain_rms=0.2, randomise=randomise)
        return np.array([np.std(draw_truth(truth, 0.1, 62, seed).gains - 1.0) for seed in range(200)])

    fixed, randomised = rms(False), rms(True)
    assert np.all(np.abs(fixed / 0.2 - 1.0) < 0.45)
    assert np.all(randomised < 0.2 * 1.45) and 79 <= np.sum(randomised < 0.1) <= 121

def test_drift_adds_the_configured_rms_after_each_correction_step():
    bench = truth_bench(drift_rms=0.01)
    bench.reset(seed=5)
    before = bench.entrance_phase.copy()
    bench.step(np.zeros(bench.n_actuators))
    change = (bench.entrance_phase - before)[bench.pupil > 0]
    assert np.sqrt(np.mean((change - change.mean()) ** 2)) == pytest.approx(0.01, rel=1e-6)
    again = truth_bench(drift_rms=0.01)
    again.reset(seed=5)
    again.step(np.zeros(again.n_actuators))
    np.testing.assert_array_equal(again.entrance_phase, bench.entrance_phase)


def test_the_controllers_model_knows_nothing_of_the_truth():
    config = BenchConfig().replace(**{"truth.dm_shift_px": (1.0, 0.0), "truth.gain_rms": 0.2})
    model = synthetic_model(config)
    assert model.config == BenchConfig() and model._true_phase is None


def test_a_misregistered_dm_degrades_nominal_pwp_efc():
    # issue 13's premise, on the default fqpm bench: a 10 % pitch shift of the true grid
    seeds = range(3)
    nominal = [run_episode(Bench(BenchConfig()), "pwp", s, 5, WfscConfig()).contrast[-1] for s in seeds]
    shifted = BenchConfig().replace(**{"truth.dm_shift_px": (1.0, 0.0)})
    perturbed = [run_episode(Bench(shifted), "pwp", s, 5, WfscConfig()).contrast[-1] for s in seeds]
    assert np.median(perturbed) > 10 * np.median(nominal)


@pytest.mark.parametrize("changes, field", [
    ({"truth.dm_rotation_deg": 60.0}, "bench.truth.dm_rotation_deg"),
    ({"truth.dm_coupling": 1.5}, "bench.truth.dm_coupling"),
    ({"truth.dead_actuators": (3, 3)}, "bench.truth.dead_actuators"),
    ({"truth.gain_rms": -0.1}, "bench.truth.gain_rms"),
    ({"truth.seed": -2}, "bench.truth.seed"),
    ({"truth.seed": 2**32}, "bench.truth.seed"),
])
def test_bad_truth_values_name_the_field(changes, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        BenchConfig().replace(**changes)


def test_a_dead_actuator_beyond_the_dm_is_refused():
    with pytest.raises(ValueError, match=r"bench\.truth\.dead_actuators: indices must be < 62"):
        truth_bench(dead_actuators=(62,))


def test_controllers_on_a_given_jacobian_equal_the_models_own():
    from darkhole_ros.wfsc import EFC, PairwiseProbing
    from darkhole_ros.wfsc.jacobian import dark_hole_jacobian

    config = WfscConfig()
    model = synthetic_model(BenchConfig())
    jacobian = dark_hole_jacobian(model)
    default = run_episode(Bench(BenchConfig()), "pwp", 3, 3, config,
                          pwp=PairwiseProbing(model, config.pwp), efc=EFC(model, config.efc)).contrast
    pwp, efc = PairwiseProbing(model, config.pwp, jacobian), EFC(model, config.efc, jacobian)
    given = run_episode(Bench(BenchConfig()), "pwp", 3, 3, config, pwp=pwp, efc=efc).contrast
    np.testing.assert_array_equal(given, default)


def test_the_perfectly_calibrated_model_knows_the_true_dm():
    from darkhole_ros.wfsc.jacobian import dark_hole_jacobian

    bench = truth_bench(dm_shift_px=(1.0, 0.0), gain_rms=0.1)
    bench.reset(seed=2)
    model = bench.calibrated_model()
    assert not np.any(model.entrance_phase) and np.any(bench.entrance_phase)
    bench.entrance_phase = np.zeros(bench.pupil.shape)  # the model's operating point
    poke = np.zeros(bench.n_actuators)
    poke[20] = 1e-11
    response = (bench.field(poke) - bench.field(-poke))[bench.dark_hole] / 2e-11
    calibrated = dark_hole_jacobian(model)[:, 20]
    nominal = dark_hole_jacobian(synthetic_model(bench.config))[:, 20]
    np.testing.assert_allclose(calibrated, response, atol=1e-6 * np.abs(response).max())
    assert np.linalg.norm(nominal - response) > 0.05 * np.linalg.norm(response)


def test_the_measured_jacobian_is_the_models_around_a_dug_dark_hole():
    # measured where a lab measures it: around a corrected state, where PWP is accurate
    from darkhole_ros.wfsc import PairwiseProbing
    from darkhole_ros.wfsc.calibration import calibration_exposures, measure_jacobian
    from darkhole_ros.wfsc.jacobian import dark_hole_jacobian

    bench, config = Bench(BenchConfig()), WfscConfig()
    record = run_episode(bench, "pwp", 0, 5, config)
    model = synthetic_model(bench.config)
    measured = measure_jacobian(bench, PairwiseProbing(model, config.pwp), 2e-8, record.commands[-1])
    exact = dark_hole_jacobian(bench.calibrated_model(), record.commands[-1])
    assert np.linalg.norm(measured - exact) < 0.2 * np.linalg.norm(exact)
    assert calibration_exposures(bench.n_actuators) == 496


def test_the_robustness_study_compares_the_baselines_on_the_same_perturbed_benches():
    from darkhole_ros.experiments.robustness import format_robustness_table, robustness_study

    rows = robustness_study(BenchConfig(), WfscConfig(), "gain", [0.0, 0.1], seeds=[0, 1], steps=3,
                            baselines=("nominal", "calibrated"))
    final = {(row.level, row.baseline): row.median[-1] for row in rows}
    assert final[(0.0, "nominal")] == final[(0.0, "calibrated")]  # no perturbation: the same loop
    assert final[(0.1, "nominal")] > 10 * final[(0.1, "calibrated")]  # 10 % gain errors cost nominal PWP+EFC
    assert "| 0.1 | calibrated | 0 |" in format_robustness_table(rows, 2)
    with pytest.raises(ValueError, match="perturbation"):
        robustness_study(BenchConfig(), WfscConfig(), "vibration", [0.1], seeds=[0])


def test_a_phase_step_error_leaks_light_the_model_does_not_know_of():
    # the physical mask with a 0.1 rad error on its pi step passes (0.05)^2 of the flat field
    flat = np.zeros(62)
    nominal = truth_bench(coronagraph="physical")
    leaking = truth_bench(coronagraph="physical", fqpm_phase_error=0.1)
    floor = nominal.noiseless_contrast(flat)
    assert leaking.noiseless_contrast(flat) > 10 * floor
    assert synthetic_model(leaking.config).noiseless_contrast(flat) == 0.0  # the model is fqpm: dark


def test_read_noise_and_dark_current_add_their_electrons_in_contrast_units():
    bench = Bench(BenchConfig().replace(**{"noise.snr": 30.0, "truth.read_noise": 5.0}))
    bench.reset(seed=0)
    photons = bench.photons_per_contrast
    clean = Bench(BenchConfig().replace(**{"noise.snr": 30.0}))
    clean.reset(seed=0)
    flat = np.zeros(62)
    difference = bench.image(flat).astype(np.float64) - clean.image(flat)  # same photon noise draw
    assert np.std(difference) * photons == pytest.approx(5.0, rel=0.05)
    with pytest.raises(ValueError, match=r"bench\.truth\.read_noise: detector noise needs a finite"):
        BenchConfig().replace(**{"truth.dark_current": 1.0})


def test_jitter_moves_each_exposure_and_repeats_for_a_seed():
    bench = truth_bench(jitter_rms=0.05)
    images = []
    for _ in range(2):
        bench.reset(seed=3)
        images.append([bench.image(np.zeros(62)) for _ in range(2)])
    np.testing.assert_array_equal(images[0][0], images[1][0])
    assert not np.array_equal(images[0][0], images[0][1])
    steady = truth_bench()
    steady.reset(seed=3)
    assert not np.allclose(images[0][0], steady.image(np.zeros(62)))
