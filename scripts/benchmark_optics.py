#!/usr/bin/env python3
"""Time the simulated bench: one image, and batches of 64 and 1024 commands.

Prints figures for 1 and 2 BLAS threads side by side; asserts nothing. Run with
``make benchmark`` or ``.venv/bin/python scripts/benchmark_optics.py [--model physical]``.
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from darkhole_ros.optics import Bench, load_config
from darkhole_ros.timing import wall_times


def best_time(call, repeats: int) -> float:
    """Best wall time of ``call()`` over ``repeats`` runs [s] (after one warm-up)."""
    return float(wall_times(call, repeats).min())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", default="config/bench.yaml")
    parser.add_argument("--model", choices=("ideal", "physical"), default="ideal")
    parser.add_argument("--precision", choices=("single", "double"), default=None)
    args = parser.parse_args()
    changes = {"coronagraph.model": args.model}
    if args.precision:
        changes["precision"] = args.precision
    bench = Bench(load_config(args.config).replace(**changes))
    bench.reset(seed=0)
    rng = np.random.default_rng(0)
    blas = ", ".join(f"{i['internal_api']} {i.get('version', '')}" for i in threadpool_info())
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; BLAS: {blas}")
    print(f"model: {args.model}, precision: {bench.config.precision}")
    print(f"{'threads':>7} {'case':>14} {'per image [us]':>15} {'images/s':>10}")
    for threads in (1, 2):
        with threadpool_limits(threads):
            command = rng.normal(scale=5e-9, size=bench.n_actuators)
            single = best_time(lambda c=command: bench.image(c), 300)
            print(f"{threads:>7} {'one image':>14} {single * 1e6:>15.1f} {1 / single:>10.0f}")
            for batch in (64, 1024):
                commands = rng.normal(scale=5e-9, size=(batch, bench.n_actuators))
                elapsed = best_time(lambda c=commands: bench.images(c), 20 if batch == 64 else 5) / batch
                print(f"{threads:>7} {f'batch {batch}':>14} {elapsed * 1e6:>15.1f} {1 / elapsed:>10.0f}")


if __name__ == "__main__":
    main()
