"""`imitation-ros experiment noise`: imitation with the mentor seen through a noisy, gappy or
location-only sensor, naive and aware learners, written to OUT/results.json and OUT/noise.png."""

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
from imitation_ros.errors import UserError

OBSERVATIONS = ("cell", "location", "pose")


def _fractions(text: str) -> tuple[float, ...]:
    """A comma-separated list of numbers in [0, 1]."""
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not values or any(not 0.0 <= v <= 1.0 for v in values):
        raise argparse.ArgumentTypeError(f"give numbers in [0, 1], got {text!r}")
    return values


def _models(text: str) -> tuple[str, ...]:
    models = tuple(m.strip() for m in text.split(",") if m.strip())
    if not models or any(m not in settings.MODELS for m in models):
        raise argparse.ArgumentTypeError(f"choose from {','.join(settings.MODELS)}, "
                                         f"got {text!r}")
    return models


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--observation", choices=OBSERVATIONS, default="cell",
                        help="what the sensor reports: the cell with the flags (cell), the cell "
                             "only (location), a position in the map frame (pose) (cell)")
    parser.add_argument("--noise", type=_fractions, default=(0.0, 0.05, 0.1, 0.2, 0.3),
                        help="noise levels: rho for cell and location, sigma in cells for pose "
                             "(0,0.05,0.1,0.2,0.3)")
    parser.add_argument("--dropout", type=_fractions, default=(0.0,),
                        help="probabilities of a missing frame (0)")
    parser.add_argument("--models", type=_models, default=settings.MODELS,
                        help="comma-separated models (unfactored,factored)")
    parser.add_argument("--runs", type=positive_int, default=20, help="runs per point (20)")
    settings.add_flag(parser, "t_max", help="last T (5000)")
    settings.add_flag(parser, "refit_every", default=1000,
                      help="steps between refits (1000)")
    add_world_arguments(parser)
    add_batch_arguments(parser, "noise")
    for name in ("epsilon_start", "epsilon_end", "epsilon_half_life", "em_n_iter", "em_tol",
                 "observer_policy", "plan_known", "plan_support"):
        settings.add_flag(parser, name)


def run(args) -> int:
    if args.observation == "pose" and 0.0 in args.noise:
        raise UserError("--observation pose needs every --noise (sigma) > 0")
    check_output_directory(args.out, batch_outputs("noise"), args.force)
    from imitation_ros.experiments.noise import main
    return main(args)
