"""Timing of PWP + EFC in one process: Jacobian build, one full step (5 images +
estimate + command) beside its 5 images alone, a 5-step episode, with 1 and 2 BLAS threads.
Prints, asserts nothing.

    .venv/bin/python scripts/benchmark_wfsc.py [--table FILE]

(``--table``: the README table's rows, :mod:`darkhole_ros.benchmarks.table`).
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.optics import Bench, BenchConfig, load_config
from darkhole_ros.timing import wall_times
from darkhole_ros.wfsc import EFC, PairwiseProbing, WfscConfig, load_wfsc_config, run_episode
from darkhole_ros.wfsc.jacobian import clear_jacobian_cache, model_field_jacobian
from darkhole_ros.wfsc.loop import apply_increment, measure_step

from .table import TABLE_HELP, Row, fragment


def median_ms(function, repeats: int) -> float:
    """Median wall time of ``function()`` in milliseconds."""
    return 1e3 * float(np.median(wall_times(function, repeats)))


def one_step(bench: Bench, pwp: PairwiseProbing, efc: EFC, command: np.ndarray) -> np.ndarray:
    """The loop's step (:func:`darkhole_ros.wfsc.loop.measure_step` then ``apply_increment``)."""
    return apply_increment(bench, command, measure_step(bench, pwp, efc, command, 0).efc_increment)


def measure(bench_config: BenchConfig, config: WfscConfig, threads: int) -> tuple[str, Row]:
    """One line of figures at the current BLAS thread limit, ``threads``, and the table's row:
    the step against its five exposures (``Bench.image`` alone, five times)."""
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
    image_ms = median_ms(lambda: bench.image(flat), 200)
    seeds = iter(range(10**6))
    episode_ms = median_ms(lambda: run_episode(bench, "pwp", next(seeds), 5, config, pwp=pwp, efc=efc), 100)
    line = (f"Jacobian build {jacobian_ms:.1f} ms, PWP+EFC setup (Jacobian + SVD) {setup_ms:.1f} ms, "
            f"one PWP+EFC step {step_ms:.2f} ms (its 5 images alone {5 * image_ms:.2f} ms), 5-step episode "
            f"(reset + 5 steps + final image + noiseless contrasts) {episode_ms:.2f} ms")
    row = Row(f"one PWP+EFC step in process (`{bench_config.coronagraph.model}` {bench_config.precision}: "
              "5 exposures + estimate + command)", step_ms, "ms", "its 5 exposures alone (5 × `Bench.image`)",
              5 * image_ms, str(threads))
    return line, row


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="darkhole-benchmark-wfsc", description=__doc__.splitlines()[0])
    parser.add_argument("--table", type=Path, help=TABLE_HELP)
    args = parser.parse_args(argv)
    bench_config, config = load_config(), load_wfsc_config()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"precision {bench_config.precision}")
    with fragment("wfsc", args.table) as rows:
        for threads in (1, 2):
            with threadpool_limits(limits=threads, user_api="blas"):
                line, row = measure(bench_config, config, threads)
            print(f"{threads} BLAS thread(s): {line}")
            rows.append(row)
    return 0
