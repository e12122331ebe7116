"""The step-gated ensemble actor: gating, averaging, closed-form ridge member, save and load."""

import numpy as np
import torch

from darkhole_ros.optics import BenchConfig
from darkhole_ros.rl import DarkHoleEnv, PolicyController, RLConfig
from darkhole_ros.rl.ensemble import ensemble_sac, first_step_mask, ridge_actor
from darkhole_ros.rl.policy import attach_metadata
from darkhole_ros.rl.training import load_sac_config, make_sac
from darkhole_ros.wfsc import WfscConfig

SMALL = {"buffer_size": 400, "learning_starts": 60, "batch_size": 32}


def test_ridge_actor_recovers_a_linear_map_and_noise_shrinks_it():
    rng = np.random.default_rng(0)
    observations = rng.normal(3.0, 2.0, (400, 6)).astype(np.float32)
    weight, bias = rng.normal(size=(2, 6)), np.array([0.1, -0.2])
    standardised = (observations - observations.mean(0)) / observations.std(0)
    actions = standardised @ weight.T + bias
    fitted, fitted_bias, _ = ridge_actor(observations, actions, rng.uniform(0.5, 2.0, 400), 1e-12)
    np.testing.assert_allclose(fitted, weight, atol=1e-5)
    np.testing.assert_allclose(fitted_bias, bias, atol=1e-5)
    noisy, _, _ = ridge_actor(observations, actions, np.ones(400), 1e-12,
                              perturbations=rng.normal(0.0, 2.0, (50, 6)))
    assert np.linalg.norm(noisy) < 0.8 * np.linalg.norm(weight)


def test_ensemble_gates_first_step_members_and_reloads(tmp_path):
    env = DarkHoleEnv()
    config = {**load_sac_config("config/sac.yaml"), **SMALL}
    mlp = make_sac(env, config, seed=0)
    with torch.no_grad():
        mlp.actor.mu.weight.normal_(0.0, 0.05)
    obs0, _ = env.reset(seed=3)
    obs1, *_ = env.step(np.zeros(62, np.float32))
    rng = np.random.default_rng(1)
    ridge = (rng.normal(0.0, 1e-3, (62, obs0.size)), rng.normal(0.0, 0.1, 62),
             np.stack([np.zeros(obs0.size), np.ones(obs0.size)]))
    config["ensemble"] = {"first_step": [0, 1], "later_steps": [0], "critic_net_arch": [8]}
    model = ensemble_sac(env, config, [mlp, ridge])
    attach_metadata(model, BenchConfig(), WfscConfig(), RLConfig())
    model.save(tmp_path / "ensemble.zip")
    loaded = PolicyController.load(tmp_path / "ensemble.zip")
    observations = torch.as_tensor(np.stack([obs0, obs1]))
    assert first_step_mask(observations, 62).tolist() == [True, False]
    with torch.no_grad():
        mlp_mean = mlp.actor.get_action_dist_params(observations)[0].numpy()
    ridge_mean = obs0 @ ridge[0].T + ridge[1]
    np.testing.assert_allclose(loaded.action(obs0), np.tanh((mlp_mean[0] + ridge_mean) / 2), atol=1e-5)
    np.testing.assert_allclose(loaded.action(obs1), np.tanh(mlp_mean[1]), atol=1e-5)
