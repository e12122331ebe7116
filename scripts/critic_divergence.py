#!/usr/bin/env python3
"""Why the residual SAC critics diverged (docs/rl_critic.md)::

    .venv/bin/python scripts/critic_divergence.py --out docs/rl_critic_table.md

The logic is :mod:`darkhole_ros.experiments.critic_divergence` (``darkhole-critic-divergence``).
"""

import sys

from darkhole_ros.experiments.critic_divergence import critic_divergence_main

if __name__ == "__main__":
    sys.exit(critic_divergence_main())
