"""How finely the FQPM's intermediate focal plane must be sampled (issue 9).

The FQPM models (``fqpm``, ``physical``) sample the focal plane between pupil and Lyot
stop at ``fqpm_sampling`` points per lambda/D over ``|u|, |v| <= fqpm_field_radius``.
This study changes both and compares the dark-hole image with a finely sampled,
full-band reference, on the aberrated bench (flat DM) and after two perfect-estimation
EFC steps (the corrected state, at the loop's floor).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from darkhole_ros.optics import Bench, BenchConfig
from darkhole_ros.wfsc import WfscConfig, run_episode

__all__ = ["SamplingRow", "sampling_study", "format_sampling_table", "physical_floors", "sampling_main"]

STATES = ("aberrated", "corrected")


@dataclasses.dataclass(frozen=True)
class SamplingRow:
    """Worst relative change over the seeds of one (sampling, radius) against the reference.

    ``mean_change[state]`` is ``|C - C_ref| / C_ref`` of the dark-hole mean;
    ``image_change[state]`` is ``||I - I_ref|| / ||I_ref||`` over the dark-hole pixels.
    """

    sampling: float
    field_radius: float
    mean_change: dict[str, float]
    image_change: dict[str, float]


def _dark_hole_images(bench: Bench, states: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    images = []
    for phase, command in states:
        bench.entrance_phase = phase
        images.append(np.abs(bench.field(command)[bench.dark_hole]) ** 2)
    return np.array(images)


def sampling_study(config: BenchConfig, samplings: list[float], radii: list[float], seeds: list[int],
                   reference: tuple[float, float] = (128.0, 40.0),
                   corrected_steps: int = 2) -> list[SamplingRow]:
    """Compare the dark-hole images of each ``(sampling, radius)`` with ``reference``.

    Parameters
    ----------
    config : BenchConfig
        Bench whose ``coronagraph`` section is varied (run in double precision).
    samplings, radii : list of float
        ``fqpm_sampling`` [points per lambda/D] and ``fqpm_field_radius`` [lambda/D].
    seeds : list of int
        Aberration draws; the worst seed is reported.
    reference : (float, float)
        ``(sampling, radius)`` taken as converged.
    corrected_steps : int
        Perfect-estimation EFC steps of the corrected state (computed on the reference).

    Returns
    -------
    list of SamplingRow
    """
    config = config.replace(precision="double")

    def variant(sampling: float, radius: float) -> Bench:
        return Bench(config.replace(**{"coronagraph.fqpm_sampling": sampling,
                                       "coronagraph.fqpm_field_radius": radius}))

    reference_bench = variant(*reference)
    states: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {state: [] for state in STATES}
    for seed in seeds:
        record = run_episode(reference_bench, "perfect", seed, corrected_steps, WfscConfig())
        states["aberrated"].append((record.entrance_phase, record.commands[0]))
        states["corrected"].append((record.entrance_phase, record.commands[-1]))
    expected = {state: _dark_hole_images(reference_bench, states[state]) for state in STATES}
    rows = []
    for radius in radii:
        for sampling in samplings:
            bench = variant(sampling, radius)
            mean_change, image_change = {}, {}
            for state in STATES:
                images, truth = _dark_hole_images(bench, states[state]), expected[state]
                means, true_means = images.mean(axis=1), truth.mean(axis=1)
                mean_change[state] = float(np.max(np.abs(means - true_means) / true_means))
                image_change[state] = float(np.max(np.linalg.norm(images - truth, axis=1)
                                                   / np.linalg.norm(truth, axis=1)))
            rows.append(SamplingRow(sampling, radius, mean_change, image_change))
    return rows


def format_sampling_table(rows: list[SamplingRow], default: tuple[float, float]) -> str:
    """Markdown table of :func:`sampling_study` rows; the default configuration in bold."""
    lines = ["| points per lambda/D | field radius [lambda/D] | aberrated: DH mean | aberrated: DH image "
             "| corrected: DH mean | corrected: DH image |",
             "|---|---|---|---|---|---|"]
    for row in rows:
        cells = [f"{row.mean_change[state]:.2%} | {row.image_change[state]:.2%}" for state in STATES]
        name = f"{row.sampling:g} | {row.field_radius:g}"
        if (row.sampling, row.field_radius) == default:
            name = f"**{row.sampling:g}** | **{row.field_radius:g}**"
        lines.append(f"| {name} | {' | '.join(cells)} |")
    return "\n".join(lines)


def physical_floors(config: BenchConfig, samplings: list[float], lyot_ratios: list[float]) -> str:
    """Markdown table of the ``physical`` model's floor: flat, unaberrated bench, dark-hole mean."""
    lines = ["| Lyot stop | " + " | ".join(f"{s:g} pts/lambda/D" for s in samplings) + " |",
             "|---|" + "---|" * len(samplings)]
    for ratio in lyot_ratios:
        cells = []
        for sampling in samplings:
            bench = Bench(config.replace(**{"coronagraph.model": "physical", "pupil.lyot_stop_ratio": ratio,
                                            "coronagraph.fqpm_sampling": sampling}))
            cells.append(f"{bench.noiseless_contrast(np.zeros(bench.n_actuators)):.2g}")
        lines.append(f"| {ratio:.0%} of pupil | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sampling_main(argv: list[str] | None = None) -> int:
    """``darkhole-coronagraph-sampling`` / ``scripts/coronagraph_sampling.py``: the README's tables."""
    from darkhole_ros.commandline import OneLineParser
    from darkhole_ros.optics import load_config

    parser = OneLineParser(prog="darkhole-coronagraph-sampling",
                           description="Convergence of the FQPM focal-plane sampling (issue 9)")
    parser.add_argument("--bench-config", help="default: the shipped config/bench.yaml")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--samplings", type=float, nargs="+", default=[2.0, 4.0, 8.0, 16.0, 32.0, 64.0])
    parser.add_argument("--radii", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0])
    args = parser.parse_args(argv)
    if min(args.seeds) < 0:
        parser.error(f"--seeds: must be >= 0, got {min(args.seeds)}")
    try:
        config = load_config(args.bench_config)
        rows = sampling_study(config, args.samplings, args.radii, args.seeds)
    except ValueError as error:  # a sampling or radius the bench refuses, a bad file
        parser.error(str(error))
    coronagraph = config.coronagraph
    print(f"model {coronagraph.model}, worst of seeds {args.seeds}, against 128 points per lambda/D "
          f"over 40 lambda/D (double precision)")
    print(format_sampling_table(rows, (coronagraph.fqpm_sampling, coronagraph.fqpm_field_radius)))
    print("\nphysical model's floor (flat, unaberrated bench; dark-hole mean):")
    print(physical_floors(config, [4.0, 8.0, 16.0, 32.0], [1.0, 0.96]))
    return 0
