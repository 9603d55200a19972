"""Command-line flags the commands share. Flags that set a setting come from the settings table
(:func:`imitation_ros.settings.add_flag`), so their types, defaults, ranges and help are the ROS
parameters'. Only argparse and the table are imported here: ``--help`` stays light."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from imitation_ros import settings
from imitation_ros.errors import UserError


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
    """--out, --force, --workers, --backend and --address of a batch experiment writing
    results.json and ``name``.png."""
    parser.add_argument("--out", type=Path, default=Path(f"results/{name}"),
                        help=f"output directory for results.json and {name}.png")
    parser.add_argument("--force", action="store_true",
                        help=f"overwrite the results.json and {name}.png already in --out")
    add_backend_arguments(parser)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """--workers, --backend and --address: where a sweep's independent runs go
    (:mod:`imitation_ros.experiments.dispatch`)."""
    from imitation_ros.experiments.dispatch import BACKENDS
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1,
                        help="worker processes, or CPUs of the Ray instance --backend ray "
                             "starts (default: all cores)")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="run on local processes (default) or on Ray (pip install .[ray])")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="with --backend ray: the running Ray cluster to join (host:port "
                             "or 'auto'); without it a loopback-only local instance is started")


def add_tuned_argument(parser: argparse.ArgumentParser) -> None:
    """--tuned: the tuned settings an experiment runs its methods with (docs/tuning.md)."""
    from imitation_ros.experiments.tuned import NO_TUNING, TUNED_FILE
    parser.add_argument("--tuned", default=str(TUNED_FILE), metavar="FILE",
                        help="the settings `experiment tune` chose for each method (default: the "
                             f"committed tuning); '{NO_TUNING}': every method's built-in "
                             "defaults")


def batch_outputs(name: str) -> tuple[str, ...]:
    """The files a batch experiment ``name`` writes in its --out directory."""
    return ("results.json", f"{name}.png")


def check_output_file(path: Path, force: bool) -> None:
    """Refuse, before any work is done, an --out file that is a directory, exists already
    (unless ``force``) or cannot be made."""
    if path.is_dir():
        raise UserError(f"--out {path} is a directory: give the file to write")
    if path.exists() and not force:
        raise UserError(f"--out {path} exists already (--force overwrites it)")
    _check_creatable(path, path.parent)


def check_output_directory(path: Path, names: tuple[str, ...], force: bool) -> None:
    """Refuse, before any work is done, an --out directory that is not one, already holds one
    of the files ``names`` (unless ``force``) or cannot be made."""
    if path.exists() and not path.is_dir():
        raise UserError(f"--out {path} is not a directory")
    there = [name for name in names if (path / name).exists()]
    if there and not force:
        raise UserError(f"--out {path} holds {' and '.join(there)} already (--force "
                        "overwrites)")
    _check_creatable(path, path)


def _check_creatable(path: Path, directory: Path) -> None:
    """The ``directory`` of the output ``path`` exists or can be made: its nearest existing
    ancestor is a directory this process may write in."""
    ancestor = directory
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UserError(f"--out {path}: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UserError(f"--out {path}: cannot write in {ancestor} (permission denied)")
