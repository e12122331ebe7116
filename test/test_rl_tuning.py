"""``darkhole-tune`` (darkhole_ros/rl/tuning.py): a tiny study, pruning, the best configuration
that ``train.py`` repeats, two workers on one storage, and one-line errors."""

from __future__ import annotations

import csv
import multiprocessing
import sys
from pathlib import Path

import optuna
import pytest
import yaml

from darkhole_ros.rl import training
from darkhole_ros.rl.config import load_sac_config
from darkhole_ros.rl.pipeline import train_main
from darkhole_ros.rl.tuning import (
    BEST_CONFIG,
    make_study,
    objective_value,
    parse_args,
    trial_config,
    tune,
    tune_main,
)

STUDY = "darkhole-sac"  # the default --study-name
SAMPLED_TOP = ("learning_rate", "batch_size", "gamma", "tau", "ent_coef", "train_freq")
SAMPLED_TRAINING = ("exploration_log_std", "actor_learning_rate_factor")


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """The shipped sac.yaml, its actor moving after 10 interactions: a trial of 20 trains it."""
    data = load_sac_config().to_dict()
    data.update(buffer_size=400, learning_starts=5)
    data["training"]["actor_warmup_steps"] = 5
    path = tmp_path_factory.mktemp("base") / "sac.yaml"
    path.write_text(yaml.safe_dump({"DarkHole-v0": data}))
    return path


@pytest.fixture(autouse=True)
def no_curve(monkeypatch):
    """No ``curve.png`` per evaluation (0.4-1.5 s a drawing here; test_rl_policy checks the curve)."""
    monkeypatch.setattr(training, "plot_curve", lambda csv_path, png_path: None)


def tiny(base: Path, out: Path, *extra: str) -> list[str]:
    return ["--sac-config", str(base), "--eval-seeds", "2", "--out", str(out), *extra]


def study_at(out: Path) -> optuna.Study:
    return optuna.load_study(study_name=STUDY, storage=f"sqlite:///{out / 'study.db'}")


def eval_rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "eval.csv").open() as handle:
        return list(csv.DictReader(handle))


def test_a_tiny_study_reports_each_evaluation_and_writes_a_best_config_train_repeats(tmp_path, base, capsys):
    out = tmp_path / "tune"
    # 2 startup trials: the median pruner, which needs 2 complete ones, lets both finish
    assert tune_main(tiny(base, out, "--trials", "2", "--timesteps", "20", "--eval-freq", "10",
                          "--startup-trials", "2")) == 0
    study = study_at(out)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 2
    for trial in study.trials:  # a report per evaluation (none for the untrained actor); the last: the value
        trial_dir = out / "trials" / f"trial_{trial.number:04d}"
        assert sorted(trial.intermediate_values) == [10, 20]
        assert trial.value == trial.intermediate_values[20] == objective_value(trial_dir / "eval.csv")
    best = study.best_trial
    config = load_sac_config(out / BEST_CONFIG)  # complete: every key of the shipped sac.yaml
    for key in SAMPLED_TOP:  # YAML writes floats by repr: they read back exactly
        assert config.sac[key] == best.params[key], key
    for key in SAMPLED_TRAINING:
        assert getattr(config.training, key) == best.params[key], key
    assert config.sac["gradient_steps"] == (best.params["train_freq"] * best.params["updates_per_interaction"]
                                            * config.training.n_envs)
    reference = load_sac_config(base)
    assert config.sac["policy_kwargs"] == reference.sac["policy_kwargs"]
    assert config.sac["n_timesteps"] == 20 and config.training.eval_seeds == 2
    # train.py with that file alone repeats the best trial: the same code on the same seeds, bit for bit
    repeat = tmp_path / "repeat"
    assert train_main(["--run-dir", str(repeat), "--sac-config", str(out / BEST_CONFIG), "--no-progress"]) \
        == 0
    trial_rows = eval_rows(out / "trials" / f"trial_{best.number:04d}")
    repeated = eval_rows(repeat)
    assert len(trial_rows) == 3 and repeated == [{**row, "wall_s": again["wall_s"]}
                                                  for row, again in zip(trial_rows, repeated, strict=True)]
    other = eval_rows(out / "trials" / f"trial_{1 - best.number:04d}")  # the rows tell the trials apart
    assert {**other[-1], "wall_s": ""} != {**trial_rows[-1], "wall_s": ""}
    capsys.readouterr()
    # a worker with other settings does not join the study
    assert tune_main(tiny(base, out, "--trials", "1", "--timesteps", "20", "--eval-freq", "10",
                          "--startup-trials", "2", "--eval-seeds", "3")) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1
    assert "started with other settings: settings.sac.training.eval_seeds (2 in the study, 3 here)" in error


def test_a_pruned_trial_stops_training_at_its_report(tmp_path, base):
    out = tmp_path / "tune"
    args = parse_args(tiny(base, out, "--trials", "1", "--timesteps", "20", "--eval-freq", "10"))
    study = tune(args, pruner=optuna.pruners.ThresholdPruner(upper=-1000.0))  # any contrast is above 1e-1000
    [trial] = study.trials
    assert trial.state == optuna.trial.TrialState.PRUNED and list(trial.intermediate_values) == [10]
    assert [row["sac_interactions"] for row in eval_rows(out / "trials" / "trial_0000")] == ["0", "10"]
    assert not (out / BEST_CONFIG).exists()


def test_a_study_in_the_field_basis_trains_its_trials_there_and_refuses_it_for_residual(tmp_path, base,
                                                                                      capsys):
    out = tmp_path / "tune"
    args = parse_args(tiny(base, out, "--trials", "1", "--timesteps", "20", "--eval-freq", "10",
                           "--formulation", "plain", "--action-basis", "field"))
    tune(args, pruner=optuna.pruners.ThresholdPruner(upper=-1000.0))  # pruned at its first report
    record = yaml.safe_load((out / "trials" / "trial_0000" / "run.yaml").read_text())
    assert (record["rl"]["formulation"], record["rl"]["action_basis"]) == ("plain", "field")
    assert tune_main(tiny(base, tmp_path / "other", "--action-basis", "field")) == 2  # rl.yaml: residual
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "rl.action_basis: field needs formulation plain" in error


def test_the_median_pruner_waits_for_a_third_of_the_trial_then_prunes_below_the_median():
    study = make_study(optuna.storages.InMemoryStorage(), "median", {}, startup_trials=1, timesteps=90)
    first = study.ask()
    for step in (20, 30, 60):
        first.report(-8.0, step)
    study.tell(first, -8.0)
    worse = study.ask()
    worse.report(-5.0, 20)
    assert not worse.should_prune()  # 20 < 90 // 3
    worse.report(-5.0, 30)
    assert worse.should_prune()
    better = study.ask()
    better.report(-9.0, 30)
    assert not better.should_prune()


def test_a_study_recorded_before_issue_22_is_joined_with_its_episode_length_in_wfsc_steps():
    storage, settings = optuna.storages.InMemoryStorage(), {"wfsc": {"steps": 5}, "rl": {"kappa": 2.0}}
    make_study(storage, "old", {"wfsc": {"steps": 5}, "rl": {"episode_steps": 5, "kappa": 2.0}}, 1, 90)
    make_study(storage, "old", settings, 1, 90)  # the same settings: joined
    make_study(storage, "rung", {"wfsc": {"steps": 5}, "rl": {"episode_steps": 1, "kappa": 2.0}}, 1, 90)
    with pytest.raises(ValueError, match=r"settings.wfsc.steps \(1 in the study, 5 here\)"):
        make_study(storage, "rung", settings, 1, 90)


def test_two_workers_on_one_sqlite_storage_share_the_study(tmp_path, base):
    out = tmp_path / "tune"
    argv = tiny(base, out, "--trials", "2", "--timesteps", "20", "--eval-freq", "20", "--startup-trials", "1")
    # forked: the workers start with this process's imports, each opens its own connection to study.db
    workers = [multiprocessing.get_context("fork").Process(
        target=lambda seed=seed: sys.exit(tune_main([*argv, "--sampler-seed", str(seed)])))
        for seed in (1, 2)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=120)
        assert worker.exitcode == 0
    study = study_at(out)
    assert sorted(t.number for t in study.trials) == [0, 1, 2, 3]
    assert all(t.state.is_finished() and t.state != optuna.trial.TrialState.FAIL for t in study.trials)
    assert sorted(p.name for p in (out / "trials").iterdir()) == [f"trial_{n:04d}" for n in range(4)]


@pytest.mark.parametrize("arguments, message", [
    (["--trials", "0"], "--trials: must be >= 1, got 0"),
    (["--timesteps", "30", "--eval-freq", "20"], "--timesteps: must be a multiple of --eval-freq 20"),
    (["--startup-trials", "-1"], "--startup-trials: must be >= 0"),
    (["--study-name", "a b"], "--study-name: letters, digits"),
    (["--storage", "mysql://host/db"], "--storage: must start with one of sqlite:///, postgresql://"),
])
def test_bad_arguments_are_one_line_before_any_work(tmp_path, capsys, arguments, message):
    with pytest.raises(SystemExit) as exit_info:
        tune_main(["--out", str(tmp_path / "tune"), *arguments])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and message in error
    assert not (tmp_path / "tune").exists()


@pytest.mark.parametrize("arguments, message", [
    (["--timesteps", "10", "--eval-freq", "10"], "--timesteps: the actor first moves after learning_starts + "
                                                 "actor_warmup_steps = 10 interactions"),
    (["--storage", "postgresql://nobody:secret@127.0.0.1:1/none"],
     "--storage: cannot open postgresql://nobody:***@127.0.0.1:1/none: "),
])
def test_a_bad_configuration_or_storage_is_one_line(tmp_path, base, capsys, arguments, message):
    assert tune_main(tiny(base, tmp_path / "tune", *arguments)) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and message in error and "secret" not in error


def test_a_trial_on_several_envs_keeps_its_updates_per_interaction():
    base = load_sac_config(Path(__file__).parents[1] / "config" / "sac_plain.yaml")
    params = {"learning_rate": 1e-3, "batch_size": 128, "gamma": 0.0, "tau": 0.005, "ent_coef": 1e-3,
              "train_freq": 5, "updates_per_interaction": 2, "exploration_log_std": -3.0,
              "actor_learning_rate_factor": 1.0}
    # SB3 makes gradient_steps updates per train_freq steps of all the envs: 5 x 4 interactions
    assert base.training.n_envs == 4 and trial_config(base, params).sac["gradient_steps"] == 5 * 2 * 4
