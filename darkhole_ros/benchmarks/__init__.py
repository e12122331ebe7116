"""Benchmarks: side-by-side timings printed by ``make benchmark`` (they assert nothing)."""
