"""Timing of the shipped RL policy beside one PWP+EFC step: the actor's forward pass on a
first-step and a later-step observation, the
whole ``PolicyController.increment`` (observation + forward pass + action map), with 1 and 2
torch/BLAS threads; then a training interaction split into env step, SAC update and SB3's
loop, per SAC configuration (its ``training.n_envs`` copies), on 1 thread, beside SB3's own
update and sampling and, for several copies, beside one. Prints, asserts nothing.

    .venv/bin/python scripts/benchmark_rl.py [--policy ZIP] [--table FILE]

(``--table``: the README table's rows, :mod:`darkhole_ros.benchmarks.table`).
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.rl import DarkHoleEnv, PolicyController
from darkhole_ros.rl.config import SacConfig, load_rl_config, load_sac_config
from darkhole_ros.rl.env import make_vec_env
from darkhole_ros.rl.training import FineTuneSAC, Sb3OwnSAC, make_sac
from darkhole_ros.wfsc import run_episode

from .table import TABLE_HELP, Row, fragment
from .wfsc import median_ms

TARGET = 1.2
"""Issue 24's bound on the env step over the in-process step (PWP+EFC's increments)."""
INTERACTION_BUDGET_MS = 1e3 / 150
"""Issue 19's target for a training interaction of the compact formulation on one core."""
ALTERNATIONS = 10
"""Rounds of the training comparison (each kind learns one block per round)."""


def measure(controller: PolicyController, repeats: int, threads: int) -> tuple[str, list[Row]]:
    """One line of figures at the current thread limits, ``threads``, and the table's rows: the
    env's step over the in-process loop's (with :data:`TARGET`), and the forward pass over the
    env step."""
    env = DarkHoleEnv(controller.bench_config, controller.wfsc_config, controller.rl_config)
    first, _ = env.reset(seed=0)
    later, *_ = env.step(controller.action(first))
    forward_first = median_ms(lambda: controller.action(first), repeats)
    forward_later = median_ms(lambda: controller.action(later), repeats)
    env.reset(seed=0)
    science, estimate = env.bench.image(env.command), env._estimate

    def increment() -> None:
        controller.reset()
        controller.increment(science, estimate, env.efc_increment)

    increment_ms = median_ms(increment, repeats)
    step_ms = median_ms(lambda: env.step(np.zeros(env.action_space.shape, np.float32)), repeats // 4)
    steps = env.wfsc_config.steps

    def env_episode() -> None:  # the zero action: PWP+EFC's increments, through the env
        env.reset(seed=0)
        for _ in range(steps):
            env.step(np.zeros(env.action_space.shape, np.float32))

    def loop_episode() -> None:  # the same episode in process
        run_episode(env.bench, "pwp", 0, steps, env.wfsc_config, pwp=env.pwp, efc=env.efc)

    env_ms = median_ms(env_episode, max(repeats // 20, 5)) / steps
    loop_ms = median_ms(loop_episode, max(repeats // 20, 5)) / steps
    line = (f"forward pass {forward_first:.2f} ms (first step) / {forward_later:.2f} ms (later steps), "
            f"PolicyController.increment {increment_ms:.2f} ms; env step (PWP+EFC measurement) "
            f"{step_ms:.2f} ms; ratio forward(first) / env step {forward_first / step_ms:.2f}; per step of a "
            f"{steps}-step episode, reset included: env {env_ms:.2f} ms, in-process loop {loop_ms:.2f} ms, "
            f"ratio {env_ms / loop_ms:.2f}")
    return line, [
        Row(f"`DarkHoleEnv` step, per step of a {steps}-step episode with its reset (the zero action: "
            "PWP+EFC's increments)", env_ms, "ms", "the same episode in process (`run_episode`), per step",
            loop_ms, str(threads), TARGET),
        Row("policy forward pass (first-step observation)", forward_first, "ms",
            "one env step (PWP+EFC measurement)", step_ms, str(threads))]


def training_split(sac_config: Path, interactions: int) -> tuple[str, list[Row]]:
    """One line: a SAC interaction's wall time split into the env step (PWP+EFC measurement,
    reward), one gradient update, and the rest of SB3's collection loop, from
    ``interactions`` interactions of ``sac_config`` (its ``training.n_envs`` copies) after its
    ``learning_starts``, beside, in alternating blocks (:data:`ALTERNATIONS` rounds, the median
    of each), the same model with SB3's own update and sampling (:class:`Sb3OwnSAC`) and,
    when the file steps several copies, the same file with one (:func:`_one_env`); and the
    table's rows (1 thread): the interaction over issue 19's budget
    (:data:`INTERACTION_BUDGET_MS`), over SB3's own, over one copy's, and the update over the
    env step."""
    sac = load_sac_config(sac_config)
    n_envs = sac.training.n_envs
    models = {"this": _trained_model(sac)}
    models["sb3"] = models["this"]
    if n_envs > 1:
        models["one env"] = _trained_model(_one_env(sac))
    env = models["this"].get_env()
    env_step = median_ms(lambda: env.step(np.zeros((n_envs,) + env.action_space.shape, np.float32)),
                         interactions // n_envs) / n_envs
    update = median_ms(lambda: models["this"].train(gradient_steps=1, batch_size=models["this"].batch_size),
                       interactions)
    # This VM's speed drifts by tens of percent within a minute: many short rounds, each kind
    # once per round, and the median over rounds of each kind's time per interaction
    rounds: dict[str, list[float]] = {kind: [] for kind in models}
    block = max(interactions // 4 // n_envs, 1) * n_envs  # whole steps of the envs
    for _ in range(ALTERNATIONS):
        for kind, model in models.items():
            model.__class__ = Sb3OwnSAC if kind == "sb3" else FineTuneSAC
            start = time.perf_counter()
            model.learn(block, reset_num_timesteps=False)
            rounds[kind].append(1e3 * (time.perf_counter() - start) / block)
    models["this"].__class__ = FineTuneSAC
    per_interaction = {kind: float(np.median(times)) for kind, times in rounds.items()}
    whole, sb3 = per_interaction["this"], per_interaction["sb3"]
    line = (f"{sac_config.name} ({n_envs} env{'s' * (n_envs > 1)}): interaction {whole:.2f} ms "
            f"({1e3 / whole:.0f} /s) = env step {env_step:.2f} + SAC update {update:.2f} + SB3 loop "
            f"{whole - env_step - update:.2f} ms; with SB3's own update and sampling {sb3:.2f} ms "
            f"({1e3 / sb3:.0f} /s)")
    name = f"`{sac_config.name}`" + (f", {n_envs} envs" if n_envs > 1 else "")
    rows = [Row(f"SAC training interaction ({name})", whole, "ms", "issue 19's budget (150 /s)",
                INTERACTION_BUDGET_MS, "1", 1.0, 19),
            Row(f"SAC training interaction ({name})", whole, "ms",
                "the same with SB3's own update and sampling (alternating blocks)", sb3, "1")]
    if n_envs > 1:
        one = per_interaction["one env"]
        line += f"; with one env {one:.2f} ms ({1e3 / one:.0f} /s)"
        rows.append(Row(f"SAC training interaction ({name})", whole, "ms",
                        "the same file with 1 env (alternating blocks)", one, "1"))
    rows.append(Row(f"SAC gradient update (`{sac_config.name}`)", update, "ms", "its env step", env_step,
                    "1"))
    return line, rows


def _trained_model(sac: SacConfig) -> FineTuneSAC:
    """SAC of ``sac`` on its ``training.n_envs`` default envs, past its ``learning_starts``
    and a few hundred interactions, writing no logs."""
    from stable_baselines3.common.logger import Logger

    rl_config = load_rl_config()
    model = make_sac(make_vec_env(sac.training.n_envs, rl_config=rl_config, seed=0), sac, rl_config, seed=0)
    model.set_logger(Logger(None, []))  # no output and no folder (configure(None) makes one in /tmp)
    model.learn(int(sac.sac.get("learning_starts", 100)) + 200)
    return model


def _one_env(sac: SacConfig) -> SacConfig:
    """``sac`` stepping one env, with the same updates per interaction."""
    gradient_steps = int(sac.sac.get("gradient_steps", 1))
    if gradient_steps > 0:  # SB3 counts them per step of all the envs
        gradient_steps = max(gradient_steps // sac.training.n_envs, 1)
    return dataclasses.replace(sac, sac={**sac.sac, "gradient_steps": gradient_steps},
                               training=dataclasses.replace(sac.training, n_envs=1))


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="darkhole-benchmark-rl", description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, help="SB3 SAC zip (default: the shipped policy)")
    parser.add_argument("--repeats", type=int, default=400)
    parser.add_argument("--sac-config", type=Path, nargs="*",
                        default=[Path("config/sac_plain.yaml"), Path("config/sac.yaml")],
                        help="SAC configurations whose training interaction is split (default: "
                             "sac_plain.yaml and sac.yaml, the compact formulation's two)")
    parser.add_argument("--table", type=Path, help=TABLE_HELP)
    args = parser.parse_args(argv)
    controller = PolicyController.load(args.policy)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs")
    with fragment("rl", args.table) as rows:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            with threadpool_limits(limits=threads, user_api="blas"), torch.no_grad():
                line, measured = measure(controller, args.repeats, threads)
            print(f"{threads} thread(s): {line}", flush=True)
            rows += measured
        torch.set_num_threads(1)
        with threadpool_limits(limits=1, user_api="blas"):
            for path in args.sac_config:
                line, measured = training_split(path, args.repeats)
                print(f"1 thread, training: {line}", flush=True)
                rows += measured
    return 0
