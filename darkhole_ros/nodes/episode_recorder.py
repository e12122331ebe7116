"""``episode_recorder``: every contract topic into rosbag2 bags (MCAP, via rosbags), one per episode.

Raw subscriptions hand the serialized CDR bytes straight to the writer (no
re-serialization). ``<output>/bag/`` holds one complete rosbag2 bag per episode,
``episode_000_seed_4/``, ...: each ``bench/episode`` marker opens the next bag. A bag is
closed (MCAP summary and ``metadata.yaml`` written) when the orchestrator asks for it
(``~/close_bags``, std_srvs/Trigger: ``run_loop`` calls it after each episode and counts
the episode as finished only on the reply), once the next episode is under way, or
``idle_close`` s (2) after its last message. The MCAP chunk in progress is written and
flushed at every ``wfsc/step`` record, so the bag of the episode in progress, when a crash
(SIGKILL) leaves it without its summary, holds every step up to the last record:
``darkhole-recover`` rebuilds it. Messages go to the bag of their stamp's episode (stamped
before the first marker, to ``before_first_episode/``); a message of an episode whose bag is
closed opens a continuation of it. ``bench/reset`` (no stamp) is held until the next marker
and goes into the bag of the episode it starts. Between a reset and its marker (at most
``marker_wait`` s, 10) every stamped message is held, then filed by its stamp: the reset
state's surface and image, and the first probes, which carry the marker's stamp or a later
one, may be taken before the marker (other writers) and still go into the new episode's bag,
however late this node took the reset itself. Each
connection carries its publisher's QoS (``offered_qos_profiles``), so a replay keeps
latching. Beside ``bag/`` go copies of the parameter files and ``episodes.yaml`` (seed,
start stamp, bags and ``partial`` of every episode: true until its bag was closed on
request or by the next episode, and for a bag closed idle or at shutdown), replaced
atomically whenever it changes. SIGINT/SIGTERM first record what was already received,
then close the bags.
"""

from __future__ import annotations

import bisect
import json
import os
import shutil
import struct
import time
from collections import Counter
from pathlib import Path

import yaml
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from darkhole_ros.driver import nanoseconds

from .contract import TOPICS, episode_seed, stamp_nanoseconds
from .params import declare_value
from .runtime import run_node

__all__ = ["EpisodeRecorder", "main", "recorder_qos", "bag_qos", "ros_type_name", "header_stamp",
           "CLOSE_SERVICE"]

CLOSE_SERVICE = "close_bags"  # ~/close_bags: close every open bag once the topics are quiet

BEFORE_FIRST_EPISODE = "before_first_episode"
# Topics without a message in every episode (or without a stamp): not waited for before closing a bag.
UNORDERED = frozenset({"bench/reset", "bench/episode", "dm/saturation"})
# rclpy's "infinite" duration as rosbag2 writes it into metadata.yaml
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


def ros_type_name(message_type: type) -> str:
    """``sensor_msgs/msg/Image`` for the Python class of a message."""
    return f"{message_type.__module__.split('.')[0]}/msg/{message_type.__name__}"


def recorder_qos(topic: str) -> QoSProfile:
    """The recorder's subscription QoS: reliable, KEEP_ALL, the publisher's durability.

    A KEEP_LAST reader drops the oldest samples when callbacks lag behind a burst (with
    depth 50, 1079 of 2096 ``dm/surface`` states were recorded); history is not part of
    QoS matching, so a KEEP_ALL reader still matches (and, transient local, receives the
    latched value of) a KEEP_LAST 1 publisher.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=TOPICS[topic][1].durability)


def bag_qos(profile: QoSProfile) -> Qos:
    """A publisher's QoS as a rosbags ``offered_qos_profiles`` entry."""
    return Qos(history=QosHistory[profile.history.name], depth=profile.depth,
               reliability=QosReliability[profile.reliability.name],
               durability=QosDurability[profile.durability.name], deadline=_INFINITE,
               lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)


def header_stamp(data: bytes) -> int:
    """``header.stamp`` [ns] of a serialized message that starts with a ``std_msgs/Header`` (CDR)."""
    sec, nanosec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)
    return nanoseconds(sec, nanosec)


def _write_atomically(path: Path, text: str) -> None:
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(text)
    os.replace(temporary, path)


class _EpisodeBag:
    """One open rosbag2 bag: the messages stamped from ``start`` [ns] on (until the next bag's start)."""

    def __init__(self, path: Path, start: int, connections: dict, entry: dict | None) -> None:
        self.path, self.start, self.entry = path, start, entry
        self.unflushed = False
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.connections = {topic: self.writer.add_connection(*args, **kwargs)
                            for topic, (args, kwargs) in connections.items()}
        self.writer.storage.bio.flush()  # the MCAP header on disk: a bag killed now is still one
        self.last_write = time.monotonic()
        self.stamped: set[str] = set()  # topics written with a stamp of this episode
        self.reached: set[str] = set()  # topics that delivered a stamp >= start (newest bag only)

    def write(self, topic: str, stamp: int, data: bytes) -> None:
        """Write the serialized ``data`` of ``topic``, received at ``stamp`` [ns]."""
        self.writer.write(self.connections[topic], stamp, data)
        self.last_write = time.monotonic()
        self.unflushed = True

    def flush(self) -> None:
        """Write the MCAP chunk in progress and flush the file: what is written so far is on
        disk and survives a SIGKILL (``darkhole-recover`` rebuilds the bag from it)."""
        storage = self.writer.storage
        if storage.chunk.msgs:  # rosbags closes a chunk itself only past 1 MiB
            storage.close_chunk()
        storage.bio.flush()
        self.unflushed = False


class EpisodeRecorder(Node):
    """Records :data:`darkhole_ros.nodes.contract.TOPICS` into ``<output>/bag/<episode>/``.

    Messages go to the open bag of their stamp's episode: callbacks take one message per
    topic in turn, so the streams (five images per step) lag behind the records, and the
    previous episode's images are still arriving after the new marker. Each publisher
    sends in stamp order, so the previous bag is complete, and closed, once every topic it
    holds or that has a publisher (but the sparse :data:`UNORDERED` ones) has delivered a
    message of the new episode, or at shutdown. Any bag, the current one included, is also
    closed once it has received nothing for ``idle_close`` s, so that a finished episode
    is safe even when no other follows; a later message of that episode (a step slower
    than ``idle_close``, a straggler) opens a continuation bag, ``<bag>_part1``, ...

    Attributes
    ----------
    recorded : int
        Messages written so far (the shutdown drain of :func:`run_node` waits until it
        stops growing).
    last_message : float
        ``time.monotonic()`` of the last message received (the drain's quiet counts from it).
    """

    drain_on_shutdown = True

    def __init__(self) -> None:
        super().__init__("episode_recorder")
        output = declare_value(self, "output", "episode_bag", "folder that receives bag/, episodes.yaml "
                               "and the parameter files; bag/ must not exist yet", read_only=True)
        topics = declare_value(self, "topics", list(TOPICS), "contract topics to record", read_only=True)
        files = declare_value(self, "config_files", [""], "parameter files copied beside the bag",
                              read_only=True)
        unknown = sorted(set(topics) - set(TOPICS))
        if unknown:
            raise ValueError(f"topics: {unknown} are not contract topics ({sorted(TOPICS)})")
        self._output = Path(output)
        self._root = self._output / "bag"
        if self._root.exists():
            raise ValueError(f"output: {self._root} exists; give a new folder (a bag is never overwritten)")
        self._root.mkdir(parents=True)
        for name in filter(None, files):
            if Path(name).resolve() != (self._output / Path(name).name).resolve():
                shutil.copy(name, self._output / Path(name).name)
        typestore = get_typestore(Stores.ROS2_KILTED)
        self._connections = {
            topic: ((self.resolve_topic_name(topic), ros_type_name(TOPICS[topic][0])),
                    {"typestore": typestore, "offered_qos_profiles": [bag_qos(TOPICS[topic][1])]})
            for topic in topics}
        self._started = self.get_clock().now().nanoseconds
        self._open: list[_EpisodeBag] = []  # by start stamp
        self._episodes: list[dict] = []
        # every episode so far as (start [ns], bag name, episodes.yaml entry), by start
        self._starts: list[tuple[int, str, dict | None]] = [(0, BEFORE_FIRST_EPISODE, None)]
        self._parts: Counter[str] = Counter()
        self._resets: list[tuple[int, bytes]] = []  # (received [ns], data) until the next marker
        # stamped messages received while a reset waits for its marker: (topic, stamp, received, data)
        self._held: list[tuple[str, int, int, bytes]] = []
        self._reset_since = 0.0
        self._marker_wait = declare_value(self, "marker_wait", 10.0, "seconds the messages received after "
                                          "a bench/reset wait for its bench/episode marker", read_only=True)
        if not 0.01 <= self._marker_wait <= 60.0:
            raise ValueError(f"marker_wait: must be in [0.01, 60] s, got {self._marker_wait}")
        self.recorded = 0
        self._idle_close = declare_value(self, "idle_close", 2.0, "seconds without a message after which "
                                         "a bag is closed (a later message opens a continuation)",
                                         read_only=True)
        if not 0.1 <= self._idle_close <= 3600.0:
            raise ValueError(f"idle_close: must be in [0.1, 3600] s, got {self._idle_close}")
        self.create_timer(min(self._idle_close / 4, 0.5), self._close_idle)
        # 0.3 s: three heartbeats of the project's Fast DDS profile (environment.DDS_PROFILE), so
        # a sample dropped at this reader's port and repaired lands before a requested close
        self._settle = declare_value(self, "close_settle", 0.3, "seconds without a message before a "
                                     "~/close_bags request closes the open bags", read_only=True)
        if not 0.01 <= self._settle <= 10.0:
            raise ValueError(f"close_settle: must be in [0.01, 10] s, got {self._settle}")
        self.last_message = time.monotonic()
        self.create_service(Trigger, f"~/{CLOSE_SERVICE}", self._on_close_request)
        # Callbacks ready together run in subscription order: the reset request, then the
        # marker (published first) before the surface and the image of the reset state.
        first = ("bench/reset", "bench/episode")
        self._readers = {
            topic: self.create_subscription(TOPICS[topic][0], topic, self._writer_callback(topic),
                                            recorder_qos(topic), raw=True)
            for topic in sorted(topics, key=lambda name: first.index(name) if name in first else len(first))}
        self.get_logger().info(f"recording {len(topics)} topics into {self._root}, one bag per episode")

    def _writer_callback(self, topic: str):
        def callback(data: bytes) -> None:
            received = self.get_clock().now().nanoseconds
            self.recorded += 1
            self.last_message = time.monotonic()
            if topic == "bench/reset":  # no stamp: it goes with the episode it starts
                if not self._resets:
                    self._reset_since = time.monotonic()
                self._resets.append((received, data))
                return
            stamp = header_stamp(data)
            if topic == "bench/episode":
                if self._on_episode(deserialize_message(data, JointState)):
                    self._write_resets()
                self._record(topic, stamp, received, data)
                self._release_held()
            elif self._resets:
                # its marker not in yet, the episode the reset starts is not known: this node's
                # own time of the reset bounds nothing (it may take the reset after states of
                # the new episode were made, when its callbacks lag)
                self._held.append((topic, stamp, received, data))
            else:
                self._record(topic, stamp, received, data)
        return callback

    def _record(self, topic: str, stamp: int, received: int, data: bytes) -> None:
        """Write a stamped message into the bag of its stamp's episode."""
        bag = self._bag_for(stamp)
        bag.write(topic, received, data)
        if topic == "wfsc/step":  # a step's messages on disk: they survive a crash
            bag.flush()
        bag.stamped.add(topic)
        if bag is self._open[-1] and len(self._open) > 1:
            bag.reached.add(topic)
            self._close_finished()

    def _release_held(self) -> None:
        """The messages held while a reset waited for its marker, each into its stamp's bag."""
        held, self._held = self._held, []
        for message in held:
            self._record(*message)

    def _write_resets(self) -> None:
        """The ``bench/reset`` requests held so far, into the newest bag."""
        if not self._resets:
            return
        bag = self._bag_for(self._starts[-1][0])
        for received, data in self._resets:
            bag.write("bench/reset", received, data)
        self._resets = []

    def _close_finished(self) -> None:
        """Close the older bags once every ordered topic they hold or that has a publisher has
        delivered a message of the newest episode (the older episodes' are then all in)."""
        current = self._open[-1]
        live = {topic for topic, subscription in self._readers.items()
                if subscription.get_publisher_count() > 0}
        while len(self._open) > 1 and (self._open[0].stamped | live) - UNORDERED <= current.reached:
            self._close(self._open.pop(0), complete=True)

    def _bag_for(self, stamp: int) -> _EpisodeBag:
        """The bag of the episode ``stamp`` belongs to: its open one, or a new continuation."""
        start, name, entry = self._starts[bisect.bisect_right(self._starts, stamp, key=lambda e: e[0]) - 1]
        for bag in reversed(self._open):
            if bag.start == start:
                return bag
        return self._open_bag(start, name, entry)

    def _on_episode(self, message: JointState) -> bool:
        """Open the new episode's bag (the marker goes into it) and list the episode; return
        whether the marker started one."""
        try:
            seed = episode_seed(message)
        except ValueError as error:
            self.get_logger().error(f"bench/episode: recorded, no new episode: {error}")
            return False
        stamp = message.header.stamp
        start = stamp_nanoseconds(stamp)
        if start < self._started or start <= self._starts[-1][0]:
            self.get_logger().warning(f"bench/episode: seed {seed} stamped before the recording or the "
                                      "current episode (a latched or stale marker): recorded, no new episode")
            return False
        entry = {"seed": seed, "stamp": {"sec": stamp.sec, "nanosec": stamp.nanosec}, "bags": [],
                 "partial": True}
        self._episodes.append(entry)
        self._starts.append((start, f"episode_{len(self._episodes) - 1:03d}_seed_{seed}", entry))
        self._open_bag(*self._starts[-1])
        return True

    def _open_bag(self, start: int, name: str, entry: dict | None) -> _EpisodeBag:
        """Open ``name`` (or its next continuation) among the open bags, in start order; list
        it in ``entry``."""
        folder = f"{name}_part{self._parts[name]}" if self._parts[name] else name
        self._parts[name] += 1
        bag = _EpisodeBag(self._root / folder, start, self._connections,
                          entry if self._parts[name] == 1 else None)
        self._open.insert(bisect.bisect_right([b.start for b in self._open], start), bag)
        if entry is not None:
            entry["bags"].append(f"bag/{folder}")
            self._write_episodes()
        return bag

    def _write_episodes(self) -> None:
        _write_atomically(self._output / "episodes.yaml", yaml.safe_dump({"episodes": self._episodes}))

    def _close_idle(self) -> None:
        """Close the oldest bags that have received nothing for ``idle_close`` s (also a topic
        that stopped publishing, e.g. both controllers inactive, never reaches the new episode),
        and flush the others that have unflushed messages (a straggler in a continuation bag).
        A reset whose marker has not come in ``marker_wait`` s (the bench ignored it) goes into
        the newest bag with the messages held for it."""
        if self._resets and time.monotonic() - self._reset_since > self._marker_wait:
            self._write_resets()
            self._release_held()
        while self._open and time.monotonic() - self._open[0].last_write > self._idle_close:
            self._close(self._open.pop(0), complete=False)
        for bag in self._open:
            if bag.unflushed and time.monotonic() - bag.last_write > self._settle:
                bag.flush()

    def _on_close_request(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """``~/close_bags``: close every open bag once nothing has arrived for ``close_settle``
        s (the caller has paused the loop: what is still in flight arrives first); every
        episode so far is then complete. Until then the reply is ``success: false`` (ask
        again). The message lists the bags closed, as JSON."""
        quiet = time.monotonic() - self.last_message
        if quiet < self._settle:
            response.success = False
            response.message = f"messages still arriving ({quiet:.2f} s quiet of {self._settle} s)"
            return response
        closed = []
        while self._open:
            bag = self._open.pop(0)
            self._close(bag, complete=True)
            closed.append(f"bag/{bag.path.name}")
        for entry in self._episodes:
            entry["partial"] = False
        self._write_episodes()
        response.success, response.message = True, json.dumps({"closed": closed})
        return response

    def _close(self, bag: _EpisodeBag, complete: bool) -> None:
        """Close ``bag``; its episode is complete when the loop said so (a request, the next
        episode), partial when it was closed idle or at shutdown."""
        bag.writer.close()
        if bag.entry is not None:
            bag.entry["partial"] = not complete
            self._write_episodes()
        self.get_logger().info(f"bag closed: {bag.path}" + ("" if complete else " (partial)"))

    def close(self) -> None:
        """Flush and close the open bags (called on shutdown)."""
        self._write_resets()  # requests no episode followed
        self._release_held()
        while self._open:
            self._close(self._open.pop(0), complete=False)


def main(args: list[str] | None = None) -> int:
    """Console script ``episode_recorder``."""
    return run_node(EpisodeRecorder, args)


if __name__ == "__main__":
    raise SystemExit(main())
