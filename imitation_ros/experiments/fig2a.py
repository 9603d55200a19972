"""`imitation-ros experiment fig2a`: the paper's Fig. 2a (and, with the factored model, Fig. 3b).

T grows from 0 to t_max in steps of ``step``; after each phase the learner refits on all data so
far. Every run is seeded and independent; runs are spread over the machine's cores.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

from tqdm import tqdm

from imitation_ros.config import MODELS, EMSettings, ProtocolConfig
from imitation_ros.control.exploration import EpsilonSchedule
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.gridmap import load_map
from imitation_ros.errors import UserError
from imitation_ros.experiments.arguments import (
    add_batch_arguments,
    add_world_arguments,
    positive_int,
)
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.experiments.summary import mean_interval
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.evaluation import (
    PhaseMetrics,
    dynamics_errors,
    mean_over,
    policy_errors,
)
from imitation_ros.learning.statistics import TransitionCounts

#: The curves written to results.json (each as mean / lo / hi over runs).
CURVES = ("pi_error", "pi_error_visited", "tau_error", "tau_error_visited", "reward",
          "mentor_reward", "log_likelihood", "value_start", "value_start_greedy", "epsilon",
          "fit_seconds", "em_iterations")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=positive_int, default=50, help="independent runs (50)")
    parser.add_argument("--t-max", type=int, default=5000, help="last T (5000)")
    parser.add_argument("--step", type=int, default=200, help="steps per phase (200)")
    parser.add_argument("--model", choices=(*MODELS, "both"), default="both")
    add_world_arguments(parser)
    add_batch_arguments(parser, "fig2a")
    parser.add_argument("--epsilon-start", type=float, default=EpsilonSchedule.start)
    parser.add_argument("--epsilon-end", type=float, default=EpsilonSchedule.end)
    parser.add_argument("--epsilon-half-life", type=float, default=EpsilonSchedule.half_life,
                        help="observer steps over which epsilon halves")
    parser.add_argument("--n-iter", type=int, default=EMSettings.n_iter, help="max EM iterations")
    parser.add_argument("--tol", type=float, default=EMSettings.tol,
                        help="EM tolerance on the objective per observed transition")



def config_from_args(args) -> ProtocolConfig:
    kwargs = {}
    if args.map is not None:
        kwargs["map_text"] = load_map(args.map).text
    try:
        epsilon = EpsilonSchedule(args.epsilon_start, args.epsilon_end, args.epsilon_half_life)
        em = EMSettings(n_iter=args.n_iter, tol=args.tol)
        # validates the EM settings before any worker starts
        ImitationEM(1, 1, n_iter=em.n_iter, tol=em.tol)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return ProtocolConfig(slip=args.slip, t_max=args.t_max, step=args.step, seed=args.seed,
                          epsilon=epsilon, em=em, **kwargs)


def run(args) -> int:
    config = config_from_args(args)
    models = MODELS if args.model == "both" else (args.model,)
    started = time.perf_counter()
    results = run_experiment(config, models, args.runs, workers=args.workers)
    results["wall_seconds"] = time.perf_counter() - started
    results["config"]["map_name"] = args.map.stem if args.map else "FlagWorld"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    from imitation_ros.experiments.plots import plot_fig2a
    plot_fig2a(results, args.out / "fig2a.png")
    print(summary_table(results))
    print(f"wrote {args.out / 'results.json'} and {args.out / 'fig2a.png'} "
          f"({results['wall_seconds']:.1f} s)")
    return 0


def _one_run(task) -> tuple[str, int, list[PhaseMetrics]]:
    config_dict, model, run_index = task
    config = ProtocolConfig.from_dict(config_dict)
    return model, run_index, ImitationRun(config, model, run_index).run_all()


def run_experiment(config: ProtocolConfig, models, runs: int, workers: int = 1,
                   progress: bool = True) -> dict:
    """All runs of all models; returns the results.json content (without wall time)."""
    mdp = config.mdp()
    mentor = Mentor.solve(mdp, config.value_tol)
    tasks = [(config.to_dict(), model, r) for model in models for r in range(runs)]
    curves: dict[str, list] = {model: [None] * runs for model in models}
    bar = tqdm(total=len(tasks), desc="fig2a runs", unit="run", disable=not progress)
    if workers > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
            for model, r, curve in pool.map(_one_run, tasks):
                curves[model][r] = curve
                bar.update()
    else:
        for task in tasks:
            model, r, curve = _one_run(task)
            curves[model][r] = curve
            bar.update()
    bar.close()
    return collect_results(config, mdp, mentor, curves)


def collect_results(config: ProtocolConfig, mdp, mentor: Mentor,
                    curves: dict[str, list[list[PhaseMetrics]]]) -> dict:
    """The results.json content of the runs' curves (model -> one list of metrics per run)."""
    runs = len(next(iter(curves.values())))
    results = {
        "config": {**config.to_dict(), "runs": runs, "models": list(curves)},
        "mentor_value_start": float(mentor.values[mdp.start_state]),
        "uniform_error": {model: uniform_errors(mdp, mentor, model) for model in curves},
        "models": {},
    }
    for model, model_curves in curves.items():
        entry = {"T": [p.T for p in model_curves[0]]}
        for name in CURVES:
            entry[name] = mean_interval([[getattr(p, name) for p in curve]
                                         for curve in model_curves])
        results["models"][model] = entry
    return results


def uniform_errors(mdp, mentor: Mentor, model: str) -> dict[str, float]:
    """The error of uniform parameters (an EM fit on no data is exactly uniform)."""
    factoring = mdp.factoring() if model == "factored" else None
    empty = ImitationEM(mdp.n_states, mdp.n_actions, factoring=factoring).fit(
        TransitionCounts(mdp.n_states, mdp.n_actions))
    return {"pi": mean_over(policy_errors(empty.pi_, mentor.policy)),
            "tau": mean_over(dynamics_errors(empty, mdp))}


def summary_table(results: dict) -> str:
    """A short text table of the curves at a few T."""
    lines = [f"mentor V(start) = {results['mentor_value_start']:.3f}"]
    header = (f"{'model':<11} {'T':>5} {'pi err':>7} {'pi vis':>7} {'tau err':>7} {'tau vis':>7}"
              f" {'reward':>7} {'V(S)':>6} {'V/V*':>5}")
    lines.append(header)
    for model, entry in results["models"].items():
        T = entry["T"]
        picks = sorted({0, len(T) // 4, len(T) // 2, 3 * len(T) // 4, len(T) - 1})
        for i in picks:
            def m(name):
                value = entry[name]["mean"][i]
                return float("nan") if value is None else value
            ratio = m("value_start") / results["mentor_value_start"]
            lines.append(f"{model:<11} {T[i]:>5} {m('pi_error'):>7.3f}"
                         f" {m('pi_error_visited'):>7.3f} {m('tau_error'):>7.3f}"
                         f" {m('tau_error_visited'):>7.3f}"
                         f" {m('reward'):>7.2f} {m('value_start'):>6.3f} {ratio:>5.2f}")
    return "\n".join(lines)
