"""The fine-tuning study on a lab bench (issue 21): each evaluation's bench exposures and
map error, and the comparison with the classical baselines on the same seeds."""

import json

import numpy as np
import pytest
import yaml
from conftest import ROOT

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.experiments.lab_finetune import exposures_per_interaction, lab_finetune_main
from darkhole_ros.experiments.robustness import robustness_main
from darkhole_ros.optics import Bench, load_config
from darkhole_ros.rl import PolicyController
from darkhole_ros.rl.config import load_sac_config
from darkhole_ros.rl.pipeline import read_run, train_main
from darkhole_ros.wfsc import WfscConfig
from darkhole_ros.wfsc.adaptive import run_adaptive_episode


def tiny_lab_sac(tmp_path, n_timesteps: int, buffer_size: int, learning_starts: int, eval_seeds: int) -> None:
    """``tmp_path/sac.yaml``: the lab recipe, shrunk to a run of seconds (one evaluation every 50)."""
    data = load_sac_config(ROOT / "config" / "sac_lab.yaml").to_dict()
    data.update(n_timesteps=n_timesteps, buffer_size=buffer_size, learning_starts=learning_starts,
                batch_size=16)
    data["training"].update(actor_warmup_steps=10, eval_freq=50, checkpoint_freq=50, eval_seeds=eval_seeds,
                            save_replay_buffer=False)
    (tmp_path / "sac.yaml").write_text(yaml.safe_dump({"DarkHole-v0": data}))

def test_a_short_lab_run_is_tabulated_with_its_exposures_map_error_and_the_baselines(tmp_path, capsys):
    tiny_lab_sac(tmp_path, n_timesteps=100, buffer_size=200, learning_starts=40, eval_seeds=2)
    bench = [str(ROOT / "config" / "bench.yaml"), str(ROOT / "config" / "lab_gain10.yaml")]
    assert train_main(["--run-dir", str(tmp_path / "run"), "--sac-config", str(tmp_path / "sac.yaml"),
                       "--bench-config", *bench, "--no-progress"]) == 0
    assert robustness_main(["--perturbation", "gain", "--levels", "0.1", "--seeds", "2", "--baselines",
                            "nominal", "calibrated", "--json", str(tmp_path / "baselines.json")]) == 0
    capsys.readouterr()
    assert lab_finetune_main(["--run", f"local={tmp_path / 'run'}", "--baselines",
                              str(tmp_path / "baselines.json"), "--table", str(tmp_path / "table.md"),
                              "--plot", str(tmp_path / "curve.png")]) == 0
    table = (tmp_path / "table.md").read_text()
    assert (tmp_path / "curve.png").is_file() and table == capsys.readouterr().out
    curve = [line.split(" | ") for line in table.splitlines() if line.startswith("| local | ")]
    # 5 exposures per measurement, 6 measurements per 5-step episode: 6 per interaction
    assert [(int(row[1]), int(row[2])) for row in curve] == [(0, 0), (50, 300), (100, 600)]
    assert float(curve[0][-3]) == 1.0 and float(curve[-1][-3]) != 1.0  # PWP+EFC's map, then the actor's
    nominal = next(line for line in table.splitlines() if line.startswith("| nominal |")).split(" | ")
    baselines = json.loads((tmp_path / "baselines.json").read_text())
    # printed to 2 significant digits: off by at most half a unit of the second, 5 %
    np.testing.assert_allclose([float(value) for value in nominal[1:6]],
                               baselines["results"][0]["median"][1:], rtol=0.05)
    rl_row = next(line for line in table.splitlines() if line.startswith("| local (100 interactions) |"))
    assert rl_row.split(" | ")[-2:] == ["600", nominal[-1]]  # training exposures; the loop's are nominal's
    assert lab_finetune_main(["--run", f"local={tmp_path / 'run'}", "--baselines",
                              str(tmp_path / "baselines.json"), "--bench-config", *bench]) == 0
    # its own bench named: still its exposures
    assert rl_row in capsys.readouterr().out
    assert "gain_rms 0.1" in table
    assert robustness_main(["--perturbation", "gain", "--levels", "0.1", "--seeds", "2", "--baselines",
                            "nominal", "--truth-seed", "7", "--json", str(tmp_path / "other.json")]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit):  # baselines of another bench are refused, not tabulated beside the run
        lab_finetune_main(["--run", f"local={tmp_path / 'run'}", "--baselines", str(tmp_path / "other.json")])
    error = capsys.readouterr().err
    assert "is on the bench 'gain_rms 0.1, seed 7', the runs on 'gain_rms 0.1, seed 424242'" in error



def test_a_randomised_policy_on_the_adaptive_increment_is_compared_on_a_bench_it_never_saw(tmp_path, capsys):
    tiny_lab_sac(tmp_path, n_timesteps=50, buffer_size=100, learning_starts=20, eval_seeds=1)
    config = ROOT / "config"
    assert train_main(["--run-dir", str(tmp_path / "run"), "--sac-config", str(tmp_path / "sac.yaml"),
                       "--bench-config", str(config / "bench.yaml"), str(config / "lab_randomised.yaml"),
                       "--proposal", "adaptive", "--no-progress"]) == 0
    assert robustness_main(["--perturbation", "gain", "--levels", "0.1", "--seeds", "2", "--baselines",
                            "nominal", "--json", str(tmp_path / "baselines.json")]) == 0
    capsys.readouterr()
    lab = [str(config / "bench.yaml"), str(config / "lab_gain10.yaml")]
    assert lab_finetune_main(["--run", f"randomised={tmp_path / 'run'}", "--baselines",
                              str(tmp_path / "baselines.json"), "--bench-config", *lab,
                              "--comparison-plot", str(tmp_path / "steps.png")]) == 0
    assert (tmp_path / "steps.png").is_file()
    rows = {line.split(" | ")[0][2:]: line.split(" | ") for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ")}
    untrained = rows["randomised untrained (adaptive model, fresh fit each episode)"]
    trained = rows["randomised (50 interactions on other benches)"]
    assert untrained[-2] == trained[-2] == "0"  # no exposure of the lab's bench before
    bench = Bench(load_config(lab))
    fresh = np.median([run_adaptive_episode(bench, seed, 5, WfscConfig()).contrast for seed in (0, 1)],
                      axis=0)
    # printed to 2 significant digits: off by at most half a unit of the second, 5 %
    np.testing.assert_allclose([float(value) for value in untrained[1:6]], fresh[1:], rtol=0.05)
    with pytest.raises(ValueError, match="trained on rl.proposal adaptive"):  # never fed the nominal one
        PolicyController.load(tmp_path / "run" / "best_model.zip")
    with pytest.raises(SystemExit):  # noiseless baselines beside a noisy evaluation: refused
        lab_finetune_main(["--run", f"randomised={tmp_path / 'run'}", "--baselines",
                           str(tmp_path / "baselines.json"), "--bench-config", *lab,
                           str(config / "snr30.yaml")])
    assert "measured at SNR inf, the run" in capsys.readouterr().err

def test_exposures_per_interaction_follow_the_runs_episode_length_as_recorded_before_issue_22(tmp_path):
    run = {"wfsc": section_to_dict(WfscConfig()), "rl": {"episode_steps": 1}}  # a one-step run of then
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(run))
    assert exposures_per_interaction(read_run(tmp_path)) == 5 * 2 / 1  # 2 measurements per 1-step episode
    assert exposures_per_interaction({"wfsc": section_to_dict(WfscConfig())}) == 5 * 6 / 5


def test_a_wrong_run_folder_is_one_line(tmp_path, capsys):
    for argv in (["--run", f"x={tmp_path}"], ["--run", "no-label"]):
        with pytest.raises(SystemExit) as stop:
            lab_finetune_main(argv)
        assert stop.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 2 and all("is not LABEL=DIR of a run folder" in line for line in error)
