"""``bench_sim``: the simulated DM + coronagraph + camera as a lifecycle hardware driver.

Every accepted DM command (or reset) makes a new DM state, identified by one stamp; the
node publishes the applied surface (latched) and exactly one exposure under that stamp.
See ``msg_docs/README.md`` for the contract a hardware driver replacing it implements.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt32

from darkhole_ros.optics import Bench
from darkhole_ros.optics.dm import clamp_to_stroke

from .contract import TOPICS, actuator_names, array_to_image, joint_state, reader_qos
from .params import bench_config, declare_section, declare_value, guard_parameters, section_names
from .runtime import later_stamp, run_node

__all__ = ["DMChannels", "BenchSim", "main"]

CHANNELS = ("correction", "probe")


class DMChannels:
    """Command channels summed into the applied surface, clamped to the stroke limit.

    A correction command also zeroes the probe channel: probes are transient offsets
    around the current correction (the PWP sequence), so the state after a correction
    never carries a stale probe and costs one exposure, not two.

    Parameters
    ----------
    names : list of str
        Actuator names, in command-vector order.
    max_stroke : float
        Largest absolute OPD of the applied surface [m].
    """

    def __init__(self, names: list[str], max_stroke: float) -> None:
        self.names, self.max_stroke = names, max_stroke
        self.values = {channel: np.zeros(len(names)) for channel in CHANNELS}

    def command(self, channel: str, message: JointState) -> None:
        """Set ``channel`` from a command message.

        Raises
        ------
        ValueError
            On a wrong length, non-finite values or names not matching the actuators;
            the channels are then unchanged.
        """
        values = np.asarray(message.position, dtype=np.float64)
        if values.shape != (len(self.names),):
            raise ValueError(f"expected {len(self.names)} values (OPD per active actuator, m), "
                             f"got {values.size}")
        if not np.all(np.isfinite(values)):
            raise ValueError("contains NaN or infinite values")
        if message.name and list(message.name) != self.names:
            raise ValueError(f"actuator names must be empty or {self.names[0]}..{self.names[-1]} in order")
        self.values[channel] = values
        if channel == "correction":
            self.values["probe"] = np.zeros(len(self.names))

    def clear(self) -> None:
        """Flat DM: every channel zero."""
        for values in self.values.values():
            values[:] = 0.0

    def applied(self) -> tuple[np.ndarray, np.ndarray]:
        """Applied surface [m] and the indices of the actuators clamped to the stroke limit."""
        total = self.values["correction"] + self.values["probe"]
        surface = clamp_to_stroke(total, self.max_stroke)
        return surface, np.flatnonzero(surface != total)


class BenchSim(LifecycleNode):
    """Lifecycle node wrapping :class:`darkhole_ros.optics.Bench` (see module docstring).

    ``configure`` builds the optical model from ``bench.*``; ``activate`` drives the DM and
    the camera but publishes nothing: the first DM state comes with the first
    ``bench/reset``. ``cleanup``, ``shutdown`` and an error release the model, the
    subscriptions and the publishers. ``bench.dm.max_stroke`` is applied to the next
    command; the other ``bench.*`` parameters are applied at the next configure, and
    refused while configured.
    """

    def __init__(self) -> None:
        super().__init__("bench_sim")
        autostart = declare_value(self, "autostart", True, "configure and activate at start-up",
                                  read_only=True)
        declare_section(self, "bench", live=section_names("bench"))
        self._bench: Bench | None = None
        self._dm: DMChannels | None = None
        self._stamp = Time()
        self._has_state = False
        self._finalized = False
        self._pubs: dict = {}
        self._subs: list = []
        self._rejection = ""
        guard_parameters(self, on_change=self._on_parameters, refuse=self._refused_change)
        if autostart and self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise ValueError(f"bench_sim: autostart configure failed: {self._rejection}")
        if autostart:
            self.trigger_activate()

    # ------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            config = bench_config(self)
        except ValueError as error:
            self._rejection = str(error)
            self.get_logger().error(f"configuration rejected: {error}")
            return TransitionCallbackReturn.FAILURE
        self._bench = Bench(config)
        self._names = actuator_names(self._bench.n_actuators)
        self._dm = DMChannels(self._names, config.dm.max_stroke)
        self._has_state = False
        for topic in ("dm/surface", "dm/saturation", "camera/image", "bench/episode"):
            message_type, qos, _ = TOPICS[topic]
            self._pubs[topic] = self.create_lifecycle_publisher(message_type, topic, qos)
        for channel in CHANNELS:
            topic = f"dm/{channel}"
            self._subs.append(self.create_subscription(
                JointState, topic, lambda message, c=channel: self._on_command(c, message), TOPICS[topic][1]))
        self._subs.append(self.create_subscription(UInt32, "bench/reset", self._on_reset,
                                                   reader_qos("bench/reset")))
        self.get_logger().info(f"configured: {self._bench.n_actuators} actuators, stroke limit "
                               f"{config.dm.max_stroke:.3g} m, snr {config.noise.snr}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().info("active: the first DM state comes with the first bench/reset")
        return super().on_activate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self._finalized = True
        self.get_logger().info("finalized: DM and camera released, the process only waits to be stopped")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().error("error during a transition: DM and camera released, back to unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        """Destroy what ``configure`` made: no command, reset or exposure is handled any more."""
        for subscription in self._subs:
            self.destroy_subscription(subscription)
        for publisher in self._pubs.values():
            self.destroy_lifecycle_publisher(publisher)
        self._subs, self._pubs = [], {}
        self._bench = self._dm = None

    @property
    def active(self) -> bool:
        """Whether the DM is driven and the camera exposes (lifecycle state ``active``)."""
        return "dm/surface" in self._pubs and self._pubs["dm/surface"].is_activated

    # ------------------------------------------------------------ parameters
    def _refused_change(self, names: set[str]) -> str | None:
        if self._finalized:
            return "bench_sim is finalized"
        fixed = sorted(names - {"bench.dm.max_stroke"})
        if self._bench is not None and fixed:
            return (f"{fixed[0]}: applied at configure, bench_sim is configured (clean it up first; "
                    "only bench.dm.max_stroke is applied at run time)")
        return None

    def _on_parameters(self, names: set[str]) -> None:
        if "bench.dm.max_stroke" in names and self._dm is not None:
            self._dm.max_stroke = bench_config(self).dm.max_stroke
            self.get_logger().info(f"stroke limit {self._dm.max_stroke:.3g} m from the next command")

    # ------------------------------------------------------------ callbacks
    def _on_command(self, channel: str, message: JointState) -> None:
        if not self.active:
            self.get_logger().warning(f"dm/{channel}: command ignored, bench_sim is not active")
            return
        if not self._has_state:
            self.get_logger().warning(f"dm/{channel}: command ignored, no DM state yet (send bench/reset)")
            return
        try:
            self._dm.command(channel, message)
        except ValueError as error:
            self.get_logger().error(f"dm/{channel}: command rejected, DM unchanged: {error}")
            return
        self._expose(channel, message.header.stamp)

    def _on_reset(self, message: UInt32) -> None:
        if not self.active:
            self.get_logger().warning("bench/reset ignored, bench_sim is not active")
            return
        self._reset(int(message.data))

    # ------------------------------------------------------------ DM states
    def _reset(self, seed: int) -> None:
        self._dm.clear()
        self._bench.reset(seed=seed)
        self._has_state = True
        self._stamp = later_stamp(Time(), self._stamp, self.get_clock().now().to_msg())
        self._pubs["bench/episode"].publish(joint_state(self._stamp, ["seed"], [seed]))
        self.get_logger().info(f"reset: seed {seed}")
        self._publish_state()

    def _expose(self, channel: str, requested: Time) -> None:
        now = self.get_clock().now().to_msg()
        if (requested.sec, requested.nanosec) > (now.sec, now.nanosec):
            self.get_logger().warning(f"dm/{channel}: command stamp {requested.sec}.{requested.nanosec:09d} "
                                      "is ahead of the bench clock: the DM state takes the bench's stamp")
        self._stamp = later_stamp(requested, self._stamp, now)
        if channel == "correction":
            self._bench.step(self._dm.applied()[0])
        self._publish_state()

    def _publish_state(self) -> None:
        surface, saturated = self._dm.applied()
        if saturated.size:
            total = self._dm.values["correction"] + self._dm.values["probe"]
            self.get_logger().warning(f"DM saturation: {saturated.size} actuator(s) clamped to "
                                      f"+-{self._dm.max_stroke:.3g} m: {[self._names[i] for i in saturated]}")
            self._pubs["dm/saturation"].publish(
                joint_state(self._stamp, [self._names[i] for i in saturated], total[saturated]))
        self._pubs["dm/surface"].publish(joint_state(self._stamp, self._names, surface))
        image = self._bench.image(surface)
        self._pubs["camera/image"].publish(array_to_image(image, self._stamp, "32FC1"))


def main(args: list[str] | None = None) -> int:
    """Console script ``bench_sim``."""
    return run_node(BenchSim, args)


if __name__ == "__main__":
    raise SystemExit(main())
