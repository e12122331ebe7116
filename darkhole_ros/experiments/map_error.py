"""What a learnt map's error costs in each action basis (issue 19, rung c): ``darkhole-map-error``.

A linear actor that learnt the identity on the observed EFC increment up to a relative error
``E`` makes the increment of :func:`darkhole_ros.rl.diagnostics.map_error_cost` at every
step. This study draws random ``E`` (Gaussian entries of standard deviation
``eps / sqrt(n_act)``, so that ``|E x| ~ eps |x|`` for any ``x``), the same draws for both
action bases (``rl.action_basis``), and reports the held-out median contrast per step against
PWP+EFC's. No training: it isolates what the basis does to an imperfect map.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.outputs import check_output_file, write_text
from darkhole_ros.rl import DarkHoleEnv
from darkhole_ros.rl.config import ACTION_BASES, RLConfig, load_rl_config
from darkhole_ros.rl.diagnostics import map_error_cost

__all__ = ["map_error_main", "map_error_study", "map_error_table"]


def map_error_study(rl_config: RLConfig, errors: Sequence[float], draws: int,
                    seeds: Sequence[int]) -> dict[tuple[str, float], np.ndarray]:
    """Median contrast per step, pooled over ``draws`` error maps x ``seeds``, for each action
    basis and each ``eps`` of ``errors`` (plain formulation; ``eps = 0``: PWP+EFC)."""
    results = {}
    for basis in ACTION_BASES:
        env = DarkHoleEnv(rl_config=rl_config.replace(formulation="plain", action_basis=basis))
        n_act = env.bench.n_actuators
        for eps in errors:
            maps = [np.random.default_rng(draw).normal(0.0, eps / np.sqrt(n_act), (n_act, n_act))
                    for draw in range(draws if eps > 0 else 1)]
            episodes = np.concatenate([map_error_cost(env, error, seeds) for error in maps])
            results[(basis, eps)] = np.median(episodes, axis=0)
    return results


def map_error_table(results: dict[tuple[str, float], np.ndarray], command: str) -> str:
    """Markdown: one row per basis and error, the median per step and its ratio to PWP+EFC's."""
    reference = results[(ACTION_BASES[0], 0.0)]
    steps = len(reference) - 1
    header = ["action basis", "map error eps", *(f"step {t}" for t in range(1, steps + 1))]
    lines = ["# What a learnt map's error costs in each action basis", "",
             f"Made by `{command}` (`darkhole_ros/experiments/map_error.py`). Each step makes the increment "
             "of a linear actor whose map on the observed EFC increment is the identity plus a random "
             "relative error `E` (entries N(0, eps^2 / 62), the same draws in both bases); median noiseless "
             "contrast over the draws and the held-out seeds, and in brackets its ratio to PWP+EFC's "
             "(eps 0, identical in both bases to rounding).", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (basis, eps), medians in results.items():
        cells = [f"{c:.2g} ({c / r:.3g})" for c, r in zip(medians[1:], reference[1:], strict=True)]
        lines.append(f"| {basis} | {eps:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def map_error_main(argv: Sequence[str] | None = None) -> int:
    """``darkhole-map-error`` / ``scripts/map_error.py``: 2 after one line on a bad argument."""
    parser = OneLineParser(prog="darkhole-map-error", description=__doc__.splitlines()[0])
    parser.add_argument("--errors", type=float, nargs="+", default=[0.0, 0.01, 0.03, 0.1],
                        help="relative map errors eps (0: PWP+EFC itself)")
    parser.add_argument("--draws", type=int, default=3, help="random error maps per eps")
    parser.add_argument("--seeds", type=int, default=20, help="held-out aberrations (seeds 0..N-1)")
    parser.add_argument("--rl-config", type=Path, help="RL file (default: config/rl.yaml); its stroke "
                        "and field_regularisation are used, its formulation and basis replaced")
    parser.add_argument("--table", type=Path, help="write the Markdown table here")
    args = parser.parse_args(argv)
    try:
        check_output_file(args.table, "--table", (".md",))
        if args.draws < 1 or args.seeds < 1:
            raise ValueError("--draws and --seeds: must be >= 1")
        if any(not (0.0 <= eps < 1.0) for eps in args.errors):
            raise ValueError(f"--errors: each must be in [0, 1), got {args.errors}")
        rl_config = load_rl_config(args.rl_config)
    except ValueError as error:
        parser.error(str(error))
    errors = sorted({0.0, *args.errors})
    results = map_error_study(rl_config, errors, args.draws, range(args.seeds))
    command = " ".join(["darkhole-map-error", *(argv if argv is not None else [])])
    table = map_error_table(results, command)
    print(table, end="")
    if args.table is not None:
        write_text(args.table, table)
    return 0
