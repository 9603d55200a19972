"""`imitation-ros experiment fig2b`: the paper's Fig. 2b, ParamImit against exploration and
learning-from-observation baselines, written to OUT/results.json and OUT/fig2b.png."""

from __future__ import annotations

import argparse

from imitation_ros.cli.arguments import (
    add_batch_arguments,
    add_tuned_argument,
    add_world_arguments,
    batch_outputs,
    check_output_directory,
    positive_int,
)


def configure(parser: argparse.ArgumentParser) -> None:
    from imitation_ros.experiments.fig2b import METHODS
    parser.add_argument("--runs", type=positive_int, default=10, help="runs per method (10)")
    parser.add_argument("--methods", type=method_list, default=METHODS,
                        help=f"comma-separated method ids (default: all: {','.join(METHODS)})")
    add_world_arguments(parser)
    add_batch_arguments(parser, "fig2b")
    add_tuned_argument(parser)
    parser.add_argument("--update", action="store_true",
                        help="run only --methods and keep the other methods of the results.json "
                             "in --out (made with the same seed, runs, world and tuning)")


def method_list(text: str) -> tuple[str, ...]:
    from imitation_ros.experiments.fig2b import METHODS
    methods = tuple(m.strip() for m in text.split(",") if m.strip())
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise argparse.ArgumentTypeError(
            f"unknown method {', '.join(unknown) or '(none given)'}; choose from "
            f"{','.join(METHODS)}")
    return methods


def run(args) -> int:
    check_output_directory(args.out, batch_outputs("fig2b"), args.force or args.update)
    from imitation_ros.experiments.fig2b import main
    return main(args)
