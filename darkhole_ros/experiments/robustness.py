"""The bench is not the model (issues 13, 20): wavefront-control baselines against a perturbation level.

The variants a lab would run on the same perturbed bench and seeds:

- ``nominal``: estimator and controller on the nominal model (what the loop does today);
- ``calibrated``: on :meth:`Bench.calibrated_model`, the episode's true DM known exactly
  (the reference a perfectly calibrated model reaches);
- ``measured``: on a Jacobian measured on the bench (:func:`measure_jacobian`) around the
  state a nominal dig of the same aberration reached, then a fresh episode from a flat DM;
  it costs :func:`calibration_exposures` exposures per episode on top of the loop's. Its
  estimates keep the nominal probe model its columns were measured with (probe fields
  taken from the measured Jacobian instead left an unperturbed bench at 1.3e-10 against
  nominal's 1.1e-11 at step 5, 8 seeds; with the same probe model: 1.9e-11);
- ``adaptive``: PWP + EFC whose DM gains are fitted from the loop's own field changes
  (:mod:`darkhole_ros.wfsc.adaptive`), no calibration exposure; the fit carries over from
  episode to episode of a level, as on a lab's one DM;
- ``iefc``: implicit EFC (:mod:`darkhole_ros.wfsc.iefc`), calibrated once per bench on an
  aberration no evaluation seed draws (:data:`CALIBRATION_SEED`), so it needs one fixed
  true DM (``bench.truth.seed >= 0``) whenever the truth moves the DM.

Every PWP or iEFC step takes 5 exposures (4 probe images and the science frame), plus the
final frame: ``loop_exposures`` per episode.

Outputs (``darkhole-robustness``): the markdown table of medians, the final contrast against
the level (:func:`plot_robustness`), the contrast against the step with its quartile band,
one panel per level (:func:`plot_robustness_steps`), and every number as JSON
(:func:`robustness_json`: each baseline at each level, the contrast per step of every seed,
the exposures, the truth).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from darkhole_ros.config_schema import section_to_dict
from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.outputs import pyplot, save_figure
from darkhole_ros.wfsc import EFC, EpisodeRecord, PairwiseProbing, WfscConfig, run_episode, synthetic_model
from darkhole_ros.wfsc.adaptive import run_adaptive_episode
from darkhole_ros.wfsc.calibration import calibration_exposures, measure_jacobian

from .evaluation import CONTROLLERS, Runner, RunnerFactory, RunnerOptions, summarise
from .summary import truth_description

__all__ = ["PERTURBATIONS", "BASELINES", "BASELINE_CHOICES", "RUNNERS", "RobustnessRow", "base_truth",
           "robustness_levels", "robustness_study", "format_robustness_table", "plot_robustness",
           "plot_robustness_steps", "robustness_json", "robustness_main"]

# name -> (unit of the level, dotted truth fields set from a level)
PERTURBATIONS: dict[str, tuple[str, Callable[[float, Bench], dict]]] = {
    "dm_shift": ("pitch along x", lambda level, b: {"truth.dm_shift_px": (level * b.dm.pitch_px, 0.0)}),
    "dm_rotation": ("deg", lambda level, b: {"truth.dm_rotation_deg": level}),
    "dm_magnification": ("relative pitch error", lambda level, b: {"truth.dm_magnification": 1.0 + level}),
    "gain": ("rms relative gain error", lambda level, b: {"truth.gain_rms": level}),
    "coupling": ("true coupling", lambda level, b: {"truth.dm_coupling": level}),
    "drift": ("rad rms per step", lambda level, b: {"truth.drift_rms": level}),
    "phase_step": ("rad error of the FQPM's pi step", lambda level, b: {"truth.fqpm_phase_error": level}),
    "jitter": ("lambda/D rms tip-tilt per exposure", lambda level, b: {"truth.jitter_rms": level}),
}
BASELINES = ("nominal", "calibrated", "measured", "adaptive", "iefc")  # the study's default
LAB_TRUTH_SEED = 424242  # the study's one true DM (issue 20's measurements use it too)


@dataclasses.dataclass(frozen=True)
class RobustnessRow:
    """One baseline at one level: its noiseless contrast per step, median over seeds and per seed.

    Attributes
    ----------
    perturbation : str
    level : float
    baseline : str
    median : list of float
        Median over the seeds, per step.
    calibration_exposures : int
        Exposures every calibration of this level's episodes took together.
    loop_exposures : int
        Exposures per episode.
    seeds : list of int
    contrast : list of list of float
        ``contrast[i][t]``: seed ``seeds[i]`` at step ``t``.
    truth : str
        How the level's bench differs from its model (:func:`truth_description`).
    """

    perturbation: str
    level: float
    baseline: str
    median: list[float]
    calibration_exposures: int
    loop_exposures: int
    seeds: list[int] = dataclasses.field(default_factory=list)
    contrast: list[list[float]] = dataclasses.field(default_factory=list)
    truth: str = ""


def _calibrated(bench: Bench, config: WfscConfig, options: RunnerOptions) -> Runner:
    """PWP + EFC on :meth:`Bench.calibrated_model`: the episode's true DM known exactly."""
    def run(seed: int, steps: int, final: bool) -> EpisodeRecord:
        bench.reset(seed=seed)
        model = bench.calibrated_model()
        return run_episode(bench, "pwp", seed, steps, config, pwp=PairwiseProbing(model, config.pwp),
                           efc=EFC(model, config.efc))
    return Runner(run)


def _measured(bench: Bench, config: WfscConfig, options: RunnerOptions) -> Runner:
    """PWP + EFC on a Jacobian measured around the state a nominal dig of the same aberration
    reached, then a fresh episode from a flat DM."""
    def run(seed: int, steps: int, final: bool) -> EpisodeRecord:
        dug = run_episode(bench, "pwp", seed, steps, config)
        model = synthetic_model(bench.config)
        jacobian = measure_jacobian(bench, PairwiseProbing(model, config.pwp), config.pwp.probe_amplitude,
                                    dug.commands[-1])
        return run_episode(bench, "pwp", seed, steps, config, pwp=PairwiseProbing(model, config.pwp),
                           efc=EFC(model, config.efc, jacobian))
    return Runner(run, calibration_per_episode=calibration_exposures(bench.n_actuators))


def _adaptive_fresh(bench: Bench, config: WfscConfig, options: RunnerOptions) -> Runner:
    """The adaptive model with a new fit each episode."""
    return Runner(lambda seed, steps, final: run_adaptive_episode(bench, seed, steps, config))


# baseline -> its runner on a level's bench; nominal, adaptive and iefc are darkhole-evaluate's
# efc, adaptive and iefc (:data:`darkhole_ros.experiments.evaluation.CONTROLLERS`). adaptive_fresh:
# the adaptive model with a new fit each episode (no calibration, no memory of earlier episodes;
# ``adaptive`` carries one fit over the study's episodes, as a lab's one DM)
RUNNERS: dict[str, RunnerFactory] = {
    "nominal": CONTROLLERS["efc"].runner,
    "calibrated": _calibrated,
    "measured": _measured,
    "adaptive": CONTROLLERS["adaptive"].runner,
    "iefc": CONTROLLERS["iefc"].runner,
    "adaptive_fresh": _adaptive_fresh,
}
BASELINE_CHOICES = tuple(RUNNERS)


def robustness_levels(config: BenchConfig, wfsc: WfscConfig, perturbation: str, levels: Sequence[float],
                      seeds: Sequence[int], steps: int = 5, baselines: Sequence[str] = BASELINES,
                      progress: bool = False) -> Iterator[list[RobustnessRow]]:
    """The rows of one level at a time (each baseline's median contrast per step), level by level.

    ``config`` is the base bench: each level sets the perturbation's truth fields on it and
    keeps its other truth (named by :func:`base_truth`).

    Raises
    ------
    ValueError
        On an unknown perturbation or baseline, or a level the bench configuration refuses.
    """
    if perturbation not in PERTURBATIONS:
        raise ValueError(f"perturbation: must be one of {sorted(PERTURBATIONS)}, got {perturbation!r}")
    unknown = [b for b in baselines if b not in BASELINE_CHOICES]
    if unknown:
        raise ValueError(f"baseline: must be among {BASELINE_CHOICES}, got {unknown[0]!r}")
    fields = PERTURBATIONS[perturbation][1]
    reference = Bench(config.nominal())
    benches = [Bench(config.replace(**fields(level, reference))) for level in levels]  # every level checked
    iterator = zip(levels, benches, strict=True)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, total=len(benches), desc=perturbation, unit="level", file=sys.stderr)
    for level, bench in iterator:
        rows = []
        runners = [(baseline, RUNNERS[baseline](bench, wfsc, RunnerOptions(who=f"baseline {baseline}")))
                   for baseline in baselines]  # all set up (iEFC calibrated) before the first episode
        for baseline, runner in runners:
            contrast = np.array([runner.run(seed, steps, False).contrast for seed in seeds])
            cost = runner.calibration_exposures + runner.calibration_per_episode * len(seeds)
            median = np.median(contrast, axis=0).tolist()
            rows.append(RobustnessRow(perturbation, float(level), baseline, median, cost, 5 * steps + 1,
                                      list(seeds), contrast.tolist(), truth_description(bench.config)))
        yield rows


def robustness_study(config: BenchConfig, wfsc: WfscConfig, perturbation: str, levels: Sequence[float],
                     seeds: Sequence[int], steps: int = 5, baselines: Sequence[str] = BASELINES,
                     progress: bool = False) -> list[RobustnessRow]:
    """Each baseline's median contrast per step at each level of ``perturbation``
    (:func:`robustness_levels`, all levels)."""
    return [row for rows in robustness_levels(config, wfsc, perturbation, levels, seeds, steps, baselines,
                                              progress) for row in rows]


def base_truth(config: BenchConfig, perturbation: str) -> str:
    """The base bench's truth besides the perturbed fields (``""``: level 0 is the model)."""
    reference = Bench(config.nominal())
    perturbed = [name.removeprefix("truth.") for name in PERTURBATIONS[perturbation][1](0.0, reference)]
    return truth_description(config, leave_out=[*perturbed, "seed"])  # the title names the seed


def _drawn(truth_seed: int) -> str:
    return (f"one true DM for every episode (bench.truth.seed {truth_seed})" if truth_seed >= 0
            else "a true DM drawn per episode")


def format_robustness_table(rows: Sequence[RobustnessRow], seeds: int, truth: str = "",
                            truth_seed: int = -1) -> str:
    """Markdown: one row per level and baseline, median contrast per step.

    ``truth`` is the base bench's other truth (:func:`base_truth`): named in the title and
    at level 0, which is then not the model.
    """
    steps = len(rows[0].median)
    unit = PERTURBATIONS[rows[0].perturbation][0]
    on = f"; every level on a bench whose truth also has {truth}" if truth else ""
    lines = [f"{rows[0].perturbation} ({unit}), median of {seeds} seeds, {_drawn(truth_seed)}{on}",
             "",
             "| level | baseline | calibration exposures (all episodes) | loop exposures per episode | "
             + " | ".join(f"step {s}" for s in range(steps)) + " |",
             "|---|---|---|---|" + "---|" * steps]
    for row in rows:
        values = " | ".join(f"{value:.2g}" for value in row.median)
        level = f"{row.level:g} (not the model: {truth})" if truth and row.level == 0 else f"{row.level:g}"
        lines.append(f"| {level} | {row.baseline} | {row.calibration_exposures} | {row.loop_exposures} "
                     f"| {values} |")
    return "\n".join(lines)


def plot_robustness(rows: Sequence[RobustnessRow], path: Path, seeds: int, truth: str = "",
                    truth_seed: int = -1) -> None:
    """Final contrast against perturbation level, one curve per baseline (``truth``: the base's, titled)."""
    plt = pyplot()
    figure, axes = plt.subplots(figsize=(6, 4))
    for baseline in dict.fromkeys(row.baseline for row in rows):
        chosen = [row for row in rows if row.baseline == baseline]
        axes.semilogy([r.level for r in chosen], [r.median[-1] for r in chosen], "o-", label=baseline)
    axes.set_xlabel(f"{rows[0].perturbation} [{PERTURBATIONS[rows[0].perturbation][0]}]")
    axes.set_ylabel(f"final dark-hole contrast (step {len(rows[0].median) - 1})")
    also = f"\nbase truth: {truth}" if truth else ""
    axes.set_title(f"wavefront control on a perturbed bench: median of {seeds} seeds,\n"
                   f"{_drawn(truth_seed)}{also}", fontsize=9)
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    save_figure(figure, path, 100)


def plot_robustness_steps(rows: Sequence[RobustnessRow], path: Path, truth: str = "",
                          truth_seed: int = -1) -> None:
    """Contrast against step, one panel per level, one line per baseline (median of the seeds)
    with its 25-75 % band; each panel titled with its level's truth, the figure with how the
    truth was drawn and the base bench's other truth (``truth``: :func:`base_truth`)."""
    plt = pyplot()
    levels = list(dict.fromkeys(row.level for row in rows))
    figure, panels = plt.subplots(1, len(levels), figsize=(3.6 * len(levels) + 0.6, 4), sharey=True,
                                  squeeze=False)
    baselines = dict.fromkeys(row.baseline for row in rows)
    colours = {baseline: f"C{index}" for index, baseline in enumerate(baselines)}
    for axes, level in zip(panels[0], levels, strict=True):
        for row in (r for r in rows if r.level == level):
            spread = summarise(np.array(row.contrast))
            steps = np.arange(len(row.median))
            axes.semilogy(steps, spread["median"], "o-", color=colours[row.baseline], label=row.baseline,
                          markersize=3)
            axes.fill_between(steps, spread["q25"], spread["q75"], color=colours[row.baseline], alpha=0.15)
        level_truth = next(r.truth for r in rows if r.level == level) or "the model"
        axes.set_title(f"{rows[0].perturbation} {level:g}\ntruth: {level_truth}", fontsize=8)
        axes.set_xlabel("correction step")
        axes.set_xticks(np.arange(len(rows[0].median)))
        axes.grid(True, alpha=0.3)
    panels[0][0].set_ylabel("noiseless dark-hole contrast")
    panels[0][0].legend(fontsize=7)
    also = f"; base truth: {truth}" if truth else ""
    figure.suptitle(f"median and 25-75 % of {len(rows[0].seeds)} seeds, {_drawn(truth_seed)}{also}",
                    fontsize=9)
    figure.tight_layout()
    save_figure(figure, path, 100)


def robustness_json(rows: Sequence[RobustnessRow], config: BenchConfig, wfsc: WfscConfig, truth: str = "",
                    truth_seed: int = -1) -> dict:
    """Every number of a study as a JSON-ready mapping.

    ``results`` holds one entry per level and baseline: the level's truth, the exposures
    (``calibration`` over all episodes, ``loop_per_episode``, ``loop`` over all episodes and
    ``total``), the median and 25/75 % quantiles per step and ``contrast[i][t]`` of every
    seed. ``truth`` says how the true DM was drawn and what the base bench (``config``)
    adds to every level (:func:`base_truth`).
    """
    perturbation = rows[0].perturbation
    seeds = rows[0].seeds
    results = []
    for row in rows:
        loop = row.loop_exposures * len(row.seeds)
        results.append({"level": row.level, "baseline": row.baseline, "truth": row.truth,
                        "exposures": {"calibration": row.calibration_exposures,
                                      "loop_per_episode": row.loop_exposures, "loop": loop,
                                      "total": row.calibration_exposures + loop},
                        **summarise(np.array(row.contrast)), "contrast": row.contrast})
    return {"perturbation": perturbation, "unit": PERTURBATIONS[perturbation][0],
            "levels": list(dict.fromkeys(row.level for row in rows)),
            "baselines": list(dict.fromkeys(row.baseline for row in rows)), "seeds": seeds,
            "steps": list(range(len(rows[0].median))),
            "truth": {"seed": truth_seed, "drawn": _drawn(truth_seed), "base": truth},
            "results": results, "bench_config": section_to_dict(config), "wfsc_config": section_to_dict(wfsc)}


def _parser() -> argparse.ArgumentParser:
    from darkhole_ros.commandline import CONFIG_FILES_HELP, OneLineParser

    parser = OneLineParser(prog="darkhole-robustness",
                           description="PWP+EFC baselines on a bench that is not its model (issue 13)")
    parser.add_argument("--perturbation", choices=sorted(PERTURBATIONS), required=True)
    parser.add_argument("--levels", type=float, nargs="+", required=True)
    parser.add_argument("--seeds", type=int, default=12, help="seeds 0..N-1")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--baselines", nargs="+", choices=BASELINE_CHOICES, default=list(BASELINES))
    parser.add_argument("--wfsc-config", type=Path, nargs="+", help=CONFIG_FILES_HELP.format("wfsc"))
    parser.add_argument("--bench-config", type=Path, nargs="+", help=CONFIG_FILES_HELP.format("bench"))
    parser.add_argument("--truth-seed", type=int, default=LAB_TRUTH_SEED,
                        help=f"bench.truth.seed of every level: one true DM for every episode, as a lab has "
                             f"(default {LAB_TRUTH_SEED}); -1: a new one each episode (iefc then refused)")
    parser.add_argument("--table", type=Path, help="markdown table (.md)")
    parser.add_argument("--plot", type=Path, help="final contrast against the level (.png/.pdf/.svg)")
    parser.add_argument("--step-plot", type=Path, help="contrast against the step with its quartile band, "
                                                        "a panel per level (.png/.pdf/.svg)")
    parser.add_argument("--json", type=Path,
                        help="every number: per level and baseline, per seed and step (.json)")
    return parser


def _write(rows: list[RobustnessRow], args: argparse.Namespace, truth: str, config: BenchConfig,
           wfsc: WfscConfig) -> None:
    from darkhole_ros.outputs import write_json

    table = format_robustness_table(rows, args.seeds, truth, args.truth_seed)
    print(table)
    if args.table is not None:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        args.table.write_text(table + "\n")
    if args.plot is not None:
        plot_robustness(rows, args.plot, args.seeds, truth, args.truth_seed)
    if args.step_plot is not None:
        plot_robustness_steps(rows, args.step_plot, truth, args.truth_seed)
    if args.json is not None:
        write_json(args.json, robustness_json(rows, config, wfsc, truth, args.truth_seed))


def robustness_main(argv: list[str] | None = None) -> int:
    """``darkhole-robustness`` / ``scripts/robustness.py``: table, figures and JSON of one perturbation.

    Ctrl-C keeps the levels that finished: they are written, one line says so, status 130.
    """
    from darkhole_ros.commandline import check_seeds
    from darkhole_ros.optics import load_config
    from darkhole_ros.outputs import FIGURE_SUFFIXES, check_new_result, check_output_file
    from darkhole_ros.wfsc import load_wfsc_config

    parser = _parser()
    args = parser.parse_args(argv)
    rows: list[RobustnessRow] = []
    try:
        if args.seeds < 1 or args.steps < 1:
            raise ValueError("--seeds and --steps: must be >= 1")
        check_seeds(0, args.seeds, "--seeds")
        check_output_file(args.table, "--table", (".md",))
        check_output_file(args.plot, "--plot", FIGURE_SUFFIXES)
        check_output_file(args.step_plot, "--step-plot", FIGURE_SUFFIXES)
        check_output_file(args.json, "--json", (".json",))
        check_new_result(args.json, "--json")
        config = load_config(args.bench_config).replace(**{"truth.seed": args.truth_seed})
        wfsc = load_wfsc_config(args.wfsc_config)
        truth = base_truth(config, args.perturbation)
        for level_rows in robustness_levels(config, wfsc, args.perturbation, args.levels,
                                            range(args.seeds), args.steps, args.baselines, progress=True):
            rows += level_rows
    except ValueError as error:
        parser.error(str(error))
    except KeyboardInterrupt:
        if rows:
            _write(rows, args, truth, config, wfsc)
        finished = len({row.level for row in rows})
        print(f"darkhole-robustness: interrupted: kept the {finished} finished level(s) of {len(args.levels)}"
              + ("" if rows else ", nothing written"), file=sys.stderr)
        return 130
    _write(rows, args, truth, config, wfsc)
    return 0
