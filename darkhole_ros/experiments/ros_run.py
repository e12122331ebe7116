"""N closed-loop episodes through ROS 2, every node a separate process (``darkhole-run-loop``).

``OUT`` receives ``results.json`` (the evaluation schema of
:mod:`darkhole_ros.experiments.evaluation`, rewritten atomically after every finished
episode, with the exposures spent), ``bag/`` (one MCAP bag per episode), ``episodes.yaml``,
the parameter files, ``run.json`` (command lines and overrides), ``logs/`` and, for
``--controller iefc``, ``iefc_calibration.npz``: the calibration the loop used, measured
over ROS before the loop's nodes start (through the DM + camera driver's topics only,
:class:`~darkhole_ros.experiments.ros_client.RosDriver`) or copied from
``--iefc-calibration``. Every argument is checked before
a node starts; every node is stopped on exit, on an error, on SIGINT/SIGTERM and when one
of them dies: the run then exits non-zero with one line saying why, and the finished
episodes stay in ``results.json`` and in their bags.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from darkhole_ros import roster
from darkhole_ros.commandline import OneLineParser, check_episodes, check_policy
from darkhole_ros.config_schema import merge_parameter_files, section_to_dict, shipped_config
from darkhole_ros.dashboard.server import DEFAULT_PORT, check_port
from darkhole_ros.environment import DISCOVERY_RANGE, SUBNET, ros_environment
from darkhole_ros.optics import BenchConfig, load_config
from darkhole_ros.outputs import check_new_result, check_output_dir, write_json
from darkhole_ros.wfsc import PairwiseProbing, WfscConfig, load_wfsc_config, synthetic_model
from darkhole_ros.wfsc.iefc import IefcCalibration, require_one_bench

from .evaluation import summarise
from .summary import truth_description

if TYPE_CHECKING:
    from .processes import NodeProcess
    from .ros_client import LoopClient

__all__ = ["run_loop_main", "node_arguments", "loop_results"]

CALIBRATION_FILE = "iefc_calibration.npz"  # in OUT: the iEFC calibration the loop ran with
HOSTS = ("one", "bench,control", "devices,control")  # --hosts choices


def _parser() -> OneLineParser:
    parser = OneLineParser(prog="darkhole-run-loop", description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=roster.CONTROLLERS, default="efc")
    parser.add_argument("--bench", choices=sorted(roster.BENCHES), default="sim",
                        help="the DM + camera driver: " + "; ".join(
                            f"{name}: {' + '.join(nodes)}" for name, nodes in roster.BENCHES.items())
                        + " (default sim; a lab's driver is a line of darkhole_ros.roster.BENCHES)")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed-start", type=int, default=0)
    parser.add_argument("--steps", type=int, default=None,
                        help="corrections per episode (default: wfsc.steps)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--params", type=Path, nargs="+",
                        help="ROS 2 parameter files given to every node (default: the shipped bench.yaml and "
                             "wfsc.yaml); one of them must hold the wfsc section")
    parser.add_argument("--policy", type=Path, help="SAC policy zip for --controller rl (default: shipped)")
    parser.add_argument("--iefc-calibration", type=Path, metavar="NPZ",
                        help="--controller iefc: reuse this calibration (an earlier run's "
                             f"{CALIBRATION_FILE}, or IefcCalibration.save); default: measure one over ROS "
                             "first (wfsc.iefc settings, the aberration of seed 2**32-1)")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per wait")
    parser.add_argument("--hosts", choices=HOSTS, default="one", metavar="|".join(HOSTS),
                        help="one (default): every process on this host; bench,control: the --bench nodes "
                             "on one network namespace, every other node and "
                             "this command on another, joined by a bridge (needs root; DDS multicast on "
                             "198.18.0.0/24 only); devices,control: each --bench node on a namespace of "
                             "its own (--bench split: the DM and the camera on two hosts)")
    parser.add_argument("--dashboard", type=int, nargs="?", const=DEFAULT_PORT, metavar="PORT",
                        help="serve the live page (the dashboard node) on http://127.0.0.1:PORT/ "
                             f"(default {DEFAULT_PORT}) while the run lasts")
    return parser


def _checked(args: argparse.Namespace) -> tuple[int, BenchConfig]:
    """Validate ``args`` before any work; return the steps per episode and the bench configuration
    (a ``--iefc-calibration`` is read and checked against the loop's probes and dark hole).

    Paths become absolute, so that ``run.json`` names the files whatever the directory
    it is read from.
    """
    check_episodes(args.episodes, args.seed_start, args.steps)
    if not 0 <= args.domain_id <= 232:
        raise ValueError(f"--domain-id: must be in [0, 232], got {args.domain_id}")
    if not args.timeout > 0:
        raise ValueError(f"--timeout: must be > 0 s, got {args.timeout}")
    check_policy(args.policy, args.controller)
    if args.dashboard is not None:
        if args.hosts != "one" or args.dashboard == 0:
            raise ValueError("--dashboard: needs a port in 1-65535 and --hosts one (the page is served on "
                             "this host's 127.0.0.1)")
        check_port(args.dashboard, "--dashboard")
    check_output_dir(args.out, "--out")
    for result in (args.out / "bag", args.out / "results.json", args.out / CALIBRATION_FILE):
        check_new_result(result, "--out")
    names = [path.name for path in args.params]
    if len(set(names)) != len(names):
        raise ValueError(f"--params: the files are copied into --out by name, so names must differ: {names}")
    args.out, args.params = args.out.absolute(), [path.absolute() for path in args.params]
    args.policy = None if args.policy is None else args.policy.absolute()
    if "wfsc" not in merge_parameter_files(args.params):
        raise ValueError("--params: no file holds a 'wfsc' section (PWP+EFC settings)")
    wfsc = load_wfsc_config(args.params)
    bench = _bench_config(args.params)
    if args.iefc_calibration is not None and args.controller != "iefc":
        raise ValueError("--iefc-calibration: only with --controller iefc")
    if args.controller == "iefc":
        require_one_bench(bench, "--controller iefc")
    if args.iefc_calibration is not None:
        args.iefc_calibration = args.iefc_calibration.absolute()
        model = synthetic_model(bench)
        IefcCalibration.load(args.iefc_calibration).check_bench(
            PairwiseProbing(model, wfsc.pwp).probe_commands, int(model.dark_hole.sum()),
            f"--iefc-calibration: {args.iefc_calibration}")
    return (wfsc.steps if args.steps is None else args.steps), bench


def _bench_config(params: list[Path]) -> BenchConfig:
    """The bench the nodes run: the files merged as rcl merges them (the core's defaults where none
    has a bench section)."""
    return load_config(params) if "bench" in merge_parameter_files(params) else BenchConfig()


def node_arguments(args: argparse.Namespace, steps: int,
                   nodes: Sequence[roster.NodeEntry] | None = None) -> dict[str, list[str]]:
    """``--ros-args`` of every node of the loop (:func:`darkhole_ros.roster.loop_nodes`), in start
    order, or of ``nodes``, from each roster entry's ``parameters``; the parameter files are the
    copies in ``OUT``."""
    files = [arg for path in args.params for arg in ("--params-file", str(args.out / path.name))]
    copies = ",".join(str(args.out / path.name) for path in args.params)

    def arguments(node: roster.NodeEntry) -> list[str]:
        given = {
            "files": files,
            "steps": ["-p", f"wfsc.steps:={steps}"],
            "active": ["-p", f"active:={str(node.serves.get(args.controller, False)).lower()}"],
            # rcl cannot parse an empty override ("policy:="): the node's default is the shipped policy
            "policy": ["-p", f"policy:={args.policy}"] if args.policy else [],
            "calibration": ["-p", f"calibration:={args.out / CALIBRATION_FILE}"],
            "output": ["-p", f"output:={args.out}", "-p", f"config_files:=[{copies}]"],
        }
        return [arg for parameter in node.parameters for arg in given[parameter]]

    nodes = roster.loop_nodes(args.controller, args.bench) if nodes is None else nodes
    return {node.name: arguments(node) for node in nodes}


def loop_results(controller: str, seeds: list[int], steps: int, contrast: list[list[float]],
                 bench_config: BenchConfig, calibration_exposures: int = 0,
                 calibration_source: str | None = None) -> dict:
    """The evaluation result schema for episodes run over ROS (the label names a truth that is not
    the model), with ``exposures``: the calibration's (and where it was measured) and the
    loop's, per episode and over the finished episodes."""
    snr = bench_config.noise.snr
    truth = truth_description(bench_config)
    label = f"{controller} over ROS 2" + (f", truth: {truth}" if truth else "")
    per_episode = 5 * steps + 1  # the reset's exposure, then 4 probes and the correction's per step
    exposures = {"calibration": calibration_exposures,
                 **({"calibration_source": calibration_source} if calibration_source else {}),
                 "loop_per_episode": per_episode, "loop": per_episode * len(contrast)}
    return {"controller": controller, "label": label, "transport": "ros2",
            "snr": None if math.isinf(snr) else snr, "seeds": seeds, "steps": list(range(steps + 1)),
            "contrast": contrast, **summarise(np.array(contrast)), "exposures": exposures,
            "bench_config": section_to_dict(bench_config)}


def _iefc_calibration(args: argparse.Namespace, client: LoopClient, bench_config: BenchConfig,
                      wfsc: WfscConfig) -> tuple[int, str]:
    """Write ``OUT/iefc_calibration.npz``: a copy of ``--iefc-calibration``, or measured over ROS
    through the DM + camera driver alone (no other node may run yet). Returns its exposures
    and where it was measured."""
    from threadpoolctl import threadpool_limits

    from darkhole_ros.wfsc.iefc import CALIBRATION_SEED, calibrate_in_dark_hole

    from .ros_client import RosDriver

    target = args.out / CALIBRATION_FILE
    if args.iefc_calibration is not None:
        shutil.copy(args.iefc_calibration, target)
        return IefcCalibration.load(target).exposures, f"{args.iefc_calibration} (reused)"
    model = synthetic_model(bench_config)
    driver = RosDriver(client, model.n_actuators, model.dark_hole, args.timeout)
    try:
        client.wait_matched(args.timeout)
        print("measuring the iEFC calibration over ROS", flush=True)
        start = time.monotonic()
        # one BLAS thread, as in the nodes and the in-process references: the same sums
        with threadpool_limits(1, user_api="blas"):
            calibration = calibrate_in_dark_hole(driver, PairwiseProbing(model, wfsc.pwp).probe_commands,
                                                 wfsc.iefc, CALIBRATION_SEED)
    finally:
        driver.close()
    calibration.save(target)
    print(f"iEFC calibration: {calibration.exposures} exposures over ROS in {time.monotonic() - start:.1f} s "
          f"-> {target}", flush=True)
    return calibration.exposures, "measured over ROS at the start of this run"


class InterruptedRunError(RuntimeError):
    """The run was interrupted by a signal (its exit status is ``128 + signal``)."""

    def __init__(self, number: int) -> None:
        super().__init__(f"interrupted by {signal.Signals(number).name}")
        self.status = 128 + number


def _run(args: argparse.Namespace, steps: int, bench_config: BenchConfig, finished: list[int]) -> dict:
    """Start the nodes, run the episodes, return the results (nodes stopped on return).

    The seed of every finished episode is appended to ``finished`` as its results are
    written, so that a caller still knows them when the run is aborted.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from .processes import ProcessGroup, run_discovery
    from .ros_client import LoopClient

    args.out.mkdir(parents=True, exist_ok=True)
    for path in args.params:
        shutil.copy(path, args.out / path.name)
    arguments = node_arguments(args, steps)
    seeds = list(range(args.seed_start, args.seed_start + args.episodes))
    record = {"argv": sys.argv, "cwd": os.getcwd(), "domain_id": args.domain_id, "steps": steps,
              "seeds": seeds, "params": [str(args.out / path.name) for path in args.params],
              "nodes": arguments}
    (args.out / "run.json").write_text(json.dumps(record, indent=1))
    rclpy.init(domain_id=args.domain_id, signal_handler_options=SignalHandlerOptions.NO)
    contrast: list[list[float]] = []
    calibration: tuple[int, str | None] = (0, None)
    with ProcessGroup(ros_environment(args.domain_id, run_discovery()), args.out / "logs") as group:
        client = LoopClient(group)
        dashboard = None if args.dashboard is None else _start_dashboard(args, steps)
        try:
            # Nothing runs until the first bench/reset: starting order is only discovery. An iEFC
            # calibration drives the bench's nodes alone, before any other node starts.
            to_calibrate = any("calibration" in node.parameters
                               for node in roster.loop_nodes(args.controller, args.bench))
            for name, ros_args in arguments.items():
                if to_calibrate and name not in roster.BENCHES[args.bench]:
                    to_calibrate = False
                    calibration = _iefc_calibration(args, client, bench_config, load_wfsc_config(args.params))
                start = time.monotonic()
                print(f"starting {name}", flush=True)
                client.start(name, ros_args, args.timeout)
                print(f"{name} ready ({time.monotonic() - start:.1f} s)", flush=True)
            for seed in seeds:
                episode = client.run_episode(seed, steps, args.timeout)
                client.close_bags(args.timeout)  # finished once its bag is on disk
                contrast.append(episode)
                finished_seeds = seeds[:len(contrast)]
                write_json(args.out / "results.json",
                           loop_results(args.controller, finished_seeds, steps, contrast, bench_config,
                                        *calibration))
                finished.append(seed)
                values = " ".join(f"{c:.2e}" for c in contrast[-1])
                print(f"seed {seed}: dark-hole contrast per step {values} "
                      f"(episode {len(contrast)}/{len(seeds)})", flush=True)
        finally:
            if dashboard is not None:
                if not dashboard.alive:
                    print(f"run_loop: the dashboard exited during the run (log: {dashboard.log}); the loop "
                          "went on without it", file=sys.stderr, flush=True)
                dashboard.stop()
            client.destroy_node()
            rclpy.try_shutdown()
    return loop_results(args.controller, seeds, steps, contrast, bench_config, *calibration)


def _start_dashboard(args: argparse.Namespace, steps: int) -> NodeProcess:
    """Start the ``dashboard`` node first (its page shows the nodes coming up), outside the loop's
    process group: a dashboard that exits never stops the run. Its arguments are its roster
    entry's, as every node's (:func:`node_arguments`), and its port."""
    from .processes import NodeProcess, run_discovery

    ros_args = node_arguments(args, steps, (roster.entry("dashboard"),))["dashboard"]
    process = NodeProcess("dashboard", [*ros_args, "-p", f"port:={args.dashboard}"],
                          ros_environment(args.domain_id, run_discovery()),
                          args.out / "logs" / "dashboard.log")
    print(f"dashboard: http://127.0.0.1:{args.dashboard}/ (log: {process.log})", flush=True)
    return process


def _terminate(number: int, frame: object) -> None:
    raise InterruptedRunError(number)


def _across_hosts(argv: list[str], layout_name: str, bench: str) -> int:
    """Rerun this command inside the ``control`` namespace, the ``--bench`` nodes on ``bench``
    (``layout_name`` ``bench,control``) or each on a namespace named after it
    (``devices,control``)."""
    from .hosts import VirtualHosts, can_make_hosts
    from .processes import HOSTS_ENV

    reason = can_make_hosts()
    if reason is not None:
        raise ValueError(f"--hosts: cannot make hosts here: {reason}")
    inner = [arg for arg in argv if arg != "--hosts" and not arg.startswith("--hosts=")]
    if layout_name in inner:
        inner.remove(layout_name)
    devices = roster.BENCHES[bench]
    host_of = {node: node if layout_name == "devices,control" else "bench" for node in devices}
    with VirtualHosts([*dict.fromkeys(host_of.values()), "control"]) as hosts:
        layout = {"discovery": SUBNET,
                  "prefixes": {node: hosts.exec_prefix(host) for node, host in host_of.items()}}
        env = dict(os.environ, **{DISCOVERY_RANGE: SUBNET, HOSTS_ENV: json.dumps(layout)})
        command = [*hosts.exec_prefix("control"), sys.executable, "-m", __spec__.name, *inner]
        child = subprocess.Popen(command, env=env)
        try:
            return child.wait()
        except BaseException:  # forward the interrupt, let the run stop its nodes, then remove the hosts
            child.send_signal(signal.SIGINT)
            child.wait()
            raise


def run_loop_main(argv: list[str] | None = None) -> int:
    """``darkhole-run-loop`` / ``scripts/run_loop.py``: returns the exit status."""
    from .processes import run_discovery
    from .summary import step_table

    os.environ[DISCOVERY_RANGE] = run_discovery()  # the orchestrator's too: its nodes' range
    parser = _parser()
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    if args.params is None:
        args.params = [shipped_config("bench.yaml"), shipped_config("wfsc.yaml")]
    try:
        steps, bench_config = _checked(args)
        if args.hosts != "one":
            return _across_hosts(argv, args.hosts, args.bench)
    except ValueError as error:
        parser.error(str(error))
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _terminate)
    finished: list[int] = []
    try:
        summary = _run(args, steps, bench_config, finished)
    except (RuntimeError, TimeoutError) as error:
        kept = f"{len(finished)} finished episode(s) in {args.out / 'results.json'}" if finished else \
            "no episode finished"
        print(f"run_loop: aborted: {error}; {kept}", file=sys.stderr, flush=True)
        return getattr(error, "status", 1)
    print(step_table(summary))
    exposures = summary["exposures"]
    print(f"exposures: calibration {exposures['calibration']}, loop {exposures['loop_per_episode']} "
          f"per episode ({exposures['loop']} in all)")
    return 0


if __name__ == "__main__":
    sys.exit(run_loop_main())
