"""`imitation-ros launch`: run the ROS 2 system of one run (recorder, em_learner, mentor_sim,
observer_agent) over DDS, stop it at t_max and summarise it (see
:mod:`imitation_ros.ros.launcher`). Its flags are the launch file's arguments
(:data:`imitation_ros.ros.system.LAUNCH_ARGUMENTS` and ``RUN_ARGUMENTS``), but --no-bag and
--timeout, which only it has."""

from __future__ import annotations

import argparse
from pathlib import Path

from imitation_ros import settings

#: Where a flag differs from its ROS parameter: --map takes a path, not "" for FlagWorld.
FLAG_OVERRIDES = {"map_file": {"type": Path, "default": None,
                               "help": "map file (default: the shipped FlagWorld)"}}


def configure(parser: argparse.ArgumentParser) -> None:
    from imitation_ros.ros.system import LAUNCH_ARGUMENTS, RUN_ARGUMENTS
    for name in LAUNCH_ARGUMENTS:
        settings.add_flag(parser, name, "mentor_sim", **FLAG_OVERRIDES.get(name, {}))
    parser.add_argument("--bag", type=Path, help=RUN_ARGUMENTS["bag"])
    parser.add_argument("--namespace", default="", help=RUN_ARGUMENTS["namespace"])
    parser.add_argument("--no-bag", action="store_true", help="run without the recorder")
    parser.add_argument("--timeout", type=float,
                        help="give up after this many seconds (default: generous for the run)")
    parser.epilog = ("SIGINT (Ctrl-C), SIGTERM and SIGHUP stop every node in order and keep the "
                     "closed bag. Exit status: 0 for a run that reached t_max, 2 for a bad "
                     "argument, file or run, 128 + N for a run signal N ended early (130 for "
                     "Ctrl-C).")


def run(args) -> int:
    from imitation_ros.ros.launcher import launch
    return launch(args)
