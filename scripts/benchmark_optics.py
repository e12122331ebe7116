#!/usr/bin/env python3
"""Time the simulated bench's three coronagraph models, 1 and 2 BLAS threads
(darkhole_ros.benchmarks.optics)."""

import sys

from darkhole_ros.benchmarks.optics import main

if __name__ == "__main__":
    sys.exit(main())
