"""Time the simulated bench: one image, and batches of 64 and 1024 commands.

Prints figures for 1 and 2 BLAS threads side by side; asserts nothing. Run with
``make benchmark`` or ``.venv/bin/python scripts/benchmark_optics.py [--models fqpm ideal]``.
"""

from __future__ import annotations

import os
import platform

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.optics import Bench, load_config
from darkhole_ros.optics.config import CORONAGRAPH_MODELS
from darkhole_ros.timing import wall_times


def best_time(call, repeats: int) -> float:
    """Best wall time of ``call()`` over ``repeats`` runs [s] (after one warm-up)."""
    return float(wall_times(call, repeats).min())


def time_model(config, model: str, threads: int) -> dict[str, float]:
    """Best seconds per image of one image, batch 64 and batch 1024 for ``model``."""
    bench = Bench(config.replace(**{"coronagraph.model": model}))
    bench.reset(seed=0)
    rng = np.random.default_rng(0)
    command = rng.normal(scale=5e-9, size=bench.n_actuators)
    with threadpool_limits(threads):
        times = {"one image": best_time(lambda: bench.image(command), 300)}
        for batch, repeats in ((64, 20), (1024, 5)):
            commands = rng.normal(scale=5e-9, size=(batch, bench.n_actuators))
            times[f"batch {batch}"] = best_time(lambda c=commands: bench.images(c), repeats) / batch
    return times


def main() -> int:
    parser = OneLineParser(prog="darkhole-benchmark-optics", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="default: the shipped config/bench.yaml")
    parser.add_argument("--models", nargs="+", choices=CORONAGRAPH_MODELS, default=list(CORONAGRAPH_MODELS))
    parser.add_argument("--precision", choices=("single", "double"), default=None)
    args = parser.parse_args()
    config = load_config(args.config)
    if args.precision:
        config = config.replace(precision=args.precision)
    blas = ", ".join(f"{i['internal_api']} {i.get('version', '')}" for i in threadpool_info())
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; BLAS: {blas}")
    print(f"precision: {config.precision}; ratio: per-image time / the first model's, same run")
    print(f"{'model':>9} {'threads':>7} {'case':>11} {'per image [us]':>15} {'images/s':>10} {'ratio':>6}")
    for threads in (1, 2):
        baseline = None
        for model in args.models:
            times = time_model(config, model, threads)
            baseline = baseline or times
            for case, elapsed in times.items():
                print(f"{model:>9} {threads:>7} {case:>11} {elapsed * 1e6:>15.1f} {1 / elapsed:>10.0f} "
                      f"{elapsed / baseline[case]:>6.2f}")
    return 0
