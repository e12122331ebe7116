"""Why the residual SAC critics diverged: offline policy evaluation (``darkhole-critic-divergence``).

One fixed set of transitions of the untrained residual policy (PWP+EFC with SAC's
exploration noise, after SB3's uniform-random ``learning_starts`` actions) is replayed to
SAC's critic update with the actor frozen: pure policy evaluation, no feedback through the
data. Each variant differs in one thing, the critic and whether the fifth step's
truncation is terminal or bootstrapped from ``Q(s_5, pi(s_5))`` (SB3's default,
``handle_timeout_termination``). The critic's value of held-out first states under the
deterministic actor is compared with their discounted Monte-Carlo return.

Then the physics-shaped critic's contrast model alone (:class:`PredictedContrast`) is fitted
by regression to the *measured* next contrast of the same transitions (the level scalar of
the next observation: a camera measurement, no oracle), and each critic's best action
``mu(s_0)`` is applied to the held-out first states: its noiseless step-1 contrast over PWP+EFC's
says whether a critic ranks actions well enough for an actor to climb it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger

from darkhole_ros.commandline import OneLineParser

from ..rl.config import RLConfig, SacConfig, load_sac_config, sac_config_from_dict
from ..rl.critic import PredictedContrast
from ..rl.env import DarkHoleEnv
from ..rl.observation import LOG_CONTRAST_CENTRE, LOG_SPAN
from ..rl.training import make_sac

__all__ = ["Transitions", "best_action_ratio", "collect_transitions", "critic_divergence_main",
           "evaluate_critic", "fit_contrast_model", "report"]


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


def best_action_ratio(best_action: torch.nn.Module, seeds: Sequence[int]) -> float:
    """Median over ``seeds`` of the noiseless step-1 contrast after the action ``best_action(s_0)``
    (clipped to [-1, 1]) over the step-1 contrast of PWP+EFC (action 0)."""
    env = DarkHoleEnv()
    ratios = []
    for seed in seeds:
        contrasts = []
        for use_critic in (False, True):
            obs, _ = env.reset(seed=seed)
            action = np.zeros(env.action_space.shape, np.float32)
            if use_critic:
                with torch.no_grad():
                    action = best_action(torch.as_tensor(obs[None]))[0].clamp(-1.0, 1.0).numpy()
            contrasts.append(env.step(action)[4]["contrast"])
        ratios.append(contrasts[1] / contrasts[0])
    return float(np.median(ratios))


def fit_contrast_model(data: Transitions, updates: int, every: int = 1000, batch_size: int = 128,
                       learning_rate: float = 1e-3, seed: int = 1) -> list[dict[str, float]]:
    """Fit :class:`PredictedContrast` to the measured next ``log10 C`` of 90 % of ``data``.

    Returns
    -------
    list of dict
        A row every ``every`` updates: ``updates``, ``error`` (median absolute error on the
        other 10 %, dex) and ``best_action_rms`` (as in :func:`evaluate_critic`); the last
        row also has ``best_action_ratio`` (:func:`best_action_ratio` on the held-out seeds).
    """
    generator = torch.Generator().manual_seed(seed)
    obs, actions = torch.as_tensor(data.obs), torch.as_tensor(data.actions)
    measured = LOG_CONTRAST_CENTRE + LOG_SPAN * torch.as_tensor(data.next_obs[:, -2:-1])
    order = torch.randperm(len(obs), generator=generator)
    split = int(0.9 * len(obs))
    train, test = order[:split], order[split:]
    model = PredictedContrast(obs.shape[1], actions.shape[1], action_scale_follows_contrast=True)
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)
    starts = torch.as_tensor(data.starts)
    rows = []
    for done_updates in range(0, updates + 1, every):
        for _ in range(every if done_updates else 0):
            batch = train[torch.randint(len(train), (batch_size,), generator=generator)]
            loss = torch.mean((model(obs[batch], actions[batch]) - measured[batch]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            error = torch.abs(model(obs[test], actions[test]) - measured[test]).median()
            best = model.best_action(starts)
        rows.append({"updates": done_updates, "error": float(error),
                     "best_action_rms": float(best.pow(2).mean(dim=1).sqrt().median())})
    rows[-1]["best_action_ratio"] = best_action_ratio(model.best_action, range(len(data.starts)))
    return rows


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
        so this is the pull an actor following the critic would feel; NaN otherwise); the
        last row of a ``ContrastPolicy`` also has ``best_action_ratio``.
    """
    env = DarkHoleEnv()
    model = make_sac(env, sac_config, RLConfig(), seed=seed)
    model.set_logger(Logger(None, []))  # no output and no folder (configure(None) makes one in /tmp)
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
    if hasattr(first, "contrast"):
        rows[-1]["best_action_ratio"] = best_action_ratio(first.contrast.best_action, range(len(data.starts)))
    return rows


def report(results: dict[str, list[dict[str, float]]], fitted: list[dict[str, float]], data: Transitions,
           seconds: float) -> str:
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
    lines += ["", "The contrast model alone, fitted to the measured next contrast (regression, "
              "batch 128, Adam 1e-3; error: median absolute, on 10 % of the transitions held out):", "",
              "| updates | error [dex] | rms mu(s_0) |", "|---|---|---|"]
    lines += [f"| {row['updates']} | {row['error']:.3f} | {row['best_action_rms']:.3f} |" for row in fitted]
    lines += ["", "Each critic's best action mu(s_0) applied at the held-out first states: median "
              "noiseless step-1 contrast over PWP+EFC's (1 = as good as PWP+EFC):", ""]
    ratios = {name: rows[-1]["best_action_ratio"] for name, rows in results.items()
              if "best_action_ratio" in rows[-1]}
    ratios["contrast model fitted to the measured contrast"] = fitted[-1]["best_action_ratio"]
    lines += [f"- {name}: {ratio:.2f}" for name, ratio in ratios.items()]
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
    parser.add_argument("--fit-updates", type=int, default=20000, help="contrast-model regression steps")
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
    fitted = fit_contrast_model(data, args.fit_updates, args.every)
    print(f"contrast model: held-out error {fitted[-1]['error']:.3f} dex", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report(results, fitted, data, time.perf_counter() - start))
    print(f"wrote {args.out}")
    return 0
