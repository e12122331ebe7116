"""What a learnt map's error costs in each action basis (issue 19, rung c): ``darkhole-map-error``.

A linear actor that learnt the identity on the observed EFC increment up to a relative error
``E`` makes the increment of :func:`darkhole_ros.rl.diagnostics.map_error_cost` at every
step. This study draws random ``E`` (Gaussian entries of standard deviation
``eps / sqrt(n_act)``, so that ``|E x| ~ eps |x|`` for any ``x``), the same draws for both
action bases (``rl.action_basis``), and reports the held-out median contrast per step against
PWP+EFC's. No training: it isolates what the basis does to an imperfect map.

Two more tables say why: how much of the EFC increment lies in the model Jacobian's weak
directions at each step (and what the loop loses without them), and what isotropic
exploration of a given width does at the first step in each basis (the DM motion and the
contrast it leaves), which sets ``rl.field_regularisation`` and the field basis's width.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.outputs import check_output_file, write_text
from darkhole_ros.rl import DarkHoleEnv
from darkhole_ros.rl.config import ACTION_BASES, RLConfig, load_rl_config
from darkhole_ros.rl.diagnostics import increment_episode, map_error_cost, real_jacobian
from darkhole_ros.rl.observation import action_from_increment, increment_from_action
from darkhole_ros.wfsc import dark_hole_jacobian

__all__ = ["exploration_study", "map_error_main", "map_error_study", "map_error_table",
           "weak_direction_study"]

WEAK = 0.01
"""A direction is weak when its singular value is below this fraction of the largest."""
# (basis, field_regularisation, exploration_log_std): sac_plain.yaml's widths before and after the
# field basis, and the field basis's regularisation before and after its first run
EXPLORATION_WIDTHS = (("actuators", -3.0, -3.1), ("field", -4.0, -3.1), ("field", -3.0, -3.1),
                      ("field", -3.0, -3.84))


def map_error_study(rl_config: RLConfig, errors: Sequence[float], draws: int,
                    seeds: Sequence[int]) -> dict[tuple[str, float], np.ndarray]:
    """Median contrast per step, pooled over ``draws`` error maps x ``seeds``, for each action
    basis and each ``eps`` of ``errors`` (plain formulation; ``eps = 0``: PWP+EFC)."""
    results = {}
    for basis in ACTION_BASES:
        env = DarkHoleEnv(rl_config=rl_config.replace(formulation="plain", action_basis=basis))
        n_act = env.bench.n_actuators
        for eps in errors:
            maps = [np.random.default_rng(draw).normal(0.0, eps / np.sqrt(n_act), (n_act, n_act))
                    for draw in range(draws if eps > 0 else 1)]
            episodes = np.concatenate([map_error_cost(env, error, seeds) for error in maps])
            results[(basis, eps)] = np.median(episodes, axis=0)
    return results


def weak_direction_study(rl_config: RLConfig, seeds: Sequence[int]) -> dict[str, np.ndarray]:
    """PWP+EFC's episodes in the weak directions of the model Jacobian ``G`` (``s < WEAK s_max``).

    Returns
    -------
    dict
        ``fraction``: median over seeds of the share of the EFC increment's norm in the weak
        directions, per step; ``without <k>``: the median contrast per step of the loop that
        drops its increment's ``k`` weakest directions (a map error ``-P_k``), for each ``k``
        up to their number; ``singular``: ``s / s_max`` of the weak directions.
    """
    env = DarkHoleEnv(rl_config=rl_config.replace(formulation="plain", action_basis="actuators"))
    _, singular, vt = np.linalg.svd(real_jacobian(dark_hole_jacobian(env.efc.model)), full_matrices=False)
    is_weak = singular < WEAK * singular[0]
    weak = vt[is_weak]
    fractions = []

    def efc_recording_its_share(env: DarkHoleEnv, obs: np.ndarray, step: int) -> np.ndarray:
        fractions[-1].append(np.linalg.norm(weak @ env.efc_increment) / np.linalg.norm(env.efc_increment))
        return env.efc_increment

    for seed in seeds:
        fractions.append([])
        increment_episode(env, seed, efc_recording_its_share)
    result = {"fraction": np.median(fractions, axis=0), "singular": singular[is_weak] / singular[0]}
    for k in range(2, len(weak) + 1, 2):
        dropped = weak[-k:]
        result[f"without {k}"] = np.median(map_error_cost(env, -dropped.T @ dropped, seeds), axis=0)
    return result


def exploration_study(rl_config: RLConfig, widths: Sequence[tuple[str, float, float]], draws: int,
                      seeds: Sequence[int]) -> list[dict[str, Any]]:
    """Isotropic exploration around the identity at the first step, in each basis.

    For each ``(basis, field_regularisation, log_std)`` of ``widths``, the action is the
    observed EFC increment's (unclipped) plus Gaussian noise of standard deviation
    ``exp(log_std)`` in action units, ``draws`` per seed. Returned per entry: the median over
    draws and seeds of the one-step contrast over PWP+EFC's step, and of the DM increment's
    deviation from EFC's, rms over actuators [m].
    """
    rows = []
    for basis, beta, log_std in widths:
        config = rl_config.replace(formulation="plain", action_basis=basis, field_regularisation=beta)
        env, rng = DarkHoleEnv(rl_config=config), np.random.default_rng(0)
        ratios, motions = [], []
        for seed in seeds:
            env.reset(seed=seed)
            efc = env.efc_increment
            identity = action_from_increment(efc, efc, config, env.basis, clip=False)
            reference = env.bench.noiseless_contrast(efc)
            for _ in range(draws):
                action = identity + np.exp(log_std) * rng.standard_normal(identity.shape)
                increment = increment_from_action(action, efc, config, env.basis)
                ratios.append(env.bench.noiseless_contrast(increment) / reference)
                motions.append(np.sqrt(np.mean((increment - efc) ** 2)))
        rows.append({"basis": basis, "field_regularisation": beta, "log_std": log_std,
                     "contrast_over_efc": float(np.median(ratios)), "dm_motion": float(np.median(motions))})
    return rows


def map_error_table(results: dict[tuple[str, float], np.ndarray], weak: dict[str, np.ndarray],
                    exploration: list[dict[str, Any]], command: str) -> str:
    """Markdown: one row per basis and error, the median per step and its ratio to PWP+EFC's;
    then :func:`weak_direction_study` and :func:`exploration_study`."""
    reference = results[(ACTION_BASES[0], 0.0)]
    steps = len(reference) - 1
    header = ["action basis", "map error eps", *(f"step {t}" for t in range(1, steps + 1))]
    lines = ["# What a learnt map's error costs in each action basis", "",
             f"Made by `{command}` (`darkhole_ros/experiments/map_error.py`). Each step makes the increment "
             "of a linear actor whose map on the observed EFC increment is the identity plus a random "
             "relative error `E` (entries N(0, eps^2 / 62), the same draws in both bases); median noiseless "
             "contrast over the draws and the held-out seeds, and in brackets its ratio to PWP+EFC's "
             "(eps 0, identical in both bases to rounding).", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (basis, eps), medians in results.items():
        cells = [f"{c:.2g} ({c / r:.3g})" for c, r in zip(medians[1:], reference[1:], strict=True)]
        lines.append(f"| {basis} | {eps:g} | " + " | ".join(cells) + " |")
    singular = ", ".join(f"{value:.2g}" for value in weak["singular"])
    lines += ["", f"The EFC increment in the model Jacobian's weak directions (singular values below "
              f"{WEAK:g} of the largest: {singular}), PWP+EFC's own episodes, median over the seeds; "
              "then the loop that drops its increment's k weakest directions:", "",
              "| | " + " | ".join(header[2:]) + " |", "|" + "---|" * (len(header) - 1),
              "| share of the increment's norm | " + " | ".join(f"{v:.3g}" for v in weak["fraction"]) + " |"]
    for key, medians in weak.items():
        if key.startswith("without"):
            cells = [f"{c:.2g} ({c / r:.3g})" for c, r in zip(medians[1:], reference[1:], strict=True)]
            lines.append(f"| PWP+EFC {key} | " + " | ".join(cells) + " |")
    lines += ["", "Isotropic exploration around the identity at the first step (`exploration_study`): the "
              "one-step contrast over PWP+EFC's and the DM's deviation from EFC's increment, medians:", "",
              "| action basis | field_regularisation | exploration_log_std | contrast / PWP+EFC "
              "| DM motion [nm rms] |", "|---|---|---|---|---|"]
    for row in exploration:
        beta = f"{row['field_regularisation']:g}" if row["basis"] == "field" else "-"
        lines.append(f"| {row['basis']} | {beta} | {row['log_std']:g} | {row['contrast_over_efc']:.3g} | "
                     f"{1e9 * row['dm_motion']:.3g} |")
    return "\n".join(lines) + "\n"


def map_error_main(argv: Sequence[str] | None = None) -> int:
    """``darkhole-map-error`` / ``scripts/map_error.py``: 2 after one line on a bad argument."""
    parser = OneLineParser(prog="darkhole-map-error", description=__doc__.splitlines()[0])
    parser.add_argument("--errors", type=float, nargs="+", default=[0.0, 0.01, 0.03, 0.1],
                        help="relative map errors eps (0: PWP+EFC itself)")
    parser.add_argument("--draws", type=int, default=3, help="random error maps per eps")
    parser.add_argument("--seeds", type=int, default=20, help="held-out aberrations (seeds 0..N-1)")
    parser.add_argument("--rl-config", type=Path, help="RL file (default: config/rl.yaml); its stroke "
                        "and field_regularisation are used, its formulation and basis replaced")
    parser.add_argument("--table", type=Path, help="write the Markdown table here")
    args = parser.parse_args(argv)
    try:
        check_output_file(args.table, "--table", (".md",))
        if args.draws < 1 or args.seeds < 1:
            raise ValueError("--draws and --seeds: must be >= 1")
        if any(not (0.0 <= eps < 1.0) for eps in args.errors):
            raise ValueError(f"--errors: each must be in [0, 1), got {args.errors}")
        rl_config = load_rl_config(args.rl_config)
    except ValueError as error:
        parser.error(str(error))
    errors = sorted({0.0, *args.errors})
    seeds = range(args.seeds)
    results = map_error_study(rl_config, errors, args.draws, seeds)
    weak = weak_direction_study(rl_config, seeds)
    exploration = exploration_study(rl_config, EXPLORATION_WIDTHS, 10, seeds)
    command = " ".join(["darkhole-map-error", *(argv if argv is not None else [])])
    table = map_error_table(results, weak, exploration, command)
    print(table, end="")
    if args.table is not None:
        write_text(args.table, table)
    return 0
