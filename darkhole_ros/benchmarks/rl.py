"""Timing of the shipped RL policy beside one PWP+EFC step: the actor's forward pass on a
first-step and a later-step observation, the
whole ``PolicyController.increment`` (observation + forward pass + action map), with 1 and 2
torch/BLAS threads. Prints, asserts nothing.

    .venv/bin/python scripts/benchmark_rl.py [--policy ZIP]
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.rl import DarkHoleEnv, PolicyController
from darkhole_ros.timing import wall_times


def median_ms(function, repeats: int) -> float:
    """Median wall time of ``function()`` in milliseconds."""
    return 1e3 * float(np.median(wall_times(function, repeats)))


def measure(controller: PolicyController, repeats: int) -> str:
    """One line of figures at the current thread limits."""
    env = DarkHoleEnv(controller.bench_config, controller.wfsc_config, controller.rl_config)
    first, _ = env.reset(seed=0)
    later, *_ = env.step(controller.action(first))
    forward_first = median_ms(lambda: controller.action(first), repeats)
    forward_later = median_ms(lambda: controller.action(later), repeats)
    env.reset(seed=0)
    science, estimate = env.bench.image(env.command), env._estimate

    def increment() -> None:
        controller.reset()
        controller.increment(science, estimate, env.efc_proposal)

    increment_ms = median_ms(increment, repeats)
    step_ms = median_ms(lambda: env.step(np.zeros(env.action_space.shape, np.float32)), repeats // 4)
    return (f"forward pass {forward_first:.2f} ms (first step) / {forward_later:.2f} ms (later steps), "
            f"PolicyController.increment {increment_ms:.2f} ms; env step (PWP+EFC measurement) "
            f"{step_ms:.2f} ms; ratio forward(first) / env step {forward_first / step_ms:.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="darkhole-benchmark-rl", description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, help="SB3 SAC zip (default: the shipped policy)")
    parser.add_argument("--repeats", type=int, default=400)
    args = parser.parse_args(argv)
    controller = PolicyController.load(args.policy)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs")
    for threads in (1, 2):
        torch.set_num_threads(threads)
        with threadpool_limits(limits=threads, user_api="blas"), torch.no_grad():
            print(f"{threads} thread(s): {measure(controller, args.repeats)}", flush=True)
    return 0
