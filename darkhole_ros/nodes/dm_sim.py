"""``dm_sim``: the simulated DM alone, one half of the bench as two devices (``--bench split``).

It does what ``bench_sim`` does to the DM (channels, clamp, saturation, DM-state stamps,
``bench/episode``) and takes no exposure: ``camera_sim``, another process, exposes every DM
state it publishes.
"""

from __future__ import annotations

from .device import DmDevice
from .runtime import run_node

__all__ = ["DmSim", "main"]


class DmSim(DmDevice):
    """:class:`~darkhole_ros.nodes.device.DmDevice` as its own node."""

    def __init__(self) -> None:
        super().__init__("dm_sim")


def main(args: list[str] | None = None) -> int:
    """Console script ``dm_sim``."""
    return run_node(DmSim, args)


if __name__ == "__main__":
    raise SystemExit(main())
