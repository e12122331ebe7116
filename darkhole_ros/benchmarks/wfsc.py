"""Timing of PWP + EFC in one process: Jacobian build, one full step (5 images +
estimate + command), a 5-step episode, with 1 and 2 BLAS threads. Prints, asserts nothing.

    .venv/bin/python scripts/benchmark_wfsc.py
"""

from __future__ import annotations

import os
import platform

import numpy as np
from threadpoolctl import threadpool_limits

from darkhole_ros.optics import Bench, load_config
from darkhole_ros.timing import wall_times
from darkhole_ros.wfsc import EFC, PairwiseProbing, load_wfsc_config, run_episode
from darkhole_ros.wfsc.jacobian import clear_jacobian_cache, model_field_jacobian
from darkhole_ros.wfsc.loop import apply_increment, measure_step


def median_ms(function, repeats: int) -> float:
    """Median wall time of ``function()`` in milliseconds."""
    return 1e3 * float(np.median(wall_times(function, repeats)))


def one_step(bench: Bench, pwp: PairwiseProbing, efc: EFC, command: np.ndarray) -> np.ndarray:
    """The loop's step (:func:`darkhole_ros.wfsc.loop.measure_step` then ``apply_increment``)."""
    return apply_increment(bench, command, measure_step(bench, pwp, efc, command, 0).efc_increment)


def measure(bench_config, config) -> str:
    """One line of figures at the current BLAS thread limit."""
    model = Bench(bench_config)

    def build_jacobian() -> None:
        clear_jacobian_cache(model)
        model_field_jacobian(model)

    jacobian_ms = median_ms(build_jacobian, 20)
    setup_ms = median_ms(lambda: (PairwiseProbing(model, config.pwp), EFC(model, config.efc)), 10)
    pwp, efc = PairwiseProbing(model, config.pwp), EFC(model, config.efc)
    bench = Bench(bench_config)
    bench.reset(seed=0)
    flat = np.zeros(bench.n_actuators)
    step_ms = median_ms(lambda: one_step(bench, pwp, efc, flat), 200)
    seeds = iter(range(10**6))
    episode_ms = median_ms(lambda: run_episode(bench, "pwp", next(seeds), 5, config, pwp=pwp, efc=efc), 100)
    return (f"Jacobian build {jacobian_ms:.1f} ms, PWP+EFC setup (Jacobian + SVD) {setup_ms:.1f} ms, "
            f"one PWP+EFC step {step_ms:.2f} ms, 5-step episode (reset + 5 steps + final image "
            f"+ true contrasts) {episode_ms:.2f} ms")


def main() -> int:
    bench_config, config = load_config(), load_wfsc_config()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"precision {bench_config.precision}")
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            print(f"{threads} BLAS thread(s): {measure(bench_config, config)}")
    return 0
