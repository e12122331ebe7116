"""SAC fine-tuned on one lab's bench (issue 21): each run's held-out curve against SAC
interactions and against the bench exposures they cost, its learned map against the
model-correcting one (:mod:`darkhole_ros.rl.diagnostics`), beside the classical baselines
of the robustness study (``darkhole-robustness --json``) on the same truth::

    .venv/bin/python scripts/lab_finetune.py --run local=runs/lab_gain10_local \\
        --baselines docs/lab_gain10_baselines.json --table docs/rl_lab_gain10.md \
        --plot docs/rl_lab_gain10.png

Exposures: every SAC interaction is one correction step, measured with the science frame
and the probe images (``1 + 2 n_pairs`` = 5 here), and every episode's reset measures the
flat DM once more, so a 5-step episode costs 6 measurements for 5 interactions. The held-out
evaluations are not counted (2 % of a run's exposures with 20 seeds every 1e4).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from stable_baselines3 import SAC

from darkhole_ros.commandline import CONFIG_FILES_HELP, OneLineParser
from darkhole_ros.optics import Bench, BenchConfig, config_from_dict, load_config
from darkhole_ros.outputs import check_output_file, pyplot, save_figure
from darkhole_ros.rl.config import rl_config_from_dict
from darkhole_ros.rl.diagnostics import MapError, actor_increment_weights, map_error, model_correcting_map
from darkhole_ros.rl.env import DarkHoleEnv
from darkhole_ros.rl.pipeline import read_run
from darkhole_ros.rl.training import latest_checkpoint, policy_contrasts
from darkhole_ros.wfsc import wfsc_config_from_dict

from .summary import truth_description

__all__ = ["ComparisonRow", "CurvePoint", "compare_with_baselines", "exposures_per_interaction",
           "fine_tuning_curve", "format_comparison", "format_fine_tuning_table", "lab_finetune_main",
           "plot_comparison_steps", "plot_fine_tuning"]


@dataclasses.dataclass(frozen=True)
class CurvePoint:
    """One held-out evaluation of a fine-tuning run.

    Attributes
    ----------
    interactions : int
        SAC interactions (correction steps on the bench) before it.
    exposures : int
        Bench exposures those interactions cost (module docstring).
    median : list of float
        Held-out median noiseless contrast per step (step 0: the aberration).
    map : MapError or None
        The actor's map at that checkpoint against the model-correcting one (``None``
        without a checkpoint or for a truth that does not move the DM).
    """

    interactions: int
    exposures: int
    median: list[float]
    map: MapError | None


def exposures_per_interaction(run: dict) -> float:
    """Bench exposures per SAC interaction of a run (``run.yaml``): ``(1 + 2 n_pairs)`` per
    measurement, ``steps + 1`` measurements per ``steps``-step episode."""
    wfsc = wfsc_config_from_dict(run["wfsc"])
    measurements = 1 + 2 * len(wfsc.pwp.probe_actuators)
    return measurements * (wfsc.steps + 1) / wfsc.steps


def _correcting_map(run: dict):
    """The map the run's actor should learn, or ``None``: no truth that moves the DM, a new
    truth each episode (no one map), or an EFC increment that is not the nominal model's."""
    bench = Bench(config_from_dict(run["bench"]))
    if (bench.truth_draw is None or bench.config.truth.seed < 0
            or rl_config_from_dict(run["rl"]).proposal != "nominal"):
        return None
    return model_correcting_map(bench)


def fine_tuning_curve(run_dir: Path) -> list[CurvePoint]:
    """The evaluations of a run folder (``eval.csv``, ``run.yaml``, ``checkpoints/``)."""
    run = read_run(run_dir)
    per_interaction = exposures_per_interaction(run)
    correcting = _correcting_map(run)
    with (run_dir / "eval.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    points = []
    for row in rows:
        interactions = int(row["sac_interactions"])
        checkpoint = run_dir / "checkpoints" / f"sac_{interactions}_steps.zip"
        error = None
        if correcting is not None and (interactions == 0 or checkpoint.is_file()):
            weights = (0 * correcting if interactions == 0
                       else actor_increment_weights(SAC.load(checkpoint, device="cpu")))
            error = map_error(weights, correcting)
        medians = [float(row[key]) for key in row if key.startswith("median_c")]
        points.append(CurvePoint(interactions, round(per_interaction * interactions), medians, error))
    return points


def format_fine_tuning_table(curves: dict[str, list[CurvePoint]], truth: str) -> str:
    """Markdown: one row per evaluation of each run."""
    steps = len(next(iter(curves.values()))[0].median)
    lines = [f"Bench: {truth}. Held-out median noiseless contrast per step; map error: the actor's map "
             "against the model-correcting one (1 = PWP+EFC, 0 = ideal), its diagonal slope and the "
             "off-diagonal weight (both relative to the needed diagonal).", "",
             "| run | interactions | exposures | " + " | ".join(f"step {t}" for t in range(1, steps))
             + " | map error | diag slope | off-diag |",
             "|---|---|---|" + "---|" * (steps - 1) + "---|---|---|"]
    for label, points in curves.items():
        for point in points:
            error = ("| | |" if point.map is None else
                     f"{point.map.relative:.2f} | {point.map.diagonal_slope:.2f} | "
                     f"{point.map.off_diagonal:.2f} |")
            lines.append(f"| {label} | {point.interactions} | {point.exposures} | "
                         + " | ".join(f"{value:.2g}" for value in point.median[1:]) + f" | {error}")
    return "\n".join(lines) + "\n"


def plot_fine_tuning(curves: dict[str, list[CurvePoint]], references: dict[str, tuple[float, int]],
                     path: Path, truth: str) -> None:
    """Held-out final-step median against SAC interactions (left) and against bench exposures
    (right, log), with ``references`` ``label -> (final median, exposures spent)`` as lines
    and marks."""
    figure, (by_interaction, by_exposure) = pyplot().subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for label, points in curves.items():
        final = [point.median[-1] for point in points]
        by_interaction.semilogy([point.interactions for point in points], final, "o-", markersize=3,
                                label=label)
        spent = [(point.exposures, value) for point, value in zip(points, final, strict=True)
                 if point.exposures]
        if spent:
            by_exposure.loglog(*zip(*spent, strict=True), "o-", markersize=3, label=label)
    for index, (label, (value, exposures)) in enumerate(references.items()):
        colour = f"C{len(curves) + index}"
        by_interaction.axhline(value, color=colour, linestyle="--", linewidth=1, label=label)
        by_exposure.axhline(value, color=colour, linestyle="--", linewidth=1)
        if exposures > 0:
            by_exposure.plot([exposures], [value], "s", color=colour)
    by_interaction.set_xlabel("SAC interactions")
    by_exposure.set_xlabel("bench exposures spent (training, calibration)")
    by_interaction.set_ylabel(f"held-out median contrast, step {len(points[0].median) - 1}")
    by_interaction.legend(fontsize=7)
    figure.suptitle(truth, fontsize=9)
    figure.tight_layout()
    for axes in (by_interaction, by_exposure):
        axes.grid(True, which="both", alpha=0.3)
    save_figure(figure, path, 100)


@dataclasses.dataclass(frozen=True)
class ComparisonRow:
    """One method on the lab bench: median and quartiles per step over the held-out seeds,
    and the bench exposures it spent before the episodes (calibration or training) and in
    each episode."""

    method: str
    median: list[float]
    q25: list[float]
    q75: list[float]
    prior_exposures: int
    loop_exposures: int


def _run_truth(run_dir: Path) -> str:
    return truth_description(config_from_dict(read_run(run_dir)["bench"]))


def _quartiles(contrast: np.ndarray) -> tuple[list[float], list[float], list[float]]:
    return tuple(np.percentile(contrast, q, axis=0).tolist() for q in (50, 25, 75))


def compare_with_baselines(baselines: dict, runs: dict[str, Path],
                           bench_config: BenchConfig | None = None) -> list[ComparisonRow]:
    """The robustness study's baselines (its JSON, one level) and each run's newest checkpoint,
    evaluated on the study's seeds in :class:`~darkhole_ros.rl.DarkHoleEnv`, as
    :class:`ComparisonRow`.

    ``bench_config``: evaluate the runs on this bench instead of their own (a policy trained
    on randomised truths, on a lab's bench); a run trained on other benches then cost none of
    this one's exposures (a run trained on a bench of this truth keeps its count). A run on
    the adaptive model's EFC increment (``rl.proposal: adaptive``) also gets the row of its untrained
    policy: the adaptive model with a fresh fit each episode.
    """
    rows = [ComparisonRow(result["baseline"], result["median"], result["q25"], result["q75"],
                          result["exposures"]["calibration"], result["exposures"]["loop_per_episode"])
            for result in baselines["results"]]
    steps = len(baselines["steps"]) - 1
    for label, run_dir in runs.items():
        run = read_run(run_dir)
        newest = latest_checkpoint(run_dir)
        if newest is None:
            raise ValueError(f"--run: {run_dir} has no checkpoint to compare")
        interactions = int(newest[0].stem.split("_")[1])
        rl, own_bench = rl_config_from_dict(run["rl"]), config_from_dict(run["bench"])
        wfsc = wfsc_config_from_dict(run["wfsc"]).replace(steps=steps)  # the baselines' episode length
        env = DarkHoleEnv(own_bench if bench_config is None else bench_config, wfsc, rl)
        snr, baseline_snr = env.bench.config.noise.snr, float(baselines["bench_config"]["noise"]["snr"])
        if snr != baseline_snr:
            raise ValueError(f"--baselines: measured at SNR {baseline_snr:g}, the run {run_dir} evaluates at "
                             f"SNR {snr:g} (its rl.snr or bench.noise.snr)")
        measurements = 1 + 2 * len(wfsc.pwp.probe_actuators)
        # deployed, the policy runs the PWP+EFC loop: the science frame at u_0, then a
        # measurement per step, the probes of the last state left out (as every baseline)
        per_episode = 1 + measurements * steps
        policies = {f"{label} ({interactions} interactions)": SAC.load(newest[0], device="cpu")}
        if rl.proposal == "adaptive":
            policies = {f"{label} untrained (adaptive model, fresh fit each episode)": None, **policies}
        elsewhere = (bench_config is not None
                     and truth_description(own_bench) != truth_description(bench_config))
        for name, model in policies.items():
            trained_here = 0 if model is None or elsewhere else interactions
            if model is not None and elsewhere:  # on other, simulated benches: none of this one's exposures
                name = name.replace(" interactions)", " interactions on other benches)")
            rows.append(ComparisonRow(name, *_quartiles(policy_contrasts(model, env, baselines["seeds"])),
                                      round(exposures_per_interaction(run) * trained_here), per_episode))
    return rows


def plot_comparison_steps(rows: Sequence[ComparisonRow], path: Path, truth: str) -> None:
    """Median contrast per step of every method, its quartile band shaded."""
    figure, axes = pyplot().subplots(figsize=(7, 4.2))
    for index, row in enumerate(rows):
        steps = range(len(row.median))
        colour = f"C{index % 10}"
        axes.semilogy(steps, row.median, "o-", color=colour, markersize=3, label=row.method)
        axes.fill_between(steps, row.q25, row.q75, color=colour, alpha=0.12)
    axes.set_xlabel("correction step")
    axes.set_ylabel("held-out dark-hole contrast (median, 25-75 %)")
    axes.set_title(truth or "the model's bench", fontsize=9)
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=6)
    figure.tight_layout()
    save_figure(figure, path, 100)


def format_comparison(rows: Sequence[ComparisonRow], truth: str, seeds: int) -> str:
    """Markdown: one row per method, median per step, the final step's quartiles, exposures."""
    steps = len(rows[0].median) - 1
    lines = [f"Bench: {truth}; {seeds} held-out seeds, median noiseless contrast per step.", "",
             "| method | " + " | ".join(f"step {t}" for t in range(1, steps + 1))
             + f" | step {steps} 25-75 % | exposures before (calibration, training) | per episode |",
             "|---|" + "---|" * steps + "---|---|---|"]
    for row in rows:
        lines.append(f"| {row.method} | " + " | ".join(f"{value:.2g}" for value in row.median[1:])
                     + f" | {row.q25[-1]:.2g}-{row.q75[-1]:.2g} | {row.prior_exposures} "
                     f"| {row.loop_exposures} |")
    return "\n".join(lines) + "\n"


def _references(path: Path, steps: int) -> tuple[dict[str, tuple[float, int]], str]:
    """``label -> (final median, calibration exposures)`` of a robustness JSON's one level."""
    data = json.loads(path.read_text())
    if len(data["levels"]) != 1:
        raise ValueError(f"--baselines: {path} holds levels {data['levels']}: give a study of the runs' "
                         "one level")
    if len(data["steps"]) != steps:
        raise ValueError(f"--baselines: {path} has {len(data['steps']) - 1} steps, the runs {steps - 1}")
    references = {result["baseline"]: (result["median"][-1], result["exposures"]["calibration"])
                  for result in data["results"]}
    return references, data["results"][0]["truth"]


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="darkhole-lab-finetune", description=__doc__.splitlines()[0])
    parser.add_argument("--run", nargs="+", required=True, metavar="LABEL=DIR",
                        help="fine-tuning run folders")
    parser.add_argument("--baselines", type=Path, help="robustness study JSON of the same truth and seeds")
    parser.add_argument("--bench-config", type=Path, nargs="+",
                        help="compare the runs on this bench, not their own (a randomised policy on a "
                             "lab's bench): " + CONFIG_FILES_HELP.format("bench"))
    parser.add_argument("--table", type=Path, help="markdown table (.md)")
    parser.add_argument("--plot", type=Path, help="figure of the fine-tuning curves (.png/.pdf/.svg)")
    parser.add_argument("--comparison-plot", type=Path, help="figure of the comparison with the baselines: "
                        "median and quartiles per step of every method (.png/.pdf/.svg)")
    return parser


def _runs(specs: Sequence[str]) -> dict[str, Path]:
    runs = {}
    for spec in specs:
        label, _, folder = spec.rpartition("=")
        folder = Path(folder)
        if not label or not (folder / "eval.csv").is_file() or not (folder / "run.yaml").is_file():
            raise ValueError(f"--run: {spec!r} is not LABEL=DIR of a run folder (eval.csv, run.yaml)")
        runs[label] = folder
    return runs


def lab_finetune_main(argv: list[str] | None = None) -> int:
    """``darkhole-lab-finetune``: the table and figure of the module docstring."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        runs = _runs(args.run)
        check_output_file(args.table, "--table", (".md",))
        check_output_file(args.plot, "--plot", (".png", ".pdf", ".svg"))
        check_output_file(args.comparison_plot, "--comparison-plot", (".png", ".pdf", ".svg"))
        if args.comparison_plot is not None and args.baselines is None:
            raise ValueError("--comparison-plot: needs --baselines")
        run_truths = {label: _run_truth(run) for label, run in runs.items()}
        bench = None if args.bench_config is None else load_config(args.bench_config)
        if bench is None and len(set(run_truths.values())) != 1:
            raise ValueError(f"--run: the runs are on different benches: {sorted(set(run_truths.values()))} "
                             "(compare them on one with --bench-config)")
        truth = next(iter(run_truths.values())) if bench is None else truth_description(bench)
        curves = {label: fine_tuning_curve(run) for label, run in runs.items()}
        steps = len(next(iter(curves.values()))[0].median)
        references = {}
        if args.baselines is not None:
            references, baseline_truth = _references(args.baselines, steps)
            if baseline_truth != truth:
                raise ValueError(f"--baselines: {args.baselines} is on the bench '{baseline_truth}', "
                                 f"the runs on '{truth}'")
        table = "\n".join(format_fine_tuning_table({label: curves[label] for label in curves
                                                     if run_truths[label] == run_truth}, run_truth)
                          for run_truth in dict.fromkeys(run_truths.values()))
        if args.baselines is not None:
            baselines = json.loads(args.baselines.read_text())
            rows = compare_with_baselines(baselines, runs, bench)
            table += "\n" + format_comparison(rows, truth, len(baselines["seeds"]))
    except (ValueError, OSError, KeyError) as error:
        parser.error(str(error))
    print(table, end="")
    if args.table is not None:
        args.table.write_text(table)
    if args.plot is not None:
        on_truth = all(run_truth == truth for run_truth in run_truths.values())
        plot_fine_tuning(curves, references if on_truth else {}, args.plot, " / ".join(dict.fromkeys(
            run_truths.values())))
    if args.comparison_plot is not None:
        plot_comparison_steps(rows, args.comparison_plot, truth)
    return 0
