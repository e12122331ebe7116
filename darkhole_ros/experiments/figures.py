"""Figures a wavefront-control scientist expects: contrast per step, and one episode's state."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from darkhole_ros.optics import Bench
from darkhole_ros.outputs import pyplot, save_figure
from darkhole_ros.wfsc import EpisodeRecord

from .summary import result_name, truth_description

__all__ = ["plot_comparison", "plot_state", "residual_phase"]

def plot_comparison(results: list[dict], path: Path) -> None:
    """The paper's comparison figure: median per step, bars from the 25 to the 75 % quantile."""
    plt = pyplot()
    figure, axes = plt.subplots(figsize=(6, 4))
    width = 0.5 / max(len(results), 1)
    for index, result in enumerate(results):
        steps = np.array(result["steps"]) + (index - (len(results) - 1) / 2) * width
        median, q25, q75 = (np.array(result[k]) for k in ("median", "q25", "q75"))
        axes.errorbar(steps, median, yerr=[median - q25, q75 - median], fmt="o", capsize=3,
                      label=result_name(result))
    axes.set_yscale("log")
    episodes = sorted({len(result["contrast"]) for result in results})
    axes.set_title(f"median, bars 25-75 %; {'/'.join(map(str, episodes))} episodes", fontsize=9)
    axes.set_xlabel("correction step")
    axes.set_ylabel("mean dark-hole contrast")
    axes.set_xticks(results[0]["steps"])
    axes.grid(True, which="major", alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    save_figure(figure, path, 100)


def residual_phase(bench: Bench, record: EpisodeRecord) -> np.ndarray:
    """Entrance phase plus DM phase at ``u_N``, piston removed over the pupil [rad] (NaN outside)."""
    dm_phase = 2 * np.pi / bench.config.wavelength * bench.dm.surface(record.commands[-1])
    phase = record.entrance_phase + dm_phase
    inside = bench.pupil > 0
    return np.where(inside, phase - phase[inside].mean(), np.nan)


def _centred(axes, figure, data: np.ndarray, title: str, unit: str, extent, label: str) -> None:
    """Diverging map centred on 0 (symmetric limits)."""
    limit = float(np.nanmax(np.abs(data))) or 1.0
    image = axes.imshow(data, origin="lower", cmap="RdBu_r", vmin=-limit, vmax=limit, extent=extent)
    axes.set_title(title, fontsize=9)
    axes.set_xlabel(label, fontsize=8)
    figure.colorbar(image, ax=axes, fraction=0.046, label=unit)


def plot_state(bench: Bench, record: EpisodeRecord, path: Path) -> None:
    """One episode, the paper's state figure plus the DM and the contrast curve.

    Top: (a) entrance aberration, (b) final residual phase, (c) final DM surface, (d)
    contrast per step; bottom: (e) initial and (f) final science frames on one log scale,
    (g, h) real and imaginary parts of the final field estimate, in lambda/D with the dark
    hole outlined.
    """
    plt = pyplot()
    from matplotlib.colors import LogNorm

    final = record.final_estimate if record.final_estimate is not None else record.estimates[-1]
    inside = bench.pupil > 0
    pupil_extent = (-0.5, 0.5, -0.5, 0.5)
    half = bench.dark_hole.shape[0] / (2 * bench.config.detector.sampling)
    focal_extent = (-half, half, -half, half)
    figure, axes = plt.subplots(2, 4, figsize=(15, 7))
    (a, b, c, d), (e, f, g, h) = axes
    _centred(a, figure, np.where(inside, record.entrance_phase, np.nan), "(a) entrance aberration", "rad",
             pupil_extent, "x / D")
    _centred(b, figure, residual_phase(bench, record), "(b) final residual phase", "rad", pupil_extent,
             "x / D")
    surface = np.where(inside, bench.dm.surface(record.commands[-1]) * 1e9, np.nan)
    _centred(c, figure, surface, f"(c) final DM surface ({len(record.commands) - 1} steps)", "nm OPD",
             pupil_extent, "x / D")
    d.semilogy(np.arange(len(record.contrast)), record.contrast, "o-", label="noiseless")
    d.semilogy(np.arange(len(record.measured_contrast)), record.measured_contrast, "x--", label="measured")
    d.set_title("(d) dark-hole contrast", fontsize=9)
    d.set_xlabel("correction step", fontsize=8)
    d.grid(True, alpha=0.3)
    d.legend(fontsize=8)
    low = max(float(np.min(record.science_images[-1][bench.dark_hole])), 1e-14)
    norm = LogNorm(vmin=low, vmax=float(record.science_images[0].max()))
    for ax, frame, title in ((e, record.science_images[0], "(e) initial science frame"),
                             (f, record.science_images[-1], "(f) final science frame")):
        image = ax.imshow(np.clip(frame, low, None), origin="lower", norm=norm, cmap="inferno",
                          extent=focal_extent)
        figure.colorbar(image, ax=ax, fraction=0.046, label="contrast")
        ax.set_title(title, fontsize=9)
    for ax, part, title in ((g, final.field.real, "(g) Re(final estimate)"),
                            (h, final.field.imag, "(h) Im(final estimate)")):
        _centred(ax, figure, np.where(bench.dark_hole, part, np.nan), title, "sqrt(contrast)", focal_extent,
                 "x [lambda/D]")
    for ax in (e, f, g, h):
        ax.contour(bench.dark_hole.astype(float), levels=[0.5], colors="cyan", linewidths=0.8,
                   extent=focal_extent, origin="lower")
        ax.set_xlabel("x [lambda/D]", fontsize=8)
    truth = truth_description(bench.config)
    figure.suptitle(f"seed {record.seed}, {record.controller} ({record.estimator}), "
                    f"{bench.config.coronagraph.model} coronagraph{f', truth: {truth}' if truth else ''}: "
                    "dark-hole contrast "
                    f"{record.contrast[0]:.2e} -> {record.contrast[-1]:.2e}", fontsize=10)
    figure.tight_layout()
    save_figure(figure, path, 90)
