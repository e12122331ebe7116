#!/usr/bin/env python3
"""Assemble the step-gated ensemble policy (``darkhole_ros/rl/ensemble.py``) into an SB3 SAC zip.

Members: the given SAC zips (behaviour-cloned actors with ``LinearFeatures``), then a
closed-form weighted ridge regression of the first-step labels of ``--bc-data``; which
members act at which step: ``ensemble`` section of ``config/sac.yaml``::

    OPENBLAS_NUM_THREADS=1 python scripts/build_ensemble.py runs/linear/mlp128.zip \\
        runs/sac_big/best_model.zip --bc-data runs/bc/*.npz --out darkhole_ros/data/sac_policy.zip
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: 2 shared cores

import numpy as np  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import SAC  # noqa: E402

from darkhole_ros.optics import config_from_dict  # noqa: E402
from darkhole_ros.rl import DarkHoleEnv, rl_config_from_dict  # noqa: E402
from darkhole_ros.rl.bc import contrast_metric  # noqa: E402
from darkhole_ros.rl.ensemble import ensemble_sac, first_step_mask, ridge_actor  # noqa: E402
from darkhole_ros.rl.policy import attach_metadata  # noqa: E402
from darkhole_ros.rl.training import load_sac_config  # noqa: E402
from darkhole_ros.wfsc import wfsc_config_from_dict  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("members", type=Path, nargs="+", help="SAC zips (the first one's configs are used)")
    parser.add_argument("--bc-data", type=Path, nargs="+", required=True, help="label files (.npz)")
    parser.add_argument("--sac-config", default="config/sac.yaml")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    start = time.time()
    sources = [SAC.load(path, device="cpu") for path in args.members]
    metadata = sources[0].darkhole_ros_metadata
    bench, wfsc = config_from_dict(metadata["bench"]), wfsc_config_from_dict(metadata["wfsc"])
    rl = rl_config_from_dict(metadata["rl"])
    env = DarkHoleEnv(bench, wfsc, rl)
    parts = [np.load(path) for path in args.bc_data]
    observations = np.concatenate([p["observations"] for p in parts])
    actions = np.concatenate([p["actions"] for p in parts])
    weights, _ = contrast_metric(env, actions)
    first = first_step_mask(torch.as_tensor(observations), env.action_space.shape[0]).numpy()
    sac = load_sac_config(args.sac_config)
    ensemble = sac["ensemble"]
    # Standardised with the statistics of all the labelled steps, like the cloned MLPs
    # (first-step statistics alone give near-constant entries a huge gain under photon noise).
    standardisation = np.stack([observations.mean(axis=0, dtype=np.float64),
                                np.maximum(observations.std(axis=0, dtype=np.float64), 1e-3)])
    noisy_env = DarkHoleEnv(bench, wfsc, rl.replace(snr=float(ensemble["ridge_noise_snr"])))
    perturbations = []
    for seed in range(ensemble["ridge_noise_seeds"]):  # first-step observation noise
        seed += 2 * 10**9  # away from the held-out seeds and the labels' seeds (1e9 + ...)
        perturbations.append(noisy_env.reset(seed=seed)[0] - env.reset(seed=seed)[0])
    ridge = ridge_actor(observations[first], actions[first], weights[first], ensemble["ridge_regularisation"],
                        standardisation, np.array(perturbations), ensemble["ridge_noise_weight"])
    model = ensemble_sac(env, sac, sources + [ridge])
    record = {"bc_interactions": int(len(actions)), "sac_interactions": 0,
              "members": [str(p) for p in args.members] + ["ridge"],
              "member_training": [s.darkhole_ros_metadata.get("training") for s in sources],
              "ridge_labels": int(first.sum()), "assembly_wall_s": round(time.time() - start, 1)}
    attach_metadata(model, bench, wfsc, rl, training=record, sac=sac)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(args.out)
    print(f"{args.out}: {args.out.stat().st_size / 1e6:.1f} MB, {record}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
