"""Time per closed-loop PWP+EFC step through ROS 2 against the in-process step.

One ROS step = 4 probe exposures + 1 science exposure, the estimate and the correction,
each a message between separate processes (bench_sim, pwp_estimator, efc_controller).
The ROS figure comes from the stamps of the step records (the bench's clock), so the
orchestrator's own overhead is not counted.

    .venv/bin/python scripts/benchmark_ros.py --steps 40
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
from threadpoolctl import threadpool_info

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.config_schema import shipped_config
from darkhole_ros.experiments.processes import ProcessGroup, ros_environment
from darkhole_ros.experiments.ros_client import LoopClient
from darkhole_ros.optics import Bench, load_config
from darkhole_ros.wfsc import load_wfsc_config, run_episode

PARAMS = [arg for name in ("bench.yaml", "wfsc.yaml") for arg in ("--params-file", str(shipped_config(name)))]


def in_process_step(steps: int, repeats: int = 5) -> float:
    """Best-of-``repeats`` seconds per in-process step (the same 5 images + estimate + command)."""
    bench, config = Bench(load_config()), load_wfsc_config()
    run_episode(bench, "pwp", 0, 1, config)  # builds and caches the model and the EFC matrix
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        run_episode(bench, "pwp", 0, steps, config)
        best = min(best, (time.perf_counter() - start) / steps)
    return best


def ros_step(steps: int, domain_id: int) -> float:
    """Median seconds between consecutive step records of one ``steps``-step episode."""
    rclpy.init(domain_id=domain_id)
    with tempfile.TemporaryDirectory() as logs, ProcessGroup(ros_environment(domain_id), Path(logs)) as group:
        client = LoopClient(group, name="benchmark_ros")
        try:
            client.start("bench_sim", PARAMS)
            client.start("pwp_estimator", [*PARAMS, "-p", f"wfsc.steps:={steps}"])
            client.start("efc_controller", PARAMS)
            client.run_episode(seed=0, steps=steps)
            start = client._step_zero(0, 0)
            stamps = [r.header.stamp.sec + 1e-9 * r.header.stamp.nanosec
                      for r in client._episode_records(start)]
        finally:
            client.destroy_node()
            rclpy.try_shutdown()
    return float(np.median(np.diff(stamps[1:])))  # step 0 -> 1 includes start-up caching


def main() -> int:
    parser = OneLineParser(prog="darkhole-benchmark-ros", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    args = parser.parse_args()
    threads = sorted({info["num_threads"] for info in threadpool_info()})
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"BLAS/OpenMP threads {threads}")
    local = in_process_step(args.steps)
    remote = ros_step(args.steps, args.domain_id)
    print(f"in-process step: {local * 1e3:.2f} ms")
    print("ROS step (5 exposures + estimate + command over DDS): "
          f"{remote * 1e3:.2f} ms")
    print(f"ratio ROS / in-process: {remote / local:.1f}")
    return 0
