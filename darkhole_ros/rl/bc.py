"""Behaviour-cloning warm start of the SAC actor from labels only a simulator knows.

Label: the increment that minimises the *true* dark-hole intensity, found by Gauss-Newton
on the true field ``E(u)`` with the bench's exact Jacobian at the current state and with the
true aberration (``bench.field_jacobian``): ``d <- d - G(u + d)^+ E(u + d)``, the
pseudo-inverse Tikhonov-regularised as in EFC (Groff et al. 2016, Eq. 19). Two iterations
reach the ideal coronagraph's floor from the uncorrected aberration.

States: episodes whose executed increment is ``efc + beta (label - efc)`` with ``beta``
drawn uniformly in [0, 1] per episode, so the data cover the states between the PWP+EFC
trajectory (``beta = 0``) and the optimal one (``beta = 1``) that the cloned policy visits.
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import SAC
from tqdm import tqdm

from darkhole_ros.optics import Bench

from .env import DarkHoleEnv
from .observation import action_from_increment

__all__ = ["behaviour_clone", "collect_dataset", "optimal_increment"]


def optimal_increment(bench: Bench, command: np.ndarray, iterations: int = 2,
                      log10_regularisation: float = -6.0) -> np.ndarray:
    """True-field Gauss-Newton increment from ``command`` (see the module docstring)."""
    dark_hole = bench.dark_hole
    increment = np.zeros(bench.n_actuators)
    for _ in range(iterations):
        state = command + increment
        jacobian = bench.field_jacobian(state)[:, dark_hole].T.astype(np.complex128)
        field = bench.field(state)[dark_hole].astype(np.complex128)
        u, s, vt = np.linalg.svd(np.concatenate([jacobian.real, jacobian.imag]), full_matrices=False)
        filtered = s / (s**2 + 10.0**log10_regularisation * s[0] ** 2)
        increment = increment - vt.T @ (filtered * (u.T @ np.concatenate([field.real, field.imag])))
    return increment


def collect_dataset(env: DarkHoleEnv, episodes: int, seed: int = 0,
                    progress: bool = False) -> dict[str, np.ndarray]:
    """Observations and cloned-action targets from ``episodes`` mixed-policy episodes.

    Returns
    -------
    dict
        ``observations`` ``(N, obs)`` float32 and ``actions`` ``(N, n_act)`` float32, the
        labels mapped to action space and clipped to [-1, 1].
    """
    rng = np.random.default_rng(seed)
    observations, actions = [], []
    for _ in tqdm(range(episodes), disable=not progress, desc="BC labels"):
        obs, _ = env.reset(seed=int(rng.integers(2**31)) + 10**9)
        beta, done = rng.uniform(), False
        while not done:
            label = optimal_increment(env.bench, env.command)
            observations.append(obs)
            actions.append(action_from_increment(label, env.efc_proposal, env.rl_config))
            executed = env.efc_proposal + beta * (label - env.efc_proposal)
            obs, _, terminated, truncated, _ = env.apply_increment(executed)
            done = terminated or truncated
    return {"observations": np.array(observations, np.float32), "actions": np.array(actions, np.float32)}


def behaviour_clone(model: SAC, dataset: dict[str, np.ndarray], epochs: int = 30, batch_size: int = 256,
                    learning_rate: float = 1e-3, validation_fraction: float = 0.1,
                    seed: int = 0) -> dict[str, list[float]]:
    """Regress the actor's deterministic action ``tanh(mu(obs))`` onto the dataset's actions.

    Trains the actor's features extractor, latent network and mean layer with Adam on the
    mean squared error (learning rate decayed linearly to 0); the log-std layer is left as
    is. A random ``validation_fraction`` of the samples is held out to report the fit.

    Returns
    -------
    dict
        ``train`` and ``validation`` mean squared errors after each epoch.
    """
    observations = torch.as_tensor(dataset["observations"])
    targets = torch.as_tensor(dataset["actions"])
    if len(observations) != len(targets) or len(observations) < 2:
        raise ValueError("dataset: needs as many observations as actions, at least 2")
    if not 0.0 <= validation_fraction < 1.0:
        raise ValueError(f"validation_fraction: must be in [0, 1), got {validation_fraction!r}")
    generator = torch.Generator().manual_seed(seed)
    shuffled = torch.randperm(len(observations), generator=generator)
    n_validation = int(validation_fraction * len(shuffled))
    held_out, train = shuffled[:n_validation], shuffled[n_validation:]
    actor = model.actor
    parameters = [p for name, p in actor.named_parameters() if not name.startswith("log_std")]
    optimiser = torch.optim.Adam(parameters, lr=learning_rate)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimiser, lambda epoch: 1.0 - epoch / epochs)
    history: dict[str, list[float]] = {"train": [], "validation": []}
    for _ in range(epochs):
        order = train[torch.randperm(len(train), generator=generator)]
        total = 0.0
        for start in range(0, len(order), batch_size):
            batch = order[start:start + batch_size]
            loss = torch.mean((actor(observations[batch], deterministic=True) - targets[batch]) ** 2)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(batch)
        schedule.step()
        history["train"].append(total / len(order))
        if n_validation:
            with torch.no_grad():
                error = actor(observations[held_out], deterministic=True) - targets[held_out]
            history["validation"].append(float(torch.mean(error**2)))
    return history
