"""The RL environment: gymnasium/SB3 compliance, reproducibility, reward, action map,
termination, and equivalence of the zero residual action with PWP+EFC."""

import math
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.rl import (
    ENV_ID,
    DarkHoleEnv,
    RLConfig,
    action_from_increment,
    increment_from_action,
    load_rl_config,
    make_vec_env,
    reward,
)
from darkhole_ros.rl.bc import optimal_increment
from darkhole_ros.rl.config import migrate_record, rl_config_from_dict
from darkhole_ros.rl.diagnostics import real_jacobian
from darkhole_ros.wfsc import WfscConfig, dark_hole_jacobian, run_episode
from darkhole_ros.wfsc.adaptive import run_adaptive_episode


@pytest.fixture(scope="module")
def env():
    return DarkHoleEnv()


def test_check_env_passes_and_id_is_registered():
    check_env(DarkHoleEnv(), warn=True, skip_render_check=True)
    made = gymnasium.make(ENV_ID)
    assert made.unwrapped.action_space.shape == (62,)
    assert made.unwrapped.observation_space.shape == (62 + 2,)  # compact, the default
    paper = DarkHoleEnv(rl_config=RLConfig(observation="paper"))
    assert paper.observation_space.shape == (5 * 576 + 62 + 2,)


def test_compact_observation_is_the_tail_of_the_paper_observation():
    # the EFC increment in action units and the two scale scalars, identical in both
    for formulation in ("residual", "plain"):
        compact = DarkHoleEnv(rl_config=RLConfig(formulation=formulation)).reset(seed=4)[0]
        paper = DarkHoleEnv(rl_config=RLConfig(formulation=formulation, observation="paper")).reset(seed=4)[0]
        np.testing.assert_array_equal(compact, paper[-64:])
    assert np.sqrt(np.mean(compact[:62] ** 2)) > 0.05  # the EFC increment is there


def test_reset_with_seed_is_reproducible_and_seeds_differ(env):
    first, _ = env.reset(seed=7)
    phase = env.bench.entrance_phase.copy()
    again, _ = env.reset(seed=7)
    other, _ = env.reset(seed=8)
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)
    # Same seed, same aberration as the PWP+EFC loop's episode.
    bench = Bench(BenchConfig())
    bench.reset(seed=7)
    np.testing.assert_array_equal(bench.entrance_phase, phase)


@pytest.mark.parametrize("snr", [math.inf, 10.0])
def test_zero_residual_action_reproduces_pwp_efc_bit_for_bit(snr):
    env = DarkHoleEnv(rl_config=RLConfig(snr=snr))
    _, info = env.reset(seed=3)
    contrasts = [info["contrast"]]
    for _ in range(5):
        contrasts.append(env.step(np.zeros(62))[4]["contrast"])
    record = run_episode(Bench(BenchConfig().replace(**{"noise.snr": snr})), "pwp", seed=3, steps=5,
                         config=WfscConfig())
    np.testing.assert_array_equal(contrasts, record.contrast)



def test_on_the_adaptive_increment_the_zero_action_is_the_adaptive_model_with_a_fresh_fit_each_episode():
    bench_config = BenchConfig().replace(**{"truth.gain_rms": 0.1, "truth.seed": 424242, "noise.snr": 30.0})
    env = DarkHoleEnv(bench_config, rl_config=RLConfig(proposal="adaptive"))
    bench = Bench(bench_config)
    for seed in (3, 4):  # the second episode starts from the model's gains again
        _, info = env.reset(seed=seed)
        contrasts = [info["contrast"]]
        for _ in range(5):
            contrasts.append(env.step(np.zeros(62))[4]["contrast"])
        np.testing.assert_array_equal(contrasts, run_adaptive_episode(bench, seed, 5, WfscConfig()).contrast)
    nominal = run_episode(bench, "pwp", seed=4, steps=5, config=WfscConfig()).contrast
    assert contrasts[1] == nominal[1]  # step 1 knows no gain yet
    assert contrasts[-1] < 0.5 * nominal[-1]  # measured: 0.15 (1.1e-7 against 7.0e-7)

def test_reward_matches_the_formula_on_a_hand_computed_case(env):
    assert reward(1e-4, 1e-6) == pytest.approx(6.0 * 2.0)      # -log10(1e-6) * log10(100)
    assert reward(1e-6, 1e-5) == pytest.approx(5.0 * -1.0)     # degradation is penalised
    _, info = env.reset(seed=1)
    before = info["contrast"]
    _, r, _, _, info = env.step(np.zeros(62))
    assert r == pytest.approx(-math.log10(info["contrast"]) * math.log10(before / info["contrast"]))
    assert r > 0


def test_plain_action_is_clipped_and_scaled_by_the_stroke():
    config = RLConfig(formulation="plain", stroke=2e-9)
    env = DarkHoleEnv(rl_config=config)
    env.reset(seed=0)
    action = np.linspace(-3.0, 3.0, 62)
    env.step(action)
    np.testing.assert_allclose(env.command, 2e-9 * np.clip(action, -1, 1))


def test_residual_action_is_efc_plus_kappa_rms_and_inverts(env):
    env.reset(seed=2)
    efc = env.efc_increment.copy()
    scale = env.rl_config.kappa * np.sqrt(np.mean(efc**2))
    action = np.full(62, 0.5)
    np.testing.assert_allclose(increment_from_action(action, efc, env.rl_config), efc + 0.5 * scale)
    np.testing.assert_allclose(increment_from_action(np.full(62, 9.0), efc, env.rl_config), efc + scale)
    np.testing.assert_allclose(action_from_increment(efc + 0.25 * scale, efc, env.rl_config), 0.25)
    env.step(action)
    # the DM reaches the command within its stroke, as the DM driver clamps it
    limit = env.bench.config.dm.max_stroke
    np.testing.assert_allclose(env.command, np.clip(efc + 0.5 * scale, -limit, limit))


FIELD = RLConfig(formulation="plain", action_basis="field", stroke=2e-7)


def test_a_field_basis_action_unit_moves_the_dark_hole_field_alike_along_every_strong_direction():
    env = DarkHoleEnv(rl_config=FIELD)
    jacobian = real_jacobian(dark_hole_jacobian(env.efc.model))
    singular = np.linalg.svd(jacobian, compute_uv=False)
    alpha2 = 10.0**FIELD.field_regularisation * singular[0] ** 2
    # G T = U diag(s_max s / sqrt(s^2 + alpha^2)) V^T: the field moved per action unit, direction by direction
    moved = np.linalg.svd(jacobian @ env.basis.to_increment, compute_uv=False)
    np.testing.assert_allclose(moved, singular[0] * singular / np.sqrt(singular**2 + alpha2), rtol=1e-9)
    strong = singular > 10 * np.sqrt(alpha2)  # 33 of 62 directions, each moved within 0.5 % of s_max
    assert strong.sum() == 33 and np.all(moved[strong] > 0.995 * singular[0])
    assert singular[0] / singular[-1] > 500  # against 1: what the actuator axes would give
    # T symmetric (G^T G's function, whatever the SVD's vectors), its inverse the observation's map;
    # rounding: cond(T) <= 1 / sqrt(10^beta) = 32, times the 62-term sums' 1e-16
    np.testing.assert_allclose(env.basis.to_increment, env.basis.to_increment.T, atol=1e-12)
    np.testing.assert_allclose(env.basis.to_increment @ env.basis.to_action, np.eye(62), atol=1e-12)


def test_in_the_field_basis_the_observed_efc_increment_is_the_action_that_reproduces_it():
    env = DarkHoleEnv(rl_config=FIELD)
    obs, _ = env.reset(seed=3)
    efc = env.efc_increment
    identity = action_from_increment(efc, efc, FIELD, env.basis, clip=False)
    np.testing.assert_array_equal(obs[:62], identity.astype(np.float32))
    scale = np.max(np.abs(efc))  # rounding bound of the round trip: cond(T) 32 x 62 x 1e-16, relative
    round_trip = increment_from_action(identity, efc, FIELD, env.basis)
    np.testing.assert_allclose(round_trip, efc, atol=1e-12 * scale)
    assert np.max(np.abs(identity)) < 1.0  # inside the action box: reproducible as an action
    env.step(identity)
    np.testing.assert_allclose(env.command, efc, atol=1e-12 * scale)
    with pytest.raises(ValueError, match="rl.action_basis: field needs formulation plain"):
        RLConfig(action_basis="field").validate()
    with pytest.raises(ValueError, match="rl.action_basis: field needs FieldBasis"):
        increment_from_action(identity, efc, FIELD)
    with pytest.raises(ValueError, match="rl.field_regularisation"):
        FIELD.replace(field_regularisation=1.0)


def test_early_termination_fires_when_the_contrast_diverges():
    env = DarkHoleEnv(rl_config=RLConfig(formulation="plain", stroke=5e-8, divergence_factor=10.0))
    _, info = env.reset(seed=0)
    _, _, terminated, truncated, step_info = env.step(np.random.default_rng(0).choice([-1.0, 1.0], 62))
    assert step_info["contrast"] > 10.0 * info["contrast"]
    assert terminated and not truncated


@pytest.mark.parametrize("steps", [5, 2])
def test_normal_episode_is_truncated_after_the_loops_steps(env, steps):
    if steps != env.wfsc_config.steps:  # the episode length is wfsc.steps, the closed loop's
        env = DarkHoleEnv(wfsc_config=WfscConfig(steps=steps))
    env.reset(seed=0)
    flags = [env.step(np.zeros(62))[2:4] for _ in range(steps)]
    assert flags[:-1] == [(False, False)] * (steps - 1)
    assert flags[-1] == (False, True)
    with pytest.raises(ValueError, match="wfsc.steps"):
        DarkHoleEnv(wfsc_config=WfscConfig(steps=0))


def test_bad_input_raises_clear_value_errors(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(61))
    with pytest.raises(ValueError, match="action"):
        env.step(np.full(62, np.nan))
    with pytest.raises(ValueError, match="rl.formulation"):
        RLConfig(formulation="hybrid").validate()
    with pytest.raises(ValueError, match="rl.kappa"):
        RLConfig().replace(kappa=-1.0)
    with pytest.raises(ValueError, match="rl.observation"):
        RLConfig(observation="pixels").validate()
    with pytest.raises(ValueError, match="n_envs"):
        make_vec_env(0)


def test_shipped_configuration_file_loads():
    config = load_rl_config("config/rl.yaml")
    assert config.formulation == "residual" and repr(config) == repr(RLConfig())  # repr: snr is NaN


def test_a_record_from_before_issue_22_moves_its_episode_length_to_wfsc_steps(tmp_path):
    stored = {"wfsc": {"steps": 5, "pwp": {"probe_amplitude": 2e-8}},
              "rl": {"episode_steps": 1, "kappa": 2.0}, "seed": 3}
    migrated = migrate_record(stored)
    assert migrated == {"wfsc": {"steps": 1, "pwp": {"probe_amplitude": 2e-8}}, "rl": {"kappa": 2.0},
                        "seed": 3}
    assert stored["rl"]["episode_steps"] == 1 and stored["wfsc"]["steps"] == 5  # the stored record untouched
    # an rl section alone (no wfsc section to move it to): the key is dropped
    assert migrate_record({"rl": {"episode_steps": 1, "kappa": 2.0}}) == {"rl": {"kappa": 2.0}}
    assert migrate_record({"wfsc": {"steps": 5}, "rl": {}}) == {"wfsc": {"steps": 5}, "rl": {}}
    assert migrate_record({"bench": {}}) == {"bench": {}}
    with pytest.raises(ValueError, match="rl.episode_steps: unknown configuration field"):
        rl_config_from_dict({"episode_steps": 5})  # the schema itself no longer has it
    # a parameter file written before (the shipped rl.yaml with the old key) is what a user
    # states: refused in one line naming the key's new home, not moved or dropped in silence
    old = tmp_path / "rl.yaml"
    shipped = Path("config/rl.yaml").read_text()
    old.write_text(shipped.replace("      kappa:", "      episode_steps: 1\n      kappa:"))
    assert "episode_steps: 1" in old.read_text()
    retired = r"^rl.episode_steps: retired, the episode length is wfsc.steps now .*"
    with pytest.raises(ValueError, match=retired + str(old)):
        load_rl_config(old)


def test_vectorised_env_steps_several_copies():
    vec = make_vec_env(2, seed=0)
    obs = vec.reset()
    obs, rewards, dones, _ = vec.step(np.zeros((2, 62), np.float32))
    assert obs.shape == (2, 64) and rewards.shape == (2,)
    assert not np.allclose(obs[0], obs[1])


def test_behaviour_cloning_label_digs_far_deeper_than_one_efc_step(env):
    env.reset(seed=4)
    label = optimal_increment(env.bench, env.command)
    efc_contrast = env.bench.noiseless_contrast(env.command + env.efc_increment)
    assert env.bench.noiseless_contrast(env.command + label) < efc_contrast / 10
