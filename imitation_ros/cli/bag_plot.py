"""`imitation-ros bag plot BAG [--times T1,T2,...] [--out FILE.png]`: what RViz or Foxglove shows
through the visualizer, drawn from a recorded bag: the map, the greedy action of the recorded
learner/policy in every cell (coloured by its confidence) and the trails, at chosen times
(seconds from the bag's start; default: its end). No ROS is needed
(:mod:`imitation_ros.experiments.policy_view`)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from imitation_ros import settings
from imitation_ros.cli.arguments import check_output_file

OUT_NAME = "policy_view.png"


def times(text: str) -> list[float]:
    """``T1,T2,...``: seconds from the bag's start."""
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds like 1.5,10, got {text!r}") from None
    if not all(math.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"times must be finite and >= 0, got {text!r}")
    return values


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, help="a rosbag2 directory (or .mcap file)")
    parser.add_argument("--times", type=times, default=None,
                        help="comma-separated seconds from the bag's start, one panel each "
                             "(default: the end of the bag)")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"the PNG to write (default: {OUT_NAME} in the bag directory, or "
                             "beside the .mcap file)")
    parser.add_argument("--force", action="store_true", help="overwrite the --out file")
    settings.add_flag(parser, "flag_mask", "visualizer")
    settings.add_flag(parser, "trail_length", "visualizer")
    parser.add_argument("--namespace", default="",
                        help="namespace of the topics when the bag holds several")


def run(args) -> int:
    from imitation_ros.bags import BagReader
    from imitation_ros.bags.refit import recorded_config
    from imitation_ros.experiments.policy_view import bag_views, plot_views

    out = args.out or (args.bag / OUT_NAME if args.bag.is_dir() else
                       args.bag.with_name(f"{args.bag.stem}_{OUT_NAME}"))
    check_output_file(out, args.force)
    reader = BagReader(args.bag)      # a bad bag is a BagError, a UserError: one line, exit 2
    snapshots, rejected = bag_views(reader, args.times, args.trail_length, args.flag_mask,
                                    args.namespace)
    config = recorded_config(reader)
    run_text = (f": {config.mode} mode, {config.model}, seed {config.protocol.seed}"
                if config else "")
    plot_views(snapshots, out, title=f"{args.bag.name}{run_text}")
    for snapshot in snapshots:
        step = "" if snapshot.step is None else f" (mentor step {snapshot.step})"
        print(f"t = {snapshot.time:.3f} s{step}: flags {snapshot.view.flag_mask}, "
              f"{len(snapshot.view.arrows)} arrows")
    if rejected:
        print("left out, breaking the topic contract: " +
              ", ".join(f"{n} on {topic}" for topic, n in sorted(rejected.items())))
    print(f"wrote {out}")
    return 0
