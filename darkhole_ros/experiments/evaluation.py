"""In-process evaluation: N episodes of one controller on matched aberrations.

Episode ``i`` uses seed ``seeds[i]`` for every controller, so the same seed gives the same
aberration (the paper's matched comparison). The result is a JSON-ready mapping:
``controller``, ``label``, ``snr``, ``seeds``, ``steps`` (0..N), ``contrast`` (N+1 noiseless
dark-hole contrasts per episode, step 0 before correction), ``measured_contrast`` (from the
science images), ``median``/``q25``/``q75`` per step, the configurations used, and
``aborted`` when it was interrupted (then it holds the episodes that finished).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.wfsc import EpisodeRecord, WfscConfig, run_episode

from .summary import truth_description

__all__ = ["CONTROLLERS", "EpisodeRunner", "episode_runner", "evaluate", "summarise", "RESULT_KEYS"]

# name -> what it is (the command-line help)
CONTROLLERS = {"efc": "PWP+EFC", "perfect": "EFC on the true field (perfect estimation)", "rl": "SAC policy"}
RESULT_KEYS = ("controller", "seeds", "steps", "contrast", "median", "q25", "q75")

EpisodeRunner = Callable[[int, int, bool], EpisodeRecord]
"""``run(seed, steps, final_estimate)``: resets the bench with ``seed`` and runs one episode."""


def episode_runner(name: str, bench: Bench, config: WfscConfig, policy: Path | None = None,
                   warn: Callable[[str], None] = lambda line: print(f"warning: {line}", file=sys.stderr)
                   ) -> EpisodeRunner:
    """The episode runner of controller ``name`` (a key of :data:`CONTROLLERS`).

    Parameters
    ----------
    policy : Path, optional
        ``rl``: SB3 SAC zip (default: the shipped policy).
    warn : callable
        Receives one line per setting that differs from the policy's training (``rl``).

    Raises
    ------
    ValueError
        On an unknown controller or a policy that cannot be loaded.
    """
    if name in ("efc", "perfect"):
        estimator = "pwp" if name == "efc" else "perfect"
        return lambda seed, steps, final: run_episode(bench, estimator, seed, steps, config,
                                                      final_estimate=final)
    if name == "rl":
        from darkhole_ros.rl import PolicyController
        from darkhole_ros.rl.episode import run_policy_episode

        controller = PolicyController.load(policy)
        for line in controller.configuration_differences(bench.config, config):
            warn(f"not the policy's training set-up: {line}")
        return lambda seed, steps, final: run_policy_episode(bench, controller, seed, steps, config, final)
    raise ValueError(f"controller: must be one of {sorted(CONTROLLERS)}, got {name!r}")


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
    run = episode_runner(controller, bench, wfsc_config, policy)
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
    default_label = f"{CONTROLLERS[controller]}, SNR {snr:g}" + (f", truth: {truth}" if truth else "")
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
