"""`imitation-ros learn BAG`: refit (tau, pi^m) offline from a recorded bag, as the live
em_learner did, without DDS (see :mod:`imitation_ros.bags.refit`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from imitation_ros import settings
from imitation_ros.cli.arguments import check_output_file


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path,
                        help="a rosbag2 directory (MCAP or sqlite3 storage) or an .mcap file")
    settings.add_flag(parser, "model", choices=(*settings.MODELS, "both"), default=None,
                      help="model to fit (default: the recorded run's)")
    settings.add_flag(parser, "map_file", type=str, default=None,
                      help="map file, '' = the shipped FlagWorld (default: the recorded run's)")
    for name in (*settings.ESTIMATE_SETTINGS, *settings.OBSERVATION_SETTINGS):
        if name not in ("model", "map_file"):
            setting = settings.get(name)
            settings.add_flag(parser, name, default=None,
                              help=f"{setting.help} (default: the recorded run's)"
                              .replace("%", "%%"))
    parser.add_argument("--run-config", type=Path, metavar="FILE",
                        help="the run's settings as `imitation-ros launch` writes them "
                             "(run.json), for a bag that lost its own")
    parser.add_argument("--namespace", default="",
                        help="namespace of the streams when the bag holds several")
    parser.add_argument("--out", type=Path, help="write the estimates to this JSON file")
    parser.add_argument("--force", action="store_true", help="overwrite the --out file")


def run(args) -> int:
    from imitation_ros.bags import open_bag
    from imitation_ros.bags.refit import (
        describe,
        recorded_config,
        refit,
        run_config_file,
        run_settings,
    )
    if args.out:
        check_output_file(args.out, args.force)
    reader = open_bag(args.bag)      # a bad bag is a BagError, a UserError: one line, exit 2
    recorded = (run_config_file(args.run_config) if args.run_config else
                recorded_config(reader))
    given = {name: getattr(args, name)
             for name in (*settings.ESTIMATE_SETTINGS, *settings.OBSERVATION_SETTINGS)}
    models = (["unfactored", "factored"] if args.model == "both" else
              [args.model or (recorded.model if recorded else None)])
    results = {}
    for model in models:
        config, live, evaluate = run_settings(args.bag, recorded, given, model)
        results[model] = refit(reader, config, namespace=args.namespace, live=live,
                               evaluate=evaluate)
    for model, result in results.items():
        print(describe(model, result))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"bag": str(args.bag), "models": results}))
        print(f"estimates written to {args.out}")
    return 0
