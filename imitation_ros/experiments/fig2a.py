"""`imitation-ros experiment fig2a`: the paper's Fig. 2a (and, with the factored model, Fig. 3b).

T grows from 0 to t_max in steps of ``step``; after each phase the learner refits on all data so
far. Every run is seeded and independent; runs go to a backend (:mod:`.dispatch`: the machine's
cores, or Ray). Each model's observer explores with the epsilon schedule tuned for its ParamImit
method (:mod:`.tuned`) unless the command line gives one.
"""

from __future__ import annotations

import dataclasses
import time

from imitation_ros import settings
from imitation_ros.config import MODELS, EMSettings, ProtocolConfig, plan_settings
from imitation_ros.control.exploration import EpsilonSchedule
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.gridmap import load_map
from imitation_ros.experiments import tuned
from imitation_ros.experiments.dispatch import Backend
from imitation_ros.experiments.fig2b import PARAMIMIT
from imitation_ros.experiments.protocol import ImitationRun, solved_world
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

#: The fields of the observer's epsilon schedule (flags and settings ``epsilon_<field>``).
EPSILON_FIELDS = ("start", "end", "half_life")


def config_from_args(args) -> ProtocolConfig:
    """The protocol of the command line's settings (see :mod:`imitation_ros.cli.fig2a`); its
    epsilon schedule is the table's defaults where no flag gives a field."""
    kwargs = {}
    if args.map_file is not None:
        kwargs["map_text"] = load_map(args.map_file).text
    em = EMSettings(n_iter=args.em_n_iter, tol=args.em_tol)
    epsilon = schedule_from_args(args, {})
    return ProtocolConfig(slip=args.slip, t_max=args.t_max, step=args.refit_every,
                          seed=args.seed, epsilon=epsilon, em=em, plan=plan_settings(args),
                          **kwargs)


def schedule_from_args(args, tuned_fields: dict) -> EpsilonSchedule:
    """Each field from its flag if given, else from ``tuned_fields`` (by setting name), else
    the table's default."""
    fields = {}
    for f in EPSILON_FIELDS:
        name, given = f"epsilon_{f}", getattr(args, f"epsilon_{f}")
        fields[f] = given if given is not None else tuned_fields.get(name, settings.default(name))
    return EpsilonSchedule(**fields)


def model_schedules(args, models, chosen: dict[str, dict]) -> dict[str, EpsilonSchedule]:
    """model -> its observer's schedule, with the settings ``chosen`` for the ParamImit method
    of the model and --observer-policy where no flag gives a field."""
    method_of = {(model, own.get("observer_policy", "imitate")): method
                 for method, (model, own) in PARAMIMIT.items()}
    return {model: schedule_from_args(args, chosen.get(method_of[(model, args.observer_policy)],
                                                       {}))
            for model in models}


def main(args) -> int:
    """Run every run of every model, write results.json and fig2a.png, print the summary."""
    chosen, tuning = tuned.for_report(args.tuned, args.seed)
    config = config_from_args(args)
    models = MODELS if args.model == "both" else (args.model,)
    started = time.perf_counter()
    results = run_experiment(config, models, args.runs, Backend.from_args(args),
                             schedules=model_schedules(args, models, chosen))
    results["wall_seconds"] = time.perf_counter() - started
    results["config"]["map_name"] = args.map_file.stem if args.map_file else "FlagWorld"
    results["config"]["tuning"] = tuning
    from imitation_ros.experiments.plots import plot_fig2a
    written = write_outputs(args.out, results, "fig2a.png", plot_fig2a)
    print(summary_table(results))
    print(written)
    return 0


def run_task(task: tuple[dict, str, int]) -> tuple[str, int, list[PhaseMetrics]]:
    """One run of a (config as a dict, model, run) task: what a backend runs."""
    config_dict, model, run_index = task
    config = ProtocolConfig.from_dict(config_dict)
    return model, run_index, ImitationRun(config, model, run_index).run_all()


def run_experiment(config: ProtocolConfig, models, runs: int, backend: Backend = Backend(),
                   progress: bool = True,
                   schedules: dict[str, EpsilonSchedule] | None = None) -> dict:
    """All runs of all models (each with its epsilon schedule in ``schedules``, else
    ``config``'s); returns the results.json content (without wall time)."""
    mdp, mentor = solved_world(config)
    schedules = {model: (schedules or {}).get(model, config.epsilon) for model in models}
    tasks = [(dataclasses.replace(config, epsilon=schedules[model]).to_dict(), model, r)
             for model in models for r in range(runs)]
    curves: dict[str, list] = {model: [None] * runs for model in models}
    for model, r, curve in backend.map(run_task, tasks, desc="fig2a runs", progress=progress):
        curves[model][r] = curve
    results = collect_results(config, mdp, mentor, curves, schedules)
    results["config"].update(backend.describe())
    return results


def collect_results(config: ProtocolConfig, mdp, mentor: Mentor,
                    curves: dict[str, list[list[PhaseMetrics]]],
                    schedules: dict[str, EpsilonSchedule] | None = None) -> dict:
    """The results.json content of the runs' curves (model -> one list of metrics per run);
    each model records its observer's epsilon schedule (``schedules``, else ``config``'s)."""
    runs = len(next(iter(curves.values())))
    schedules = schedules or {}
    results = {
        "config": {**{k: v for k, v in config.to_dict().items() if k != "epsilon"},
                   "runs": runs, "models": list(curves)},
        "mentor_value_start": float(mentor.values[mdp.start_state]),
        "uniform_error": {model: uniform_errors(mdp, mentor, model) for model in curves},
        "models": {},
    }
    for model, model_curves in curves.items():
        entry = {"T": [p.T for p in model_curves[0]],
                 "epsilon_schedule": dataclasses.asdict(schedules.get(model, config.epsilon))}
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
