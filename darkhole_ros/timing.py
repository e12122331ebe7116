"""Wall-clock timing shared by the benchmark scripts (``scripts/benchmark_*.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

__all__ = ["wall_times"]


def wall_times(call: Callable[[], object], repeats: int, warmup: int = 1) -> np.ndarray:
    """``(repeats,)`` wall times [s] of ``call()``, after ``warmup`` untimed calls."""
    if repeats < 1 or warmup < 0:
        raise ValueError(f"wall_times: need repeats >= 1 and warmup >= 0, got {repeats}, {warmup}")
    for _ in range(warmup):
        call()
    times = np.empty(repeats)
    for index in range(repeats):
        start = time.perf_counter()
        call()
        times[index] = time.perf_counter() - start
    return times
