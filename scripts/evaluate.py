#!/usr/bin/env python3
"""In-process experiments: N episodes of one controller on matched aberrations, result JSON,
figures, FITS; ``--compare`` tabulates and plots saved results.

    .venv/bin/python scripts/evaluate.py --controller efc --episodes 100 --out results/efc.json
    .venv/bin/python scripts/evaluate.py --compare results/efc.json --plot results/efc.png

The logic is :mod:`darkhole_ros.experiments` (``darkhole-evaluate`` is the same command).
"""

import sys

from darkhole_ros.experiments.cli import evaluate_main

if __name__ == "__main__":
    sys.exit(evaluate_main())
