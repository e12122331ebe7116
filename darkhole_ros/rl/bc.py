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
from darkhole_ros.wfsc import dark_hole_jacobian

from .env import DarkHoleEnv
from .observation import action_from_increment

__all__ = ["behaviour_clone", "collect_dataset", "contrast_metric", "optimal_increment"]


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
        labels mapped to action space and clipped to [-1, 1]; ``increments`` ``(N, n_act)``
        the labels [m] (unclipped), ``seeds`` ``(N,)`` the episode's reset seed and ``steps``
        ``(N,)`` the step index (0 = flat DM), so that a sample's state can be measured again.
    """
    rng = np.random.default_rng(seed)
    columns: dict[str, list] = {"observations": [], "actions": [], "increments": [], "seeds": [], "steps": []}
    for _ in tqdm(range(episodes), disable=not progress, desc="BC labels"):
        episode_seed = int(rng.integers(2**31)) + 10**9
        obs, _ = env.reset(seed=episode_seed)
        beta, done, step = rng.uniform(), False, 0
        while not done:
            label = optimal_increment(env.bench, env.command)
            action = action_from_increment(label, env.efc_increment, env.rl_config, env.basis)
            for name, value in (("observations", obs), ("increments", label), ("seeds", episode_seed),
                                ("steps", step), ("actions", action)):
                columns[name].append(value)
            executed = env.efc_increment + beta * (label - env.efc_increment)
            obs, _, terminated, truncated, _ = env.apply_increment(executed)
            done, step = terminated or truncated, step + 1
    return {"observations": np.array(columns["observations"], np.float32),
            "actions": np.array(columns["actions"], np.float32),
            "increments": np.array(columns["increments"], np.float64),
            "seeds": np.array(columns["seeds"], np.int64), "steps": np.array(columns["steps"], np.int64)}


def contrast_metric(env: DarkHoleEnv, actions: np.ndarray,
                    floor: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample weights and matrix of the behaviour-cloning loss for target ``actions``.

    The loss of an action error ``e`` is ``|G e|^2 / |G a*|^2`` with ``G`` the real-form
    model Jacobian ``[Re; Im]`` of the dark hole and ``a*`` the target: to first order the
    contrast the error leaves above the optimum, as a fraction of what PWP+EFC (action 0)
    leaves. It weighs every step alike (the excess contrast spans 1e-8 to 1e-11 across an
    episode) and, unlike the squared action error, ignores weak modes that hardly change
    the contrast. Denominators are floored at ``floor`` times their median, so that samples
    already at the optimum (whose small residual is mostly unpredictable) do not dominate.
    """
    jacobian = dark_hole_jacobian(env.pwp.model)
    real = np.concatenate([jacobian.real, jacobian.imag])
    matrix = real.T @ real
    actions = np.asarray(actions, dtype=np.float64)
    excess = np.einsum("ni,ij,nj->n", actions, matrix, actions)
    return 1.0 / np.maximum(excess, floor * np.median(excess)), matrix


def behaviour_clone(model: SAC, dataset: dict[str, np.ndarray], epochs: int = 30, batch_size: int = 256,
                    learning_rate: float = 1e-3, validation_fraction: float = 0.1,
                    metric: tuple[np.ndarray, np.ndarray] | None = None,
                    seed: int = 0) -> dict[str, list[float]]:
    """Regress the actor's deterministic action ``tanh(mu(obs))`` onto the dataset's actions.

    Trains the actor's features extractor, latent network and mean layer with Adam
    (learning rate decayed linearly to 0); the log-std layer is left as is. A random
    ``validation_fraction`` of the samples is held out to report the fit.

    Parameters
    ----------
    metric : tuple of ndarray, optional
        ``(weights (N,), matrix (n_act, n_act))``: loss ``weights_i e_i^T matrix e_i`` of the
        action error ``e_i`` (see :func:`contrast_metric`); mean squared error when omitted.

    Returns
    -------
    dict
        ``train`` and ``validation`` losses after each epoch.
    """
    observations = torch.as_tensor(dataset["observations"])
    targets = torch.as_tensor(dataset["actions"])
    n_act = targets.shape[1]
    weights, matrix = (np.ones(len(targets)), np.eye(n_act)) if metric is None else metric
    weights = torch.as_tensor(np.asarray(weights, np.float32))
    eigenvalues, vectors = np.linalg.eigh(np.asarray(matrix, dtype=np.float64))
    factor = torch.as_tensor((vectors * np.sqrt(np.clip(eigenvalues, 0.0, None))).astype(np.float32))
    actor = model.actor

    def loss_of(indices: torch.Tensor) -> torch.Tensor:
        error = (actor(observations[indices], deterministic=True) - targets[indices]) @ factor
        return torch.mean(weights[indices] * torch.sum(error**2, dim=1))

    if len(observations) != len(targets) or len(observations) < 2 or len(weights) != len(targets):
        raise ValueError("dataset: needs as many observations as actions, at least 2")
    if not 0.0 <= validation_fraction < 1.0:
        raise ValueError(f"validation_fraction: must be in [0, 1), got {validation_fraction!r}")
    generator = torch.Generator().manual_seed(seed)
    shuffled = torch.randperm(len(observations), generator=generator)
    n_validation = int(validation_fraction * len(shuffled))
    held_out, train = shuffled[:n_validation], shuffled[n_validation:]
    parameters = [p for name, p in actor.named_parameters() if not name.startswith("log_std")]
    optimiser = torch.optim.Adam(parameters, lr=learning_rate)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimiser, lambda epoch: 1.0 - epoch / epochs)
    history: dict[str, list[float]] = {"train": [], "validation": []}
    for _ in range(epochs):
        order = train[torch.randperm(len(train), generator=generator)]
        total = 0.0
        for start in range(0, len(order), batch_size):
            batch = order[start:start + batch_size]
            loss = loss_of(batch)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(batch)
        schedule.step()
        history["train"].append(total / len(order))
        if n_validation:
            with torch.no_grad():
                history["validation"].append(float(loss_of(held_out)))
    return history
