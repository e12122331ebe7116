#!/usr/bin/env python3
"""PWP+EFC baselines on a bench that is not its model (issue 13): table and figure::

    .venv/bin/python scripts/robustness.py --perturbation dm_shift --levels 0 0.05 0.1 0.2 \\
        --seeds 12 --table results/robustness/dm_shift.md --plot results/robustness/dm_shift.png

The logic is :mod:`darkhole_ros.experiments.robustness` (``darkhole-robustness``).
"""

import sys

from darkhole_ros.experiments.robustness import robustness_main

if __name__ == "__main__":
    sys.exit(robustness_main())
