"""Time per closed-loop PWP+EFC step through ROS 2 against the in-process step.

One ROS step = 4 probe exposures + 1 science exposure, the estimate and the correction,
each a message between separate processes (bench_sim, pwp_estimator, efc_controller).
The ROS figure comes from the stamps of the step records (the bench's clock), so the
orchestrator's own overhead is not counted.

With the dashboard: episodes alternate on the same three nodes, without the ``dashboard``
node and with it (its page open in headless Chromium when one is installed, so that frames
are really pushed and drawn), and the ratio of the median steps is printed; the page's own
record of each camera frame it drew gives the camera/image -> screen latency (from the
frame's stamp, taken by the bench before the exposure is computed, to the animation frame
that draws it).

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


def _step_time(client: LoopClient, seed: int, steps: int) -> float:
    """Median seconds between consecutive step records of one episode of ``seed`` (a seed not run
    before on these nodes)."""
    client.run_episode(seed=seed, steps=steps)
    stamps = [r.header.stamp.sec + 1e-9 * r.header.stamp.nanosec
              for r in client._episode_records(client._step_zero(seed, 0))]
    return float(np.median(np.diff(stamps[1:])))  # step 0 -> 1 includes start-up caching


def _with_dashboard(group: ProcessGroup, client: LoopClient, seed: int, steps: int) -> tuple[float, list]:
    """One episode's median step with the dashboard node running and its page open (when a browser is
    installed); the page's latencies [ms] of the frames it drew."""
    import re

    from darkhole_ros.dashboard.browser import browser_missing, open_page, wait_for

    log = group.log_dir / "dashboard.log"  # appended to by every round: read this round's lines only
    offset = log.stat().st_size if log.exists() else 0
    dashboard = group.start("dashboard", [*PARAMS, "-p", f"wfsc.steps:={steps}", "-p", "port:=0"])
    driver = None
    try:
        client.wait_matched()
        if browser_missing() is None:
            deadline = time.monotonic() + 30
            while (found := re.search(r"serving (http://\S+/)", dashboard.output()[offset:])) is None:
                if time.monotonic() > deadline:
                    raise TimeoutError("the dashboard did not log its address")
                time.sleep(0.05)
            driver = open_page(found.group(1))
            wait_for(driver, "return window.dashboard.connected", 20, "the page to connect")
        step = _step_time(client, seed, steps)
        latencies = driver.execute_script("return window.dashboard.latencies") if driver is not None else []
    finally:
        if driver is not None:
            driver.quit()
        group.processes.pop("dashboard").stop()
    return step, latencies


def dashboard_comparison(steps: int, domain_id: int, rounds: int) -> tuple[list[float], list[float], list]:
    """Median step [s] of ``rounds`` episodes without and ``rounds`` with the dashboard, alternating on
    the same nodes, and the page's latencies (see the module docstring)."""
    rclpy.init(domain_id=domain_id)
    without, with_dashboard, latencies = [], [], []
    with tempfile.TemporaryDirectory() as logs, ProcessGroup(ros_environment(domain_id), Path(logs)) as group:
        client = LoopClient(group, name="benchmark_ros")
        try:
            client.start("bench_sim", PARAMS)
            client.start("pwp_estimator", [*PARAMS, "-p", f"wfsc.steps:={steps}"])
            client.start("efc_controller", PARAMS)
            for round_ in range(rounds):
                without.append(_step_time(client, 2 * round_, steps))
                step, page = _with_dashboard(group, client, 2 * round_ + 1, steps)
                with_dashboard.append(step)
                latencies += page
        finally:
            client.destroy_node()
            rclpy.try_shutdown()
    return without, with_dashboard, latencies


def main() -> int:
    parser = OneLineParser(prog="darkhole-benchmark-ros", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    parser.add_argument("--dashboard-rounds", type=int, default=3,
                        help="episodes without and with the dashboard, alternating (0: no comparison)")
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
    if args.dashboard_rounds > 0:
        _print_dashboard(*dashboard_comparison(args.steps, args.domain_id, args.dashboard_rounds))
    return 0


def _print_dashboard(without: list[float], with_dashboard: list[float], latencies: list) -> None:
    from darkhole_ros.dashboard.browser import browser_missing

    page = "its page open in headless Chromium" if browser_missing() is None else \
        f"no page open: {browser_missing()}"
    plain, watched = float(np.median(without)), float(np.median(with_dashboard))
    print(f"ROS step without / with the dashboard ({page}; {len(without)} episodes each, alternating on "
          f"the same nodes): {plain * 1e3:.2f} / {watched * 1e3:.2f} ms; ratio with / without: "
          f"{watched / plain:.2f}")
    if latencies:
        stamp = np.array([entry[0] for entry in latencies])
        node = [entry[1] for entry in latencies if entry[1] is not None]
        received = f"; from the dashboard node's reception: median {np.median(node):.1f} ms" if node else ""
        print(f"camera/image -> page: median {np.median(stamp):.1f} ms, 95th percentile "
              f"{np.percentile(stamp, 95):.1f} ms, max {stamp.max():.1f} ms over {stamp.size} frames drawn "
              f"(from the exposure's stamp{received})")
