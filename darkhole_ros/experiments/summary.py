"""Tables of evaluation results (the JSON that ``scripts/evaluate.py --out`` writes)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import BenchConfig
from darkhole_ros.optics.config import TruthConfig

__all__ = ["contrast_table", "result_name", "step_table", "truth_description"]

_MODEL_TRUTH = section_to_dict(TruthConfig())
_HOW_DRAWN = ("randomise", "seed")  # how a truth is drawn: alone they leave the bench its model


def _value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return str(value)


def truth_description(bench_config: BenchConfig | Mapping[str, Any] | None,
                      leave_out: Sequence[str] = ()) -> str:
    """``"gain_rms 0.1, drift_rms 0.001"``: how the bench differs from its model; ``""`` when it is the model.

    ``bench_config`` is a configuration or its mapping (a result's ``bench_config``);
    ``leave_out`` names truth fields stated elsewhere (a robustness level).
    """
    if dataclasses.is_dataclass(bench_config):
        bench_config = section_to_dict(bench_config)
    truth = (bench_config or {}).get("truth", {})
    differing = [name for name, value in truth.items()
                 if name not in leave_out and _MODEL_TRUTH.get(name) != value]
    if all(name in _HOW_DRAWN for name in differing):
        return ""
    return ", ".join(f"{name} {_value(truth[name])}" for name in differing)


def result_name(result: Mapping[str, Any]) -> str:
    """A result's label, with its truth (``", truth: gain_rms 0.1"``) when the bench was not the model."""
    name = result.get("label", result["controller"])
    truth = truth_description(result.get("bench_config"))
    return f"{name}, truth: {truth}" if truth and "truth:" not in name else name


def contrast_table(results: Sequence[dict], stats: Sequence[str] = ("median", "q25", "q75")) -> str:
    """Markdown table: one row per result and statistic, one column per correction step.

    The coronagraph model and SNR of each run are columns and a bench that is not its model
    is named in the first (:func:`result_name`), so a table never mixes configurations silently.
    """
    steps = max((r["steps"] for r in results), key=len)
    header = ["controller", "coronagraph", "SNR", "stat", *(f"step {s}" if s == 0 else str(s) for s in steps)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for result in results:
        coronagraph = result.get("bench_config", {}).get("coronagraph", {}).get("model", "?")
        snr = "inf" if result.get("snr") is None else f"{result['snr']:g}"
        for stat in stats:
            values = [f"{value:.2g}" for value in result[stat]]
            lines.append("| " + " | ".join([result_name(result), coronagraph, snr, stat,
                                            *values]) + " |")
    return "\n".join(lines)


def step_table(result: dict) -> str:
    """A short labelled table of one result: median and 25/75 % quantiles per step."""
    aborted = " (aborted)" if result.get("aborted") else ""
    lines = [f"{result_name(result)}: dark-hole contrast over "
             f"{len(result['contrast'])} episodes{aborted}",
             f"{'step':>4}  {'median':>9}  {'q25':>9}  {'q75':>9}"]
    for step, median, q25, q75 in zip(result["steps"], result["median"], result["q25"], result["q75"],
                                      strict=True):
        lines.append(f"{step:>4}  {median:>9.2e}  {q25:>9.2e}  {q75:>9.2e}")
    return "\n".join(lines)
