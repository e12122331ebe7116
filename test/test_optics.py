"""Physical facts of the simulated bench (issues 2 and 9)."""

import math
from pathlib import Path

import numpy as np
import pytest

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import Bench, BenchConfig, config_from_dict, load_config
from darkhole_ros.optics.aberration import psd_coefficients, psd_model
from darkhole_ros.optics.coronagraph import IdealCoronagraph

ROOT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "bench.yaml"
CONFIG = load_config(ROOT_CONFIG)


def make_bench(**changes) -> Bench:
    return Bench(CONFIG.replace(**changes))


def flat(bench: Bench) -> np.ndarray:
    return np.zeros(bench.n_actuators)


@pytest.fixture(scope="module")
def bench() -> Bench:
    """The default bench (``fqpm`` coronagraph)."""
    return make_bench()


@pytest.fixture(scope="module")
def physical() -> Bench:
    return make_bench(**{"coronagraph.model": "physical"})


def test_yaml_holds_the_paper_defaults():
    assert CONFIG == BenchConfig()
    assert CONFIG.wavelength == 500e-9 and CONFIG.aberration.rms == 0.1


def test_geometry_counts(bench):
    assert bench.n_actuators == 62
    assert bench.dark_hole.sum() == 576
    assert bench.pupil.shape == (80, 80) and bench.dark_hole.shape == (48, 48)
    # pupil centred between pixels: symmetric under both flips
    assert np.array_equal(bench.pupil, bench.pupil[::-1])
    assert np.array_equal(bench.pupil, bench.pupil[:, ::-1])


@pytest.mark.parametrize("model", ["fqpm", "ideal"])
@pytest.mark.parametrize("precision", ["single", "double"])
def test_subtracting_coronagraphs_are_exactly_dark_without_aberration(model, precision):
    bench = make_bench(precision=precision, **{"coronagraph.model": model})
    assert np.all(bench.field(flat(bench)) == 0)


def test_physical_floor_is_set_by_the_pixelated_pupil(physical):
    floor = physical.contrast(physical.image(flat(physical)))
    # Documented in README: 1.3e-6 with a full-size Lyot stop (HCIPy: 1.2e-6).
    assert 3e-7 < floor < 1e-5
    undersized = make_bench(**{"coronagraph.model": "physical", "pupil.lyot_stop_ratio": 0.96})
    assert undersized.contrast(undersized.image(flat(undersized))) < floor / 2


@pytest.mark.parametrize("model", ["fqpm", "ideal", "physical"])
def test_piston_changes_no_image(model):
    bench = make_bench(**{"coronagraph.model": model, "precision": "double"})
    bench.reset(seed=3)
    reference = bench.image(flat(bench))
    bench.entrance_phase = bench.entrance_phase + 0.7 * bench.pupil
    np.testing.assert_allclose(bench.image(flat(bench)), reference, rtol=1e-9, atol=1e-12 * reference.max())


def test_direct_psf_peaks_at_one_on_axis():
    # an odd detector puts a pixel on the optical axis
    bench = make_bench(**{"detector.size_px": 49})
    psf = np.abs(bench.direct_field(flat(bench))) ** 2
    assert psf[24, 24] == pytest.approx(1.0, rel=1e-6)
    assert psf.max() == psf[24, 24]
    # a centred-between-pixels detector never reaches the peak
    standard = make_bench()
    assert 0.5 < (np.abs(standard.direct_field(flat(standard))) ** 2).max() < 1.0


def test_direct_path_conserves_energy():
    # 1 px per lambda/D over the full 80 lambda/D band: the MFT is a unitary DFT (Parseval)
    bench = make_bench(**{"detector.size_px": 80, "detector.sampling": 1.0, "precision": "double"})
    bench.reset(seed=1)
    pupil_field = bench.lyot_stop * bench.pupil_field(flat(bench))
    focal = np.abs(bench.direct_field(flat(bench))) ** 2 * np.sum(bench.lyot_stop * bench.pupil) ** 2 / 80**2
    assert focal.sum() == pytest.approx(np.sum(np.abs(pupil_field) ** 2), rel=1e-10)


def test_ideal_coronagraph_removes_exactly_the_pupil_mode_energy():
    bench = make_bench(precision="double")
    bench.reset(seed=2)
    field = bench.pupil_field(flat(bench))
    coronagraph = IdealCoronagraph(bench.pupil, bench.lyot_stop, np.complex128)
    removed = abs(np.sum(field * bench.pupil)) ** 2 / np.sum(bench.pupil**2)
    out = np.sum(np.abs(coronagraph.lyot_field(field)) ** 2)
    assert out == pytest.approx(np.sum(np.abs(field) ** 2) - removed, rel=1e-10)


def test_fqpm_is_the_physical_mask_minus_the_pupil_mode_through_it():
    """``fqpm(E) == physical(E) - <E, P>/<P, P> physical(P)`` (issue 9), to float precision."""
    for precision, tolerance in (("double", 1e-12), ("single", 1e-5)):
        fqpm = make_bench(precision=precision)
        physical = make_bench(precision=precision, **{"coronagraph.model": "physical"})
        fqpm.reset(seed=6)
        field = fqpm.pupil_field(flat(fqpm))
        amplitude = np.sum(field * fqpm.pupil) / np.sum(fqpm.pupil**2)
        expected = physical.propagate(field) - amplitude * physical.propagate(fqpm.pupil.astype(field.dtype))
        np.testing.assert_allclose(fqpm.propagate(field), expected,
                                   atol=tolerance * np.abs(expected).max())


def tilted_wavefront(bench: Bench, x_over_d: float, y_over_d: float) -> np.ndarray:
    """Pupil field of a point source at ``(x, y)`` lambda/D off axis."""
    n = bench.pupil.shape[0]
    axis = (np.arange(n) - (n - 1) / 2) / bench.config.pupil.diameter_px
    phase = 2 * np.pi * (x_over_d * axis[None, :] + y_over_d * axis[:, None])
    return bench.pupil * np.exp(1j * phase)


@pytest.mark.parametrize("separation, largest_ratio", [(0.5, 0.9), (1.5, 0.5)])
def test_fqpm_attenuates_a_source_on_a_transition_line_more_than_on_the_diagonal(separation, largest_ratio):
    """An FQPM's quadrant edges null a source that sits on them; a mode projection does not
    know about them (Rouan et al. 2000). Measured line / diagonal transmission: 0.81 at
    0.5 lambda/D, 0.36 at 1.5 lambda/D."""
    diagonal = separation / math.sqrt(2)

    def transmitted(model: str, x: float, y: float) -> float:
        bench = make_bench(precision="double", **{"coronagraph.model": model})
        return float(np.sum(np.abs(bench.propagate(tilted_wavefront(bench, x, y))) ** 2))

    on_line, on_diagonal = transmitted("fqpm", separation, 0.0), transmitted("fqpm", diagonal, diagonal)
    assert on_line < largest_ratio * on_diagonal
    ideal_line = transmitted("ideal", separation, 0.0)
    ideal_diagonal = transmitted("ideal", diagonal, diagonal)
    assert ideal_line == pytest.approx(ideal_diagonal, rel=0.02)
    # the mask acts on the off-axis light that the mode projection lets through
    assert on_line < largest_ratio * ideal_line


def test_physical_fqpm_creates_no_energy(physical):
    physical.reset(seed=2)
    field = physical.pupil_field(flat(physical))
    lyot = physical._coronagraph.lyot_field(field)
    assert np.sum(np.abs(lyot) ** 2) < np.sum(np.abs(field) ** 2)


def test_aberration_rms_mean_and_reproducibility(bench):
    inside = bench.pupil > 0
    bench.reset(seed=7)
    first = bench.entrance_phase.copy()
    assert np.sqrt(np.mean(first[inside] ** 2)) == pytest.approx(0.1, rel=1e-12)
    assert abs(first[inside].mean()) < 1e-15
    assert np.all(first[~inside] == 0)
    bench.reset(seed=7)
    assert np.array_equal(bench.entrance_phase, first)
    bench.reset(seed=8)
    assert not np.allclose(bench.entrance_phase, first)


@pytest.mark.parametrize("basis", ["all", "active"])
def test_aberration_basis_decides_whether_the_dm_can_cancel_it(basis):
    bench = make_bench(**{"aberration.basis": basis})
    inside = bench.pupil > 0
    span = np.concatenate([bench.dm.influence_functions()[:, inside], np.ones((1, inside.sum()))]).T
    residuals = []
    for seed in range(3):
        bench.reset(seed=seed)
        phase = bench.entrance_phase[inside]
        fit = np.linalg.lstsq(span, phase, rcond=None)[0]
        residuals.append(np.linalg.norm(phase - span @ fit) / np.linalg.norm(phase))
    if basis == "active":  # in the span of the 62 controlled actuators (plus piston)
        assert max(residuals) < 1e-9
    else:  # the inactive corner actuators' in-pupil tails are outside it
        assert min(residuals) > 1e-3
    with pytest.raises(ValueError, match="basis"):
        make_bench(**{"aberration.basis": "zernike"})


def test_aberration_psd_has_the_paper_knee():
    rng = np.random.default_rng(0)
    periodogram = np.mean([np.abs(np.fft.fft2(psd_coefficients(rng, 8, 4.3))) ** 2
                           for _ in range(4000)], axis=0)
    knees = np.linspace(2.0, 8.0, 601)

    def misfit(knee):
        model = psd_model(8, knee)
        scale = np.sum(periodogram * model) / np.sum(model**2)
        return np.sum((np.log(periodogram) - np.log(scale * model)) ** 2)

    best = knees[np.argmin([misfit(k) for k in knees])]
    assert best == pytest.approx(4.3, rel=0.05)


@pytest.mark.parametrize("model", ["fqpm", "ideal", "physical"])
def test_actuator_poke_is_linear_and_matches_the_jacobian(model):
    bench = make_bench(precision="double", **{"coronagraph.model": model})
    bench.reset(seed=4)
    jacobian = bench.field_jacobian(flat(bench))
    base = bench.field(flat(bench))
    poke = np.zeros(bench.n_actuators)
    poke[30] = 1e-10
    plus, minus = bench.field(poke) - base, bench.field(-poke) - base
    assert np.linalg.norm(plus + minus) < 1e-3 * np.linalg.norm(plus)  # antisymmetric to first order
    np.testing.assert_allclose((plus - minus) / 2e-10, jacobian[30], atol=1e-6 * np.abs(jacobian[30]).max())
    # a poke moves the field in the dark hole
    assert np.abs(plus[bench.dark_hole]).max() > 0


def test_batched_fields_equal_single_fields(bench):
    bench.reset(seed=5)
    rng = np.random.default_rng(1)
    commands = rng.normal(scale=5e-9, size=(70, bench.n_actuators))
    batched = bench.fields(commands)
    for i in (0, 33, 69):
        single = bench.field(commands[i])
        # float32 products summed in another order: 1e-6 of the field's scale
        np.testing.assert_allclose(batched[i], single, rtol=1e-5, atol=1e-6 * np.abs(single).max())


def test_batched_over_aberrations(bench):
    phases = []
    for seed in (10, 11, 12):
        bench.reset(seed=seed)
        phases.append(bench.entrance_phase.copy())
    fields = bench.fields(np.zeros((3, bench.n_actuators)), np.array(phases))
    np.testing.assert_allclose(fields[2], bench.field(flat(bench)), rtol=1e-5, atol=1e-9)
    assert not np.allclose(fields[0], fields[2])


@pytest.mark.parametrize("snr", [30.0, 10.0])
def test_photon_noise_mean_and_snr(snr):
    bench = make_bench(**{"noise.snr": snr})
    bench.reset(seed=6)
    clean = np.abs(bench.field(flat(bench))) ** 2
    stack = bench.images(np.zeros((600, bench.n_actuators)))
    mean, spread = stack.mean(axis=0), stack.std(axis=0)
    dh = bench.dark_hole
    assert bench.contrast(mean) == pytest.approx(bench.contrast(clean), rel=0.01)
    measured_snr = np.mean(mean[dh] / spread[dh])
    assert measured_snr == pytest.approx(snr, rel=0.05)


def test_exposure_follows_the_contrast():
    bench = make_bench(**{"noise.snr": 30.0})
    bench.reset(seed=6)
    initial = bench.photons_per_contrast
    deeper = bench.contrast(np.abs(bench.field(flat(bench))) ** 2) / 10
    bench._noise.adapt(deeper)
    assert bench.photons_per_contrast == pytest.approx(10 * initial)


def test_noiseless_image_is_deterministic(bench):
    bench.reset(seed=9)
    assert np.array_equal(bench.image(flat(bench)), bench.image(flat(bench)))
    assert math.isinf(bench.photons_per_contrast)


@pytest.mark.parametrize("command, message", [
    (np.zeros(61), "command: expected shape (62,)"),
    (np.full(62, np.nan), "command: contains NaN"),
    (np.zeros((2, 62)), "command: expected shape (62,)"),
])
def test_bad_commands_are_rejected(bench, command, message):
    pattern = message.replace("(", r"\(").replace(")", r"\)")
    # reset and step too, on this noise-free bench, where they propagate nothing
    calls = (bench.field, bench.image, bench.field_jacobian, bench.direct_field, bench.step,
             lambda bad: bench.reset(seed=0, command=bad))
    for call in calls:
        with pytest.raises(ValueError, match=pattern):
            call(command)


def test_bad_batches_are_rejected(bench):
    with pytest.raises(ValueError, match="command"):
        bench.fields(np.zeros((3, 61)))
    with pytest.raises(ValueError, match="entrance_phases: batch of 2"):
        bench.fields(np.zeros((3, 62)), np.zeros((2, 80, 80)))
    with pytest.raises(ValueError, match="pupil_field"):
        bench.propagate(np.zeros((3, 64, 64), complex))


def test_bad_entrance_phase_is_rejected(bench):
    with pytest.raises(ValueError, match="entrance_phase"):
        bench.entrance_phase = np.zeros((40, 40))


@pytest.mark.parametrize("changes, field", [
    ({"wavelength": -5e-7}, "bench.wavelength"),
    ({"coronagraph": {"model": "lyot"}}, "bench.coronagraph.model"),
    ({"coronagraph": {"fqpm_field_radius": 41.0}}, "bench.coronagraph.fqpm_field_radius"),
    ({"coronagraph": {"fqpm_sampling": math.nan}}, "bench.coronagraph.fqpm_sampling"),
    ({"dm": {"actuators": 8}}, "bench.dm.actuators"),
    ({"detector": {"size_px": 48.5}}, "bench.detector.size_px"),
    ({"noise": {"snr": -1.0}}, "bench.noise.snr"),
])
def test_bad_configuration_names_the_field(changes, field):
    data = section_to_dict(BenchConfig())
    for key, value in changes.items():
        if isinstance(value, dict):
            data[key].update(value)
        else:
            data[key] = value
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        config_from_dict(data)


def test_missing_config_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_config(tmp_path / "nope.yaml")


def test_default_fqpm_sampling_is_converged_and_coarse_sampling_is_not():
    """Issue 9: the default focal-plane sampling changes the dark-hole image by < 1 %."""
    from darkhole_ros.experiments.coronagraph_sampling import sampling_study

    default = CONFIG.coronagraph
    rows = sampling_study(CONFIG, [4.0, default.fqpm_sampling], [default.fqpm_field_radius], seeds=[0],
                          reference=(2 * default.fqpm_sampling, default.fqpm_field_radius))
    coarse, chosen = rows
    for state in ("aberrated", "corrected"):
        assert chosen.image_change[state] < 0.01
        assert coarse.image_change[state] > 3 * chosen.image_change[state]


def test_parameter_files_read_numbers_as_ros_does(tmp_path):
    """``1.0e6`` is a string to PyYAML (YAML 1.1) but a double to rcl: it must be a number."""
    text = (ROOT_CONFIG.read_text().replace("rms: 0.1 ", "rms: 1.0e-1 ")
            .replace("wavelength: 5.0e-7 ", "wavelength: 5e-7 "))
    path = tmp_path / "bench.yaml"
    path.write_text(text)
    assert load_config(path) == CONFIG


@pytest.mark.parametrize("kind, message", [("directory", "is a directory"), ("binary", "not a text file"),
                                           ("empty", "expected a ROS 2 parameter file")])
def test_unreadable_configuration_files_are_one_line_errors(tmp_path, kind, message):
    path = tmp_path / "bench.yaml"
    if kind == "directory":
        path.mkdir()
    elif kind == "binary":
        path.write_bytes(bytes(range(256)))
    else:
        path.write_text("")
    with pytest.raises(ValueError, match=message):
        load_config(path)


@pytest.mark.parametrize("changes, message", [
    ({"dark_hole.outer_radius": 0.1}, "bench.dark_hole: contains no detector pixel"),
    ({"dark_hole.outer_radius": 9.0}, r"bench.dark_hole.outer_radius: must be <= 8 lambda/D"),
])
def test_a_dark_hole_must_hold_pixels_and_fit_the_detector(changes, message):
    with pytest.raises(ValueError, match=message):
        make_bench(**changes)
