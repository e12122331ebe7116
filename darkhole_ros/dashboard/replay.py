"""Replay of a recorded run in the dashboard page (``darkhole-dashboard --bag RUN``).

The run's bags (rosbag2, MCAP, one or more per episode: ``episode_recorder``) are read
with ``rosbags``, no ROS needed. A step of an episode is its ``wfsc/step`` record; what the
page shows at that step is what was exposed there: the ``camera/image`` and the
``dm/surface`` whose ``header.stamp`` equals the record's (the contract's stamp equality),
the clamped actuators of that state (``dm/saturation``) and the estimate made from it
(``wfsc/estimate``, none at the last step: no probe follows the last correction). A bag
without ``metadata.yaml`` (the episode still being recorded, or cut short by a crash) is
read up to its last complete chunk, and the page says so. The run is read again whenever
a page (re)loads, so reloading shows what a run in progress has added.
"""

from __future__ import annotations

import json
import math
import re
import signal
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.typesys import Stores, get_typestore

from darkhole_ros import roster
from darkhole_ros.commandline import OneLineParser
from darkhole_ros.config_schema import merge_parameter_files
from darkhole_ros.driver import check_actuator_values, decode_step, image_to_array, nanoseconds
from darkhole_ros.experiments.recover import read_truncated_mcap
from darkhole_ros.optics import BenchConfig, load_config

from .frames import (
    Frame,
    PageLayout,
    array_frame,
    finite_or_none,
    saturated_actuators,
    stamp_text,
    text_frame,
)
from .server import DEFAULT_PORT, DashboardServer, check_port

__all__ = ["RunReplay", "ReplayEpisode", "ReplayStep", "dashboard_main"]

# The topics the page shows, the only ones deserialized. The others a bag holds are skipped unread,
# deliberately: the commands (dm/correction, dm/probe, bench/reset), the probe images (wfsc/probes,
# 64FC4: four frames per step, the largest messages of a bag), the science frame (the step's
# camera/image is shown), the validity and conditioning maps and the EFC increment.
_TOPICS = ("bench/episode", "wfsc/step", "camera/image", "dm/surface", "dm/saturation", "wfsc/estimate")
_TYPESTORE = get_typestore(Stores.ROS2_KILTED)
_BEFORE_FIRST_EPISODE = "before_first_episode"
_EPISODE_NAME = re.compile(r"^episode_\d+_seed_(\d+)(_part\d+)?$")


@dataclass
class ReplayStep:
    """What the page shows at one step: the state of one ``wfsc/step`` record.

    Attributes
    ----------
    step : int
    contrast : float
        The record's dark-hole contrast.
    stamp : int
        [ns] the DM state's stamp, shared by its image, surface and estimate.
    image : ndarray or None
        The ``camera/image`` of that stamp [contrast].
    surface : ndarray
        The applied surface [m]: ``dm/surface`` of that stamp (the record's own copy, ``u_t``,
        when the bag lacks it).
    surface_topic : str
        Where ``surface`` comes from.
    saturated : list of int
        Clamped actuators (command indices) in that state.
    requested : list of float
        Their requested OPD [m].
    estimate : ndarray or None
        The complex field estimate made from that state [sqrt(contrast)].
    """

    step: int
    contrast: float
    stamp: int
    image: np.ndarray | None
    surface: np.ndarray
    surface_topic: str
    saturated: list[int] = field(default_factory=list)
    requested: list[float] = field(default_factory=list)
    estimate: np.ndarray | None = None


@dataclass
class ReplayEpisode:
    """One recorded episode: its seed, its bags, the steps they hold and what is missing."""

    name: str
    seed: int
    partial: bool
    steps: list[ReplayStep]
    notes: list[str]


class RunReplay:
    """A recorded run as the dashboard's frame source (:class:`.server.FrameSource`).

    Parameters
    ----------
    path : Path
        A run folder (``run_loop --out``, or an ``episode_recorder`` output), its ``bag/``,
        or one episode's bag folder.

    Raises
    ------
    ValueError
        In one line, when ``path`` holds no bag or a bag cannot be read.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._read()

    @property
    def episodes(self) -> list[ReplayEpisode]:
        """The episodes read last."""
        return self._episodes

    def snapshot(self) -> list[Frame]:
        """Read the run again (a run in progress grows), then its index and its first step."""
        notice = []
        with self._lock:
            try:
                self._read()
            except ValueError as error:  # e.g. a bag removed meanwhile: keep what was read
                notice = [text_frame("notice", text=f"could not read the run again: {error}")]
            frames = [self._layout.frame("replay", source=str(self.path), notes=self._notes),
                      text_frame("replay", episodes=[self._summary(i) for i in range(len(self._episodes))]),
                      *notice]
            if self._episodes and self._episodes[0].steps:
                frames += self._step_frames(0, 0)
            return frames

    def answer(self, request: dict) -> list[Frame]:
        """``{"select": [episode, step]}`` -> that step's frames (nothing for another request)."""
        selection = request.get("select")
        if not (isinstance(selection, list) and len(selection) == 2
                and all(isinstance(value, int) for value in selection)):
            return []
        episode, step = selection
        with self._lock:
            if not (0 <= episode < len(self._episodes) and 0 <= step < len(self._episodes[episode].steps)):
                return [text_frame("notice", text=f"no step {step} in episode {episode}")]
            return self._step_frames(episode, step)

    def latest(self, kind: str) -> Frame | None:
        """None: a replay sends its frames as answers, it has no stream."""
        return None

    # ------------------------------------------------------------------ reading
    def _read(self) -> None:
        run_dir, bags = _locate(self.path)
        self._notes: list[str] = []
        config, steps = self._configuration(run_dir)
        self._controller = self._controller_of(run_dir)
        self._snr = config.noise.snr
        layout = PageLayout.from_bench(config, steps or 1)
        self._episodes = [episode for name, seed, folders, partial in _episode_list(run_dir, bags)
                          if (episode := _read_episode(name, seed, folders, partial, layout)) is not None]
        if steps is None:
            found = max((len(episode.steps) - 1 for episode in self._episodes), default=1)
            layout = PageLayout.from_bench(config, max(found, 1))
        self._layout = layout
        if not self._episodes:
            self._notes.append("no episode recorded yet: reload the page to read the run again")

    def _configuration(self, run_dir: Path | None) -> tuple[BenchConfig, int | None]:
        """The bench configuration and steps of the run (``run.json``), else the shipped defaults."""
        record = _json(run_dir / "run.json") if run_dir is not None else None
        names = _parameter_files(record) if record is not None else None
        if names is None:
            self._notes.append("no run.json beside the bags: geometry and SNR of the shipped bench.yaml")
            return load_config(None), None
        params = []
        for name in names:
            path = Path(name)
            params.append(path if path.is_file() else run_dir / path.name)  # a run folder moved since
        try:
            bench = load_config(params) if "bench" in merge_parameter_files(params) else BenchConfig()
        except ValueError as error:  # e.g. a run of an older version, or its files moved away
            self._notes.append(f"the run's parameter files do not load ({error}): geometry and SNR of the "
                               "shipped bench.yaml")
            bench = load_config(None)
        steps = record.get("steps")
        return bench, steps if isinstance(steps, int) and steps > 0 else None

    def _controller_of(self, run_dir: Path | None) -> str | None:
        if run_dir is None:
            return None
        results = _json(run_dir / "results.json")
        if results is not None and isinstance(results.get("controller"), str):
            return results["controller"]
        record = _json(run_dir / "run.json")
        if record is not None and isinstance(record.get("nodes"), dict):  # a run before its first result
            started = {node.name for node in roster.NODES
                       if node.role == "controller" and node.name in record["nodes"]}
            return next((choice for choice in roster.CONTROLLERS
                         if {node.name for node in roster.NODES if choice in node.serves} == started), None)
        return None

    # ------------------------------------------------------------------ frames
    def _summary(self, index: int) -> dict:
        episode = self._episodes[index]
        return {"index": index, "name": episode.name, "seed": episode.seed, "partial": episode.partial,
                "notes": episode.notes, "controller": self._controller, "snr": finite_or_none(self._snr),
                "finished": True, "start": stamp_text(episode.steps[0].stamp) if episode.steps else None,
                "points": [[s.step, s.contrast, stamp_text(s.stamp)] for s in episode.steps]}

    def _step_frames(self, index: int, position: int) -> list[Frame]:
        step = self._episodes[index].steps[position]
        stamp = {"stamp": stamp_text(step.stamp), "t": step.stamp * 1e-9}
        frames = [text_frame("selected", episode=index, step=step.step, contrast=step.contrast,
                             surface_topic=step.surface_topic, **stamp)]
        if step.image is not None:
            frames.append(array_frame("image", step.image, **stamp))
        else:
            frames.append(text_frame("missing", panel="image",
                                     text="no camera/image with this stamp in the bag", **stamp))
        frames.append(array_frame("dm", step.surface * 1e9, saturated=step.saturated,
                                  requested_nm=[value * 1e9 for value in step.requested], **stamp))
        if step.estimate is not None:
            planes = np.stack([step.estimate.real, step.estimate.imag])
            frames.append(array_frame("estimate", planes, **stamp))
        else:
            last = step.step == len(self._episodes[index].steps) - 1
            frames.append(text_frame("missing", panel="estimate", text=(
                "no estimate at the last step (no probe follows the last correction)" if last
                else "no wfsc/estimate with this stamp in the bag"), **stamp))
        return frames


def _json(path: Path) -> dict | None:
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def _parameter_files(record: dict) -> list[str] | None:
    """The parameter files of a ``run.json``: ``params``, or (older runs) the ``--params-file`` of its
    DM + camera driver (the first node of role bench it lists)."""
    if isinstance(record.get("params"), list):
        return record["params"]
    nodes = record.get("nodes") if isinstance(record.get("nodes"), dict) else {}
    arguments = next((nodes[node.name] for node in roster.NODES
                      if node.role == "bench" and node.name in nodes), None)
    if not isinstance(arguments, list):
        return None
    return [value for flag, value in zip(arguments, arguments[1:], strict=False) if flag == "--params-file"]


def _is_bag(folder: Path) -> bool:
    return (folder / "metadata.yaml").is_file() or (folder / f"{folder.name}.mcap").is_file()


def _locate(path: Path) -> tuple[Path | None, list[Path]]:
    """``(run folder or None, bag folders)`` of a run folder, its ``bag/`` or one bag folder."""
    if not path.is_dir():
        raise ValueError(f"{path}: no such folder")
    if _is_bag(path):
        run_dir = path.parent.parent if path.parent.name == "bag" else None
        return run_dir, [path]
    root = path / "bag" if (path / "bag").is_dir() else path
    bags = sorted(folder for folder in root.iterdir() if folder.is_dir() and _is_bag(folder))
    if not bags:
        raise ValueError(f"{path}: not a run folder: no rosbag2 bag in {root} (give the --out folder of "
                         "run_loop, or the output of episode_recorder)")
    return (root.parent if root.name == "bag" else None), bags


def _episode_list(run_dir: Path | None, bags: list[Path]) -> list[tuple[str, int | None, list[Path], bool]]:
    """``(name, seed, bag folders, partial)`` of every episode, from ``episodes.yaml`` when there is one
    (it lists continuation bags), else one episode per bag folder name."""
    import yaml

    listed = None
    if run_dir is not None:
        try:
            listed = yaml.safe_load((run_dir / "episodes.yaml").read_text())["episodes"]
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            listed = None
    chosen = set(bags)
    episodes = []
    if isinstance(listed, list):
        for entry in listed:
            folders = [run_dir / name for name in entry.get("bags", [])]
            folders = [folder for folder in folders if folder in chosen]
            if folders:
                episodes.append((folders[0].name, entry.get("seed"), folders, bool(entry.get("partial"))))
        return episodes
    by_name: dict[str, list[Path]] = {}
    for folder in bags:
        match = _EPISODE_NAME.match(folder.name)
        if folder.name == _BEFORE_FIRST_EPISODE:
            continue
        base = folder.name[:match.start(2)] if match and match.group(2) else folder.name
        by_name.setdefault(base, []).append(folder)
    for base, folders in by_name.items():
        match = _EPISODE_NAME.match(base)
        episodes.append((base, int(match.group(1)) if match else None, folders, False))
    return episodes


def _bag_messages(folder: Path) -> tuple[list[tuple[str, str, bytes]], bool]:
    """``([(topic, type, CDR bytes)], complete)`` of a bag; one without ``metadata.yaml`` (being
    written, or cut short) up to its last complete MCAP chunk."""
    if (folder / "metadata.yaml").is_file():
        try:
            with Reader(folder) as reader:
                return [(c.topic, c.msgtype, bytes(raw)) for c, _, raw in reader.messages()], True
        except (ReaderError, OSError) as error:
            raise ValueError(f"{folder}: not a readable rosbag2 bag: {error}") from None
    try:
        recovered = read_truncated_mcap(folder / f"{folder.name}.mcap")
    except OSError as error:
        raise ValueError(f"{folder}: cannot read its MCAP file: {error.strerror}") from None
    return [(*recovered.channels[channel][:2], data) for channel, _, data in recovered.messages], False


def _relative(topic: str) -> str | None:
    """The contract name of a recorded topic (``/thd2/camera/image`` -> ``camera/image``)."""
    return next((name for name in _TOPICS if topic == f"/{name}" or topic.endswith(f"/{name}")), None)


def _stamp(message: object) -> int:
    """``header.stamp`` [ns] of a deserialized message (:func:`darkhole_ros.driver.nanoseconds`)."""
    return nanoseconds(message.header.stamp.sec, message.header.stamp.nanosec)


def _image(message: object, shape: tuple[int, int]) -> np.ndarray:
    """The array of a recorded ``sensor_msgs/Image`` (float64, complex for ``64FC2``).

    Raises
    ------
    ValueError
        On an encoding other than 32FC1, 64FC1, 64FC2, a buffer that does not match its header,
        or another shape than the detector's.
    """
    if (message.height, message.width) != shape:
        raise ValueError(f"{message.width}x{message.height}, expected {shape[1]}x{shape[0]}")
    return image_to_array(message, ("32FC1", "64FC1", "64FC2"))


def _read_episode(name: str, seed: int | None, folders: list[Path], partial: bool,
                  layout: PageLayout) -> ReplayEpisode | None:
    """The steps of one episode from its bags (None for a bag with no episode marker or record)."""
    notes = []
    by_topic: dict[str, list] = {topic: [] for topic in _TOPICS}
    for folder in folders:
        messages, complete = _bag_messages(folder)
        if not complete:
            notes.append(f"{folder.name} has no metadata.yaml: still being recorded, or cut short "
                         "(darkhole-recover rebuilds it); shown up to its last complete chunk")
        for topic, msgtype, data in messages:
            relative = _relative(topic)
            if relative is None:
                continue
            try:
                by_topic[relative].append(_TYPESTORE.deserialize_cdr(data, msgtype))
            except Exception as error:  # noqa: BLE001 - a corrupt message: rosbags raises what its parser hits
                notes.append(f"{folder.name}: a {relative} message left out: it does not decode ({error})")
    markers = by_topic["bench/episode"]
    start = min((_stamp(marker) for marker in markers), default=None)
    if seed is None and markers:
        values = dict(zip(markers[0].name, markers[0].position, strict=False))
        seed = int(values["seed"]) if math.isfinite(values.get("seed", math.nan)) else None
    records = sorted(_by_stamp([r for r in by_topic["wfsc/step"] if start is None or _stamp(r) >= start],
                               lambda m: decode_step(m.name, m.position, layout.n_actuators), "wfsc/step",
                               notes).items())
    if seed is None or not records:
        return None
    if partial:
        notes.append("partial: its bag was not closed at the loop's request (a crash, or still running)")
    shape = layout.dark_hole.shape
    images = _by_stamp(by_topic["camera/image"], lambda m: _image(m, shape), "camera/image", notes)
    estimates = _by_stamp(by_topic["wfsc/estimate"], lambda m: _image(m, shape), "wfsc/estimate", notes)
    surfaces = _by_stamp(by_topic["dm/surface"],
                         lambda m: check_actuator_values(m.position, m.name, layout.n_actuators),
                         "dm/surface", notes)
    saturations = _by_stamp(by_topic["dm/saturation"],
                            lambda m: saturated_actuators(m.name, m.position, layout.n_actuators),
                            "dm/saturation", notes)
    steps = []
    for stamp, record in records:
        if record.step != len(steps):  # a gap: the steps after it are not this sequence
            break
        surface, topic = surfaces.get(stamp), "dm/surface"
        if surface is None:
            surface, topic = record.surface, "wfsc/step (no dm/surface)"
        saturated, requested = saturations.get(stamp, ([], []))
        steps.append(ReplayStep(len(steps), record.contrast, stamp, images.get(stamp), surface,
                                topic, saturated, requested, estimates.get(stamp)))
        if images.get(stamp) is None:
            notes.append(f"step {len(steps) - 1}: no camera/image with its stamp")
    return ReplayEpisode(name, seed, partial, steps, notes)


def _by_stamp(messages: list, decode, topic: str, notes: list[str]) -> dict[int, object]:
    """``{stamp: decode(message)}``; a message that does not decode is left out, with a note."""
    found = {}
    for message in messages:
        try:
            found[_stamp(message)] = decode(message)
        except ValueError as error:
            notes.append(f"{topic} at {stamp_text(_stamp(message))} left out: {error}")
    return found


def dashboard_main(argv: list[str] | None = None) -> int:
    """``darkhole-dashboard --bag RUN``: serve the replay page until Ctrl-C or SIGTERM; returns the exit
    status."""
    parser = OneLineParser(prog="darkhole-dashboard", description=__doc__.splitlines()[0])
    parser.add_argument("--bag", type=Path, required=True, metavar="RUN",
                        help="run folder (run_loop --out, or an episode_recorder output), its bag/ or one "
                             "episode's bag")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="port on 127.0.0.1 (0: any free one)")
    args = parser.parse_args(argv)
    try:
        check_port(args.port, "--port")
        replay = RunReplay(args.bag)
        server = DashboardServer(args.port, "--port")
        url = server.start(replay)
    except ValueError as error:
        parser.error(str(error))
    print(f"darkhole-dashboard: {len(replay.episodes)} episode(s) of {args.bag}: open {url} (Ctrl-C stops)",
          flush=True)
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):  # also where a shell started it with SIGINT ignored
        signal.signal(number, lambda received, frame: stop.set())
    try:
        stop.wait()
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    sys.exit(dashboard_main())
