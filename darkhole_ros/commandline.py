"""What every command line of the package shares."""

from __future__ import annotations

import argparse
import zipfile
from pathlib import Path

__all__ = ["CONFIG_FILES_HELP", "OneLineParser", "SEED_LIMIT", "check_episodes", "check_policy",
           "check_seeds"]

CONFIG_FILES_HELP = ("{0} parameter files, merged as ROS merges them (a later file's value wins): a complete "
                     "one, then partial overrides (default: the shipped {0}.yaml)")
SEED_LIMIT = 2**32
"""Seeds are ``0 .. SEED_LIMIT - 1``: ``bench/reset`` carries a ``std_msgs/UInt32`` (and numpy's
legacy seeding, which SB3 uses, takes 32 bits), so the same range holds for every command."""


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``prog: error: ...``, status 2), no usage dump."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def check_episodes(episodes: int, seed_start: int, steps: int | None) -> None:
    """Raise ``ValueError`` naming ``--episodes``, ``--seed-start`` or ``--steps`` when out of range."""
    if episodes < 1:
        raise ValueError(f"--episodes: must be >= 1, got {episodes}")
    check_seeds(seed_start, episodes, "--seed-start")
    if steps is not None and steps < 1:
        raise ValueError(f"--steps: must be >= 1, got {steps}")


def check_seeds(first: int, count: int, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` unless seeds ``first .. first + count - 1`` fit 32 bits.

    A larger seed would wrap on ``bench/reset`` (every episode the same aberration), so it is
    refused before any work.
    """
    if first < 0:
        raise ValueError(f"{name}: must be >= 0, got {first}")
    last = first + count - 1
    if last >= SEED_LIMIT:
        which = f"the last seed {last} ({name} {first} + {count - 1})" if count > 1 else f"got {first}"
        raise ValueError(f"{name}: seeds must be < 2**32 = {SEED_LIMIT} (bench/reset carries a UInt32), "
                         f"{which}")


def check_policy(policy: Path | None, controller: str) -> None:
    """Raise ``ValueError`` unless ``--policy`` is absent or an SB3 zip for ``--controller rl``."""
    if policy is None:
        return
    if controller != "rl":
        raise ValueError("--policy: only with --controller rl")
    if not policy.is_file() or not zipfile.is_zipfile(policy):
        raise ValueError(f"--policy: {policy} is not an SB3 policy zip")
