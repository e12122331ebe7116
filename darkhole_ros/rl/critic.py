"""A SAC critic shaped like the dark-hole physics (``policy: ContrastPolicy`` in ``sac.yaml``).

To first order the dark-hole field after an increment is linear in it, so the contrast it
leaves is a quadratic form of the action around a best action, above a floor (EFC's own
model; Groff et al. 2016, Eq. 9-11):

    C(s, a) = C_floor(s) + 10^m(s) |A (a - mu(s))|^2 .

The reward is a function of ``log10 C`` and of the contrast before the step (the paper's
``R_t = -log10 C_t log10(C_{t-1}/C_t)``), and the value of the next state depends on how
dark it is, so each critic is

    Q(s, a) = g(log10 C(s, a), observation scalars),

with ``mu`` and the two log-scales linear in the observation, ``A`` a learnt ``n_act x
n_act`` matrix and ``g`` a small MLP. The action enters only through ``log10 C``: the sharp
valley around the best action (a few hundredths of an action unit wide at 1e-8 contrast) is
in the form of the critic instead of having to be resolved by a generic MLP of 64 + 62
inputs, which here let the actor's first updates undo PWP+EFC (4.4e-8 -> 5e-5 after 1e4
interactions) and, from scratch, never learnt to follow the EFC increment.

Initialised with ``mu = 0``: in the residual formulation the untrained critic already
holds PWP+EFC for best, so the actor moves only once the rewards say otherwise.

``policy_kwargs: {actuator_neighbourhood: r}`` makes the actor's mean and ``mu`` a local
linear map of the EFC increment: actuator ``i``'s action reads the EFC increment only of the
actuators within ``r`` pitches of it, with no offset and no other input
(:class:`MaskedLinear`). To first order the best increment on a DM that is not its model
is ``M = G_true^+ G_model`` times the EFC increment (:mod:`darkhole_ros.rl.diagnostics`): a
diagonal map for per-actuator gain errors, where every other weight carries only the
gradients' noise. Measured on fine-tuning runs at 10 % rms gain errors (issue 21): a dense
actor's off-diagonal weights grew to 4x its learnt diagonal (zeroing them took the
held-out step-5 median from 4.1e-8 to 9.1e-9), and a diagonal one's offset and scalar
weights cost 5x (1.1e-7 with them, 2.3e-8 without). It is not local for every error: for
two dead actuators (``config/lab_dead.yaml``) all of ``M - 1``'s norm, and for a true
coupling of 0.20 (``config/lab_coupling.yaml``) 92 % of it, lies outside radius 1.5 (the
least-squares compensation spreads over the pupil), so a local actor cannot represent it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import FlattenExtractor, create_mlp
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn

from .observation import LOG_CONTRAST_CENTRE, LOG_SPAN

__all__ = ["ContrastCritic", "ContrastPolicy", "MaskedLinear", "PredictedContrast", "increment_mask"]

_LN10 = math.log(10.0)
_LEVEL = -2  # index of (log10 C_m - LOG_CONTRAST_CENTRE) / LOG_SPAN in every observation


class MaskedLinear(nn.Linear):
    """``nn.Linear`` without offset whose weight is multiplied by a fixed 0/1 ``mask`` (a
    buffer, saved with the model): masked weights neither act nor learn."""

    def __init__(self, in_features: int, out_features: int, mask: torch.Tensor) -> None:
        super().__init__(in_features, out_features, bias=False)
        if mask.shape != (out_features, in_features):
            raise ValueError(f"mask: expected shape {(out_features, in_features)}, got {tuple(mask.shape)}")
        self.register_buffer("mask", mask.to(self.weight.dtype))

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return nn.functional.linear(inputs, self.weight * self.mask)


def increment_mask(neighbours: Any, n_obs: int) -> torch.Tensor:
    """``(n_act, n_obs)`` mask of a layer reading the observation: the EFC-increment block
    (entries ``n_obs - n_act - 2`` to ``n_obs - 2``, :mod:`darkhole_ros.rl.observation`)
    restricted to ``neighbours`` ``(n_act, n_act)``, every other entry 0."""
    neighbours = torch.as_tensor(neighbours, dtype=torch.float32)
    n_act = neighbours.shape[0]
    mask = torch.zeros(n_act, n_obs)
    mask[:, n_obs - n_act - 2:n_obs - 2] = neighbours
    return mask


def _linear(n_in: int, n_out: int, mask: torch.Tensor | None) -> nn.Linear:
    return nn.Linear(n_in, n_out) if mask is None else MaskedLinear(n_in, n_out, mask)


class PredictedContrast(nn.Module):
    """``log10 C(s, a)`` of the module docstring, from the observation and the action.

    Parameters
    ----------
    n_obs, n_act : int
    action_scale_follows_contrast : bool
        The contrast one action unit makes scales like the measured contrast (residual
        actions, in units of the EFC increment) rather than being fixed (plain actions, in
        metres); only the initial value of ``m(s)`` differs.
    mask : Tensor, optional
        ``(n_act, n_obs)`` mask of ``mu``'s weights (:func:`increment_mask`); none: dense.
    """

    def __init__(self, n_obs: int, n_act: int, action_scale_follows_contrast: bool,
                 mask: torch.Tensor | None = None) -> None:
        super().__init__()
        self.best_action = _linear(n_obs, n_act, mask)
        self.metric = nn.Parameter(torch.eye(n_act))
        self.log_scale = nn.Linear(n_obs, 1)
        self.log_floor = nn.Linear(n_obs, 1)
        with torch.no_grad():
            for layer in (self.best_action, self.log_scale, self.log_floor):
                layer.weight.zero_()
                if layer.bias is not None:  # a local best action has none (MaskedLinear)
                    layer.bias.zero_()
            # floor: 1/30 of the measured contrast; unit action: the measured contrast / n_act
            # (residual) or a 30 nm rms DM error, ~3e-3 contrast in all (plain)
            self.log_floor.bias.fill_(-1.5)
            self.log_scale.bias.fill_(-math.log10(n_act) if action_scale_follows_contrast else -4.3)
        self.follows_contrast = 1.0 if action_scale_follows_contrast else 0.0

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        measured = LOG_CONTRAST_CENTRE + LOG_SPAN * obs[:, _LEVEL:_LEVEL + 1]  # log10 C_m
        error = (actions - self.best_action(obs)) @ self.metric.T
        log_quadratic = (torch.log(torch.sum(error * error, dim=1, keepdim=True) + 1e-30)
                         + _LN10 * (self.follows_contrast * measured + self.log_scale(obs)))
        log_floor = _LN10 * (measured + self.log_floor(obs))
        return torch.logaddexp(log_quadratic, log_floor) / _LN10


class _ContrastQ(nn.Module):
    """One critic: ``g(log10 C(s, a), scalars)``."""

    def __init__(self, n_obs: int, n_act: int, net_arch: list[int], activation_fn: type[nn.Module],
                 action_scale_follows_contrast: bool, mask: torch.Tensor | None) -> None:
        super().__init__()
        self.contrast = PredictedContrast(n_obs, n_act, action_scale_follows_contrast, mask)
        self.value = nn.Sequential(*create_mlp(3, 1, net_arch, activation_fn))

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        level = (self.contrast(obs, actions) - LOG_CONTRAST_CENTRE) / LOG_SPAN
        return self.value(torch.cat([level, obs[:, -2:]], dim=1))


class ContrastCritic(ContinuousCritic):
    """SB3 ``ContinuousCritic`` whose Q-networks are :class:`_ContrastQ` (same interface)."""

    def __init__(self, observation_space: Any, action_space: Any, net_arch: list[int],
                 features_extractor: nn.Module, features_dim: int, activation_fn: type[nn.Module] = nn.ReLU,
                 normalize_images: bool = True, n_critics: int = 2, share_features_extractor: bool = True,
                 action_scale_follows_contrast: bool = True, mask: torch.Tensor | None = None) -> None:
        super().__init__(observation_space, action_space, net_arch, features_extractor, features_dim,
                         activation_fn, normalize_images, 0, share_features_extractor)
        self.n_critics = n_critics
        n_act = action_space.shape[0]
        for index in range(n_critics):
            q_net = _ContrastQ(features_dim, n_act, net_arch, activation_fn, action_scale_follows_contrast,
                               mask)
            self.add_module(f"qf{index}", q_net)
            self.q_networks.append(q_net)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        with torch.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        return tuple(q_net(features, actions) for q_net in self.q_networks)

    def q1_forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            features = self.extract_features(obs, self.features_extractor)
        return self.q_networks[0](features, actions)


class ContrastPolicy(SACPolicy):
    """SB3's SAC policy (same actor) with :class:`ContrastCritic` critics.

    The critic needs the observation's last two entries to be the contrast-level and gain
    scalars of :func:`darkhole_ros.rl.observation.observation`; use it with the default
    ``FlattenExtractor`` (the features are the observation itself).

    Parameters
    ----------
    action_scale_follows_contrast : bool
        See :class:`PredictedContrast`.
    proposal_neighbours : array_like, optional
        ``(n_act, n_act)`` bool, which actuators' EFC increment each actuator's action and
        best action read (``DM.neighbourhood``); none: all of them. Needs a linear actor.
    """

    def __init__(self, *args: Any, action_scale_follows_contrast: bool = True,
                 proposal_neighbours: Any = None, **kwargs: Any) -> None:
        extractor = kwargs.get("features_extractor_class", FlattenExtractor)
        if extractor is not FlattenExtractor:
            raise ValueError(f"ContrastPolicy: reads the observation's scalars, so it needs the default "
                             f"FlattenExtractor, got {extractor.__name__}")
        self.action_scale_follows_contrast = action_scale_follows_contrast
        self._switched: list[nn.Module] | None = None
        self.proposal_neighbours = (None if proposal_neighbours is None
                                    else np.asarray(proposal_neighbours, dtype=bool))
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["action_scale_follows_contrast"] = self.action_scale_follows_contrast
        data["proposal_neighbours"] = self.proposal_neighbours
        return data

    def set_training_mode(self, mode: bool) -> None:
        """SB3's (the actor's and the critics' modules, not the target critics'), as one flat
        pass over the modules: SB3 switches the mode twice per training interaction, and
        ``nn.Module.train`` walks the module tree (0.3 ms each time here) to set a flag that no
        layer of this policy reads (no dropout, no batch norm). The tree is fixed once built."""
        if self._switched is None:
            self._switched = [*self.actor.modules(), *self.critic.modules()]
        for module in self._switched:
            object.__setattr__(module, "training", bool(mode))
        self.training = bool(mode)

    def _mask(self, n_obs: int) -> torch.Tensor | None:
        return None if self.proposal_neighbours is None else increment_mask(self.proposal_neighbours, n_obs)

    def make_actor(self, features_extractor: nn.Module | None = None) -> Actor:
        actor = super().make_actor(features_extractor)
        n_obs = int(np.prod(self.observation_space.shape))
        mask = self._mask(n_obs)
        if mask is not None:
            if actor.mu.in_features != n_obs:
                raise ValueError("policy_kwargs.actuator_neighbourhood: needs a linear actor "
                                 "(net_arch: {pi: []}) whose mean reads the EFC increment")
            actor.mu = MaskedLinear(n_obs, actor.mu.out_features, mask)
        return actor.to(self.device)

    def make_critic(self, features_extractor: nn.Module | None = None) -> ContrastCritic:
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        critic = ContrastCritic(**kwargs, action_scale_follows_contrast=self.action_scale_follows_contrast,
                                mask=self._mask(int(np.prod(self.observation_space.shape))))
        return critic.to(self.device)
