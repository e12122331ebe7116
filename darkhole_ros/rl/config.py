"""RL configuration: typed, validated, read from ``config/rl.yaml``.

Same pattern as the bench and PWP+EFC configurations: a ROS 2 parameter file
(``/**: ros__parameters: rl: {...}``) and a ``ValueError`` naming the bad field.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from darkhole_ros.config_schema import (
    build_section,
    documented,
    first_missing,
    read_parameter_file,
    replace_fields,
    require,
    section_to_dict,
    shipped_config,
)

__all__ = ["ACTION_BASES", "BC_LOSSES", "ENV_ID", "FORMULATIONS", "OBSERVATIONS", "BehaviourCloningConfig",
           "RLConfig", "SacConfig", "TrainingConfig", "load_rl_config", "load_sac_config", "migrate_record",
           "rl_config_from_dict", "sac_config_from_dict"]

FORMULATIONS = ("residual", "plain")
ACTION_BASES = ("actuators", "field")
OBSERVATIONS = ("paper", "compact")
PROPOSALS = ("nominal", "adaptive")
ENV_ID = "DarkHole-v0"


def _positive(value: float) -> bool:
    return value > 0.0 and math.isfinite(value)


@documented("rl.yaml", "rl")
@dataclasses.dataclass(frozen=True)
class RLConfig:
    """Environment and action conventions of the RL controller."""

    formulation: str = "residual"
    observation: str = "compact"
    kappa: float = 2.0
    stroke: float = 3.0e-8
    action_basis: str = "actuators"
    field_regularisation: float = -3.0
    min_scale: float = 1.0e-13
    divergence_factor: float = 10.0
    observation_clip: float = 100.0
    snr: float = math.nan
    proposal: str = "nominal"
    aberration_seed: int = -1

    def validate(self, prefix: str = "rl") -> None:
        """Raise ``ValueError`` naming the first out-of-range field."""
        checks = [
            ("formulation", self.formulation in FORMULATIONS, f"must be one of {FORMULATIONS}"),
            ("observation", self.observation in OBSERVATIONS, f"must be one of {OBSERVATIONS}"),
            ("kappa", _positive(self.kappa), "must be positive and finite"),
            ("stroke", _positive(self.stroke), "must be a positive finite OPD in metres"),
            ("action_basis", self.action_basis in ACTION_BASES, f"must be one of {ACTION_BASES}"),
            ("action_basis", self.action_basis == "actuators" or self.formulation == "plain",
             "field needs formulation plain (a residual action is already in units of its proposal)"),
            ("field_regularisation", math.isfinite(self.field_regularisation)
             and self.field_regularisation <= 0.0, "must be a finite log10(alpha^2 / s_max^2) <= 0"),
            ("min_scale", _positive(self.min_scale), "must be a positive finite OPD in metres"),
            ("divergence_factor", self.divergence_factor > 1.0, "must be > 1"),
            ("observation_clip", _positive(self.observation_clip), "must be positive and finite"),
            ("snr", math.isnan(self.snr) or self.snr > 0.0, "must be > 0, .inf or .nan"),
            ("proposal", self.proposal in PROPOSALS, f"must be one of {PROPOSALS}"),
            ("aberration_seed", -1 <= self.aberration_seed < 2**63, "must be -1 (a new aberration "
             "each episode) or a seed in [0, 2**63)"),
        ]
        _check(self, checks, prefix)

    def replace(self, **changes: Any) -> RLConfig:
        """Validated copy with some fields changed."""
        return replace_fields(self, changes, "rl")


def migrate_record(record: Mapping[str, Any]) -> dict[str, Any]:
    """A stored record in the current schema: ``rl.episode_steps`` becomes ``wfsc.steps``.

    Until issue 22 the episode length was written twice: ``wfsc.steps`` (the closed loop's
    corrections) and ``rl.episode_steps`` (the environment's truncation, the one the RL
    episodes obeyed). It is now ``wfsc.steps`` alone. Records written before keep the old
    key: a run's ``run.yaml``, a policy zip's metadata, a study's recorded settings, a
    parameter file's ``rl`` section. Every reader of such a record passes it through here
    before the schema (:func:`rl_config_from_dict` refuses the old key as unknown).

    Parameters
    ----------
    record : Mapping
        Sections by name (``bench``, ``wfsc``, ``rl``, ...; any may be absent), as stored.

    Returns
    -------
    dict
        A copy (the sections it changes copied too; ``record`` is left as it was). When the
        ``rl`` section holds ``episode_steps``, the key is removed from it, and when the record
        has a ``wfsc`` section its ``steps`` takes that value (the length the record's RL
        episodes had, whatever ``wfsc.steps`` said); without a ``wfsc`` section (an ``rl``
        section read alone, for acting) the value has no meaning left and is dropped. Any
        other record is returned unchanged.

    Examples
    --------
    >>> migrate_record({"wfsc": {"steps": 5}, "rl": {"episode_steps": 1, "stroke": 3e-8}})
    {'wfsc': {'steps': 1}, 'rl': {'stroke': 3e-08}}
    >>> migrate_record({"rl": {"episode_steps": 5}})
    {'rl': {}}
    """
    migrated = dict(record)
    rl = migrated.get("rl")
    if not isinstance(rl, Mapping) or "episode_steps" not in rl:
        return migrated
    rl = dict(rl)
    steps = rl.pop("episode_steps")
    migrated["rl"] = rl
    if isinstance(migrated.get("wfsc"), Mapping):
        migrated["wfsc"] = {**migrated["wfsc"], "steps": steps}
    return migrated


def rl_config_from_dict(data: Mapping[str, Any]) -> RLConfig:
    """Build and validate an :class:`RLConfig` from a mapping.

    Raises
    ------
    ValueError
        On an unknown field, a wrong type or an out-of-range value.
    """
    config = build_section(RLConfig, data, "rl")
    config.validate()
    return config


def load_rl_config(path: str | Path | None = None) -> RLConfig:
    """Read and validate the RL configuration from a ROS 2 parameter file.

    Parameters
    ----------
    path : str or Path, optional
        A ROS 2 parameter file with a ``rl`` section; the shipped ``config/rl.yaml`` when omitted.

    Returns
    -------
    RLConfig

    Raises
    ------
    ValueError
        Also for a file written before issue 22 that still sets ``rl.episode_steps``: the
        episode length is ``wfsc.steps`` now, and a file is what a user states, so its old
        value is neither moved nor dropped in silence (stored records are migrated instead,
        :func:`migrate_record`).
    """
    section = read_parameter_file(path, "rl")
    if "episode_steps" in section:
        raise ValueError(f"rl.episode_steps: retired, the episode length is wfsc.steps now "
                         f"(config/wfsc.yaml, --wfsc-config): remove it from {path or 'config/rl.yaml'}")
    return rl_config_from_dict(section)


BC_LOSSES = ("contrast", "mse")


@documented("sac.yaml", "DarkHole-v0.behaviour_cloning")
@dataclasses.dataclass(frozen=True)
class BehaviourCloningConfig:
    """Optional warm start of the SAC actor from simulator labels (``rl/bc.py``)."""

    episodes: int = 0
    epochs: int = 150
    batch_size: int = 256
    learning_rate: float = 1.0e-3
    loss: str = "contrast"
    excess_floor: float = 1.0

    def validate(self, prefix: str = "behaviour_cloning") -> None:
        """Raise ``ValueError`` naming the first out-of-range field."""
        checks = [("episodes", self.episodes >= 0, "must be >= 0"),
                  ("epochs", self.epochs >= 1, "must be >= 1"),
                  ("batch_size", self.batch_size >= 1, "must be >= 1"),
                  ("learning_rate", _positive(self.learning_rate), "must be positive and finite"),
                  ("loss", self.loss in BC_LOSSES, f"must be one of {BC_LOSSES}"),
                  ("excess_floor", _positive(self.excess_floor), "must be positive and finite")]
        _check(self, checks, prefix)


@documented("sac.yaml", "DarkHole-v0.training")
@dataclasses.dataclass(frozen=True)
class TrainingConfig:
    """How a SAC run explores, evaluates and checkpoints (``rl/training.py``)."""

    n_envs: int = 1
    exploration_log_std: float = -3.5
    exploration_contrast_power: float = 0.0
    learn_exploration: bool = True
    actor_warmup_steps: int = 5000
    actor_learning_rate_factor: float = 0.1
    final_learning_rate_factor: float = 1.0
    eval_freq: int = 10000
    eval_seeds: int = 20
    checkpoint_freq: int = 10000
    save_replay_buffer: bool = False

    def validate(self, prefix: str = "training") -> None:
        """Raise ``ValueError`` naming the first out-of-range field."""
        multiple = f"must be a multiple of n_envs ({self.n_envs})"
        checks = [("n_envs", self.n_envs >= 1, "must be >= 1"),
                  ("exploration_log_std", -20.0 <= self.exploration_log_std <= 2.0,
                   "must be in [-20, 2] (SB3's clamp)"),
                  ("exploration_contrast_power", 0.0 <= self.exploration_contrast_power <= 1.0,
                   "must be in [0, 1]"),
                  ("actor_warmup_steps", self.actor_warmup_steps >= 0, "must be >= 0"),
                  ("actor_learning_rate_factor", _positive(self.actor_learning_rate_factor),
                   "must be positive and finite"),
                  ("final_learning_rate_factor", 0.0 < self.final_learning_rate_factor <= 1.0,
                   "must be in (0, 1]"),
                  ("eval_freq", self.eval_freq >= 1, "must be >= 1"),
                  ("eval_seeds", self.eval_seeds >= 1, "must be >= 1"),
                  ("checkpoint_freq", self.checkpoint_freq >= 1, "must be >= 1"),
                  # SB3 steps the copies together: it counts interactions n_envs at a time
                  ("eval_freq", self._whole_steps(self.eval_freq), multiple),
                  ("checkpoint_freq", self._whole_steps(self.checkpoint_freq), multiple)]
        _check(self, checks, prefix)

    def _whole_steps(self, interactions: int) -> bool:
        """Whether ``interactions`` is a whole number of steps of the ``n_envs`` copies."""
        return self.n_envs < 1 or interactions % self.n_envs == 0


def _check(config: Any, checks: list[tuple[str, bool, str]], prefix: str) -> None:
    """``config_schema.require`` for each ``(field, ok, message)``, in order."""
    for name, ok, message in checks:
        require(ok, f"{prefix}.{name}", message, getattr(config, name))


@dataclasses.dataclass(frozen=True)
class SacConfig:
    """One entry of ``config/sac.yaml``: SB3 SAC's own arguments and this project's extras.

    Attributes
    ----------
    sac : dict
        ``n_timesteps``, ``policy`` and SB3 ``SAC`` keyword arguments, as rl-baselines3-zoo
        writes them (SB3 checks them).
    behaviour_cloning : BehaviourCloningConfig
    training : TrainingConfig
    """

    sac: dict[str, Any]
    behaviour_cloning: BehaviourCloningConfig
    training: TrainingConfig

    def to_dict(self) -> dict[str, Any]:
        """The zoo-layout mapping this configuration was read from."""
        return {**self.sac, "behaviour_cloning": section_to_dict(self.behaviour_cloning),
                "training": section_to_dict(self.training)}


_EXTRAS = {"behaviour_cloning": BehaviourCloningConfig, "training": TrainingConfig}


def sac_config_from_dict(data: Mapping[str, Any], prefix: str = ENV_ID) -> SacConfig:
    """Split and validate a zoo-layout entry.

    Raises
    ------
    ValueError
        On a missing ``n_timesteps``, an unknown or mistyped extra field, or an
        out-of-range value.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{prefix}: must be a mapping, got {data!r}")
    sac = {key: value for key, value in data.items() if key not in _EXTRAS}
    n_timesteps = sac.get("n_timesteps")
    if isinstance(n_timesteps, bool) or not isinstance(n_timesteps, int) or n_timesteps < 0:
        raise ValueError(f"{prefix}.n_timesteps: must be an integer >= 0, got {n_timesteps!r}")
    extras = {}
    for name, cls in _EXTRAS.items():
        extras[name] = build_section(cls, data.get(name, {}), f"{prefix}.{name}")
        extras[name].validate(f"{prefix}.{name}")
    n_envs = extras["training"].n_envs
    if n_timesteps % n_envs:
        raise ValueError(f"{prefix}.n_timesteps: must be a multiple of training.n_envs ({n_envs}), "
                         f"got {n_timesteps}")
    return SacConfig(sac=sac, **extras)


def load_sac_config(path: str | Path | None = None, env_id: str = ENV_ID) -> SacConfig:
    """The ``env_id`` entry of a zoo-style hyperparameter file (the shipped ``sac.yaml``
    when ``path`` is omitted).

    The entry holds every key of the shipped ``sac.yaml``'s entry (values may differ), so
    a file cut short at a line boundary is refused, naming the first key lost, instead of
    training on defaults (:func:`darkhole_ros.config_schema.require_complete` for the
    parameter files).

    Raises
    ------
    ValueError
        If the file or the entry is missing, a key of the shipped entry is absent, or a
        field is malformed.
    """
    path = shipped_config("sac.yaml") if path is None else Path(path)
    entry = _zoo_entry(path, env_id)
    config = sac_config_from_dict(entry, env_id)  # unknown keys and types first, then what is missing
    reference = _zoo_entry(shipped_config("sac.yaml"), ENV_ID)
    missing = first_missing(entry, reference, env_id)
    if missing is not None:
        raise ValueError(f"{path}: no '{missing}' (cut short?): a SAC configuration holds every key of "
                         "the shipped sac.yaml")
    return config


def _zoo_entry(path: Path, env_id: str) -> Any:
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise ValueError(f"sac config: cannot read {path} ({type(error).__name__})") from None
    if not isinstance(document, dict) or env_id not in document:
        raise ValueError(f"{path}: no '{env_id}' entry")
    return document[env_id]
