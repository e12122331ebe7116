"""Train the RL dark-hole controller in named stages (``darkhole-train`` / ``scripts/train.py``).

1. :func:`resolve_run` — the run's configuration: ``run.yaml`` when resuming, else the
   configuration files plus the command's overrides, written to ``run.yaml``;
2. :func:`collect_labels` — optional simulator labels (``behaviour_cloning.episodes > 0``);
3. :func:`warm_start` — clone them into the actor;
4. :func:`train_sac` — SAC from the reward, with SB3's evaluation and checkpoint callbacks;
5. :func:`export` — the best model without optimizer state, with its training record.

A run folder holds ``run.yaml``, ``checkpoints/`` (:class:`~darkhole_ros.rl.training.RunCheckpoints`),
``best_model.zip`` and ``evaluations.npz`` (SB3 ``EvalCallback``), ``eval.csv`` and
``curve.png`` (noiseless contrast per held-out step) and SB3's ``progress.csv`` per session.
Rerunning the same command resumes from the newest checkpoint until ``n_timesteps`` SAC
interactions are done::

    OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/train.py --run-dir runs/sac \\
        > runs/sac.log 2>&1 &
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

from darkhole_ros.commandline import CONFIG_FILES_HELP, OneLineParser, check_seeds
from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import config_from_dict, load_config
from darkhole_ros.outputs import check_output_dir, check_output_file
from darkhole_ros.wfsc import load_wfsc_config, wfsc_config_from_dict

from .bc import behaviour_clone, collect_dataset, contrast_metric
from .config import (
    ACTION_BASES,
    FORMULATIONS,
    OBSERVATIONS,
    PROPOSALS,
    BehaviourCloningConfig,
    SacConfig,
    load_rl_config,
    load_sac_config,
    migrate_record,
    rl_config_from_dict,
    sac_config_from_dict,
)
from .env import DarkHoleEnv, make_vec_env
from .policy import attach_metadata
from .training import (
    ActorWarmup,
    ContrastEvalCallback,
    FineTuneSAC,
    RunCheckpoints,
    export_policy,
    latest_checkpoint,
    make_sac,
    save_checkpoint,
)

__all__ = ["collect_labels", "export", "read_run", "resolve_run", "train_main", "train_sac", "warm_start"]

_DESCRIPTION = "Train the RL dark-hole controller: SAC from the reward, optionally warm-started."


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line of ``darkhole-train``, every argument and output path checked (one line, status 2)."""
    parser = OneLineParser(prog="darkhole-train", description=_DESCRIPTION)
    parser.add_argument("--run-dir", type=Path, default=Path("runs/sac"))
    parser.add_argument("--bench-config", type=Path, nargs="+", help=CONFIG_FILES_HELP.format("bench"))
    parser.add_argument("--wfsc-config", type=Path, nargs="+", help=CONFIG_FILES_HELP.format("wfsc"))
    parser.add_argument("--rl-config", type=Path, help="default: the shipped config/rl.yaml")
    parser.add_argument("--sac-config", type=Path, help="default: the shipped config/sac.yaml")
    parser.add_argument("--formulation", choices=FORMULATIONS, help="override rl.formulation")
    parser.add_argument("--action-basis", choices=ACTION_BASES,
                        help="override rl.action_basis (field: with --formulation plain)")
    parser.add_argument("--observation", choices=OBSERVATIONS, help="override rl.observation")
    parser.add_argument("--snr", type=float, help="override rl.snr (photon noise of the episodes)")
    parser.add_argument("--proposal", choices=PROPOSALS, help="override rl.proposal (whose EFC increment)")
    parser.add_argument("--timesteps", type=int,
                        help="override n_timesteps (SAC interactions; may extend a resumed run)")
    parser.add_argument("--bc-episodes", type=int, help="override behaviour_cloning.episodes (0: none)")
    parser.add_argument("--eval-seeds", type=int, help="override training.eval_seeds")
    parser.add_argument("--eval-freq", type=int, help="override training.eval_freq and checkpoint_freq")
    parser.add_argument("--export", type=Path, metavar="ZIP",
                        help="after training, write the best model without optimizer state here")
    parser.add_argument("--seed", type=int, help="seed of the training episodes (default 0)")
    parser.add_argument("--force-config", action="store_true",
                        help="resume with the settings this command states where they differ from run.yaml "
                             "(recorded there); without it such a resume is refused")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        _check_args(args)
    except ValueError as error:
        parser.error(str(error))
    return args


def _check_args(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` naming the first bad argument or unwritable output."""
    for name, value in {"--eval-freq": args.eval_freq, "--eval-seeds": args.eval_seeds,
                        "--threads": args.threads}.items():
        if value is not None and value < 1:
            raise ValueError(f"{name}: must be >= 1, got {value}")
    for name, value in {"--timesteps": args.timesteps, "--bc-episodes": args.bc_episodes}.items():
        if value is not None and value < 0:
            raise ValueError(f"{name}: must be >= 0, got {value}")
    if args.seed is not None:
        check_seeds(args.seed, 1, "--seed")
    if args.export is not None and args.export.suffix != ".zip":
        raise ValueError(f"--export: {args.export} must end with .zip")
    check_output_dir(args.run_dir, "--run-dir")
    check_output_file(args.export, "--export", (".zip",))


def _overridden(sac: SacConfig, args: argparse.Namespace) -> SacConfig:
    """The SAC configuration with the command line's overrides, validated again."""
    data = sac.to_dict()
    if args.timesteps is not None:
        data["n_timesteps"] = args.timesteps
    if args.bc_episodes is not None:
        data["behaviour_cloning"]["episodes"] = args.bc_episodes
    if args.eval_seeds is not None:
        data["training"]["eval_seeds"] = args.eval_seeds
    if args.eval_freq is not None:
        data["training"]["eval_freq"] = data["training"]["checkpoint_freq"] = args.eval_freq
    return sac_config_from_dict(data)


# run.yaml section -> the arguments that state it
_SETTINGS = {"bench": ("bench_config",), "wfsc": ("wfsc_config",),
             "rl": ("rl_config", "formulation", "action_basis", "observation", "snr", "proposal"),
             "sac": ("sac_config", "bc_episodes", "eval_seeds", "eval_freq"), "seed": ("seed",)}


def _stated(args: argparse.Namespace, section: str) -> list[str]:
    return ["--" + name.replace("_", "-") for name in _SETTINGS[section] if getattr(args, name) is not None]


def _settings(args: argparse.Namespace, run: dict[str, Any] | None) -> dict[str, Any]:
    """The sections this command asks for: every one for a new run (``run`` is ``None``), else only
    those its arguments state, built on the run's own (``n_timesteps`` stays the run's)."""
    wanted = [section for section in _SETTINGS if run is None or _stated(args, section)]
    settings: dict[str, Any] = {}
    if "bench" in wanted:
        settings["bench"] = section_to_dict(load_config(args.bench_config))
    if "wfsc" in wanted:
        settings["wfsc"] = section_to_dict(load_wfsc_config(args.wfsc_config))
    if "rl" in wanted:
        rl = (load_rl_config(args.rl_config) if run is None or args.rl_config
              else rl_config_from_dict(run["rl"]))
        overrides = {"formulation": args.formulation, "action_basis": args.action_basis,
                     "observation": args.observation, "snr": args.snr, "proposal": args.proposal}
        settings["rl"] = section_to_dict(rl.replace(**{k: v for k, v in overrides.items() if v is not None}))
    if "sac" in wanted:
        sac = (load_sac_config(args.sac_config) if run is None or args.sac_config
               else sac_config_from_dict(run["sac"]))
        settings["sac"] = _overridden(sac, args).to_dict()
        if run is not None:
            settings["sac"]["n_timesteps"] = run["sac"]["n_timesteps"]
    if "seed" in wanted:
        settings["seed"] = 0 if args.seed is None else args.seed
    return settings


def _differences(old: Any, new: Any, name: str) -> Iterator[tuple[str, Any, Any]]:
    """``(dotted name, old, new)`` of every setting that differs, in file order."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in dict.fromkeys([*old, *new]):
            yield from _differences(old.get(key), new.get(key), f"{name}.{key}")
    elif not (old == new or (old != old and new != new)):  # NaN ("unset", rl.snr) equals NaN
        yield name, old, new


def _completed(run: dict[str, Any]) -> dict[str, Any]:
    """``run`` with each section read through its schema: a setting added since the run was
    recorded takes its default (the behaviour before it existed), so it is not a change."""
    run["bench"] = section_to_dict(config_from_dict(run["bench"]))
    run["wfsc"] = section_to_dict(wfsc_config_from_dict(run["wfsc"]))
    run["rl"] = section_to_dict(rl_config_from_dict(run["rl"]))
    run["sac"] = sac_config_from_dict(run["sac"]).to_dict()
    return run


def _resume_with(run: dict[str, Any], args: argparse.Namespace, path: Path) -> None:
    """Refuse a resume whose stated settings differ from ``run``; ``--force-config`` applies and
    records them."""
    settings = _settings(args, run)
    found = [(section, change) for section, value in settings.items()
             for change in _differences(run[section], value, section)]
    if not found:
        return
    if not args.force_config:
        section, (name, old, new) = found[0]
        raise ValueError(f"{'/'.join(_stated(args, section))}: {name} is {new!r} here but {old!r} in {path} "
                         "(a resume keeps the run's settings: give the run's, or add --force-config to "
                         "change them)")
    changes = [f"{name}: {old!r} -> {new!r}" for _, (name, old, new) in found]
    run.update(settings)
    run["record"].setdefault("config_changes", []).append(
        {"at_sac_interactions": run["record"]["sac_interactions"], "changes": changes})
    print(f"resume with changed settings (--force-config, recorded in {path}): {'; '.join(changes)}",
          flush=True)


def resolve_run(args: argparse.Namespace) -> dict[str, Any]:
    """The run's configuration: ``run.yaml`` when resuming, else the files plus overrides.

    A resume may extend ``n_timesteps`` (``--timesteps``); any other setting the command
    states must equal the run's, or ``--force-config`` applies it and records the change in
    ``run.yaml`` (``record.config_changes``). A run resumes only from a checkpoint: a
    ``run.yaml`` left by a run that failed before its first checkpoint is set aside with that
    run's other files (``abandoned-<time>/``), so the command's own settings apply. The
    ``run.yaml`` of a run recorded before issue 22 is read through :func:`read_run`: its
    episode length moves from ``rl.episode_steps`` to ``wfsc.steps``, so the resume keeps it,
    and the record is written back in the current schema.

    Raises
    ------
    ValueError
        On a configuration the cores refuse, or a resume with other settings.
    """
    path = args.run_dir / "run.yaml"
    if path.is_file() and latest_checkpoint(args.run_dir) is None:
        kept = _set_aside(args.run_dir)
        print(f"{path}: the run never checkpointed; starting afresh with this command's settings "
              f"(its files kept in {kept})", flush=True)
    elif path.is_file():
        run = _completed(read_run(args.run_dir))
        _resume_with(run, args, path)
        if args.timesteps is not None:  # extend (or shorten) a resumed run
            run["sac"]["n_timesteps"] = args.timesteps
        sac_config_from_dict(run["sac"])  # a hand-edited run.yaml is checked like sac.yaml
        _save_record(run, args.run_dir)
        return run
    run = {**_settings(args, None),
           "record": {"bc_interactions": 0, "bc_wall_s": 0.0, "sac_interactions": 0, "sac_wall_s": 0.0,
                      "machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                                 f"{os.cpu_count()} cores, torch threads {args.threads}"}}
    args.run_dir.mkdir(parents=True, exist_ok=True)
    _save_record(run, args.run_dir)
    return run


def read_run(run_dir: Path) -> dict[str, Any]:
    """A run folder's ``run.yaml``, in the current schema.

    Parameters
    ----------
    run_dir : Path
        A run folder (``darkhole-train --run-dir``).

    Returns
    -------
    dict
        The record's sections, as stored but for :func:`~darkhole_ros.rl.config.migrate_record`
        (a run recorded before issue 22: its ``rl.episode_steps`` is its ``wfsc.steps``).
    """
    return migrate_record(yaml.safe_load((Path(run_dir) / "run.yaml").read_text()))


def _set_aside(run_dir: Path) -> Path:
    """Move a run folder's contents into ``run_dir/abandoned-<time>/``: a fresh run must not
    restore another run's evaluations, and nothing recorded is deleted."""
    kept = run_dir / f"abandoned-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S-%f')}"
    entries = [entry for entry in run_dir.iterdir() if not entry.name.startswith("abandoned-")]
    kept.mkdir()
    for entry in entries:
        os.replace(entry, kept / entry.name)
    return kept


def collect_labels(env: DarkHoleEnv, config: BehaviourCloningConfig, seed: int,
                   progress: bool = False) -> dict[str, np.ndarray]:
    """Simulator labels of ``config.episodes`` episodes (:func:`darkhole_ros.rl.bc.collect_dataset`)."""
    return collect_dataset(env, config.episodes, seed=seed, progress=progress)


def warm_start(model: SAC, env: DarkHoleEnv, dataset: dict[str, np.ndarray],
               config: BehaviourCloningConfig, seed: int) -> dict[str, Any]:
    """Clone the labels into the actor.

    Returns
    -------
    dict
        ``bc_interactions`` (labels used) and ``bc_validation_losses`` for the run record.
    """
    metric = None if config.loss == "mse" else contrast_metric(env, dataset["actions"], config.excess_floor)
    losses = behaviour_clone(model, dataset, epochs=config.epochs, batch_size=config.batch_size,
                             learning_rate=config.learning_rate, metric=metric, seed=seed)
    print(f"behaviour cloning: {len(dataset['actions'])} labels, train loss {losses['train'][-1]:.4g}, "
          f"validation loss {losses['validation'][-1]:.4g}", flush=True)
    return {"bc_interactions": int(len(dataset["actions"])),
            "bc_validation_losses": [round(v, 6) for v in losses["validation"]]}


def _save_record(run: dict[str, Any], run_dir: Path) -> None:
    """Write ``run.yaml`` through a temporary file: an interrupt never leaves half a record."""
    temporary = run_dir / ".run.yaml.tmp"
    temporary.write_text(yaml.safe_dump(run))
    os.replace(temporary, run_dir / "run.yaml")


def train_sac(run: dict[str, Any], run_dir: Path, progress: bool = True,
              on_evaluation: Callable[[int, float], None] | None = None) -> SAC:
    """Build (and warm-start) a fresh run, or resume its newest checkpoint, and train SAC to
    ``n_timesteps`` interactions; evaluations and checkpoints as the module docstring says.

    ``on_evaluation(sac_interactions, wall_s)`` is called after each evaluation's ``eval.csv``
    row and record (the hyperparameter search reports there; an exception it raises ends the run).
    """
    bench, wfsc = config_from_dict(run["bench"]), wfsc_config_from_dict(run["wfsc"])
    rl, sac = rl_config_from_dict(run["rl"]), sac_config_from_dict(run["sac"])
    record, training = run["record"], sac.training
    env = make_vec_env(training.n_envs, bench, wfsc, rl, seed=run["seed"])
    resumed = latest_checkpoint(run_dir)
    if resumed is None:
        model = make_sac(env, sac, rl, seed=run["seed"])
        attach_metadata(model, bench, wfsc, rl, sac=sac.to_dict())
        if sac.behaviour_cloning.episodes > 0:
            start = time.time()
            label_env = DarkHoleEnv(bench, wfsc, rl)
            dataset = collect_labels(label_env, sac.behaviour_cloning, run["seed"], progress)
            record.update(warm_start(model, label_env, dataset, sac.behaviour_cloning, run["seed"]))
            record["bc_wall_s"] = round(time.time() - start, 1)
            _save_record(run, run_dir)
    else:
        checkpoint, buffer = resumed
        model = FineTuneSAC.load(checkpoint, env=env, device="cpu")
        model.apply_training(training)
        if buffer is not None:
            model.load_replay_buffer(buffer)
        print(f"resumed {checkpoint.name} ({'with' if buffer else 'without'} replay buffer)", flush=True)
    remaining = sac.sac["n_timesteps"] - model.num_timesteps
    if resumed is None or remaining > 0:  # a resume with nothing to do leaves no empty progress.csv
        # one folder per session, to the microsecond: two sessions within a second stay apart
        session = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        model.set_logger(configure(str(run_dir / "logs" / session), ["csv"]))

    def on_row(interactions: int, wall_s: float) -> None:  # an interrupted run keeps its record
        record["sac_interactions"], record["sac_wall_s"] = interactions, wall_s
        _save_record(run, run_dir)
        if on_evaluation is not None:
            on_evaluation(interactions, wall_s)

    evaluation = ContrastEvalCallback(DarkHoleEnv(bench, wfsc, rl), list(range(training.eval_seeds)),
                                      max(training.eval_freq // training.n_envs, 1), run_dir,
                                      interactions_offset=record["bc_interactions"],
                                      wall_offset=record["sac_wall_s"], on_row=on_row)
    checkpoints = RunCheckpoints(run_dir, max(training.checkpoint_freq // training.n_envs, 1),
                                 training.save_replay_buffer)
    if resumed is None:
        evaluation.init_callback(model)
        evaluation.evaluate()  # the starting point of the curve
    warmup = ActorWarmup(sac.sac.get("learning_starts", 100) + training.actor_warmup_steps)
    if remaining > 0:
        before, start = model.num_timesteps, time.time()
        model.learn(remaining, callback=[warmup, evaluation, checkpoints], reset_num_timesteps=False,
                    progress_bar=progress)
        done = int(model.num_timesteps)
        record["last_session_interactions_per_s"] = round((done - before) / (time.time() - start), 1)
        record["sac_interactions"], record["sac_wall_s"] = done, round(evaluation.wall_s(), 1)
        if done % training.checkpoint_freq:  # the final state, to resume from
            save_checkpoint(model, run_dir, training.save_replay_buffer)
        _save_record(run, run_dir)
    return model


def export(run: dict[str, Any], run_dir: Path, destination: Path) -> None:
    """Write the run's best model, without optimizer state, with its record, to ``destination``.

    The record adds ``best_model_sac_interactions``: when that model was evaluated (the run's
    ``sac_interactions`` counts the whole run).
    """
    bench, wfsc = config_from_dict(run["bench"]), wfsc_config_from_dict(run["wfsc"])
    rl = rl_config_from_dict(run["rl"])
    with np.load(run_dir / "evaluations.npz") as evaluations:
        means = np.mean(evaluations["results"], axis=1)
        best = int(evaluations["timesteps"][len(means) - 1 - int(np.argmax(means[::-1]))])  # ties: the later

    def with_record(model: SAC) -> None:
        record = {**run["record"], "best_model_sac_interactions": best}
        attach_metadata(model, bench, wfsc, rl, sac=run["sac"], training=record)

    export_policy(run_dir / "best_model.zip", destination, with_record)


def _warn_without_updates(run: dict[str, Any]) -> None:
    """One line when ``n_timesteps`` does not pass ``learning_starts``: SAC would make no update."""
    sac = sac_config_from_dict(run["sac"]).sac
    starts = sac.get("learning_starts", 100)  # SB3's default
    if sac["n_timesteps"] <= starts:
        print(f"train: warning: n_timesteps {sac['n_timesteps']} <= learning_starts {starts}: SAC collects "
              "random interactions and makes no update", file=sys.stderr, flush=True)


def train_main(argv: list[str] | None = None) -> int:
    """``darkhole-train`` / ``scripts/train.py``: resolve, train (or resume) and export a run.

    Returns 2 after one line on a configuration error, 130 on Ctrl-C (the run keeps its
    ``run.yaml`` and newest checkpoint: the same command resumes), 0 otherwise.
    """
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        run = resolve_run(args)
        _warn_without_updates(run)
        train_sac(run, args.run_dir, progress=not args.no_progress)
        if args.export is not None:
            export(run, args.run_dir, args.export)
    except ValueError as error:  # a configuration the cores or SB3 reject
        print(f"train: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"train: interrupted: {args.run_dir} keeps its run.yaml and newest checkpoint; the same "
              "command resumes", file=sys.stderr, flush=True)
        return 130
    record = run["record"]
    print(f"run {args.run_dir}: {record['sac_interactions']} SAC interactions in {record['sac_wall_s']} s "
          f"({record.get('last_session_interactions_per_s', '-')} /s this session), "
          f"{record['bc_interactions']} behaviour-cloning labels in {record['bc_wall_s']} s; best model "
          f"{args.run_dir / 'best_model.zip'}" + (f", exported to {args.export}" if args.export else ""),
          flush=True)
    return 0
