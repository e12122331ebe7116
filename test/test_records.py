"""Issue 18, sections 3, 4 and 6: records that say what ran (merged parameter files, a truth
that is not the model, resumed settings), seeds and outputs checked before any work, and
Ctrl-C that keeps the finished work. Every check goes through the real commands."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import ROOT, assert_as_in_process, domain
from stable_baselines3.common.logger import configure

from darkhole_ros.environment import prepare_dds
from darkhole_ros.experiments.cli import evaluate_main
from darkhole_ros.optics import load_config
from darkhole_ros.rl.config import load_rl_config, load_sac_config
from darkhole_ros.rl.env import DarkHoleEnv
from darkhole_ros.rl.pipeline import train_main
from darkhole_ros.rl.training import ContrastEvalCallback, latest_checkpoint, make_sac, save_checkpoint
from darkhole_ros.wfsc import load_wfsc_config

BENCH, WFSC = ROOT / "config" / "bench.yaml", ROOT / "config" / "wfsc.yaml"
GAIN = "/**:\n  ros__parameters:\n    bench:\n      truth:\n        gain_rms: 0.1\n"


def default_sigint() -> None:
    """In the child: SIGINT as an interactive shell leaves it (a shell running the suite in the
    background starts it ignored, and Python then never raises KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def command(script: str, *arguments: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``scripts/<script> arguments`` run to its end."""
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *arguments], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


def one_line_error(process: subprocess.CompletedProcess, message: str) -> None:
    assert process.returncode == 2, process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in process.stderr, process.stderr


@pytest.fixture
def gain_file(tmp_path) -> Path:
    path = tmp_path / "gain01.yaml"
    path.write_text(GAIN)
    return path


def tiny_sac(tmp_path: Path, **changes) -> Path:
    data = load_sac_config().to_dict()
    data.update({"buffer_size": 400, "learning_starts": 60, "batch_size": 32, "n_timesteps": 30, **changes})
    data["behaviour_cloning"]["episodes"] = 0
    data["training"].update(eval_freq=30, checkpoint_freq=30, eval_seeds=1, actor_warmup_steps=0)
    path = tmp_path / "sac.yaml"
    path.write_text(yaml.safe_dump({"DarkHole-v0": data}))
    return path


# --- configuration files: merged as ROS merges them, complete, truncation refused ---

@pytest.mark.parametrize("lines_kept", [-1, -3, -20, 20, 12])
def test_a_configuration_cut_at_a_line_boundary_is_refused_naming_what_it_lost(tmp_path, lines_kept):
    lines = BENCH.read_text().splitlines(keepends=True)
    (tmp_path / "cut.yaml").write_text("".join(lines[:lines_kept]))
    lost = next(line.split(":")[0].strip() for line in lines[lines_kept:] if not line.strip().startswith("#"))
    process = command("evaluate.py", "--bench-config", str(tmp_path / "cut.yaml"),
                      "--episodes", "1", "--out", str(tmp_path / "r.json"), "--no-progress")
    one_line_error(process, f".{lost}' (cut short?)")
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("lines_kept", [-1, -8, 20])
def test_a_sac_configuration_cut_at_a_line_boundary_is_refused_before_training(tmp_path, lines_kept):
    lines = (ROOT / "config" / "sac.yaml").read_text().splitlines(keepends=True)
    (tmp_path / "cut.yaml").write_text("".join(lines[:lines_kept]))
    lost = {line.split(":")[0].strip() for line in lines[lines_kept:] if not line.strip().startswith("#")}
    process = command("train.py", "--sac-config", str(tmp_path / "cut.yaml"), "--run-dir",
                      str(tmp_path / "run"), "--no-progress")
    one_line_error(process, "' (cut short?)")
    named = process.stderr.split(" no '")[1].split("'")[0].rsplit(".", 1)[-1]
    assert named in lost, (named, lost)  # a key the cut removed
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_a_partial_override_after_a_complete_file_is_merged_and_named_in_every_output(tmp_path, gain_file,
                                                                                       capsys):
    out = tmp_path / "r.json"
    assert evaluate_main(["--bench-config", str(BENCH), str(gain_file), "--episodes", "2", "--steps", "1",
                          "--out", str(out), "--no-progress"]) == 0
    result = json.loads(out.read_text())
    assert result["bench_config"]["truth"]["gain_rms"] == 0.1
    assert result["label"] == "PWP+EFC, SNR inf, truth: gain_rms 0.1"
    assert "PWP+EFC, SNR inf, truth: gain_rms 0.1: dark-hole contrast" in capsys.readouterr().out
    assert out.stat().st_mode & 0o777 == 0o644
    # a label given by hand still gets its truth in the table
    labelled = tmp_path / "labelled.json"
    assert evaluate_main(["--bench-config", str(BENCH), str(gain_file), "--episodes", "1", "--steps", "1",
                          "--label", "PWP+EFC", "--out", str(labelled), "--no-progress"]) == 0
    assert evaluate_main(["--compare", str(labelled), "--table", str(tmp_path / "t.md")]) == 0
    assert "| PWP+EFC, truth: gain_rms 0.1 | fqpm | inf | median |" in (tmp_path / "t.md").read_text()


def test_the_robustness_table_says_when_level_0_is_not_the_model(tmp_path, gain_file):
    table = tmp_path / "drift.md"
    process = command("robustness.py", "--perturbation", "drift", "--levels", "0", "0.001", "--seeds", "1",
                      "--steps", "1", "--baselines", "nominal", "--bench-config", str(BENCH), str(gain_file),
                      "--table", str(table))
    assert process.returncode == 0, process.stderr
    text = table.read_text()
    assert "every level on a bench whose truth also has gain_rms 0.1" in text.splitlines()[0]
    assert "| 0 (not the model: gain_rms 0.1) | nominal |" in text and "| 0.001 | nominal |" in text


# --- training: a resume with other settings ---

def test_a_resume_refuses_other_settings_unless_forced_and_records_the_change(tmp_path, gain_file, capsys):
    sac = tiny_sac(tmp_path)
    run = tmp_path / "run"
    common = ["--run-dir", str(run), "--sac-config", str(sac), "--no-progress"]
    assert train_main(common) == 0
    warning = capsys.readouterr().err.strip().splitlines()
    assert warning == ["train: warning: n_timesteps 30 <= learning_starts 60: SAC collects random "
                       "interactions and makes no update"]
    before = (run / "run.yaml").read_text()
    refused = [(["--formulation", "plain"], "--formulation: rl.formulation is 'plain' here but 'residual'"),
               (["--bench-config", str(BENCH), str(gain_file)],
                "--bench-config: bench.truth.gain_rms is 0.1 here but 0.0"),
               (["--snr", "30"], "--snr: rl.snr is 30.0 here"),
               (["--seed", "3"], "--seed: seed is 3 here but 0"),
               (["--sac-config", str(ROOT / "config" / "sac.yaml")], "--sac-config: sac.batch_size")]
    for extra, message in refused:
        assert train_main(common + extra) == 2, extra
        error = capsys.readouterr().err.strip().splitlines()
        assert len(error) == 1 and message in error[0] and "--force-config" in error[0], error
        assert (run / "run.yaml").read_text() == before  # nothing changed
    logs = sorted((run / "logs").iterdir())
    assert train_main(common + ["--timesteps", "45"]) == 0  # extending a run stays allowed
    assert train_main(common + ["--timesteps", "45"]) == 0  # nothing left to do: no new, empty log
    new_logs = sorted(set((run / "logs").iterdir()) - set(logs))
    assert len(new_logs) == 1 and (new_logs[0] / "progress.csv").stat().st_size > 0
    assert train_main(common + ["--bench-config", str(BENCH), str(gain_file), "--force-config"]) == 0
    record = yaml.safe_load((run / "run.yaml").read_text())
    assert record["bench"]["truth"]["gain_rms"] == 0.1 and record["sac"]["n_timesteps"] == 45
    assert record["record"]["config_changes"] == [{"at_sac_interactions": 45,
                                                   "changes": ["bench.truth.gain_rms: 0.0 -> 0.1"]}]


def test_a_run_recorded_before_issue_22_resumes_with_its_own_episode_length(tmp_path, capsys):
    """``rl.episode_steps`` was the RL episode's length beside the loop's ``wfsc.steps``: a run
    recorded then keeps its length when resumed; the rl file it was started with still states
    the retired key, so that file is refused in one line until the key is removed."""
    one_step = tmp_path / "steps1.yaml"
    one_step.write_text("/**:\n  ros__parameters:\n    wfsc:\n      steps: 1\n")
    run = tmp_path / "run"
    common = ["--run-dir", str(run), "--sac-config", str(tiny_sac(tmp_path)), "--no-progress"]
    assert train_main(common + ["--wfsc-config", str(WFSC), str(one_step)]) == 0
    record = yaml.safe_load((run / "run.yaml").read_text())
    assert record["wfsc"]["steps"] == 1 and "episode_steps" not in record["rl"]
    record["rl"]["episode_steps"], record["wfsc"]["steps"] = 1, 5  # as such a run recorded it
    (run / "run.yaml").write_text(yaml.safe_dump(record))
    old_rl = tmp_path / "old_rl.yaml"  # and the rl file it was started with
    old_rl.write_text((ROOT / "config" / "rl.yaml").read_text().replace(
        "      kappa:", "      episode_steps: 1\n      kappa:"))
    capsys.readouterr()
    assert train_main(common + ["--rl-config", str(old_rl), "--timesteps", "60"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "rl.episode_steps: retired" in error[0] and str(old_rl) in error[0], error
    old_rl.write_text((ROOT / "config" / "rl.yaml").read_text())  # the key removed: the run resumes
    assert train_main(common + ["--rl-config", str(old_rl), "--timesteps", "60"]) == 0
    record = yaml.safe_load((run / "run.yaml").read_text())
    assert record["wfsc"]["steps"] == 1 and "episode_steps" not in record["rl"]
    assert "config_changes" not in record["record"] and record["record"]["sac_interactions"] == 60
    with np.load(run / "evaluations.npz") as evaluations:  # the resumed session's evaluation too
        assert list(evaluations["timesteps"]) == [0, 30, 60] and (evaluations["ep_lengths"] == 1).all()
    capsys.readouterr()
    # stating the loop's 5 steps is a change of the run's episode length: refused, not silent
    assert train_main(common + ["--wfsc-config", str(WFSC)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "--wfsc-config: wfsc.steps is 5 here but 1" in error[0], error


def test_ctrl_c_of_train_is_one_line_status_130_and_the_run_resumes(tmp_path):
    sac = tiny_sac(tmp_path, n_timesteps=100000)
    run = tmp_path / "run"
    process = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "train.py"), "--run-dir", str(run),
                                "--sac-config", str(sac), "--no-progress"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    deadline = time.monotonic() + 240
    while not list((run / "checkpoints").glob("sac_*_steps.zip")) and time.monotonic() < deadline:
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("train: interrupted:"), stderr
    assert yaml.safe_load((run / "run.yaml").read_text())["record"]["sac_interactions"] >= 30
    # the kept run resumes (and is extended down to what it has: nothing to train)
    assert train_main(["--run-dir", str(run), "--timesteps", "30", "--no-progress"]) == 0



def test_a_run_that_never_checkpointed_starts_afresh_and_keeps_its_files_aside(tmp_path):
    """The state a kill before the first checkpoint leaves: a record and evaluations of other
    settings (one held-out seed here, two in the new command), which a fresh run must not restore."""
    run = tmp_path / "run"
    assert train_main(["--run-dir", str(run), "--sac-config", str(tiny_sac(tmp_path)), "--no-progress"]) == 0
    for checkpoint in (run / "checkpoints").iterdir():
        checkpoint.unlink()
    old_csv = (run / "eval.csv").read_text()
    assert train_main(["--run-dir", str(run), "--sac-config", str(tiny_sac(tmp_path)), "--eval-seeds", "2",
                       "--no-progress"]) == 0
    (kept,) = run.glob("abandoned-*")
    assert (kept / "eval.csv").read_text() == old_csv and (kept / "run.yaml").is_file()
    assert yaml.safe_load((run / "run.yaml").read_text())["sac"]["training"]["eval_seeds"] == 2
    with np.load(run / "evaluations.npz") as evaluations:
        assert evaluations["results"].shape == (2, 2)  # start and 30 interactions, two seeds each


def test_an_interrupted_checkpoint_write_leaves_no_checkpoint(tmp_path, monkeypatch):
    env = DarkHoleEnv(load_config(BENCH), load_wfsc_config(WFSC), load_rl_config())
    model = make_sac(env, load_sac_config(tiny_sac(tmp_path)), load_rl_config(), seed=0)

    def interrupted(path, *args, **kwargs):
        Path(path).write_bytes(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt

    monkeypatch.setattr(model, "save", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(model, tmp_path, save_replay_buffer=True)
    assert latest_checkpoint(tmp_path) is None
    assert not list((tmp_path / "checkpoints").glob("sac_*_steps.zip"))


def test_an_interrupted_evaluation_write_leaves_the_runs_evaluations_whole(tmp_path, monkeypatch):
    env = DarkHoleEnv(load_config(BENCH), load_wfsc_config(WFSC).replace(steps=1), load_rl_config())
    model = make_sac(env, load_sac_config(tiny_sac(tmp_path)), env.rl_config, seed=0)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    evaluation = ContrastEvalCallback(env, [0], 1, tmp_path)
    evaluation.init_callback(model)
    evaluation.evaluate()  # a complete evaluations.npz and best_model.zip
    before = {name: (tmp_path / name).read_bytes() for name in ("evaluations.npz", "best_model.zip")}
    save = np.savez

    def interrupted(path, *args, **kwargs):
        save(path, *args, **kwargs)
        Path(f"{path}.npz").write_bytes(Path(f"{path}.npz").read_bytes()[:50])  # half written
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", interrupted)
    with pytest.raises(KeyboardInterrupt):
        evaluation.evaluate()
    monkeypatch.undo()
    assert {name: (tmp_path / name).read_bytes() for name in before} == before
    assert ContrastEvalCallback(env, [0], 1, tmp_path).evaluations_timesteps == [0]  # it resumes from them

# --- robustness: Ctrl-C keeps the finished levels ---

def test_ctrl_c_of_robustness_writes_the_finished_levels_and_exits_130(tmp_path):
    levels = [f"{0.0005 * i:g}" for i in range(60)]
    table = tmp_path / "drift.md"
    process = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "robustness.py"), "--perturbation",
                                "drift", "--levels", *levels, "--seeds", "2", "--steps", "2", "--baselines",
                                "nominal", "--table", str(table)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, preexec_fn=default_sigint)
    seen = b""
    # the progress bar (it may skip a count): two levels finished
    while max(map(int, re.findall(rb"\| (\d+)/60", seen)), default=0) < 2 and process.poll() is None:
        seen += os.read(process.stderr.fileno(), 4096)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    stderr = (seen + stderr).decode()
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr
    (line,) = [line for line in stderr.splitlines() if "interrupted" in line]
    assert line.startswith("darkhole-robustness: interrupted: kept the ") and line.endswith(" of 60")
    kept = int(line.split("kept the ")[1].split()[0])
    rows = [row for row in table.read_text().splitlines() if row.startswith("| ") and "nominal" in row]
    assert 2 <= kept == len(rows) < 60


# --- seeds and outputs: refused before any work ---

@pytest.mark.parametrize("script, arguments, message", [
    ("evaluate.py", ["--seed-start", "4294967296"], "--seed-start: seeds must be < 2**32"),
    ("evaluate.py", ["--seed-start", "4294967290", "--episodes", "7"],
     "the last seed 4294967296"),
    ("run_loop.py", ["--out", "o", "--seed-start", "4294967296"], "seeds must be < 2**32"),
    ("run_loop.py", ["--out", "o", "--seed-start", "4294967295", "--episodes", "2"],
     "the last seed 4294967296"),
    ("run_loop.py", ["--out", "o", "--seed-start", "-1"], "--seed-start: must be >= 0"),
    ("train.py", ["--seed", "4294967296"], "--seed: seeds must be < 2**32"),
    ("evaluate.py", ["--out", "/proc/x/y.json"], "--out: cannot write /proc/x/y.json"),
    ("evaluate.py", ["--plot", "/proc/x/y.png"], "--plot: cannot write"),
    ("evaluate.py", ["--state-plot", "/sys/x.png"], "--state-plot: cannot write"),
    ("evaluate.py", ["--save-fits", "/proc/x/fits"], "--save-fits: cannot write"),
    ("evaluate.py", ["--compare", "r.json", "--table", "/proc/x/t.md"], "--table: cannot write"),
    ("evaluate.py", ["--out", "r.json"], "--out: r.json exists: give a new --out"),
    ("run_loop.py", ["--out", "/proc/x/run"], "--out: cannot write /proc/x/run"),
    ("run_loop.py", ["--out", "r.json"], "--out: r.json exists and is not a directory"),
    ("train.py", ["--run-dir", "/proc/x/run"], "--run-dir: cannot write"),
    ("train.py", ["--run-dir", "r.json"], "--run-dir: r.json exists and is not a directory"),
    ("train.py", ["--run-dir", "run", "--export", "/proc/x/p.zip"], "--export: cannot write"),
    ("robustness.py", ["--perturbation", "gain", "--levels", "0", "--table", "/proc/x/a.md"],
     "--table: cannot write"),
])
def test_seeds_and_outputs_are_refused_in_one_line_before_any_work(tmp_path, script, arguments, message):
    (tmp_path / "r.json").write_text(json.dumps({"controller": "efc", "seeds": [0], "steps": [0],
                                                 "contrast": [[1.0]], "median": [1.0], "q25": [1.0],
                                                 "q75": [1.0]}))
    extra = ["--no-progress"] if script in ("evaluate.py", "train.py") else []
    process = command(script, *arguments, *extra, cwd=tmp_path)
    one_line_error(process, message)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["r.json"]  # nothing written, no node started


def test_the_hosts_usage_shows_the_real_choices():
    process = command("run_loop.py", "--help")
    assert "--hosts one|bench,control" in process.stdout and "{one,bench,control}" not in process.stdout


def test_the_abort_line_quotes_a_dead_node_s_last_log_line_as_that(tmp_path):
    from darkhole_ros.environment import ros_environment
    from darkhole_ros.experiments.processes import ProcessGroup

    with ProcessGroup(ros_environment(), tmp_path / "logs") as group:
        group.start("no_such_node").popen.wait(timeout=60)
        with pytest.raises(RuntimeError) as error:
            group.check()
    message = str(error.value)
    assert message.startswith("no_such_node exited with status 1 (its last log line: ")
    assert "No module named darkhole_ros.nodes.no_such_node" in message and "\n" not in message


# --- run_loop: the record is what the nodes ran ---

def test_run_loop_records_the_merged_parameter_files_the_nodes_ran(tmp_path, gain_file):
    prepare_dds(keep_users=False)
    out = tmp_path / "out"
    process = command("run_loop.py", "--out", "out", "--domain-id", str(domain(29)),
                      "--episodes", "1", "--seed-start", "2", "--steps", "2", "--timeout", "60", "--params",
                      str(BENCH), "gain01.yaml", str(WFSC), cwd=tmp_path)
    assert process.returncode == 0, process.stdout + process.stderr
    result = json.loads((out / "results.json").read_text())
    merged = load_config([BENCH, gain_file])
    assert result["bench_config"]["truth"]["gain_rms"] == 0.1
    assert result["label"] == "efc over ROS 2, truth: gain_rms 0.1"
    # the nodes ran the later file's gain errors: the ROS episode is the in-process one on the merged bench
    assert_as_in_process(result["contrast"][0], merged, 2, 2, load_wfsc_config(WFSC))
    assert (out / "results.json").stat().st_mode & 0o777 == 0o644
    record = json.loads((out / "run.json").read_text())
    assert record["cwd"] == str(tmp_path)
    files = [arg for args in record["nodes"].values() for arg in args if arg.endswith(".yaml")]
    assert files and all(Path(path).is_absolute() for path in files)
    # and a second run onto it is refused like evaluate's: one rule
    again = command("run_loop.py", "--out", "out", cwd=tmp_path)
    one_line_error(again, "exists: give a new --out (a result is never overwritten)")
