"""N closed-loop episodes through ROS 2, every node a separate process (``darkhole-run-loop``).

``OUT`` receives ``results.json`` (the evaluation schema of
:mod:`darkhole_ros.experiments.evaluation`, rewritten atomically after every finished
episode), ``bag/`` (one MCAP bag per episode), ``episodes.yaml``, the parameter files,
``run.json`` (command lines and overrides) and ``logs/``. Every argument is checked before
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
from pathlib import Path

import numpy as np

from darkhole_ros.commandline import OneLineParser, check_episodes, check_policy
from darkhole_ros.config_schema import merge_parameter_files, section_to_dict, shipped_config
from darkhole_ros.optics import BenchConfig, load_config
from darkhole_ros.wfsc import load_wfsc_config

from .evaluation import summarise
from .outputs import check_new_result, check_output_dir, write_json
from .summary import truth_description

__all__ = ["CONTROLLER_NODES", "run_loop_main", "node_arguments", "loop_results"]

CONTROLLER_NODES = {"efc": ("efc_controller",), "rl": ("efc_controller", "rl_policy")}


def _parser() -> OneLineParser:
    parser = OneLineParser(prog="darkhole-run-loop", description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=sorted(CONTROLLER_NODES), default="efc")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed-start", type=int, default=0)
    parser.add_argument("--steps", type=int, default=None,
                        help="corrections per episode (default: wfsc.steps)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--params", type=Path, nargs="+",
                        help="ROS 2 parameter files given to every node (default: the shipped bench.yaml and "
                             "wfsc.yaml); one of them must hold the wfsc section")
    parser.add_argument("--policy", type=Path, help="SAC policy zip for --controller rl (default: shipped)")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per wait")
    parser.add_argument("--hosts", choices=("one", "bench,control"), default="one",
                        metavar="one|bench,control",
                        help="one (default): every process on this host; bench,control: bench_sim on one "
                             "network namespace, every other node and "
                             "this command on another, joined by a bridge (needs root; DDS multicast on "
                             "198.18.0.0/24 only)")
    return parser


def _checked(args: argparse.Namespace) -> tuple[int, BenchConfig]:
    """Validate ``args`` before any work; return the steps per episode and the bench configuration.

    Paths become absolute, so that ``run.json`` names the files whatever the directory
    it is read from.
    """
    check_episodes(args.episodes, args.seed_start, args.steps)
    if not 0 <= args.domain_id <= 232:
        raise ValueError(f"--domain-id: must be in [0, 232], got {args.domain_id}")
    if not args.timeout > 0:
        raise ValueError(f"--timeout: must be > 0 s, got {args.timeout}")
    check_policy(args.policy, args.controller)
    check_output_dir(args.out, "--out")
    for result in (args.out / "bag", args.out / "results.json"):
        check_new_result(result, "--out")
    names = [path.name for path in args.params]
    if len(set(names)) != len(names):
        raise ValueError(f"--params: the files are copied into --out by name, so names must differ: {names}")
    args.out, args.params = args.out.absolute(), [path.absolute() for path in args.params]
    args.policy = None if args.policy is None else args.policy.absolute()
    if "wfsc" not in merge_parameter_files(args.params):
        raise ValueError("--params: no file holds a 'wfsc' section (PWP+EFC settings)")
    wfsc = load_wfsc_config(args.params)
    return (wfsc.steps if args.steps is None else args.steps), _bench_config(args.params)


def _bench_config(params: list[Path]) -> BenchConfig:
    """The bench the nodes run: the files merged as rcl merges them (the core's defaults where none
    has a bench section)."""
    return load_config(params) if "bench" in merge_parameter_files(params) else BenchConfig()


def node_arguments(args: argparse.Namespace, steps: int) -> dict[str, list[str]]:
    """``--ros-args`` of every node; the parameter files are the copies in ``OUT``."""
    files = [arg for path in args.params for arg in ("--params-file", str(args.out / path.name))]
    active = {"efc": args.controller == "efc", "rl": args.controller == "rl"}
    nodes = {
        "bench_sim": files,
        "pwp_estimator": [*files, "-p", f"wfsc.steps:={steps}"],
        "efc_controller": [*files, "-p", f"active:={str(active['efc']).lower()}"],
        # rcl cannot parse an empty override ("policy:="): the node's default is the shipped policy
        "rl_policy": [*files, "-p", f"active:={str(active['rl']).lower()}",
                      *(["-p", f"policy:={args.policy}"] if args.policy else [])],
        "episode_recorder": ["-p", f"output:={args.out}", "-p",
                             f"config_files:=[{','.join(str(args.out / p.name) for p in args.params)}]"],
    }
    return {name: nodes[name] for name in ("bench_sim", "pwp_estimator", *CONTROLLER_NODES[args.controller],
                                           "episode_recorder")}


def loop_results(controller: str, seeds: list[int], steps: int, contrast: list[list[float]],
                 bench_config: BenchConfig) -> dict:
    """The evaluation result schema for episodes run over ROS (the label names a truth that is not
    the model)."""
    snr = bench_config.noise.snr
    truth = truth_description(bench_config)
    label = f"{controller} over ROS 2" + (f", truth: {truth}" if truth else "")
    return {"controller": controller, "label": label, "transport": "ros2",
            "snr": None if math.isinf(snr) else snr, "seeds": seeds, "steps": list(range(steps + 1)),
            "contrast": contrast, **summarise(np.array(contrast)),
            "bench_config": section_to_dict(bench_config)}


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

    from .processes import ProcessGroup, ros_environment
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
    with ProcessGroup(ros_environment(args.domain_id), args.out / "logs") as group:
        client = LoopClient(group)
        try:
            # Nothing runs until the first bench/reset: starting order is only discovery.
            for name, ros_args in arguments.items():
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
                           loop_results(args.controller, finished_seeds, steps, contrast, bench_config))
                finished.append(seed)
                values = " ".join(f"{c:.2e}" for c in contrast[-1])
                print(f"seed {seed}: dark-hole contrast per step {values} "
                      f"(episode {len(contrast)}/{len(seeds)})", flush=True)
        finally:
            client.destroy_node()
            rclpy.try_shutdown()
    return loop_results(args.controller, seeds, steps, contrast, bench_config)


def _terminate(number: int, frame: object) -> None:
    raise InterruptedRunError(number)


def _across_hosts(argv: list[str]) -> int:
    """Rerun this command inside the ``control`` namespace, bench_sim on ``bench``."""
    from .hosts import VirtualHosts, can_make_hosts
    from .processes import HOSTS_ENV

    reason = can_make_hosts()
    if reason is not None:
        raise ValueError(f"--hosts: cannot make hosts here: {reason}")
    inner = [arg for arg in argv if arg != "--hosts" and not arg.startswith("--hosts=")]
    if "bench,control" in inner:
        inner.remove("bench,control")
    with VirtualHosts(["bench", "control"]) as hosts:
        layout = {"discovery": "SUBNET", "prefixes": {"bench_sim": hosts.exec_prefix("bench")}}
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", **{HOSTS_ENV: json.dumps(layout)})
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
    from .processes import HOSTS_ENV
    from .summary import step_table

    if HOSTS_ENV not in os.environ:  # inside a namespace of --hosts, DDS may use its subnet
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    parser = _parser()
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    if args.params is None:
        args.params = [shipped_config("bench.yaml"), shipped_config("wfsc.yaml")]
    try:
        steps, bench_config = _checked(args)
        if args.hosts != "one":
            return _across_hosts(argv)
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
    return 0


if __name__ == "__main__":
    sys.exit(run_loop_main())
