"""`imitation-ros experiment fig2a`: the paper's Fig. 2a (and, with the factored model, Fig. 3b).

T grows from 0 to t_max in steps of ``step``; after each phase the learner refits on all data so
far. Every run is seeded and independent; runs are spread over the machine's cores.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor

from tqdm import tqdm

from imitation_ros.config import (
    MODELS,
    EMSettings,
    ProtocolConfig,
    epsilon_schedule,
    plan_settings,
)
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.gridmap import load_map
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.experiments.summary import mean_interval, write_outputs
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
          "fit_seconds", "em_iterations", "converged")


def config_from_args(args) -> ProtocolConfig:
    """The protocol of the command line's settings (see :mod:`imitation_ros.cli.fig2a`)."""
    kwargs = {}
    if args.map_file is not None:
        kwargs["map_text"] = load_map(args.map_file).text
    em = EMSettings(n_iter=args.em_n_iter, tol=args.em_tol)
    return ProtocolConfig(slip=args.slip, t_max=args.t_max, step=args.refit_every,
                          seed=args.seed, epsilon=epsilon_schedule(args), em=em,
                          plan=plan_settings(args), **kwargs)


def main(args) -> int:
    """Run every run of every model, write results.json and fig2a.png, print the summary."""
    config = config_from_args(args)
    models = MODELS if args.model == "both" else (args.model,)
    started = time.perf_counter()
    results = run_experiment(config, models, args.runs, workers=args.workers)
    results["wall_seconds"] = time.perf_counter() - started
    results["config"]["map_name"] = args.map_file.stem if args.map_file else "FlagWorld"
    from imitation_ros.experiments.plots import plot_fig2a
    written = write_outputs(args.out, results, "fig2a.png", plot_fig2a)
    print(summary_table(results))
    print(written)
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
        fits = [p.converged for curve in model_curves for p in curve[1:]]
        entry["em_fits"] = {"fits": len(fits), "converged": int(sum(fits)),
                            "converged_share": sum(fits) / len(fits) if fits else 1.0}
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
            # (a map without flags has no reward: the mentor's value is 0 too)
            mentor = results["mentor_value_start"]
            ratio = m("value_start") / mentor if mentor else float("nan")
            lines.append(f"{model:<11} {T[i]:>5} {m('pi_error'):>7.3f}"
                         f" {m('pi_error_visited'):>7.3f} {m('tau_error'):>7.3f}"
                         f" {m('tau_error_visited'):>7.3f}"
                         f" {m('reward'):>7.2f} {m('value_start'):>6.3f} {ratio:>5.2f}")
    return "\n".join(lines)
