#!/usr/bin/env python3
"""SIGKILL the recorder at random moments of run_loop runs; check every finished episode's bag.

    .venv/bin/python scripts/kill_study.py --out results/kill_study --moments 20

The logic is :mod:`darkhole_ros.experiments.kill_study`.
"""

import sys

from darkhole_ros.experiments.kill_study import kill_study_main

if __name__ == "__main__":
    sys.exit(kill_study_main())
