"""What every command line of the package shares."""

from __future__ import annotations

import argparse
import zipfile
from pathlib import Path

__all__ = ["OneLineParser", "check_episodes", "check_policy"]


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``prog: error: ...``, status 2), no usage dump."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def check_episodes(episodes: int, seed_start: int, steps: int | None) -> None:
    """Raise ``ValueError`` naming ``--episodes``, ``--seed-start`` or ``--steps`` when out of range."""
    if episodes < 1:
        raise ValueError(f"--episodes: must be >= 1, got {episodes}")
    if seed_start < 0:
        raise ValueError(f"--seed-start: must be >= 0, got {seed_start}")
    if steps is not None and steps < 1:
        raise ValueError(f"--steps: must be >= 1, got {steps}")


def check_policy(policy: Path | None, controller: str) -> None:
    """Raise ``ValueError`` unless ``--policy`` is absent or an SB3 zip for ``--controller rl``."""
    if policy is None:
        return
    if controller != "rl":
        raise ValueError("--policy: only with --controller rl")
    if not policy.is_file() or not zipfile.is_zipfile(policy):
        raise ValueError(f"--policy: {policy} is not an SB3 policy zip")
