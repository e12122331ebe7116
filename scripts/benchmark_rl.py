#!/usr/bin/env python3
"""Time the shipped RL policy beside one PWP+EFC step, 1 and 2 threads (darkhole_ros.benchmarks.rl)."""

import sys

from darkhole_ros.benchmarks.rl import main

if __name__ == "__main__":
    sys.exit(main())
