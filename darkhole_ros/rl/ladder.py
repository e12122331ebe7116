"""The learning ladder (issue 19): where plain SAC's precision is lost, rung by rung (``darkhole-ladder``).

The paper's formulation (``rl.formulation: plain``, increment = ``rl.stroke`` x action,
compact observation) learnt from the reward alone, on three rungs of rising difficulty:

- ``a``: one fixed aberration (``rl.aberration_seed``), one step: nothing to generalise;
- ``b``: a new aberration every episode, one step: the map from the observed EFC increment
  to the action;
- ``c``: five steps, the task.

Each rung is trained with each critic (``contrast``: :class:`~darkhole_ros.rl.critic.ContrastPolicy`;
``mlp``: SB3's ``MlpPolicy`` critic), both with the same linear actor, as a ``darkhole-train``
run of its own (``<out>/<rung>_<critic>/``, resumable: the same command goes on where it
stopped). Its ``sac.yaml``, ``rl.yaml`` and ``wfsc.yaml`` are the base files with the rung's
changes (the episode length is ``wfsc.steps``).

Then, on the held-out episodes of the deterministic policy, every state it acts in is
examined (:func:`diagnose`). With the compact observation the policy sees the field only
through the EFC increment ``p`` (in action units), so the best it can do is the identity
``a = p``: the actor's map is fitted as ``a ~ g p`` in the dark hole (through the model
Jacobian ``G``: gain ``g = <G a, G p> / |G p|^2`` and relative error ``|G (a - p)| / |G p|``,
which weight each direction by what the camera sees of it), with its error
``stroke * rms(a - p)`` over the actuators in nm beside it. On the states the policy
reaches, its one-step contrast is compared with PWP+EFC's from the same state, and so is that
of the critic's own best action (``argmax_a min(Q1, Q2)`` by projected gradient ascent from
the actor's action): a critic whose best action is good but an actor that does not follow
it, or the reverse, shows here. Whether the critic is trained at all is its rank correlation
with the true one-step reward over actions near the actor's (:func:`critic_rank_correlation`).
On rung ``a`` the ideal action is known: EFC on the true field (perfect estimation). The TD
loss is SB3's ``train/critic_loss`` over the last tenth of the run; the exploration width is
the actor's pre-tanh standard deviation at those states, in nm (``stroke`` x action units:
with ``rl.action_basis: field``, nm along the strongest field direction). Actions are
compared as the increments they make (``T a`` in the field basis), so the map's figures mean
the same in either basis.

Whatever the critic, SAC squashes the actor's output with tanh, so a linear actor can only
approach the identity: :func:`squashing_ceiling` measures that ceiling (the action
``tanh(p)``) for several strokes per action unit, without training. ``--stroke`` trains the
ladder at another stroke (the exploration keeps its width in metres), ``--action-basis`` in
another action basis; ``--diagnose RUN_DIR --at N ...`` trains nothing and measures the
given checkpoints of any plain, compact run (:func:`checkpoint_table`); with ``--polish RATE``
it trains one checkpoint further on its own replay buffer at that constant rate, with no new
interaction, and reports the held-out medians as it goes (:func:`polish`).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import config_from_dict
from darkhole_ros.outputs import (
    FIGURE_SUFFIXES,
    check_output_dir,
    check_output_file,
    pyplot,
    save_figure,
    write_text,
)
from darkhole_ros.wfsc import WfscConfig, dark_hole_jacobian, load_wfsc_config, wfsc_config_from_dict
from darkhole_ros.wfsc.estimation import PerfectEstimator
from darkhole_ros.wfsc.loop import within_stroke

from . import pipeline
from .config import (
    ACTION_BASES,
    ENV_ID,
    RLConfig,
    SacConfig,
    load_rl_config,
    load_sac_config,
    rl_config_from_dict,
    sac_config_from_dict,
)
from .diagnostics import increment_episode, real_jacobian
from .env import DarkHoleEnv, reward
from .observation import action_from_increment, increment_from_action
from .policy import actor_action
from .training import FineTuneSAC, checkpoint_path, latest_checkpoint, policy_contrasts, replay_buffer_path

__all__ = ["CEILING_STROKES", "CRITICS", "RUNGS", "Rung", "critic_rank_correlation", "diagnose", "ladder",
           "ladder_main", "ladder_table", "polish", "polish_table", "rung_configs", "squashing_ceiling"]


@dataclasses.dataclass(frozen=True)
class Rung:
    """One rung of the ladder.

    Attributes
    ----------
    name : str
    description : str
    steps : int
        Correction steps per episode (the run's ``wfsc.steps``).
    aberration_seed : int
        -1: a new aberration each episode; else the one aberration of every episode.
    timesteps : int
        SAC interactions (the issue: each rung <= 15 min of one core).
    eval_freq : int
        Interactions between held-out evaluations (and checkpoints).
    eval_seeds : int
        Held-out episodes per evaluation (1 on a fixed aberration: they would all be the same).
    """

    name: str
    description: str
    steps: int
    aberration_seed: int
    timesteps: int
    eval_freq: int
    eval_seeds: int


RUNGS: dict[str, Rung] = {
    "a": Rung("a", "one fixed aberration (seed 7), one step", 1, 7, 15_000, 2_500, 1),
    "b": Rung("b", "random aberrations, one step", 1, -1, 40_000, 5_000, 20),
    "c": Rung("c", "random aberrations, five steps (the task)", 5, -1, 40_000, 10_000, 20),
}
# critic -> (SB3 policy, critic hidden layers); the actor stays the base file's (linear)
CRITICS: dict[str, tuple[str, list[int]]] = {"contrast": ("ContrastPolicy", [64, 64]),
                                             "mlp": ("MlpPolicy", [256, 256])}
_GRADIENT_ASCENT_STEPS = 300
# the ascent's first and last Adam step, in units of the EFC increment's size in action units
_GRADIENT_ASCENT_RATES = (0.1, 1e-3)
RANK_FRACTION = 0.3  # nearby actions: this fraction of the EFC increment's size away from the actor's
RANK_ACTIONS = 32


def rung_configs(rung: Rung, critic: str, wfsc: WfscConfig, rl: RLConfig, sac: SacConfig,
                 timesteps: int | None = None, stroke: float | None = None,
                 hyperparams: dict[str, Any] | None = None,
                 action_basis: str | None = None) -> tuple[WfscConfig, RLConfig, SacConfig]:
    """The base configurations with the rung's and the critic's changes.

    The rung sets the episode length (``wfsc.steps``), the plain formulation with the compact
    observation and its aberration seed; the critic, the SAC policy and its hidden layers.

    The replay buffer holds the rung's default run (``buffer_size`` = :attr:`Rung.timesteps`),
    so a checkpoint's buffer is no larger than that run, and ``timesteps`` (a shorter or
    longer run, or a resumed run extended) leaves it unchanged. ``stroke`` [m per action unit] replaces
    ``rl.stroke``, and the initial exploration width (``training.exploration_log_std``, in
    action units) follows it so that it stays the same in metres. ``hyperparams`` (dotted
    keys of the SAC file, ``gradient_steps`` or ``training.exploration_log_std``) are applied
    last, as rl-baselines3-zoo's ``--hyperparams``. A rung steps one env (``training.n_envs``
    1, as its tables were measured), so ``gradient_steps`` is its updates per interaction.
    ``action_basis`` replaces ``rl.action_basis``.
    """
    policy, hidden = CRITICS[critic]
    timesteps = rung.timesteps if timesteps is None else timesteps
    data = sac.to_dict()
    if stroke is not None:
        data["training"]["exploration_log_std"] -= math.log(stroke / rl.stroke)
        rl = rl.replace(stroke=stroke)
    basis = {} if action_basis is None else {"action_basis": action_basis}
    rl = rl.replace(formulation="plain", observation="compact", aberration_seed=rung.aberration_seed, **basis)
    data.update(n_timesteps=timesteps, policy=policy, buffer_size=rung.timesteps)
    data["policy_kwargs"] = {**data.get("policy_kwargs", {}),
                             "net_arch": {**data.get("policy_kwargs", {}).get("net_arch", {"pi": []}),
                                          "qf": list(hidden)}}
    data["training"].update(eval_freq=rung.eval_freq, checkpoint_freq=rung.eval_freq,
                            eval_seeds=rung.eval_seeds, save_replay_buffer=True, n_envs=1)
    for key, value in (hyperparams or {}).items():
        *sections, name = key.split(".")
        target = data
        for section in sections:
            target = target.setdefault(section, {})
        target[name] = value
    return wfsc.replace(steps=rung.steps), rl, sac_config_from_dict(data)


def _write_configs(run_dir: Path, wfsc: WfscConfig, rl: RLConfig, sac: SacConfig) -> tuple[Path, Path, Path]:
    """The rung's files, beside its run folder (``<out>/configs/``: a run set aside by
    :func:`~darkhole_ros.rl.pipeline.resolve_run` takes its folder's files with it)."""
    folder = run_dir.parent / "configs"
    folder.mkdir(parents=True, exist_ok=True)
    wfsc_path, rl_path, sac_path = (folder / f"{run_dir.name}_{name}.yaml" for name in ("wfsc", "rl", "sac"))
    for path, name, config in ((wfsc_path, "wfsc", wfsc), (rl_path, "rl", rl)):
        path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {name: section_to_dict(config)}}}))
    sac_path.write_text(yaml.safe_dump({ENV_ID: sac.to_dict()}, sort_keys=False))
    return wfsc_path, rl_path, sac_path


def train_rung(run_dir: Path, wfsc: WfscConfig, rl: RLConfig, sac: SacConfig, seed: int, threads: int) -> SAC:
    """Train (or resume) one rung's run as ``darkhole-train`` would; returns its newest
    checkpoint, so a finished run measured again is measured on the same model. (When the run's
    length is a multiple of its evaluation period, that is the model of its last ``eval.csv``
    row; the model in memory after SB3's last update is one update further.)"""
    wfsc_path, rl_path, sac_path = _write_configs(run_dir, wfsc, rl, sac)
    args = pipeline.parse_args(["--run-dir", str(run_dir), "--wfsc-config", str(wfsc_path), "--rl-config",
                                str(rl_path), "--sac-config", str(sac_path), "--timesteps",
                                str(sac.sac["n_timesteps"]), "--seed", str(seed), "--threads", str(threads),
                                "--no-progress"])
    pipeline.train_sac(pipeline.resolve_run(args), run_dir, progress=False)
    checkpoint, _ = latest_checkpoint(run_dir)
    return SAC.load(checkpoint, device="cpu")


def critic_best_action(model: SAC, obs: np.ndarray, start: np.ndarray, scale: float) -> np.ndarray:
    """``argmax_a min(Q1, Q2)(obs, a)`` over ``[-1, 1]^n``: projected Adam ascent from ``start``.

    Adam moves each entry by about its rate per step whatever the gradient, so a fixed rate
    resolves nothing finer than itself, while the correction spans 1e-4 to 0.3 action units
    over an episode: the rate falls geometrically from 0.1 to 0.001 times ``scale`` (the EFC
    increment's rms in action units, :func:`_efc_action_size`).
    """
    critic = model.critic
    obs_t = torch.as_tensor(np.asarray(obs, np.float32)[None])
    action = torch.tensor(np.asarray(start, np.float32)[None], requires_grad=True)
    first, last = _GRADIENT_ASCENT_RATES
    optimizer = torch.optim.Adam([action], lr=first * scale)
    decay = torch.optim.lr_scheduler.ExponentialLR(optimizer, (last / first) ** (1 / _GRADIENT_ASCENT_STEPS))
    for _ in range(_GRADIENT_ASCENT_STEPS):
        value = torch.min(torch.cat(critic(obs_t, action), dim=1))
        optimizer.zero_grad()
        (-value).backward()
        optimizer.step()
        decay.step()
        with torch.no_grad():
            action.clamp_(-1.0, 1.0)
    return action.detach()[0].numpy().astype(np.float64)


def critic_rank_correlation(model: SAC, env: DarkHoleEnv, obs: np.ndarray, action: np.ndarray,
                            rng: np.random.Generator, fraction: float = RANK_FRACTION,
                            count: int = RANK_ACTIONS) -> float:
    """Spearman rank correlation of the critic's ``min(Q1, Q2)`` with the true one-step reward
    over ``count`` actions near ``action`` at the env's current state (issue 19's "trained
    critic": does it order the actions around its actor as the bench does?).

    The nearby actions are ``action + fraction s z``, ``z ~ N(0, 1)`` per action entry and
    ``s`` the rms of the EFC increment in the env's action axes (:func:`_efc_action_size`),
    clipped to the action box: the same spread relative to the correction in every
    formulation and basis. The reward is the paper's, of the noiseless contrast one increment
    away (the env's state is unchanged).
    """
    scale = fraction * _efc_action_size(env)
    actions = np.clip(action + scale * rng.standard_normal((count, action.size)), -1.0, 1.0)
    obs_t = torch.as_tensor(np.repeat(np.asarray(obs, np.float32)[None], count, axis=0))
    with torch.no_grad():
        values = torch.min(torch.cat(model.critic(obs_t, torch.as_tensor(actions, dtype=torch.float32)),
                                     dim=1), dim=1).values.numpy()
    rewards = np.array([reward(env.contrast, _one_step(env, _increment(env, a))) for a in actions])
    return _spearman(values, rewards)


def _efc_action_size(env: DarkHoleEnv) -> float:
    """The rms of the EFC increment in the env's action axes: the action that makes it minus
    the action that makes no increment (in every formulation and basis)."""
    efc, config = env.efc_increment, env.rl_config
    span = (action_from_increment(efc, efc, config, env.basis, clip=False)
            - action_from_increment(np.zeros_like(efc), efc, config, env.basis, clip=False))
    return float(np.sqrt(np.mean(np.square(span))))


def _spearman(first: np.ndarray, second: np.ndarray) -> float:
    """Spearman's rank correlation (no ties: continuous values); 0 when either is constant."""
    ranks = [np.argsort(np.argsort(values)).astype(np.float64) for values in (first, second)]
    if np.ptp(first) == 0 or np.ptp(second) == 0:
        return 0.0
    return float(np.corrcoef(*ranks)[0, 1])


def _exploration_std(model: SAC, obs: np.ndarray) -> float:
    """Median over actuators of the actor's pre-tanh standard deviation [action units]."""
    with torch.no_grad():
        _, log_std, _ = model.actor.get_action_dist_params(torch.as_tensor(np.asarray(obs, np.float32)[None]))
    return float(np.median(np.exp(log_std.numpy())))


def _one_step(env: DarkHoleEnv, increment: np.ndarray) -> float:
    """Noiseless contrast one increment away from the env's current state (the bench is unchanged)."""
    return env.bench.noiseless_contrast(within_stroke(env.bench, env.command + increment))


def _state_row(model: SAC, env: DarkHoleEnv, obs: np.ndarray, step: int,
               fixed_aberration: bool, rng: np.random.Generator) -> dict[str, Any]:
    """What :func:`diagnose` records at one state (step index ``step``), before the policy acts;
    actions as the increments they make, in ``rl.stroke`` units (the EFC increment's too)."""
    stroke = env.rl_config.stroke
    action = actor_action(model, obs)
    best = critic_best_action(model, obs, action, _efc_action_size(env))
    row = {"step": step, "efc_increment": env.efc_increment / stroke,
           "action": _increment(env, action) / stroke, "critic_action": _increment(env, best) / stroke,
           "efc": _one_step(env, env.efc_increment), "critic": _one_step(env, _increment(env, best)),
           "std": _exploration_std(model, obs),
           "critic_rank": critic_rank_correlation(model, env, obs, action, rng)}
    if fixed_aberration:  # the ideal action: EFC on the true field
        ideal = env.efc.increment(PerfectEstimator(env.bench).estimate(env.command), env.command, step)
        row.update(ideal_action=ideal / stroke, ideal=_one_step(env, ideal))
    return row


def _increment(env: DarkHoleEnv, action: np.ndarray) -> np.ndarray:
    """The DM increment [m] of an action at the env's current state."""
    return increment_from_action(action, env.efc_increment, env.rl_config, env.basis)


def _efc(env: DarkHoleEnv, obs: np.ndarray, step: int) -> np.ndarray:
    return env.efc_increment


def _squashed_identity(env: DarkHoleEnv, obs: np.ndarray, step: int) -> np.ndarray:
    efc, config = env.efc_increment, env.rl_config
    identity = action_from_increment(efc, efc, config, env.basis, clip=False)
    return _increment(env, np.tanh(identity))


def _states(model: SAC, env: DarkHoleEnv,
            seeds: Sequence[int]) -> tuple[list[dict[str, Any]], np.ndarray, np.ndarray]:
    """Every state of the deterministic policy's held-out episodes (:func:`_state_row` plus the
    contrast the policy's action reached), and the noiseless contrast per step of the policy's and
    of PWP+EFC's episodes, ``(len(seeds), steps + 1)`` each."""
    fixed, stroke = env.rl_config.aberration_seed >= 0, env.rl_config.stroke
    rows: list[dict[str, Any]] = []
    rng = np.random.default_rng(0)

    def policy(env: DarkHoleEnv, obs: np.ndarray, step: int) -> np.ndarray:
        rows.append(_state_row(model, env, obs, step, fixed, rng))
        return stroke * rows[-1]["action"]

    policy_episodes, efc_episodes = [], []
    for seed in seeds:
        first = len(rows)
        policy_episodes.append(increment_episode(env, seed, policy))
        for row, contrast in zip(rows[first:], policy_episodes[-1][1:], strict=False):
            row["policy"] = contrast
        efc_episodes.append(increment_episode(env, seed, _efc))
    return rows, np.array(policy_episodes), np.array(efc_episodes)


def _row_rms(vectors: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(vectors), axis=1))


def _field_errors(jacobian: np.ndarray, actions: np.ndarray, increments: np.ndarray) -> tuple[float, float]:
    """The map seen in the dark hole: the gain ``<G a, G p> / <G p, G p>`` (all states pooled)
    and the median relative field error ``|G (a - p)| / |G p|``, with ``G`` the model's
    dark-hole Jacobian (real and imaginary parts stacked). Unlike an rms over actuators, this
    weights each direction by how much the dark hole sees it: EFC's increment also moves
    actuators the dark hole barely sees, and an error there costs no contrast."""
    seen_actions, seen_increments = actions @ jacobian.T, increments @ jacobian.T
    gain = float(np.sum(seen_actions * seen_increments) / np.sum(seen_increments * seen_increments))
    error = np.linalg.norm(seen_actions - seen_increments, axis=1) / np.linalg.norm(seen_increments, axis=1)
    return gain, float(np.median(error))


def _step_summary(rows: list[dict[str, Any]], stroke: float, jacobian: np.ndarray) -> dict[str, float]:
    """Medians over the states of one step index (the module docstring's quantities)."""
    increments = np.array([r["efc_increment"] for r in rows])
    actions = np.array([r["action"] for r in rows])
    critic = np.array([r["critic_action"] for r in rows])
    nm = 1e9 * stroke
    gain, field_error = _field_errors(jacobian, actions, increments)
    summary = {
        "policy_over_efc": float(np.median([r["policy"] / r["efc"] for r in rows])),
        "critic_over_efc": float(np.median([r["critic"] / r["efc"] for r in rows])),
        "gain": gain,
        "actor_field_error": field_error,
        "critic_field_error": _field_errors(jacobian, critic, increments)[1],
        "actor_error_nm": nm * float(np.median(_row_rms(actions - increments))),
        "critic_error_nm": nm * float(np.median(_row_rms(critic - increments))),
        "exploration_nm": nm * float(np.median([r["std"] for r in rows])),
        "efc_increment_nm": nm * float(np.median(_row_rms(increments))),
        "critic_rank": float(np.median([r["critic_rank"] for r in rows])),
    }
    if "ideal" in rows[0]:
        ideal = np.array([r["ideal_action"] for r in rows])
        summary["actor_ideal_error_nm"] = nm * float(np.median(_row_rms(actions - ideal)))
        summary["actor_ideal_field_error"] = _field_errors(jacobian, actions, ideal)[1]
        summary["ideal_over_efc"] = float(np.median([r["ideal"] / r["efc"] for r in rows]))
    return summary


def _td_loss(run_dir: Path) -> float:
    """Median of SB3's logged ``train/critic_loss`` over the last tenth of the run's interactions."""
    points = []
    for path in sorted((run_dir / "logs").glob("*/progress.csv")):
        with path.open() as handle:
            for row in csv.DictReader(handle):
                if row.get("train/critic_loss"):
                    points.append((float(row["time/total_timesteps"]), float(row["train/critic_loss"])))
    if not points:
        return math.nan
    end = max(t for t, _ in points)
    return float(np.median([loss for t, loss in points if t >= 0.9 * end]))


def _held_out(run: dict[str, Any]) -> tuple[DarkHoleEnv, list[int]]:
    """A run record's environment and its held-out evaluation seeds."""
    env = DarkHoleEnv(config_from_dict(run["bench"]), wfsc_config_from_dict(run["wfsc"]),
                      rl_config_from_dict(run["rl"]))
    return env, list(range(sac_config_from_dict(run["sac"]).training.eval_seeds))


def diagnose(model: SAC, run: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """The ladder's measurements of one trained rung (module docstring), on its held-out seeds.

    Returns
    -------
    dict
        ``interactions``, ``wall_s``, ``rate`` (interactions/s), ``policy`` and ``efc``
        (median noiseless contrast per step of the policy's and PWP+EFC's held-out episodes),
        ``td_loss`` and ``steps``: per step index, :func:`_step_summary`.
    """
    env, seeds = _held_out(run)
    rows, policy, efc = _states(model, env, seeds)
    jacobian = real_jacobian(dark_hole_jacobian(env.efc.model))
    record = run["record"]
    return {"interactions": record["sac_interactions"], "wall_s": record["sac_wall_s"],
            "rate": record["sac_interactions"] / max(record["sac_wall_s"], 1e-9),
            "policy": np.median(policy, axis=0).tolist(), "efc": np.median(efc, axis=0).tolist(),
            "td_loss": _td_loss(run_dir),
            "steps": {step: _step_summary([r for r in rows if r["step"] == step], env.rl_config.stroke,
                                          jacobian)
                      for step in sorted({r["step"] for r in rows})}}


CEILING_STROKES = (3e-8, 6e-8, 1e-7, 2e-7, 5e-7)


def squashing_ceiling(run: dict[str, Any],
                      strokes: Sequence[float] = CEILING_STROKES) -> list[dict[str, Any]]:
    """What a perfect linear actor can reach through SAC's tanh: the action ``tanh(p)`` for the
    observed EFC increment ``p`` (the identity before the squashing) at each ``rl.stroke``.

    An EFC-increment entry of ``p`` action units comes out as ``tanh(p)``, short by about ``p^3 / 3``:
    the larger the entries in action units (the smaller the stroke per unit), the further
    from EFC's step. No training; the run's bench, wfsc, RL configuration and held-out seeds.

    Returns
    -------
    list of dict
        Per stroke: ``stroke``, ``first_step_over_efc`` (median over seeds of the first step's
        contrast / PWP+EFC's), ``final`` and ``efc_final`` (median final contrasts).
    """
    bench, wfsc = config_from_dict(run["bench"]), wfsc_config_from_dict(run["wfsc"])
    seeds = range(sac_config_from_dict(run["sac"]).training.eval_seeds)
    rows = []
    for stroke in strokes:
        env = DarkHoleEnv(bench, wfsc, rl_config_from_dict(run["rl"]).replace(stroke=stroke))
        identity = np.array([increment_episode(env, seed, _squashed_identity) for seed in seeds])
        efc = np.array([increment_episode(env, seed, _efc) for seed in seeds])
        rows.append({"stroke": stroke, "first_step_over_efc": float(np.median(identity[:, 1] / efc[:, 1])),
                     "final": float(np.median(identity[:, -1])), "efc_final": float(np.median(efc[:, -1]))})
    return rows


def _cells(result: dict[str, Any], rung: Rung, critic: str) -> list[str]:
    first = result["steps"][0]
    final, efc = result["policy"][-1], result["efc"][-1]
    ideal = (f"{first['actor_ideal_error_nm']:.2g} ({first['actor_ideal_field_error']:.2g})"
             if "actor_ideal_error_nm" in first else "-")
    return [rung.name, critic, f"{result['interactions']:.0f}", f"{result['wall_s']:.0f}",
            f"{result['rate']:.0f}", f"{final:.2g} / {efc:.2g}", f"{final / efc:.3g}",
            f"{first['policy_over_efc']:.3g}", f"{first['gain']:.3f}",
            f"{first['actor_field_error']:.2g} ({first['actor_error_nm']:.2g} nm)", ideal,
            f"{first['critic_field_error']:.2g} ({first['critic_error_nm']:.2g} nm)",
            f"{first['critic_over_efc']:.3g}", f"{result['td_loss']:.3g}", f"{first['exploration_nm']:.2g}"]


_HEADER = ("rung", "critic", "interactions", "wall [s]", "interactions/s",
           "final median: policy / PWP+EFC", "ratio", "first step on the policy's states: policy / PWP+EFC",
           "actor gain g in the dark hole (1: the identity)",
           "actor error in the dark hole, relative (rms over actuators)",
           "actor vs perfect-estimation EFC [nm rms] (in the dark hole)",
           "critic's best action: error in the dark hole (nm rms)",
           "critic's best action: contrast / PWP+EFC", "TD loss (last tenth)", "exploration [nm]")
_STEP_HEADER = ("rung", "critic", "step", "policy / PWP+EFC (same states)", "gain g",
                "actor error in the dark hole", "EFC increment [nm rms]",
                "critic's best action: error in the dark hole, contrast / PWP+EFC", "exploration [nm]",
                "critic's rank correlation with the one-step reward (nearby actions)")


def _step_cells(summary: dict[str, float]) -> list[str]:
    """The per-step table's cells after its labels (:data:`_STEP_HEADER` from its fourth column)."""
    return [f"{summary['policy_over_efc']:.3g}", f"{summary['gain']:.3f}",
            f"{summary['actor_field_error']:.2g}", f"{summary['efc_increment_nm']:.2g}",
            f"{summary['critic_field_error']:.2g}, {summary['critic_over_efc']:.3g}",
            f"{summary['exploration_nm']:.2g}", f"{summary['critic_rank']:.2f}"]


def checkpoint_table(run_dir: Path, interactions: Sequence[int], command: str) -> str:
    """The ladder's per-step measurements (:func:`diagnose`) of a run's checkpoints, any run
    made by ``darkhole-train`` or the ladder with the compact plain formulation: where its map
    and its critic stood at each of ``interactions``.

    Raises
    ------
    ValueError
        When the run is not plain and compact, or has no checkpoint at one of ``interactions``.
    """
    run = pipeline.read_run(run_dir)
    rl = rl_config_from_dict(run["rl"])
    if (rl.formulation, rl.observation) != ("plain", "compact"):
        raise ValueError(f"--diagnose: {run_dir} is a {rl.formulation} run with the {rl.observation} "
                         "observation; the ladder's measurements need plain and compact")
    rows = []
    for count in interactions:
        path = checkpoint_path(run_dir, count)
        if not path.is_file():
            raise ValueError(f"--at: {run_dir} has no checkpoint after {count} interactions ({path.name})")
        result = diagnose(SAC.load(path, device="cpu"), run, run_dir)
        medians = " / ".join(f"{value:.2g}" for value in result["policy"][1:])
        rows += [[str(count), str(step + 1), *_step_cells(summary), medians if step == 0 else ""]
                 for step, summary in result["steps"].items()]
    header = ("interactions", *_STEP_HEADER[2:], "median per step")
    return "\n".join([f"# Checkpoints of `{run_dir}`", "",
                      f"Made by `{command}` (`darkhole_ros/rl/ladder.py`, `checkpoint_table`): the "
                      "ladder's per-step measurements on the run's held-out seeds.", "",
                      *_markdown(header, rows), ""])


def polish(run_dir: Path, interactions: int, learning_rate: float, updates: int,
           batch_size: int | None = None, reports: int = 4) -> list[dict[str, Any]]:
    """More gradient updates on a checkpoint's own replay buffer at a constant learning rate,
    with no new interaction: how much of the policy's error is the optimiser's noise at the
    run's rate, and how much stays with the data it has (nothing is written to the run).

    Parameters
    ----------
    run_dir : Path
        A ``darkhole-train`` run whose checkpoint after ``interactions`` was saved with its
        replay buffer (``training.save_replay_buffer``).
    learning_rate : float
        Of the critics, held constant (the actor's: times the run's
        ``training.actor_learning_rate_factor``).
    updates : int
        SAC gradient updates in all, in ``reports`` equal parts (at most ``updates``; the last
        takes the remainder).
    batch_size : int, optional
        Default: the run's.

    Returns
    -------
    list of dict
        ``updates`` (0 first: the checkpoint itself), ``policy`` and ``efc``: median
        noiseless contrast per step over the run's held-out seeds, of the deterministic
        policy and of PWP+EFC.

    Raises
    ------
    ValueError
        When the checkpoint or its replay buffer is missing.
    """
    path, buffer = checkpoint_path(run_dir, interactions), replay_buffer_path(run_dir, interactions)
    if not path.is_file():
        raise ValueError(f"--at: {run_dir} has no checkpoint after {interactions} interactions ({path.name})")
    if not buffer.is_file():
        raise ValueError(f"--polish: {path.name} was saved without its replay buffer "
                         "(training.save_replay_buffer: false)")
    run = pipeline.read_run(run_dir)
    sac = sac_config_from_dict(run["sac"])
    env, seeds = _held_out(run)
    model = FineTuneSAC.load(path, device="cpu")
    model.apply_training(sac.training)
    model.load_replay_buffer(buffer)
    model.set_logger(configure(None, []))
    model.lr_schedule = lambda _: learning_rate
    efc = np.median([increment_episode(env, seed, _efc) for seed in seeds], axis=0).tolist()
    rows, done, reports = [], 0, max(1, min(reports, updates))
    for part in range(reports + 1):
        if part:
            count = updates // reports if part < reports else updates - done
            model.train(gradient_steps=count, batch_size=batch_size or sac.sac["batch_size"])
            done += count
        rows.append({"updates": done, "efc": efc,
                     "policy": np.median(policy_contrasts(model, env, seeds), axis=0).tolist()})
    return rows


def polish_table(rows: list[dict[str, Any]], command: str) -> str:
    """:func:`polish`'s rows as Markdown: the median per step and its ratio to PWP+EFC's."""
    steps = len(rows[0]["policy"]) - 1
    header = ("updates", *(f"step {k}" for k in range(1, steps + 1)),
              *(f"step {k} / PWP+EFC" for k in range(1, steps + 1)))
    cells = [[str(row["updates"]), *(f"{c:.2g}" for c in row["policy"][1:]),
              *(f"{c / e:.3g}" for c, e in zip(row["policy"][1:], row["efc"][1:], strict=True))]
             for row in rows]
    efc = " / ".join(f"{e:.2g}" for e in rows[0]["efc"][1:])
    return "\n".join([f"Made by `{command}` (`darkhole_ros/rl/ladder.py`, `polish`): held-out median "
                      f"contrast per step after more updates on the checkpoint's replay buffer (PWP+EFC: "
                      f"{efc}).", "", *_markdown(header, cells), ""])


def _markdown(header: Sequence[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in rows)]


_CEILING_HEADER = ("rung", "stroke [nm per action unit]", "first step: tanh(identity) / PWP+EFC",
                   "final median: tanh(identity) / PWP+EFC")


def ladder_table(results: dict[tuple[str, str], dict[str, Any]], command: str,
                 ceilings: dict[str, list[dict[str, Any]]]) -> str:
    """The ladder's Markdown tables: one row per rung and critic, per step, and
    :func:`squashing_ceiling` per rung."""
    ceiling_rows = [[rung, f"{1e9 * row['stroke']:.0f}", f"{row['first_step_over_efc']:.3g}",
                     f"{row['final']:.2g} / {row['efc_final']:.2g}"]
                    for rung, rows in ceilings.items() for row in rows]
    rows, step_rows = [], []
    for (rung, critic), result in results.items():
        rows.append(_cells(result, RUNGS[rung], critic))
        step_rows += [[rung, critic, str(step + 1), *_step_cells(summary)]
                      for step, summary in result["steps"].items()]
    rungs = "; ".join(f"({r.name}) {r.description}" for r in RUNGS.values())
    lines = ["# The learning ladder (issue 19, target 1)", "",
             f"Made by `{command}` (`darkhole_ros/rl/ladder.py`). Rungs: {rungs}. The paper's plain "
             "formulation from the reward alone, the linear actor of `config/sac_plain.yaml`; held-out "
             "seeds, deterministic policy, noiseless contrast. A ratio is policy / PWP+EFC (1: as good).", "",
             *_markdown(_HEADER, rows), "", "Per step (the state the policy acts in):", "",
             *_markdown(_STEP_HEADER, step_rows), "",
             "The squashing's ceiling: the best a linear actor can do through SAC's tanh, the "
             "identity on the EFC increment squashed (`squashing_ceiling`, no training), against the "
             "stroke per action unit:", "", *_markdown(_CEILING_HEADER, ceiling_rows), ""]
    return "\n".join(lines)


def plot_ladder(run_dirs: dict[tuple[str, str], Path], results: dict[tuple[str, str], dict[str, Any]],
                path: Path) -> None:
    """Held-out median final contrast against interactions, one panel per rung, PWP+EFC dashed."""
    plt = pyplot()
    rungs = list(dict.fromkeys(rung for rung, _ in run_dirs))
    figure, axes = plt.subplots(1, len(rungs), figsize=(4.2 * len(rungs), 3.6), squeeze=False)
    for axis, rung in zip(axes[0], rungs, strict=True):
        for (name, critic), run_dir in run_dirs.items():
            if name != rung:
                continue
            with (run_dir / "eval.csv").open() as handle:
                table = list(csv.DictReader(handle))
            final = f"median_c{RUNGS[rung].steps}"
            line, = axis.semilogy([float(r["sac_interactions"]) for r in table],
                                  [float(r[final]) for r in table], marker="o", label=f"SAC, {critic} critic")
            axis.axhline(results[(rung, critic)]["efc"][-1], color="k", linestyle="--", linewidth=1)
        axis.set_title(f"({rung}) {RUNGS[rung].description}", fontsize=9)
        axis.set_xlabel("SAC interactions")
        axis.legend(fontsize=8, title="dashed: PWP+EFC", title_fontsize=8)
    axes[0][0].set_ylabel("held-out median final contrast")
    figure.tight_layout()
    save_figure(figure, path, dpi=120)


def _timesteps(values: Sequence[str]) -> dict[str, int]:
    """``rung=N`` pairs of ``--timesteps`` (ValueError naming a bad one)."""
    result = {}
    for value in values:
        rung, _, count = value.partition("=")
        if rung not in RUNGS or not count.isdigit() or int(count) < 1:
            raise ValueError(f"--timesteps: expected RUNG=N with RUNG in {sorted(RUNGS)} and N >= 1, "
                             f"got {value!r}")
        result[rung] = int(count)
    return result


def _hyperparams(values: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs of ``--hyperparams``, each value read as YAML (ValueError naming a bad one)."""
    result = {}
    for value in values:
        key, separator, text = value.partition("=")
        if not separator or not key:
            raise ValueError(f"--hyperparams: expected KEY=VALUE, got {value!r}")
        try:
            result[key] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ValueError(f"--hyperparams: {key}: {text!r} is not a YAML value") from None
    return result


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """``darkhole-ladder``'s command line, checked (one line, status 2)."""
    parser = OneLineParser(prog="darkhole-ladder", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/ladder"),
                        help="one run folder per rung and critic")
    parser.add_argument("--rungs", nargs="+", choices=sorted(RUNGS), default=sorted(RUNGS))
    parser.add_argument("--critics", nargs="+", choices=sorted(CRITICS), default=sorted(CRITICS))
    parser.add_argument("--timesteps", nargs="+", default=[], metavar="RUNG=N",
                        help="interactions of a rung (default: " +
                             ", ".join(f"{r.name}={r.timesteps}" for r in RUNGS.values()) + ")")
    parser.add_argument("--rl-config", type=Path, help="base RL file (default: the shipped config/rl.yaml)")
    parser.add_argument("--sac-config", type=Path, default=Path("config/sac_plain.yaml"),
                        help="base SAC file (default: config/sac_plain.yaml)")
    parser.add_argument("--table", type=Path, help="write the Markdown table here (after each run)")
    parser.add_argument("--plot", type=Path, help="write the curves here (after each run)")
    parser.add_argument("--stroke", type=float, help="rl.stroke [m per action unit] (default: the base "
                        "file's); the initial exploration keeps its width in metres")
    parser.add_argument("--action-basis", choices=ACTION_BASES,
                        help="rl.action_basis of every rung (default: the base file's)")
    parser.add_argument("--hyperparams", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override SAC settings of every rung (YAML values; dotted keys reach "
                             "training.* and policy_kwargs.*), as rl-baselines3-zoo's --hyperparams")
    parser.add_argument("--seed", type=int, default=0, help="seed of the training episodes")
    parser.add_argument("--diagnose", type=Path, metavar="RUN_DIR",
                        help="train nothing: measure this run's checkpoints (--at) into --table")
    parser.add_argument("--at", type=int, nargs="+", default=[], metavar="N",
                        help="with --diagnose: the checkpoints' interactions")
    parser.add_argument("--polish", type=float, metavar="RATE",
                        help="with --diagnose and one --at: more updates on that checkpoint's replay "
                             "buffer at this constant learning rate, no new interaction (polish)")
    parser.add_argument("--polish-updates", type=int, default=20_000, metavar="N",
                        help="with --polish: gradient updates in all")
    parser.add_argument("--polish-batch", type=int, metavar="N", help="with --polish: batch size "
                        "(default: the run's)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    try:
        args.timesteps = _timesteps(args.timesteps)
        args.hyperparams = _hyperparams(args.hyperparams)
        check_output_dir(args.out, "--out")
        check_output_file(args.table, "--table", (".md",))
        check_output_file(args.plot, "--plot", FIGURE_SUFFIXES)
        if args.stroke is not None and not (args.stroke > 0 and math.isfinite(args.stroke)):
            raise ValueError(f"--stroke: must be a positive OPD in metres, got {args.stroke}")
        if args.threads < 1:
            raise ValueError(f"--threads: must be >= 1, got {args.threads}")
        if (args.diagnose is None) != (not args.at):
            raise ValueError("--diagnose RUN_DIR and --at N ... go together")
        if args.polish is not None:
            if not (args.polish > 0 and math.isfinite(args.polish)):
                raise ValueError(f"--polish: the learning rate must be positive, got {args.polish}")
            if len(args.at) != 1:
                raise ValueError("--polish: needs --diagnose RUN_DIR and one --at N")
            if args.polish_updates < 1 or (args.polish_batch is not None and args.polish_batch < 1):
                raise ValueError("--polish-updates and --polish-batch: must be >= 1")
        if args.diagnose is not None and not (args.diagnose / "run.yaml").is_file():
            raise ValueError(f"--diagnose: {args.diagnose} is not a training run (no run.yaml)")
    except ValueError as error:
        parser.error(str(error))
    return args


def ladder(args: argparse.Namespace, argv: Sequence[str]) -> dict[tuple[str, str], dict[str, Any]]:
    """Train (or resume) every rung with every critic in turn, rung by rung, and measure each;
    the table and figure are rewritten after each run, so a stopped ladder reports as far as it got."""
    torch.set_num_threads(args.threads)
    base_wfsc, base_rl = load_wfsc_config(), load_rl_config(args.rl_config)  # the shipped wfsc.yaml
    base_sac = load_sac_config(args.sac_config)
    command = " ".join(["darkhole-ladder", *argv])
    results, run_dirs, ceilings = {}, {}, {}
    for rung in sorted(args.rungs):
        for critic in args.critics:
            run_dir = args.out / f"{rung}_{critic}"
            wfsc, rl, sac = rung_configs(RUNGS[rung], critic, base_wfsc, base_rl, base_sac,
                                         args.timesteps.get(rung), args.stroke, args.hyperparams,
                                         args.action_basis)
            model = train_rung(run_dir, wfsc, rl, sac, args.seed, args.threads)
            run = pipeline.read_run(run_dir)
            results[(rung, critic)], run_dirs[(rung, critic)] = diagnose(model, run, run_dir), run_dir
            if rung not in ceilings:
                ceilings[rung] = squashing_ceiling(run, sorted({*CEILING_STROKES, rl.stroke}))
            result = results[(rung, critic)]
            print(f"rung {rung}, {critic} critic: final median {result['policy'][-1]:.3g} against PWP+EFC's "
                  f"{result['efc'][-1]:.3g} after {result['interactions']} interactions "
                  f"({result['rate']:.0f}/s)", flush=True)
            if args.table is not None:
                write_text(args.table, ladder_table(results, command, ceilings))
            if args.plot is not None:
                plot_ladder(run_dirs, results, args.plot)
    return results


def ladder_main(argv: list[str] | None = None) -> int:
    """``darkhole-ladder`` / ``scripts/ladder.py``: 2 after one line on a bad argument or
    configuration, 130 on Ctrl-C (the runs keep their checkpoints: the same command resumes)."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    try:
        if args.diagnose is None:
            ladder(args, argv)
            return 0
        torch.set_num_threads(args.threads)
        command = " ".join(["darkhole-ladder", *argv])
        if args.polish is not None:
            table = polish_table(polish(args.diagnose, args.at[0], args.polish, args.polish_updates,
                                        args.polish_batch), command)
        else:
            table = checkpoint_table(args.diagnose, args.at, command)
        print(table, end="")
        if args.table is not None:
            write_text(args.table, table)
    except ValueError as error:
        print(f"ladder: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ladder: interrupted: each run keeps its newest checkpoint; the same command resumes",
              file=sys.stderr, flush=True)
        return 130
    return 0
