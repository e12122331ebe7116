"""Assemble the step-gated ensemble policy (``darkhole_ros/rl/ensemble.py``) into an SB3 SAC zip.

Members: the given SAC zips (behaviour-cloned actors with ``LinearFeatures``), then the
noise-gated linear experts (``darkhole_ros/rl/gated.py``) fitted in closed form on the
first-step labels of ``--bc-data``, each labelled state measured again at every expert's
SNR; which members act at which step, and the experts' settings: ``ensemble`` section of
``config/sac.yaml``::

    OPENBLAS_NUM_THREADS=1 python scripts/build_ensemble.py runs/linear/mlp128.zip \\
        runs/sac_big/best_model.zip --bc-data runs/bc/*.npz --out darkhole_ros/data/sac_policy.zip
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import SAC

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.optics import config_from_dict
from darkhole_ros.wfsc import wfsc_config_from_dict

from .bc import contrast_metric, relabel_first_steps
from .config import rl_config_from_dict
from .ensemble import ensemble_sac
from .env import DarkHoleEnv
from .gated import (
    GatedLinearExperts,
    check_levels,
    dark_hole_box,
    gate_nodes,
    log_out_of_band,
    ridge_fit,
)
from .observation import observation_size
from .policy import attach_metadata
from .training import load_sac_config

__all__ = ["build_ensemble_main", "read_first_steps", "fit_gated_member"]

LABEL_KEYS = ("seeds", "steps", "increments")


def read_first_steps(paths: list[Path]) -> tuple[np.ndarray, np.ndarray]:
    """Episode seeds and label increments of the first-step samples of label files."""
    seeds, increments = [], []
    for path in paths:
        data = np.load(path)
        missing = [key for key in LABEL_KEYS if key not in data.files]
        if missing:
            raise ValueError(f"{path}: label file lacks {missing} (written by an older collect_dataset)")
        first = data["steps"] == 0
        seeds.append(data["seeds"][first])
        increments.append(data["increments"][first])
    seeds, increments = np.concatenate(seeds), np.concatenate(increments)
    if len(seeds) < 2:
        raise ValueError(f"--bc-data: {len(seeds)} first-step labels; the ridge fits need at least 2")
    return seeds, increments


def fit_gated_member(env: DarkHoleEnv, seeds: np.ndarray, increments: np.ndarray,
                     settings: dict) -> tuple[GatedLinearExperts, dict]:
    """Fit one ridge expert per SNR of ``settings`` and calibrate the gate on the same images."""
    n_dh, n_act = int(env.bench.dark_hole.sum()), env.action_space.shape[0]
    size = observation_size(n_dh, n_act)
    columns = [c for c in range(size) if not 3 * n_dh <= c < 5 * n_dh]  # the change block is 0
    pixel_index, box_shape = dark_hole_box(env.bench.dark_hole)
    band_cut = float(settings["band_margin"]) / env.bench.config.detector.sampling
    snrs = [float(s) for s in settings["snrs"]]
    check_levels(snrs, float(settings["fade_out_snr"]))  # before minutes of re-measurement
    levels = []
    for snr in snrs:
        noisy = DarkHoleEnv(env.bench.config, env.wfsc_config, env.rl_config.replace(snr=snr))
        observations, actions = relabel_first_steps(noisy, seeds, increments)
        images = torch.as_tensor(observations)
        log_fraction = log_out_of_band(images, pixel_index, box_shape, band_cut).numpy()
        levels.append((observations[:, columns], actions, log_fraction))
    clean = levels[0][0]
    standardisation = np.stack([clean.mean(axis=0, dtype=np.float64),
                                np.maximum(clean.std(axis=0, dtype=np.float64), 1e-3)])
    experts = []
    for observations, actions, _ in levels:
        weights, _ = contrast_metric(env, actions)
        targets = np.arctanh(np.clip(actions, -0.999, 0.999))  # the member's output is pre-tanh
        experts.append(ridge_fit((observations - standardisation[0]) / standardisation[1], targets, weights,
                                 float(settings["regularisation"])))
    nodes = gate_nodes([level[2] for level in levels], snrs, float(settings["fade_out_snr"]))
    unlimited = GatedLinearExperts(n_act, columns, pixel_index, box_shape, band_cut, nodes)
    unlimited.set_experts(standardisation, experts)
    limit = output_limit(unlimited, levels, columns, size)
    member = GatedLinearExperts(n_act, columns, pixel_index, box_shape, band_cut, nodes, limit)
    member.set_experts(standardisation, experts)
    return member, {"snrs": snrs, "nodes": [round(v, 3) for v in nodes],
                    "log10_out_of_band_median": [round(float(np.median(level[2])), 3) for level in levels],
                    "output_limit": round(member.output_limit, 4)}


def output_limit(member: GatedLinearExperts, levels: list, columns: list[int], size: int) -> float:
    """Largest per-level 99th percentile of the member's output rms on its training images."""
    limits = []
    for observations, _, _ in levels:
        full = np.zeros((len(observations), size), np.float32)
        full[:, columns] = observations  # the change block, not read by the experts, stays 0
        with torch.no_grad():
            output = member.blend(torch.as_tensor(full)).numpy()
        limits.append(float(np.percentile(np.sqrt(np.mean(output**2, axis=1)), 99)))
    return max(limits)


def build_ensemble_main(argv: list[str] | None = None) -> int:
    """``scripts/build_ensemble.py``: assemble the shipped ensemble zip; returns the exit status."""
    parser = OneLineParser(prog="build_ensemble", description=__doc__.split("\n\n")[0])
    parser.add_argument("members", type=Path, nargs="+", help="SAC zips (the first one's configs are used)")
    parser.add_argument("--bc-data", type=Path, nargs="+", required=True, help="label files (.npz)")
    parser.add_argument("--sac-config", help="default: the shipped config/sac.yaml")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if args.out.suffix != ".zip":
        parser.error(f"--out: {args.out} must end with .zip")
    for path in [*args.members, *args.bc_data]:
        if not path.is_file():
            parser.error(f"{path}: no such file")
    torch.set_num_threads(1)
    start = time.time()
    sources = [SAC.load(path, device="cpu") for path in args.members]
    metadata = sources[0].darkhole_ros_metadata
    bench, wfsc = config_from_dict(metadata["bench"]), wfsc_config_from_dict(metadata["wfsc"])
    rl = rl_config_from_dict(metadata["rl"])
    env = DarkHoleEnv(bench, wfsc, rl)
    sac = load_sac_config(args.sac_config)
    try:
        seeds, increments = read_first_steps(args.bc_data)
    except ValueError as error:
        parser.error(str(error))
    print(f"{len(seeds)} first-step labels; re-measuring them at each expert's SNR (minutes)", flush=True)
    member, gate = fit_gated_member(env, seeds, increments, sac["ensemble"]["gated"])
    model = ensemble_sac(env, sac, sources + [member])
    labels = sum(len(np.load(path)["actions"]) for path in args.bc_data)
    record = {"bc_interactions": int(labels), "sac_interactions": 0,
              "members": [str(p) for p in args.members] + ["gated linear experts"],
              "member_training": [s.darkhole_ros_metadata.get("training") for s in sources],
              "gated_first_step_labels": int(len(seeds)), "gate": gate,
              "assembly_wall_s": round(time.time() - start, 1)}
    attach_metadata(model, bench, wfsc, rl, training=record, sac=sac)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(args.out)
    print(f"{args.out}: {args.out.stat().st_size / 1e6:.1f} MB, {len(sources) + 1} members, "
          f"{labels} labels, gate nodes {gate['nodes']}, {record['assembly_wall_s']} s", flush=True)
    return 0

