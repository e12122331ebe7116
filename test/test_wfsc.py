"""Behavioural tests of PWP + EFC (darkhole_ros.wfsc) on the simulated bench."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from conftest import LabDevices

from darkhole_ros.optics import Bench, BenchConfig, load_config
from darkhole_ros.wfsc import (
    EFC,
    FieldEstimate,
    PairwiseProbing,
    PerfectEstimator,
    dark_hole_jacobian,
    estimator_and_efc,
    load_wfsc_config,
    run_episode,
    synthetic_model,
    wfsc_config_from_dict,
)
from darkhole_ros.wfsc.bench_interface import BenchDevice, BenchTruth
from darkhole_ros.wfsc.config import EfcConfig, PwpConfig

ROOT = Path(__file__).resolve().parents[1]
SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def bench_config():
    return load_config(ROOT / "config" / "bench.yaml")


@pytest.fixture(scope="module")
def config():
    return load_wfsc_config(ROOT / "config" / "wfsc.yaml")


@pytest.fixture()
def bench(bench_config):
    return Bench(bench_config)


@pytest.fixture(scope="module")
def model(bench_config):
    return synthetic_model(bench_config)


def test_config_file_matches_dataclass_defaults(config):
    assert config.pwp.probe_amplitude == pytest.approx(20e-9)  # paper: 20 nm per signed probe
    assert config.pwp.probe_model == "flat"
    assert config.steps == 5


@pytest.mark.parametrize("field, value", [
    ("pwp.probe_amplitude", -1e-9), ("pwp.probe_model", "curved"), ("pwp.probe_actuators", [3, 3]),
    ("efc.gain", 0.0), ("efc.regularisation", "lasso"), ("efc.schedule", []), ("steps", 0)])
def test_bad_configuration_names_the_field(config, field, value):
    with pytest.raises(ValueError, match=f"wfsc.{field}"):
        config.replace(**{field: value})


def test_unknown_configuration_field_is_rejected():
    with pytest.raises(ValueError, match="wfsc.efc.beta"):
        wfsc_config_from_dict({"efc": {"beta": 1.0}})


def test_estimator_and_efc_are_the_loops_pwp_and_efc_shared_by_loops_that_differ_elsewhere(bench_config,
                                                                                             config):
    pwp, efc = estimator_and_efc(bench_config, config)
    assert isinstance(pwp, PairwiseProbing) and isinstance(efc, EFC)
    assert (pwp.config, efc.config) == (config.pwp, config.efc)
    # on one model, the synthetic one (not necessarily synthetic_model's cached object: an
    # earlier test of the same process may have built this pair, and that cache evicted its model)
    assert pwp.model is efc.model and pwp.model.config == synthetic_model(bench_config).config
    shorter = estimator_and_efc(bench_config, config.replace(steps=1, **{"iefc.gain": 0.5}))
    assert shorter[0] is pwp and shorter[1] is efc  # one build (one Jacobian) for both loops
    other = estimator_and_efc(bench_config, config.replace(**{"efc.gain": 0.5}))
    assert other[0] is not pwp and other[1].config.gain == 0.5


def test_jacobian_is_the_derivative_of_the_model_field(model):
    jacobian = dark_hole_jacobian(model)
    assert jacobian.shape == (int(model.dark_hole.sum()), model.n_actuators)
    step = 1e-10
    poke = np.zeros(model.n_actuators)
    poke[30] = step
    zero_phase = np.zeros(model.pupil.shape)
    fields = model.fields(np.stack([poke, -poke]), entrance_phases=zero_phase)
    finite_difference = (fields[0] - fields[1])[model.dark_hole] / (2 * step)
    np.testing.assert_allclose(jacobian[:, 30], finite_difference, rtol=0, atol=1e-3 * np.abs(jacobian).max())


def test_jacobian_ignores_the_models_aberration(bench):
    bench.reset(seed=5)
    np.testing.assert_array_equal(dark_hole_jacobian(bench), dark_hole_jacobian(Bench(bench.config)))


def test_probe_commands_are_signed_pairs(model, config):
    probes = PairwiseProbing(model, config.pwp).probe_commands
    assert probes.shape == (4, model.n_actuators)
    np.testing.assert_array_equal(probes[0], -probes[1])
    np.testing.assert_array_equal(probes[2], -probes[3])
    assert np.abs(probes).max() == pytest.approx(20e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_noiseless_pwp_estimates_the_initial_field(bench, model, config, seed):
    # Defended bound: the probe model ignores the 0.1 rad aberration, so the probe fields
    # are off by ~10 %; measured 0.2-0.5 % on seeds 0, 1, 3 and 10.6 % on seed 2.
    bench.reset(seed=seed)
    pwp = PairwiseProbing(model, config.pwp)
    command = np.zeros(bench.n_actuators)
    estimate = pwp.estimate(np.stack([bench.image(command + p) for p in pwp.probe_commands]), command)
    truth = bench.field(command)[bench.dark_hole]
    error = np.sum(np.abs(estimate.field[bench.dark_hole] - truth) ** 2) / np.sum(np.abs(truth) ** 2)
    assert error < 0.15
    assert not np.any(estimate.valid & ~bench.dark_hole)
    assert np.all(estimate.field[~bench.dark_hole] == 0)
    assert np.all(estimate.conditioning[bench.dark_hole] >= 1.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_perfect_estimation_efc_is_below_1e_9_within_two_steps(bench, config, seed):
    record = run_episode(bench, "perfect", seed=seed, steps=2, config=config)
    assert record.contrast[0] > 1e-5
    assert record.contrast[2] < 1e-9


@pytest.mark.parametrize("seed", SEEDS)
def test_pwp_efc_is_below_1e_9_within_five_steps(bench, config, seed):
    record = run_episode(bench, "pwp", seed=seed, steps=5, config=config)
    assert record.contrast.min() < 1e-9
    assert record.contrast[5] < 1e-9


def test_single_actuator_aberration_is_removed_by_one_step(bench, model, config):
    actuator, opd = 30, 1e-9
    bench.reset(seed=0)
    radians_per_metre = 2 * np.pi / bench.config.wavelength
    bench.entrance_phase = radians_per_metre * opd * bench.dm.influence_functions()[actuator]
    efc = EFC(model, config.efc)
    flat = np.zeros(bench.n_actuators)
    before = bench.contrast(np.abs(bench.field(flat)) ** 2)
    increment = efc.increment(PerfectEstimator(bench).estimate(flat), flat)
    expected = np.zeros(bench.n_actuators)
    expected[actuator] = -opd
    np.testing.assert_allclose(increment, expected, rtol=0, atol=0.01 * opd)
    after = bench.contrast(np.abs(bench.field(increment)) ** 2)
    assert after < 1e-4 * before  # second-order residual of a 0.013 rad phase


@pytest.mark.parametrize("regularisation", ["tikhonov", "truncation"])
def test_heavier_regularisation_gives_smaller_commands(bench, model, regularisation):
    bench.reset(seed=1)
    flat = np.zeros(bench.n_actuators)
    estimate = PerfectEstimator(bench).estimate(flat)
    schedule = (-4.0, -3.0, -2.0, -1.5, -1.0)
    efc = EFC(model, EfcConfig(regularisation=regularisation, schedule=schedule))
    norms = [np.linalg.norm(efc.increment(estimate, flat, step)) for step in range(len(schedule))]
    # truncation keeps the same modes while no singular value lies between two thresholds
    assert np.all(np.diff(norms) <= 0) and norms[-1] < 0.95 * norms[0], norms


def test_schedule_last_entry_repeats(bench, model):
    bench.reset(seed=1)
    flat = np.zeros(bench.n_actuators)
    estimate = PerfectEstimator(bench).estimate(flat)
    efc = EFC(model, EfcConfig(schedule=(-2.0, -5.0)))
    np.testing.assert_array_equal(efc.increment(estimate, flat, 1), efc.increment(estimate, flat, 9))


def test_documented_step_order_reproduces_run_episode_with_noise(bench_config, config):
    noisy = bench_config.replace(**{"noise.snr": 30.0})
    record = run_episode(Bench(noisy), "pwp", seed=7, steps=3, config=config)
    bench, model = Bench(noisy), synthetic_model(noisy)
    pwp, efc = PairwiseProbing(model, config.pwp), EFC(model, config.efc)
    bench.reset(seed=7)
    command = np.zeros(bench.n_actuators)
    for step in range(3):
        science = bench.image(command)
        np.testing.assert_array_equal(science, record.science_images[step])
        probe_images = np.stack([bench.image(command + p) for p in pwp.probe_commands])
        command = command + efc.increment(pwp.estimate(probe_images, command), command, step)
        bench.adapt_exposure(command)
        np.testing.assert_array_equal(command, record.commands[step + 1])
    np.testing.assert_array_equal(bench.image(command), record.science_images[3])
    assert record.measured_contrast[0] != record.contrast[0]  # the noise is really there


def test_episode_record_shapes(bench, config):
    record = run_episode(bench, "pwp", seed=0, steps=2, config=config, final_estimate=True)
    assert record.contrast.shape == record.measured_contrast.shape == (3,)
    assert record.science_images.shape == (3, 48, 48)
    assert record.commands.shape == (3, bench.n_actuators)
    assert record.increments.shape == (2, bench.n_actuators)
    assert len(record.estimates) == 2 and record.final_estimate is not None
    np.testing.assert_allclose(record.contrast, record.measured_contrast, rtol=1e-5)  # noiseless


def test_snr_10_converges(bench_config, config):
    bench = Bench(bench_config.replace(**{"noise.snr": 10.0}))
    # Seed 0; seed 2 (the one with a 10 % initial estimation error) diverges at SNR 10.
    record = run_episode(bench, "pwp", seed=0, steps=5, config=config)
    assert record.contrast[5] < 1e-3 * record.contrast[0]


# ----------------------------------------------------------------- bad input
def _estimate(shape=(48, 48), value=0.0):
    field = np.full(shape, value, complex)
    return FieldEstimate(field=field, valid=np.ones(shape, bool), conditioning=np.ones(shape))


def test_efc_rejects_bad_estimates(model, config):
    efc = EFC(model, config.efc)
    flat = np.zeros(model.n_actuators)
    with pytest.raises(ValueError, match="estimate"):
        efc.increment(_estimate((47, 48)), flat)
    with pytest.raises(ValueError, match="estimate"):
        efc.increment(_estimate(value=np.nan), flat)
    with pytest.raises(ValueError, match="estimate"):
        efc.increment(np.zeros((48, 48)), flat)
    with pytest.raises(ValueError, match="command"):
        efc.increment(_estimate(), np.zeros(61))
    with pytest.raises(ValueError, match="step"):
        efc.increment(_estimate(), flat, -1)


def test_pwp_rejects_bad_images(model, config):
    pwp = PairwiseProbing(model, config.pwp)
    flat = np.zeros(model.n_actuators)
    with pytest.raises(ValueError, match="probe_images"):
        pwp.estimate(np.zeros((3, 48, 48)), flat)
    with pytest.raises(ValueError, match="probe_images"):
        pwp.estimate(np.full((4, 48, 48), np.inf), flat)
    with pytest.raises(ValueError, match="command"):
        pwp.estimate(np.zeros((4, 48, 48)), np.full(model.n_actuators, np.nan))


def test_singular_probe_sets_are_rejected(model, config):
    with pytest.raises(ValueError, match="probe_actuators"):
        PairwiseProbing(model, dataclasses.replace(config.pwp, probe_actuators=(27, 27)))
    with pytest.raises(ValueError, match="probe_actuators"):
        PairwiseProbing(model, dataclasses.replace(config.pwp, probe_actuators=(27, 99)))
    # Two probes whose fields are nearly proportional everywhere: a near-perfect
    # conditioning requirement leaves no pixel usable.
    with pytest.raises(ValueError, match="singular"):
        PairwiseProbing(model, PwpConfig(probe_actuators=(27, 35), max_condition=1.0))


def test_run_episode_rejects_unknown_estimator(bench, config):
    with pytest.raises(ValueError, match="estimator"):
        run_episode(bench, "oracle", seed=0, steps=1, config=config)


def test_the_loop_keeps_the_dm_within_its_stroke_as_the_driver_does(config):
    # seed 2 on the default bench asks for 115 nm at step 1; the DM stops at 100 nm
    bench = Bench(load_config())
    limit = bench.config.dm.max_stroke
    record = run_episode(bench, "pwp", seed=2, steps=1, config=config)
    assert np.abs(record.increments).max() > limit
    assert np.abs(record.commands).max() == pytest.approx(limit)
    reached = np.clip(record.increments[0], -limit, limit)
    assert record.contrast[1] == pytest.approx(bench.noiseless_contrast(reached))


def test_the_loop_runs_on_a_bench_that_has_only_its_devices():
    config = BenchConfig().replace(**{"noise.snr": 30.0})
    lab = LabDevices(Bench(config))
    assert isinstance(lab, BenchDevice) and not isinstance(lab, BenchTruth)
    record = run_episode(lab, "pwp", seed=2, steps=3)
    simulated = run_episode(Bench(config), "pwp", seed=2, steps=3)
    # the same exposures in the same order: the same photon-noise draws, the same episode
    np.testing.assert_array_equal(record.measured_contrast, simulated.measured_contrast)
    np.testing.assert_array_equal(record.contrast, record.measured_contrast)  # nothing noiseless to score
    assert record.entrance_phase.size == 0
    with pytest.raises(ValueError, match="only a simulated bench knows"):
        run_episode(lab, "perfect", seed=2, steps=1)
