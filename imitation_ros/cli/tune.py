"""`imitation-ros experiment tune`: the same budget of configurations for every method of
Fig. 2b on tuning seeds the figures never report on; writes the tuned-settings file that
`experiment fig2a` and `experiment fig2b` read (docs/tuning.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from imitation_ros import settings
from imitation_ros.cli.arguments import add_backend_arguments, check_output_file, positive_int


def configure(parser: argparse.ArgumentParser) -> None:
    from imitation_ros.cli.fig2b import method_list
    from imitation_ros.experiments.fig2b import METHODS
    from imitation_ros.experiments.tune import BUDGET, RUNS, TUNING_SEED
    parser.add_argument("--methods", type=method_list, default=METHODS,
                        help=f"comma-separated method ids (default: all: {','.join(METHODS)})")
    parser.add_argument("--budget", type=positive_int, default=BUDGET,
                        help=f"configurations per method ({BUDGET})")
    parser.add_argument("--runs", type=positive_int, default=RUNS,
                        help=f"runs per configuration ({RUNS})")
    settings.add_flag(parser, "map_file", type=Path, default=None,
                      help="map file (default: the shipped FlagWorld)")
    settings.add_flag(parser, "slip")
    settings.add_flag(parser, "seed", default=TUNING_SEED,
                      help=f"the tuning seed (default {TUNING_SEED}; never the figures' seed)")
    parser.add_argument("--out", type=Path, default=Path("results/tune/tuned.json"),
                        help="the tuned-settings file to write")
    parser.add_argument("--force", action="store_true", help="overwrite --out")
    parser.add_argument("--update", action="store_true",
                        help="keep the methods of --out not tuned now (it must have been tuned "
                             "with the same budget, runs, seed and experiment)")
    add_backend_arguments(parser)


def run(args) -> int:
    check_output_file(args.out, args.force or args.update)
    from imitation_ros.experiments.tune import main
    return main(args)
