#!/usr/bin/env python3
"""State figure of a ``run_loop`` run (``make demo``): ``DIR/state.png``::

    .venv/bin/python scripts/demo.py --out results/demo

The logic is :mod:`darkhole_ros.experiments.demo` (``darkhole-demo``).
"""

import sys

from darkhole_ros.experiments.demo import demo_main

if __name__ == "__main__":
    sys.exit(demo_main())
