#!/usr/bin/env python3
"""Time the simulated bench's coronagraph models and precisions on 1 and 2 BLAS threads,
each call beside its own matrix products timed alone (darkhole_ros.benchmarks.optics)."""

import sys

from darkhole_ros.benchmarks.optics import main

if __name__ == "__main__":
    sys.exit(main())
