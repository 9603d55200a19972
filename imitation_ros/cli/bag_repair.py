"""`imitation-ros bag repair BAG`: rebuild a valid, indexed bag from what survives of a killed or
truncated recording (see :mod:`imitation_ros.bags.repair`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from imitation_ros.errors import UserError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, help="a rosbag2 directory or a bare .mcap file")
    parser.add_argument("--out", type=Path, default=None,
                        help="where to write the repaired bag (default: BAG.repaired beside it);"
                             " must not exist")
    parser.add_argument("--in-place", action="store_true",
                        help="replace the input (each file atomically) instead")


def run(args: argparse.Namespace) -> int:
    from imitation_ros.bags.repair import default_output, repair
    if args.out is not None and not args.out.parent.is_dir():
        # (the repaired bag is staged beside its destination, then moved there)
        raise UserError(f"--out {args.out}: there is no directory {args.out.parent}")
    reports = repair(args.bag, args.out, in_place=args.in_place)
    for report in reports:
        print(report.summary())
    where = args.bag if args.in_place else args.out or default_output(args.bag)
    print(f"repaired bag: {where} ({sum(r.messages for r in reports)} messages)")
    return 0
