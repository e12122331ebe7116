"""PolicyController and the training pipeline: the zero-initialised residual policy is
PWP+EFC, the controller uses the env's maps, save/load, the physics-shaped critic, a short
run of each formulation end to end, argument and configuration errors, and the shipped policy."""

import dataclasses
import importlib.resources
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3 import SAC

from darkhole_ros.experiments.cli import evaluate_main
from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.rl import DarkHoleEnv, PolicyController, RLConfig
from darkhole_ros.rl.config import load_sac_config, sac_config_from_dict
from darkhole_ros.rl.critic import ContrastCritic, PredictedContrast
from darkhole_ros.rl.episode import run_policy_episode
from darkhole_ros.rl.pipeline import train_main
from darkhole_ros.rl.policy import actor_action, attach_metadata, default_policy_path
from darkhole_ros.rl.training import FineTuneSAC, Sb3OwnSAC, make_sac
from darkhole_ros.wfsc import WfscConfig, run_episode

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"buffer_size": 400, "learning_starts": 60, "batch_size": 32}


def small_config(path: Path = ROOT / "config" / "sac.yaml", **changes):
    data = load_sac_config(path).to_dict()
    data.update(SMALL, **changes)
    return sac_config_from_dict(data)


def small_sac(env, **changes):
    return make_sac(env, small_config(**changes), env.rl_config, seed=0)


def controller_of(model) -> PolicyController:
    return PolicyController(model, RLConfig(), Bench(BenchConfig()).dark_hole)


@pytest.mark.parametrize("policy", ["ContrastPolicy", "MlpPolicy"])
def test_untrained_residual_policy_is_exactly_pwp_efc(policy):
    model = small_sac(DarkHoleEnv(), policy=policy)
    record = run_policy_episode(Bench(BenchConfig()), controller_of(model), seed=5, steps=5,
                                config=WfscConfig())
    reference = run_episode(Bench(BenchConfig()), "pwp", seed=5, steps=5, config=WfscConfig())
    np.testing.assert_array_equal(record.contrast, reference.contrast)


def test_controller_uses_the_env_observation_and_action_maps():
    env = DarkHoleEnv()
    model = small_sac(env)
    with torch.no_grad():
        model.actor.mu.weight.normal_(0.0, 0.02)
    obs, info = env.reset(seed=11)  # the env's episode under the deterministic actor
    in_env = [info["contrast"]]
    for _ in range(env.wfsc_config.steps):
        obs, _, terminated, _, info = env.step(actor_action(model, obs))
        in_env.append(info["contrast"])
        assert not terminated
    in_loop = run_policy_episode(Bench(BenchConfig()), controller_of(model), seed=11, steps=5,
                                 config=WfscConfig()).contrast
    np.testing.assert_array_equal(in_loop, in_env)
    assert not np.allclose(in_loop, run_episode(Bench(BenchConfig()), seed=11).contrast, rtol=1e-3)


def test_a_saved_field_basis_policy_acts_in_the_loop_as_in_the_env(tmp_path):
    # the rl_policy node's path: the zip's configuration rebuilds the field basis from the model
    rl = RLConfig(formulation="plain", action_basis="field", stroke=2e-7)
    env = DarkHoleEnv(rl_config=rl)
    model = small_sac(env)
    with torch.no_grad():  # the identity on the observed EFC increment, slightly off
        model.actor.mu.weight.zero_()
        model.actor.mu.bias.zero_()
        model.actor.mu.weight[:, :62] = 0.9 * torch.eye(62)
    attach_metadata(model, BenchConfig(), WfscConfig(), rl)
    model.save(tmp_path / "field.zip")
    controller = PolicyController.load(tmp_path / "field.zip")
    np.testing.assert_array_equal(controller.basis.to_increment, env.basis.to_increment)
    obs, info = env.reset(seed=11)
    in_env = [info["contrast"]]
    for _ in range(env.wfsc_config.steps):
        obs, _, _, _, info = env.step(actor_action(model, obs))
        in_env.append(info["contrast"])
    in_loop = run_policy_episode(Bench(BenchConfig()), controller, seed=11, steps=5, config=WfscConfig())
    np.testing.assert_array_equal(in_loop.contrast, in_env)
    efc = run_episode(Bench(BenchConfig()), seed=11).contrast
    assert efc[1] < in_env[1] < 0.1 * efc[0]  # 0.9 of each step: short of EFC's, far below the start
    with pytest.raises(ValueError, match="needs FieldBasis"):
        PolicyController(model, rl, Bench(BenchConfig()).dark_hole)


def biased_policy():
    """An env and a small SAC policy whose actor's bias is 0.1 (it acts unlike PWP+EFC), with
    the default configurations attached as train.py saves them."""
    env = DarkHoleEnv()
    model = small_sac(env)
    with torch.no_grad():
        model.actor.mu.bias.fill_(0.1)
    attach_metadata(model, BenchConfig(), WfscConfig(), RLConfig())
    return env, model


def test_save_load_round_trip_and_bad_files(tmp_path):
    env, model = biased_policy()
    model.save(tmp_path / "policy.zip")
    loaded = PolicyController.load(tmp_path / "policy.zip")
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(loaded.action(obs), controller_of(model).action(obs), rtol=1e-6)
    assert repr(loaded.rl_config) == repr(RLConfig()) and loaded.wfsc_config == WfscConfig()
    assert isinstance(loaded.model.critic, ContrastCritic)
    with pytest.raises(ValueError, match="no such file"):
        PolicyController.load(tmp_path / "missing.zip")
    bare = small_sac(env)
    bare.save(tmp_path / "bare.zip")
    with pytest.raises(ValueError, match="darkhole_ros configuration"):
        PolicyController.load(tmp_path / "bare.zip")
    with pytest.raises(ValueError, match="efc_increment"):
        loaded.increment(np.zeros((48, 48)), run_episode(Bench(BenchConfig()), steps=1).estimates[0],
                         np.zeros(61))


def test_a_policy_saved_before_issue_22_loads_and_acts_its_episode_length_in_wfsc_steps(tmp_path):
    env, model = biased_policy()
    model.darkhole_ros_metadata["rl"]["episode_steps"] = 1  # a one-step ladder rung's, as saved then
    model.save(tmp_path / "old.zip")
    loaded = PolicyController.load(tmp_path / "old.zip")
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(loaded.action(obs), controller_of(model).action(obs), rtol=1e-6)
    assert repr(loaded.rl_config) == repr(RLConfig()) and "episode_steps" not in loaded.metadata["rl"]
    assert loaded.wfsc_config == WfscConfig(steps=1)
    assert loaded.configuration_differences(BenchConfig(), WfscConfig()) == ["wfsc.steps: 1 (policy) != 5"]
    # the shipped policy is such a record too (5 and 5): it loads and acts in the other tests here
    with importlib.resources.as_file(default_policy_path()) as shipped:
        assert SAC.load(shipped, device="cpu").darkhole_ros_metadata["rl"]["episode_steps"] == 5
    shipped = PolicyController.load()
    assert "episode_steps" not in shipped.metadata["rl"] and shipped.wfsc_config.steps == 5


def test_predicted_contrast_is_a_floor_plus_a_quadratic_form_of_the_action():
    # log10 C = log10(10^floor + 10^scale |A (a - mu)|^2), floor and scale relative to the
    # measured contrast in the residual formulation
    n_obs, n_act = 8, 6
    model = PredictedContrast(n_obs, n_act, action_scale_follows_contrast=True).requires_grad_(False)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        model.best_action.bias.copy_(torch.randn(n_act, generator=generator))
        model.metric.copy_(torch.randn(n_act, n_act, generator=generator))
    obs = torch.zeros(3, n_obs)
    obs[:, -2] = torch.tensor([1.0, 0.0, -1.0])  # measured 1e-4, 1e-7, 1e-10
    actions = torch.randn(3, n_act, generator=generator)
    measured = -7.0 + 3.0 * obs[:, -2]
    error = (actions - model.best_action.bias) @ model.metric.T
    expected = torch.log10(10 ** (measured - 1.5) + 10 ** (measured - math.log10(n_act)) * (error**2).sum(1))
    np.testing.assert_allclose(model(obs, actions)[:, 0], expected, rtol=1e-5)
    at_best = model(obs, model.best_action.bias.expand(3, n_act))[:, 0]
    np.testing.assert_allclose(at_best.detach(), measured - 1.5, atol=1e-5)  # the floor alone
    plain = PredictedContrast(n_obs, n_act, action_scale_follows_contrast=False).requires_grad_(False)
    ones = torch.ones(3, n_act)
    values = plain(obs, ones)[:, 0]
    # residual: one action unit costs contrast in proportion to the measured one; plain: the same
    np.testing.assert_allclose(np.diff(model(obs, ones)[:, 0]), -3.0, atol=1e-4)
    np.testing.assert_allclose(values, torch.log10(10 ** (measured - 1.5) + 10**-4.3 * n_act), rtol=1e-5)


@pytest.mark.parametrize("formulation, config, basis", [("residual", "sac.yaml", "actuators"),
                                                        ("plain", "sac_plain.yaml", "actuators"),
                                                        ("plain", "sac_plain.yaml", "field")])
def test_short_run_of_each_formulation_trains_checkpoints_resumes_and_exports(tmp_path, formulation, config,
                                                                             basis):
    data = small_config(ROOT / "config" / config, n_timesteps=160).to_dict()
    data["behaviour_cloning"].update(episodes=4 if formulation == "residual" else 0, epochs=2)
    # multiples of 4: sac_plain.yaml steps 4 envs together
    data["training"].update(actor_warmup_steps=30, eval_freq=80, checkpoint_freq=80, eval_seeds=2)
    (tmp_path / "sac.yaml").write_text(yaml.safe_dump({"DarkHole-v0": data}))
    run = tmp_path / "run"
    common = ["--run-dir", str(run), "--sac-config", str(tmp_path / "sac.yaml"), "--formulation", formulation,
              "--action-basis", basis, "--no-progress"]
    assert train_main(common) == 0
    for name in ("best_model.zip", "evaluations.npz", "eval.csv", "curve.png",
                 "checkpoints/sac_160_steps.zip"):
        assert (run / name).is_file(), name
    buffers = list((run / "checkpoints").glob("*replay_buffer*"))  # only when asked (sac_plain.yaml does)
    assert bool(buffers) == data["training"].get("save_replay_buffer", False)
    assert train_main(common + ["--timesteps", "240", "--export", str(tmp_path / "policy.zip")]) == 0
    record = yaml.safe_load((run / "run.yaml").read_text())["record"]
    labels = 20 if formulation == "residual" else 0  # 4 labelled episodes of 5 steps
    assert record["sac_interactions"] == 240 and record["bc_interactions"] == labels
    rows = (run / "eval.csv").read_text().splitlines()
    assert [int(r.split(",")[1]) for r in rows[1:]] == [labels, 80 + labels, 160 + labels, 240 + labels]
    with np.load(run / "evaluations.npz") as evaluations:  # SB3's record spans both sessions
        assert list(evaluations["timesteps"]) == [0, 80, 160, 240]
    model = SAC.load(tmp_path / "policy.zip", device="cpu")
    assert isinstance(model.critic, ContrastCritic) and not model.critic.optimizer.state_dict()["state"]
    controller = PolicyController.load(tmp_path / "policy.zip")
    assert controller.rl_config.formulation == formulation and controller.rl_config.action_basis == basis
    assert (controller.basis is not None) == (basis == "field")
    assert controller.metadata["training"]["sac_interactions"] == 240
    with np.load(run / "evaluations.npz") as evaluations:  # the exported model's own evaluation
        means = np.mean(evaluations["results"], axis=1)
        best = controller.metadata["training"]["best_model_sac_interactions"]
        assert means[list(evaluations["timesteps"]).index(best)] == means.max()
    contrast = run_policy_episode(Bench(BenchConfig()), controller, seed=0, steps=5,
                                  config=controller.wfsc_config).contrast
    assert np.all(np.isfinite(contrast)) and contrast.shape == (6,)
    assert evaluate_main(["--controller", "rl", "--policy", str(tmp_path / "policy.zip"), "--episodes", "1",
                          "--steps", "2", "--out", str(tmp_path / "rl.json"), "--no-progress"]) == 0


def parameters_after(model_class, config: str, formulation: str, interactions: int, frozen_actor: bool):
    """The actor's and the critics' parameters, and the target critics', after
    ``interactions`` of a small run (60 random ones first)."""
    env = DarkHoleEnv(rl_config=dataclasses.replace(RLConfig(), formulation=formulation))
    model = make_sac(env, small_config(ROOT / "config" / config), env.rl_config, seed=0)
    model.__class__ = model_class
    model.learn_exploration = True  # SB3's own update always learns the width (sac_plain.yaml's is held)
    for parameter in model.actor.parameters() if frozen_actor else ():  # as ActorWarmup does
        parameter.requires_grad_(False)
    model.learn(interactions)
    trained = [*model.actor.parameters(), *model.critic.parameters()]
    return model._n_updates, *([parameter.detach().clone() for parameter in parameters]
                               for parameters in (trained, model.critic_target.parameters()))


@pytest.mark.parametrize("config, formulation, interactions, frozen_actor", [
    ("sac.yaml", "residual", 90, False), ("sac.yaml", "residual", 90, True),
    ("sac_plain.yaml", "plain", 61, False)])
def test_the_lean_update_and_sampling_learn_exactly_what_sb3s_own_do(config, formulation, interactions,
                                                                     frozen_actor):
    # The same floating-point operations in the same order on the same draws, so bit for bit
    # (measured: 0 difference). With gamma 0 only the first update is (the skipped next-state
    # actions move torch's generator), hence 61 interactions: one update; and there the target
    # critics, which nothing reads, are not averaged.
    updates, lean, lean_targets = parameters_after(FineTuneSAC, config, formulation, interactions,
                                                   frozen_actor)
    sb3_updates, sb3, sb3_targets = parameters_after(Sb3OwnSAC, config, formulation, interactions,
                                                     frozen_actor)
    assert updates == sb3_updates == interactions - SMALL["learning_starts"]
    assert all(torch.equal(mine, theirs) for mine, theirs in zip(lean, sb3, strict=True))
    same_targets = [torch.equal(mine, theirs) for mine, theirs in zip(lean_targets, sb3_targets, strict=True)]
    assert all(same_targets) is (config != "sac_plain.yaml")


@pytest.mark.parametrize("learn_exploration", [True, False])
def test_a_fixed_exploration_keeps_its_initial_width_while_the_mean_learns(learn_exploration):
    data = small_config(ROOT / "config" / "sac_plain.yaml").to_dict()
    data["training"]["learn_exploration"] = learn_exploration
    env = DarkHoleEnv(rl_config=dataclasses.replace(RLConfig(), formulation="plain"))
    model = make_sac(env, sac_config_from_dict(data), env.rl_config, seed=0)
    exploration = list(model.actor.log_std.parameters())
    before = [parameter.detach().clone() for parameter in (*exploration, model.actor.mu.weight)]
    model.learn(80)
    assert not torch.equal(model.actor.mu.weight, before[-1])
    unchanged = all(torch.equal(now, then) for now, then in zip(exploration, before[:-1], strict=True))
    assert unchanged is not learn_exploration


def test_the_policy_mode_switch_reaches_every_actor_and_critic_module_not_the_targets():
    model = small_sac(DarkHoleEnv())
    for mode in (True, False, True):
        model.policy.set_training_mode(mode)
        assert model.policy.training is mode
        assert {module.training for module in [*model.actor.modules(), *model.critic.modules()]} == {mode}
        assert not any(module.training for module in model.critic_target.modules())


def test_checkpoints_write_the_replay_buffer_only_when_asked(tmp_path):
    data = small_config(n_timesteps=80).to_dict()
    data["training"].update(checkpoint_freq=80, eval_freq=80, eval_seeds=1, save_replay_buffer=True)
    (tmp_path / "sac.yaml").write_text(yaml.safe_dump({"DarkHole-v0": data}))
    assert train_main(["--run-dir", str(tmp_path / "run"), "--sac-config", str(tmp_path / "sac.yaml"),
                       "--no-progress"]) == 0
    assert (tmp_path / "run" / "checkpoints" / "sac_replay_buffer_80_steps.pkl").is_file()


@pytest.mark.parametrize("arguments, message", [
    (["--eval-freq", "0"], "--eval-freq: must be >= 1"),
    (["--eval-seeds", "0"], "--eval-seeds: must be >= 1"),
    (["--timesteps", "-1"], "--timesteps: must be >= 0"),
    (["--export", "policy.pt"], "--export: policy.pt must end with .zip"),
])
def test_training_arguments_are_checked_before_any_work(tmp_path, capsys, arguments, message):
    with pytest.raises(SystemExit) as exit_info:
        train_main(["--run-dir", str(tmp_path / "run"), *arguments])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_dm_neighbourhood_counts_the_grid_neighbours_of_each_actuator():
    dm = Bench(BenchConfig()).dm
    alone, cross, square = (dm.neighbourhood(radius) for radius in (0.0, 1.0, 1.5))
    np.testing.assert_array_equal(alone, np.eye(dm.n_actuators, dtype=bool))
    assert np.array_equal(square, square.T) and np.all(cross <= square)
    # an actuator with every neighbour active: itself + 4 (radius 1) or + 8 (radius 1.5)
    assert cross.sum(1).max() == 5 and square.sum(1).max() == 9 and square.sum(1).min() >= 3


def test_a_local_policy_reads_only_the_neighbours_efc_increment_in_actor_and_critic(tmp_path):
    env = DarkHoleEnv()
    policy_kwargs = {**load_sac_config().sac["policy_kwargs"], "actuator_neighbourhood": 1.5}
    model = small_sac(env, policy_kwargs=policy_kwargs)
    with torch.no_grad():
        model.actor.mu.weight.normal_(0.0, 0.1)
        model.critic.qf0.contrast.best_action.weight.normal_(0.0, 0.1)
    model.save(tmp_path / "local.zip")
    loaded = SAC.load(tmp_path / "local.zip", device="cpu")
    neighbours = env.bench.dm.neighbourhood(1.5)
    obs, _ = env.reset(seed=3)
    far = int(np.flatnonzero(~neighbours[0])[0])
    moved = obs.copy()
    moved[obs.size - env.bench.n_actuators - 2 + far] += 1.0  # the far actuator's EFC increment
    with torch.no_grad():
        for network in (loaded.actor.mu, loaded.critic.qf0.contrast.best_action):
            before, after = (network(torch.as_tensor(o)[None])[0] for o in (obs, moved))
            changed = (after - before).abs() > 0
            assert not changed[0] and changed[far]  # actuator 0 ignores it, the far one reads its own
            assert np.array_equal(changed.numpy(), neighbours[:, far])
            scalars = obs.copy()
            scalars[-2:] += 1.0  # no offset and no scalar input: a linear map of the EFC increment alone
            assert torch.equal(network(torch.as_tensor(scalars)[None]), before[None])
            assert torch.equal(network(torch.zeros(1, obs.size)), torch.zeros(1, env.bench.n_actuators))


@pytest.mark.parametrize("changes, message", [
    ({"policy": "MlpPolicy"}, "actuator_neighbourhood: needs policy ContrastPolicy"),
    ({"radius": -1.0}, "actuator_neighbourhood: must be a radius >= 0"),
    ({"net_arch": {"pi": [16], "qf": [8]}}, "actuator_neighbourhood: needs a linear actor"),
])
def test_a_bad_actuator_neighbourhood_is_one_error(changes, message):
    policy_kwargs = {"net_arch": changes.get("net_arch", {"pi": [], "qf": [8]}),
                     "actuator_neighbourhood": changes.get("radius", 1.5)}
    with pytest.raises(ValueError, match=message):
        small_sac(DarkHoleEnv(), policy=changes.get("policy", "ContrastPolicy"), policy_kwargs=policy_kwargs)


@pytest.mark.parametrize("extra, message", [
    ({"training": {"eval_freq": "often"}}, "DarkHole-v0.training.eval_freq: must be an integer"),
    ({"training": {"eval_frequency": 5}}, "DarkHole-v0.training.eval_frequency: unknown configuration field"),
    ({"behaviour_cloning": {"loss": "huber"}}, "DarkHole-v0.behaviour_cloning.loss: must be one of"),
    ({"n_timesteps": -5}, "DarkHole-v0.n_timesteps: must be an integer >= 0"),
    ({"policy": "CnnPolicy2"}, "Policy CnnPolicy2 unknown"),
    ({"learning_rat": 1e-3}, "sac config:"),
    ({"training": {"learn_exploration": "no"}},
     "DarkHole-v0.training.learn_exploration: must be true or false"),
    ({"training": {"n_envs": 4, "eval_freq": 10002}},
     "DarkHole-v0.training.eval_freq: must be a multiple of n_envs (4), got 10002"),
    ({"n_timesteps": 1002, "training": {"n_envs": 4}},
     "DarkHole-v0.n_timesteps: must be a multiple of training.n_envs (4), got 1002"),
])
def test_a_bad_sac_configuration_is_one_line_before_any_training(tmp_path, capsys, extra, message):
    data = load_sac_config().to_dict()
    data.update(extra)
    (tmp_path / "sac.yaml").write_text(yaml.safe_dump({"DarkHole-v0": data}))
    assert train_main(["--run-dir", str(tmp_path / "run"), "--sac-config", str(tmp_path / "sac.yaml"),
                       "--no-progress"]) == 2
    error = capsys.readouterr().err
    assert message in error and len(error.strip().splitlines()) == 1


def test_a_run_that_never_checkpointed_does_not_impose_its_settings(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.yaml").write_text(yaml.safe_dump({"sac": {"n_timesteps": 1}, "seed": 7}))
    bad = tmp_path / "rl.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    rl:\n      kappa: -1.0\n")
    # the stale run.yaml is not reused: this command's (invalid) rl file is read and refused
    assert train_main(["--run-dir", str(run), "--rl-config", str(bad), "--no-progress"]) == 2
    assert "never checkpointed" in capsys.readouterr().out


def test_shipped_policy_digs_orders_of_magnitude_in_five_steps():
    controller = PolicyController.load()
    assert controller.metadata["training"]["sac_interactions"] > 0
    assert controller.configuration_differences(BenchConfig(), WfscConfig()) == []  # the default bench
    for seed in (1000, 1001, 1002):
        contrast = run_policy_episode(Bench(controller.bench_config), controller, seed=seed, steps=5,
                                      config=controller.wfsc_config).contrast
        assert contrast[-1] < 1e-5 * contrast[0]
        assert math.isfinite(contrast[-1])


def test_shipped_policy_critic_values_held_out_first_states_near_their_returns():
    # measured: 0.55-0.84 of the discounted return (SAC's minimum of two critics under-
    # estimates); the previous shipped run's critics, bootstrapped past the fifth step and
    # diverged, gave -5 to -23 times it on the same seeds
    controller = PolicyController.load()
    model = controller.model
    env = DarkHoleEnv(controller.bench_config, controller.wfsc_config, controller.rl_config)
    for seed in range(4000, 4008):
        obs, _ = env.reset(seed=seed)
        with torch.no_grad():
            action = torch.as_tensor(controller.action(obs)[None], dtype=torch.float32)
            value = torch.min(*model.critic(torch.as_tensor(obs[None]), action)).item()
        discounted, step, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(controller.action(obs))
            discounted += model.gamma ** step * reward
            step, done = step + 1, terminated or truncated
        assert 0.4 * discounted < value < 1.25 * discounted, (seed, value, discounted)


@pytest.mark.xfail(strict=True, reason="issue 11 open: the shipped critic's best action mu(s) is 0.2-0.3 "
                   "action units from PWP+EFC's optimum (docs/rl_critic.md): a 0.3 perturbation can rank "
                   "above it")
def test_shipped_policy_critic_is_trained_it_ranks_its_actor_above_perturbed_actions():
    # an untrained critic has no preference; the shipped one, opened by SAC.load, values the
    # deterministic action of held-out first steps above the same action plus noise
    controller = PolicyController.load()
    model = controller.model
    env = DarkHoleEnv(controller.bench_config, controller.wfsc_config, controller.rl_config)
    observations = torch.as_tensor(np.array([env.reset(seed=seed)[0] for seed in range(4000, 4008)]))
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        actions = torch.as_tensor(np.array([controller.action(o) for o in observations.numpy()]),
                                  dtype=torch.float32)
        noisy = torch.clamp(actions + 0.3 * torch.randn(actions.shape, generator=generator), -1, 1)
        q_policy = model.critic.q1_forward(observations, actions)
        q_noisy = model.critic.q1_forward(observations, noisy)
    assert torch.all(q_policy > q_noisy)


def test_configuration_differences_name_what_the_policy_was_not_trained_on():
    controller = PolicyController.load()
    bench, wfsc = controller.bench_config, controller.wfsc_config
    assert controller.configuration_differences(bench.replace(**{"noise.snr": 10.0}), wfsc) == []
    lines = controller.configuration_differences(bench.replace(**{"coronagraph.model": "physical"}),
                                                 wfsc.replace(**{"pwp.probe_actuators": (27, 36)}))
    assert len(lines) == 2
    assert lines[0].startswith("bench.coronagraph.model: 'fqpm' (policy) != 'physical'")
    assert lines[1].startswith("wfsc.pwp.probe_actuators: [27, 35] (policy) != [27, 36]")
