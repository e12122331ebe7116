#!/usr/bin/env python3
"""PWP+EFC baselines on a bench that is not its model (issue 13): table and figure.

    .venv/bin/python scripts/robustness.py --perturbation dm_shift --levels 0 0.05 0.1 0.2 \\
        --seeds 12 --table results/robustness/dm_shift.md --plot results/robustness/dm_shift.png
"""

from pathlib import Path

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.experiments.figures import FIGURE_SUFFIXES
from darkhole_ros.experiments.outputs import check_output_file
from darkhole_ros.experiments.robustness import (
    BASELINES,
    PERTURBATIONS,
    format_robustness_table,
    plot_robustness,
    robustness_study,
)
from darkhole_ros.optics import load_config
from darkhole_ros.wfsc import load_wfsc_config

if __name__ == "__main__":
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--perturbation", choices=sorted(PERTURBATIONS), required=True)
    parser.add_argument("--levels", type=float, nargs="+", required=True)
    parser.add_argument("--seeds", type=int, default=12, help="seeds 0..N-1")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--baselines", nargs="+", choices=BASELINES, default=list(BASELINES))
    parser.add_argument("--bench-config", type=Path)
    parser.add_argument("--table", type=Path, help="markdown table (.md)")
    parser.add_argument("--plot", type=Path, help="figure (.png/.pdf/.svg)")
    args = parser.parse_args()
    try:
        if args.seeds < 1 or args.steps < 1:
            raise ValueError("--seeds and --steps: must be >= 1")
        check_output_file(args.table, "--table", (".md",))
        check_output_file(args.plot, "--plot", FIGURE_SUFFIXES)
        rows = robustness_study(load_config(args.bench_config), load_wfsc_config(), args.perturbation,
                                args.levels, range(args.seeds), args.steps, args.baselines)
    except ValueError as error:
        parser.error(str(error))
    table = format_robustness_table(rows, args.seeds)
    print(table)
    if args.table is not None:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        args.table.write_text(table + "\n")
    if args.plot is not None:
        plot_robustness(rows, args.plot, args.seeds)
