"""What a crash of the recorder loses (``scripts/kill_study.py``): ``run_loop`` runs, the
``episode_recorder`` is SIGKILLed at random moments, and every episode ``results.json``
lists is checked for a readable bag holding every message of the episode."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import Reader

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.environment import ros_environment
from darkhole_ros.outputs import check_output_dir

from .recover import bags_to_recover, recover_bag

__all__ = ["episode_counts", "recorded_counts", "kill_once", "kill_study_main"]


def episode_counts(steps: int) -> dict[str, int]:
    """Messages per topic of one PWP + EFC episode of ``steps`` steps (reset and marker aside)."""
    states = 5 * steps + 1  # reset, 4 probes and 1 correction per step
    return {"/camera/image": states, "/dm/surface": states, "/dm/probe": 4 * steps, "/dm/correction": steps,
            "/efc/proposal": steps, "/wfsc/estimate": steps, "/wfsc/step": steps + 1}


def recorded_counts(out: Path, seed: int) -> tuple[dict, Counter]:
    """The last ``episodes.yaml`` entry of ``seed`` under ``out`` and its messages per topic,
    summed over its bags (each opened with rosbags: its ``metadata.yaml`` must be complete)."""
    listed = yaml.safe_load((out / "episodes.yaml").read_text())["episodes"]
    entry = next(e for e in reversed(listed) if e["seed"] == seed)
    counts: Counter = Counter()
    for folder in entry["bags"]:
        with Reader(out / folder) as reader:
            counts.update(c.topic for c, _, _ in reader.messages())
    return entry, counts


def _recorder_pid(domain_id: int) -> int:
    for entry in Path("/proc").iterdir():
        try:
            command = (entry / "cmdline").read_bytes()
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        in_domain = f"ROS_DOMAIN_ID={domain_id}".encode() in environ
        if b"darkhole_ros.nodes.episode_recorder" in command and in_domain:
            return int(entry.name)
    raise RuntimeError(f"no episode_recorder process in domain {domain_id}")


def kill_once(out: Path, domain_id: int, delay: float, steps: int = 1) -> dict:
    """One ``run_loop`` of many short episodes; SIGKILL its recorder ``delay`` s after the
    first finished episode; return what survived.

    Returns
    -------
    dict
        ``delay``, ``finished`` (episodes in ``results.json``), ``complete`` (of those, with
        readable bags holding :func:`episode_counts`), ``recovered`` (messages rebuilt from
        the bag in progress by :func:`recover_bag`).
    """
    command = [sys.executable, "-m", "darkhole_ros.experiments.ros_run", "--out", str(out), "--domain-id",
               str(domain_id), "--episodes", "2000", "--steps", str(steps), "--timeout", "60"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env=ros_environment())
    try:
        for line in process.stdout:
            if line.startswith("seed 0:"):
                break
        time.sleep(delay)
        os.kill(_recorder_pid(domain_id), signal.SIGKILL)
        process.communicate(timeout=120)
    finally:
        process.kill()
    seeds = json.loads((out / "results.json").read_text())["seeds"]
    expected = episode_counts(steps)
    complete = 0
    for seed in seeds:
        entry, counts = recorded_counts(out, seed)
        complete += not entry["partial"] and all(counts[t] == n for t, n in expected.items())
    recovered = sum(recover_bag(folder) for folder in bags_to_recover(out))
    return {"delay": round(delay, 3), "finished": len(seeds), "complete": complete, "recovered": recovered}


def kill_study_main(argv: list[str] | None = None) -> int:
    """``scripts/kill_study.py``: ``--moments`` kills at uniform random delays in [0, ``--span``] s."""
    parser = OneLineParser(prog="kill_study", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="new folder: one run folder per moment")
    parser.add_argument("--moments", type=int, default=20)
    parser.add_argument("--span", type=float, default=3.0, help="largest delay after the first episode [s]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--domain-id", type=int, default=97)
    args = parser.parse_args(argv)
    try:
        check_output_dir(args.out, "--out")
    except ValueError as error:
        parser.error(str(error))
    if args.moments < 1 or not args.span >= 0:
        parser.error("--moments must be >= 1 and --span >= 0")
    delays = np.random.default_rng(args.seed).uniform(0.0, args.span, args.moments)
    rows = []
    for index, delay in enumerate(delays):
        rows.append(kill_once(args.out / f"kill_{index:02d}", args.domain_id, float(delay)))
        print(json.dumps(rows[-1]), flush=True)
    lost = sum(row["finished"] - row["complete"] for row in rows)
    print(f"{len(rows)} kills: {sum(r['finished'] for r in rows)} finished episodes, {lost} without a "
          f"complete bag; {sum(r['recovered'] for r in rows)} messages recovered from bags in progress")
    return 0 if lost == 0 else 1
