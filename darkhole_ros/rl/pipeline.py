"""Train the RL dark-hole controller: behaviour-cloning warm start, then SAC fine-tuning.

Resumable: a run folder holds its resolved configuration (``run.yaml``), the latest
checkpoint with its replay buffer, the best model on the held-out seeds, ``eval.csv``,
``curve.png`` and SB3's ``progress.csv`` per session. Rerunning the same command resumes
from the last checkpoint until ``n_timesteps`` SAC interactions are done::

    OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/train.py --run-dir runs/sac \
        > runs/sac.log 2>&1 &
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import config_from_dict, load_config
from darkhole_ros.wfsc import load_wfsc_config, wfsc_config_from_dict

from .bc import behaviour_clone, collect_dataset, contrast_metric
from .config import load_rl_config, rl_config_from_dict
from .env import DarkHoleEnv, make_vec_env
from .policy import attach_metadata, standardise_inputs
from .training import ActorWarmup, EvalCheckpoint, FineTuneSAC, export_policy, load_sac_config, make_sac

_DESCRIPTION = "Train the RL dark-hole controller: behaviour-cloning warm start, then SAC fine-tuning."

__all__ = ["train_main", "resolve_run", "warm_start", "collect_labels", "train_sac"]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = OneLineParser(prog="darkhole-train", description=_DESCRIPTION)
    parser.add_argument("--run-dir", type=Path, default=Path("runs/sac"))
    parser.add_argument("--bench-config", type=Path, help="default: the shipped config/bench.yaml")
    parser.add_argument("--wfsc-config", type=Path, help="default: the shipped config/wfsc.yaml")
    parser.add_argument("--rl-config", type=Path, help="default: the shipped config/rl.yaml")
    parser.add_argument("--sac-config", type=Path, help="default: the shipped config/sac.yaml")
    parser.add_argument("--formulation", choices=("residual", "plain"), help="override rl.formulation")
    parser.add_argument("--snr", type=float, help="override rl.snr (photon noise of the episodes)")
    parser.add_argument("--timesteps", type=int, help="override n_timesteps (SAC interactions)")
    parser.add_argument("--bc-episodes", type=int, help="override behaviour_cloning.episodes (0: none)")
    parser.add_argument("--bc-data", type=Path, nargs="*", default=[],
                        help="precomputed label files (.npz from collect_dataset) used instead")
    parser.add_argument("--eval-seeds", type=int, help="override training.eval_seeds")
    parser.add_argument("--eval-freq", type=int, help="override training.eval_freq and checkpoint_freq")
    parser.add_argument("--collect", type=Path, metavar="NPZ",
                        help="only collect behaviour-cloning labels into this file and exit")
    parser.add_argument("--collect-episodes", type=int, default=1000)
    parser.add_argument("--collect-steps", type=int, default=5, help="steps per labelled episode")
    parser.add_argument("--export", type=Path, metavar="ZIP",
                        help="after training, write the best model without optimizer state here")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    positive = {"--eval-freq": args.eval_freq, "--eval-seeds": args.eval_seeds, "--threads": args.threads,
                "--collect-episodes": args.collect_episodes, "--collect-steps": args.collect_steps}
    for name, value in positive.items():
        if value is not None and value < 1:
            parser.error(f"{name}: must be >= 1, got {value}")
    for name, value in {"--timesteps": args.timesteps, "--bc-episodes": args.bc_episodes}.items():
        if value is not None and value < 0:
            parser.error(f"{name}: must be >= 0, got {value}")
    for path in args.bc_data:
        if not path.is_file():
            parser.error(f"--bc-data: no such file {path}")
    for name, path, suffix in (("--collect", args.collect, ".npz"), ("--export", args.export, ".zip")):
        if path is not None and path.suffix != suffix:
            parser.error(f"{name}: {path} must end with {suffix}")
    return args


def resolve_run(args: argparse.Namespace) -> dict:
    """The run's configuration: ``run.yaml`` when resuming, else the files plus overrides.

    A run resumes only from a checkpoint: a ``run.yaml`` left by a run that failed before
    its first checkpoint is replaced, so the command's own settings apply.
    """
    path = args.run_dir / "run.yaml"
    if path.is_file() and not (args.run_dir / "checkpoint.zip").is_file():
        print(f"{path}: the run never checkpointed; starting afresh with this command's settings", flush=True)
    elif path.is_file():
        run = yaml.safe_load(path.read_text())
        if args.timesteps is not None:  # extend (or shorten) a resumed run
            run["sac"]["n_timesteps"] = args.timesteps
        return run
    rl = load_rl_config(args.rl_config)
    rl = rl.replace(**{k: v for k, v in {"formulation": args.formulation, "snr": args.snr}.items()
                       if v is not None})
    sac = load_sac_config(args.sac_config)
    overrides = {"n_timesteps": args.timesteps}
    sac.update({k: v for k, v in overrides.items() if v is not None})
    if args.bc_episodes is not None:
        sac["behaviour_cloning"]["episodes"] = args.bc_episodes
    if args.eval_seeds is not None:
        sac["training"]["eval_seeds"] = args.eval_seeds
    if args.eval_freq is not None:
        sac["training"]["eval_freq"] = sac["training"]["checkpoint_freq"] = args.eval_freq
    run = {"bench": section_to_dict(load_config(args.bench_config)),
           "wfsc": section_to_dict(load_wfsc_config(args.wfsc_config)),
           "rl": section_to_dict(rl), "sac": sac, "seed": args.seed,
           "record": {"bc_interactions": 0, "bc_wall_s": 0.0, "sac_wall_s": 0.0,
                      "machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                                 f"{os.cpu_count()} cores, torch threads {args.threads}"}}
    args.run_dir.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(run))
    return run


def warm_start(model: SAC, env: DarkHoleEnv, run: dict, args: argparse.Namespace) -> None:
    """Collect (or read) the labels and clone them into the actor; record the cost."""
    bc = run["sac"]["behaviour_cloning"]
    start = time.time()
    if args.bc_data:
        parts = [np.load(path) for path in args.bc_data]
        dataset = {key: np.concatenate([p[key] for p in parts]) for key in ("observations", "actions")}
    elif bc["episodes"] > 0:
        dataset = collect_dataset(env, bc["episodes"], seed=run["seed"], progress=not args.no_progress)
    else:
        return
    if bc["loss"] not in ("contrast", "mse"):
        raise ValueError(f"behaviour_cloning.loss: must be contrast or mse, got {bc['loss']!r}")
    metric = None if bc["loss"] == "mse" else contrast_metric(env, dataset["actions"], bc["excess_floor"])
    standardise_inputs(model, dataset["observations"])
    losses = behaviour_clone(model, dataset, epochs=bc["epochs"], batch_size=bc["batch_size"],
                             learning_rate=bc["learning_rate"], metric=metric, seed=run["seed"])
    print(f"behaviour cloning: {len(dataset['actions'])} labels, train loss {losses['train'][-1]:.4g}, "
          f"validation loss {losses['validation'][-1]:.4g}", flush=True)
    run["record"]["bc_interactions"] = int(len(dataset["actions"]))
    run["record"]["bc_wall_s"] = round(time.time() - start, 1)
    run["record"]["bc_validation_losses"] = [round(v, 6) for v in losses["validation"]]


def collect_labels(args: argparse.Namespace) -> int:
    """Label ``--collect-episodes`` episodes of ``--collect-steps`` steps into ``--collect``."""
    rl = load_rl_config(args.rl_config).replace(episode_steps=args.collect_steps)
    env = DarkHoleEnv(load_config(args.bench_config), load_wfsc_config(args.wfsc_config), rl)
    dataset = collect_dataset(env, args.collect_episodes, seed=args.seed, progress=not args.no_progress)
    args.collect.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.collect, **dataset)
    print(f"{len(dataset['actions'])} labels -> {args.collect}", flush=True)
    return 0


def train_main(argv: list[str] | None = None) -> int:
    """``darkhole-train`` / ``scripts/train.py``: collect labels, or warm-start and train a run."""
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        if args.collect is not None:
            return collect_labels(args)
        run = resolve_run(args)
    except ValueError as error:  # a configuration the cores reject
        print(f"train: error: {error}", file=sys.stderr)
        return 2
    train_sac(run, args)
    return 0


def train_sac(run: dict, args: argparse.Namespace) -> None:
    """Warm-start a fresh run (or resume its checkpoint) and train SAC to ``n_timesteps``."""
    bench, wfsc = config_from_dict(run["bench"]), wfsc_config_from_dict(run["wfsc"])
    rl, sac, training = rl_config_from_dict(run["rl"]), run["sac"], run["sac"]["training"]
    env = make_vec_env(training["n_envs"], bench, wfsc, rl, seed=run["seed"])
    eval_env = DarkHoleEnv(bench, wfsc, rl)
    checkpoint = args.run_dir / "checkpoint.zip"
    session_start = time.time()

    def on_save(model: SAC) -> None:
        run["record"]["sac_interactions"] = int(model.num_timesteps)
        run["record"]["sac_wall_s"] = round(sac_wall + time.time() - session_start, 1)
        (args.run_dir / "run.yaml").write_text(yaml.safe_dump(run))
        attach_metadata(model, bench, wfsc, rl, training=run["record"], sac=sac)

    sac_wall = run["record"]["sac_wall_s"]
    fresh = not checkpoint.is_file()
    if fresh:
        model = make_sac(env, sac, seed=run["seed"])
        warm_start(model, DarkHoleEnv(bench, wfsc, rl), run, args)
        session_start = time.time()
    else:
        model = FineTuneSAC.load(checkpoint, env=env, device="cpu")
        model.actor_learning_rate_factor = float(training.get("actor_learning_rate_factor", 1.0))
        buffer = args.run_dir / "checkpoint_replay_buffer.pkl"
        if buffer.is_file():
            model.load_replay_buffer(buffer)
        print(f"resumed at {model.num_timesteps} SAC interactions "
              f"({'with' if buffer.is_file() else 'without'} replay buffer)", flush=True)
    model.set_logger(configure(str(args.run_dir / "logs" / time.strftime("%Y%m%d-%H%M%S")), ["csv"]))
    callback = EvalCheckpoint(args.run_dir, eval_env, list(range(training["eval_seeds"])),
                              training["eval_freq"], training["checkpoint_freq"], on_save,
                              offset=run["record"]["bc_interactions"])
    callback.init_callback(model)
    if fresh:
        print(f"initial evaluation score {callback.evaluate():.3f}", flush=True)
        callback.checkpoint()
    warmup = ActorWarmup(sac["learning_starts"] + training["actor_warmup_steps"])
    remaining = sac["n_timesteps"] - model.num_timesteps
    if remaining > 0:
        steps_before = model.num_timesteps
        model.learn(remaining, callback=[warmup, callback], reset_num_timesteps=False,
                    progress_bar=not args.no_progress)
        rate = (model.num_timesteps - steps_before) / (time.time() - session_start)
        run["record"]["last_session_steps_per_s"] = round(rate, 1)
        if callback.last_evaluation != model.num_timesteps:
            callback.evaluate()
        callback.checkpoint()
    if args.export is not None:
        export_policy(args.run_dir / "best_model.zip", args.export)
    record = run["record"]
    print(f"run {args.run_dir}: {record.get('sac_interactions', 0)} SAC interactions in "
          f"{record['sac_wall_s']} s ({record.get('last_session_steps_per_s', '-')} /s this session), "
          f"{record['bc_interactions']} "
          f"behaviour-cloning labels in {record['bc_wall_s']} s; best model {args.run_dir / 'best_model.zip'}"
          + (f", exported to {args.export}" if args.export else ""), flush=True)

