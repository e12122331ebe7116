#!/usr/bin/env python3
"""Assemble the step-gated ensemble policy into an SB3 SAC zip (see darkhole_ros.rl.assemble)::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/build_ensemble.py runs/linear/mlp128.zip \\
        runs/sac_big/best_model.zip --bc-data runs/bc/*.npz --out darkhole_ros/data/sac_policy.zip
"""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: 2 shared cores

from darkhole_ros.rl.assemble import build_ensemble_main  # noqa: E402

if __name__ == "__main__":
    sys.exit(build_ensemble_main())
