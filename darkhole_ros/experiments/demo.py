"""The figure of ``make demo``: the ROS episode's state, replayed in process."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from darkhole_ros.optics import Bench, load_config
from darkhole_ros.wfsc import load_wfsc_config, run_episode

from .figures import plot_state
from .outputs import read_results

__all__ = ["demo_figure", "demo_main"]


def demo_figure(run_dir: Path) -> str:
    """Draw ``run_dir/state.png`` for the first episode of a ``run_loop.py`` result.

    The episode is replayed in process with the run's parameter files, merged in their
    order as the nodes merged them (``run.json``'s ``params``; the ROS loop equals the
    in-process loop, tested): entrance and residual phase, DM surface,
    science frames before and after, final estimate. Returns a one-line summary that
    gives the largest relative difference to the contrasts that crossed ROS.
    """
    result = read_results([run_dir / "results.json"], ("seeds", "steps", "contrast"))[0]
    try:
        params = json.loads((run_dir / "run.json").read_text())["params"]
    except (OSError, ValueError, KeyError):
        raise ValueError(f"{run_dir / 'run.json'}: no list of parameter files "
                         "(not a run_loop folder?)") from None
    bench, config = Bench(load_config(params)), load_wfsc_config(params)
    seed, steps = result["seeds"][0], len(result["steps"]) - 1
    record = run_episode(bench, "pwp", seed, steps, config, final_estimate=True)
    difference = float(np.max(np.abs(record.contrast / np.array(result["contrast"][0]) - 1)))
    path = run_dir / "state.png"
    plot_state(bench, record, path)
    return (f"seed {seed}: dark-hole contrast {record.contrast[0]:.2e} -> {record.contrast[-1]:.2e} in "
            f"{steps} steps (in process; largest difference to the ROS run {difference:.1e}); figure {path}")


def demo_main(argv: list[str] | None = None) -> int:
    """``darkhole-demo`` / ``scripts/demo.py``: the state figure of a ``run_loop`` folder."""
    from darkhole_ros.commandline import OneLineParser

    parser = OneLineParser(prog="darkhole-demo", description="State figure of a run_loop run: DIR/state.png")
    parser.add_argument("--out", type=Path, default=Path("results/demo"), help="run_loop output folder")
    try:
        print(demo_figure(parser.parse_args(argv).out))
    except ValueError as error:
        parser.error(str(error))
    return 0
