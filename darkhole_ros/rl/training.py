"""SAC construction, held-out evaluation and checkpoints for :mod:`darkhole_ros.rl.pipeline`.

Evaluation and checkpoints are SB3's own callbacks: :class:`ContrastEvalCallback` is an
``EvalCallback`` (mean episode reward, ``best_model.zip``, ``evaluations.npz``) that also
records the noiseless dark-hole contrast of every held-out step (``eval.csv``, ``curve.png``);
checkpoints (:class:`RunCheckpoints`) are ``checkpoints/sac_<N>_steps.zip`` with their replay
buffer, each written whole or not at all.
"""

from __future__ import annotations

import csv
import itertools
import os
import re
import shutil
import time
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnv

from darkhole_ros.outputs import pyplot, save_figure

from .config import RLConfig, SacConfig, TrainingConfig
from .critic import ContrastPolicy
from .env import DarkHoleEnv
from .policy import initialise_actor

__all__ = ["ActorWarmup", "ContrastEvalCallback", "FineTuneSAC", "HeldOutSeeds", "RunCheckpoints",
           "checkpoint_path", "exponential_schedule", "export_policy", "latest_checkpoint", "make_sac",
           "plot_curve", "plot_paper_comparison", "policy_contrasts", "replay_buffer_path", "save_checkpoint"]

_CHECKPOINT_PREFIX = "sac"


def exponential_schedule(initial: float, final_factor: float) -> Callable[[float], float]:
    """SB3 learning-rate schedule falling from ``initial`` to ``final_factor * initial``.

    The argument is SB3's ``progress_remaining`` (1 at the start, 0 at ``n_timesteps``).
    """
    def schedule(progress_remaining: float) -> float:
        return initial * final_factor ** (1.0 - progress_remaining)

    return schedule


class FineTuneSAC(SAC):
    """SB3's SAC with an actor that learns ``actor_learning_rate_factor`` times slower than its
    critic, optionally an exploration width that stays the initial one (``learn_exploration``
    false: the actor's log-std layer is not updated), and a gradient update that does less
    work for the same result (:meth:`train`).

    Measured here: with one learning rate, the first actor updates after a behaviour-cloned
    warm start followed a critic that had not yet learnt the warm-started policy's values
    and undid the cloned correction within ~1500 interactions.
    """

    actor_learning_rate_factor: float = 1.0
    learn_exploration: bool = True

    def apply_training(self, training: TrainingConfig) -> None:
        """Take the settings of ``training`` that this class adds to SB3's, on a new model and
        again on a resumed one (from the run's configuration, not the checkpoint)."""
        self.actor_learning_rate_factor = training.actor_learning_rate_factor
        self.learn_exploration = training.learn_exploration

    def _update_learning_rate(self, optimizers: Any) -> None:
        super()._update_learning_rate(optimizers)
        for group in self.actor.optimizer.param_groups:
            group["lr"] *= self.actor_learning_rate_factor

    def _setup_model(self) -> None:
        super()._setup_model()
        # the tensors train() walks, listed once (module.parameters() is a generator over the tree)
        self._actor_parameters = list(self.actor.parameters())
        self._exploration_parameters = list(self.actor.log_std.parameters()) if not self.use_sde else []
        self._critic_parameters = list(self.critic.parameters())
        self._target_parameters = list(self.critic_target.parameters())

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """SB3's ``SAC.train`` (stable_baselines3 2.9 ``sac/sac.py``: the same losses, optimisers
        and order) without the work whose result is never used:

        - no next-state pass when the discount is 0 (``gamma: 0``, the plain configuration):
          the target is then the reward alone, so the actor's next action and the two target
          critics would only be multiplied by 0;
        - the actor's loss is differentiated for the actor's parameters only (SB3 also fills
          the critics' gradients, which the next critic step zeroes unread), and not at all
          while :class:`ActorWarmup` freezes the actor (nor logged then);
        - the target critics' Polyak average in one multi-tensor operation, the same
          ``target (1 - tau) + tau param`` as SB3's ``polyak_update``, over parameter lists
          made once (:meth:`_setup_model`), and none when the discount is 0: only the
          next-state pass reads the target critics (they stay as initialised);
        - the losses are read back once per call instead of once per gradient step.

        One gradient step is SB3's, draw for draw (``test_rl_policy``), but for the unread
        target critics at ``gamma: 0``; there the skipped next-state actions leave torch's
        generator elsewhere, so the later steps sample other, equally distributed, actions.
        """
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        fixed = {id(parameter) for parameter in self._exploration_parameters if not self.learn_exploration}
        actor_parameters = [parameter for parameter in self._actor_parameters
                            if parameter.requires_grad and id(parameter) not in fixed]
        losses: dict[str, list[torch.Tensor]] = {"ent_coef": [], "actor_loss": [], "critic_loss": [],
                                                 "ent_coef_loss": []}
        for gradient_step in range(gradient_steps):
            replay = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = replay.discounts if replay.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()
            ent_coef, actions_pi, log_prob = self._entropy_step(replay.observations, losses)
            with torch.no_grad():
                target = replay.rewards
                if isinstance(discounts, torch.Tensor) or discounts != 0:
                    next_actions, next_log_prob = self.actor.action_log_prob(replay.next_observations)
                    next_q = torch.cat(self.critic_target(replay.next_observations, next_actions), dim=1)
                    next_q = (torch.min(next_q, dim=1, keepdim=True)[0]
                              - ent_coef * next_log_prob.reshape(-1, 1))
                    target = replay.rewards + (1 - replay.dones) * discounts * next_q
            current = self.critic(replay.observations, replay.actions)
            critic_loss = 0.5 * sum(torch.nn.functional.mse_loss(q, target) for q in current)
            losses["critic_loss"].append(critic_loss.detach())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            if actor_parameters:
                self._actor_step(replay.observations, actions_pi, log_prob, ent_coef, actor_parameters,
                                 losses)
            if gradient_step % self.target_update_interval == 0 and self.gamma != 0:
                with torch.no_grad():
                    torch._foreach_mul_(self._target_parameters, 1.0 - self.tau)
                    torch._foreach_add_(self._target_parameters, self._critic_parameters, alpha=self.tau)
                    polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in losses.items():
            if values:
                self.logger.record(f"train/{name}", float(torch.stack(values).mean()))

    def _sample_action(self, learning_starts: int, action_noise: Any = None,
                       n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """SB3's once the actor acts (``predict``'s actor call, then the same
        ``unscale_action`` / ``scale_action`` sequence), without ``predict``'s checks of the
        observation at every interaction; SB3's own before ``learning_starts``, with action
        noise or gSDE."""
        if self.num_timesteps < learning_starts or action_noise is not None or self.use_sde:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        self.policy.set_training_mode(False)
        with torch.no_grad():
            squashed = self.actor(torch.as_tensor(self._last_obs).float(), deterministic=False).numpy()
        buffer_action = self.policy.scale_action(
            self.policy.unscale_action(squashed.reshape((-1, *self.action_space.shape))))
        return self.policy.unscale_action(buffer_action), buffer_action

    def _entropy_step(self, observations: torch.Tensor, losses: dict[str, list[torch.Tensor]]
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The entropy coefficient of this gradient step (read before SB3's update of it when
        it is learnt, ``ent_coef: auto``), and the actor's sampled actions and their
        ``(batch, 1)`` log-probabilities, which its own step reuses."""
        actions_pi, log_prob = self.actor.action_log_prob(observations)
        log_prob = log_prob.reshape(-1, 1)
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            ent_coef = self.ent_coef_tensor
        else:
            ent_coef = torch.exp(self.log_ent_coef.detach())
            ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
            losses["ent_coef_loss"].append(ent_coef_loss.detach())
            self.ent_coef_optimizer.zero_grad()
            ent_coef_loss.backward()
            self.ent_coef_optimizer.step()
        losses["ent_coef"].append(ent_coef.reshape(()))
        return ent_coef, actions_pi, log_prob

    def _actor_step(self, observations: torch.Tensor, actions_pi: torch.Tensor, log_prob: torch.Tensor,
                    ent_coef: torch.Tensor, parameters: list[torch.Tensor],
                    losses: dict[str, list[torch.Tensor]]) -> None:
        q_pi = torch.cat(self.critic(observations, actions_pi), dim=1)
        actor_loss = (ent_coef * log_prob - torch.min(q_pi, dim=1, keepdim=True)[0]).mean()
        losses["actor_loss"].append(actor_loss.detach())
        self.actor.optimizer.zero_grad()
        actor_loss.backward(inputs=parameters)
        self.actor.optimizer.step()


class Sb3OwnSAC(FineTuneSAC):
    """:class:`FineTuneSAC` with SB3's own gradient update and action sampling: the reference
    its lean ones are tested (bit for bit) and timed (``scripts/benchmark_rl.py``) against."""

    train = SAC.train
    _sample_action = SAC._sample_action


def make_sac(env: VecEnv | gym.Env, config: SacConfig, rl_config: RLConfig,
             seed: int | None = None) -> FineTuneSAC:
    """SAC from the hyperparameters, its actor initialised by :func:`initialise_actor`
    (deterministic action 0: PWP+EFC in the residual formulation).

    ``policy`` is an SB3 name (``MlpPolicy``) or ``ContrastPolicy``
    (:mod:`darkhole_ros.rl.critic`), told the formulation's action units.
    """
    kwargs = {key: value for key, value in config.sac.items() if key not in ("n_timesteps", "policy")}
    policy_kwargs = dict(kwargs.pop("policy_kwargs", {}))
    policy = config.sac.get("policy", "MlpPolicy")
    if config.training.final_learning_rate_factor != 1.0:
        kwargs["learning_rate"] = exponential_schedule(float(kwargs.get("learning_rate", 3e-4)),
                                                       config.training.final_learning_rate_factor)
    radius = policy_kwargs.pop("actuator_neighbourhood", None)
    if radius is not None:
        if policy != "ContrastPolicy":
            raise ValueError(f"policy_kwargs.actuator_neighbourhood: needs policy ContrastPolicy, "
                             f"got {policy}")
        if isinstance(radius, bool) or not isinstance(radius, int | float) or not radius >= 0:
            raise ValueError(f"policy_kwargs.actuator_neighbourhood: must be a radius >= 0 [actuator "
                             f"pitches], got {radius!r}")
        policy_kwargs["proposal_neighbours"] = _bench_of(env).dm.neighbourhood(float(radius))
    if "optimizer_class" not in policy_kwargs:  # SB3's Adam, fused: one kernel for all parameters
        policy_kwargs["optimizer_kwargs"] = {"fused": True, **policy_kwargs.get("optimizer_kwargs", {})}
    if policy == "ContrastPolicy":
        policy = ContrastPolicy
        policy_kwargs["action_scale_follows_contrast"] = rl_config.formulation == "residual"
    try:
        model = FineTuneSAC(policy, env, policy_kwargs=policy_kwargs, seed=seed, device="cpu", verbose=0,
                            **kwargs)
    except (TypeError, KeyError) as error:  # an unknown SAC keyword or policy name in sac.yaml
        raise ValueError(f"sac config: {error}") from None
    model.apply_training(config.training)
    initialise_actor(model, config.training.exploration_log_std, config.training.exploration_contrast_power)
    return model


def _bench_of(env: VecEnv | gym.Env) -> Any:
    """The (first) environment's bench."""
    return env.get_attr("bench", [0])[0] if isinstance(env, VecEnv) else env.unwrapped.bench


def export_policy(source: Path, destination: Path, metadata: Callable[[SAC], None] | None = None) -> None:
    """Copy a saved SAC model without its optimizers' moments (half its size).

    The result loads with ``SAC.load`` and acts like the source (actor, trained critics,
    metadata); ``metadata`` may update the stored record first. A resumed training would
    restart Adam: resume from the run's checkpoints instead.
    """
    model = SAC.load(source, device="cpu")
    for optimizer in (model.actor.optimizer, model.critic.optimizer):
        optimizer.state.clear()
    if metadata is not None:
        metadata(model)
    destination.parent.mkdir(parents=True, exist_ok=True)
    model.save(destination)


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
        if self.num_timesteps >= self.until:
            self._set(True)
        return True


class HeldOutSeeds(gym.Wrapper):
    """Resets without a seed take ``seeds`` in turn (``restart`` goes back to the first)."""

    def __init__(self, env: gym.Env, seeds: list[int]) -> None:
        super().__init__(env)
        self.seeds, self._next = list(seeds), 0

    def restart(self) -> None:
        self._next = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        if seed is None:
            seed, self._next = self.seeds[self._next % len(self.seeds)], self._next + 1
        return self.env.reset(seed=seed, options=options)


def policy_contrasts(model: SAC | None, env: DarkHoleEnv, seeds: list[int]) -> np.ndarray:
    """``(len(seeds), steps + 1)`` noiseless dark-hole contrast of the deterministic policy's
    episodes in ``env``, one per seed (an episode ended early repeats its last value);
    ``model`` ``None``: the zero action (the EFC increment itself in the residual formulation)."""
    steps, rows = env.wfsc_config.steps, []
    for seed in seeds:
        observation, info = env.reset(seed=seed)
        row, done = [info["initial_contrast"]], False
        while not done:
            action = (np.zeros(env.action_space.shape) if model is None
                      else model.predict(observation, deterministic=True)[0])
            observation, _, terminated, truncated, info = env.step(action)
            row.append(info["contrast"])
            done = terminated or truncated
        rows.append(row + row[-1:] * (steps + 1 - len(row)))
    return np.array(rows)


class ContrastEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` on fixed held-out seeds that also records the contrasts.

    Every evaluation runs ``len(seeds)`` deterministic episodes, one per seed, saves
    ``best_model.zip`` on a new best mean reward (a tie counts as new: with the actor frozen
    the later model has the more trained critic) and ``evaluations.npz`` (SB3, which writes
    them into ``run_dir/.staging/``; each then replaces the run's copy whole, so an interrupt
    never leaves half of one), then appends
    a row to ``eval.csv`` (interactions, wall time, mean reward, median noiseless contrast per
    step) and redraws ``curve.png``. A resumed run keeps the earlier rows and best reward.

    Parameters
    ----------
    eval_env : DarkHoleEnv
    seeds : list of int
        Held-out aberration seeds.
    eval_freq : int
        Calls of the callback (vectorised steps) between evaluations.
    run_dir : Path
    interactions_offset : int
        Interactions spent before SAC (behaviour-cloning labels), added to the logged count.
    wall_offset : float
        SAC wall time [s] of earlier sessions of the run.
    on_row : callable, optional
        Called with ``(sac_interactions, wall_s)`` after each row (the run's record).
    """

    def __init__(self, eval_env: DarkHoleEnv, seeds: list[int], eval_freq: int, run_dir: Path,
                 interactions_offset: int = 0, wall_offset: float = 0.0,
                 on_row: Callable[[int, float], None] | None = None) -> None:
        self.held_out = HeldOutSeeds(eval_env, seeds)
        self.staging = Path(run_dir) / ".staging"
        shutil.rmtree(self.staging, ignore_errors=True)  # what an interrupted write left
        super().__init__(Monitor(self.held_out), n_eval_episodes=len(seeds), eval_freq=eval_freq,
                         best_model_save_path=str(self.staging), log_path=str(self.staging),
                         deterministic=True, verbose=0, warn=False)
        self.run_dir, self.steps = Path(run_dir), eval_env.wfsc_config.steps
        self.interactions_offset, self.wall_offset, self.on_row = interactions_offset, wall_offset, on_row
        self.session_start = time.time()
        self._episodes: list[list[float]] = []
        self._current: list[float] = []
        self._restore()

    @property
    def csv_path(self) -> Path:
        return self.run_dir / "eval.csv"

    def wall_s(self) -> float:
        """SAC wall time of the run so far (earlier sessions included) [s]."""
        return self.wall_offset + time.time() - self.session_start

    def _restore(self) -> None:
        """Earlier sessions' evaluations (``evaluations.npz``), so none is lost or beaten by a worse one."""
        path = self.run_dir / "evaluations.npz"
        if path.is_file():
            with np.load(path) as previous:
                self.evaluations_timesteps = [int(t) for t in previous["timesteps"]]
                self.evaluations_results = [list(r) for r in previous["results"]]
                self.evaluations_length = [list(n) for n in previous["ep_lengths"]]
            self.best_mean_reward = max(float(np.mean(r)) for r in self.evaluations_results)

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info = locals_["info"]
        self._current.append(float(info["contrast"]))
        if locals_["done"]:
            row = [float(info["initial_contrast"])] + self._current
            self._episodes.append(row + row[-1:] * (self.steps + 1 - len(row)))
            self._current = []

    def evaluate(self) -> bool:
        """Evaluate now (whatever the call count); ``False`` asks SB3 to stop."""
        calls, self.n_calls = self.n_calls, 0
        try:
            return self._on_step()
        finally:
            self.n_calls = calls

    def _on_step(self) -> bool:
        if self.eval_freq <= 0 or self.n_calls % self.eval_freq != 0:
            return True
        self.held_out.restart()
        self._episodes, self._current = [], []
        if np.isfinite(self.best_mean_reward):  # a tie goes to the later model (its critic trained longer)
            self.best_mean_reward = float(np.nextafter(self.best_mean_reward, -np.inf))
        continue_training = super()._on_step()
        for name in ("evaluations.npz", "best_model.zip"):  # written whole: now replace the run's
            if (self.staging / name).is_file():
                os.replace(self.staging / name, self.run_dir / name)
        self._write_row(np.median(np.array(self._episodes), axis=0))
        return continue_training

    def _write_row(self, medians: np.ndarray) -> None:
        new_file = not self.csv_path.is_file()
        with self.csv_path.open("a", newline="") as handle:
            writer = csv.writer(handle)
            if new_file:
                writer.writerow(["sac_interactions", "interactions", "wall_s", "mean_reward"]
                                + [f"median_c{t}" for t in range(len(medians))])
            writer.writerow([self.num_timesteps, self.num_timesteps + self.interactions_offset,
                             round(self.wall_s(), 1), round(self.last_mean_reward, 4)]
                            + [f"{value:.4g}" for value in medians])
        plot_curve(self.csv_path, self.run_dir / "curve.png")
        if self.on_row is not None:
            self.on_row(int(self.num_timesteps), round(self.wall_s(), 1))


def checkpoint_path(run_dir: Path, interactions: int) -> Path:
    """The checkpoint a run writes after ``interactions`` SAC interactions."""
    return Path(run_dir) / "checkpoints" / f"{_CHECKPOINT_PREFIX}_{interactions}_steps.zip"


def replay_buffer_path(run_dir: Path, interactions: int) -> Path:
    """The replay buffer saved with :func:`checkpoint_path`'s checkpoint (``save_replay_buffer``)."""
    return Path(run_dir) / "checkpoints" / f"{_CHECKPOINT_PREFIX}_replay_buffer_{interactions}_steps.pkl"


def save_checkpoint(model: SAC, run_dir: Path, save_replay_buffer: bool) -> Path:
    """Write ``run_dir/checkpoints/sac_<N>_steps.zip`` (and its replay buffer first), each
    through a temporary file, so an interrupt never leaves a checkpoint that cannot be resumed.

    Returns
    -------
    Path
        The checkpoint written.
    """
    steps = int(model.num_timesteps)
    path = checkpoint_path(run_dir, steps)
    path.parent.mkdir(parents=True, exist_ok=True)
    if save_replay_buffer:  # before the model: a complete zip implies its complete buffer
        buffer = replay_buffer_path(run_dir, steps)
        model.save_replay_buffer(buffer.with_suffix(".partial"))
        os.replace(buffer.with_suffix(".partial"), buffer)
    model.save(path.with_suffix(".partial"))
    os.replace(path.with_suffix(".partial"), path)
    return path


class RunCheckpoints(BaseCallback):
    """A checkpoint (:func:`save_checkpoint`) every ``checkpoint_freq`` calls."""

    def __init__(self, run_dir: Path, checkpoint_freq: int, save_replay_buffer: bool) -> None:
        super().__init__()
        self.run_dir, self.checkpoint_freq = Path(run_dir), checkpoint_freq
        self.save_replay_buffer = save_replay_buffer

    def _on_step(self) -> bool:
        if self.n_calls % self.checkpoint_freq == 0:
            save_checkpoint(self.model, self.run_dir, self.save_replay_buffer)
        return True


def latest_checkpoint(run_dir: Path) -> tuple[Path, Path | None] | None:
    """The newest checkpoint of a run and its replay buffer (``None`` when it was not
    saved), or ``None`` when the run has no checkpoint.

    A checkpoint that is not a complete zip (written by a version without
    :func:`save_checkpoint`'s temporary files, its write interrupted) is passed over.
    """
    pattern = re.compile(rf"{_CHECKPOINT_PREFIX}_(\d+)_steps\.zip")
    found = [(int(match.group(1)), path) for path in (run_dir / "checkpoints").glob("*.zip")
             if (match := pattern.fullmatch(path.name)) and zipfile.is_zipfile(path)]
    if not found:
        return None
    steps, path = max(found)
    buffer = replay_buffer_path(run_dir, steps)
    return path, buffer if buffer.is_file() else None


def _eval_rows(csv_path: Path) -> list[dict[str, str]]:
    with csv_path.open() as handle:
        return list(csv.DictReader(handle))


def _save_contrast_figure(figure: Any, axes: Any, xlabel: str, png_path: Path) -> None:
    axes.set_xlabel(xlabel)
    axes.set_ylabel("held-out median dark-hole contrast")
    axes.legend(fontsize=7)
    axes.grid(alpha=0.3)
    figure.tight_layout()
    save_figure(figure, png_path, dpi=100)


def plot_curve(csv_path: Path, png_path: Path) -> None:
    """Median held-out dark-hole contrast against interactions (paper's training figure)."""
    rows = _eval_rows(csv_path)
    x = [int(row["interactions"]) for row in rows]
    steps = [key for key in rows[0] if key.startswith("median_c")][1:]
    figure, axes = pyplot().subplots(figsize=(5, 3.4))
    for key in steps:
        axes.semilogy(x, [float(row[key]) for row in rows], marker=".", label=f"step {key[len('median_c'):]}")
    _save_contrast_figure(figure, axes, "environment interactions (labels + SAC)", png_path)


# The paper's training figure, read at its ends: about 1e-4 before training, 1e-9 by 3e5.
PAPER_POINTS = ((0, 1e-4), (300_000, 1e-9))


def plot_paper_comparison(curves: Sequence[tuple[str, Path]], png_path: Path) -> None:
    """Held-out median contrast after the last step against interactions, one line per
    ``(label, eval.csv)`` of ``curves`` (the first dashed: the run before the fix), and the
    paper's end points."""
    figure, axes = pyplot().subplots(figsize=(5.6, 3.6))
    styles = itertools.chain(["s--"], itertools.cycle(["o-", "^-", "v-", "d-"]))
    for (label, path), style in zip(curves, styles, strict=False):  # styles never run out
        rows = _eval_rows(path)
        last = [key for key in rows[0] if key.startswith("median_c")][-1]
        axes.semilogy([int(row["interactions"]) for row in rows], [float(row[last]) for row in rows], style,
                      markersize=3, label=f"{label}, step {last[len('median_c'):]}")
    axes.semilogy(*zip(*PAPER_POINTS, strict=True), "k*", markersize=10, label="paper (its curve's ends)")
    _save_contrast_figure(figure, axes, "environment interactions", png_path)
