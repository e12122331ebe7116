#!/usr/bin/env python3
"""Time PWP + EFC in one process: Jacobian, one step, one episode, 1 and 2 BLAS threads
(darkhole_ros.benchmarks.wfsc)."""

import sys

from darkhole_ros.benchmarks.wfsc import main

if __name__ == "__main__":
    sys.exit(main())
