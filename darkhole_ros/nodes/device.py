"""The lifecycle every simulated device follows (``bench_sim``, ``dm_sim``, ``camera_sim``;
``msg_docs/README.md``, "Lifecycle of bench_sim"), and the DM half they share.

``configure`` reads and checks ``bench.*`` with the core and builds the device;
``activate`` starts driving it but publishes nothing until the first ``bench/reset``;
``cleanup``, ``shutdown`` and an error release the device, its subscriptions and its
publishers. The parameters in :attr:`DeviceNode.live` are applied at run time, every other
``bench.*`` at the next configure (refused while configured).
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt32

from darkhole_ros.driver import CHANNELS, DMChannels, later_stamp
from darkhole_ros.optics import Bench, BenchConfig

from .contract import LATCHED_QOS, TOPICS, joint_state, reader_qos, stamp_from_nanoseconds, stamp_nanoseconds
from .params import bench_config, declare_section, declare_value, guard_parameters, section_names
from .runtime import StateSender

__all__ = ["DeviceNode", "DmDevice"]


class DeviceNode(LifecycleNode):
    """Base class: subclasses build the device in :meth:`build` (with :meth:`publisher` and
    :meth:`subscribe`) and apply a change of :attr:`live` parameters in :meth:`apply`.

    Parameters
    ----------
    name : str
        Node name.
    """

    live: frozenset[str] = frozenset()  # bench.* parameters applied at run time

    def __init__(self, name: str) -> None:
        super().__init__(name)
        autostart = declare_value(self, "autostart", True, "configure and activate at start-up",
                                  read_only=True)
        declare_section(self, "bench", live=section_names("bench"))
        self.configured = False
        self._finalized = False
        self._pubs: dict = {}
        self._states = StateSender(self)
        self._subs: list = []
        self._rejection = ""
        guard_parameters(self, on_change=self._on_parameters, refuse=self._refused_change)
        if autostart and self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise ValueError(f"{name}: autostart configure failed: {self._rejection}")
        if autostart:
            self.trigger_activate()

    def build(self, config: BenchConfig) -> None:
        """Build the device, its publishers and subscriptions (subclasses)."""
        raise NotImplementedError

    def release(self) -> None:
        """Drop the device (subclasses; the publishers and subscriptions are destroyed here)."""

    def apply(self, names: set[str]) -> None:
        """Apply a change of the :attr:`live` parameters ``names`` (subclasses)."""

    def publisher(self, topic: str) -> None:
        """Create the lifecycle publisher of contract topic ``topic``."""
        message_type, qos, _ = TOPICS[topic]
        self._pubs[topic] = self.create_lifecycle_publisher(message_type, topic, qos)

    def publish(self, topic: str, message: object) -> None:
        """Publish on ``topic`` (a latched one through :class:`StateSender`: no reader misses a state)."""
        if TOPICS[topic][1] is LATCHED_QOS:
            self._states.publish(self._pubs[topic], message)
        else:
            self._pubs[topic].publish(message)

    def subscribe(self, topic: str, callback: Callable[[object], None]) -> None:
        """Subscribe to contract topic ``topic``; ``callback`` runs only while active (else the
        message is logged and ignored)."""
        def guarded(message: object) -> None:
            if not self.active:
                what = f"{topic}: command" if topic.startswith("dm/") and topic != "dm/surface" else topic
                self.get_logger().warning(f"{what} ignored, {self.get_name()} is not active")
                return
            callback(message)

        self._subs.append(self.create_subscription(TOPICS[topic][0], topic, guarded, reader_qos(topic)))

    # ------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            config = bench_config(self)
        except ValueError as error:
            self._rejection = str(error)
            self.get_logger().error(f"configuration rejected: {error}")
            return TransitionCallbackReturn.FAILURE
        self.build(config)
        self.configured = True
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
        self.release()
        self.configured = False

    @property
    def active(self) -> bool:
        """Whether the device is driven (lifecycle state ``active``)."""
        return bool(self._pubs) and all(publisher.is_activated for publisher in self._pubs.values())

    # ------------------------------------------------------------ parameters
    def _refused_change(self, names: set[str]) -> str | None:
        if self._finalized:
            return f"{self.get_name()} is finalized"
        fixed = sorted(names - self.live)
        if self.configured and fixed:
            applied = f"only {', '.join(sorted(self.live))} is" if self.live else "no bench.* parameter is"
            return (f"{fixed[0]}: applied at configure, {self.get_name()} is configured (clean it up first; "
                    f"{applied} applied at run time)")
        return None

    def _on_parameters(self, names: set[str]) -> None:
        if self.configured and names & self.live:
            self.apply(names & self.live)


class DmDevice(DeviceNode):
    """The simulated DM: :class:`darkhole_ros.driver.DMChannels` behind ``dm/correction`` and
    ``dm/probe``, reset by ``bench/reset``; publishes ``bench/episode`` (resets),
    ``dm/saturation`` (when clamped) and ``dm/surface`` for every DM state, stamped by
    :func:`darkhole_ros.driver.later_stamp`. The surface's ``header.frame_id`` names what
    made the state (``reset``, ``correction`` or ``probe``): ``camera_sim`` steps its
    simulated bench on a correction (a hardware camera needs nothing of it).
    :meth:`expose` is where a subclass takes the state's exposure."""

    live = frozenset({"bench.dm.max_stroke"})
    outputs: tuple[str, ...] = ("bench/episode", "dm/saturation", "dm/surface")

    def __init__(self, name: str) -> None:
        self._stamp = 0  # [ns] the current DM state's, kept across a cleanup: stamps only increase
        super().__init__(name)

    def build(self, config: BenchConfig) -> None:
        self.bench = Bench(config)
        self._dm = DMChannels(self.bench.n_actuators, config.dm.max_stroke)
        self._has_state = False
        for topic in self.outputs:
            self.publisher(topic)
        for channel in CHANNELS:
            self.subscribe(f"dm/{channel}", lambda message, c=channel: self._on_command(c, message))
        self.subscribe("bench/reset", self._on_reset)
        self.get_logger().info(f"configured: {self.bench.n_actuators} actuators, stroke limit "
                               f"{config.dm.max_stroke:.3g} m, snr {config.noise.snr}")

    def release(self) -> None:
        self.bench = self._dm = None

    def apply(self, names: set[str]) -> None:
        self._dm.max_stroke = bench_config(self).dm.max_stroke
        self.get_logger().info(f"stroke limit {self._dm.max_stroke:.3g} m from the next command")

    def expose(self, cause: str, surface) -> None:
        """Take the exposure of the new DM state (``cause``: ``reset``, ``correction`` or
        ``probe``; ``surface``: applied [m]; subclasses: the DM alone takes none)."""

    def _on_command(self, channel: str, message: JointState) -> None:
        if not self._has_state:
            self.get_logger().warning(f"dm/{channel}: command ignored, no DM state yet (send bench/reset)")
            return
        try:
            self._dm.command(channel, message.position, message.name)
        except ValueError as error:
            self.get_logger().error(f"dm/{channel}: command rejected, DM unchanged: {error}")
            return
        requested, now = stamp_nanoseconds(message.header.stamp), self.get_clock().now().nanoseconds
        if requested > now:
            stamp = message.header.stamp
            self.get_logger().warning(f"dm/{channel}: command stamp {stamp.sec}.{stamp.nanosec:09d} "
                                      "is ahead of the bench clock: the DM state takes the bench's stamp")
        self._stamp = later_stamp(requested, self._stamp, now)
        self._publish_state(channel)

    def _on_reset(self, message: UInt32) -> None:
        seed = int(message.data)
        self._dm.clear()
        self.reset(seed)
        self._has_state = True
        self._stamp = later_stamp(0, self._stamp, self.get_clock().now().nanoseconds)
        self.publish("bench/episode", joint_state(stamp_from_nanoseconds(self._stamp), ["seed"], [seed]))
        self.get_logger().info(f"reset: seed {seed}")
        self._publish_state("reset")

    def reset(self, seed: int) -> None:
        """A reset to ``seed`` (subclasses with a simulated aberration draw it here)."""

    def _publish_state(self, cause: str) -> None:
        stamp = stamp_from_nanoseconds(self._stamp)
        surface, saturated = self._dm.applied()
        names = self._dm.names
        if saturated.size:
            self.get_logger().warning(f"DM saturation: {saturated.size} actuator(s) clamped to "
                                      f"+-{self._dm.max_stroke:.3g} m: {[names[i] for i in saturated]}")
            self.publish("dm/saturation", joint_state(stamp, [names[i] for i in saturated],
                                                      self._dm.requested()[saturated]))
        self.publish("dm/surface", joint_state(stamp, names, surface, frame_id=cause))
        self.expose(cause, surface)
