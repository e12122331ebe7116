#!/usr/bin/env python3
"""Run N closed-loop episodes through ROS 2, every node a separate process.

    python scripts/run_loop.py --controller efc --episodes 3 --seed-start 0 --out results/ros_efc

DIR receives ``results.json`` (the ``scripts/evaluate.py`` schema, rewritten atomically
after every finished episode), ``bag/`` (one MCAP bag per episode), ``episodes.yaml``, the
parameter files, ``run.json`` (command lines and overrides) and ``logs/``. Every node is
stopped on exit, on an error, on SIGINT/SIGTERM and when one of them dies: the run then
exits non-zero with one line saying why, and the finished episodes stay in
``results.json`` and in their bags.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
from pathlib import Path

import numpy as np
import rclpy
from rclpy.signals import SignalHandlerOptions

from darkhole_ros.nodes.experiment import LoopClient, ProcessGroup, ros_environment
from darkhole_ros.wfsc import load_wfsc_config

CONTROLLER_NODES = {"efc": ("efc_controller",), "rl": ("efc_controller", "rl_policy")}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--controller", choices=sorted(CONTROLLER_NODES), default="efc")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed-start", type=int, default=0)
    parser.add_argument("--steps", type=int, default=None,
                        help="corrections per episode (default: wfsc.steps)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--params", type=Path, nargs="+",
                        default=[Path("config/bench.yaml"), Path("config/wfsc.yaml")],
                        help="ROS 2 parameter files given to every node")
    parser.add_argument("--policy", default="", help="SAC policy zip for --controller rl (default: shipped)")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per wait")
    return parser.parse_args(argv)


def node_arguments(args: argparse.Namespace, steps: int) -> dict[str, list[str]]:
    """``--ros-args`` of every node; the parameter files are the copies in DIR."""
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


def results(controller: str, seeds: list[int], steps: int, contrast: list[list[float]]) -> dict:
    """The ``scripts/evaluate.py`` result schema."""
    table = np.array(contrast)
    return {"controller": controller, "transport": "ros2", "seeds": seeds,
            "steps": list(range(steps + 1)), "contrast": contrast,
            "median": np.median(table, axis=0).tolist(), "q25": np.quantile(table, 0.25, axis=0).tolist(),
            "q75": np.quantile(table, 0.75, axis=0).tolist()}


class InterruptedRunError(RuntimeError):
    """The run was interrupted by a signal (its exit status is ``128 + signal``)."""

    def __init__(self, number: int) -> None:
        super().__init__(f"interrupted by {signal.Signals(number).name}")
        self.status = 128 + number


def write_results(out: Path, summary: dict) -> None:
    """``out/results.json``, replaced atomically (a reader never sees a partial file)."""
    temporary = out / ".results.json.tmp"
    temporary.write_text(json.dumps(summary, indent=1))
    os.replace(temporary, out / "results.json")


def run(args: argparse.Namespace, finished: list[int]) -> dict:
    """Start the nodes, run the episodes, return the results (nodes stopped on return).

    The seed of every finished episode is appended to ``finished`` as its results are
    written, so that a caller still knows them when the run is aborted.
    """
    steps = args.steps if args.steps is not None else load_wfsc_config(
        next(p for p in args.params if p.name == "wfsc.yaml")).steps
    if (args.out / "bag").exists():
        raise RuntimeError(f"{args.out / 'bag'} exists: give a new --out (a bag is never overwritten)")
    args.out.mkdir(parents=True, exist_ok=True)
    for path in args.params:
        shutil.copy(path, args.out / path.name)
    arguments = node_arguments(args, steps)
    seeds = list(range(args.seed_start, args.seed_start + args.episodes))
    record = {"argv": sys.argv, "domain_id": args.domain_id, "steps": steps, "seeds": seeds,
              "nodes": arguments}
    (args.out / "run.json").write_text(json.dumps(record, indent=1))
    rclpy.init(domain_id=args.domain_id, signal_handler_options=SignalHandlerOptions.NO)
    contrast: list[list[float]] = []
    with ProcessGroup(ros_environment(args.domain_id), args.out / "logs") as group:
        client = LoopClient(group)
        try:
            # Nothing runs until the first bench/reset: starting order is only discovery.
            for name, ros_args in arguments.items():
                client.start(name, ros_args, args.timeout)
            for seed in seeds:
                contrast.append(client.run_episode(seed, steps, args.timeout))
                write_results(args.out, results(args.controller, seeds[:len(contrast)], steps, contrast))
                finished.append(seed)
                print(f"seed {seed}: " + " ".join(f"{c:.3e}" for c in contrast[-1]), flush=True)
        finally:
            client.destroy_node()
            rclpy.try_shutdown()
    return results(args.controller, seeds, steps, contrast)


def _terminate(number: int, frame: object) -> None:
    raise InterruptedRunError(number)


def main(argv: list[str] | None = None) -> int:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _terminate)
    args = parse_args(argv)
    finished: list[int] = []
    try:
        summary = run(args, finished)
    except (RuntimeError, TimeoutError) as error:
        kept = f"{len(finished)} finished episode(s) in {args.out / 'results.json'}" if finished else \
            "no episode finished"
        print(f"run_loop: aborted: {error}; {kept}", file=sys.stderr, flush=True)
        return getattr(error, "status", 1)
    print("median " + " ".join(f"{c:.3e}" for c in summary["median"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
