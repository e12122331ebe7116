#!/usr/bin/env python3
"""State figure of a ``run_loop.py`` run (``make demo``): ``DIR/state.png``.

    .venv/bin/python scripts/demo.py --out results/demo
"""

from pathlib import Path

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.experiments.demo import demo_figure

if __name__ == "__main__":
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/demo"), help="run_loop.py output folder")
    try:
        print(demo_figure(parser.parse_args().out))
    except ValueError as error:
        parser.error(str(error))
