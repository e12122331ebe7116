"""The dashboard: its frames and live state (no ROS), its answers to bad input, and the page
itself in a real browser (Debian's headless Chromium through Selenium) on a live EFC episode
and on that episode's bag."""

from __future__ import annotations

import json
import re
import shutil
import socket
import struct
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from conftest import PARAMS, bags, domain, params_args

from darkhole_ros.dashboard.browser import browser_missing, open_page, wait_for
from darkhole_ros.dashboard.frames import PageLayout, array_frame
from darkhole_ros.dashboard.live import LiveView, NodeStatus
from darkhole_ros.dashboard.replay import RunReplay, dashboard_main
from darkhole_ros.dashboard.server import DashboardServer, check_port
from darkhole_ros.optics import BenchConfig

# 20 steps: the live episode lasts long enough (0.2-1 s) for the page to draw more than its last
# frame even when the machine is loaded (at 5 steps a loaded run drew only the final one)
STEPS = 20
LAYOUT = PageLayout.from_bench(BenchConfig(), STEPS)
CONTROLLERS = {"efc": "efc_controller", "rl": "rl_policy"}


class Clock:
    """A monotonic clock the test moves."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def live_view(clock: Clock, sent: list, touched: list | None = None) -> LiveView:
    publishers = {"camera/image": "bench_sim", "wfsc/step": "pwp_estimator"}
    return LiveView(LAYOUT, sent.append, (touched if touched is not None else []).append, float("inf"),
                    publishers, CONTROLLERS, stall_after=5.0, clock=clock)


def header(frame) -> dict:
    length, = struct.unpack_from("<I", frame.wire)
    return json.loads(frame.wire[4:4 + length])


def test_binary_frame_is_a_json_header_then_aligned_float32():
    values = np.arange(6, dtype=np.float64).reshape(2, 3) * 1e-9
    wire = array_frame("image", values, stamp="12.000000034").wire
    length, = struct.unpack_from("<I", wire)
    header = json.loads(wire[4:4 + length])
    assert header == {"kind": "image", "shape": [2, 3], "stamp": "12.000000034"}
    assert (4 + length) % 4 == 0  # Float32Array needs an aligned offset
    sent = np.frombuffer(wire[4 + length:], "<f4").reshape(2, 3)
    np.testing.assert_array_equal(sent, values.astype(np.float32))


def test_outline_is_the_border_of_the_dark_hole():
    # the default dark hole, |x|, |y| <= 4 lambda/D, is 24 pixels of 1/3 lambda/D: its border is at +-4
    assert sorted(LAYOUT.outline()) == sorted([[-4.0, -4.0, 4.0, -4.0], [-4.0, 4.0, 4.0, 4.0],
                                               [-4.0, -4.0, -4.0, 4.0], [4.0, -4.0, 4.0, 4.0]])
    assert LAYOUT.n_actuators == 62 and LAYOUT.dark_hole.sum() == 576


def test_stall_and_down_warnings():
    clock, sent = Clock(), []
    view = live_view(clock, sent)
    view.set_nodes({"efc_controller": NodeStatus(True, True, active=True)})
    view.on_episode(seed=3, stamp=1000)
    for step in range(3):
        view.on_step(step, 10.0 ** -(4 + step), stamp=1000 + step)
    clock.now += 4.0
    assert view.warnings() == []
    clock.now += 2.0  # 6 s without a message, the episode at step 2 of STEPS
    [stalled] = view.warnings()
    assert stalled.startswith(f"loop stalled: seed 3 at step 2 of {STEPS}, nothing received for 6 s"), stalled
    assert "wfsc/step from pwp_estimator" in stalled
    view.set_nodes({"efc_controller": NodeStatus(True, False)})  # it stopped answering
    assert view.warnings()[1] == "efc_controller is down (no ~/ready answer)"
    status = json.loads(sent[-1].wire)
    assert status["warnings"] == view.warnings()
    assert status["nodes"] == [{"name": "efc_controller", "state": "down", "lifecycle": None, "active": None,
                                "last_heard": None}]
    for step in range(3, STEPS + 1):  # the episode ends: a quiet loop is not a stalled one
        view.on_step(step, 1e-11, stamp=1000 + step)
    clock.now += 10.0
    assert view.warnings() == ["efc_controller is down (no ~/ready answer)"]


def test_episode_controller_and_records_before_their_marker():
    clock, sent = Clock(), []
    view = live_view(clock, sent)
    view.set_nodes({"efc_controller": NodeStatus(True, True, active=False),
                    "rl_policy": NodeStatus(True, True, active=True)})
    view.on_step(0, 1e-4, stamp=2000)  # DDS does not order topics: the record before its marker
    view.on_episode(seed=7, stamp=2000)
    view.on_step(1, 1e-7, stamp=2005)
    history = json.loads(view.snapshot()[1].wire)
    assert history["kind"] == "history"
    [episode] = history["episodes"]
    assert (episode["seed"], episode["controller"], episode["snr"]) == (7, "rl", None)
    assert episode["points"] == [[0, 1e-4, "0.000002000"], [1, 1e-7, "0.000002005"]]


def test_arrays_are_decoded_once_when_drawn_newest_state_first():
    clock, sent, touched, loads = Clock(), [], [], []

    def loader(value, shape=(48, 48)):
        def load():
            loads.append(value)
            return np.full(shape, value)
        return load

    view = live_view(clock, sent, touched)
    view.on_image(30, loader(1e-5))
    view.on_science(20, loader(1e-6))  # an older science frame is not shown over a newer exposure
    view.on_surface(30, loader(0.0, (62,)))
    assert sent == [] and touched == ["image", "dm"] and loads == []  # nothing decoded yet
    image = view.latest("image")
    assert view.latest("image") is image and loads == [1e-5]  # decoded once, for every page
    assert header(image)["stamp"] == "0.000000030"
    assert header(view.latest("dm"))["saturated"] == []
    view.on_saturation([4], [2e-7], stamp=30)  # after its surface: the surface is made again with it
    assert touched[-1] == "dm"
    dm = header(view.latest("dm"))
    assert (dm["saturated"], dm["requested_nm"], dm["stamp"]) == ([4], [200.0], "0.000000030")

    def malformed():
        raise ValueError("image is 3x3")

    view.on_image(31, malformed)
    assert view.latest("image") is None


def test_bad_ports_and_folders_are_one_line_errors(tmp_path, capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(ValueError, match=rf"^port: 127\.0\.0\.1:{port} is in use"):
            DashboardServer(port).start(None)
        with pytest.raises(ValueError, match="in use"):
            check_port(port, "--port")
        (tmp_path / "run").mkdir()
        for argv, message in (
                (["--bag", str(tmp_path / "missing")], "no such folder"),
                (["--bag", str(tmp_path / "run")], "not a run folder: no rosbag2 bag"),
                (["--bag", str(tmp_path / "run"), "--port", str(port)], f"127.0.0.1:{port} is in use")):
            with pytest.raises(SystemExit) as exit_status:
                dashboard_main(argv)
            error = capsys.readouterr().err
            assert exit_status.value.code == 2 and error.count("\n") == 1 and message in error, error
        from darkhole_ros.experiments.ros_run import run_loop_main

        with pytest.raises(SystemExit) as exit_status:
            run_loop_main(["--dashboard", str(port), "--out", str(tmp_path / "out")])
        error = capsys.readouterr().err
        assert exit_status.value.code == 2 and error.count("\n") == 1 and "--dashboard: " in error, error
    assert not (tmp_path / "out").exists()


def test_node_table_and_controllers_come_from_the_roster():
    from darkhole_ros import roster
    from darkhole_ros.nodes import dashboard

    assert dashboard.DRIVERS == ("bench_sim", "dm_sim", "camera_sim")  # role bench: their lifecycle is shown
    assert dashboard.CONTROLLERS == {"efc": "efc_controller", "rl": "rl_policy", "iefc": "iefc_controller"}
    assert "dashboard" not in dashboard.WATCHED
    assert set(dashboard.WATCHED) == {node.name for node in roster.NODES if node.role != "monitor"}
    statuses = {name: NodeStatus(False, False) for name in dashboard.WATCHED}
    assert dashboard.node_table(statuses, set()) == statuses  # nothing up yet: every bench listed
    split = dashboard.node_table(statuses, {"dm_sim", "camera_sim", "pwp_estimator"})  # --bench split
    assert [name for name in split if name in dashboard.DRIVERS] == ["dm_sim", "camera_sim"]
    assert {"pwp_estimator", "rl_policy", "episode_recorder"} <= split.keys()  # the others stay
    assert list(dashboard.node_table(statuses, {"bench_sim"})) == [
        name for name in dashboard.WATCHED if name not in ("dm_sim", "camera_sim")]


def test_run_loop_starts_the_dashboard_with_its_roster_arguments(tmp_path, monkeypatch):
    from darkhole_ros.experiments import processes, ros_run

    started = []
    monkeypatch.setattr(processes, "NodeProcess", lambda node, ros_args, env, log: started.append(
        (node, ros_args)) or type("Started", (), {"log": log})())
    args = ros_run._parser().parse_args(["--dashboard", "9000", "--out", str(tmp_path), "--params", *PARAMS])
    ros_run._start_dashboard(args, steps=7)
    files = [arg for path in PARAMS for arg in ("--params-file", str(tmp_path / Path(path).name))]
    assert started == [("dashboard", [*files, "-p", "wfsc.steps:=7", "-p", "port:=9000"])]


def _write_bag(folder: Path, messages: list[tuple[str, str, int, object]]) -> None:
    """A rosbag2 bag (MCAP, as episode_recorder writes it) of ``(topic, type, stamp, message or CDR)``."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_KILTED)
    with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic, msgtype, stamp, message in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=typestore)
            data = message if isinstance(message, bytes) else typestore.serialize_cdr(message, msgtype)
            writer.write(connections[topic], stamp, data)


def test_replay_reads_decoded_records_and_skips_the_probe_images(tmp_path):
    """wfsc/probes (64FC4, four frames a step) is left unread, even a corrupt one; the step records
    are decoded as the contract's (driver.decode_step), the stamps as driver.nanoseconds."""
    from rosbags.typesys import Stores, get_typestore

    from darkhole_ros.driver import encode_step, split_nanoseconds

    types = get_typestore(Stores.ROS2_KILTED).types
    time_type, header_type = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    joint_state, image_type = types["sensor_msgs/msg/JointState"], types["sensor_msgs/msg/Image"]

    def header(stamp):
        return header_type(stamp=time_type(*split_nanoseconds(stamp)), frame_id="")

    def record(stamp, names, values):
        return joint_state(header=header(stamp), name=list(names), position=np.asarray(values, dtype=float),
                           velocity=np.zeros(0), effort=np.zeros(0))

    def image(stamp, array, encoding, channels):
        data = np.ascontiguousarray(array, "<f4" if encoding == "32FC1" else "<f8")
        return image_type(header=header(stamp), height=48, width=48, encoding=encoding, is_bigendian=0,
                          step=48 * channels * data.itemsize, data=np.frombuffer(data.tobytes(), np.uint8))

    start, n = 5_000_000_000 + 7, LAYOUT.n_actuators  # a stamp past one second: sec and nanosec both used
    messages = [("/bench/episode", "sensor_msgs/msg/JointState", start, record(start, ["seed"], [3]))]
    for step in range(3):
        stamp, surface = start + 1000 * step, np.full(n, 1e-9 * step)
        messages += [
            ("/dm/surface", "sensor_msgs/msg/JointState", stamp, record(stamp, [], surface)),
            ("/camera/image", "sensor_msgs/msg/Image", stamp,
             image(stamp, np.full((48, 48), 10.0 ** -(4 + step)), "32FC1", 1)),
            ("/wfsc/probes", "sensor_msgs/msg/Image", stamp, image(stamp, np.ones((48, 48, 4)), "64FC4", 4)),
            ("/wfsc/step", "sensor_msgs/msg/JointState", stamp,
             record(stamp, *encode_step(step, 10.0 ** -(4 + step), surface)))]
    messages.append(("/wfsc/probes", "sensor_msgs/msg/Image", start + 2000, b"\x00\x01\x00\x00corrupt"))
    messages.append(("/dm/saturation", "sensor_msgs/msg/JointState", start + 1000,
                     record(start + 1000, ["act_04"], [2e-7])))
    (tmp_path / "bag").mkdir()
    _write_bag(tmp_path / "bag" / "episode_000_seed_3", messages)
    # a run before its first result, with the split bench and iEFC: parameter files and controller from
    # the roster's roles
    (tmp_path / "run.json").write_text(json.dumps({"nodes": {
        "dm_sim": params_args(), "camera_sim": params_args(), "pwp_estimator": [], "iefc_controller": [],
        "episode_recorder": []}, "steps": 2}))
    replay = RunReplay(tmp_path)
    [episode] = replay.episodes
    assert (episode.seed, episode.notes, replay._controller) == (3, [], "iefc")
    assert [(s.step, s.contrast, s.stamp) for s in episode.steps] == [
        (k, 10.0 ** -(4 + k), start + 1000 * k) for k in range(3)]
    assert episode.steps[1].surface_topic == "dm/surface" and episode.steps[1].surface[0] == 1e-9
    assert (episode.steps[1].saturated, episode.steps[1].requested) == ([4], [2e-7])
    assert all(step.image is not None for step in episode.steps)


# ---------------------------------------------------------------------------- in a real browser
BROWSER = browser_missing()
needs_browser = pytest.mark.skipif(BROWSER is not None, reason=f"no headless Chromium: {BROWSER}")


def _stamp_text(stamp: int) -> str:  # computed here, not with the page's stamp_text: an independent check
    return f"{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}"


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """One 5-step EFC episode through ROS with the dashboard running and its page open in Chromium,
    recorded by episode_recorder; yields what the tests read."""
    import rclpy

    from darkhole_ros.environment import prepare_dds, ros_environment
    from darkhole_ros.experiments.processes import ProcessGroup
    from darkhole_ros.experiments.ros_client import LoopClient
    from darkhole_ros.nodes.contract import stamp_nanoseconds

    root = tmp_path_factory.mktemp("dashboard")
    domain_id = domain(0)
    prepare_dds(keep_users=False)
    rclpy.init(domain_id=domain_id)
    group = ProcessGroup(ros_environment(domain_id), root / "logs")
    client = LoopClient(group, name="test_client")
    driver = None
    try:
        dashboard = group.start("dashboard", params_args(f"wfsc.steps:={STEPS}", "port:=0"))
        deadline = time.monotonic() + 30
        while (found := re.search(r"serving (http://127\.0\.0\.1:\d+/)", dashboard.output())) is None:
            assert dashboard.alive and time.monotonic() < deadline, dashboard.output()
            time.sleep(0.05)
        # the browser starts while the nodes do; a 5-step episode lasts a few tenths of a second: 60 fps
        with ThreadPoolExecutor(1) as pool:
            browser = pool.submit(open_page, found.group(1) + "?fps=60")
            try:
                client.start("bench_sim", params_args())
                client.start("pwp_estimator", params_args(f"wfsc.steps:={STEPS}"))
                client.start("efc_controller", params_args())
                client.start("episode_recorder", ["-p", f"output:={root / 'run'}",
                                                  "-p", f"config_files:=[{','.join(PARAMS)}]"])
            finally:
                driver = browser.result()
        wait_for(driver, "return window.dashboard.nodes.filter(n => n.state === 'up').length === 4", 20,
                 "the four nodes up on the page")
        contrast = client.run_episode(seed=0, steps=STEPS)
        client.close_bags()
        records = client._episode_records(client._step_zero(0, 0))
        yield {"driver": driver, "group": group, "contrast": contrast, "run": root / "run",
               "stamps": [stamp_nanoseconds(record.header.stamp) for record in records],
               "surfaces": [np.asarray(record.position[2:]) for record in records]}
    finally:
        if driver is not None:
            driver.quit()
        if "episode_recorder" in group.processes:  # its bag is closed: nothing left for it to drain
            group.processes["episode_recorder"].kill()
        group.stop()
        client.destroy_node()
        rclpy.shutdown()


@needs_browser
def test_live_page_follows_the_episode_and_a_killed_controller(live_run):
    driver, contrast, stamps = live_run["driver"], live_run["contrast"], live_run["stamps"]
    points = "document.querySelectorAll('#contrast-plot circle.current').length"
    wait_for(driver, f"return {points} === {STEPS + 1}", 10, f"{STEPS + 1} points in the contrast plot")
    final = _stamp_text(stamps[-1])  # arrays are drawn a few times a second: the last state comes last
    wait_for(driver, f"const s = window.dashboard; return s.image && s.image.stamp === '{final}' && s.dm && "
             f"s.dm.stamp === '{final}'", 10, "the final state's image and DM surface")
    page = driver.execute_script("""
        const s = window.dashboard, e = s.episodes.get(s.current);
        return {points: [...e.points.entries()].sort((a, b) => a[0] - b[0]).map(([k, p]) => [k, p[0], p[1]]),
                seed: e.seed, drawn: s.drawn, image: s.image.stamp, mean: s.image.darkHoleMean,
                dm: s.dm.stamp, dmValues: Array.from(s.dm.values), latencies: s.latencies.length,
                header: ['seed', 'step', 'controller'].map(i => document.getElementById(i).textContent)};""")
    expected = [[k, c, _stamp_text(s)] for k, (c, s) in enumerate(zip(contrast, stamps, strict=True))]
    assert page["points"] == expected
    assert page["header"] == ["0", f"{STEPS} of {STEPS}", "efc"] and page["seed"] == 0
    # the image changed as the loop ran, and the last one drawn is the final state's science frame
    assert len({image["darkHoleMean"] for image in page["drawn"]}) >= 2, page["drawn"]
    assert page["image"] == page["dm"] == final
    assert page["mean"] == pytest.approx(contrast[-1], rel=1e-9)
    np.testing.assert_allclose(page["dmValues"], live_run["surfaces"][-1] * 1e9, rtol=1e-6, atol=1e-6)
    assert page["latencies"] >= 1
    wait_for(driver, "return window.dashboard.nodes.find(n => n.name === 'bench_sim').lifecycle === 'active'",
             10, "bench_sim's lifecycle state")
    names = driver.execute_script("return window.dashboard.nodes.map(n => n.name)")
    assert "bench_sim" in names and not {"dm_sim", "camera_sim"} & set(names), names  # the bench that runs
    live_run["group"].processes["efc_controller"].kill()
    wait_for(driver, "return window.dashboard.nodes.find(n => n.name === 'efc_controller').state === 'down'",
             15, "the killed efc_controller shown as down")
    warnings = driver.execute_script(
        "return [...document.querySelectorAll('#warnings p')].map(p => p.textContent)")
    assert "efc_controller is down (no ~/ready answer)" in warnings


def _episode_bags(run: Path) -> list[Path]:
    """The episode bags of a run: a loaded machine can deliver the reset state's surface before its
    marker, and the recorder then also writes a before_first_episode bag."""
    return [bag for bag in bags(run) if bag.name.startswith("episode_")]


def _bag_images(bag: Path) -> dict[int, np.ndarray]:
    """``{stamp: image}`` of the bag's camera/image, read independently of the dashboard."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from darkhole_ros.driver import nanoseconds

    typestore, images = get_typestore(Stores.ROS2_KILTED), {}
    with Reader(bag) as reader:
        for connection, _, data in reader.messages():
            if connection.topic == "/camera/image":
                message = typestore.deserialize_cdr(data, connection.msgtype)
                stamp = nanoseconds(message.header.stamp.sec, message.header.stamp.nanosec)
                images[stamp] = np.frombuffer(message.data.tobytes(), "<f4").reshape(48, 48)
    return images


@needs_browser
def test_replay_page_shows_at_each_step_the_image_of_its_dm_state(live_run):
    driver, contrast, stamps = live_run["driver"], live_run["contrast"], live_run["stamps"]
    [bag] = _episode_bags(live_run["run"])
    images = _bag_images(bag)
    server = DashboardServer(0)
    try:
        driver.get(server.start(RunReplay(live_run["run"])))
        wait_for(driver, "return window.dashboard.mode === 'replay' && window.dashboard.image !== null", 10,
                 "the replay page")
        options = driver.execute_script("return [...document.querySelectorAll('#episode option')].length")
        assert options == 1
        for step in (3, STEPS, 0):
            driver.execute_script(f"const s = document.getElementById('slider'); s.value = '{step}'; "
                                  "s.dispatchEvent(new Event('input'));")
            shown = "s.image && s.image.stamp === s.selected.stamp && s.dm.stamp === s.selected.stamp"
            wait_for(driver, f"const s = window.dashboard; return s.selected.step === {step} && {shown}", 10,
                     f"step {step}")
            page = driver.execute_script(
                "const s = window.dashboard; return [s.selected.stamp, s.image.darkHoleMean, "
                "Array.from(s.dm.values), document.getElementById('estimate-caption').textContent];")
            assert page[0] == _stamp_text(stamps[step])
            exposed = images[stamps[step]]  # the bag's own image of that DM state
            assert page[1] == pytest.approx(exposed[LAYOUT.dark_hole].astype(float).mean(), rel=1e-12)
            assert page[1] == pytest.approx(contrast[step], rel=1e-9)
            np.testing.assert_allclose(page[2], live_run["surfaces"][step] * 1e9, rtol=1e-6, atol=1e-6)
            assert ("no estimate at the last step" in page[3]) == (step == STEPS)
    finally:
        server.close()


@needs_browser
def test_replay_of_a_bag_still_being_written(live_run, tmp_path):
    [bag] = _episode_bags(live_run["run"])
    copy = tmp_path / "bag" / bag.name
    shutil.copytree(bag, copy)
    (copy / "metadata.yaml").unlink()  # as the recorder leaves it until the episode is closed
    mcap = copy / f"{bag.name}.mcap"
    mcap.write_bytes(mcap.read_bytes()[:int(mcap.stat().st_size * 0.6)])  # and cut in its last chunk
    [episode] = RunReplay(tmp_path).episodes
    assert 1 <= len(episode.steps) < STEPS + 1
    assert [step.stamp for step in episode.steps] == live_run["stamps"][:len(episode.steps)]
    assert any("no metadata.yaml: still being recorded" in note for note in episode.notes), episode.notes
