"""`imitation-ros experiment fig2a`: the paper's Fig. 2a / 3b protocol (EM imitation learning
curves), written to OUT/results.json and OUT/fig2a.png."""

from __future__ import annotations

import argparse

from imitation_ros import settings
from imitation_ros.cli.arguments import (
    add_batch_arguments,
    add_world_arguments,
    batch_outputs,
    check_output_directory,
    positive_int,
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=positive_int, default=50, help="independent runs (50)")
    settings.add_flag(parser, "t_max", help="last T (5000)")
    settings.add_flag(parser, "refit_every", help="steps per phase (200)")
    settings.add_flag(parser, "model", choices=(*settings.MODELS, "both"), default="both")
    add_world_arguments(parser)
    add_batch_arguments(parser, "fig2a")
    for name in ("epsilon_start", "epsilon_end", "epsilon_half_life", "em_n_iter", "em_tol",
                 "observer_policy", "plan_known", "plan_support"):
        settings.add_flag(parser, name)


def run(args) -> int:
    check_output_directory(args.out, batch_outputs("fig2a"), args.force)
    from imitation_ros.experiments.fig2a import main
    return main(args)
