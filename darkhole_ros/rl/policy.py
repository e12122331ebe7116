"""SAC policy network pieces and the deployed controller.

:class:`PolicyController` is what the ROS ``rl_policy`` node and ``evaluate.py --controller
rl`` run: it builds the observation with the environment's own function, runs the SAC
actor deterministically (no exploration noise, as the paper's evaluation) and maps the
action to a DM increment with the environment's own map.
"""

from __future__ import annotations

import importlib.resources
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import BenchConfig, config_from_dict
from darkhole_ros.optics.geometry import dark_hole_mask
from darkhole_ros.wfsc import FieldEstimate, WfscConfig, synthetic_model, wfsc_config_from_dict

from .config import RLConfig, migrate_record, rl_config_from_dict
from .observation import (
    LOG_CONTRAST_CENTRE,
    LOG_SPAN,
    FieldBasis,
    action_basis,
    check_basis,
    increment_from_action,
    observation,
)

__all__ = ["DEFAULT_POLICY", "PolicyController", "actor_action", "attach_metadata", "initialise_actor"]

DEFAULT_POLICY = "sac_policy.zip"
_METADATA = "darkhole_ros_metadata"


def initialise_actor(model: SAC, log_std: float, contrast_power: float = 0.0) -> None:
    """Zero the actor's mean layer and give its exploration a chosen initial width.

    The deterministic action is then exactly 0: in the residual formulation the untrained
    policy is PWP+EFC. SB3 initialises the (state-dependent) log-std layer at random, which
    here gives pre-tanh standard deviations between 0.4 and 3 action units depending on the
    observation (``log_std_init`` in ``policy_kwargs`` applies to gSDE only). Instead the
    standard deviation is ``exp(log_std)`` at a measured contrast of 1e-4 (the aberrated
    bench) and scales like ``C_m ** contrast_power``: 0.5 keeps the exploration of plain
    actions proportional to the field amplitude, which falls by 1e3 over an episode.

    Raises
    ------
    ValueError
        If ``contrast_power`` is not 0 and the actor's log-std layer does not read the
        observation directly (``net_arch: {pi: []}``).
    """
    actor = model.actor
    n_obs = int(np.prod(model.observation_space.shape))
    if contrast_power != 0.0 and actor.log_std.in_features != n_obs:
        raise ValueError("training.exploration_contrast_power: needs a linear actor (policy_kwargs "
                         "net_arch: {pi: []}) whose log-std reads the contrast-level scalar")
    slope = contrast_power * math.log(10.0) * LOG_SPAN
    reference = (-4.0 - LOG_CONTRAST_CENTRE) / LOG_SPAN  # the level scalar at C_m = 1e-4
    with torch.no_grad():
        for layer in (actor.mu, actor.log_std):
            layer.weight.zero_()
            if layer.bias is not None:  # a local actor's mean has none (rl/critic.py MaskedLinear)
                layer.bias.zero_()
        actor.log_std.bias.fill_(log_std - slope * reference)
        if slope:
            actor.log_std.weight[:, -2] = slope


def actor_action(model: SAC, obs: np.ndarray) -> np.ndarray:
    """Deterministic action ``tanh(mu(obs))`` in [-1, 1]^n_act of the model's actor.

    The actor's layers directly, not ``model.predict``: no rescaling round trip through the
    action space bounds and no distribution object (without gSDE, SB3's deterministic
    squashed-Gaussian action is exactly ``tanh`` of the mean), about ten times less overhead
    per call.
    """
    actor = model.actor
    with torch.inference_mode():
        tensor = torch.as_tensor(np.asarray(obs, np.float32)[None])
        if actor.use_sde:
            return actor(tensor, deterministic=True)[0].numpy().astype(np.float64)
        mean = actor.mu(actor.latent_pi(actor.extract_features(tensor, actor.features_extractor)))
        return torch.tanh(mean)[0].numpy().astype(np.float64)


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted-name view of a nested mapping (``section_to_dict`` output: lists, not tuples)."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def attach_metadata(model: SAC, bench_config: BenchConfig, wfsc_config: WfscConfig,
                    rl_config: RLConfig, **extra: Any) -> None:
    """Store the configurations in the model so that its zip file is self-describing."""
    setattr(model, _METADATA, {"bench": section_to_dict(bench_config),
                               "wfsc": section_to_dict(wfsc_config),
                               "rl": section_to_dict(rl_config), **extra})


def default_policy_path() -> importlib.resources.abc.Traversable:
    """The policy shipped as package data (``darkhole_ros/data/sac_policy.zip``)."""
    return importlib.resources.files("darkhole_ros") / "data" / DEFAULT_POLICY


class PolicyController:
    """Deterministic SAC controller with the environment's observation and action maps.

    Parameters
    ----------
    model : SAC
        Trained model whose observation space matches ``rl_config`` and ``dark_hole``.
    rl_config : RLConfig
    dark_hole : ndarray
        ``(m, m)`` bool dark-hole map of the bench the model was trained on.
    basis : FieldBasis, optional
        The action axes of ``rl.action_basis: field``, on the model the policy was trained
        with (:func:`~darkhole_ros.rl.observation.action_basis`); needed by that basis only.
    """

    def __init__(self, model: SAC, rl_config: RLConfig, dark_hole: np.ndarray,
                 basis: FieldBasis | None = None) -> None:
        if rl_config.proposal != "nominal":
            raise ValueError(f"policy: trained on rl.proposal {rl_config.proposal}, but PolicyController "
                             "(rl_policy, the in-process loop) gives it the nominal EFC increment; evaluate "
                             "it in DarkHoleEnv (darkhole-lab-finetune)")
        self.model, self.rl_config, self.dark_hole = model, rl_config, np.asarray(dark_hole, bool)
        self.basis = basis
        check_basis(rl_config, basis)
        self._previous: FieldEstimate | None = None

    @classmethod
    def load(cls, path: str | Path | None = None) -> PolicyController:
        """Load an SB3 SAC zip saved by ``scripts/train.py`` (the shipped policy when ``None``).

        The zip's configurations are read through :func:`~darkhole_ros.rl.config.migrate_record`:
        a policy saved before issue 22 (the shipped one among them) still holds
        ``rl.episode_steps``, which acting does not read; its value becomes the stored
        ``wfsc.steps``, the length of the policy's training episodes, as a newer zip records it.

        Raises
        ------
        ValueError
            If the file does not exist or holds no darkhole_ros configuration.
        """
        if path is None:
            with importlib.resources.as_file(default_policy_path()) as shipped:
                return cls._from_file(Path(shipped))
        return cls._from_file(Path(path))

    @classmethod
    def _from_file(cls, path: Path) -> PolicyController:
        if not path.is_file():
            raise ValueError(f"policy: no such file {path}")
        try:
            model = SAC.load(path, device="cpu")
        # JSON, archive and pickle errors; ImportError: a class the file names no longer exists
        except (ValueError, KeyError, OSError, zipfile.BadZipFile, ImportError, AttributeError) as error:
            reason = f"{type(error).__name__}: {error}"
            raise ValueError(f"policy: {path} is not an SB3 SAC policy ({reason})") from None
        metadata = getattr(model, _METADATA, None)
        if metadata is None:
            raise ValueError(f"policy: {path} is a SAC model without darkhole_ros configuration "
                             "(save it with scripts/train.py)")
        metadata = migrate_record(metadata)
        setattr(model, _METADATA, metadata)
        bench, rl_config = config_from_dict(metadata["bench"]), rl_config_from_dict(metadata["rl"])
        dark_hole = dark_hole_mask(bench.dark_hole, bench.detector.size_px, bench.detector.sampling)
        return cls(model, rl_config, dark_hole, action_basis(rl_config, synthetic_model(bench)))

    @property
    def metadata(self) -> dict[str, Any]:
        """Configurations and training record stored with the model."""
        return getattr(self.model, _METADATA)

    @property
    def bench_config(self) -> BenchConfig:
        """Bench configuration the policy was trained on."""
        return config_from_dict(self.metadata["bench"])

    @property
    def wfsc_config(self) -> WfscConfig:
        """PWP+EFC configuration of the policy's observations."""
        return wfsc_config_from_dict(self.metadata["wfsc"])

    def configuration_differences(self, bench_config: BenchConfig, wfsc_config: WfscConfig) -> list[str]:
        """Settings in which a bench and loop differ from those the policy was trained on.

        A learned policy is only as good as the match of its inputs to its training: measured
        here, an earlier shipped policy trained on the ``ideal`` coronagraph left the first
        step 3.8x brighter than PWP+EFC on ``fqpm``. ``noise.snr`` is not
        compared (the policy is meant to run at any noise level), nor the mask-plane
        sampling when both run the ``ideal`` coronagraph, which has no mask plane.

        Returns
        -------
        list of str
            ``"bench.coronagraph.model: ideal (policy) != physical"``-style lines, sorted;
            empty when everything matches.
        """
        # parsed, so that settings newer than the policy file compare as their defaults
        trained = {"bench": section_to_dict(self.bench_config), "wfsc": section_to_dict(self.wfsc_config)}
        running = {"bench": section_to_dict(bench_config), "wfsc": section_to_dict(wfsc_config)}
        ignored = {"bench.noise.snr"}
        if bench_config.coronagraph.model == self.bench_config.coronagraph.model == "ideal":
            # the ideal model has no mask plane: its sampling changes nothing
            ignored |= {"bench.coronagraph.fqpm_sampling", "bench.coronagraph.fqpm_field_radius"}
        expected_values, lines = _flatten(trained), []
        for name, value in sorted(_flatten(running).items()):
            expected = expected_values.get(name)
            if name not in ignored and expected != value:
                lines.append(f"{name}: {expected!r} (policy) != {value!r}")
        return lines

    def reset(self) -> None:
        """Start a new episode: forget the previous estimate."""
        self._previous = None

    def action(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actor output ``tanh(mu(obs))`` in [-1, 1]^n_act."""
        return actor_action(self.model, obs)

    def increment(self, science_image: np.ndarray, estimate: FieldEstimate,
                  efc_increment: np.ndarray) -> np.ndarray:
        """DM increment [m] for the current step; remembers ``estimate`` for the next one.

        Parameters
        ----------
        science_image : ndarray
            ``(m, m)`` science image [contrast] at the current DM state.
        estimate : FieldEstimate
            PWP estimate at the current DM state.
        efc_increment : ndarray
            ``(n_act,)`` EFC increment computed from ``estimate`` with this step's index.

        Returns
        -------
        ndarray
            ``(n_act,)`` OPD increment [m].
        """
        if not isinstance(estimate, FieldEstimate):
            raise ValueError(f"estimate: expected a FieldEstimate, got {type(estimate).__name__}")
        n_act = self.model.action_space.shape[0]
        efc_increment = np.asarray(efc_increment, dtype=np.float64)
        if efc_increment.shape != (n_act,):
            raise ValueError(f"efc_increment: expected shape ({n_act},), got {efc_increment.shape}")
        obs = observation(science_image, estimate, self._previous, efc_increment, self.dark_hole,
                          self.rl_config, self.basis)
        self._previous = estimate
        return increment_from_action(self.action(obs), efc_increment, self.rl_config, self.basis)
