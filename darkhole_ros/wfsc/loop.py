"""The in-process PWP + EFC closed loop (paper, "PWP + EFC" and "Training and
Evaluation Setup": one step = one EFC correction from 4 probe images + 1 science image).

Order of the bench calls in one step ``t = 0 .. N-1`` (a ROS implementation issuing the
same calls in the same order reproduces these numbers bit for bit, photon noise
included, because the noise generator advances once per ``bench.image`` call):

1. ``science_t = bench.image(u_t)``
2. ``probe_images = [bench.image(within_stroke(u_t + p)) for p in pwp.probe_commands]`` (order
   ``+p1, -p1, +p2, -p2``; ``within_stroke`` limits each actuator to ``+-dm.max_stroke``, as the DM
   driver does); skipped by the perfect estimator, which reads
   ``bench.field(u_t)`` instead and draws no noise
3. ``estimate_t = estimator.estimate(...)``
4. ``delta_t = efc.increment(estimate_t, u_t, t)`` (or, with a ``policy``,
   ``policy(science_t, estimate_t, efc.increment(...))``); ``u_{t+1} = within_stroke(u_t + delta_t)``
5. ``bench.step(u_{t+1})``: the aberration drifts (``truth.drift_rms``), the exposure
   follows the contrast

After the last step one more ``science_N = bench.image(u_N)`` gives ``contrast[N]``.
The episode starts with ``bench.reset(seed)`` and ``u_0 = 0`` (flat DM).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.optics.dm import clamp_to_stroke

from .bench_interface import BenchDevice, BenchTruth
from .config import EfcConfig, PwpConfig, WfscConfig
from .control import EFC
from .estimation import FieldEstimate, PairwiseProbing, PerfectEstimator

__all__ = ["EpisodeRecord", "StepMeasurement", "measure_step", "estimate_at", "apply_increment",
           "within_stroke", "run_episode", "synthetic_model", "estimator_and_efc",
           "noiseless_contrast_or_none", "episode_record", "ESTIMATORS"]

ESTIMATORS = ("pwp", "perfect")

Policy = Callable[[np.ndarray, FieldEstimate, np.ndarray], np.ndarray]


@dataclasses.dataclass
class EpisodeRecord:
    """Everything one episode produced; index ``t`` is the DM state ``u_t``.

    Attributes
    ----------
    seed : int
    estimator : str
        ``pwp`` or ``perfect``.
    controller : str
        ``efc``, or the name of the policy that chose the increments.
    contrast : ndarray
        ``(N+1,)`` noiseless dark-hole contrast at ``u_t`` (step 0: uncorrected); on a
        bench without :class:`~darkhole_ros.wfsc.bench_interface.BenchTruth`, the measured one.
    measured_contrast : ndarray
        ``(N+1,)`` dark-hole mean of the (possibly noisy) science image.
    science_images : ndarray
        ``(N+1, m, m)`` science images [contrast].
    estimates : list of FieldEstimate
        ``N`` estimates, the one used for step ``t``.
    commands : ndarray
        ``(N+1, n_act)`` DM correction states [m].
    increments : ndarray
        ``(N, n_act)`` applied increments [m].
    entrance_phase : ndarray
        ``(n, n)`` aberration of the episode [rad] (at its end, when it drifts); ``(0, 0)`` on
        a bench without :class:`~darkhole_ros.wfsc.bench_interface.BenchTruth`.
    final_estimate : FieldEstimate or None
        Estimate at ``u_N`` when asked for (4 extra probe images after ``science_N``).
    """

    seed: int
    estimator: str
    contrast: np.ndarray
    measured_contrast: np.ndarray
    science_images: np.ndarray
    estimates: list[FieldEstimate]
    commands: np.ndarray
    increments: np.ndarray
    entrance_phase: np.ndarray
    final_estimate: FieldEstimate | None = None
    controller: str = "efc"


def noiseless_contrast_or_none(bench: BenchDevice, command: np.ndarray) -> float | None:
    """The noiseless dark-hole contrast at ``command`` (``bench.noiseless_contrast``) on a
    bench with :class:`BenchTruth`; ``None`` on one without (a lab's devices)."""
    return bench.noiseless_contrast(command) if isinstance(bench, BenchTruth) else None


def episode_record(bench: BenchDevice, noiseless_contrasts: list[float | None], images: list[np.ndarray],
                   steps: int, **fields) -> EpisodeRecord:
    """The :class:`EpisodeRecord` of an episode on ``bench``: the measured contrast of its
    science ``images``, scored by ``noiseless_contrasts`` (:func:`noiseless_contrast_or_none`
    of each state) where the bench knows them and by the measured contrast where it does not.
    ``fields``: the record's others (``increments`` as a list of ``steps`` vectors)."""
    measured = np.asarray(bench.contrast(np.array(images)), dtype=np.float64)
    truth = isinstance(bench, BenchTruth)
    fields["increments"] = np.array(fields["increments"]).reshape(steps, bench.n_actuators)
    scored = np.array(noiseless_contrasts, dtype=np.float64) if truth else measured.copy()
    return EpisodeRecord(contrast=scored, measured_contrast=measured, science_images=np.array(images),
                         entrance_phase=bench.entrance_phase.copy() if truth else np.zeros((0, 0)), **fields)


@functools.lru_cache(maxsize=4)
def synthetic_model(bench_config: BenchConfig) -> Bench:
    """The synthetic model of a bench configuration: same optics, zero aberration, and
    none of the bench's ``truth`` (the controllers know only the model)."""
    return Bench(bench_config.nominal())


def estimator_and_efc(bench_config: BenchConfig, config: WfscConfig) -> tuple[PairwiseProbing, EFC]:
    """The PWP estimator and the EFC controller of a loop, built on :func:`synthetic_model`.

    Parameters
    ----------
    bench_config : BenchConfig
        The bench whose synthetic model both are built on.
    config : WfscConfig
        The loop; only its ``pwp`` and ``efc`` sections are read.

    Returns
    -------
    tuple of PairwiseProbing and EFC
        Cached: loops that differ only elsewhere (``steps``, ``iefc``, ``adaptive``) share one
        build, and one Jacobian.
    """
    return _estimator_and_efc(bench_config, config.pwp, config.efc)


@functools.lru_cache(maxsize=8)
def _estimator_and_efc(bench_config: BenchConfig, pwp: PwpConfig,
                       efc: EfcConfig) -> tuple[PairwiseProbing, EFC]:
    model = synthetic_model(bench_config)
    return PairwiseProbing(model, pwp), EFC(model, efc)


def within_stroke(bench: BenchDevice, command: np.ndarray) -> np.ndarray:
    """The DM state a command reaches: each actuator clamped to ``+-dm.max_stroke``, as the
    DM driver (``bench_sim``, a real DM's) does."""
    return clamp_to_stroke(command, bench.config.dm.max_stroke)


def estimate_at(bench: BenchDevice, estimator: str, pwp: PairwiseProbing,
                command: np.ndarray) -> FieldEstimate:
    """Call 2-3 of the step sequence: probe images around ``command`` and their estimate
    (or the true field, ``estimator="perfect"``)."""
    if estimator == "perfect":
        return PerfectEstimator(bench).estimate(command)
    probe_images = np.stack([bench.image(within_stroke(bench, command + probe))
                             for probe in pwp.probe_commands])
    return pwp.estimate(probe_images, command)


@dataclasses.dataclass(frozen=True)
class StepMeasurement:
    """What one step measures at ``u_t``: science frame, field estimate, EFC's increment."""

    science: np.ndarray
    estimate: FieldEstimate
    efc_increment: np.ndarray


def measure_step(bench: BenchDevice, pwp: PairwiseProbing, efc: EFC, command: np.ndarray, step: int,
                 estimator: str = "pwp") -> StepMeasurement:
    """Calls 1-4 of the step sequence (module docstring) at DM state ``command``."""
    science = bench.image(command)
    estimate = estimate_at(bench, estimator, pwp, command)
    return StepMeasurement(science, estimate, efc.increment(estimate, command, step))


def apply_increment(bench: BenchDevice, command: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """Call 5: ``u_{t+1} = u_t + delta_t`` within the stroke limit, then ``bench.step``
    (drift, exposure). Returns the DM state reached (what the DM driver reports)."""
    command = within_stroke(bench, command + increment)
    bench.step(command)
    return command


def run_episode(bench: BenchDevice, estimator: str = "pwp", seed: int = 0, steps: int | None = None,
                config: WfscConfig | None = None, *, final_estimate: bool = False,
                pwp: PairwiseProbing | None = None, efc: EFC | None = None,
                policy: Policy | None = None, controller: str = "efc") -> EpisodeRecord:
    """Reset the bench with ``seed`` and run ``steps`` PWP (or perfect) + EFC corrections.

    Parameters
    ----------
    bench : BenchDevice
        The bench to correct (a simulated :class:`~darkhole_ros.optics.Bench` or a lab's
        devices behind :class:`~darkhole_ros.wfsc.bench_interface.BenchDevice`); it is reset.
    estimator : str
        ``pwp`` (pair-wise probing) or ``perfect`` (the true field).
    seed : int
        Aberration and noise seed; same seed, same aberration for every controller.
    steps : int, optional
        Number of corrections N; ``config.steps`` when omitted.
    config : WfscConfig, optional
        Loop configuration; the defaults of :class:`WfscConfig` when omitted.
    final_estimate : bool
        Also estimate the field at ``u_N`` (after ``science_N``; does not change the
        recorded contrasts).
    pwp, efc : optional
        Prebuilt estimator and controller (default: cached ones for this configuration).
    policy : callable, optional
        ``policy(science_image, estimate, efc_increment) -> increment`` replaces EFC's
        increment (a learned controller); the bench calls are unchanged.
    controller : str
        Name recorded as :attr:`EpisodeRecord.controller`.

    Returns
    -------
    EpisodeRecord
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator: must be one of {ESTIMATORS}, got {estimator!r}")
    if estimator == "perfect" and not isinstance(bench, BenchTruth):
        raise ValueError("estimator perfect: reads the true field, which only a simulated bench knows")
    config = config if config is not None else WfscConfig()
    steps = config.steps if steps is None else steps
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise ValueError(f"steps: must be a non-negative integer, got {steps!r}")
    if pwp is None or efc is None:
        default_pwp, default_efc = estimator_and_efc(bench.config, config)
        pwp, efc = pwp or default_pwp, efc or default_efc
    bench.reset(seed=seed)
    command = np.zeros(bench.n_actuators)
    commands, increments, estimates, images = [command], [], [], []
    contrasts = []  # noiseless contrast of each state when it is imaged (the aberration may drift)
    for step in range(steps):
        contrasts.append(noiseless_contrast_or_none(bench, command))
        measured = measure_step(bench, pwp, efc, command, step, estimator)
        increment = measured.efc_increment
        if policy is not None:
            increment = policy(measured.science, measured.estimate, increment)
        command = apply_increment(bench, command, increment)
        images.append(measured.science)
        estimates.append(measured.estimate)
        increments.append(increment)
        commands.append(command)
    contrasts.append(noiseless_contrast_or_none(bench, command))
    images.append(bench.image(command))
    last = estimate_at(bench, estimator, pwp, command) if final_estimate else None
    return episode_record(bench, contrasts, images, steps, seed=seed, estimator=estimator,
                          controller=controller, estimates=estimates, commands=np.array(commands),
                          increments=increments, final_estimate=last)
