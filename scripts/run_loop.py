#!/usr/bin/env python3
"""Run N closed-loop episodes through ROS 2, every node a separate process::

    .venv/bin/python scripts/run_loop.py --controller efc --episodes 3 --seed-start 0 --out results/ros_efc

The logic is :mod:`darkhole_ros.experiments.ros_run` (``darkhole-run-loop`` is the same command).
"""

import sys

from darkhole_ros.experiments.ros_run import run_loop_main

if __name__ == "__main__":
    sys.exit(run_loop_main())
