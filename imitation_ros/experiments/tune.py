"""`imitation-ros experiment tune`: the same tuning budget for every method of Fig. 2b, on seeds
that the figures never report on.

The protocol (docs/tuning.md):

* every method declares its search space next to it (a grid of values per setting:
  :data:`imitation_ros.baselines.SEARCH_SPACES` for the baselines,
  :data:`imitation_ros.experiments.fig2b.PARAMIMIT_SPACE` for ParamImit);
* each method with a non-empty space gets the same number of configurations, ``budget``: its
  default settings first, then ``budget - 1`` distinct other points of its grid drawn uniformly
  without replacement (random search; the draw is seeded by the tuning seed and the method's
  name, so adding a method changes no other method's draw);
* every configuration runs Fig. 2b's protocol (the same phase lengths as the reported figure) for
  ``runs`` runs (default 3) on the tuning seed (default 1000; the figures report on seed 0, and
  :func:`imitation_ros.experiments.tuned.check_reporting_seed` keeps the two apart); run r draws
  only from the streams of (tuning seed, r), so the runs are independent draws of the world, the
  mentor and the learner, and one lucky or unlucky run cannot decide alone;
* its score is the reported metric, the phase-2 average discounted reward per 200 steps, averaged
  over the runs; a method gets the configuration of highest score (ties: the earlier, so the
  default wins a tie).

Methods whose space is empty (``uniform``, ``mentor``) are not run. The result is a JSON file
(:mod:`imitation_ros.experiments.tuned`) with the budget, the seed, every configuration tried and
its score, and the chosen settings, which fig2a and fig2b read.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import time
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np

from imitation_ros.baselines import make_agent
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.gridmap import load_map
from imitation_ros.errors import UserError
from imitation_ros.experiments import tuned
from imitation_ros.experiments.dispatch import Backend
from imitation_ros.experiments.fig2b import (
    METHODS,
    PARAMIMIT,
    SEARCH_SPACES,
    Fig2bConfig,
    run_task,
    slowest_first,
)
from imitation_ros.seeding import component_rng

#: The committed tuning's seed, budget (configurations per method) and runs per configuration.
TUNING_SEED = 1000
BUDGET = 5
RUNS = 10
SEARCH = ("random search: the method's defaults, then budget - 1 distinct other points of its "
          "grid drawn uniformly without replacement")
SCORE = "phase-2 average discounted reward per 200 steps (fig2b's metric), mean over the runs"


def default_settings(method: str, config: Fig2bConfig) -> dict:
    """The values of ``method``'s searched settings in its defaults."""
    space = SEARCH_SPACES[method]
    if method in PARAMIMIT:
        values = config.protocol_config(method).parameters()     # by setting name
    else:
        mdp = config.mdp()
        values = make_agent(method, mdp, np.random.default_rng(0),
                            mentor_actions=Mentor.solve(mdp).actions).hyperparameters
    return {name: values[name] for name in space}


def candidates(method: str, config: Fig2bConfig, budget: int, seed: int) -> list[dict]:
    """The configurations ``method`` is tried with: its defaults, then ``budget - 1`` distinct
    other grid points drawn without replacement from the stream of (seed, method)."""
    space = SEARCH_SPACES[method]
    if not space:
        return []
    names = sorted(space)
    default = default_settings(method, dataclasses.replace(config, method_settings={}))
    default = {n: default[n] for n in names}
    if any(default[n] not in space[n] for n in names):
        raise ValueError(f"{method}'s defaults {default} are not a point of its search space")
    others = [dict(zip(names, point)) for point in itertools.product(*(space[n] for n in names))
              if dict(zip(names, point)) != default]
    rng = component_rng(seed, "tuning", zlib.crc32(method.encode()))
    picks = rng.choice(len(others), size=min(budget - 1, len(others)), replace=False)
    return [default] + [others[i] for i in picks]


def protocol(config: Fig2bConfig, budget: int, map_name: str = "FlagWorld") -> dict:
    """The budget, seed and experiment of a tuning: what the methods of one file share."""
    return {"budget": {"configurations": budget, "runs": config.runs, "search": SEARCH,
                       "score": SCORE},
            "seed": config.seed,
            "experiment": {**{k: v for k, v in asdict(config).items()
                              if k not in ("methods", "method_settings", "seed", "runs")},
                           "map_name": map_name}}


def tune(config: Fig2bConfig, budget: int = BUDGET, backend: Backend = Backend(),
         progress: bool = True, map_name: str = "FlagWorld") -> dict:
    """Try every method of ``config.methods`` with its ``budget`` candidates, ``config.runs``
    runs each on ``config.seed``; returns the tuned-settings file's content."""
    if budget < 1:
        raise UserError(f"need a budget >= 1, got {budget}")
    tuned.check_reporting_seed(tuned.REPORTING_SEED, config.seed)
    trials = {m: candidates(m, config, budget, config.seed) for m in config.methods}
    keys, tasks = [], []
    for method in slowest_first(config.methods):
        for index, candidate in enumerate(trials[method]):
            trial = dataclasses.replace(config, methods=(method,),
                                        method_settings={method: candidate})
            for run in range(config.runs):
                keys.append((method, index))
                tasks.append((asdict(trial), method, run))
    started = time.perf_counter()
    outcomes = backend.map(run_task, tasks, desc="tune runs", progress=progress)
    wall = time.perf_counter() - started
    scores: dict[tuple[str, int], list] = {}
    for key, out in zip(keys, outcomes):
        scores.setdefault(key, []).append(out)
    methods = {}
    for method in config.methods:
        tried = []
        for index, candidate in enumerate(trials[method]):
            outs = scores[(method, index)]
            tried.append({"settings": candidate,
                          "score": float(np.mean([o["phase2"] for o in outs])),
                          "runs": [o["phase2"] for o in outs],
                          "cpu_seconds": float(sum(o["seconds"] for o in outs))})
        best = max(range(len(tried)), key=lambda i: (tried[i]["score"], -i)) if tried else None
        methods[method] = {
            "space": {k: list(v) for k, v in SEARCH_SPACES[method].items()},
            "chosen": tried[best]["settings"] if tried else {},
            "chosen_score": tried[best]["score"] if tried else None,
            "default_score": tried[0]["score"] if tried else None,
            "trials": tried}
    return {**protocol(config, budget, map_name), **backend.describe(), "wall_seconds": wall,
            "cpu_seconds": float(sum(o["seconds"] for o in outcomes)),
            "methods": methods}


def summary_table(result: dict) -> str:
    """A Markdown table: per method the default's and the chosen configuration's score."""
    lines = ["| method | configurations | default score | chosen score | chosen settings |",
             "|---|---:|---:|---:|---|"]
    for method, entry in result["methods"].items():
        if not entry["trials"]:
            lines.append(f"| {method} | 0 | | | (nothing to tune) |")
            continue
        changed = {k: v for k, v in entry["chosen"].items()
                   if v != entry["trials"][0]["settings"][k]}
        shown = ", ".join(f"{k} = {v:g}" for k, v in changed.items()) or "the defaults"
        lines.append(f"| {method} | {len(entry['trials'])} | {entry['default_score']:.2f} | "
                     f"{entry['chosen_score']:.2f} | {shown} |")
    return "\n".join(lines)


# -- command line ---------------------------------------------------------------------------
def check_same_protocol(previous: dict, config: Fig2bConfig, budget: int, map_name: str):
    """--update: the file's methods were tuned as the new ones will be."""
    if {k: previous.get(k) for k in ("budget", "seed", "experiment")} != \
            protocol(config, budget, map_name):
        raise UserError("--update: the file was tuned with another budget, runs, seed or "
                        "experiment; tune every method again instead")


def merge(previous: dict, result: dict) -> dict:
    """``result`` with the methods of ``previous`` that it did not tune."""
    methods = {**previous["methods"], **result["methods"]}
    order = [m for m in METHODS if m in methods] + [m for m in methods if m not in METHODS]
    return {**result, "methods": {m: methods[m] for m in order},
            "wall_seconds": previous["wall_seconds"] + result["wall_seconds"],
            "cpu_seconds": previous["cpu_seconds"] + result["cpu_seconds"]}


def main(args) -> int:
    """Tune, write the tuned-settings file (with --update, keeping the methods of the file that
    were not tuned now), print the summary."""
    kwargs = {"map_text": load_map(args.map_file).text} if args.map_file is not None else {}
    config = Fig2bConfig(slip=args.slip, seed=args.seed, runs=args.runs, methods=args.methods,
                         **kwargs)
    map_name = args.map_file.stem if args.map_file else "FlagWorld"
    previous = tuned.load(args.out) if args.update and Path(args.out).exists() else None
    if previous is not None:
        check_same_protocol(previous, config, args.budget, map_name)
    result = tune(config, args.budget, Backend.from_args(args), map_name=map_name)
    if previous is not None:
        result = merge(previous, result)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(summary_table(result))
    print(f"wrote {args.out} ({result['wall_seconds']:.0f} s wall, "
          f"{result['cpu_seconds']:.0f} CPU s)")
    return 0


__all__ = ["BUDGET", "RUNS", "TUNING_SEED", "candidates", "default_settings", "summary_table",
           "tune"]
