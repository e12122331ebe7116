#!/usr/bin/env python3
"""What a learnt map's error costs in each action basis (docs/rl_map_error.md)::

    .venv/bin/python scripts/map_error.py --table docs/rl_map_error.md

The logic is :mod:`darkhole_ros.experiments.map_error` (``darkhole-map-error``).
"""

import sys

from darkhole_ros.experiments.map_error import map_error_main

if __name__ == "__main__":
    sys.exit(map_error_main())
