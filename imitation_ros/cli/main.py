"""The `imitation-ros` command: one console script, one subcommand per job.

Each subcommand is a module of this package defining ``configure(parser)`` (its arguments) and
``run(args) -> int`` (the exit code). Only the module of the command being run is imported, and
its ``run`` imports the work itself: ``imitation-ros experiment fig2a --help`` needs neither rclpy
nor what ``bag repair`` needs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys

from imitation_ros.errors import UserError

#: (command words, module in imitation_ros.cli, one-line help)
COMMANDS = [
    (("experiment", "fig2a"), "fig2a",
     "the paper's Fig. 2a / 3b protocol: EM imitation learning curves"),
    (("experiment", "fig2b"), "fig2b",
     "the paper's Fig. 2b: ParamImit against exploration and learning-from-observation "
     "baselines"),
    (("experiment", "tune"), "tune",
     "the same tuning budget for every Fig. 2b method on seeds the figures never report on; "
     "writes the settings fig2a and fig2b read"),
    (("experiment", "noise"), "noise",
     "imitation with the mentor seen through a noisy, gappy or location-only sensor: naive "
     "against sensor-aware EM"),
    (("launch",), "launch",
     "run the ROS 2 system (mentor_sim, observer_agent, em_learner, recorder) over DDS"),
    (("bag", "repair"), "bag_repair",
     "rebuild a valid, indexed bag from what survives of a killed or truncated recording"),
    (("bag", "info"), "bag_info", "what a bag holds: topics, types, counts, QoS"),
    (("bag", "plot"), "bag_plot",
     "draw the learned policy's arrows and the trails from a bag, as RViz shows them"),
    (("learn",), "learn",
     "refit (tau, pi^m) offline from a recorded bag, as the live em_learner did"),
]


class Parser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line, like every other error of the command."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _module(name: str):
    return importlib.import_module(f"imitation_ros.cli.{name}")


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; of the commands, only the one ``argv`` names (if any) is configured."""
    argv = sys.argv[1:] if argv is None else argv
    parser = Parser(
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
        if tuple(argv[:len(words)]) == words:
            _module(module).configure(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command ``argv`` names; a user error, a file the system cannot read or write
    and an interrupt are one line on stderr and a non-zero exit code, a reader that closes the
    output early (``| head``) ends the command without a word."""
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(argv).parse_args(argv)
    try:
        code = int(_module(args._module).run(args) or 0)
        sys.stdout.flush()          # (a closed pipe shows here, not as the interpreter exits)
        return code
    except UserError as exc:
        print(f"imitation-ros: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # what is still buffered has nowhere to go: drop it instead of failing at exit again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"imitation-ros: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("imitation-ros: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
