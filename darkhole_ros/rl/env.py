"""The dark-hole digging task as a gymnasium environment (paper, "RL-based wavefront
control" and "Training and Evaluation Setup").

One episode: ``reset`` draws a new static aberration (flat DM, ``u_0 = 0``) and measures
``u_0``; each ``step`` applies an increment to the DM and measures the new state. The bench
calls are those of :func:`darkhole_ros.wfsc.run_episode`, in the same order, so an action of
0 in the ``residual`` formulation reproduces PWP+EFC bit for bit (photon noise included):

- measure ``u_t`` (:func:`darkhole_ros.wfsc.loop.measure_step`): science image, the four
  probe images, PWP estimate, EFC increment ``efc.increment(estimate_t, u_t, t)``;
- step (:func:`darkhole_ros.wfsc.loop.apply_increment`): ``u_{t+1} = u_t +
  increment(action_t)``, ``bench.step(u_{t+1})`` (drift, exposure); measure ``u_{t+1}``.

Reward (paper, Eq. of ``R_t``): ``R_t = -log10(C_t) * log10(C_{t-1} / C_t)`` with ``C_t`` the
noiseless dark-hole mean contrast at ``u_t``, which only a simulator knows; using it
keeps the reward free of photon noise so the noisy settings train on the same objective.

Termination: the episode is truncated after ``wfsc.steps`` steps (the closed loop's number of
corrections: one fact for both), and terminated early when ``C_t > divergence_factor * C_0``
(the correction made the dark hole brighter than the aberration alone by that factor, which a
useful controller never does).

With ``rl.proposal: adaptive`` the measurement of each state is
:meth:`darkhole_ros.wfsc.adaptive.AdaptiveModel.measure` (the same exposures, with the gain
fit of the episode's steps so far), and a zero residual action reproduces
:func:`darkhole_ros.wfsc.adaptive.run_adaptive_episode` with a fresh fit.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.wfsc import FieldEstimate, WfscConfig, estimator_and_efc
from darkhole_ros.wfsc.adaptive import AdaptiveModel
from darkhole_ros.wfsc.loop import apply_increment, measure_step

from .config import ENV_ID, RLConfig
from .observation import action_basis, increment_from_action, observation, observation_size

__all__ = ["DarkHoleEnv", "ENV_ID", "make_vec_env", "reward"]


def reward(previous_contrast: float, contrast: float) -> float:
    """Paper's reward ``-log10(C_t) * log10(C_{t-1} / C_t)``."""
    return float(-np.log10(contrast) * np.log10(previous_contrast / contrast))


def episode_bench_config(bench_config: BenchConfig, rl_config: RLConfig) -> BenchConfig:
    """The bench configuration with the RL configuration's SNR, when it sets one."""
    if math.isnan(rl_config.snr):
        return bench_config
    return bench_config.replace(**{"noise.snr": rl_config.snr})


class DarkHoleEnv(gym.Env):
    """``wfsc.steps``-step dark-hole correction with PWP observations (see the module docstring).

    Parameters
    ----------
    bench_config : BenchConfig, optional
        Bench (and synthetic model) configuration; the paper's defaults when omitted.
    wfsc_config : WfscConfig, optional
        PWP and EFC configuration of the observation's estimate and EFC increment, and the
        episode length (``steps``).
    rl_config : RLConfig, optional
        Formulation, action scale, early-termination rule, noise.

    Attributes
    ----------
    bench : Bench
        The aberrated bench being corrected.
    basis : FieldBasis or None
        The action axes of ``rl.action_basis: field`` (:mod:`darkhole_ros.rl.observation`).
    command : ndarray
        ``(n_act,)`` current DM state [m].
    efc_increment : ndarray
        ``(n_act,)`` EFC increment at the current state [m].
    contrast : float
        Noiseless dark-hole contrast at the current state.
    """

    metadata = {"render_modes": []}

    def __init__(self, bench_config: BenchConfig | None = None, wfsc_config: WfscConfig | None = None,
                 rl_config: RLConfig | None = None) -> None:
        super().__init__()
        self.rl_config = rl_config if rl_config is not None else RLConfig()
        self.rl_config.validate()
        self.wfsc_config = wfsc_config if wfsc_config is not None else WfscConfig()
        self.wfsc_config.validate()  # wfsc.steps >= 1: the episode's length
        bench_config = bench_config if bench_config is not None else BenchConfig()
        self.bench = Bench(episode_bench_config(bench_config, self.rl_config))
        # The synthetic model is noiseless and never reset, whatever the bench's noise.
        self.pwp, self.efc = estimator_and_efc(bench_config.replace(**{"noise.snr": math.inf}),
                                               self.wfsc_config)
        self.basis = action_basis(self.rl_config, self.efc.model)
        self.adaptive = (AdaptiveModel(self.bench.config, self.wfsc_config)
                         if self.rl_config.proposal == "adaptive" else None)
        n_act, n_dh = self.bench.n_actuators, int(self.bench.dark_hole.sum())
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n_act,), np.float32)
        bound = self.rl_config.observation_clip
        size = observation_size(n_dh, n_act, self.rl_config)
        self.observation_space = gym.spaces.Box(-bound, bound, (size,), np.float32)
        self.command = np.zeros(n_act)
        self.efc_increment = np.zeros(n_act)
        self.contrast = self.initial_contrast = self.science_contrast = math.nan
        self._estimate: FieldEstimate | None = None
        self._step = 0

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Draw a new aberration (``bench.reset(seed)`` when a seed is given, so that the
        same seed gives the same aberration as :func:`run_episode`; ``rl.aberration_seed`` >= 0
        replaces any seed) and measure the flat DM."""
        super().reset(seed=seed)
        if self.rl_config.aberration_seed >= 0:
            seed = self.rl_config.aberration_seed
        self.bench.reset(seed=seed if seed is not None else int(self.np_random.integers(2**63)))
        self.command = np.zeros(self.bench.n_actuators)
        self._step = 0
        self._estimate = None
        if self.adaptive is not None:  # each episode fits its own DM: nothing carried over
            self.adaptive.restart(forget=True)
        self.contrast = self.initial_contrast = self.bench.noiseless_contrast(self.command)
        return self._measure(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` in [-1, 1]^n_act (clipped), then measure the new DM state."""
        if self._estimate is None:
            raise RuntimeError("DarkHoleEnv.step called before reset")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape or not np.all(np.isfinite(action)):
            raise ValueError(f"action: expected a finite {self.action_space.shape} vector, "
                             f"got shape {action.shape}")
        increment = increment_from_action(action, self.efc_increment, self.rl_config, self.basis)
        return self.apply_increment(increment)

    def apply_increment(self, increment: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """The transition of :meth:`step` for a DM increment [m] given directly."""
        if self.adaptive is not None:
            self.adaptive.commanded(increment)
        self.command = apply_increment(self.bench, self.command, increment)
        self._step += 1
        previous, self.contrast = self.contrast, self.bench.noiseless_contrast(self.command)
        obs = self._measure()
        terminated = self.contrast > self.rl_config.divergence_factor * self.initial_contrast
        truncated = self._step >= self.wfsc_config.steps
        return obs, reward(previous, self.contrast), bool(terminated), bool(truncated), self._info()

    def _measure(self) -> np.ndarray:
        """Science image, probes, estimate and EFC increment of the current DM state."""
        measured = (measure_step(self.bench, self.pwp, self.efc, self.command, self._step)
                    if self.adaptive is None else self.adaptive.measure(self.bench, self.command, self._step))
        previous, self._estimate = self._estimate, measured.estimate
        self.efc_increment = measured.efc_increment
        self.science_contrast = self.bench.contrast(measured.science)
        return observation(measured.science, self._estimate, previous, self.efc_increment,
                           self.bench.dark_hole, self.rl_config, self.basis)

    def _info(self) -> dict[str, Any]:
        return {"contrast": self.contrast, "initial_contrast": self.initial_contrast,
                "measured_contrast": self.science_contrast, "step": self._step}


def make_vec_env(n_envs: int = 1, bench_config: BenchConfig | None = None,
                 wfsc_config: WfscConfig | None = None, rl_config: RLConfig | None = None,
                 seed: int | None = None) -> VecEnv:
    """``n_envs`` :class:`DarkHoleEnv` copies as a sequential SB3 vectorised environment
    (``DummyVecEnv``)."""
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs: must be a positive integer, got {n_envs!r}")
    kwargs = {"bench_config": bench_config, "wfsc_config": wfsc_config, "rl_config": rl_config}
    return sb3_make_vec_env(DarkHoleEnv, n_envs=n_envs, seed=seed, env_kwargs=kwargs,
                            vec_env_cls=DummyVecEnv)
