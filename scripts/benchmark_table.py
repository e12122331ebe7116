#!/usr/bin/env python3
"""Put the benchmarks' JSON fragments (scripts/benchmark_*.py --table FILE) into README.md's
marked performance table (darkhole_ros.benchmarks.table)."""

import sys

from darkhole_ros.benchmarks.table import main

if __name__ == "__main__":
    sys.exit(main())
