#!/usr/bin/env python3
"""The learning ladder of issue 19 (rungs a, b, c x critics), resumable::

    OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/ladder.py --out runs/ladder \\
        --table docs/rl_ladder.md --plot docs/rl_ladder.png > runs/ladder.log 2>&1 &

The logic is :mod:`darkhole_ros.rl.ladder` (``darkhole-ladder`` is the same command).
"""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: 2 shared cores

from darkhole_ros.rl.ladder import ladder_main  # noqa: E402

if __name__ == "__main__":
    sys.exit(ladder_main())
