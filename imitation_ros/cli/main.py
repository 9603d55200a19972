"""The `imitation-ros` command: one console script, one subcommand per job.

Each subcommand lives in its own module, which defines ``configure(parser)`` (its arguments) and
``run(args) -> int`` (the exit code). Modules are imported only when their command runs, so the
core commands never import rclpy.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from imitation_ros.errors import UserError

#: (command words, module, one-line help)
COMMANDS = [
    (("experiment", "fig2a"), "imitation_ros.experiments.fig2a",
     "the paper's Fig. 2a / 3b protocol: EM imitation learning curves"),
    (("experiment", "fig2b"), "imitation_ros.experiments.fig2b",
     "the paper's Fig. 2b: ParamImit against exploration and learning-from-observation baselines"),
    (("launch",), "imitation_ros.ros.launcher",
     "run the ROS 2 system (mentor_sim, observer_agent, em_learner, recorder) over DDS"),
    (("bag", "repair"), "imitation_ros.bags.repair",
     "rebuild a valid, indexed bag from what survives of a killed or truncated recording"),
    (("bag", "info"), "imitation_ros.bags.info", "what a bag holds: topics, types, counts, QoS"),
    (("learn",), "imitation_ros.bags.refit",
     "refit (tau, pi^m) offline from a recorded bag, as the live em_learner did"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="imitation-ros",
        description="Imitation learning with graphical models (Verma & Rao 2007) for ROS 2.")
    groups: dict[tuple[str, ...], argparse._SubParsersAction] = {
        (): parser.add_subparsers(dest="command", metavar="COMMAND", required=True)}
    for words, module, help_text in COMMANDS:
        for depth in range(1, len(words)):
            prefix = words[:depth]
            if prefix not in groups:
                group_parser = groups[prefix[:-1]].add_parser(prefix[-1], help=f"{prefix[-1]} ...")
                groups[prefix] = group_parser.add_subparsers(
                    dest="_".join(prefix), metavar="NAME", required=True)
        sub = groups[words[:-1]].add_parser(words[-1], help=help_text, description=help_text)
        sub.set_defaults(_module=module)
        importlib.import_module(module).configure(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except UserError as exc:
        print(f"imitation-ros: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("imitation-ros: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
