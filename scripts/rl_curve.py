#!/usr/bin/env python3
"""The plain run's training curve beside the earlier run's and the paper's end points::

    .venv/bin/python scripts/rl_curve.py runs/plain/eval.csv docs/rl_plain_before_fix.csv \\
        docs/rl_training_curve_plain.png
"""

import sys
from pathlib import Path

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.rl.training import plot_paper_comparison

if __name__ == "__main__":
    parser = OneLineParser(prog="rl_curve", description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="eval.csv of the run")
    parser.add_argument("before", type=Path, help="eval.csv of the earlier run")
    parser.add_argument("out", type=Path, help="PNG to write")
    args = parser.parse_args()
    for path in (args.run, args.before):
        if not path.is_file():
            parser.error(f"{path}: no such file")
    plot_paper_comparison(args.run, args.before, args.out)
    sys.exit(0)
