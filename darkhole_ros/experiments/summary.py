"""Tables of evaluation results (the JSON that ``scripts/evaluate.py --out`` writes)."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["contrast_table", "step_table"]


def contrast_table(results: Sequence[dict], stats: Sequence[str] = ("median", "q25", "q75")) -> str:
    """Markdown table: one row per result and statistic, one column per correction step.

    The coronagraph model and SNR of each run are columns, so a table never mixes
    configurations silently.
    """
    steps = max((r["steps"] for r in results), key=len)
    header = ["controller", "coronagraph", "SNR", "stat", *(f"step {s}" if s == 0 else str(s) for s in steps)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for result in results:
        coronagraph = result.get("bench_config", {}).get("coronagraph", {}).get("model", "?")
        snr = "inf" if result.get("snr") is None else f"{result['snr']:g}"
        for stat in stats:
            values = [f"{value:.2g}" for value in result[stat]]
            lines.append("| " + " | ".join([result.get("label", result["controller"]), coronagraph, snr, stat,
                                            *values]) + " |")
    return "\n".join(lines)


def step_table(result: dict) -> str:
    """A short labelled table of one result: median and 25/75 % quantiles per step."""
    aborted = " (aborted)" if result.get("aborted") else ""
    lines = [f"{result.get('label', result['controller'])}: dark-hole contrast over "
             f"{len(result['contrast'])} episodes{aborted}",
             f"{'step':>4}  {'median':>9}  {'q25':>9}  {'q75':>9}"]
    for step, median, q25, q75 in zip(result["steps"], result["median"], result["q25"], result["q75"],
                                      strict=True):
        lines.append(f"{step:>4}  {median:>9.2e}  {q25:>9.2e}  {q75:>9.2e}")
    return "\n".join(lines)
