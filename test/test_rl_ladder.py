"""The learning ladder (darkhole_ros/rl/ladder.py): the rungs' configurations, a fixed
aberration, the measurements of a trained rung, and the resumable command."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
import yaml

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import load_config
from darkhole_ros.rl import training
from darkhole_ros.rl.config import load_rl_config, load_sac_config, sac_config_from_dict
from darkhole_ros.rl.env import DarkHoleEnv, reward
from darkhole_ros.rl.ladder import (
    RUNGS,
    _increment,
    _one_step,
    _td_loss,
    critic_best_action,
    critic_rank_correlation,
    diagnose,
    ladder_main,
    polish,
    rung_configs,
    squashing_ceiling,
)
from darkhole_ros.rl.training import make_sac
from darkhole_ros.wfsc import load_wfsc_config


@pytest.fixture(autouse=True)
def no_curve(monkeypatch):
    """No ``curve.png`` per evaluation (0.4-1.5 s a drawing here; test_rl_policy checks the curve)."""
    monkeypatch.setattr(training, "plot_curve", lambda csv_path, png_path: None)


def test_a_fixed_aberration_seed_gives_every_episode_the_same_aberration():
    config = load_rl_config().replace(aberration_seed=7)
    env = DarkHoleEnv(rl_config=config)
    first = env.reset(seed=1)[1]["initial_contrast"]
    assert env.reset(seed=2)[1]["initial_contrast"] == env.reset()[1]["initial_contrast"] == first
    assert env.reset(seed=7)[1]["initial_contrast"] == first
    free = DarkHoleEnv(rl_config=config.replace(aberration_seed=-1))
    assert free.reset(seed=7)[1]["initial_contrast"] == first
    assert free.reset(seed=1)[1]["initial_contrast"] != first
    with pytest.raises(ValueError, match="rl.aberration_seed"):
        config.replace(aberration_seed=-2)


def test_rung_configurations_change_only_the_rung_and_the_critic():
    wfsc, rl, sac = load_wfsc_config(), load_rl_config(), load_sac_config("config/sac_plain.yaml")
    rung_wfsc, rung_rl, rung_sac = rung_configs(RUNGS["a"], "mlp", wfsc, rl, sac)
    assert (rung_wfsc.steps, rung_rl.formulation, rung_rl.observation, rung_rl.aberration_seed) == \
        (1, "plain", "compact", 7)
    assert rung_wfsc.replace(steps=wfsc.steps) == wfsc  # the episode length alone
    assert rung_sac.sac["policy"] == "MlpPolicy"
    assert rung_sac.sac["policy_kwargs"]["net_arch"] == {"pi": [], "qf": [256, 256]}  # the actor stays linear
    assert rung_sac.sac["buffer_size"] == rung_sac.sac["n_timesteps"] == RUNGS["a"].timesteps
    assert rung_sac.training.eval_seeds == 1 and rung_sac.training.save_replay_buffer
    assert sac.training.n_envs > 1 and rung_sac.training.n_envs == 1  # gradient_steps: per interaction
    for key in ("learning_rate", "gamma", "batch_size", "ent_coef"):
        assert rung_sac.sac[key] == sac.sac[key], key
    _, _, varied = rung_configs(RUNGS["b"], "contrast", wfsc, rl, sac, hyperparams={
        "gradient_steps": 4, "training.exploration_log_std": -4.0})
    assert varied.sac["gradient_steps"] == 4 and varied.training.exploration_log_std == -4.0
    _, wide_rl, wide = rung_configs(RUNGS["b"], "contrast", wfsc, rl, sac, stroke=2e-7)
    assert wide_rl.stroke == 2e-7  # the exploration keeps its width in metres
    assert wide.training.exploration_log_std == pytest.approx(sac.training.exploration_log_std
                                                              - np.log(2e-7 / rl.stroke))
    with pytest.raises(ValueError, match="bogus"):
        rung_configs(RUNGS["b"], "contrast", wfsc, rl, sac, hyperparams={"training.bogus": 1})
    rung_wfsc, rung_rl, rung_sac = rung_configs(RUNGS["c"], "contrast", wfsc.replace(steps=3), rl, sac,
                                                timesteps=123)
    assert (rung_wfsc.steps, rung_rl.aberration_seed, rung_sac.sac["n_timesteps"]) == (5, -1, 123)
    assert rung_sac.sac["buffer_size"] == RUNGS["c"].timesteps  # a run extended keeps its buffer
    assert rung_sac.sac["policy"] == "ContrastPolicy"
    assert rung_rl.action_basis == "actuators"  # the base file's, unless asked
    _, field_rl, _ = rung_configs(RUNGS["c"], "contrast", wfsc, rl, sac, action_basis="field")
    assert (field_rl.formulation, field_rl.action_basis) == ("plain", "field")


def test_critic_best_action_climbs_to_the_critic_maximum_within_the_action_box():
    target = torch.tensor([[0.3, -0.5, 2.0]])  # the last one outside [-1, 1]: the box's edge is best

    def critic(obs, action):
        value = -torch.sum((action - target) ** 2, dim=1, keepdim=True)
        return value, value + 1.0

    model = types.SimpleNamespace(critic=critic)
    best = critic_best_action(model, np.zeros(4), np.zeros(3), scale=0.5)
    np.testing.assert_allclose(best, [0.3, -0.5, 1.0], atol=1e-3)
    # an optimum 1000x nearer is resolved as well, at its own scale: Adam's last step is
    # 1e-3 scale = 1e-6 per entry, and the iterate ends within a few of them
    fine = critic_best_action(types.SimpleNamespace(critic=lambda obs, action: critic(obs, 1e3 * action)),
                              np.zeros(4), np.zeros(3), scale=1e-3)
    np.testing.assert_allclose(fine, [3e-4, -5e-4, 2e-3], atol=3e-6)


def test_critic_rank_correlation_is_one_for_a_critic_that_knows_the_bench():
    env = DarkHoleEnv(rl_config=load_rl_config().replace(formulation="plain"))
    obs, _ = env.reset(seed=3)
    identity = np.clip(env.efc_increment / env.rl_config.stroke, -1, 1)

    def true_value(obs_t, actions):  # the one-step reward itself, min(Q1, Q2) of both copies
        value = torch.tensor([[reward(env.contrast, _one_step(env, _increment(env, a)))]
                              for a in actions.numpy().astype(np.float64)])
        return value, value + 1.0

    def ranked(critic):
        return critic_rank_correlation(types.SimpleNamespace(critic=critic), env, obs, identity,
                                       np.random.default_rng(1))

    exact = ranked(true_value)
    wrong = ranked(lambda o, a: tuple(-v for v in true_value(o, a)))
    flat = ranked(lambda o, a: (torch.zeros(len(a), 1),) * 2)
    # the critic sees float32 actions: measured here, they move a reward by at most 5e-7, while
    # the closest two of the 32 rewards are 2.6e-3 apart, so the ranks are the bench's
    assert (exact, wrong, flat) == (pytest.approx(1.0), pytest.approx(-1.0), 0.0)


def test_td_loss_is_the_median_of_the_last_tenth_of_the_run(tmp_path):
    for session, rows in (("1", range(0, 50)), ("2", range(50, 101))):
        folder = tmp_path / "logs" / session
        folder.mkdir(parents=True)
        lines = ["time/total_timesteps,train/critic_loss"] + [f"{10 * t},{t}" for t in rows]
        (folder / "progress.csv").write_text("\n".join(lines) + "\n")
    assert _td_loss(tmp_path) == 95.0  # the rows at 900..1000 interactions: losses 90..100


def _plain_model(rung: str, seeds: int):
    plain = load_sac_config("config/sac_plain.yaml")
    wfsc, rl, sac = rung_configs(RUNGS[rung], "contrast", load_wfsc_config(), load_rl_config(), plain)
    data = sac.to_dict()
    data["training"]["eval_seeds"] = seeds
    bench = load_config()
    env = DarkHoleEnv(bench, wfsc, rl)
    sac = sac_config_from_dict(data)
    run = {"bench": section_to_dict(bench), "wfsc": section_to_dict(wfsc), "rl": section_to_dict(rl),
           "sac": sac.to_dict(), "record": {"sac_interactions": 0, "sac_wall_s": 0.0}}
    return make_sac(env, sac, rl, seed=0), run


def test_diagnose_tells_an_untrained_actor_from_one_that_follows_the_efc_increment(tmp_path):
    model, run = _plain_model("b", seeds=2)
    untrained = diagnose(model, run, tmp_path)["steps"][0]
    assert untrained["gain"] == 0.0 and untrained["actor_field_error"] == pytest.approx(1.0)
    assert untrained["actor_error_nm"] == pytest.approx(untrained["efc_increment_nm"])
    assert untrained["policy_over_efc"] > 100  # no correction against PWP+EFC's step
    with torch.no_grad():  # the mean reads the EFC-increment block (the first 62 entries) as the identity
        model.actor.mu.weight[:, :62] = torch.eye(62)
    following = diagnose(model, run, tmp_path)
    step = following["steps"][0]
    assert 0.5 < step["gain"] <= 1.0  # tanh(p) / p <= 1: the squashing shortens every entry
    assert step["actor_field_error"] < 0.3
    # a map error r of the correction leaves about r^2 of the aberration's contrast: r < 0.3, < 0.1
    assert step["policy_over_efc"] < 0.1 * untrained["policy_over_efc"]
    assert following["policy"][0] == following["efc"][0]  # the same held-out aberrations
    # the same actor computed directly: float32 actions (relative error 6e-8) move a contrast ratio
    # near 20 by about 6e-8 sqrt(C_0 / C_1) < 1e-6 relative
    ceiling = squashing_ceiling(run, [load_rl_config().stroke])[0]
    assert step["policy_over_efc"] == pytest.approx(ceiling["first_step_over_efc"], rel=1e-4)
    assert following["policy"][-1] == pytest.approx(ceiling["final"], rel=1e-4)


def test_a_larger_stroke_per_action_unit_lifts_the_squashing_ceiling():
    _, run = _plain_model("b", seeds=3)
    rows = squashing_ceiling(run, [3e-8, 2e-7])
    assert rows[0]["efc_final"] == rows[1]["efc_final"]
    # the first-step EFC-increment entries are O(0.3-1) action units at 30 nm: tanh loses 5-25 % of each;
    # at 200 nm they are 0.05-0.15 units, tanh loses < 1 %
    assert rows[0]["first_step_over_efc"] > 5.0
    assert 1.0 <= rows[1]["first_step_over_efc"] < 2.0


def test_the_ladder_command_trains_measures_and_resumes(tmp_path, capsys):
    base = load_sac_config("config/sac_plain.yaml").to_dict()
    base.update(learning_starts=20)
    base["training"]["actor_warmup_steps"] = 10
    sac_path = tmp_path / "sac.yaml"
    sac_path.write_text(yaml.safe_dump({"DarkHole-v0": base}))
    out, table, plot = tmp_path / "ladder", tmp_path / "ladder.md", tmp_path / "ladder.png"
    argv = ["--out", str(out), "--rungs", "a", "--critics", "contrast", "--timesteps", "a=60",
            "--sac-config", str(sac_path), "--table", str(table), "--plot", str(plot)]
    assert ladder_main(argv) == 0
    rows = [line for line in table.read_text().splitlines() if line.startswith("| a | contrast |")]
    assert len(rows) == 2 and rows[0].split(" | ")[2] == "60"  # the main table's row and the step's
    assert plot.stat().st_size > 0
    checkpoints = sorted((out / "a_contrast" / "checkpoints").iterdir())
    first_table = table.read_text()
    record_path = out / "a_contrast" / "run.yaml"
    record = yaml.safe_load(record_path.read_text())
    assert record["wfsc"]["steps"] == 1 and "episode_steps" not in record["rl"]  # the rung's one-step episode
    with np.load(out / "a_contrast" / "evaluations.npz") as evaluations:
        assert (evaluations["ep_lengths"] == 1).all()
    # as a run recorded before issue 22 holds it: the episode length in rl, the loop's 5 in wfsc
    record["rl"]["episode_steps"], record["wfsc"]["steps"] = 1, 5
    record_path.write_text(yaml.safe_dump(record))
    assert ladder_main(argv) == 0  # done: reloaded, measured again, nothing trained
    assert sorted((out / "a_contrast" / "checkpoints").iterdir()) == checkpoints
    assert table.read_text().split("| a | contrast |")[1:] == first_table.split("| a | contrast |")[1:]
    record = yaml.safe_load(record_path.read_text())  # rewritten in the current schema, still one step
    assert record["wfsc"]["steps"] == 1 and "episode_steps" not in record["rl"]
    # --diagnose measures a checkpoint alone: the one the ladder measured, the same figures
    diagnosed = tmp_path / "checkpoints.md"
    assert ladder_main(["--diagnose", str(out / "a_contrast"), "--at", "60", "--table", str(diagnosed)]) == 0
    step_row = [line for line in first_table.splitlines() if line.startswith("| a | contrast | 1 |")][0]
    checkpoint_row = [line for line in diagnosed.read_text().splitlines() if line.startswith("| 60 | 1 |")][0]
    assert checkpoint_row.split(" | ")[2:-1] == step_row.rstrip(" |").split(" | ")[3:]
    capsys.readouterr()
    assert ladder_main(["--diagnose", str(out / "a_contrast"), "--at", "61"]) == 2
    assert "has no checkpoint after 61 interactions" in capsys.readouterr().err.strip().splitlines()[-1]
    # --polish: more updates on the checkpoint's buffer, measured, the run left as it was
    before = {path: path.read_bytes() for path in checkpoints}
    polished = tmp_path / "polish.md"
    assert ladder_main(["--diagnose", str(out / "a_contrast"), "--at", "60", "--polish", "1e-3",
                        "--polish-updates", "10", "--table", str(polished)]) == 0
    rows = [line.strip("| ").split(" | ") for line in polished.read_text().splitlines()[4:]]
    assert [row[0] for row in rows] == ["0", "2", "4", "6", "10"]  # 10 updates in 4 reports
    assert rows[0][1] == checkpoint_row.strip("| ").split(" | ")[-1]  # the checkpoint's own median
    medians = [row["policy"][1] for row in polish(out / "a_contrast", 60, 1e-3, 10)]
    assert f"{medians[0]:.2g}" == rows[0][1] and medians[-1] != medians[0]  # the updates moved the policy
    assert {path: path.read_bytes() for path in checkpoints} == before
    next(out.glob("a_contrast/checkpoints/*.pkl")).unlink()
    capsys.readouterr()
    assert ladder_main(["--diagnose", str(out / "a_contrast"), "--at", "60", "--polish", "1e-3"]) == 2
    assert "saved without its replay buffer" in capsys.readouterr().err.strip().splitlines()[-1]
    record = yaml.safe_load(record_path.read_text())
    record["rl"]["formulation"] = "residual"  # a run the ladder's measurements do not apply to
    record_path.write_text(yaml.safe_dump(record))
    assert ladder_main(["--diagnose", str(out / "a_contrast"), "--at", "60"]) == 2
    assert "need plain and compact" in capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize("argv, message", [
    (["--timesteps", "d=10"], "--timesteps: expected RUNG=N"),
    (["--timesteps", "a=0"], "--timesteps: expected RUNG=N"),
    (["--table", "out.txt"], "--table: out.txt must end with one of .md"),
    (["--hyperparams", "gamma"], "--hyperparams: expected KEY=VALUE"),
    (["--diagnose", "runs"], "--diagnose RUN_DIR and --at N ... go together"),
    (["--polish", "0", "--diagnose", "test", "--at", "1"], "--polish: the learning rate must be positive"),
])
def test_bad_ladder_arguments_are_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as raised:
        ladder_main(argv)
    assert raised.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0]
