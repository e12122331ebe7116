"""The experiment commands (issue 12): matched seeds, results that survive, user errors as one
line with status 2 and nothing written, tables and figures."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, readme_commands

from darkhole_ros.experiments.cli import evaluate_main
from darkhole_ros.experiments.evaluation import evaluate
from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.wfsc import PairwiseProbing, WfscConfig, run_episode, synthetic_model


def test_evaluate_matches_step_zero_across_controllers_and_the_loop(tmp_path):
    outputs = []
    for controller in ("efc", "efc_perfect"):
        out = tmp_path / f"{controller}.json"
        assert evaluate_main(["--controller", controller, "--episodes", "3", "--seed-start", "4",
                              "--steps", "1", "--out", str(out), "--no-progress"]) == 0
        outputs.append(json.loads(out.read_text()))
    efc, perfect = outputs
    assert (efc["controller"], perfect["controller"]) == ("efc", "efc_perfect")
    assert efc["seeds"] == perfect["seeds"] == [4, 5, 6]
    assert efc["steps"] == [0, 1]
    assert [c[0] for c in efc["contrast"]] == [c[0] for c in perfect["contrast"]]
    assert [c[1] for c in efc["contrast"]] != [c[1] for c in perfect["contrast"]]
    reference = run_episode(Bench(BenchConfig()), "pwp", 5, 1, WfscConfig()).contrast
    np.testing.assert_array_equal(efc["contrast"][1], reference)
    true_field = run_episode(Bench(BenchConfig()), "perfect", 5, 1, WfscConfig()).contrast
    np.testing.assert_array_equal(perfect["contrast"][1], true_field)  # EFC on the perfect estimator
    assert efc["bench_config"]["coronagraph"]["model"] == "fqpm"


def test_an_interrupt_keeps_the_finished_episodes():
    finished = []

    def interrupt_on_third(index, record, bench):
        finished.append(record.seed)
        if index == 2:
            raise KeyboardInterrupt

    result = evaluate(BenchConfig(), WfscConfig(), "efc", range(10, 20), 1, on_episode=interrupt_on_third,
                      progress=False)
    # the interrupt came after the third episode had finished: it is kept, nothing after it
    assert result["aborted"] and result["seeds"] == [10, 11, 12] == finished
    assert len(result["contrast"]) == 3 and len(result["median"]) == 2


@pytest.mark.parametrize("arguments, message", [
    (["--steps", "-1"], "--steps: must be >= 1"),
    (["--seed-start", "-1"], "--seed-start: must be >= 0"),
    (["--episodes", "0"], "--episodes: must be >= 1"),
    (["--controller", "rl", "--policy", "README.md"], "--policy: README.md is not an SB3 policy zip"),
    (["--out", "README.md/x.json"], "--out: README.md is not a directory"),
    (["--plot", "results.txt"], "--plot: results.txt must end with one of .png"),
    (["--save-fits", "README.md"], "--save-fits: README.md exists and is not a directory"),
    (["--compare", "README.md", "--plot", "x.png"], "README.md: not a result JSON"),
    (["--compare", "missing.json", "--plot", "x.png"], "missing.json: no such file"),
    (["--bench-config", "config"], "config: is a directory"),
])
def test_user_errors_are_one_line_with_status_2_and_write_nothing(tmp_path, arguments, message):
    root = os.getcwd()
    os.chdir(tmp_path)
    (tmp_path / "README.md").write_text("# not a result\n")
    (tmp_path / "config").mkdir()
    try:
        process = subprocess.run([sys.executable, "-m", "darkhole_ros.experiments.cli", *arguments,
                                  "--no-progress"], capture_output=True, text=True, timeout=120)
    finally:
        os.chdir(root)
    assert process.returncode == 2, process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], process.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["README.md", "config"]


def test_a_misspelt_configuration_key_is_refused_before_any_episode(tmp_path, capsys):
    path = tmp_path / "bench.yaml"
    path.write_text("/**:\n  ros__parameters:\n    bench:\n      noise:\n        SNR: 10.0\n")
    with pytest.raises(SystemExit) as exit_info:
        evaluate_main(["--bench-config", str(path), "--out", str(tmp_path / "r.json"), "--no-progress"])
    assert exit_info.value.code == 2
    assert "bench.noise.SNR: unknown configuration field" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()


def test_compare_writes_a_table_naming_the_coronagraph_and_a_figure(tmp_path):
    out = tmp_path / "efc.json"
    assert evaluate_main(["--episodes", "2", "--steps", "1", "--coronagraph", "ideal", "--out", str(out),
                          "--state-plot", str(tmp_path / "state.png"), "--no-progress"]) == 0
    assert evaluate_main(["--compare", str(out), "--plot", str(tmp_path / "c.png"),
                          "--table", str(tmp_path / "t.md")]) == 0
    rows = (tmp_path / "t.md").read_text().splitlines()
    assert rows[0].startswith("| controller | coronagraph | SNR | stat | step 0 | 1 |")
    assert rows[2].split(" | ")[1:4] == ["ideal", "inf", "median"]
    for figure in ("c.png", "state.png"):
        assert (tmp_path / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_readme_evaluate_commands_run_as_written_with_small_counts(tmp_path):
    commands = readme_commands("evaluate.py")
    assert len(commands) >= 5
    for arguments in commands:
        arguments = [a.replace("results/", f"{tmp_path}/") for a in arguments]
        if "--compare" not in arguments:
            if "--episodes" in arguments:
                arguments[arguments.index("--episodes") + 1] = "2"
            arguments += ["--episodes", "2", "--steps", "1", "--no-progress"]
        assert evaluate_main(arguments) == 0, arguments


def test_the_demo_replay_merges_the_runs_parameter_files_in_order(tmp_path):
    # that the replay is the ROS run: test_ros_loop.py::test_the_demo_figure_replays_the_ros_run_it_draws
    import json

    from darkhole_ros.experiments.demo import demo_figure

    gain = tmp_path / "gain.yaml"  # a second bench file: the replay must merge it as the nodes did
    gain.write_text("/**:\n  ros__parameters:\n    bench:\n      truth:\n        gain_rms: 0.1\n")
    bench, wfsc = ROOT / "config" / "bench.yaml", ROOT / "config" / "wfsc.yaml"
    out = tmp_path / "results.json"
    assert evaluate_main(["--episodes", "1", "--seed-start", "3", "--steps", "2", "--bench-config",
                          str(bench), str(gain), "--out", str(out), "--no-progress"]) == 0
    (tmp_path / "run.json").write_text(json.dumps({"params": [str(bench), str(gain), str(wfsc)]}))
    line = demo_figure(tmp_path)
    assert line.startswith("seed 3:") and "largest difference to the ROS run 0.0e+00" in line
    (tmp_path / "run.json").write_text(json.dumps({"params": [str(bench), str(wfsc)]}))
    assert "largest difference to the ROS run 0.0e+00" not in demo_figure(tmp_path)  # the gains matter
    assert (tmp_path / "state.png").read_bytes()[:4] == b"\x89PNG"


def test_rl_targets_compare_seed_by_seed_above_each_floor(tmp_path, capsys):
    from darkhole_ros.experiments.rl_targets import rl_targets_main

    def result(label, seeds, contrast):
        return {"label": label, "controller": "x", "seeds": seeds, "steps": [0, 1, 2],
                "contrast": contrast, "median": [0, 0, 0], "q25": [0, 0, 0], "q75": [0, 0, 0]}

    # seeds listed in another order in each file; the floor is 1e-11 for both seeds
    efc = result("efc", [1, 2], [[1e-4, 1.1e-8, 2.0e-11], [1e-4, 1.1e-8, 2.0e-11]])
    rl = result("rl", [2, 1], [[1e-4, 1.1e-9, 1.1e-11], [1e-4, 1.4e-8, 1.1e-11]])  # seed 1: 1.27x at step 1
    perfect = result("perfect", [1, 2], [[1e-4, 1e-9, 1e-11], [1e-4, 1e-9, 1e-11]])
    paths = {}
    for name, data in {"efc": efc, "rl": rl, "perfect": perfect}.items():
        paths[name] = tmp_path / f"{name}.json"
        paths[name].write_text(json.dumps(data))
    out = tmp_path / "targets.md"
    assert rl_targets_main(["--floor", str(paths["perfect"]), "--pair", "inf", str(paths["rl"]),
                            str(paths["efc"]), "--out", str(out)]) == 0
    rows = {line.split("|")[2].strip(): [c.strip() for c in line.split("|")[3:-1]]
            for line in out.read_text().splitlines()[2:]}
    assert rows["episodes RL > 1.2x PWP+EFC"] == ["0", "1", "0"]
    # step 2: excess above the floor 1e-11 vs 1e-12 for both seeds: 10x
    assert float(rows["PWP+EFC / RL above the floor"][2]) == pytest.approx(10.0)
    with pytest.raises(SystemExit):
        rl_targets_main(["--floor", str(tmp_path / "missing.json"), "--pair", "inf", str(paths["rl"]),
                         str(paths["efc"])])
    assert "no such file" in capsys.readouterr().err


def test_the_critic_divergence_study_replays_one_dataset_to_each_variant(tmp_path):
    import torch

    from darkhole_ros.experiments.critic_divergence import (
        VARIANTS,
        best_action_ratio,
        collect_transitions,
        evaluate_critic,
        fit_contrast_model,
        report,
        variant_config,
    )
    from darkhole_ros.rl.config import load_sac_config, sac_config_from_dict
    from darkhole_ros.rl.critic import PredictedContrast

    data = load_sac_config("config/sac.yaml").to_dict()
    data.update(buffer_size=200, learning_starts=10, batch_size=16)
    base = sac_config_from_dict(data)
    transitions = collect_transitions(base, n_random=10, n_policy=20, held_out=2)
    episodes = int(np.sum(transitions.truncated | transitions.terminated))
    # an episode ends at its fifth step unless it diverged: the random actions make some diverge
    assert transitions.truncated.sum() == episodes - transitions.terminated.sum()
    assert len(transitions.rewards) >= 30 and np.all(np.isfinite(transitions.rewards))
    # deterministic residual actor = PWP+EFC, whose five rewards are large and positive
    assert transitions.returns.shape == (2,) and np.all(transitions.returns > 10)
    results = {}
    for name, (policy, critic, terminal) in list(VARIANTS.items())[1:3]:
        config = variant_config(base, policy, critic)
        rows = evaluate_critic(transitions, config, terminal, updates=4, every=2)
        assert [row["updates"] for row in rows] == [0, 2, 4] and np.isfinite(rows[-1]["critic_loss"])
        # the physics-shaped critic starts with PWP+EFC (action 0) as its best action
        assert (rows[0]["best_action_rms"] == 0.0) == (policy == "ContrastPolicy")
        results[name] = rows
    fitted = fit_contrast_model(transitions, updates=4, every=2, batch_size=8)
    assert [row["updates"] for row in fitted] == [0, 2, 4] and fitted[0]["best_action_rms"] == 0.0
    assert results["ContrastPolicy, terminal"][-1]["best_action_ratio"] > 0 < fitted[-1]["best_action_ratio"]
    # an untrained contrast model's best action is 0, i.e. PWP+EFC itself; a random one is worse
    untrained = PredictedContrast(64, 62, action_scale_follows_contrast=True)
    assert best_action_ratio(untrained.best_action, [0, 1]) == 1.0
    with torch.no_grad():
        untrained.best_action.bias.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(0))
    assert best_action_ratio(untrained.best_action, [0, 1]) > 10
    table = report(results, fitted, transitions, 1.0)
    assert "ContrastPolicy, terminal: TD loss" in table and table.count("\n| 4 |") == 2  # both tables
    assert "ContrastPolicy, terminal: rms mu(s_0)" in table and "MLP critic, bootstrapped: rms" not in table


def test_the_evaluation_s_choices_are_one_table_and_a_new_row_is_a_new_choice(tmp_path, monkeypatch):
    from darkhole_ros import roster
    from darkhole_ros.experiments.evaluation import CONTROLLERS, ControllerChoice, Runner

    assert set(roster.CONTROLLERS) <= set(CONTROLLERS)  # every loop over ROS has its in-process reference

    def untouched(bench, config, options):  # a controller that never moves the DM
        return Runner(lambda seed, steps, final: run_episode(bench, "pwp", seed, steps, config,
                                                             policy=lambda image, estimate, efc: 0 * efc))

    monkeypatch.setitem(CONTROLLERS, "untouched", ControllerChoice("no correction", untouched))
    out = tmp_path / "untouched.json"
    assert evaluate_main(["--controller", "untouched", "--episodes", "2", "--steps", "2", "--out", str(out),
                          "--no-progress"]) == 0
    result = json.loads(out.read_text())
    assert result["controller"] == "untouched" and result["label"] == "no correction, SNR inf"
    assert all(len(set(contrast)) == 1 for contrast in result["contrast"])  # the DM stayed flat


def test_iefc_and_the_adaptive_model_evaluate_in_process_as_the_study_runs_them(tmp_path, capsys):
    from darkhole_ros.experiments.robustness import robustness_study
    from darkhole_ros.wfsc.iefc import CALIBRATION_SEED, ImplicitEFC, calibrate_in_dark_hole, run_iefc_episode

    config, wfsc = BenchConfig().replace(**{"truth.gain_rms": 0.1, "truth.seed": 424242}), WfscConfig()
    bench = Bench(config)
    probes = PairwiseProbing(synthetic_model(config), wfsc.pwp).probe_commands
    calibration = calibrate_in_dark_hole(bench, probes, wfsc.iefc, CALIBRATION_SEED)
    controller = ImplicitEFC(calibration, wfsc.iefc.efc())
    iefc = evaluate(config, wfsc, "iefc", [3, 4], 2, progress=False)
    assert iefc["label"] == "iEFC, calibrated once on the bench, SNR inf, truth: gain_rms 0.1, seed 424242"
    np.testing.assert_array_equal(iefc["contrast"], [run_iefc_episode(bench, controller, seed, 2).contrast
                                                     for seed in (3, 4)])
    adaptive = evaluate(config, wfsc, "adaptive", [3, 4], 2, progress=False)
    study = {row.baseline: row.contrast for row in
             robustness_study(config.replace(**{"truth.gain_rms": 0.0}), wfsc, "gain", [0.1], [3, 4], 2,
                              ("adaptive", "iefc", "adaptive_fresh"))}
    assert adaptive["contrast"] == study["adaptive"] != study["adaptive_fresh"]  # one fit over the episodes
    assert iefc["contrast"] == study["iefc"]
    drawn = tmp_path / "drawn.yaml"  # a true DM drawn anew every episode: no one bench to calibrate
    drawn.write_text("/**:\n  ros__parameters:\n    bench:\n      truth:\n        gain_rms: 0.1\n")
    for arguments, message in [(["--bench-config", str(ROOT / "config" / "bench.yaml"), str(drawn)],
                                "--controller iefc: calibrates one bench, but bench.truth.seed is -1"),
                               (["--state-plot", str(tmp_path / "s.png")],
                                "--state-plot: shows a field estimate, which --controller iefc does not")]:
        with pytest.raises(SystemExit) as exit_info:
            evaluate_main(["--controller", "iefc", "--episodes", "1", "--out", str(tmp_path / "r.json"),
                           "--no-progress", *arguments])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert sorted(path.name for path in tmp_path.iterdir()) == ["drawn.yaml"]
