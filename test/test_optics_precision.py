"""Single precision against a double-precision reference, and the row-stacked products
(issue 24: the propagation's work outside its matrix products)."""

from pathlib import Path

import numpy as np
import pytest

from darkhole_ros.optics import Bench, load_config
from darkhole_ros.optics.stacks import left, recording, right

CONFIG = load_config(Path(__file__).resolve().parents[1] / "config" / "bench.yaml")


def bench_pair(**changes) -> tuple[Bench, Bench]:
    """The same bench in single and in double precision, reset on one seed."""
    single, double = (Bench(CONFIG.replace(precision=precision, **changes))
                      for precision in ("single", "double"))
    for bench in (single, double):
        bench.reset(seed=5)
    return single, double


@pytest.mark.parametrize("model", ["fqpm", "ideal", "physical"])
@pytest.mark.parametrize("truth", [{}, {"truth.gain_rms": 0.1}])
def test_single_precision_is_within_float32_rounding_of_double(model, truth):
    """Fields and frames, one at a time and batched, single against double: at most 8e-7
    (fields) and 1.3e-6 (frames) of the largest value (measured, three draws of commands)."""
    single, double = bench_pair(**{"coronagraph.model": model}, **truth)
    commands = np.random.default_rng(1).normal(scale=5e-9, size=(70, single.n_actuators))
    reference = double.fields(commands)
    frames = double.images(commands)
    for index in (0, 69):
        field = single.field(commands[index])
        assert np.abs(field - reference[index]).max() <= 2e-6 * np.abs(reference[index]).max()
        frame = single.image(commands[index])
        assert np.abs(frame - frames[index]).max() <= 2e-6 * frames[index].max()
    assert np.abs(single.fields(commands) - reference).max() <= 2e-6 * np.abs(reference).max()
    assert np.abs(single.images(commands) - frames).max() <= 2e-6 * frames.max()


def test_mode_amplitude_is_as_accurate_as_a_double_sum():
    """Row sums in single precision, their sum in double: at most 4.2e-8 relative (measured,
    8 seeds of 64 commands), the rounding of the result; a one-pass single-precision sum
    over the pupil leaves 2.6e-7."""
    single, _ = bench_pair()
    subtraction = single._coronagraph.subtraction
    commands = np.random.default_rng(2).normal(scale=2e-8, size=(64, single.n_actuators))
    field = single._pupil_field(commands)
    amplitude = subtraction.mode_amplitude(field)
    exact = subtraction.mode_amplitude(field.astype(np.complex128))
    assert np.max(np.abs(amplitude - exact) / np.abs(exact)) <= 6e-8


def test_row_stacked_products_act_on_each_field():
    rng = np.random.default_rng(3)
    fields = rng.normal(size=(5, 6, 7)) + 1j * rng.normal(size=(5, 6, 7))
    stack = np.ascontiguousarray(fields.transpose(1, 0, 2))  # (6, 5, 7)
    rows, cols = rng.normal(size=(4, 6)), rng.normal(size=(7, 3))
    product = right(left(rows, stack), cols)
    expected = np.stack([rows @ field @ cols for field in fields])
    np.testing.assert_allclose(product.transpose(1, 0, 2), expected, rtol=1e-12, atol=1e-12)


def test_recording_collects_the_products_of_one_image_and_only_inside_the_block():
    bench = Bench(CONFIG)
    with recording() as products:
        bench.image(np.zeros(bench.n_actuators))
    shapes = [(a.shape, b.shape) for a, b in products]
    # DM phase, the mask round trip K E K^T, the propagation to the detector
    assert shapes == [((80, 8), (8, 8)), ((80, 8), (8, 80)), ((80, 80), (80, 80)), ((80, 80), (80, 80)),
                      ((48, 80), (80, 80)), ((48, 80), (80, 48))]
    assert products[2][0].dtype == np.complex64
    bench.image(np.zeros(bench.n_actuators))
    assert len(products) == 6


def test_propagate_leaves_its_input_unchanged():
    bench = Bench(CONFIG)
    bench.reset(seed=1)
    for field in (bench.pupil_field(np.zeros(bench.n_actuators)),
                  bench.pupil_field(np.zeros((3, bench.n_actuators)))):
        before = field.copy()
        bench.propagate(field)
        np.testing.assert_array_equal(field, before)


def test_results_are_not_work_arrays():
    """The workspace is reused by the next call: nothing a call returns may be one of its
    arrays (a 96-px detector puts even one field's arrays in the workspace)."""
    bench = Bench(CONFIG.replace(**{"detector.size_px": 96}))
    bench.reset(seed=2)
    rng = np.random.default_rng(4)
    first, second = (rng.normal(scale=5e-9, size=(70, bench.n_actuators)) for _ in range(2))
    calls = (bench.field, bench.image, bench.pupil_field, bench.field_jacobian, bench.fields, bench.images)
    for call in calls:
        one, two = (first, second) if call in (bench.fields, bench.images) else (first[0], second[0])
        result = call(one)
        kept = result.copy()
        call(two)
        np.testing.assert_array_equal(result, kept)
