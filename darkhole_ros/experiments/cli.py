"""Command lines of the in-process experiments (console scripts and ``scripts/*.py``).

Every argument and output path is checked before any work; a user error is one line
naming the argument or configuration field, exit status 2, nothing written. An interrupt
(Ctrl-C) keeps the finished episodes: they are written, and the status is 130.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from darkhole_ros import roster
from darkhole_ros.commandline import CONFIG_FILES_HELP, OneLineParser, check_episodes, check_policy
from darkhole_ros.optics import load_config
from darkhole_ros.optics.config import ABERRATION_BASES, CORONAGRAPH_MODELS
from darkhole_ros.outputs import (
    FIGURE_SUFFIXES,
    check_new_result,
    check_output_dir,
    check_output_file,
    write_json,
)
from darkhole_ros.wfsc import load_wfsc_config
from darkhole_ros.wfsc.config import PROBE_MODELS

from .evaluation import CONTROLLERS, RESULT_KEYS, evaluate
from .figures import plot_comparison, plot_state
from .outputs import read_results, save_fits
from .summary import contrast_table, step_table

__all__ = ["evaluate_main"]

INTERRUPTED = 130


def _evaluate_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="darkhole-evaluate",
        description="N in-process episodes of one controller on matched aberrations (seed i = episode i).")
    parser.add_argument("--controller", choices=sorted(CONTROLLERS), default="efc",
                        help="; ".join(f"{name}: {choice.label}" + (" (also over ROS: run_loop)"
                                                                     if name in roster.CONTROLLERS else "")
                                       for name, choice in CONTROLLERS.items()))
    parser.add_argument("--policy", type=Path, help="rl: SB3 SAC zip (default: the shipped policy)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed-start", type=int, default=0)
    parser.add_argument("--steps", type=int, default=None,
                        help="corrections per episode (default: wfsc.steps)")
    parser.add_argument("--snr", type=float, default=math.inf, help="dark-hole SNR; inf = noiseless")
    parser.add_argument("--bench-config", type=Path, nargs="+", help=CONFIG_FILES_HELP.format("bench"))
    parser.add_argument("--wfsc-config", type=Path, nargs="+", help=CONFIG_FILES_HELP.format("wfsc"))
    parser.add_argument("--probe-model", choices=PROBE_MODELS, default=None)
    parser.add_argument("--coronagraph", choices=CORONAGRAPH_MODELS, help="bench.coronagraph.model")
    parser.add_argument("--basis", choices=ABERRATION_BASES, help="bench.aberration.basis")
    parser.add_argument("--out", type=Path, help="result JSON")
    parser.add_argument("--plot", type=Path, help="contrast-per-step figure (.png/.pdf/.svg)")
    parser.add_argument("--state-plot", type=Path, help="state figure of --state-episode (.png/.pdf/.svg)")
    parser.add_argument("--state-episode", type=int, default=0, help="episode index for --state-plot")
    parser.add_argument("--save-fits", type=Path, metavar="DIR",
                        help="write each episode's final frames as FITS")
    parser.add_argument("--compare", type=Path, nargs="+", help="only plot and tabulate these result JSONs")
    parser.add_argument("--table", type=Path, help="with --compare: markdown table of the results (.md)")
    parser.add_argument("--label", help="legend label (default: controller and SNR)")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def _check_evaluate_args(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` naming the first bad argument."""
    check_output_file(args.plot, "--plot", FIGURE_SUFFIXES)
    check_output_file(args.table, "--table", (".md",))
    if args.compare:
        if args.plot is None and args.table is None:
            raise ValueError("--compare: needs --plot or --table")
        return
    if args.table is not None:
        raise ValueError("--table: only with --compare (a run prints its own table)")
    check_episodes(args.episodes, args.seed_start, args.steps)
    if not args.snr > 0:
        raise ValueError(f"--snr: must be > 0 (inf for noiseless), got {args.snr}")
    if args.state_plot is not None and not 0 <= args.state_episode < args.episodes:
        raise ValueError(f"--state-episode: must be in [0, {args.episodes}), got {args.state_episode}")
    check_policy(args.policy, args.controller)
    if not CONTROLLERS[args.controller].estimates:
        for given, flag in ((args.state_plot, "--state-plot"), (args.save_fits, "--save-fits")):
            if given is not None:
                raise ValueError(f"{flag}: shows a field estimate, which --controller {args.controller} "
                                 "does not make")
    check_output_file(args.out, "--out", (".json",))
    check_new_result(args.out, "--out")
    check_output_file(args.state_plot, "--state-plot", FIGURE_SUFFIXES)
    check_output_dir(args.save_fits, "--save-fits")


def _compare(args: argparse.Namespace) -> int:
    results = read_results(args.compare, RESULT_KEYS)
    if args.plot is not None:
        plot_comparison(results, args.plot)
        print(f"figure: {args.plot}")
    table = contrast_table(results)
    if args.table is not None:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        args.table.write_text(table + "\n")
        print(f"table: {args.table}")
    print(table)
    return 0


def _run(args: argparse.Namespace) -> int:
    changes = {"noise.snr": args.snr, "coronagraph.model": args.coronagraph, "aberration.basis": args.basis}
    bench_config = load_config(args.bench_config).replace(
        **{name: value for name, value in changes.items() if value is not None})
    wfsc_config = load_wfsc_config(args.wfsc_config)
    if args.probe_model:
        wfsc_config = wfsc_config.replace(**{"pwp.probe_model": args.probe_model})

    def keep_outputs(index, record, bench) -> None:
        if args.state_plot is not None and index == args.state_episode:
            plot_state(bench, record, args.state_plot)
        if args.save_fits is not None:
            save_fits(bench, record, args.save_fits / f"{args.controller}_seed{record.seed:04d}.fits")

    wants_estimate = args.save_fits is not None
    result = evaluate(bench_config, wfsc_config, args.controller,
                      range(args.seed_start, args.seed_start + args.episodes), args.steps,
                      policy=args.policy, label=args.label,
                      final_estimate_of=lambda index: wants_estimate or index == args.state_episode,
                      on_episode=keep_outputs, progress=not args.no_progress)
    if not result["contrast"]:
        print("interrupted before the first episode finished: nothing written", file=sys.stderr)
        return INTERRUPTED
    if args.out is not None:
        write_json(args.out, result)
    if args.plot is not None:
        plot_comparison([result], args.plot)
    print(step_table(result))
    outputs = (args.out, args.plot, args.state_plot, args.save_fits)
    written = [str(path) for path in outputs if path is not None]
    if written:
        print("wrote " + ", ".join(written))
    if result.get("aborted"):
        print(f"interrupted: kept the {len(result['contrast'])} finished episodes", file=sys.stderr)
        return INTERRUPTED
    return 0


def evaluate_main(argv: list[str] | None = None) -> int:
    """``darkhole-evaluate`` / ``scripts/evaluate.py``: returns the exit status."""
    parser = _evaluate_parser()
    args = parser.parse_args(argv)
    try:
        _check_evaluate_args(args)
        return _compare(args) if args.compare else _run(args)
    except ValueError as error:
        parser.error(str(error))
    return 2  # unreachable: parser.error exits


if __name__ == "__main__":
    sys.exit(evaluate_main())
