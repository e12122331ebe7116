#!/usr/bin/env python3
"""Search the SAC hyperparameters with Optuna (TPE sampler, median pruner), the rl-zoo way::

    OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/tune.py --out runs/tune \\
        > runs/tune.log 2>&1 &

The logic is :mod:`darkhole_ros.rl.tuning` (``darkhole-tune`` is the same command).
"""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: 2 shared cores

from darkhole_ros.rl.tuning import tune_main  # noqa: E402

if __name__ == "__main__":
    sys.exit(tune_main())
