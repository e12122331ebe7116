"""Why the residual SAC critics diverged: offline policy evaluation (``darkhole-critic-divergence``).

One fixed set of transitions of the untrained residual policy (PWP+EFC with SAC's
exploration noise, after SB3's uniform-random ``learning_starts`` actions) is replayed to
SAC's critic update with the actor frozen: pure policy evaluation, no feedback through the
data. Each variant differs in one thing, the critic and whether the fifth step's
truncation is terminal or bootstrapped from ``Q(s_5, pi(s_5))`` (SB3's default,
``handle_timeout_termination``). The critic's value of held-out first states under the
deterministic actor is compared with their discounted Monte-Carlo return.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import configure

from darkhole_ros.commandline import OneLineParser

from ..rl.config import RLConfig, SacConfig, load_sac_config, sac_config_from_dict
from ..rl.env import DarkHoleEnv
from ..rl.training import make_sac

__all__ = ["Transitions", "collect_transitions", "critic_divergence_main", "evaluate_critic", "report"]


@dataclass
class Transitions:
    """Transitions of one behaviour policy and held-out first states with their returns."""

    obs: np.ndarray          # (n, n_obs)
    actions: np.ndarray      # (n, n_act)
    rewards: np.ndarray      # (n,)
    next_obs: np.ndarray     # (n, n_obs)
    terminated: np.ndarray   # (n,) bool: divergence
    truncated: np.ndarray    # (n,) bool: the episode's last step
    starts: np.ndarray       # (m, n_obs) held-out first observations
    returns: np.ndarray      # (m,) their discounted return under the deterministic actor


def collect_transitions(sac_config: SacConfig, n_random: int, n_policy: int, held_out: int,
                        seed: int = 0) -> Transitions:
    """``n_random`` uniform-random then ``n_policy`` stochastic-actor transitions of the untrained
    SAC of ``sac_config`` (residual formulation), and ``held_out`` episodes (seeds 0..) of its
    deterministic actor for the returns."""
    env = DarkHoleEnv()
    model = make_sac(env, sac_config, RLConfig(), seed=seed)
    rng = np.random.default_rng(seed)
    rows: list[tuple] = []
    while len(rows) < n_random + n_policy:
        obs, _ = env.reset(seed=int(rng.integers(2**62)) + held_out)  # never a held-out seed
        done = False
        while not done:
            if len(rows) < n_random:
                action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
            else:
                action = model.predict(obs, deterministic=False)[0]
            next_obs, reward, terminated, truncated, _ = env.step(action)
            rows.append((obs, action, reward, next_obs, terminated, truncated))
            obs, done = next_obs, terminated or truncated
    gamma = float(sac_config.sac.get("gamma", 0.99))
    starts, returns = [], []
    for episode_seed in range(held_out):
        obs, _ = env.reset(seed=episode_seed)
        starts.append(obs)
        total, step, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
            total += gamma ** step * reward
            step, done = step + 1, terminated or truncated
        returns.append(total)
    columns = [np.array(column) for column in zip(*rows, strict=True)]
    return Transitions(*columns, starts=np.array(starts), returns=np.array(returns))


def evaluate_critic(data: Transitions, sac_config: SacConfig, terminal_at_truncation: bool,
                    updates: int, every: int = 1000, seed: int = 1) -> list[dict[str, float]]:
    """Critic-only SAC updates on ``data``; a row every ``every`` updates.

    Returns
    -------
    list of dict
        ``updates``, ``critic_loss`` (SAC's TD loss of the last update), ``value`` (median
        ``min(Q1, Q2)`` of the held-out first states at the deterministic action),
        ``value_error`` (median of value minus Monte-Carlo return) and, for
        ``ContrastPolicy``, ``best_action_rms`` (median rms of the first critic's best
        action ``mu(s)`` over those states, in action units; PWP+EFC's optimum is near 0,
        so this is the pull an actor following the critic would feel; NaN otherwise).
    """
    env = DarkHoleEnv()
    model = make_sac(env, sac_config, RLConfig(), seed=seed)
    model.set_logger(configure(None, []))
    buffer = ReplayBuffer(len(data.rewards), env.observation_space, env.action_space, device="cpu",
                          handle_timeout_termination=False)
    dones = data.terminated | (data.truncated & terminal_at_truncation)
    for i in range(len(data.rewards)):
        buffer.add(data.obs[i][None], data.next_obs[i][None], data.actions[i][None],
                   data.rewards[i:i + 1], dones[i:i + 1], [{}])
    model.replay_buffer = buffer
    for parameter in model.actor.parameters():
        parameter.requires_grad_(False)
    model._current_progress_remaining = 1.0  # the initial learning rate throughout
    starts = torch.as_tensor(data.starts, dtype=torch.float32)
    actions = torch.as_tensor(np.stack([model.predict(s, deterministic=True)[0] for s in data.starts]))
    rows = []
    for done_updates in range(0, updates + 1, every):
        if done_updates:
            model.train(gradient_steps=every, batch_size=model.batch_size)
        with torch.no_grad():
            value = torch.min(*model.critic(starts, actions)).numpy().ravel()
            first = model.critic.q_networks[0]
            best = (first.contrast.best_action(starts).numpy() if hasattr(first, "contrast")
                    else np.full(actions.shape, np.nan))
        rows.append({"updates": done_updates,
                     "critic_loss": float(model.logger.name_to_value.get("train/critic_loss", np.nan)),
                     "value": float(np.median(value)),
                     "value_error": float(np.median(value - data.returns)),
                     "best_action_rms": float(np.median(np.sqrt(np.mean(best ** 2, axis=1))))})
    return rows


def report(results: dict[str, list[dict[str, float]]], data: Transitions, seconds: float) -> str:
    """Markdown table: TD loss, median value and (``ContrastPolicy``) best-action rms per variant."""
    names = list(results)
    shaped = [name for name in names if np.isfinite(results[name][-1]["best_action_rms"])]
    header = ["updates", *(f"{name}: {what}" for name in names for what in ("TD loss", "Q(s_0)")),
              *(f"{name}: rms mu(s_0)" for name in shaped)]
    lines = ["# Residual SAC critics: offline policy evaluation (`make rl-critic`)", "",
             "One set of transitions of the untrained residual policy (PWP+EFC with SAC's "
             "exploration noise, after SB3's uniform-random `learning_starts` actions), replayed to "
             "SAC's critic update with the actor frozen. *bootstrapped*: SB3's default, the fifth "
             "step's truncation bootstraps from Q(s_5, pi(s_5)); *terminal*: the episode's end is "
             "terminal. Q(s_0): median min(Q1, Q2) of held-out first states at the deterministic "
             "action (PWP+EFC), to compare with their median discounted return. rms mu(s_0): "
             "median rms of the physics-shaped critic's best action on those states, in action "
             "units (PWP+EFC's optimum is near 0).", "",
             f"Held-out first states: {len(data.returns)}, median discounted return "
             f"{np.median(data.returns):.1f}; {len(data.rewards)} transitions; {seconds:.0f} s.", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for i, row in enumerate(results[names[0]]):
        cells = [str(row["updates"])]
        for name in names:
            other = results[name][i]
            cells += [f"{other['critic_loss']:.3g}", f"{other['value']:.1f}"]
        cells += [f"{results[name][i]['best_action_rms']:.2f}" for name in shaped]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


VARIANTS = {  # name: (policy, critic layers, terminal at truncation)
    "ContrastPolicy, bootstrapped": ("ContrastPolicy", None, False),
    "ContrastPolicy, terminal": ("ContrastPolicy", None, True),
    "MLP critic, bootstrapped": ("MlpPolicy", [256, 256], False),
    "MLP critic, terminal": ("MlpPolicy", [256, 256], True),
}


def variant_config(base: SacConfig, policy: str, critic: Sequence[int] | None) -> SacConfig:
    """``base`` with another policy class and, when given, other critic layers."""
    data = base.to_dict()
    data["policy"] = policy
    if critic is not None:
        data["policy_kwargs"] = {"net_arch": {"pi": [], "qf": list(critic)}}
    return sac_config_from_dict(data)


def critic_divergence_main(argv: Sequence[str] | None = None) -> int:
    """Console script ``darkhole-critic-divergence``."""
    parser = OneLineParser(prog="darkhole-critic-divergence", description=__doc__.splitlines()[0])
    parser.add_argument("--sac-config", type=Path, default=Path("config/sac.yaml"))
    parser.add_argument("--random", type=int, default=2000, help="uniform-random transitions first")
    parser.add_argument("--transitions", type=int, default=20000, help="stochastic-actor transitions")
    parser.add_argument("--held-out", type=int, default=40)
    parser.add_argument("--updates", type=int, default=10000)
    parser.add_argument("--every", type=int, default=1000)
    parser.add_argument("--out", type=Path, required=True, help="markdown table")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        base = load_sac_config(args.sac_config)
    except (OSError, ValueError) as error:
        parser.error(str(error))
    start = time.perf_counter()
    data = collect_transitions(base, args.random, args.transitions, args.held_out)
    results = {}
    for name, (policy, critic, terminal) in VARIANTS.items():
        results[name] = evaluate_critic(data, variant_config(base, policy, critic), terminal,
                                        args.updates, args.every)
        print(f"{name}: final TD loss {results[name][-1]['critic_loss']:.3g}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report(results, data, time.perf_counter() - start))
    print(f"wrote {args.out}")
    return 0
