#!/usr/bin/env python3
"""Training curves of the paper's plain formulation beside the paper's end points::

    .venv/bin/python scripts/rl_curve.py docs/rl_training_curve_plain.png \\
        "before the fix=docs/rl_plain_before_fix.csv" "gamma 0=docs/rl_plain_gamma0_step5.csv" \\
        "gamma 0, 4 updates per interaction=docs/rl_plain_utd4.csv"
"""

import sys
from pathlib import Path

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.rl.training import plot_paper_comparison

if __name__ == "__main__":
    parser = OneLineParser(prog="rl_curve", description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="PNG to write")
    parser.add_argument("curves", nargs="+", metavar="LABEL=CSV",
                        help="a run's eval.csv and its legend label (the first is drawn dashed)")
    args = parser.parse_args()
    curves = []
    for curve in args.curves:
        label, _, path = curve.rpartition("=")
        if not label or not Path(path).is_file():
            parser.error(f"{curve}: expected LABEL=CSV with an existing CSV")
        curves.append((label, Path(path)))
    plot_paper_comparison(curves, args.out)
    sys.exit(0)
