"""Time per closed-loop PWP+EFC step through ROS 2 against the in-process step.

One ROS step = 4 probe exposures + 1 science exposure, the estimate and the correction,
each a message between separate processes (bench_sim, pwp_estimator, efc_controller).
The ROS figure comes from the stamps of the step records (the bench's clock), so the
orchestrator's own overhead is not counted. The in-process step runs on the nodes' BLAS
thread count (:func:`darkhole_ros.environment.ros_environment`: one), so that both sides
compute the same kernels.

With the dashboard: episodes alternate on the same three nodes, without the ``dashboard``
node, with the node alone (as when its page is watched from another machine) and with its
page open in headless Chromium on this machine too (when one is installed: frames are then
really pushed and drawn), and the ratios of the median steps to the first are printed. The
page's own record of each camera frame it drew gives the camera/image -> screen latency
(from the frame's stamp, taken before the exposure is computed, and from the dashboard
node's reception, to the animation frame that draws it).

    .venv/bin/python scripts/benchmark_ros.py --steps 40 [--table FILE]

(``--table``: the README table's rows, :mod:`darkhole_ros.benchmarks.table`).
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
from threadpoolctl import threadpool_info, threadpool_limits

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.config_schema import shipped_config
from darkhole_ros.environment import ros_environment
from darkhole_ros.experiments.processes import ProcessGroup
from darkhole_ros.experiments.ros_client import LoopClient
from darkhole_ros.optics import Bench, load_config
from darkhole_ros.wfsc import load_wfsc_config, run_episode

from .table import TABLE_HELP, Row, fragment

PARAMS = [arg for name in ("bench.yaml", "wfsc.yaml") for arg in ("--params-file", str(shipped_config(name)))]
TARGET = 3.5
"""Issue 24's bound on the ROS step over the in-process step."""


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


def _with_dashboard(group: ProcessGroup, client: LoopClient, seed: int, steps: int,
                    page: bool) -> tuple[float, list]:
    """One episode's median step with the dashboard node running, its page open in headless Chromium
    when ``page``; the page's latencies [ms] of the camera frames it drew."""
    import re

    from darkhole_ros.dashboard.browser import open_page, wait_for

    log = group.log_dir / "dashboard.log"  # appended to by every round: read this round's lines only
    offset = log.stat().st_size if log.exists() else 0
    dashboard = group.start("dashboard", [*PARAMS, "-p", f"wfsc.steps:={steps}", "-p", "port:=0"])
    driver = None
    try:
        client.wait_matched()
        if page:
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


def dashboard_comparison(steps: int, domain_id: int, rounds: int, page: bool) -> tuple[dict, list]:
    """Median step [s] of ``rounds`` episodes each without the dashboard, with its node alone and (when
    ``page``) with its page open too, alternating on the same nodes; and the page's latencies (see
    the module docstring)."""
    rclpy.init(domain_id=domain_id)
    conditions = ("without", "node", "node + page") if page else ("without", "node")
    steps_of: dict[str, list[float]] = {condition: [] for condition in conditions}
    latencies: list = []
    with tempfile.TemporaryDirectory() as logs, ProcessGroup(ros_environment(domain_id), Path(logs)) as group:
        client = LoopClient(group, name="benchmark_ros")
        try:
            client.start("bench_sim", PARAMS)
            client.start("pwp_estimator", [*PARAMS, "-p", f"wfsc.steps:={steps}"])
            client.start("efc_controller", PARAMS)
            for round_ in range(rounds):
                for index, condition in enumerate(conditions):
                    seed = len(conditions) * round_ + index  # a seed not run before on these nodes
                    if condition == "without":
                        steps_of[condition].append(_step_time(client, seed, steps))
                        continue
                    step, drawn = _with_dashboard(group, client, seed, steps, condition == "node + page")
                    steps_of[condition].append(step)
                    latencies += drawn
        finally:
            client.destroy_node()
            rclpy.try_shutdown()
    return steps_of, latencies


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="darkhole-benchmark-ros", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    parser.add_argument("--dashboard-rounds", type=int, default=3,
                        help="episodes per condition: without the dashboard, its node alone, node and "
                             "page (0: no comparison)")
    parser.add_argument("--table", type=Path, help=TABLE_HELP)
    args = parser.parse_args(argv)
    threads = sorted({info["num_threads"] for info in threadpool_info()})
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"BLAS/OpenMP threads {threads}")
    with fragment("ros", args.table) as rows:
        rows += benchmark(args.steps, args.domain_id, args.dashboard_rounds)
    return 0


def benchmark(steps: int, domain_id: int, dashboard_rounds: int) -> list[Row]:
    """Print the ROS step beside the in-process step, then (``dashboard_rounds`` > 0) the
    dashboard comparison, and return them as table rows.

    Parameters
    ----------
    steps : int
        Steps per episode.
    domain_id : int
        The DDS domain of the nodes.
    dashboard_rounds : int
        Episodes per dashboard condition (0: no comparison).

    Returns
    -------
    list of Row
        The ROS step over the in-process step (with :data:`TARGET`; the in-process step on the
        nodes' BLAS thread count), and the ROS step of each dashboard condition over the step
        without it.
    """
    node_threads = ros_environment()["OPENBLAS_NUM_THREADS"]
    with threadpool_limits(limits=int(node_threads), user_api="blas"):  # the nodes' kernels, as the tests
        local = in_process_step(steps)
    remote = ros_step(steps, domain_id)
    print(f"in-process step ({node_threads} BLAS thread(s), as each node): {local * 1e3:.2f} ms")
    print("ROS step (5 exposures + estimate + command over DDS): "
          f"{remote * 1e3:.2f} ms")
    print(f"ratio ROS / in-process: {remote / local:.1f}")
    rows = [Row(f"closed-loop step through ROS (median of a {steps}-step episode: 5 exposures + estimate + "
                "command over DDS)", remote * 1e3, "ms", "in-process step (best of 5 episodes)", local * 1e3,
                f"{node_threads} per node and in process", TARGET)]
    if dashboard_rounds > 0:
        from darkhole_ros.dashboard.browser import browser_missing

        why_no_page = browser_missing()
        steps_of, latencies = dashboard_comparison(steps, domain_id, dashboard_rounds, why_no_page is None)
        rows += _print_dashboard(steps_of, latencies, why_no_page, node_threads)
    return rows


def _print_dashboard(steps_of: dict[str, list[float]], latencies: list, why_no_page: str | None,
                     node_threads: str) -> list[Row]:
    """Print the dashboard comparison; its rows: each condition's median step over the step without."""
    medians = {condition: float(np.median(values)) for condition, values in steps_of.items()}
    plain = medians["without"]
    rounds = len(steps_of["without"])
    print(f"ROS step with the dashboard ({rounds} episodes per condition, alternating on the same nodes"
          + (f"; no page: {why_no_page}" if why_no_page else "; page: headless Chromium on this machine")
          + "): " + ", ".join(f"{condition} {value * 1e3:.2f} ms" for condition, value in medians.items()))
    print("ratio to the loop without the dashboard: " + ", ".join(
        f"{condition} {value / plain:.2f}" for condition, value in medians.items() if condition != "without"))
    if latencies:
        stamp = np.array([entry[0] for entry in latencies])
        node = np.array([entry[1] for entry in latencies])
        print(f"camera/image -> page: median {np.median(stamp):.1f} ms, 95th percentile "
              f"{np.percentile(stamp, 95):.1f} ms, max {stamp.max():.1f} ms over {stamp.size} frames drawn "
              f"(from the exposure's stamp; from the dashboard node's reception: median "
              f"{np.median(node):.1f} ms)")
    described = {"node": "the `dashboard` node",
                 "node + page": "the `dashboard` node + its page in headless Chromium"}
    episodes = f"{rounds} episode{'s' * (rounds != 1)}"
    return [Row(f"ROS step with {described[condition]} (median of {episodes})", value * 1e3, "ms",
                "ROS step without it (alternating episodes)", plain * 1e3, f"{node_threads} per node")
            for condition, value in medians.items() if condition != "without"]
