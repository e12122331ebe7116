"""SAC construction, evaluation and training callbacks used by ``scripts/train.py``."""

from __future__ import annotations

import csv
import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from darkhole_ros.config_schema import shipped_config

from .ensemble import EnsembleFeatures
from .env import ENV_ID, DarkHoleEnv
from .policy import LinearFeatures, actor_action, zero_init_actor_mean

__all__ = ["ActorWarmup", "EvalCheckpoint", "FineTuneSAC", "evaluate_contrast", "export_policy",
           "load_sac_config", "make_sac", "score"]

_EXTRAS = ("behaviour_cloning", "training")
_FEATURE_EXTRACTORS = {"LinearFeatures": LinearFeatures, "EnsembleFeatures": EnsembleFeatures}


def load_sac_config(path: str | Path | None = None, env_id: str = ENV_ID) -> dict[str, Any]:
    """The ``env_id`` entry of a zoo-style hyperparameter file (the shipped ``sac.yaml``
    when ``path`` is omitted), extras included.

    Raises
    ------
    ValueError
        If the file or the entry is missing or a section is malformed.
    """
    path = shipped_config("sac.yaml") if path is None else Path(path)
    if not path.is_file():
        raise ValueError(f"sac config: no such file {path}")
    document = yaml.safe_load(path.read_text())
    if not isinstance(document, dict) or not isinstance(document.get(env_id), dict):
        raise ValueError(f"{path}: no '{env_id}' entry")
    config = dict(document[env_id])
    for section in _EXTRAS:
        if not isinstance(config.get(section), dict):
            raise ValueError(f"{path}: '{env_id}.{section}' must be a mapping")
    return config


class FineTuneSAC(SAC):
    """SAC whose actor learns ``actor_learning_rate_factor`` times slower than its critic.

    Measured here: with one learning rate, the first actor updates after the warm start
    followed a critic that had not yet learnt the warm-started policy's values and undid
    the cloned correction within ~1500 interactions (runs/sac_residual/eval.csv).
    """

    actor_learning_rate_factor: float = 1.0

    def _update_learning_rate(self, optimizers: Any) -> None:
        super()._update_learning_rate(optimizers)
        for group in self.actor.optimizer.param_groups:
            group["lr"] *= self.actor_learning_rate_factor


def make_sac(env: VecEnv | DarkHoleEnv, config: dict[str, Any], seed: int | None = None) -> SAC:
    """SAC from the hyperparameters, its actor mean layer zeroed (action 0 = PWP+EFC)."""
    kwargs = {k: v for k, v in config.items() if k not in _EXTRAS + ("n_timesteps", "policy", "ensemble")}
    policy_kwargs = dict(kwargs.pop("policy_kwargs", {}))
    name = policy_kwargs.get("features_extractor_class")
    if name is not None:
        if name not in _FEATURE_EXTRACTORS:
            raise ValueError(f"policy_kwargs.features_extractor_class: unknown {name!r}, "
                             f"expected one of {sorted(_FEATURE_EXTRACTORS)}")
        policy_kwargs["features_extractor_class"] = _FEATURE_EXTRACTORS[name]
    model = FineTuneSAC(config.get("policy", "MlpPolicy"), env, policy_kwargs=policy_kwargs, seed=seed,
                        device="cpu", verbose=0, **kwargs)
    model.actor_learning_rate_factor = float(config["training"].get("actor_learning_rate_factor", 1.0))
    zero_init_actor_mean(model)
    return model


def export_policy(source: Path, destination: Path) -> None:
    """Copy a saved SAC model without its optimizers' moments (half its size).

    The result loads and acts like the source (networks, metadata) but a resumed training
    would restart Adam; resume from the run's ``checkpoint.zip`` instead.
    """
    model = SAC.load(source, device="cpu")
    for optimizer in (model.actor.optimizer, model.critic.optimizer):
        optimizer.state.clear()
    destination.parent.mkdir(parents=True, exist_ok=True)
    model.save(destination)


def evaluate_contrast(env: DarkHoleEnv, act: Callable[[np.ndarray], np.ndarray],
                      seeds: list[int] | np.ndarray) -> np.ndarray:
    """True dark-hole contrast ``(len(seeds), steps + 1)`` of deterministic episodes.

    An episode that terminates early repeats its last contrast for the missing steps.
    """
    steps = env.rl_config.episode_steps
    contrasts = np.empty((len(seeds), steps + 1))
    for row, seed in enumerate(seeds):
        obs, info = env.reset(seed=int(seed))
        contrasts[row] = info["contrast"]
        for step in range(1, steps + 1):
            obs, _, terminated, _, info = env.step(act(obs))
            contrasts[row, step:] = info["contrast"]
            if terminated:
                break
    return contrasts


def score(contrasts: np.ndarray) -> float:
    """Model-selection score: mean over steps 1..N of the median log10 contrast (lower is better)."""
    return float(np.mean(np.median(np.log10(contrasts[:, 1:]), axis=0)))


def deterministic_actor(model: SAC) -> Callable[[np.ndarray], np.ndarray]:
    """``obs -> tanh(mu(obs))`` of the model's actor, as :class:`PolicyController` runs it."""
    return functools.partial(actor_action, model)


class ActorWarmup(BaseCallback):
    """Freeze the actor (critic-only updates) until ``until`` interactions.

    A warm-started actor next to a random critic would be pulled away from its good
    initial behaviour by the critic's arbitrary gradients; freezing it lets the critic
    learn the warm-started policy's values first.
    """

    def __init__(self, until: int) -> None:
        super().__init__()
        self.until = until

    def _set(self, trainable: bool) -> None:
        for parameter in self.model.actor.parameters():
            parameter.requires_grad_(trainable)

    def _on_training_start(self) -> None:
        self._set(self.num_timesteps >= self.until)

    def _on_step(self) -> bool:
        if self.num_timesteps == self.until:
            self._set(True)
        return True


class EvalCheckpoint(BaseCallback):
    """Periodic held-out evaluation (CSV, curve PNG, best model) and resumable checkpoints.

    Parameters
    ----------
    run_dir : Path
        Output folder: ``eval.csv``, ``curve.png``, ``best_model.zip``, ``checkpoint.zip``
        and ``checkpoint_replay_buffer.pkl``.
    eval_env : DarkHoleEnv
    seeds : list of int
        Held-out aberration seeds.
    eval_freq, checkpoint_freq : int
        Interactions between evaluations and between checkpoints.
    on_save : callable
        Called with the model before every save (attaches the metadata).
    offset : int
        Interactions spent before SAC (the behaviour-cloning labels), added to the logged count.
    """

    def __init__(self, run_dir: Path, eval_env: DarkHoleEnv, seeds: list[int], eval_freq: int,
                 checkpoint_freq: int, on_save: Callable[[SAC], None], offset: int = 0) -> None:
        super().__init__()
        self.run_dir, self.eval_env, self.seeds = run_dir, eval_env, seeds
        self.eval_freq, self.checkpoint_freq, self.on_save, self.offset = (
            eval_freq, checkpoint_freq, on_save, offset)
        self.start = time.time()
        self.last_evaluation = -1

    @property
    def csv_path(self) -> Path:
        return self.run_dir / "eval.csv"

    def best_score(self) -> float:
        """Best score recorded so far in ``eval.csv`` (inf when none)."""
        if not self.csv_path.is_file():
            return float("inf")
        with self.csv_path.open() as handle:
            return min((float(row["score"]) for row in csv.DictReader(handle)), default=float("inf"))

    def evaluate(self) -> float:
        """Evaluate, log a CSV row, redraw the curve, save the best model; return the score."""
        self.last_evaluation = self.model.num_timesteps
        contrasts = evaluate_contrast(self.eval_env, deterministic_actor(self.model), self.seeds)
        value, best = score(contrasts), self.best_score()
        medians = np.median(contrasts, axis=0)
        new_file = not self.csv_path.is_file()
        with self.csv_path.open("a", newline="") as handle:
            writer = csv.writer(handle)
            if new_file:
                writer.writerow(["sac_interactions", "interactions", "wall_s", "score"]
                                + [f"median_c{t}" for t in range(len(medians))])
            writer.writerow([self.num_timesteps, self.num_timesteps + self.offset,
                             round(time.time() - self.start, 1), value] + list(medians))
        plot_curve(self.csv_path, self.run_dir / "curve.png")
        if value < best:
            self.on_save(self.model)
            self.model.save(self.run_dir / "best_model.zip")
        return value

    def checkpoint(self) -> None:
        """Model and replay buffer, enough to resume."""
        self.on_save(self.model)
        self.model.save(self.run_dir / "checkpoint.zip")
        self.model.save_replay_buffer(self.run_dir / "checkpoint_replay_buffer.pkl")

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            self.evaluate()
        if self.num_timesteps % self.checkpoint_freq == 0:
            self.checkpoint()
        return True


def plot_curve(csv_path: Path, png_path: Path) -> None:
    """Median held-out dark-hole contrast against interactions (paper's training figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with csv_path.open() as handle:
        rows = list(csv.DictReader(handle))
    x = [int(row["interactions"]) for row in rows]
    steps = [key for key in rows[0] if key.startswith("median_c")][1:]
    figure, axes = plt.subplots(figsize=(5, 3.4), dpi=100)
    for key in steps:
        axes.semilogy(x, [float(row[key]) for row in rows], marker=".", label=f"step {key[len('median_c'):]}")
    axes.set_xlabel("environment interactions (labels + SAC)")
    axes.set_ylabel("median dark-hole contrast")
    axes.legend(fontsize=7)
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(png_path)
    plt.close(figure)
