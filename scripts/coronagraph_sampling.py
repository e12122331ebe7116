#!/usr/bin/env python3
"""Convergence of the FQPM focal-plane sampling (issue 9): prints the README's tables.

    python scripts/coronagraph_sampling.py --seeds 0 1 2 3 4
"""

from __future__ import annotations

from darkhole_ros.commandline import OneLineParser
from darkhole_ros.experiments.coronagraph_sampling import (
    format_sampling_table,
    physical_floors,
    sampling_study,
)
from darkhole_ros.optics import load_config


def main() -> None:
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench-config", help="default: the shipped config/bench.yaml")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--samplings", type=float, nargs="+", default=[2.0, 4.0, 8.0, 16.0, 32.0, 64.0])
    parser.add_argument("--radii", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0])
    args = parser.parse_args()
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


if __name__ == "__main__":
    main()
