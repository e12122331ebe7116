#!/usr/bin/env python3
"""Experiment runner: N episodes of one controller on matched aberrations.

    python scripts/evaluate.py --controller efc --episodes 100 --seed-start 0 \\
        --steps 5 --snr inf --out results/efc.json --plot results/efc.png
    python scripts/evaluate.py --compare results/efc.json results/perfect.json --plot cmp.png

Episode ``i`` uses seed ``seed_start + i`` for every controller, so the same seed gives
the same aberration (the paper's matched comparison). The JSON holds ``controller``,
``seeds``, ``steps`` (0..N), ``contrast`` (N+1 noiseless dark-hole contrasts per
episode, step 0 before correction), ``measured_contrast`` (from the science images),
``median``, ``q25``, ``q75`` per step, and the configuration used.

Controllers are a registry ``CONTROLLERS = {name: factory}``. A factory is called as
``factory(bench, wfsc_config, args)`` and returns an object with
``run(seed, steps, final_estimate) -> darkhole_ros.wfsc.EpisodeRecord``. To add a
controller (e.g. ``rl``), write a factory that returns such an object (it must call
``bench.reset(seed)`` first so that the seed fixes the aberration) and add it to the
registry; everything else (JSON, plots, FITS) works unchanged.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from darkhole_ros.experiments.summary import contrast_table
from darkhole_ros.optics import Bench, config_to_dict, load_config
from darkhole_ros.optics.config import CORONAGRAPH_MODELS
from darkhole_ros.wfsc import EpisodeRecord, WfscConfig, load_wfsc_config, run_episode


class Controller(Protocol):
    def run(self, seed: int, steps: int, final_estimate: bool) -> EpisodeRecord: ...


class WfscController:
    """PWP (or perfect-estimation) + EFC through :func:`darkhole_ros.wfsc.run_episode`."""

    def __init__(self, bench: Bench, config: WfscConfig, estimator: str) -> None:
        self.bench, self.config, self.estimator = bench, config, estimator

    def run(self, seed: int, steps: int, final_estimate: bool) -> EpisodeRecord:
        return run_episode(self.bench, self.estimator, seed, steps, self.config,
                           final_estimate=final_estimate)


CONTROLLERS: dict[str, Callable[[Bench, WfscConfig, argparse.Namespace], Controller]] = {
    "efc": lambda bench, config, args: WfscController(bench, config, "pwp"),
    "perfect": lambda bench, config, args: WfscController(bench, config, "perfect"),
    "rl": lambda bench, config, args: rl_controller(bench, config, args),
}


def rl_controller(bench: Bench, config: WfscConfig, args: argparse.Namespace) -> Controller:
    """SAC policy (``--policy``, default: the shipped one) on PWP + EFC observations."""
    from darkhole_ros.rl import PolicyController
    from darkhole_ros.rl.episode import PolicyEpisodes

    controller = PolicyController.load(args.policy)
    for line in controller.configuration_differences(bench.config, config):
        print(f"warning: not the policy's training set-up: {line}", file=sys.stderr)
    return PolicyEpisodes(bench, config, controller)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--controller", choices=sorted(CONTROLLERS), default="efc",
                        help="efc: PWP+EFC; perfect: EFC on the true field; rl: SAC policy")
    parser.add_argument("--policy", type=Path, help="rl: SB3 SAC zip (default: the shipped policy)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed-start", type=int, default=0)
    parser.add_argument("--steps", type=int, default=None, help="corrections per episode (config)")
    parser.add_argument("--snr", type=float, default=math.inf, help="dark-hole SNR; inf = noiseless")
    parser.add_argument("--bench-config", default="config/bench.yaml")
    parser.add_argument("--wfsc-config", default="config/wfsc.yaml")
    parser.add_argument("--probe-model", choices=("flat", "relinearised"), default=None)
    parser.add_argument("--coronagraph", choices=CORONAGRAPH_MODELS, help="bench.coronagraph.model (config)")
    parser.add_argument("--basis", choices=("all", "active"), help="bench.aberration.basis (config)")
    parser.add_argument("--out", type=Path, help="result JSON")
    parser.add_argument("--plot", type=Path, help="comparison figure (PNG)")
    parser.add_argument("--state-plot", type=Path, help="state figure of --state-episode")
    parser.add_argument("--state-episode", type=int, default=0, help="episode index for --state-plot")
    parser.add_argument("--save-fits", type=Path, metavar="DIR", help="write final frames as FITS")
    parser.add_argument("--compare", type=Path, nargs="+", help="only plot (and tabulate) these result JSONs")
    parser.add_argument("--table", type=Path, help="with --compare: markdown table of the results")
    parser.add_argument("--label", help="legend label (default: controller and SNR)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if not args.snr > 0:
        parser.error("--snr must be > 0 (inf for noiseless)")
    return args


def summarise(contrast: np.ndarray) -> dict[str, list[float]]:
    """Median and 25/75 % quantiles per step of ``(episodes, steps + 1)`` contrasts."""
    q25, median, q75 = np.quantile(contrast, [0.25, 0.5, 0.75], axis=0)
    return {"median": median.tolist(), "q25": q25.tolist(), "q75": q75.tolist()}


def progress(iterable, total: int, enabled: bool, description: str):
    if not enabled:
        return iterable
    from tqdm import tqdm
    return tqdm(iterable, total=total, desc=description, unit="episode", file=sys.stderr)


def run(args: argparse.Namespace) -> dict:
    changes = {"noise.snr": args.snr, "coronagraph.model": args.coronagraph, "aberration.basis": args.basis}
    changes = {name: value for name, value in changes.items() if value is not None}
    bench_config = load_config(args.bench_config).replace(**changes)
    config = load_wfsc_config(args.wfsc_config)
    if args.probe_model:
        config = config.replace(**{"pwp.probe_model": args.probe_model})
    steps = config.steps if args.steps is None else args.steps
    bench = Bench(bench_config)
    controller = CONTROLLERS[args.controller](bench, config, args)
    seeds = list(range(args.seed_start, args.seed_start + args.episodes))
    contrasts, measured = [], []
    for index, seed in progress(enumerate(seeds), len(seeds), not args.no_progress, args.controller):
        state_episode = args.state_plot is not None and index == args.state_episode
        record = controller.run(seed, steps, final_estimate=state_episode or args.save_fits is not None)
        contrasts.append(record.contrast.tolist())
        measured.append(record.measured_contrast.tolist())
        if state_episode:
            plot_state(bench, record, args.state_plot)
        if args.save_fits is not None:
            save_fits(bench, record, args.save_fits / f"{args.controller}_seed{seed:04d}.fits")
    label = args.label or f"{args.controller}, SNR {args.snr:g}"
    return {"controller": args.controller, "label": label, "snr": None if math.isinf(args.snr) else args.snr,
            "probe_model": config.pwp.probe_model, "seeds": seeds, "steps": list(range(steps + 1)),
            "contrast": contrasts, "measured_contrast": measured, **summarise(np.array(contrasts)),
            "wfsc_config": _plain(config), "bench_config": config_to_dict(bench_config)}


def _plain(config: WfscConfig) -> dict:
    import dataclasses
    return json.loads(json.dumps(dataclasses.asdict(config)))


def plot_comparison(results: list[dict], path: Path) -> None:
    """The paper's comparison figure: median markers, 25-75 % bars, log contrast."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figure, axes = plt.subplots(figsize=(6, 4))
    width = 0.5 / max(len(results), 1)
    for index, result in enumerate(results):
        steps = np.array(result["steps"]) + (index - (len(results) - 1) / 2) * width
        median, q25, q75 = (np.array(result[k]) for k in ("median", "q25", "q75"))
        axes.errorbar(steps, median, yerr=[median - q25, q75 - median], fmt="o", capsize=3,
                      label=result.get("label", result["controller"]))
    axes.set_yscale("log")
    episodes = sorted({len(result["contrast"]) for result in results})
    axes.set_title(f"median, bars 25-75 %; {'/'.join(map(str, episodes))} episodes", fontsize=9)
    axes.set_xlabel("correction step")
    axes.set_ylabel("mean dark-hole contrast")
    axes.set_xticks(results[0]["steps"])
    axes.grid(True, which="major", alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    plt.close(figure)


def residual_phase(bench: Bench, record: EpisodeRecord) -> np.ndarray:
    """Entrance phase plus DM phase at ``u_N``, piston removed over the pupil [rad]."""
    dm_phase = 2 * np.pi / bench.config.wavelength * bench.dm.surface(record.commands[-1])
    phase = record.entrance_phase + dm_phase
    inside = bench.pupil > 0
    return np.where(inside, phase - phase[inside].mean(), np.nan)


def plot_state(bench: Bench, record: EpisodeRecord, path: Path) -> None:
    """The paper's state figure (a)-(f) for one episode."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    final = record.final_estimate if record.final_estimate is not None else record.estimates[-1]
    inside = bench.pupil > 0
    panels = [
        ("(a) initial aberration [rad]", np.where(inside, record.entrance_phase, np.nan), None),
        ("(b) final residual phase [rad]", residual_phase(bench, record), None),
        ("(c) initial science frame", record.science_images[0], "log"),
        ("(d) final science frame", record.science_images[-1], "log"),
        ("(e) Re(final estimate)", np.where(bench.dark_hole, final.field.real, np.nan), None),
        ("(f) Im(final estimate)", np.where(bench.dark_hole, final.field.imag, np.nan), None),
    ]
    low = max(float(np.min(record.science_images[-1][bench.dark_hole])), 1e-14)
    high = float(record.science_images[0].max())
    figure, axes = plt.subplots(2, 3, figsize=(11, 6.5))
    for ax, (title, data, scale) in zip(axes.flat, panels, strict=True):
        norm = LogNorm(vmin=low, vmax=high) if scale == "log" else None
        shown = np.clip(data, low, None) if scale == "log" else data
        image = ax.imshow(shown, origin="lower", norm=norm, cmap="inferno" if scale else "RdBu_r")
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        figure.colorbar(image, ax=ax, fraction=0.046)
    figure.suptitle(f"seed {record.seed}, {record.controller} ({record.estimator}): contrast "
                    f"{record.contrast[0]:.2e} -> {record.contrast[-1]:.2e}", fontsize=10)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=90)
    plt.close(figure)


def save_fits(bench: Bench, record: EpisodeRecord, path: Path) -> None:
    """Final science image, field estimate (real, imaginary, valid) and DM commands."""
    from astropy.io import fits
    final = record.final_estimate if record.final_estimate is not None else record.estimates[-1]
    primary = fits.PrimaryHDU(record.science_images[-1].astype(np.float64))
    primary.header["SEED"] = record.seed
    primary.header["ESTIMAT"] = record.estimator
    primary.header["CONTROL"] = record.controller
    primary.header["CONTR0"] = (float(record.contrast[0]), "initial dark-hole contrast")
    primary.header["CONTRN"] = (float(record.contrast[-1]), "final dark-hole contrast")
    primary.header["BUNIT"] = "contrast"
    hdus = [primary,
            fits.ImageHDU(final.field.real, name="EST_REAL"),
            fits.ImageHDU(final.field.imag, name="EST_IMAG"),
            fits.ImageHDU(final.valid.astype(np.uint8), name="EST_VALID"),
            fits.ImageHDU(record.commands, name="DM_CMDS"),
            fits.ImageHDU(record.science_images, name="SCIENCE")]
    hdus[4].header["BUNIT"] = "m"
    path.parent.mkdir(parents=True, exist_ok=True)
    fits.HDUList(hdus).writeto(path, overwrite=True)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.compare:
        results = [json.loads(path.read_text()) for path in args.compare]
        if args.plot is None and args.table is None:
            raise SystemExit("--compare needs --plot or --table")
        if args.plot is not None:
            plot_comparison(results, args.plot)
        if args.table is not None:
            args.table.parent.mkdir(parents=True, exist_ok=True)
            args.table.write_text(contrast_table(results) + "\n")
        return 0
    result = run(args)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
    if args.plot is not None:
        plot_comparison([result], args.plot)
    medians = " ".join(f"{m:.2e}" for m in result["median"])
    print(f"{result['label']}: median contrast per step {medians}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
