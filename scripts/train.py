#!/usr/bin/env python3
"""Train the RL dark-hole controller (behaviour-cloning warm start, then SAC), resumable::

    OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/train.py --run-dir runs/sac \\
        > runs/sac.log 2>&1 &

The logic is :mod:`darkhole_ros.rl.pipeline` (``darkhole-train`` is the same command).
"""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: 2 shared cores

from darkhole_ros.rl.pipeline import train_main  # noqa: E402

if __name__ == "__main__":
    sys.exit(train_main())
