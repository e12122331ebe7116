"""The experiment side of the ROS contract: start the nodes, reset the bench, collect the
step records (``run_loop``, the integration tests), and drive the DM + camera driver
directly (:class:`RosDriver`: the iEFC calibration)."""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable, Iterable

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rclpy.client import Client
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import UInt32
from std_srvs.srv import Trigger

from darkhole_ros import roster
from darkhole_ros.driver import StampJoin, split_nanoseconds
from darkhole_ros.nodes.contract import (
    TOPICS,
    actuator_vector,
    checked_image,
    episode_seed,
    joint_state,
    reader_qos,
    stamp_key,
    stamp_nanoseconds,
    step_values,
)
from darkhole_ros.nodes.episode_recorder import CLOSE_SERVICE, recorder_qos
from darkhole_ros.nodes.runtime import CommandSender

from .processes import NodeProcess, ProcessGroup

__all__ = ["LoopClient", "RosDriver"]

RESET_RETRY = 3.0  # [s] see LoopClient.run_episode


class LoopClient(Node):
    """The experiment side of the contract: reset the bench, collect the step records.

    Parameters
    ----------
    group : ProcessGroup, optional
        Nodes whose death aborts a wait.
    """

    def __init__(self, group: ProcessGroup | None = None, name: str = roster.ORCHESTRATOR) -> None:
        super().__init__(name)
        self.group = group
        self.records: list[JointState] = []
        self._record_keys: list[tuple[int, int]] = []  # (stamp [ns], step) of each record
        self.episodes: list[JointState] = []
        self._reset = self.create_publisher(UInt32, "bench/reset", TOPICS["bench/reset"][1])
        # The records are the measurement: kept all, as the recorder keeps them. A depth-50
        # reader lost records of a 200-step episode (2 runs in 4) whenever this process lagged
        # 50 steps behind the loop.
        self.create_subscription(JointState, "wfsc/step", self._on_record, recorder_qos("wfsc/step"))
        self.create_subscription(JointState, "bench/episode", self._keep_valid(self.episodes, episode_seed),
                                 reader_qos("bench/episode"))

    def _on_record(self, message: JointState) -> None:
        try:
            step, _ = step_values(message)
        except ValueError as error:
            self.get_logger().error(f"message dropped: {error}")
            return
        self.records.append(message)
        self._record_keys.append((stamp_nanoseconds(message.header.stamp), step))

    def _keep_valid(self, kept: list[JointState], parse: Callable[[JointState], object]):
        """Callback appending the messages that ``parse`` accepts to ``kept``; others are logged."""
        def callback(message: JointState) -> None:
            try:
                parse(message)
            except ValueError as error:
                self.get_logger().error(f"message dropped: {error}")
                return
            kept.append(message)
        return callback

    def wait_for(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        """Spin until ``condition()``; raise TimeoutError after ``timeout`` s or if a node died."""
        deadline = time.monotonic() + timeout
        while not condition():
            if self.group is not None:
                self.group.check()
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
            rclpy.spin_once(self, timeout_sec=0.05)

    def subscribed(self, node: str, topic: str) -> bool:
        """Whether ``node`` has a subscription on ``topic`` in the graph."""
        infos = self.get_subscriptions_info_by_topic(self.resolve_topic_name(topic))
        return any(info.node_name == node for info in infos)

    def wait_ready(self, nodes: Iterable[str], timeout: float = 60.0) -> None:
        """Wait until every node of ``nodes`` has its roster ``ready`` subscription (and, for
        the node that takes ``bench/reset``, until this client's publisher has matched it)."""
        nodes = list(nodes)
        ready = {node: roster.entry(node).ready for node in nodes}
        self.wait_for(lambda: all(self.subscribed(node, topic) for node, topic in ready.items()), timeout,
                      f"nodes {nodes}")
        if "bench/reset" in ready.values():
            self.wait_for(lambda: self._reset.get_subscription_count() > 0, timeout, "bench/reset subscriber")

    def start(self, node: str, ros_args: Iterable[str] = (), timeout: float = 60.0) -> NodeProcess:
        """Start ``node`` in :attr:`group` and wait until it is up.

        Nodes are started one at a time: DDS participants created at the same instant can
        pick the same participant id, and some pairs of them then never discover each other.
        """
        process = self.group.start(node, ros_args)
        self.wait_ready([node], timeout)
        self.wait_matched(timeout)
        return process

    def wait_matched(self, timeout: float = 60.0) -> None:
        """Wait until every pair of started endpoints is matched on both sides: each
        node's subscriptions with every started publisher of their topic, and each node's
        publishers with every started subscription of theirs (asked through each node's
        ``~/ready`` service, which lists its inputs and outputs)."""
        started = {self.get_name(), *self.group.processes}
        clients = {node: self.create_client(Trigger, f"{node}/ready") for node in self.group.processes}
        try:
            self.wait_for(lambda: self._all_matched(clients, started), timeout,
                          "every node to match its publishers and subscribers")
        finally:
            for client in clients.values():
                self.destroy_client(client)

    def _all_matched(self, clients: dict[str, Client], started: set[str]) -> bool:
        answers = [self._ask_ready(client) for client in clients.values()]
        if any(answer is None for answer in answers):
            return False
        subscribers = Counter(topic for answer in answers for topic in answer["inputs"])
        subscribers.update(s.topic_name.lstrip("/") for s in self.subscriptions)
        for answer in answers:
            if any(count < len(started.intersection(TOPICS[topic].publishers if topic in TOPICS else ()))
                   for topic, count in answer["inputs"].items()):
                return False
            if any(count < subscribers[topic] for topic, count in answer["outputs"].items()):
                return False
        return True

    def _ask_ready(self, client: Client) -> dict | None:
        """A node's ``~/ready`` answer, or None when it does not answer (yet)."""
        if not client.service_is_ready():
            return None
        future = client.call_async(Trigger.Request())
        try:
            # A node killed a moment ago still advertises its service until its lease ends.
            self.wait_for(future.done, 2.0, "a ~/ready answer")
        except TimeoutError:
            client.remove_pending_request(future)
            return None
        return json.loads(future.result().message)

    def run_episode(self, seed: int, steps: int, timeout: float = 120.0) -> list[float]:
        """Reset the bench with ``seed`` and return the dark-hole contrast of steps 0..steps.

        A reset whose step-0 record does not come back within ``RESET_RETRY`` s is sent
        again once the bench has acknowledged it: right after start-up the bench may not yet
        be matched with the estimator's image subscription (discovery is per endpoint), and
        that exposure is then lost. A reset not yet acknowledged (a link down) is only late:
        the reliable writer delivers it when the link returns, and a second one would reset
        the bench in the middle of the episode the first one started.
        """
        deadline = time.monotonic() + timeout
        start, resend = None, True
        while start is None:
            if resend:
                requested = self.get_clock().now().nanoseconds
                self._reset.publish(UInt32(data=seed))
            try:
                self.wait_for(lambda since=requested: self._step_zero(seed, since) is not None,
                              min(RESET_RETRY, deadline - time.monotonic()), f"step 0 of seed {seed}")
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise
                resend = self._reset.wait_for_all_acked(Duration(seconds=0))
                self.get_logger().warning(f"no step-0 record for seed {seed}: " + (
                    "resetting again" if resend else "the reset is not delivered yet, waiting"))
            start = self._step_zero(seed, requested)
        self.wait_for(lambda: len(self._episode_records(start)) > steps, deadline - time.monotonic(),
                      f"{steps + 1} step records of seed {seed}")
        return [step_values(r)[1] for r in self._episode_records(start)[:steps + 1]]

    def _step_zero(self, seed: int, requested: int) -> int | None:
        """Stamp of this reset's episode once its step-0 record has arrived."""
        start = self._episode_start(seed, requested)
        return start if start is not None and self._episode_records(start) else None

    def _episode_start(self, seed: int, requested: int) -> int | None:
        """Stamp of the first episode of ``seed`` stamped after ``requested``: a marker from
        before the reset (a stray or latched earlier state) is not this episode."""
        for marker in self.episodes:
            stamp = stamp_nanoseconds(marker.header.stamp)
            if episode_seed(marker) == seed and stamp >= requested:
                return stamp
        return None

    def _episode_records(self, start: int) -> list[JointState]:
        """Records of the episode that starts at ``start``, in step order, up to a gap."""
        chosen = []  # parsed once, on arrival: wait_for asks this at every spin
        for record, (stamp, step) in zip(self.records, self._record_keys, strict=True):
            if stamp >= start and step == len(chosen):
                chosen.append(record)
        return chosen

    def close_bags(self, timeout: float = 60.0) -> list[str]:
        """Ask ``episode_recorder`` to close its open bags; return them once they are on disk.

        Called between episodes: an episode is finished when its bag is closed (MCAP
        summary and ``metadata.yaml`` written), so a crash later cannot lose it. The
        recorder answers "not yet" while messages still arrive; the request is repeated.
        """
        client = self.create_client(Trigger, f"episode_recorder/{CLOSE_SERVICE}")
        deadline = time.monotonic() + timeout
        try:
            self.wait_for(client.service_is_ready, timeout, "the recorder's close service")
            while True:
                future = client.call_async(Trigger.Request())
                self.wait_for(future.done, max(deadline - time.monotonic(), 0.0),
                              "the recorder to close the episode's bag")
                if future.result().success:
                    return json.loads(future.result().message)["closed"]
                pause = time.monotonic() + 0.05
                self.wait_for(lambda until=pause: time.monotonic() > until, timeout, "a pause")
        finally:
            self.destroy_client(client)

    def set_active(self, node: str, active: bool, timeout: float = 20.0) -> None:
        """Set the ``active`` parameter of a controller node."""
        client = AsyncParameterClient(self, node)
        self.wait_for(lambda: client.services_are_ready(), timeout, f"{node} parameter services")
        future = client.set_parameters([Parameter("active", value=active)])
        self.wait_for(future.done, timeout, f"{node}.active := {active}")
        result = future.result().results[0]
        if not result.successful:
            raise RuntimeError(f"{node}.active := {active} refused: {result.reason}")


class RosDriver:
    """:class:`darkhole_ros.wfsc.iefc.DmCamera` over the DM + camera driver's topics
    (``bench/reset``, ``dm/correction``, ``dm/probe`` in; ``bench/episode``, ``dm/surface``,
    ``camera/image`` out: ``msg_docs/README.md``), so it drives ``bench_sim`` or a hardware
    driver alike. No other commander may run meanwhile (``pwp_estimator`` would probe every
    state): each call is one DM state and waits for its exposure, tied by stamp.

    Parameters
    ----------
    client : LoopClient
        The node it talks through (its waits abort when a node of its group dies).
    n_actuators : int
    dark_hole : ndarray
        ``(m, m)`` bool, the model's dark hole (the frame shape every exposure must have).
    timeout : float
        [s] per exposure.
    """

    def __init__(self, client: LoopClient, n_actuators: int, dark_hole: np.ndarray, timeout: float) -> None:
        self.n_actuators, self.dark_hole, self.timeout = n_actuators, dark_hole, timeout
        self.surface = np.zeros(n_actuators)
        self.exposures = 0
        self._client = client
        self._states: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._join = StampJoin(("image", "surface"), lambda key, parts: self._states.__setitem__(
            key, (parts["image"], parts["surface"])))
        self._subscriptions = [
            client.create_subscription(Image, "camera/image", self._on_image, reader_qos("camera/image")),
            client.create_subscription(JointState, "dm/surface", self._on_surface, reader_qos("dm/surface"))]
        self._publishers = {channel: client.create_publisher(JointState, f"dm/{channel}",
                                                             TOPICS[f"dm/{channel}"][1])
                            for channel in ("correction", "probe")}
        self._senders = {channel: CommandSender(client, publisher)
                         for channel, publisher in self._publishers.items()}

    def _on_image(self, message: Image) -> None:
        try:
            image = checked_image("camera/image", message, ("32FC1", "64FC1"), self.dark_hole.shape)
        except ValueError as error:
            self._client.get_logger().error(f"camera/image: image dropped: {error}")
            return
        self._join.add("image", stamp_key(message.header.stamp), image)

    def _on_surface(self, message: JointState) -> None:
        try:
            surface = actuator_vector(message, self.n_actuators)
        except ValueError as error:
            self._client.get_logger().error(f"dm/surface: surface dropped: {error}")
            return
        self._join.add("surface", stamp_key(message.header.stamp), surface)

    def _state(self, key: tuple[int, int], what: str) -> tuple[np.ndarray, np.ndarray]:
        self._client.wait_for(lambda: key in self._states, self.timeout, what)
        self.exposures += 1
        return self._states.pop(key)

    def reset(self, seed: int) -> np.ndarray:
        """``bench/reset`` with ``seed``; the exposure of the flat state."""
        client = self._client
        requested = client.get_clock().now().nanoseconds
        client._reset.publish(UInt32(data=seed))
        client.wait_for(lambda: client._episode_start(seed, requested) is not None, self.timeout,
                        f"bench/episode of seed {seed}")
        start = client._episode_start(seed, requested)
        image, self.surface = self._state(split_nanoseconds(start),
                                          f"the exposure of the reset to seed {seed}")
        return image

    def correct(self, command: np.ndarray) -> np.ndarray:
        """``dm/correction`` ``command`` [m]; the exposure of the state it makes."""
        image, self.surface = self._command("correction", command)
        return image

    def probe(self, offset: np.ndarray) -> np.ndarray:
        """``dm/probe`` ``offset`` [m] around the correction; its exposure."""
        return self._command("probe", offset)[0]

    def _command(self, channel: str, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        stamp: Time = self._client.get_clock().now().to_msg()
        self._senders[channel].send(joint_state(stamp, [], values))
        return self._state(stamp_key(stamp), f"the exposure of a dm/{channel} command")

    def close(self) -> None:
        """Destroy its publishers and subscriptions (the loop's nodes take over)."""
        for sender in self._senders.values():
            sender.destroy()
        for publisher in self._publishers.values():
            self._client.destroy_publisher(publisher)
        for subscription in self._subscriptions:
            self._client.destroy_subscription(subscription)
