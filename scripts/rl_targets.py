#!/usr/bin/env python3
"""A learned controller against PWP+EFC, seed by seed (issue 11's figures)::

    .venv/bin/python scripts/rl_targets.py --floor results/rl/perfect_snrinf.json \\
        --pair inf results/rl/rl_snrinf.json results/rl/efc_snrinf.json

The logic is :mod:`darkhole_ros.experiments.rl_targets` (``darkhole-rl-targets``).
"""

import sys

from darkhole_ros.experiments.rl_targets import rl_targets_main

if __name__ == "__main__":
    sys.exit(rl_targets_main())
