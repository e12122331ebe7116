"""The live page's state, fed with plain values by the ``dashboard`` node (no ROS here).

Records (markers, step records, the node table) become text frames at once (:mod:`.frames`).
Arrays (the camera frame, the estimate, the DM surface) arrive far faster than a page
draws (five exposures per loop step): each input only replaces the newest of its kind,
with a ``load`` function that decodes it, and the server is told which kind changed; the
array is decoded and encoded (:meth:`LiveView.latest`) only when a page is ready to draw
it, at most once per state. A page that connects later gets :meth:`LiveView.snapshot`:
the layout, every episode's contrast so far, the newest arrays and the node table.
Inputs arrive on the node's thread and frames are made on the server's: a lock keeps
them consistent.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .frames import Frame, PageLayout, array_frame, finite_or_none, stamp_text, text_frame

__all__ = ["ARRAY_KINDS", "LiveView", "Loader", "NodeStatus"]

ARRAY_KINDS = ("image", "estimate", "dm")
Loader = Callable[[], np.ndarray]
"""Decodes a received message into its array; raises ``ValueError`` when it is malformed (and
reports it: the node logs it)."""


class _Newest(NamedTuple):
    stamp: int
    load: Loader
    fields: dict


@dataclass(frozen=True)
class NodeStatus:
    """What the node learnt about one node of the loop in its last poll.

    Attributes
    ----------
    present : bool
        The node is in the ROS graph.
    answering : bool
        It answered its ``~/ready`` service recently.
    lifecycle : str or None
        Its lifecycle state (``active``, ...), for lifecycle nodes.
    active : bool or None
        Its ``active`` parameter, for controllers.
    """

    present: bool
    answering: bool
    lifecycle: str | None = None
    active: bool | None = None


@dataclass
class _Episode:
    index: int
    seed: int
    start: int  # [ns] stamp of the reset state (= its step-0 record's)
    snr: float
    controller: str | None = None
    points: dict[int, tuple[float, int]] = field(default_factory=dict)  # step -> (contrast, stamp)
    finished: bool = False

    def summary(self, points: bool = True) -> dict:
        """The episode as the page keeps it; without its points, the header a step record carries."""
        header = {"index": self.index, "seed": self.seed, "start": stamp_text(self.start),
                  "controller": self.controller, "snr": finite_or_none(self.snr), "finished": self.finished}
        if not points:
            return header
        return {**header, "points": [[step, contrast, stamp_text(stamp)]
                                     for step, (contrast, stamp) in sorted(self.points.items())]}


class LiveView:
    """The live dashboard: episodes, latest arrays, node table and stall warnings.

    Parameters
    ----------
    layout : PageLayout
        Geometry of the loop's bench.
    publish : callable
        ``publish(frame)`` sends a text frame to every connected page (thread-safe).
    touch : callable
        ``touch(kind)`` tells the server that the newest array of ``kind`` changed (thread-safe).
    snr : float
        The bench's photon-noise SNR (``inf``: noiseless), shown with every episode.
    publishers : mapping
        ``{topic: node}``: the node that publishes each input topic (the contract's), so
        that the node table says when each node was last heard from.
    controllers : mapping
        ``{label: node}`` of the controllers: an episode's controller is the label of the
        nodes whose ``active`` is true (``rl`` runs beside a passive ``efc_controller``).
    stall_after : float
        [s] an episode in progress with nothing received for this long is a stalled loop.
    max_episodes : int
        Finished episodes kept for the contrast plot.
    clock : callable
        Monotonic seconds (a test passes its own).
    """

    def __init__(self, layout: PageLayout, publish: Callable[[Frame], None], touch: Callable[[str], None],
                 snr: float,
                 publishers: Mapping[str, str], controllers: Mapping[str, str], stall_after: float = 5.0,
                 max_episodes: int = 100, clock: Callable[[], float] = time.monotonic) -> None:
        if not stall_after > 0:
            raise ValueError(f"stall_after: must be > 0 s, got {stall_after}")
        self.layout, self._publish, self._touch, self._snr = layout, publish, touch, snr
        self._publishers, self._controllers = dict(publishers), dict(controllers)
        self._stall_after, self._max_episodes = stall_after, max_episodes
        self._clock = clock
        self._lock = threading.Lock()
        self._episodes: list[_Episode] = []
        self._orphans: list[tuple[int, int, float]] = []  # (stamp, step, contrast) before their marker
        self._newest: dict[str, _Newest] = {}  # kind -> the newest array, still to decode
        self._frames: dict[str, tuple[int, Frame | None]] = {}  # kind -> (stamp, its frame once made)
        self._saturation: dict[int, tuple[list[int], list[float]]] = {}  # stamp -> (indices, requested)
        self._heard: dict[str, tuple[float, str]] = {}  # node -> (when, topic)
        self._last_message: tuple[float, str] | None = None
        self._nodes: dict[str, NodeStatus] = {}
        self._seen_up: set[str] = set()
        self._controller: str | None = None

    # ---------------------------------------------------------------- inputs
    def on_episode(self, seed: int, stamp: int) -> None:
        """A ``bench/episode`` marker: a new episode starts at ``stamp`` [ns]."""
        with self._lock:
            self._heard_on("bench/episode")
            if any(episode.start == stamp for episode in self._episodes):
                return
            if self._episodes:
                self._episodes[-1].finished = True
            index = self._episodes[-1].index + 1 if self._episodes else 0
            self._episodes.append(_Episode(index, seed, stamp, self._snr, self._controller))
            del self._episodes[:-self._max_episodes - 1]
            frames = [text_frame("episode", episode=self._episodes[-1].summary())]
            orphans, self._orphans = self._orphans, []
            for record in orphans:
                frames += self._add_step(*record)
        self._send(frames)

    def on_step(self, step: int, contrast: float, stamp: int) -> None:
        """A ``wfsc/step`` record: the dark-hole contrast of ``step`` at the state ``stamp`` [ns]."""
        with self._lock:
            self._heard_on("wfsc/step")
            frames = self._add_step(stamp, step, contrast)
        self._send(frames)

    def on_image(self, stamp: int, load: Loader, received: int | None = None) -> None:
        """A ``camera/image`` frame [contrast] exposed under the DM state ``stamp`` [ns]; ``received``:
        wall clock [ns] when the node got it (the page measures its latency from both)."""
        self._offer("image", stamp, load, "camera/image",
                    received=None if received is None else received * 1e-9)

    def on_science(self, stamp: int, load: Loader) -> None:
        """A step's science frame (``wfsc/science``, reliable): shown unless a newer frame was."""
        self._offer("image", stamp, load, "wfsc/science", received=None)

    def on_estimate(self, stamp: int, load: Loader) -> None:
        """A complex field estimate [sqrt(contrast)] made from the state ``stamp`` [ns]."""
        self._offer("estimate", stamp, lambda: _planes(load()), "wfsc/estimate")

    def on_surface(self, stamp: int, load: Loader, topic: str = "dm/surface") -> None:
        """The applied DM surface [m] of the state ``stamp`` [ns] (from ``topic``)."""
        self._offer("dm", stamp, lambda: np.asarray(load()) * 1e9, topic)

    def on_saturation(self, indices: list[int], requested: list[float], stamp: int) -> None:
        """Clamped actuators (command indices) and their requested OPD [m] in the state ``stamp``."""
        with self._lock:
            self._heard_on("dm/saturation")
            self._saturation[stamp] = (list(indices), [value * 1e9 for value in requested])
            while len(self._saturation) > 64:
                del self._saturation[min(self._saturation)]
            shown = "dm" in self._newest and self._newest["dm"].stamp == stamp  # it came after its surface
            if shown:
                self._frames.pop("dm", None)
        if shown:
            self._touch("dm")

    def heard(self, topic: str) -> None:
        """A message of ``topic`` that the page does not show (a controller's increment): its publisher
        is alive."""
        with self._lock:
            self._heard_on(topic)

    def set_nodes(self, statuses: Mapping[str, NodeStatus]) -> None:
        """The node table of the latest poll; sends it with the current warnings."""
        with self._lock:
            self._nodes = dict(statuses)
            self._seen_up |= {name for name, status in statuses.items() if status.answering}
            active = [label for label, node in self._controllers.items()
                      if statuses.get(node, NodeStatus(False, False)).active]
            self._controller = "+".join(active) if active else None
            if self._episodes and not self._episodes[-1].finished and self._controller is not None:
                self._episodes[-1].controller = self._controller
            frame = self._status_frame()
        self._send([frame])

    # ---------------------------------------------------------------- outputs
    def snapshot(self) -> list[Frame]:
        """Everything a page that connects now needs, in order."""
        arrays = [frame for kind in ARRAY_KINDS if (frame := self.latest(kind)) is not None]
        with self._lock:
            return [self.layout.frame("live"),
                    text_frame("history", episodes=[episode.summary() for episode in self._episodes]),
                    *arrays, self._status_frame()]

    def latest(self, kind: str) -> Frame | None:
        """The binary frame of the newest array of ``kind`` (decoded now if it was not yet), or
        None when there is none or it does not decode."""
        with self._lock:
            newest = self._newest.get(kind)
            made = self._frames.get(kind)
            if newest is None or (made is not None and made[0] == newest.stamp):
                return None if made is None else made[1]
            saturation = self._saturation.get(newest.stamp, ([], []))
        try:  # outside the lock: the node's thread keeps offering meanwhile
            values = newest.load()
        except ValueError:
            frame = None
        else:
            fields = dict(newest.fields)
            if kind == "dm":
                fields.update(saturated=saturation[0], requested_nm=saturation[1])
            frame = array_frame(kind, values, stamp=stamp_text(newest.stamp), t=newest.stamp * 1e-9, **fields)
        with self._lock:
            if self._newest.get(kind) is newest:
                self._frames[kind] = (newest.stamp, frame)
        return frame

    def warnings(self) -> list[str]:
        """The warnings the page shows now: a stalled loop, nodes that went down."""
        with self._lock:
            return self._warnings()

    # ---------------------------------------------------------------- internals
    def _send(self, frames: list[Frame]) -> None:
        for frame in frames:
            self._publish(frame)

    def _heard_on(self, topic: str) -> None:
        now = self._clock()
        self._last_message = (now, topic)
        node = self._publishers.get(topic)
        if node is not None:
            self._heard[node] = (now, topic)

    def _offer(self, kind: str, stamp: int, load: Loader, topic: str, **fields: object) -> None:
        with self._lock:
            self._heard_on(topic)
            newest = self._newest.get(kind)
            if newest is not None and stamp <= newest.stamp:  # a science frame already offered, or older
                return
            self._newest[kind] = _Newest(stamp, load, fields)
        self._touch(kind)

    def _add_step(self, stamp: int, step: int, contrast: float) -> list[Frame]:
        """Add a record to the episode it belongs to (the latest started at or before its stamp)."""
        episode = next((e for e in reversed(self._episodes) if e.start <= stamp), None)
        if episode is None or (step == 0 and episode.start != stamp):  # its marker is still to come
            self._orphans = [*self._orphans[-63:], (stamp, step, contrast)]
            return []
        episode.points[step] = (contrast, stamp)
        if episode is self._episodes[-1] and episode.controller is None:
            episode.controller = self._controller
        episode.finished = episode.finished or step >= self.layout.steps
        return [text_frame("step", episode=episode.summary(points=False), step=step, contrast=contrast,
                           stamp=stamp_text(stamp))]

    def _status_frame(self) -> Frame:
        now = self._clock()
        nodes = []
        for name, status in self._nodes.items():
            state = ("up" if status.answering else "down" if name in self._seen_up
                     else "starting" if status.present else "not running")
            heard = self._heard.get(name)
            age = None if heard is None else round(now - heard[0], 1)
            nodes.append({"name": name, "state": state, "lifecycle": status.lifecycle,
                          "active": status.active, "last_heard": age})
        return text_frame("status", nodes=nodes, warnings=self._warnings(), controller=self._controller)

    def _warnings(self) -> list[str]:
        now = self._clock()
        warnings = []
        current = self._episodes[-1] if self._episodes else None
        if current is not None and not current.finished and self._last_message is not None:
            quiet = now - self._last_message[0]
            if quiet > self._stall_after:
                step = max(current.points, default=-1)
                topic = self._last_message[1]
                warnings.append(
                    f"loop stalled: seed {current.seed} at step {step} of {self.layout.steps}, nothing "
                    f"received for {quiet:.0f} s (last: {topic} from {self._publishers.get(topic, '?')})")
        for name, status in self._nodes.items():
            if name in self._seen_up and not status.answering:
                why = "no ~/ready answer" if status.present else "gone from the ROS graph"
                warnings.append(f"{name} is down ({why})")
        return warnings


def _planes(field_estimate: np.ndarray) -> np.ndarray:
    """``(2, h, w)`` real and imaginary planes of a complex map."""
    return np.stack([field_estimate.real, field_estimate.imag])
