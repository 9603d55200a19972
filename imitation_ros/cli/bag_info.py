"""`imitation-ros bag info BAG`: what a bag holds (topics, types, counts, QoS, duration)."""

from __future__ import annotations

import argparse
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path,
                        help="a rosbag2 directory (MCAP or sqlite3 storage) or an .mcap file")


def run(args) -> int:
    from imitation_ros.bags import open_bag
    from imitation_ros.bags.info import describe
    reader = open_bag(args.bag)       # a bad bag is a BagError, a UserError: one line, exit 2
    print(describe(reader))
    return 0
