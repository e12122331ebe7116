"""The step-gated ensemble actor and its noise-gated linear experts: fit, gate, save and load."""

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from darkhole_ros.optics import BenchConfig
from darkhole_ros.rl import DarkHoleEnv, PolicyController, RLConfig
from darkhole_ros.rl.assemble import build_ensemble_main
from darkhole_ros.rl.bc import collect_dataset, relabel_first_steps
from darkhole_ros.rl.ensemble import ensemble_sac, first_step_mask
from darkhole_ros.rl.gated import (
    GatedLinearExperts,
    dark_hole_box,
    gate_nodes,
    interpolation_weights,
    ridge_fit,
)
from darkhole_ros.rl.observation import increment_from_action
from darkhole_ros.rl.policy import attach_metadata
from darkhole_ros.rl.training import load_sac_config, make_sac
from darkhole_ros.wfsc import WfscConfig

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"buffer_size": 400, "learning_starts": 60, "batch_size": 32}


def gated_member(env: DarkHoleEnv, nodes: list[float]) -> GatedLinearExperts:
    """An untrained member reading every observation entry of ``env``."""
    pixel_index, box_shape = dark_hole_box(env.bench.dark_hole)
    band_cut = 1.2 / env.bench.config.detector.sampling
    return GatedLinearExperts(62, list(range(env.observation_space.shape[0])), pixel_index, box_shape,
                              band_cut, nodes)


def first_observations(snr: float, seeds: range) -> np.ndarray:
    env = DarkHoleEnv(rl_config=RLConfig(snr=snr))
    return np.stack([env.reset(seed=seed)[0] for seed in seeds])


def test_ridge_fit_recovers_a_weighted_linear_map():
    rng = np.random.default_rng(0)
    features = rng.normal(3.0, 2.0, (400, 6))
    weight, bias = rng.normal(size=(2, 6)), np.array([0.1, -0.2])
    fitted, fitted_bias = ridge_fit(features, features @ weight.T + bias, rng.uniform(0.5, 2.0, 400), 1e-12)
    np.testing.assert_allclose(fitted, weight, atol=1e-6)
    np.testing.assert_allclose(fitted_bias, bias, atol=1e-6)
    shrunk, _ = ridge_fit(features, features @ weight.T + bias, np.ones(400), 1.0)
    assert np.linalg.norm(shrunk) < 0.9 * np.linalg.norm(weight)
    with pytest.raises(ValueError, match="as many"):
        ridge_fit(features, features[:10], np.ones(400), 1e-6)


def test_out_of_band_power_of_the_image_grows_as_one_over_snr_squared():
    env = DarkHoleEnv()
    member = gated_member(env, [0.0, 1.0])
    seeds = range(6)
    levels = {snr: member.log_out_of_band(torch.as_tensor(first_observations(snr, seeds))).numpy()
              for snr in (np.inf, 30.0, 10.0)}
    # noiseless: only window leakage (the coherent intensity is band-limited to 1/sampling cycles/px)
    assert levels[np.inf].max() < -5.5
    assert levels[30.0].min() > levels[np.inf].max() + 1.0
    # photon noise is white: 9x more out-of-band power at SNR 10 than at SNR 30
    assert np.median(levels[10.0]) - np.median(levels[30.0]) == pytest.approx(np.log10(9.0), abs=0.3)


def test_interpolation_weights_blend_adjacent_experts_and_fade_out():
    nodes = torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64)
    x = torch.tensor([-1.0, 0.5, 1.0, 2.5, 4.0], dtype=torch.float64)
    np.testing.assert_allclose(interpolation_weights(x, nodes).numpy(),
                               [[1, 0, 0], [0.5, 0.5, 0], [0, 1, 0], [0, 0, 0.5], [0, 0, 0]], atol=1e-12)


def test_gate_nodes_follow_the_percentiles_and_refuse_overlapping_levels():
    rng = np.random.default_rng(0)
    clean, noisy = rng.normal(-8.0, 0.3, 1000), rng.normal(-4.0, 0.2, 1000)
    nodes = gate_nodes([clean, noisy], [np.inf, 30.0], fade_out_snr=3.0)
    assert nodes[0] == pytest.approx(np.percentile(clean, 99))
    assert nodes[1] == pytest.approx(np.percentile(noisy, 1))
    assert nodes[2] - nodes[1] == pytest.approx(2.0)  # 1/SNR^2 from 30 to 3
    with pytest.raises(ValueError, match="overlap"):
        gate_nodes([clean, clean + 0.1], [np.inf, 30.0], fade_out_snr=3.0)
    with pytest.raises(ValueError, match="fade_out_snr"):
        gate_nodes([clean, noisy], [np.inf, 30.0], fade_out_snr=30.0)
    with pytest.raises(ValueError, match="snrs"):
        gate_nodes([clean, noisy, noisy], [np.inf, 10.0, 30.0], fade_out_snr=3.0)
    with pytest.raises(ValueError, match="snrs"):
        gate_nodes([noisy, clean], [30.0, np.inf], fade_out_snr=3.0)


def test_gated_member_uses_the_noiseless_expert_on_clean_images_and_fades_out_in_noise():
    env = DarkHoleEnv()
    member = gated_member(env, [-6.0, -5.0, -4.5])
    n_obs = env.observation_space.shape[0]
    biases = [np.full(62, 0.3), np.full(62, -0.2)]
    member.set_experts(np.stack([np.zeros(n_obs), np.ones(n_obs)]),
                       [(np.zeros((62, n_obs)), bias) for bias in biases])
    with torch.no_grad():
        clean = member(torch.as_tensor(first_observations(np.inf, range(2)))).numpy()
        noisy = member(torch.as_tensor(first_observations(10.0, range(2)))).numpy()
    np.testing.assert_allclose(clean, 0.3, atol=1e-6)
    np.testing.assert_allclose(noisy, 0.0, atol=1e-6)
    pixel_index, box_shape = dark_hole_box(env.bench.dark_hole)
    with pytest.raises(ValueError, match="pixel_index"):
        GatedLinearExperts(62, [0], [box_shape[0] * box_shape[1]], box_shape, 0.4, [0.0, 1.0])
    with pytest.raises(ValueError, match="band_cut"):
        GatedLinearExperts(62, [0], pixel_index, box_shape, 0.0, [0.0, 1.0])
    with pytest.raises(ValueError, match="nodes"):
        GatedLinearExperts(62, [0], pixel_index, box_shape, 0.4, [1.0, 0.0])


@pytest.mark.parametrize(("rms", "kept"), [(0.3, 1.0), (0.5, 0.75), (0.8, 0.0), (2.0, 0.0)])
def test_gated_member_fades_outputs_beyond_its_trust_region(rms, kept):
    env = DarkHoleEnv()
    pixel_index, box_shape = dark_hole_box(env.bench.dark_hole)
    n_obs = env.observation_space.shape[0]
    member = GatedLinearExperts(62, list(range(n_obs)), pixel_index, box_shape, 0.4, [-6.0, -4.5],
                                output_limit=0.4)
    constant = (np.zeros((62, n_obs)), np.full(62, rms))  # an expert whose output rms is `rms`
    member.set_experts(np.stack([np.zeros(n_obs), np.ones(n_obs)]), [constant])
    with torch.no_grad():
        output = member(torch.as_tensor(first_observations(np.inf, range(1)))).numpy()
    np.testing.assert_allclose(output, kept * rms, atol=1e-6)
    with pytest.raises(ValueError, match="output_limit"):
        GatedLinearExperts(62, [0], pixel_index, box_shape, 0.4, [0.0, 1.0], output_limit=0.0)


def test_first_steps_relabelled_under_noise_keep_the_label_increment():
    env = DarkHoleEnv(rl_config=RLConfig(episode_steps=2))
    data = collect_dataset(env, 2, seed=0)
    first = data["steps"] == 0
    assert first.sum() == 2 and np.all(data["seeds"][first] == data["seeds"][first.nonzero()[0] + 1])
    observations, actions = relabel_first_steps(env, data["seeds"][first], data["increments"][first])
    np.testing.assert_allclose(observations, data["observations"][first], atol=1e-5)
    np.testing.assert_allclose(actions, data["actions"][first], atol=1e-6)
    noisy = DarkHoleEnv(rl_config=RLConfig(episode_steps=2, snr=30.0))
    seed, increment = data["seeds"][first][-1:], data["increments"][first][-1:]
    observations, actions = relabel_first_steps(noisy, seed, increment)
    assert not np.allclose(observations[0], data["observations"][first][-1], atol=1e-3)
    unclipped = np.abs(actions[0]) < 1.0
    relabelled = increment_from_action(actions[0], noisy.efc_proposal, noisy.rl_config)
    np.testing.assert_allclose(relabelled[unclipped], increment[0][unclipped], rtol=1e-5, atol=1e-15)


def test_ensemble_gates_first_step_members_and_reloads(tmp_path):
    env = DarkHoleEnv()
    config = {**load_sac_config("config/sac.yaml"), **SMALL}
    mlp = make_sac(env, config, seed=0)
    with torch.no_grad():
        mlp.actor.mu.weight.normal_(0.0, 0.05)
    obs0, _ = env.reset(seed=3)
    obs1, *_ = env.step(np.zeros(62, np.float32))
    rng = np.random.default_rng(1)
    gated = gated_member(env, [-6.0, -5.0, -4.5])
    gated.set_experts(np.stack([np.zeros(obs0.size), np.ones(obs0.size)]),
                      [(rng.normal(0.0, 1e-3, (62, obs0.size)), rng.normal(0.0, 0.1, 62)) for _ in range(2)])
    config["ensemble"] = {"first_step": [0, 1], "later_steps": [0], "critic_net_arch": [8]}
    model = ensemble_sac(env, config, [mlp, gated])
    attach_metadata(model, BenchConfig(), WfscConfig(), RLConfig())
    model.save(tmp_path / "ensemble.zip")
    loaded = PolicyController.load(tmp_path / "ensemble.zip")
    observations = torch.as_tensor(np.stack([obs0, obs1]))
    assert first_step_mask(observations, 62).tolist() == [True, False]
    with torch.no_grad():
        mlp_mean = mlp.actor.get_action_dist_params(observations)[0].numpy()
        gated_mean = gated(observations).numpy()
    np.testing.assert_allclose(loaded.action(obs0), np.tanh((mlp_mean[0] + gated_mean[0]) / 2), atol=1e-5)
    np.testing.assert_allclose(loaded.action(obs1), np.tanh(mlp_mean[1]), atol=1e-5)


def test_build_ensemble_fits_the_gated_member_on_the_labels(tmp_path, capsys):
    env = DarkHoleEnv(rl_config=RLConfig(episode_steps=2))
    data = collect_dataset(env, 12, seed=5)
    np.savez(tmp_path / "labels.npz", **data)
    np.savez(tmp_path / "old.npz", observations=data["observations"], actions=data["actions"])
    config = {**load_sac_config("config/sac.yaml"), **SMALL}
    mlp = make_sac(env, config, seed=0)
    attach_metadata(mlp, BenchConfig(), WfscConfig(), RLConfig())
    mlp.save(tmp_path / "mlp.zip")
    sac = yaml.safe_load((ROOT / "config" / "sac.yaml").read_text())
    sac["DarkHole-v0"]["ensemble"].update(first_step=[0, 1], later_steps=[0])
    sac["DarkHole-v0"]["ensemble"]["gated"].update(snrs=[float("inf"), 30.0, 10.0])
    (tmp_path / "sac.yaml").write_text(yaml.safe_dump(sac))
    common = [str(tmp_path / "mlp.zip"), "--sac-config", str(tmp_path / "sac.yaml"),
              "--out", str(tmp_path / "e.zip")]
    with pytest.raises(SystemExit) as refused:
        build_ensemble_main(common + ["--bc-data", str(tmp_path / "old.npz")])
    assert refused.value.code == 2 and "lacks" in capsys.readouterr().err
    assert build_ensemble_main(common + ["--bc-data", str(tmp_path / "labels.npz")]) == 0
    controller = PolicyController.load(tmp_path / "e.zip")
    gate = controller.metadata["training"]["gate"]
    assert len(gate["nodes"]) == 4 and np.all(np.diff(gate["nodes"]) > 0)
    # The ridge experts nearly interpolate 12 first-step labels: the noiseless member
    # reproduces them far better than PWP+EFC's proposal (action 0) does.
    first = data["steps"] == 0
    member = controller.model.actor.features_extractor.members[1]
    with torch.no_grad():
        predicted = np.tanh(member(torch.as_tensor(data["observations"][first])).numpy())
    labels = data["actions"][first]
    assert np.sum((predicted - labels) ** 2) < 0.01 * np.sum(labels ** 2)
