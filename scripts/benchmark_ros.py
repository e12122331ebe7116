#!/usr/bin/env python3
"""Time one closed-loop PWP+EFC step through ROS 2 against the in-process step
(darkhole_ros.benchmarks.ros)."""

import sys

from darkhole_ros.benchmarks.ros import main

if __name__ == "__main__":
    sys.exit(main())
