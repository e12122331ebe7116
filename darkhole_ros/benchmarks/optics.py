"""Time the simulated bench against its own matrix products: one image, and batches of 64
and 1024 commands, for each coronagraph model, precision and 1 and 2 BLAS threads.

``products`` times exactly the matrix products the call computes, recorded from the bench
(:func:`darkhole_ros.optics.stacks.recording`) and replayed alone on pre-allocated
operands and outputs, same shapes, dtypes and thread count; ``ratio`` is the call's
time over theirs, 1 when nothing but the products costs. Best of interleaved repeats;
asserts nothing. Run with ``make benchmark`` or
``.venv/bin/python scripts/benchmark_optics.py [--models fqpm] [--precisions single] [--table FILE]``
(``--table``: the README table's rows, :mod:`darkhole_ros.benchmarks.table`).
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.optics import Bench, BenchConfig, load_config
from darkhole_ros.optics.config import CORONAGRAPH_MODELS
from darkhole_ros.optics.stacks import recording
from darkhole_ros.timing import wall_times

from .table import TABLE_HELP, Row, cpu_name, fragment

# (case, batch size, calls per timing, rounds): rounds alternate the call and its products.
CASES = (("one image", None, 200, 5), ("batch 64", 64, 5, 4), ("batch 1024", 1024, 1, 3))
TARGET = 1.3
"""Issue 24's bound on the ``fqpm`` single-precision image over its products, one image and batched."""


def replay(products: list[tuple[np.ndarray, np.ndarray]]) -> Callable[[], None]:
    """A call that computes the recorded ``products`` again, in order, into pre-allocated
    outputs.

    Products of one signature (shapes, strides, dtypes: the same product in every chunk of
    a batch) reuse the first one's operands, as the bench reuses its work arrays; replaying
    every chunk's own copies would read them all from memory instead.
    """
    def signature(a: np.ndarray, b: np.ndarray) -> tuple:
        return a.shape, a.strides, a.dtype, b.shape, b.strides, b.dtype

    first: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for a, b in products:
        first.setdefault(signature(a, b), (a, b, np.matmul(a, b)))
    operands = [first[signature(a, b)] for a, b in products]

    def call() -> None:
        for a, b, out in operands:
            np.matmul(a, b, out=out)
    return call


def describe(products: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """``(80x80)@(80x80) complex64 x2, ...``: the recorded products, repeats counted."""
    def shape(array: np.ndarray) -> str:
        return "x".join(map(str, array.shape))

    counted = Counter(f"({shape(a)})@({shape(b)}) {np.result_type(a, b)}" for a, b in products)
    return ", ".join(name if count == 1 else f"{name} x{count}" for name, count in counted.items())


def recorded(call: Callable[[], object]) -> tuple[Callable[[], None], str]:
    """The :func:`replay` of the matrix products one ``call`` computes, and their
    :func:`describe`."""
    with recording() as products:
        call()
    return replay(products), describe(products)


def best_pair(call: Callable[[], object], products: Callable[[], None], repeats: int,
              rounds: int) -> tuple[float, float]:
    """Best wall times [s] of ``call`` and of ``products``, timed in alternating rounds."""
    call_best = products_best = np.inf
    for _ in range(rounds):
        call_best = min(call_best, float(wall_times(call, repeats).min()))
        products_best = min(products_best, float(wall_times(products, repeats).min()))
    return call_best, products_best


def time_bench(bench: Bench, threads: int, rng: np.random.Generator
               ) -> tuple[list[tuple[str, float, float]], str]:
    """``(case, seconds per image, its products' seconds per image)`` of each case, and
    the products of one image (:func:`describe`)."""
    rows, one_image = [], ""
    with threadpool_limits(threads):
        for case, batch, repeats, rounds in CASES:
            if batch is None:
                command = rng.normal(scale=5e-9, size=bench.n_actuators)
                call, per = (lambda c=command: bench.image(c)), 1
            else:
                commands = rng.normal(scale=5e-9, size=(batch, bench.n_actuators))
                call, per = (lambda c=commands: bench.images(c)), batch
            products, described = recorded(call)
            one_image = one_image or described
            elapsed, floor = best_pair(call, products, repeats, rounds)
            rows.append((case, elapsed / per, floor / per))
    return rows, one_image


def benchmark(config: BenchConfig, models: list[str], precisions: list[str], threads: list[int]) -> list[Row]:
    """Print the timings of each model, precision and thread count (one line per case, then the
    products of one image of each model and precision) and return them as table rows.

    Parameters
    ----------
    config : BenchConfig
        The bench configuration whose ``coronagraph.model`` and ``precision`` are varied.
    models, precisions : list of str
        The coronagraph models and precisions (``single``, ``double``) to time.
    threads : list of int
        The BLAS thread limits to time each at.

    Returns
    -------
    list of Row
        Per image against its own matrix products, in the printed order; ``fqpm`` single
        precision carries :data:`TARGET`.
    """
    print("products: the call's own matrix products alone; ratio: per image / products")
    print(f"{'model':>9} {'precision':>9} {'threads':>7} {'case':>11} {'per image [us]':>15} "
          f"{'products [us]':>14} {'ratio':>6} {'images/s':>9}")
    rng = np.random.default_rng(0)
    described, table = {}, []
    for model in models:
        for precision in precisions:
            bench = Bench(config.replace(**{"coronagraph.model": model, "precision": precision}))
            bench.reset(seed=0)
            for limit in threads:
                rows, described[model, precision] = time_bench(bench, limit, rng)
                for case, elapsed, floor in rows:
                    print(f"{model:>9} {precision:>9} {limit:>7} {case:>11} {elapsed * 1e6:>15.1f} "
                          f"{floor * 1e6:>14.1f} {elapsed / floor:>6.2f} {1 / elapsed:>9.0f}")
                    figure = f"`{model}` {precision}, {case}" + ("" if case == "one image" else ", per image")
                    target = TARGET if (model, precision) == ("fqpm", "single") else None
                    table.append(Row(figure, elapsed * 1e6, "µs", "its matrix products", floor * 1e6,
                                     str(limit), target))
    for (model, precision), products in described.items():
        print(f"products of one image, {model} {precision}: {products}")
    return table


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="darkhole-benchmark-optics", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="default: the shipped config/bench.yaml")
    parser.add_argument("--models", nargs="+", choices=CORONAGRAPH_MODELS, default=list(CORONAGRAPH_MODELS))
    parser.add_argument("--precisions", nargs="+", choices=("single", "double"), default=["single", "double"])
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--table", type=Path, help=TABLE_HELP)
    args = parser.parse_args(argv)
    config = load_config(args.config)
    blas = ", ".join(f"{i['internal_api']} {i.get('version', '')}" for i in threadpool_info())
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; BLAS: {blas}")
    with fragment("optics", args.table) as rows:
        rows += benchmark(config, args.models, args.precisions, args.threads)
    return 0
