"""Command-line flags the commands share. Flags that set a setting come from the settings table
(:func:`imitation_ros.settings.add_flag`), so their types, defaults, ranges and help are the ROS
parameters'. Only argparse and the table are imported here: ``--help`` stays light."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from imitation_ros import settings


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """--map, --slip and --seed, as every command that simulates the world takes them."""
    settings.add_flag(parser, "map_file", type=Path, default=None,
                      help="map file (default: the shipped FlagWorld)")
    settings.add_flag(parser, "slip")
    settings.add_flag(parser, "seed")


def add_batch_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    """--out, --force and --workers of a batch experiment writing results.json and
    ``name``.png."""
    parser.add_argument("--out", type=Path, default=Path(f"results/{name}"),
                        help=f"output directory for results.json and {name}.png")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1,
                        help="worker processes (default: all cores)")
