"""PolicyController: zero-initialised residual policy = PWP+EFC, same maps as the env,
save/load, a short training run end to end, and the shipped policy."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.rl import DarkHoleEnv, PolicyController, RLConfig
from darkhole_ros.rl.episode import run_policy_episode
from darkhole_ros.rl.pipeline import train_main
from darkhole_ros.rl.policy import attach_metadata
from darkhole_ros.rl.training import deterministic_actor, evaluate_contrast, load_sac_config, make_sac
from darkhole_ros.wfsc import WfscConfig, run_episode

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"buffer_size": 400, "learning_starts": 60, "batch_size": 32}


def small_sac(env, **changes):
    config = load_sac_config("config/sac.yaml")
    config.update(SMALL, **changes)
    return make_sac(env, config, seed=0)


def controller_of(model) -> PolicyController:
    return PolicyController(model, RLConfig(), Bench(BenchConfig()).dark_hole)


def test_untrained_residual_policy_is_exactly_pwp_efc():
    env = DarkHoleEnv()
    model = small_sac(env)
    bench = Bench(BenchConfig())
    record = run_policy_episode(bench, controller_of(model), seed=5, steps=5, config=WfscConfig())
    reference = run_episode(Bench(BenchConfig()), "pwp", seed=5, steps=5, config=WfscConfig())
    np.testing.assert_array_equal(record.contrast, reference.contrast)


def test_controller_uses_the_env_observation_and_action_maps():
    env = DarkHoleEnv()
    model = small_sac(env)
    with torch.no_grad():
        model.actor.mu.weight.normal_(0.0, 0.02)
    in_env = evaluate_contrast(env, deterministic_actor(model), [11])[0]
    in_loop = run_policy_episode(Bench(BenchConfig()), controller_of(model), seed=11, steps=5,
                                 config=WfscConfig()).contrast
    np.testing.assert_array_equal(in_loop, in_env)
    assert not np.allclose(in_loop, run_episode(Bench(BenchConfig()), seed=11).contrast, rtol=1e-3)


def test_save_load_round_trip_and_bad_files(tmp_path):
    env = DarkHoleEnv()
    model = small_sac(env)
    with torch.no_grad():
        model.actor.mu.bias.fill_(0.1)
    attach_metadata(model, BenchConfig(), WfscConfig(), RLConfig())
    model.save(tmp_path / "policy.zip")
    loaded = PolicyController.load(tmp_path / "policy.zip")
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(loaded.action(obs), controller_of(model).action(obs), rtol=1e-6)
    assert repr(loaded.rl_config) == repr(RLConfig()) and loaded.wfsc_config == WfscConfig()
    with pytest.raises(ValueError, match="no such file"):
        PolicyController.load(tmp_path / "missing.zip")
    bare = small_sac(env)
    bare.save(tmp_path / "bare.zip")
    with pytest.raises(ValueError, match="darkhole_ros configuration"):
        PolicyController.load(tmp_path / "bare.zip")
    with pytest.raises(ValueError, match="efc_proposal"):
        loaded.increment(np.zeros((48, 48)), run_episode(Bench(BenchConfig()), steps=1).estimates[0],
                         np.zeros(61))


def test_short_training_run_saves_resumes_reloads_and_evaluates(tmp_path):
    main = train_main
    config = load_sac_config("config/sac.yaml")
    config.update(SMALL, n_timesteps=150)
    config["behaviour_cloning"].update(episodes=4, epochs=2)
    config["training"].update(actor_warmup_steps=30, eval_freq=75, checkpoint_freq=75, eval_seeds=2)
    (tmp_path / "sac.yaml").write_text(yaml.safe_dump({"DarkHole-v0": config}))
    run = tmp_path / "run"
    common = ["--run-dir", str(run), "--sac-config", str(tmp_path / "sac.yaml"), "--no-progress"]
    assert main(common) == 0
    for name in ("best_model.zip", "checkpoint.zip", "checkpoint_replay_buffer.pkl", "eval.csv", "curve.png"):
        assert (run / name).is_file(), name
    assert main(common + ["--timesteps", "225"]) == 0       # resumes from the checkpoint
    record = yaml.safe_load((run / "run.yaml").read_text())["record"]
    assert record["sac_interactions"] == 225 and record["bc_interactions"] == 20
    rows = (run / "eval.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == [0, 75, 150, 225]
    controller = PolicyController.load(run / "best_model.zip")
    contrast = run_policy_episode(Bench(BenchConfig()), controller, seed=0, steps=5,
                                  config=controller.wfsc_config).contrast
    assert np.all(np.isfinite(contrast)) and contrast.shape == (6,)


def test_shipped_policy_digs_orders_of_magnitude_in_five_steps():
    controller = PolicyController.load()
    assert controller.metadata["training"]["sac_interactions"] >= 0
    for seed in (1000, 1001, 1002):
        contrast = run_policy_episode(Bench(controller.bench_config), controller, seed=seed, steps=5,
                                      config=controller.wfsc_config).contrast
        assert contrast[-1] < 1e-4 * contrast[0]
        assert math.isfinite(contrast[-1])


@pytest.mark.parametrize("snr", [math.inf, 30.0])
def test_shipped_policy_first_step_beats_pwp_efc_noiseless_and_under_photon_noise(snr):
    # Noiseless the first step is where the learned correction gains most (about 10x in the
    # median); at SNR 30 the noise-gated experts must not apply the noiseless fit, whose
    # noise amplification would leave the dark hole brighter than the aberration alone.
    controller = PolicyController.load()
    config = controller.bench_config.replace(**{"noise.snr": snr})
    seeds = range(2000, 2006)
    policy = [run_policy_episode(Bench(config), controller, seed=seed, steps=1,
                                 config=controller.wfsc_config).contrast[1] for seed in seeds]
    efc = [run_episode(Bench(config), "pwp", seed=seed, steps=1, config=controller.wfsc_config).contrast[1]
           for seed in seeds]
    assert np.median(policy) < (0.3 if math.isinf(snr) else 1.0) * np.median(efc)


def test_configuration_differences_name_what_the_policy_was_not_trained_on():
    controller = PolicyController.load()
    bench, wfsc = controller.bench_config, controller.wfsc_config
    assert controller.configuration_differences(bench.replace(**{"noise.snr": 10.0}), wfsc) == []
    # the default bench (fqpm) differs in its coronagraph; the ideal model has no mask plane
    default = BenchConfig()
    assert [line.split(":")[0] for line in controller.configuration_differences(default, wfsc)] == [
        "bench.coronagraph.fqpm_sampling", "bench.coronagraph.model"]
    assert controller.configuration_differences(default.replace(**{"coronagraph.model": "ideal"}), wfsc) == []
    lines = controller.configuration_differences(bench.replace(**{"coronagraph.model": "physical"}),
                                                 wfsc.replace(**{"pwp.probe_actuators": (27, 36)}))
    assert len(lines) == 2
    assert lines[0].startswith("bench.coronagraph.model: 'ideal' (policy) != 'physical'")
    assert lines[1].startswith("wfsc.pwp.probe_actuators: [27, 35] (policy) != [27, 36]")


def test_shipped_policy_is_not_much_worse_than_pwp_efc_on_a_coronagraph_it_was_not_trained_on():
    # On the physical FQPM model the gated experts alone leave the first step ~20x brighter
    # than PWP+EFC; their trust region must fade them (the shipped policy: 1.14x in the median).
    controller = PolicyController.load()
    config = controller.bench_config.replace(**{"coronagraph.model": "physical"})
    seeds = range(3000, 3006)
    policy = [run_policy_episode(Bench(config), controller, seed=seed, steps=1,
                                 config=controller.wfsc_config).contrast[1] for seed in seeds]
    efc = [run_episode(Bench(config), "pwp", seed=seed, steps=1, config=controller.wfsc_config).contrast[1]
           for seed in seeds]
    assert np.median(policy) < 2.0 * np.median(efc)


@pytest.mark.parametrize("arguments, message", [
    (["--eval-freq", "0"], "--eval-freq: must be >= 1"),
    (["--eval-seeds", "0"], "--eval-seeds: must be >= 1"),
    (["--collect", "x.npz", "--collect-episodes", "0"], "--collect-episodes: must be >= 1"),
    (["--bc-data", "missing.npz"], "--bc-data: no such file"),
    (["--export", "policy.pt"], "--export: policy.pt must end with .zip"),
])
def test_training_arguments_are_checked_before_any_work(tmp_path, capsys, arguments, message):
    with pytest.raises(SystemExit) as exit_info:
        train_main(["--run-dir", str(tmp_path / "run"), *arguments])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_run_that_never_checkpointed_does_not_impose_its_settings(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.yaml").write_text(yaml.safe_dump({"sac": {"n_timesteps": 1}, "seed": 7}))
    bad = tmp_path / "rl.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    rl:\n      kappa: -1.0\n")
    # the stale run.yaml is not reused: this command's (invalid) rl file is read and refused
    assert train_main(["--run-dir", str(run), "--rl-config", str(bad), "--no-progress"]) == 2
    assert "never checkpointed" in capsys.readouterr().out
