#!/usr/bin/env python3
"""Wavefront-control baselines on a bench that is not its model (issues 13, 20): table, figures, JSON::

    .venv/bin/python scripts/robustness.py --perturbation dm_shift --levels 0 0.05 0.1 0.2 \\
        --seeds 12 --table results/robustness/dm_shift.md --plot results/robustness/dm_shift.png \\
        --step-plot results/robustness/dm_shift_steps.png --json results/robustness/dm_shift.json

The logic is :mod:`darkhole_ros.experiments.robustness` (``darkhole-robustness``).
"""

import sys

from darkhole_ros.experiments.robustness import robustness_main

if __name__ == "__main__":
    sys.exit(robustness_main())
