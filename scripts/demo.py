#!/usr/bin/env python3
"""Simulate the paper's bench for one seed: print the dark-hole contrast and draw the
entrance phase and the coronagraphic image (log scale, dark hole outlined)."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from darkhole_ros.optics import Bench, load_config  # noqa: E402


def draw_bench(bench: Bench, image: np.ndarray, path: Path) -> None:
    """Two panels: entrance phase [rad] and log10 contrast with the dark hole outlined."""
    sampling = bench.config.detector.sampling
    half = image.shape[0] / (2 * sampling)
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4.2))
    phase = np.where(bench.pupil > 0, bench.entrance_phase, np.nan)
    shown = left.imshow(phase, origin="lower", cmap="RdBu_r")
    left.set_title("Entrance phase [rad]")
    figure.colorbar(shown, ax=left)
    extent = (-half, half, -half, half)
    shown = right.imshow(np.log10(np.clip(image, 1e-14, None)), origin="lower", extent=extent,
                         cmap="inferno")
    right.contour(bench.dark_hole.astype(float), levels=[0.5], colors="cyan", extent=extent,
                  origin="lower")
    right.set_title(f"Coronagraphic image, DH mean {bench.contrast(image):.2e}")
    right.set_xlabel("x [lambda/D]")
    right.set_ylabel("y [lambda/D]")
    figure.colorbar(shown, ax=right, label="log10 contrast")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", default="config/bench.yaml")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("results/demo"))
    args = parser.parse_args()
    bench = Bench(load_config(args.config))
    bench.reset(seed=args.seed)
    image = bench.image(np.zeros(bench.n_actuators))
    args.out.mkdir(parents=True, exist_ok=True)
    figure = args.out / "bench.png"
    draw_bench(bench, image, figure)
    print(f"seed {args.seed}: dark-hole mean contrast {bench.contrast(image):.3e} "
          f"({bench.dark_hole.sum()} pixels, {bench.n_actuators} actuators); figure {figure}")


if __name__ == "__main__":
    main()
