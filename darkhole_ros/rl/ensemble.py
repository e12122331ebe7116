"""Step-gated ensemble actor: several cloned actors averaged, different ones at the first step.

Measured on the 100 held-out seeds (``darkhole_ros/data/sac_policy.md``): the first correction
is where a learned controller can gain most over PWP+EFC, and there the errors of separately
trained actors (two behaviour-cloned MLPs of different sizes and a closed-form weighted ridge
regression) are partly independent, so their mean pre-tanh output is better than any one of
them; at later steps the shipped MLP alone is kept (the larger MLP was harmful there).

The ensemble is an ordinary SB3 SAC model: :class:`EnsembleFeatures` is its (shared) features
extractor and outputs the ensemble's pre-tanh mean, the actor has no hidden layer and an
identity mean layer, so ``tanh`` of the actor's mean is the ensemble's action.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from .policy import LinearFeatures

__all__ = ["EnsembleFeatures", "assemble_ensemble", "ensemble_sac", "first_step_mask", "ridge_actor"]


def first_step_mask(observations: torch.Tensor, n_actuators: int) -> torch.Tensor:
    """``(N,)`` bool: the observation is a first step's (its estimate-change block is all 0).

    The observation layout is ``5 n_dh + n_actuators + 2`` entries, the change of the estimate
    in entries ``3 n_dh .. 5 n_dh`` (``darkhole_ros/rl/observation.py``).
    """
    n_dh = (observations.shape[-1] - n_actuators - 2) // 5
    return torch.all(observations[..., 3 * n_dh:5 * n_dh] == 0, dim=-1)


class _Member(torch.nn.Module):
    """``mu(MLP(LinearFeatures(obs)))``: the layers of an SB3 SAC actor with :class:`LinearFeatures`."""

    def __init__(self, observation_space: gym.spaces.Box, n_actuators: int, features_dim: int,
                 net_arch: list[int]) -> None:
        super().__init__()
        self.features = LinearFeatures(observation_space, features_dim)
        layers: list[torch.nn.Module] = []
        size = features_dim
        for width in net_arch:
            layers += [torch.nn.Linear(size, width), torch.nn.ReLU()]
            size = width
        self.latent = torch.nn.Sequential(*layers)
        self.mu = torch.nn.Linear(size, n_actuators)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.mu(self.latent(self.features(observations)))


class EnsembleFeatures(BaseFeaturesExtractor):
    """Features extractor whose output is the step-gated mean pre-tanh action of its members.

    Parameters
    ----------
    observation_space : gym.spaces.Box
    n_actuators : int
        Action size (the output size, ``features_dim``).
    members : list of dict
        ``{"features_dim": int, "net_arch": [int, ...]}`` per member (weights come from the
        saved state dict or :func:`assemble_ensemble`).
    first_step, later_steps : list of int
        Indices of the members averaged at the first step (see :func:`first_step_mask`) and
        at the later steps.
    """

    def __init__(self, observation_space: gym.spaces.Box, n_actuators: int, members: list[dict[str, Any]],
                 first_step: list[int], later_steps: list[int]) -> None:
        super().__init__(observation_space, n_actuators)
        if not first_step or not later_steps or not set(first_step + later_steps) <= set(range(len(members))):
            raise ValueError("ensemble: first_step and later_steps must be non-empty member indices")
        self.n_actuators, self.first_step, self.later_steps = n_actuators, list(first_step), list(later_steps)
        self.members = torch.nn.ModuleList(
            _Member(observation_space, n_actuators, int(m["features_dim"]), list(m["net_arch"]))
            for m in members)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        outputs = [member(observations) for member in self.members]
        first = torch.stack([outputs[i] for i in self.first_step]).mean(dim=0)
        later = torch.stack([outputs[i] for i in self.later_steps]).mean(dim=0)
        mask = first_step_mask(observations, self.n_actuators)[:, None]
        return torch.where(mask, first, later)


def ridge_actor(observations: np.ndarray, actions: np.ndarray, weights: np.ndarray,
                regularisation: float = 1e-9, standardisation: np.ndarray | None = None,
                perturbations: np.ndarray | None = None, perturbation_weight: float = 1.0,
                chunk: int = 5000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form weighted ridge regression of the actions on the standardised observations.

    Minimises ``sum_i w_i |F^T (W z_i + b - a_i)|^2 + lambda tr(G)/(n+1) |[W b]|^2`` (plus the
    noise term below) with
    ``z_i`` the observation standardised as :func:`~darkhole_ros.rl.policy.standardise_inputs`
    does (with ``standardisation`` ``(offset, scale)`` when given, else with the statistics of
    ``observations``); the solution does not depend on the contrast metric ``F F^T`` (the same for every
    sample), so :func:`~darkhole_ros.rl.bc.contrast_metric`'s weights alone enter.

    Noiseless labels make the fit exploit exact relations between observation blocks (the
    EFC proposal is a linear map of the estimate) with large weights that amplify photon
    noise. ``perturbations`` ``(K, n_obs)``, samples of observation noise (noisy minus
    noiseless observations of the same state), add ``perturbation_weight sum_i w_i E|W d|^2``
    to the objective: the expected loss of training on observations with that noise (the
    Tikhonov equivalent of noise injection), ``E d d^T`` estimated by the samples' second
    moment with its diagonal doubled (``K`` samples alone span only ``K`` directions).

    Returns
    -------
    tuple of ndarray
        ``W (n_act, n_obs)``, ``b (n_act,)``, and the standardisation ``(offset, scale)``
        stacked as ``(2, n_obs)``.
    """
    observations = np.asarray(observations)
    actions = np.asarray(actions, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if standardisation is None:
        offset = observations.mean(axis=0, dtype=np.float64)
        scale = np.maximum(observations.std(axis=0, dtype=np.float64), 1e-3)
    else:
        offset, scale = np.asarray(standardisation, dtype=np.float64)
    n_obs = observations.shape[1]
    gram, right = np.zeros((n_obs + 1, n_obs + 1)), np.zeros((n_obs + 1, actions.shape[1]))
    for start in range(0, len(observations), chunk):
        rows = slice(start, start + chunk)
        design = np.empty((len(observations[rows]), n_obs + 1))
        design[:, :n_obs] = (observations[rows] - offset) / scale
        design[:, n_obs] = 1.0
        weighted = design * weights[rows, None]
        gram += weighted.T @ design
        right += weighted.T @ actions[rows]
    gram += regularisation * np.trace(gram) / (n_obs + 1) * np.eye(n_obs + 1)
    if perturbations is not None:
        noise = np.asarray(perturbations, dtype=np.float64) / scale
        # sample covariance plus its diagonal: K samples span only K of the n_obs directions
        covariance = noise.T @ noise / len(noise)
        covariance[np.diag_indices(n_obs)] *= 2.0
        gram[:n_obs, :n_obs] += perturbation_weight * weights.sum() * covariance
    solution = np.linalg.solve(gram, right)
    return solution[:n_obs].T, solution[n_obs], np.stack([offset, scale])


def _copy_actor(member: _Member, model: SAC) -> None:
    actor = model.actor
    member.features.load_state_dict(actor.features_extractor.state_dict())
    member.latent.load_state_dict(actor.latent_pi.state_dict())
    member.mu.load_state_dict(actor.mu.state_dict())


def assemble_ensemble(model: SAC, sources: list[SAC | tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
    """Load the members' weights into ``model`` (built with :class:`EnsembleFeatures`).

    Parameters
    ----------
    model : SAC
        Its actor has ``net_arch`` ``[]``; its mean layer is set to the identity.
    sources : list
        Per member, a SAC model with :class:`LinearFeatures` whose actor has the member's
        architecture, or the output of :func:`ridge_actor` (a ``features_dim = n_act``,
        ``net_arch []`` member).
    """
    extractor = model.actor.features_extractor
    if not isinstance(extractor, EnsembleFeatures) or len(sources) != len(extractor.members):
        raise ValueError("assemble_ensemble: model needs an EnsembleFeatures with one member per source")
    with torch.no_grad():
        for member, source in zip(extractor.members, sources, strict=True):
            if isinstance(source, SAC):
                _copy_actor(member, source)
            else:
                weight, bias, standardisation = source
                member.features.linear.weight.copy_(torch.as_tensor(weight, dtype=torch.float32))
                member.features.linear.bias.copy_(torch.as_tensor(bias, dtype=torch.float32))
                member.features.offset.copy_(torch.as_tensor(standardisation[0], dtype=torch.float32))
                member.features.scale.copy_(torch.as_tensor(standardisation[1], dtype=torch.float32))
                member.mu.weight.copy_(torch.eye(extractor.n_actuators))
                member.mu.bias.zero_()
        model.actor.mu.weight.copy_(torch.eye(extractor.n_actuators))
        model.actor.mu.bias.zero_()
    # The target critic's copy of the extractor is never used (the ensemble is not trained
    # further); tying it to the actor's stores the members once in the zip (half the size).
    model.policy.critic_target.features_extractor = extractor


def ensemble_sac(env: gym.Env, config: dict[str, Any],
                 sources: list[SAC | tuple[np.ndarray, np.ndarray, np.ndarray]]) -> SAC:
    """SAC model whose actor is the ensemble of ``sources`` (see :func:`assemble_ensemble`).

    Parameters
    ----------
    env : gym.Env
    config : dict
        SAC configuration (``load_sac_config``) with an ``ensemble`` section: ``first_step``,
        ``later_steps`` (member indices, repeated to weigh) and ``critic_net_arch``.
    sources : list
    """
    from .training import make_sac  # training imports this module

    n_act = env.action_space.shape[0]
    members = [{"features_dim": n_act, "net_arch": []} if not isinstance(source, SAC) else
               {"features_dim": source.actor.features_extractor.features_dim,
                "net_arch": [layer.out_features for layer in source.actor.latent_pi
                             if isinstance(layer, torch.nn.Linear)]}
               for source in sources]
    ensemble = config["ensemble"]
    config = {**config, "buffer_size": 1,  # never trained: no replay memory
              "policy_kwargs": {
                  **config["policy_kwargs"], "net_arch": {"pi": [], "qf": list(ensemble["critic_net_arch"])},
                  "share_features_extractor": True, "features_extractor_class": "EnsembleFeatures",
                  "features_extractor_kwargs": {"n_actuators": n_act, "members": members,
                                                "first_step": list(ensemble["first_step"]),
                                                "later_steps": list(ensemble["later_steps"])}}}
    model = make_sac(env, config)
    assemble_ensemble(model, sources)
    return model
