"""``bench_sim``: the simulated DM + coronagraph + camera as one lifecycle hardware driver.

Every accepted DM command (or reset) makes a new DM state, identified by one stamp; the
node publishes the applied surface and exactly one exposure under that stamp. ``dm_sim``
and ``camera_sim`` do the same as two devices. See ``msg_docs/README.md`` for the contract
a hardware driver replacing it implements.
"""

from __future__ import annotations

import numpy as np

from .contract import array_to_image, stamp_from_nanoseconds
from .device import DmDevice
from .runtime import run_node

__all__ = ["BenchSim", "main"]


class BenchSim(DmDevice):
    """:class:`~darkhole_ros.nodes.device.DmDevice` with the camera of its
    :class:`darkhole_ros.optics.Bench`: a reset draws the seed's aberration, a correction is a
    bench step (drift, exposure adaptation), and every DM state gets one ``32FC1`` exposure."""

    outputs = (*DmDevice.outputs, "camera/image")

    def __init__(self) -> None:
        super().__init__("bench_sim")

    def reset(self, seed: int) -> None:
        self.bench.reset(seed=seed)

    def expose(self, cause: str, surface: np.ndarray) -> None:
        if cause == "correction":
            self.bench.step(surface)
        image = self.bench.image(surface)
        self.publish("camera/image", array_to_image(image, stamp_from_nanoseconds(self._stamp), "32FC1"))


def main(args: list[str] | None = None) -> int:
    """Console script ``bench_sim``."""
    return run_node(BenchSim, args)


if __name__ == "__main__":
    raise SystemExit(main())
