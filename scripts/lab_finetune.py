#!/usr/bin/env python3
"""SAC fine-tuned on one lab's bench (issue 21): curves, map errors and the comparison::

    .venv/bin/python scripts/lab_finetune.py --run local=runs/lab_gain10_local \\
        --baselines docs/lab_gain10_baselines.json --table docs/rl_lab_gain10.md --plot docs/rl_lab_gain10.png

The logic is :mod:`darkhole_ros.experiments.lab_finetune` (``darkhole-lab-finetune``).
"""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: 2 shared cores

from darkhole_ros.experiments.lab_finetune import lab_finetune_main  # noqa: E402

if __name__ == "__main__":
    sys.exit(lab_finetune_main())
