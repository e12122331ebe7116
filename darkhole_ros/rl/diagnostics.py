"""What a residual policy should learn on a bench that is not its model, and how far it is.

In the residual formulation the increment is ``u_efc + kappa rms(u_efc) a`` with ``u_efc``
the EFC increment of the nominal model. To first order a DM error changes the field's
response from the model's ``G_m`` to the bench's ``G_t``, so the increment that does on
the bench what EFC asked of the model is ``M u_efc`` with

    M = argmin_M |G_t M - G_m|_F = G_t^+ G_m

(real and imaginary parts stacked; ``diag(1/g)`` for per-actuator gains ``g``). A linear
actor whose mean reads the EFC-increment block with weights ``W`` (action units per action
unit, :mod:`darkhole_ros.rl.observation`) makes, for actions well inside tanh's linear
range, the increment ``(1 + W) u_efc``: its map error relative to the correction needed is
``|W - (M - 1)|_F / |M - 1|_F`` (1 for PWP+EFC, 0 for the ideal map).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
from stable_baselines3 import SAC

from darkhole_ros.optics import Bench
from darkhole_ros.wfsc import dark_hole_jacobian, synthetic_model

from .env import DarkHoleEnv

__all__ = ["Increment", "MapError", "actor_increment_weights", "increment_episode", "map_error",
           "map_error_cost", "model_correcting_map", "real_jacobian"]

Increment = Callable[[DarkHoleEnv, np.ndarray, int], np.ndarray]
"""``(env, observation, step index) -> DM increment [m]``: a rule for :func:`increment_episode`."""


def increment_episode(env: DarkHoleEnv, seed: int, increment_at: Increment) -> list[float]:
    """Noiseless contrast per step of one episode whose increment at each state is
    ``increment_at(env, observation, step)`` (an early end repeats its last value)."""
    obs, info = env.reset(seed=seed)
    contrast, done = [info["initial_contrast"]], False
    while not done:
        obs, _, terminated, truncated, info = env.apply_increment(increment_at(env, obs, len(contrast) - 1))
        contrast.append(info["contrast"])
        done = terminated or truncated
    return contrast + contrast[-1:] * (env.wfsc_config.steps + 1 - len(contrast))


def real_jacobian(jacobian: np.ndarray) -> np.ndarray:
    """``(2 n_pix, n_act)`` a complex dark-hole Jacobian with real and imaginary parts stacked."""
    return np.concatenate([jacobian.real, jacobian.imag])


def model_correcting_map(bench: Bench) -> np.ndarray:
    """``(n_act, n_act)`` ``M = G_t^+ G_m`` of the module docstring for the bench's current
    true DM (:meth:`Bench.calibrated_model`) and its nominal model."""
    true = real_jacobian(dark_hole_jacobian(bench.calibrated_model()))
    nominal = real_jacobian(dark_hole_jacobian(synthetic_model(bench.config)))
    return np.linalg.lstsq(true, nominal, rcond=None)[0]


def actor_increment_weights(model: SAC) -> np.ndarray:
    """``(n_act, n_act)`` weights of a linear actor's mean on the observation's EFC-increment
    block (masked weights, :class:`darkhole_ros.rl.critic.MaskedLinear`, count as 0)."""
    mu = model.actor.mu
    weight = mu.weight.detach().cpu().numpy().astype(np.float64)
    if hasattr(mu, "mask"):
        weight = weight * mu.mask.cpu().numpy()
    n_act, n_obs = weight.shape
    if n_obs < n_act + 2:
        raise ValueError("actor_increment_weights: needs a linear actor (net_arch: {pi: []}) reading the "
                         "observation")
    return weight[:, n_obs - n_act - 2:n_obs - 2]


@dataclasses.dataclass(frozen=True)
class MapError:
    """A learned residual map against the model-correcting one.

    Attributes
    ----------
    relative : float
        ``|W - (M - 1)|_F / |M - 1|_F``: 1 for PWP+EFC, 0 for the ideal map.
    diagonal_slope : float
        Least-squares slope of ``diag(W)`` on ``diag(M) - 1`` (1: the diagonal learnt).
    diagonal_correlation : float
    off_diagonal : float
        Frobenius norm of ``W`` off its diagonal over that of ``M - 1`` on its diagonal.
    """

    relative: float
    diagonal_slope: float
    diagonal_correlation: float
    off_diagonal: float


def map_error(weights: np.ndarray, correcting_map: np.ndarray) -> MapError:
    """:class:`MapError` of EFC-increment weights ``W`` against ``M`` (both ``(n_act, n_act)``)."""
    needed = correcting_map - np.eye(len(correcting_map))
    wanted, learnt = np.diag(needed), np.diag(weights)
    scale = float(np.linalg.norm(wanted))
    return MapError(
        relative=float(np.linalg.norm(weights - needed) / np.linalg.norm(needed)),
        diagonal_slope=float(learnt @ wanted / scale**2),
        diagonal_correlation=float(np.corrcoef(learnt, wanted)[0, 1]) if np.any(learnt) else 0.0,
        off_diagonal=float(np.linalg.norm(weights - np.diag(learnt)) / scale))


def map_error_cost(env: DarkHoleEnv, error: np.ndarray, seeds: Sequence[int]) -> np.ndarray:
    """What a map error in the env's action axes costs PWP+EFC, with no learning involved.

    Each step makes the increment a linear actor would with the map ``1 + error`` on the
    observed EFC increment ``p``: ``p + error p`` in the actuator basis, ``p + T error T^-1 p``
    in the field basis (:mod:`darkhole_ros.rl.observation`); no squashing, no action box.

    Parameters
    ----------
    env : DarkHoleEnv
        Its bench, loop and action axes (``env.basis``).
    error : ndarray
        ``(n_act, n_act)`` relative map error.
    seeds : sequence of int
        Aberration seeds, one episode each.

    Returns
    -------
    ndarray
        ``(len(seeds), steps + 1)`` noiseless dark-hole contrast (an early end repeats its last value).
    """
    def leaky(env: DarkHoleEnv, obs: np.ndarray, step: int) -> np.ndarray:
        efc = env.efc_increment
        if env.basis is None:
            return efc + error @ efc
        return efc + env.basis.to_increment @ (error @ (env.basis.to_action @ efc))

    return np.array([increment_episode(env, seed, leaky) for seed in seeds])
