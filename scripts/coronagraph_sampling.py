#!/usr/bin/env python3
"""Convergence of the FQPM focal-plane sampling (issue 9): prints the README's tables::

    .venv/bin/python scripts/coronagraph_sampling.py --seeds 0 1 2 3 4

The logic is :mod:`darkhole_ros.experiments.coronagraph_sampling` (``darkhole-coronagraph-sampling``).
"""

import sys

from darkhole_ros.experiments.coronagraph_sampling import sampling_main

if __name__ == "__main__":
    sys.exit(sampling_main())
