"""In-process evaluation: N episodes of one controller on matched aberrations.

Episode ``i`` uses seed ``seeds[i]`` for every controller, so the same seed gives the same
aberration (the paper's matched comparison). The result is a JSON-ready mapping:
``controller``, ``label``, ``snr``, ``seeds``, ``steps`` (0..N), ``contrast`` (N+1 noiseless
dark-hole contrasts per episode, step 0 before correction), ``measured_contrast`` (from the
science images), ``median``/``q25``/``q75`` per step, the configurations used, and
``aborted`` when it was interrupted (then it holds the episodes that finished).

The controllers are one table, :data:`CONTROLLERS`: each choice's label and the factory of
its episode runner. ``darkhole-evaluate --controller`` offers its keys, and the robustness
study runs its ``nominal``, ``adaptive`` and ``iefc`` baselines from its rows.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.wfsc import (
    EpisodeRecord,
    PairwiseProbing,
    WfscConfig,
    dark_hole_jacobian,
    run_episode,
    synthetic_model,
)
from darkhole_ros.wfsc.adaptive import GainIdentifier, run_adaptive_episode
from darkhole_ros.wfsc.iefc import (
    CALIBRATION_SEED,
    ImplicitEFC,
    calibrate_in_dark_hole,
    require_one_bench,
    run_iefc_episode,
)

from .summary import truth_description

__all__ = ["CONTROLLERS", "ControllerChoice", "EpisodeRunner", "Runner", "RunnerFactory", "RunnerOptions",
           "episode_runner", "evaluate", "summarise", "RESULT_KEYS"]

RESULT_KEYS = ("controller", "seeds", "steps", "contrast", "median", "q25", "q75")

EpisodeRunner = Callable[[int, int, bool], EpisodeRecord]
"""``run(seed, steps, final_estimate)``: resets the bench with ``seed`` and runs one episode."""


def _warn(line: str) -> None:
    print(f"warning: {line}", file=sys.stderr)


class RunnerOptions(NamedTuple):
    """What a runner factory may need besides the bench and the loop's configuration.

    Attributes
    ----------
    policy : Path, optional
        ``rl``: SB3 SAC zip (default: the shipped policy).
    warn : callable
        Receives one line per setting that differs from the policy's training (``rl``).
    who : str
        How the user chose it (``--controller iefc``, ``baseline iefc``; default
        ``controller <name>``): the start of a refusal's message.
    """

    policy: Path | None = None
    warn: Callable[[str], None] = _warn
    who: str = ""


class Runner(NamedTuple):
    """A choice set up on one bench.

    Attributes
    ----------
    run : EpisodeRunner
        Runs one episode.
    calibration_exposures : int
        Exposures its set-up took on the bench (iEFC's calibration; 0 for a controller on the model).
    calibration_per_episode : int
        Exposures it calibrates with before each episode.
    """

    run: EpisodeRunner
    calibration_exposures: int = 0
    calibration_per_episode: int = 0


RunnerFactory = Callable[[Bench, WfscConfig, RunnerOptions], Runner]
"""``factory(bench, config, options)``: what a choice builds once per bench (a loaded policy, a
calibration, a fit that carries over the episodes), and the runner of its episodes."""


class ControllerChoice(NamedTuple):
    """One row of :data:`CONTROLLERS`.

    Attributes
    ----------
    label : str
        What it is (the command-line help, and the result's label with the SNR).
    runner : RunnerFactory
        Builds its :class:`Runner` on a bench.
    estimates : bool
        Whether its episodes record field estimates (``--state-plot`` and ``--save-fits``
        show the last one).
    """

    label: str
    runner: RunnerFactory
    estimates: bool = True


def _estimated_efc(estimator: str) -> RunnerFactory:
    """EFC on the estimates of ``estimator`` (``pwp`` or ``perfect``)."""
    def factory(bench: Bench, config: WfscConfig, options: RunnerOptions) -> Runner:
        return Runner(lambda seed, steps, final: run_episode(bench, estimator, seed, steps, config,
                                                             final_estimate=final))
    return factory


def _policy(bench: Bench, config: WfscConfig, options: RunnerOptions) -> Runner:
    """The SAC policy of ``options.policy``; a warning per setting it was not trained with."""
    from darkhole_ros.rl import PolicyController
    from darkhole_ros.rl.episode import run_policy_episode

    controller = PolicyController.load(options.policy)
    for line in controller.configuration_differences(bench.config, config):
        options.warn(f"not the policy's training set-up: {line}")
    return Runner(lambda seed, steps, final: run_policy_episode(bench, controller, seed, steps, config,
                                                                final))


def _iefc(bench: Bench, config: WfscConfig, options: RunnerOptions) -> Runner:
    """iEFC calibrated once on the bench, on :data:`~darkhole_ros.wfsc.iefc.CALIBRATION_SEED`'s
    aberration (no evaluation seed draws it), with the loop's probes, as ``run_loop`` does."""
    require_one_bench(bench.config, options.who)
    probes = PairwiseProbing(synthetic_model(bench.config), config.pwp).probe_commands
    calibration = calibrate_in_dark_hole(bench, probes, config.iefc, CALIBRATION_SEED)
    controller = ImplicitEFC(calibration, config.iefc.efc())
    return Runner(lambda seed, steps, final: run_iefc_episode(bench, controller, seed, steps),
                  calibration.exposures)


def _adaptive(bench: Bench, config: WfscConfig, options: RunnerOptions) -> Runner:
    """The adaptive model with one gain fit carried over the episodes (a lab's one DM)."""
    identifier = GainIdentifier(dark_hole_jacobian(synthetic_model(bench.config)),
                                config.adaptive.regularisation)
    return Runner(lambda seed, steps, final: run_adaptive_episode(bench, seed, steps, config, identifier))


# --controller choice -> what it is and how it runs in process. The ROS side is the roster
# (``darkhole_ros.roster.CONTROLLERS``: the choices a node serves); every one of them is here too,
# so a run over ROS has its in-process reference. ``efc_perfect`` is EFC with the other
# estimator (``perfect``: the true field instead of PWP's estimate): in process only, since no
# lab has the true field.
CONTROLLERS: dict[str, ControllerChoice] = {
    "efc": ControllerChoice("PWP+EFC", _estimated_efc("pwp")),
    "efc_perfect": ControllerChoice("EFC on the true field (perfect estimation)", _estimated_efc("perfect")),
    "rl": ControllerChoice("SAC policy", _policy),
    "iefc": ControllerChoice("iEFC, calibrated once on the bench", _iefc, estimates=False),
    "adaptive": ControllerChoice("PWP+EFC on the adaptive model (one gain fit over the episodes)", _adaptive),
}


def episode_runner(name: str, bench: Bench, config: WfscConfig, options: RunnerOptions | None = None
                   ) -> Runner:
    """The runner of controller ``name`` (a key of :data:`CONTROLLERS`) on ``bench``.

    Raises
    ------
    ValueError
        On an unknown controller, a policy that cannot be loaded or a bench the choice
        refuses (iEFC on a true DM drawn anew every episode).
    """
    if name not in CONTROLLERS:
        raise ValueError(f"controller: must be one of {sorted(CONTROLLERS)}, got {name!r}")
    options = options or RunnerOptions()
    return CONTROLLERS[name].runner(bench, config, options._replace(who=options.who or f"controller {name}"))


def summarise(contrast: np.ndarray) -> dict[str, list[float]]:
    """Median and 25/75 % quantiles per step of ``(episodes, steps + 1)`` contrasts."""
    q25, median, q75 = np.quantile(contrast, [0.25, 0.5, 0.75], axis=0)
    return {"median": median.tolist(), "q25": q25.tolist(), "q75": q75.tolist()}


def evaluate(bench_config: BenchConfig, wfsc_config: WfscConfig, controller: str, seeds: Iterable[int],
             steps: int | None = None, *, policy: Path | None = None, label: str | None = None,
             final_estimate_of: Callable[[int], bool] = lambda index: False,
             on_episode: Callable[[int, EpisodeRecord, Bench], None] | None = None,
             progress: bool = True) -> dict:
    """Run one episode per seed and summarise them.

    Parameters
    ----------
    controller : str
        A key of :data:`CONTROLLERS`.
    steps : int, optional
        Corrections per episode (``wfsc_config.steps`` when omitted).
    final_estimate_of : callable
        ``index -> bool``: also estimate the field after the last step of that episode.
    on_episode : callable, optional
        Called as ``on_episode(index, record, bench)`` after each episode (figures, FITS).
    progress : bool
        A progress bar on stderr.

    Returns
    -------
    dict
        The result mapping of the module docstring. A ``KeyboardInterrupt`` ends the run
        early with ``aborted: true`` and the finished episodes.
    """
    seeds = list(seeds)
    steps = wfsc_config.steps if steps is None else steps
    bench = Bench(bench_config)
    run = episode_runner(controller, bench, wfsc_config,
                         RunnerOptions(policy=policy, who=f"--controller {controller}")).run
    contrasts, measured = [], []
    aborted = False
    iterator = enumerate(seeds)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, total=len(seeds), desc=controller, unit="episode", file=sys.stderr)
    try:
        for index, seed in iterator:
            record = run(seed, steps, final_estimate_of(index))
            contrasts.append(record.contrast.tolist())
            measured.append(record.measured_contrast.tolist())
            if on_episode is not None:
                on_episode(index, record, bench)
    except KeyboardInterrupt:
        aborted = True
    snr = bench_config.noise.snr
    truth = truth_description(bench_config)
    default_label = f"{CONTROLLERS[controller].label}, SNR {snr:g}" + (f", truth: {truth}" if truth else "")
    result = {"controller": controller, "label": label or default_label,
              "snr": None if math.isinf(snr) else snr, "probe_model": wfsc_config.pwp.probe_model,
              "seeds": seeds[:len(contrasts)], "steps": list(range(steps + 1)),
              "contrast": contrasts, "measured_contrast": measured,
              "wfsc_config": section_to_dict(wfsc_config), "bench_config": section_to_dict(bench_config)}
    if contrasts:
        result.update(summarise(np.array(contrasts)))
    if aborted:
        result["aborted"] = True
    return result
