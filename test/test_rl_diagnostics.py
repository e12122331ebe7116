"""The model-correcting map a residual policy should learn on a mismatched bench, and the
error of a learned map against it."""

import numpy as np
import pytest

from darkhole_ros.experiments.map_error import (
    exploration_study,
    map_error_main,
    map_error_study,
    weak_direction_study,
)
from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.rl import DarkHoleEnv, RLConfig
from darkhole_ros.rl.diagnostics import map_error, map_error_cost, model_correcting_map
from darkhole_ros.wfsc import dark_hole_jacobian, run_episode


def test_per_actuator_gains_are_corrected_by_their_inverse():
    bench = Bench(BenchConfig().replace(**{"truth.gain_rms": 0.1, "truth.seed": 424242}))
    bench.reset(seed=0)
    correcting = model_correcting_map(bench)
    # G_t = G_m diag(g) exactly, so M = diag(1/g) up to the rounding of the single-precision
    # Jacobians, amplified at most by the condition number of the least-squares problem
    jacobian = dark_hole_jacobian(bench.calibrated_model())
    bound = np.linalg.cond(np.concatenate([jacobian.real, jacobian.imag])) * 8 * np.finfo(np.float32).eps
    np.testing.assert_allclose(correcting, np.diag(1.0 / bench.truth_draw.gains), rtol=0, atol=bound)
    ideal = map_error(correcting - np.eye(len(correcting)), correcting)
    assert ideal.relative == 0.0 and abs(ideal.diagonal_slope - 1) < 1e-12
    nominal = map_error(np.zeros_like(correcting), correcting)  # PWP+EFC's residual: none
    assert nominal.relative == 1.0 and nominal.diagonal_slope == 0.0


def test_a_map_off_its_diagonal_is_counted_there():
    correcting = np.diag([1.1, 0.9, 1.2])
    noisy = correcting - np.eye(3) + 0.05 * (1 - np.eye(3))
    error = map_error(noisy, correcting)
    np.testing.assert_allclose(error.off_diagonal, 0.05 * np.sqrt(6) / np.sqrt(0.06))
    np.testing.assert_allclose(error.diagonal_slope, 1.0)


@pytest.mark.parametrize("basis", ["actuators", "field"])
def test_without_a_map_error_the_increments_are_pwp_efcs(basis):
    env = DarkHoleEnv(rl_config=RLConfig(formulation="plain", action_basis=basis))
    contrast = map_error_cost(env, np.zeros((62, 62)), [4])[0]
    reference = run_episode(Bench(BenchConfig()), seed=4).contrast
    if basis == "actuators":  # p + 0 p is p
        np.testing.assert_array_equal(contrast, reference)
    else:  # T T^-1 p: rounding 1e-12 relative (cond(T) 32); a step 3000x below the start in field
        np.testing.assert_allclose(contrast, reference, rtol=1e-8)  # amplitude moves it < 1e-8


def test_the_field_basis_keeps_a_map_error_from_leaking_into_the_strong_directions():
    # measured with 3 draws x 20 seeds (docs/rl_map_error.md): at step 2, 368x PWP+EFC in the
    # actuator basis against 3.75x in the field basis; one draw and 4 seeds keep 10x of that 100x
    results = map_error_study(RLConfig(), [0.0, 0.03], draws=1, seeds=range(4))
    efc, actuators, field = (results[key][2] for key in
                             (("actuators", 0.0), ("actuators", 0.03), ("field", 0.03)))
    assert actuators > 100 * efc and field < 10 * efc and field < actuators / 10
    assert results[("field", 0.0)][2] == pytest.approx(efc, rel=1e-8)


def test_map_error_cli_refuses_a_bad_error_in_one_line(capsys):
    with pytest.raises(SystemExit) as stop:
        map_error_main(["--errors", "1.5"])
    assert stop.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--errors: each must be in [0, 1), got [1.5]" in line


def test_after_the_first_step_the_efc_increment_lies_in_the_weak_directions_and_needs_them():
    weak = weak_direction_study(RLConfig(), range(4))
    assert len(weak["singular"]) == 4 and np.all(weak["singular"] < 0.01)
    assert weak["fraction"][0] < 0.9 and np.all(weak["fraction"][1:] > 0.9)  # measured: 0.6, then 0.99-1
    # measured on seeds 0-3: 2.3e-9 without the 4 weakest, 5.6e-11 without 2 (20 seeds: 1.0e-9, 7.2e-11)
    assert weak["without 4"][-1] > 5 * weak["without 2"][-1] > 5 * 1e-11


def test_the_field_basis_moves_the_dm_more_but_never_beyond_its_amplification():
    widths = [("actuators", -3.0, -4.0), ("field", -3.0, -4.0)]
    # at 200 nm per unit the identity stays far inside the action box (0.15 at most): no clipping, and
    # both rows draw the same noise, so each field sample is |T n| for its actuator sample's |n|
    actuators, field = exploration_study(RLConfig(stroke=2e-7), widths, draws=5, seeds=range(3))
    env = DarkHoleEnv(rl_config=RLConfig(formulation="plain", action_basis="field"))
    eigenvalues = np.linalg.eigvalsh(env.basis.to_increment)  # 1 / sqrt(s^2 / s_max^2 + 1e-3)
    ratio = field["dm_motion"] / actuators["dm_motion"]  # measured 8.9
    assert eigenvalues.min() <= ratio <= eigenvalues.max() and eigenvalues.max() > 30
    assert ratio > 2 * eigenvalues.min()  # the weak directions' amplification shows
    assert field["contrast_over_efc"] > actuators["contrast_over_efc"]  # more field per action unit
