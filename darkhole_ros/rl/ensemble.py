"""Step-gated ensemble actor: several cloned actors averaged, different ones at the first step.

Measured on the 100 held-out seeds (``darkhole_ros/data/sac_policy.md``): the first correction
is where a learned controller can gain most over PWP+EFC, and there the errors of separately
trained actors (two behaviour-cloned MLPs of different sizes and closed-form ridge
regressions, :class:`~darkhole_ros.rl.gated.GatedLinearExperts`) are partly independent, so
their mean pre-tanh output is better than any one of them; at later steps the shipped MLP
alone is kept (the larger MLP was harmful there).

The ensemble is an ordinary SB3 SAC model: :class:`EnsembleFeatures` is its (shared) features
extractor and outputs the ensemble's pre-tanh mean, the actor has no hidden layer and an
identity mean layer, so ``tanh`` of the actor's mean is the ensemble's action.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from .gated import GatedLinearExperts
from .policy import LinearFeatures

__all__ = ["EnsembleFeatures", "assemble_ensemble", "ensemble_sac", "first_step_mask"]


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


def _build_member(observation_space: gym.spaces.Box, n_actuators: int,
                  description: dict[str, Any]) -> torch.nn.Module:
    kind = description.get("kind", "mlp")
    if kind == "mlp":
        return _Member(observation_space, n_actuators, int(description["features_dim"]),
                       list(description["net_arch"]))
    if kind == "gated":
        arguments = {k: v for k, v in description.items() if k != "kind"}
        if arguments.get("n_actuators", n_actuators) != n_actuators:
            raise ValueError(f"gated member: built for {arguments['n_actuators']} actuators, "
                             f"not {n_actuators}")
        return GatedLinearExperts(**{**arguments, "n_actuators": n_actuators})
    raise ValueError(f"ensemble member kind: expected 'mlp' or 'gated', got {kind!r}")


def _describe(source: SAC | GatedLinearExperts) -> dict[str, Any]:
    if isinstance(source, GatedLinearExperts):
        return {"kind": "gated", **source.init_kwargs}
    return {"kind": "mlp", "features_dim": source.actor.features_extractor.features_dim,
            "net_arch": [layer.out_features for layer in source.actor.latent_pi
                         if isinstance(layer, torch.nn.Linear)]}


class EnsembleFeatures(BaseFeaturesExtractor):
    """Features extractor whose output is the step-gated mean pre-tanh action of its members.

    Parameters
    ----------
    observation_space : gym.spaces.Box
    n_actuators : int
        Action size (the output size, ``features_dim``).
    members : list of dict
        Per member, ``{"kind": "mlp", "features_dim": int, "net_arch": [int, ...]}`` or
        ``{"kind": "gated", **GatedLinearExperts arguments}`` (weights come from the saved
        state dict or :func:`assemble_ensemble`).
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
        self.members = torch.nn.ModuleList(_build_member(observation_space, n_actuators, m) for m in members)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        mask = first_step_mask(observations, self.n_actuators)
        n_first = int(mask.sum())
        # Members only the other kind of step uses are not run (a deployed step is a batch of 1).
        if n_first == len(mask):
            return self._mean(self.first_step, observations)
        if n_first == 0:
            return self._mean(self.later_steps, observations)
        return torch.where(mask[:, None], self._mean(self.first_step, observations),
                           self._mean(self.later_steps, observations))

    def _mean(self, indices: list[int], observations: torch.Tensor) -> torch.Tensor:
        outputs = {i: self.members[i](observations) for i in set(indices)}
        return sum(outputs[i] for i in indices) / len(indices)


def _copy_actor(member: _Member, model: SAC) -> None:
    actor = model.actor
    member.features.load_state_dict(actor.features_extractor.state_dict())
    member.latent.load_state_dict(actor.latent_pi.state_dict())
    member.mu.load_state_dict(actor.mu.state_dict())


def assemble_ensemble(model: SAC, sources: list[SAC | GatedLinearExperts]) -> None:
    """Load the members' weights into ``model`` (built with :class:`EnsembleFeatures`).

    Parameters
    ----------
    model : SAC
        Its actor has ``net_arch`` ``[]``; its mean layer is set to the identity.
    sources : list
        Per member, a SAC model with :class:`LinearFeatures` whose actor has the member's
        architecture, or a fitted :class:`~darkhole_ros.rl.gated.GatedLinearExperts`.
    """
    extractor = model.actor.features_extractor
    if not isinstance(extractor, EnsembleFeatures) or len(sources) != len(extractor.members):
        raise ValueError("assemble_ensemble: model needs an EnsembleFeatures with one member per source")
    with torch.no_grad():
        for member, source in zip(extractor.members, sources, strict=True):
            if isinstance(source, SAC):
                _copy_actor(member, source)
            else:
                member.load_state_dict(source.state_dict())
        model.actor.mu.weight.copy_(torch.eye(extractor.n_actuators))
        model.actor.mu.bias.zero_()
    # The target critic's copy of the extractor is never used (the ensemble is not trained
    # further); tying it to the actor's stores the members once in the zip (half the size).
    model.policy.critic_target.features_extractor = extractor


def ensemble_sac(env: gym.Env, config: dict[str, Any], sources: list[SAC | GatedLinearExperts]) -> SAC:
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
    members = [_describe(source) for source in sources]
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
