"""``camera_sim``: the simulated coronagraph and camera alone, the other half of the bench as two
devices (``--bench split``).

It exposes every DM state ``dm_sim`` publishes, once, in the order they come, stamped with
the state's stamp: a ``reset`` state (``dm/surface``'s ``header.frame_id``) waits for the
``bench/episode`` marker of its stamp and draws that seed's aberration, a ``correction``
state is a bench step (drift, exposure adaptation), a ``probe`` state is only exposed. The
same :class:`darkhole_ros.optics.Bench` calls as ``bench_sim``'s, in the same order, so the
two devices give ``bench_sim``'s images.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from sensor_msgs.msg import JointState

from darkhole_ros.optics import Bench, BenchConfig

from .contract import actuator_vector, array_to_image, episode_seed, stamp_from_nanoseconds, stamp_nanoseconds
from .device import DeviceNode
from .runtime import run_node

__all__ = ["CameraSim", "main"]

CAUSES = ("reset", "correction", "probe")  # what made a DM state (dm_sim's dm/surface frame_id)


class CameraSim(DeviceNode):
    """The camera of a :class:`darkhole_ros.optics.Bench`, one exposure per ``dm/surface``."""

    def __init__(self) -> None:
        super().__init__("camera_sim")

    def build(self, config: BenchConfig) -> None:
        self.bench = Bench(config)
        self._seeds: dict[int, int] = {}  # bench/episode stamp [ns] -> seed
        self._pending: deque[tuple[int, str, np.ndarray]] = deque()
        self._has_state = False
        self.publisher("camera/image")
        self.subscribe("bench/episode", self._on_episode)
        self.subscribe("dm/surface", self._on_surface)
        self.get_logger().info(f"configured: {self.bench.n_actuators} actuators, snr {config.noise.snr}")

    def release(self) -> None:
        self.bench = None

    def _on_episode(self, message: JointState) -> None:
        try:
            seed = episode_seed(message)
        except ValueError as error:
            self.get_logger().error(f"bench/episode: message dropped: {error}")
            return
        self._seeds[stamp_nanoseconds(message.header.stamp)] = seed
        self._expose_pending()

    def _on_surface(self, message: JointState) -> None:
        cause = message.header.frame_id
        try:
            surface = actuator_vector(message, self.bench.n_actuators)
            if cause not in CAUSES:
                raise ValueError(f"frame_id {cause!r} names no cause of a DM state (one of {CAUSES})")
        except ValueError as error:
            self.get_logger().error(f"dm/surface: message dropped: {error}")
            return
        self._pending.append((stamp_nanoseconds(message.header.stamp), cause, surface))
        self._expose_pending()

    def _expose_pending(self) -> None:
        """Expose the received states in order; a reset waits for its ``bench/episode``."""
        while self._pending:
            stamp, cause, surface = self._pending[0]
            if cause == "reset":
                if stamp not in self._seeds:
                    return
                self.bench.reset(seed=self._seeds.pop(stamp))
                self._has_state = True
            elif not self._has_state:
                self.get_logger().warning("dm/surface: a DM state before any reset: not exposed")
                self._pending.popleft()
                continue
            elif cause == "correction":
                self.bench.step(surface)
            self._pending.popleft()
            image = self.bench.image(surface)
            self.publish("camera/image", array_to_image(image, stamp_from_nanoseconds(stamp), "32FC1"))


def main(args: list[str] | None = None) -> int:
    """Console script ``camera_sim``."""
    return run_node(CameraSim, args)


if __name__ == "__main__":
    raise SystemExit(main())
