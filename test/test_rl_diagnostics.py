"""The model-correcting map a residual policy should learn on a mismatched bench, and the
error of a learned map against it."""

import numpy as np

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.rl.diagnostics import map_error, model_correcting_map
from darkhole_ros.wfsc import dark_hole_jacobian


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
