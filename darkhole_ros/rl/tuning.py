"""Hyperparameter search of the SAC controller, the rl-baselines3-zoo way (``darkhole-tune``).

Optuna's TPE sampler proposes a configuration (:func:`sample_params`, placed into the base
``sac.yaml``-style file by :func:`trial_config`); the trial is a ``darkhole-train`` run of
``--timesteps`` interactions on that file (:mod:`darkhole_ros.rl.pipeline`, its own folder
``<out>/trials/trial_<number>``), and after every held-out evaluation it reports the
objective — ``log10`` of the median final-step dark-hole contrast over the held-out seeds
(lower is better) — at its interaction count; the median pruner stops a trial whose value is
worse than the median of the earlier trials' at the same count (after ``--startup-trials``
complete trials and the first third of the interactions). A finished trial's objective is
its last evaluation, at ``--timesteps``.

The study lives in an SQL storage, by default ``sqlite:///<out>/study.db``; several workers
(one per machine) join one study through a shared database (``--storage
postgresql://user:password@host/database``), each running ``--trials`` trials, numbered
uniquely by the storage. The study records its settings (base configuration, bench, wfsc,
RL configuration, seed): a worker with others is refused. Every worker, when done, writes
the study's best trial as ``<out>/sac_best.yaml``, a complete ``config/sac.yaml``-layout file
with which ``scripts/train.py --sac-config`` alone repeats that trial (the command is in its
header).

The sampled space (every other key is the base file's; ``training.`` keys in that section):

========================================  =========================  ================================
key                                       values                     why
========================================  =========================  ================================
``learning_rate``                         log-uniform [1e-4, 3e-3]   issue 19: the critic's rate
                                                                     limits rung (a); 1e-3 helped
``batch_size``                            64, 128, 256, 512          the critic's gradient noise
``gamma``                                 0, 0.5, 0.8, 0.95          decided most of the five-step
                                                                     task (0.95: 2.5e-5, 0: 6.4e-8);
                                                                     the zoo's 0.9..0.9999 is for
                                                                     long episodes, here 5 steps
``tau``                                   0.005, 0.01, 0.02, 0.05    target-critic speed (moot at
                                                                     gamma 0: no bootstrap)
``ent_coef``                              log-uniform [1e-5, 1e-2]   fixed: the automatic target
                                                                     (-62) widens the noise
``training.exploration_log_std``          uniform [-5, -2]           initial width 0.007..0.14
                                                                     action units: the ladder's
                                                                     suspect for rung (b)
``training.actor_learning_rate_factor``   log-uniform [0.03, 1]      actor rate / critic rate
``train_freq``                            1, 5 (one episode)         updates each step or in bursts
``updates_per_interaction``               1, 2, 4                    ``gradient_steps`` = this x
                                                                     ``train_freq`` x ``n_envs``:
                                                                     the ladder's "updates per
                                                                     interaction"
========================================  =========================  ================================

Not sampled: the critic form and size (``policy``, ``net_arch``: structural choices the
learning ladder compares), ``learning_starts`` and ``actor_warmup_steps`` (they move the
budget of a short trial more than the learning), ``final_learning_rate_factor`` (a decay
tuned over a short trial would not transfer to a long run; each trial decays over its own
length as its base file says),
``buffer_size`` (a trial keeps every interaction when the base's holds ``--timesteps``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import sys
import time
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import optuna
import sqlalchemy.exc
import torch
import yaml
from sqlalchemy.engine import make_url

from darkhole_ros.commandline import CONFIG_FILES_HELP, OneLineParser, check_seeds
from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import load_config
from darkhole_ros.outputs import check_output_dir
from darkhole_ros.wfsc import load_wfsc_config

from . import pipeline
from .config import (
    ACTION_BASES,
    ENV_ID,
    FORMULATIONS,
    SacConfig,
    load_rl_config,
    load_sac_config,
    migrate_record,
    sac_config_from_dict,
)

__all__ = ["BEST_CONFIG", "make_study", "objective_value", "parse_args", "sample_params", "trial_config",
           "tune", "tune_main"]

BEST_CONFIG = "sac_best.yaml"
"""The file, in ``--out``, that holds the study's best trial."""

_STORAGE_SCHEMES = ("sqlite:///", "postgresql://", "postgresql+psycopg://")  # psycopg 3
_STUDY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_HEARTBEAT_S = 60  # a trial whose worker stopped beating for 2 heartbeats is marked failed
_OPEN_ATTEMPTS = 5


def sample_params(trial: optuna.Trial) -> dict[str, Any]:
    """Draw one point of the search space (the module docstring's table) from ``trial``.

    Returns
    -------
    dict
        The sampled values by their Optuna names (``trial.params``).
    """
    trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True)
    trial.suggest_categorical("batch_size", [64, 128, 256, 512])
    trial.suggest_categorical("gamma", [0.0, 0.5, 0.8, 0.95])
    trial.suggest_categorical("tau", [0.005, 0.01, 0.02, 0.05])
    trial.suggest_float("ent_coef", 1e-5, 1e-2, log=True)
    trial.suggest_float("exploration_log_std", -5.0, -2.0)
    trial.suggest_float("actor_learning_rate_factor", 0.03, 1.0, log=True)
    trial.suggest_categorical("train_freq", [1, 5])
    trial.suggest_categorical("updates_per_interaction", [1, 2, 4])
    return dict(trial.params)


def trial_config(base: SacConfig, params: Mapping[str, Any]) -> SacConfig:
    """The base configuration with a point of the search space in place, validated.

    Parameters
    ----------
    base : SacConfig
        Every key that is not sampled.
    params : mapping
        :func:`sample_params`'s values; ``gradient_steps`` becomes
        ``train_freq * updates_per_interaction * training.n_envs``.

    Returns
    -------
    SacConfig
    """
    data = base.to_dict()
    for key in ("learning_rate", "batch_size", "gamma", "tau", "ent_coef", "train_freq"):
        data[key] = params[key]
    # SB3 counts updates per collection: train_freq steps of all the envs
    data["gradient_steps"] = params["train_freq"] * params["updates_per_interaction"] * base.training.n_envs
    for key in ("exploration_log_std", "actor_learning_rate_factor"):
        data["training"][key] = params[key]
    return sac_config_from_dict(data)


def objective_value(eval_csv: Path) -> float:
    """``log10`` of the median final-step contrast of the last row of a run's ``eval.csv``."""
    with eval_csv.open() as handle:
        row = list(csv.DictReader(handle))[-1]
    final = [key for key in row if key.startswith("median_c")][-1]
    return math.log10(float(row[final]))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line of ``darkhole-tune``, every argument checked (one line, status 2)."""
    parser = OneLineParser(prog="darkhole-tune", description="Search SAC hyperparameters with Optuna (TPE "
                           "sampler, median pruner on the held-out contrast); write the best as a sac.yaml.")
    parser.add_argument("--sac-config", type=Path, help="the base: every key not sampled (default: the "
                        "shipped config/sac.yaml)")
    parser.add_argument("--bench-config", type=Path, nargs="+", help=CONFIG_FILES_HELP.format("bench"))
    parser.add_argument("--wfsc-config", type=Path, nargs="+", help=CONFIG_FILES_HELP.format("wfsc"))
    parser.add_argument("--rl-config", type=Path, help="default: the shipped config/rl.yaml")
    parser.add_argument("--formulation", choices=FORMULATIONS, help="override rl.formulation")
    parser.add_argument("--action-basis", choices=ACTION_BASES,
                        help="override rl.action_basis (field: with --formulation plain)")
    parser.add_argument("--trials", type=int, default=20, help="trials this worker runs (default 20)")
    parser.add_argument("--timesteps", type=int, default=20000, help="SAC interactions per trial (default "
                        "20000; a multiple of --eval-freq)")
    parser.add_argument("--eval-freq", type=int, default=5000,
                        help="interactions between the evaluations a trial reports (default 5000)")
    parser.add_argument("--eval-seeds", type=int, default=10, help="held-out seeds 0..N-1 (default 10)")
    parser.add_argument("--startup-trials", type=int, default=5, help="trials the TPE sampler draws at "
                        "random and the pruner lets finish before it compares (default 5)")
    parser.add_argument("--study-name", default="darkhole-sac")
    parser.add_argument("--storage", help="SQLAlchemy URL: sqlite:///FILE or "
                        "postgresql://USER:PASSWORD@HOST/DB (default: sqlite:///OUT/study.db)")
    parser.add_argument("--out", type=Path, default=Path("runs/tune"),
                        help=f"trial folders and {BEST_CONFIG} (default runs/tune)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every trial's training (default 0)")
    parser.add_argument("--sampler-seed", type=int,
                        help="seed of the TPE sampler (default: random; give each worker its own)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    try:
        _check_args(args)
    except ValueError as error:
        parser.error(str(error))
    return args


def _check_args(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` naming the first bad argument."""
    for name in ("trials", "timesteps", "eval_freq", "eval_seeds", "threads"):
        value = getattr(args, name)
        if value < 1:
            raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {value}")
    if args.timesteps % args.eval_freq:
        raise ValueError(f"--timesteps: must be a multiple of --eval-freq {args.eval_freq} (a trial's value "
                         f"is its evaluation at the end), got {args.timesteps}")
    if args.startup_trials < 0:
        raise ValueError(f"--startup-trials: must be >= 0, got {args.startup_trials}")
    if not _STUDY_NAME.fullmatch(args.study_name):
        raise ValueError(f"--study-name: letters, digits, '_', '.' and '-' only, got {args.study_name!r}")
    if args.storage is not None and not args.storage.startswith(_STORAGE_SCHEMES):
        raise ValueError(f"--storage: must start with one of {', '.join(_STORAGE_SCHEMES)}, "
                         f"got {args.storage!r}")
    check_seeds(args.seed, 1, "--seed")
    if args.sampler_seed is not None:
        check_seeds(args.sampler_seed, 1, "--sampler-seed")
    check_output_dir(args.out, "--out")


def _base_config(args: argparse.Namespace) -> SacConfig:
    """The base file with the trial length and evaluations of the command (no replay buffer in
    the checkpoints: a trial is never resumed)."""
    data = load_sac_config(args.sac_config).to_dict()
    data["n_timesteps"] = args.timesteps
    data["training"].update(eval_freq=args.eval_freq, checkpoint_freq=args.eval_freq,
                            eval_seeds=args.eval_seeds, save_replay_buffer=False)
    base = sac_config_from_dict(data)
    moves = base.sac.get("learning_starts", 100) + base.training.actor_warmup_steps  # SB3's default start
    if args.timesteps <= moves:
        raise ValueError(f"--timesteps: the actor first moves after learning_starts + actor_warmup_steps = "
                         f"{moves} interactions of the base configuration, got {args.timesteps}")
    return base


def _settings(args: argparse.Namespace, base: SacConfig) -> dict[str, Any]:
    """What every trial of the study shares, as JSON (the study records it)."""
    rl = load_rl_config(args.rl_config)
    overrides = {"formulation": args.formulation, "action_basis": args.action_basis}
    rl = rl.replace(**{key: value for key, value in overrides.items() if value is not None})  # validated
    settings = {"sac": base.to_dict(), "bench": section_to_dict(load_config(args.bench_config)),
                "wfsc": section_to_dict(load_wfsc_config(args.wfsc_config)), "rl": section_to_dict(rl),
                "seed": args.seed}
    return json.loads(json.dumps(settings))  # tuples as lists, as the storage returns them


def _differences(old: Any, new: Any, name: str) -> Iterator[str]:
    """Dotted names of the settings that differ (NaN, "unset", equals NaN)."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in dict.fromkeys([*old, *new]):
            yield from _differences(old.get(key), new.get(key), f"{name}.{key}")
    elif not (old == new or (old != old and new != new)):
        yield f"{name} ({old!r} in the study, {new!r} here)"


def _storage(url: str) -> optuna.storages.RDBStorage:
    """Open (creating if needed) an SQL storage; ``ValueError`` in one line when it cannot.

    Two workers started together both create the tables; the one that loses the race (a table
    that "already exists", or an integrity error on a name or on Optuna's schema version) opens
    the tables the other made.
    """
    engine_kwargs = {"connect_args": {"timeout": 60}} if url.startswith("sqlite:") else {}  # wait on locks
    attempts = 0
    while True:
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs,
                                              heartbeat_interval=_HEARTBEAT_S)
        except (sqlalchemy.exc.SQLAlchemyError, ImportError) as error:
            reason = str(getattr(error, "orig", None) or error).strip().splitlines()[0]
            lost_race = isinstance(error, sqlalchemy.exc.IntegrityError) or "already exists" in reason
            attempts += 1
            if not lost_race or attempts == _OPEN_ATTEMPTS:
                raise ValueError(f"--storage: cannot open {_shown(url)}: {reason}") from None
            time.sleep(0.5)


def _shown(url: str) -> str:
    return make_url(url).render_as_string(hide_password=True)


def make_study(storage: str | optuna.storages.BaseStorage, study_name: str, settings: dict[str, Any],
               startup_trials: int, timesteps: int, sampler_seed: int | None = None,
               pruner: optuna.pruners.BasePruner | None = None) -> optuna.Study:
    """Create or join the study (minimising the objective), checking that it has these settings.

    Parameters
    ----------
    storage : str or optuna.storages.BaseStorage
    study_name : str
    settings : dict
        What the study's trials share (:func:`tune` builds it); recorded by the first worker.
        Settings recorded before issue 22 are compared through
        :func:`~darkhole_ros.rl.config.migrate_record` (their ``rl.episode_steps`` is their
        ``wfsc.steps``).
    startup_trials : int
        Random trials of the TPE sampler, and complete trials before the median pruner prunes.
    timesteps : int
        Interactions per trial: the median pruner waits for the first third.
    sampler_seed : int, optional
    pruner : optuna.pruners.BasePruner, optional
        Default: ``MedianPruner(startup_trials, timesteps // 3)``.

    Raises
    ------
    ValueError
        If the study exists with other settings.
    """
    sampler = optuna.samplers.TPESampler(n_startup_trials=startup_trials, multivariate=True,
                                         constant_liar=True, seed=sampler_seed)
    if pruner is None:
        pruner = optuna.pruners.MedianPruner(n_startup_trials=startup_trials, n_warmup_steps=timesteps // 3)
    study = optuna.create_study(storage=storage, sampler=sampler, pruner=pruner, study_name=study_name,
                                direction="minimize", load_if_exists=True)
    recorded = study.user_attrs.get("settings")
    if recorded is None:
        study.set_user_attr("settings", settings)
    else:
        different = next(_differences(migrate_record(recorded), settings, "settings"), None)
        if different is not None:
            raise ValueError(f"--study-name {study_name}: the study was started with other settings: "
                             f"{different} (join it with the same configuration files and options, or name "
                             "a new study)")
    return study


class _Objective:
    """One trial: sample, write the trial's ``sac.yaml``, train it as ``darkhole-train`` does,
    reporting the objective at each evaluation."""

    def __init__(self, args: argparse.Namespace, base: SacConfig) -> None:
        self.args, self.base = args, base

    def train_args(self, run_dir: Path, sac_config: Path) -> list[str]:
        """``darkhole-train``'s command line for a run of ``sac_config`` with the study's settings."""
        args = self.args
        argv = ["--run-dir", str(run_dir), "--sac-config", str(sac_config), "--seed", str(args.seed)]
        for option, value in (("--bench-config", args.bench_config), ("--wfsc-config", args.wfsc_config)):
            if value is not None:
                argv += [option, *map(str, value)]
        for option, value in (("--rl-config", args.rl_config), ("--formulation", args.formulation),
                              ("--action-basis", args.action_basis)):
            if value is not None:
                argv += [option, str(value)]
        return argv

    def __call__(self, trial: optuna.Trial) -> float:
        config = trial_config(self.base, sample_params(trial))
        run_dir = self.args.out / "trials" / f"trial_{trial.number:04d}"
        if run_dir.exists():
            raise ValueError(f"{run_dir} exists (another study's trial?): give a new --out for a new storage")
        run_dir.mkdir(parents=True)
        (run_dir / "sac.yaml").write_text(yaml.safe_dump({ENV_ID: config.to_dict()}, sort_keys=False))
        train_args = pipeline.parse_args(self.train_args(run_dir, run_dir / "sac.yaml")
                                         + ["--threads", str(self.args.threads), "--no-progress"])
        run = pipeline.resolve_run(train_args)

        def report(interactions: int, wall_s: float) -> None:
            if interactions == 0:  # the untrained actor: the same for every trial
                return
            value = objective_value(run_dir / "eval.csv")
            trial.report(value, interactions)
            trial.set_user_attr("wall_s", wall_s)
            if trial.should_prune():
                raise optuna.TrialPruned(f"log10 contrast {value:.3f} at {interactions} interactions")

        pipeline.train_sac(run, run_dir, progress=False, on_evaluation=report)
        return objective_value(run_dir / "eval.csv")


def _write_best(study: optuna.Study, objective: _Objective, path: Path) -> optuna.trial.FrozenTrial | None:
    """Write the best complete trial's configuration to ``path`` (through a temporary file);
    ``None`` when the study has no complete trial."""
    try:
        best = study.best_trial
    except ValueError:  # no complete trial
        return None
    finished = [t for t in study.trials if t.state.is_finished()]
    sampled = [f"{key} {value:.4g}" if isinstance(value, float) else f"{key} {value}"
               for key, value in best.params.items()]
    command = " ".join(["scripts/train.py",
                        *objective.train_args(Path(f"runs/{study.study_name}-best"), path)])
    config = trial_config(objective.base, best.params)  # every worker's base is the study's (make_study)
    header = (f"# The best trial of the hyperparameter search {study.study_name!r} (darkhole-tune,\n"
              f"# darkhole_ros/rl/tuning.py): trial {best.number} of {len(finished)} finished, held-out\n"
              f"# median final contrast 10**{best.value:.3f} after {config.sac['n_timesteps']} interactions\n"
              f"# ({config.training.eval_seeds} seeds). Sampled:\n"
              + "".join(f"#   {', '.join(sampled[i:i + 3])}\n" for i in range(0, len(sampled), 3))
              + f"# Same layout as config/sac.yaml. Repeat the trial:\n#   {command}\n")
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(header + yaml.safe_dump({ENV_ID: config.to_dict()}, sort_keys=False))
    os.replace(temporary, path)
    return best


def tune(args: argparse.Namespace, pruner: optuna.pruners.BasePruner | None = None) -> optuna.Study:
    """Run this worker's ``args.trials`` trials of the study and write its best configuration.

    Parameters
    ----------
    args : argparse.Namespace
        ``darkhole-tune``'s parsed command line.
    pruner : optuna.pruners.BasePruner, optional
        Instead of the median pruner.

    Returns
    -------
    optuna.Study

    Raises
    ------
    ValueError
        On a configuration the cores refuse, a storage that cannot be opened, or a study with
        other settings.
    """
    torch.set_num_threads(args.threads)
    base = _base_config(args)
    args.out.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # multivariate TPE and heartbeats are "experimental"
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        storage = _storage(args.storage or f"sqlite:///{args.out / 'study.db'}")
        study = make_study(storage, args.study_name, _settings(args, base), args.startup_trials,
                           args.timesteps, args.sampler_seed, pruner)
        objective = _Objective(args, base)
        study.optimize(objective, n_trials=args.trials)
    best = _write_best(study, objective, args.out / BEST_CONFIG)
    states = [t.state.name.lower() for t in study.trials]
    counts = ", ".join(f"{states.count(s)} {s}" for s in dict.fromkeys(states))
    summary = (f"best trial {best.number}: log10 contrast {best.value:.3f}, written to "
               f"{args.out / BEST_CONFIG}" if best is not None
               else "no complete trial yet: no configuration written")
    print(f"study {args.study_name}: {len(states)} trials ({counts}); {summary}", flush=True)
    return study


def tune_main(argv: list[str] | None = None) -> int:
    """``darkhole-tune`` / ``scripts/tune.py``.

    Returns 2 after one line on a bad argument or configuration, 130 on Ctrl-C (the study
    keeps its finished trials: the same command adds more), 0 otherwise.
    """
    args = parse_args(argv)
    try:
        tune(args)
    except ValueError as error:
        print(f"tune: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tune: interrupted: the study {args.study_name} keeps its finished trials; the same command "
              "runs more", file=sys.stderr, flush=True)
        return 130
    return 0
