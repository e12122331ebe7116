"""A learned controller against PWP+EFC, seed by seed (``darkhole-rl-targets``).

Reads result JSONs of ``scripts/evaluate.py`` on the same seeds and prints, per SNR, the
ratios the RL issues judge a policy by:

- median ratio RL / PWP+EFC per step, and how many episodes are worse than 1.2x;
- the ratio of the contrast *above each episode's floor* (perfect-estimation EFC's final
  contrast for the same seed, the part any controller can still remove) at every step;
- the final contrast under photon noise over the noiseless one.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from darkhole_ros.commandline import OneLineParser

from .outputs import read_results

__all__ = ["excess_ratio", "matched", "rl_targets_main", "targets_table"]


def matched(result: dict, reference: dict) -> tuple[np.ndarray, np.ndarray]:
    """The two results' contrast arrays ``(episodes, steps + 1)`` on their common seeds.

    Raises
    ------
    ValueError
        If they share no seed or their step counts differ.
    """
    common = sorted(set(result["seeds"]) & set(reference["seeds"]))
    if not common or len(result["steps"]) != len(reference["steps"]):
        raise ValueError(f"{result.get('label', 'result')} and {reference.get('label', 'reference')}: "
                         "need common seeds and the same number of steps")
    rows = [np.array([r["contrast"][r["seeds"].index(seed)] for seed in common]) for r in (result, reference)]
    return rows[0], rows[1]


def excess_ratio(policy: np.ndarray, baseline: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """Median over episodes of the baseline's contrast above ``floor`` over the policy's, per step.

    ``floor`` is ``(episodes,)``; an excess at or below 0 counts as 1e-3 of the floor (at
    the floor, below what photon-free contrast can resolve), so a ratio stays finite.
    """
    tiny = 1e-3 * floor[:, None]
    above_policy = np.maximum(policy - floor[:, None], tiny)
    above_baseline = np.maximum(baseline - floor[:, None], tiny)
    return np.median(above_baseline, axis=0) / np.median(above_policy, axis=0)


def targets_table(pairs: Sequence[tuple[str, dict, dict]], floor_result: dict,
                  noiseless_policy: dict | None = None) -> str:
    """Markdown table: one block of rows per ``(snr label, policy result, baseline result)``."""
    steps = len(floor_result["steps"])
    header = ["SNR", "figure", *(f"step {s}" if s == 0 else str(s) for s in range(steps))]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, policy_result, baseline_result in pairs:
        policy, baseline = matched(policy_result, baseline_result)
        _, perfect = matched(policy_result, floor_result)
        floor = perfect[:, -1]
        ratio = np.median(policy, axis=0) / np.median(baseline, axis=0)
        worse = np.sum(policy > 1.2 * baseline, axis=0)
        gain = excess_ratio(policy, baseline, floor)
        rows = [("median RL / PWP+EFC", [f"{v:.3g}" for v in ratio]),
                ("episodes RL > 1.2x PWP+EFC", [str(int(v)) for v in worse]),
                ("PWP+EFC / RL above the floor", [f"{v:.3g}" for v in gain])]
        if noiseless_policy is not None and policy_result is not noiseless_policy:
            clean, _ = matched(noiseless_policy, policy_result)
            final = float(np.median(policy[:, -1]) / np.median(clean[:, -1]))
            rows.append(("final RL / noiseless RL", [""] * (steps - 1) + [f"{final:.3g}"]))
        for name, values in rows:
            lines.append("| " + " | ".join([label, name, *values]) + " |")
    return "\n".join(lines)


def rl_targets_main(argv: list[str] | None = None) -> int:
    """``darkhole-rl-targets``: print :func:`targets_table` for result JSONs."""
    parser = OneLineParser(prog="darkhole-rl-targets", description=__doc__.splitlines()[0])
    parser.add_argument("--floor", type=Path, required=True, help="perfect-estimation EFC result JSON")
    parser.add_argument("--pair", nargs=3, action="append", required=True, metavar=("SNR", "RL", "EFC"),
                        help="an SNR label, the policy's and PWP+EFC's result JSONs (repeatable)")
    parser.add_argument("--out", type=Path, help="also write the table here (.md)")
    args = parser.parse_args(argv)
    try:
        paths = [args.floor] + [Path(p) for _, *pair in args.pair for p in pair]
        results = dict(zip(map(str, paths), read_results(paths, ("seeds", "steps", "contrast")), strict=True))
        pairs = [(label, results[str(Path(rl))], results[str(Path(efc))]) for label, rl, efc in args.pair]
        table = targets_table(pairs, results[str(args.floor)], noiseless_policy=pairs[0][1])
    except ValueError as error:
        parser.error(str(error))
    print(table)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table + "\n")
    return 0
