"""`imitation-ros learn BAG`: refit (tau, pi^m) offline from a recorded bag, as the live
em_learner did, without DDS (see :mod:`imitation_ros.bags.refit`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from imitation_ros import settings
from imitation_ros.cli.arguments import check_output_file


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, help="a rosbag2 directory (or .mcap file)")
    settings.add_flag(parser, "model", choices=(*settings.MODELS, "both"), default=None,
                      help="model to fit (default: the recorded run's, else unfactored)")
    settings.add_flag(parser, "map_file", type=Path, default=None,
                      help="map file (default: the recorded run's map, else FlagWorld)")
    settings.add_flag(parser, "seed", default=None,
                      help="seed (default: the recorded run's, else 0)")
    parser.add_argument("--namespace", default="",
                        help="namespace of the streams when the bag holds several")
    parser.add_argument("--out", type=Path, help="write the estimates to this JSON file")
    parser.add_argument("--force", action="store_true", help="overwrite the --out file")


def run(args) -> int:
    from imitation_ros.bags import BagReader
    from imitation_ros.bags.refit import describe, recorded_config, refit
    if args.out:
        check_output_file(args.out, args.force)
    reader = BagReader(args.bag)      # a bad bag is a BagError, a UserError: one line, exit 2
    config = recorded_config(reader)
    models = (["unfactored", "factored"] if args.model == "both" else
              [args.model or (config.model if config else "unfactored")])
    results = {model: refit(reader, model, config, map_file=args.map_file, seed=args.seed,
                            namespace=args.namespace) for model in models}
    for model, result in results.items():
        print(describe(model, result))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"bag": str(args.bag), "models": results}))
        print(f"estimates written to {args.out}")
    return 0
