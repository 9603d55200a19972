"""`imitation-ros experiment fig2b`: the paper's Fig. 2b, ParamImit against exploration-based
learners, extended with model-based methods and learning-from-observation anchors.

Protocols (every run seeded; the world of the learner draws from the ``observer`` stream, its
decisions from the ``baseline`` stream, the mentor's world from the ``mentor`` stream):

* exploration methods and the mentor: phase 1 = the first ``phase1_steps`` (20,000) steps,
  phase 2 = the next ``phase2_steps`` (20,000), learning throughout (Dearden et al. 1998);
* imitation methods (ParamImit, unfactored and factored, through the core's
  :class:`ImitationRun`; BCO; implicit imitation), which also watch the mentor's states: phase 1
  = ``imitation_steps`` (4,000) steps of experience, as in the paper; phase 2 = the next
  ``phase2_steps`` with the policy reached then, frozen (no more learning or mentor data; the
  observer keeps acting epsilon-greedily with its epsilon at that point).

The metric (:func:`block_rewards`): the rewards r_1, r_2, ... of a phase (r_t = R(s_t, a_t), the
reward of the state left at step t) are cut into blocks of ``block`` (200) steps and

    D_b = sum_{k=0}^{199} gamma^k r_{200 b + k + 1}      (discount restarts in every block)
    metric = (1 / B) sum_{b=0}^{B-1} D_b                  (B = phase steps / 200)

the average discounted reward per 200 steps; also the undiscounted U = (1 / B) sum_b sum_k r.
Runs give the mean and a 95% Student-t interval.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from imitation_ros import settings
from imitation_ros.baselines import SEARCH_SPACES as BASELINE_SPACES
from imitation_ros.baselines import make_agent
from imitation_ros.config import PROTOCOL_PARAMETERS, ProtocolConfig
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld, load_map, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.errors import UserError
from imitation_ros.experiments import tuned
from imitation_ros.experiments.dispatch import Backend
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.experiments.summary import mean_interval, paired_difference, with_holm
from imitation_ros.seeding import component_rng

#: ParamImit and ParamImit+R: method id -> the core's ImitationRun model and the protocol
#: settings (names of :data:`imitation_ros.settings.SETTINGS`) that differ from the core's
#: defaults. ParamImit+R explores by its optimism, so its epsilon decays faster and to 0.
PLAN_SETTINGS = {"observer_policy": "plan", "epsilon_end": 0.0, "epsilon_half_life": 500.0}
PARAMIMIT: dict[str, tuple[str, dict]] = {
    "paramimit": ("unfactored", {}),
    "paramimit_factored": ("factored", {}),
    "paramimit_r": ("unfactored", PLAN_SETTINGS),
    "paramimit_r_factored": ("factored", PLAN_SETTINGS),
}
#: The values the tuning protocol may try for the ParamImit methods' settings (by setting
#: name; each method's defaults are among them), as :data:`imitation_ros.baselines.SEARCH_SPACES`
#: declares the baselines': ParamImit's epsilon schedule, and ParamImit+R's with its planner's.
PARAMIMIT_SPACE = {"epsilon_half_life": (250.0, 500.0, 750.0, 1000.0, 1500.0, 2000.0, 3000.0),
                   "epsilon_end": (0.01, 0.02, 0.05, 0.1)}
PARAMIMIT_R_SPACE = {"epsilon_half_life": (250.0, 500.0, 1000.0, 2000.0),
                     "epsilon_end": (0.0, 0.01, 0.05), "plan_known": (1.0, 2.0, 3.0, 5.0, 10.0),
                     "plan_support": (3, 5, 10, 20)}
SEARCH_SPACES = {**BASELINE_SPACES,
                 **{method: PARAMIMIT_R_SPACE if own.get("observer_policy") == "plan"
                    else PARAMIMIT_SPACE for method, (_, own) in PARAMIMIT.items()}}
#: Methods that watch the mentor and get the ParamImit budget.
IMITATION = ("bco", "implicit_imitation", *PARAMIMIT)
#: Every method, in the figure's order (the mentor last, as in the paper).
METHODS = ("uniform", "epsilon_greedy", "boltzmann", "ieql_plus", "bayes_qs_mom",
           "bayes_qs_mix", "bayes_vpi_mom", "bayes_vpi_mix", "prioritized_sweeping",
           "model_based_bayes", "rmax", "psrl", "bco", "implicit_imitation", "paramimit",
           "paramimit_factored", "paramimit_r", "paramimit_r_factored", "mentor")
#: The slowest methods go to the pool first (measured; keeps both cores busy to the end).
SLOWEST_FIRST = ("model_based_bayes", "bayes_vpi_mix", "bayes_qs_mix", "psrl", "rmax",
                 "prioritized_sweeping", "bayes_vpi_mom", "bayes_qs_mom", "implicit_imitation")

METRIC = {
    "phase": "rewards r_1..r_N of the phase, r_t = R(s_t, a_t) (the reward of the state left)",
    "discounted": "mean over blocks b of D_b = sum_{k=0}^{block-1} gamma^k r_{block*b+k+1} "
                  "(the discount restarts at each block)",
    "undiscounted": "mean over blocks b of sum_{k=0}^{block-1} r_{block*b+k+1}",
    "interval": "mean over runs with a 95% Student-t interval",
}


@dataclass(frozen=True)
class Fig2bConfig:
    map_text: str = field(default_factory=lambda: flagworld().text)
    slip: float = settings.default("slip")
    gamma: float = settings.default("gamma")
    seed: int = settings.default("seed")
    runs: int = 10
    phase1_steps: int = 20_000
    phase2_steps: int = 20_000
    imitation_steps: int = 4_000
    block: int = 200
    methods: tuple[str, ...] = METHODS
    #: method -> the settings that replace its defaults (as its ``hyperparameters`` name them;
    #: the tuned ones, see :mod:`imitation_ros.experiments.tune`)
    method_settings: dict = field(default_factory=dict)

    def __post_init__(self):
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise UserError(f"unknown method {', '.join(unknown) or '(none given)'}; "
                            f"expected some of {', '.join(METHODS)}")
        for name in ("slip", "gamma", "seed"):
            settings.get(name).check(getattr(self, name))
        if self.runs < 1:
            raise UserError(f"need runs >= 1, got {self.runs}")
        for name in ("phase1_steps", "phase2_steps", "imitation_steps"):
            if getattr(self, name) < self.block or getattr(self, name) % self.block:
                raise UserError(f"{name} must be a positive multiple of block ({self.block})")

    def mdp(self) -> FlagWorldMDP:
        return FlagWorldMDP(parse_map(self.map_text), slip=self.slip, gamma=self.gamma)

    def steps(self, method: str) -> dict:
        """How long each phase of ``method`` is and whether it still learns in phase 2."""
        if method in IMITATION:
            return {"phase1": self.imitation_steps, "phase2": self.phase2_steps,
                    "learning_in_phase2": False}
        return {"phase1": self.phase1_steps, "phase2": self.phase2_steps,
                "learning_in_phase2": method != "mentor"}

    def protocol_config(self, method: str = "paramimit") -> ProtocolConfig:
        """The core protocol's settings for a ParamImit method: the core's defaults for
        exploration and EM, with the method's own settings of :data:`PARAMIMIT` and then its
        ``method_settings`` (by setting name)."""
        base = ProtocolConfig(map_text=self.map_text, slip=self.slip, gamma=self.gamma,
                              t_max=self.imitation_steps, step=self.block, seed=self.seed)
        return base.with_settings({**PARAMIMIT[method][1],
                                   **self.method_settings.get(method, {})})


def block_rewards(rewards: np.ndarray, gamma: float, block: int) -> tuple[float, float]:
    """(average discounted, average undiscounted) reward per block of a phase's rewards."""
    blocks = np.asarray(rewards, dtype=float).reshape(-1, block)
    return float(np.mean(blocks @ gamma ** np.arange(block))), float(np.mean(blocks.sum(1)))


@functools.lru_cache(maxsize=4)
def _world(map_text: str, slip: float, gamma: float) -> tuple[FlagWorldMDP, Mentor]:
    mdp = FlagWorldMDP(parse_map(map_text), slip=slip, gamma=gamma)
    return mdp, Mentor.solve(mdp)


class _RecordingRun(ImitationRun):
    """ImitationRun that keeps the observer's per-step rewards (the metric needs them)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.rewards: list[float] = []

    def observer_step(self):
        state, action, reward = super().observer_step()
        self.rewards.append(reward)
        return state, action, reward


def run_paramimit(config: Fig2bConfig, method: str, run: int) -> tuple[np.ndarray, dict]:
    """The paper's protocol for ``imitation_steps``, then the frozen observer for phase 2."""
    mdp, mentor = _world(config.map_text, config.slip, config.gamma)
    protocol = config.protocol_config(method)
    model = PARAMIMIT[method][0]
    imitation = _RecordingRun(protocol, model, run, mdp=mdp, mentor=mentor)
    converged = [imitation.phase().converged for _ in range(protocol.t_max // protocol.step)]
    imitation.freeze()
    for _ in range(config.phase2_steps):
        imitation.observer_step()
    hyper = {"model": model, "refit_every": protocol.step,
             "epsilon": asdict(protocol.epsilon), "em": asdict(protocol.em),
             "plan": asdict(protocol.plan), "phase2_epsilon": imitation.observer.epsilon}
    return np.array(imitation.rewards), hyper, {"fits": len(converged),
                                                "converged": int(sum(converged))}


def run_baseline(config: Fig2bConfig, method: str, run: int) -> tuple[np.ndarray, dict]:
    """One agent of :data:`BASELINES` through both phases."""
    mdp, mentor = _world(config.map_text, config.slip, config.gamma)
    steps = config.steps(method)
    world = "mentor" if method == "mentor" else "observer"
    env = GridEnvironment(mdp, component_rng(config.seed, world, run))
    agent = make_agent(method, mdp, component_rng(config.seed, "baseline", run),
                       mentor_actions=mentor.actions, **config.method_settings.get(method, {}))
    mentor_env = GridEnvironment(mdp, component_rng(config.seed, "mentor", run))
    total, learn_until = steps["phase1"] + steps["phase2"], steps["phase1"]
    if steps["learning_in_phase2"]:
        learn_until = total
    rewards = np.zeros(total)
    agent.reset(env.state)
    for t in range(total):
        learning = t < learn_until
        if learning and agent.observes_mentor:
            state = mentor_env.state
            agent.observe_mentor(state, mentor_env.step(int(mentor.actions[state]))[0])
        state = env.state
        action = agent.act(state)
        next_state, reward = env.step(action)
        if learning:
            agent.observe(state, action, reward, next_state)
        rewards[t] = reward
    return rewards, agent.hyperparameters, None


def run_one(config: Fig2bConfig, method: str, run: int) -> dict:
    """One run of one method: its phase metrics, settings and CPU seconds."""
    started = time.process_time()
    runner = run_paramimit if method in PARAMIMIT else run_baseline
    rewards, hyper, fits = runner(config, method, run)
    split = config.steps(method)["phase1"]
    p1, u1 = block_rewards(rewards[:split], config.gamma, config.block)
    p2, u2 = block_rewards(rewards[split:], config.gamma, config.block)
    return {"method": method, "run": run, "phase1": p1, "phase2": p2, "phase1_undiscounted": u1,
            "phase2_undiscounted": u2, "hyperparameters": hyper, "em_fits": fits,
            "seconds": time.process_time() - started}


def run_task(task: tuple[dict, str, int]) -> dict:
    """:func:`run_one` of a (config as a dict, method, run) task: what a backend runs."""
    config_dict, method, run = task
    config_dict = {**config_dict, "methods": tuple(config_dict["methods"])}
    return run_one(Fig2bConfig(**config_dict), method, run)


def slowest_first(methods) -> list[str]:
    """``methods`` with the slowest first (keeps every worker busy to the end)."""
    return sorted(methods, key=lambda m: SLOWEST_FIRST.index(m)
                  if m in SLOWEST_FIRST else len(SLOWEST_FIRST))


def run_experiment(config: Fig2bConfig, backend: Backend = Backend(),
                   progress: bool = True) -> dict:
    """Every run of every method; returns the results.json content."""
    tasks = [(asdict(config), m, r) for m in slowest_first(config.methods)
             for r in range(config.runs)]
    outcomes: dict[str, list] = {m: [None] * config.runs for m in config.methods}
    started = time.perf_counter()
    for out in backend.map(run_task, tasks, desc="fig2b runs", progress=progress):
        outcomes[out["method"]][out["run"]] = out
    mdp, mentor = _world(config.map_text, config.slip, config.gamma)
    results = {"config": {**asdict(config), "methods": list(config.methods), "metric": METRIC,
                          **backend.describe(),
                          "wall_seconds": time.perf_counter() - started,
                          "mentor_value_start": float(mentor.values[mdp.start_state])},
               "methods": {}}
    for method in config.methods:
        runs = outcomes[method]
        entry = {}
        for key in ("phase1", "phase2", "phase1_undiscounted", "phase2_undiscounted"):
            values = [r[key] for r in runs]
            entry[key] = {k: v[0] for k, v in mean_interval(values).items()}
            entry.setdefault("runs", {})[key] = values
        entry["steps"] = config.steps(method)
        entry["hyperparameters"] = runs[0]["hyperparameters"]
        if runs[0]["em_fits"] is not None:
            fits = sum(r["em_fits"]["fits"] for r in runs)
            done = sum(r["em_fits"]["converged"] for r in runs)
            entry["em_fits"] = {"fits": fits, "converged": done, "converged_share": done / fits}
        seconds = [r["seconds"] for r in runs]
        entry["seconds"] = {"total": float(np.sum(seconds)), "per_run": float(np.mean(seconds))}
        results["methods"][method] = entry
    results["comparisons"] = comparisons(results["methods"])
    return results


#: The methods every other one is compared with (paired over the runs, Holm-corrected).
COMPARED_WITH = ("paramimit", "paramimit_factored", "paramimit_r", "paramimit_r_factored")


def comparisons(entries: dict) -> dict:
    """The paired tests of every method against each of :data:`COMPARED_WITH` that ran."""
    return {ref: paired_comparisons(entries, ref) for ref in COMPARED_WITH if ref in entries}


def paired_comparisons(entries: dict, reference: str, alpha: float = 0.05) -> dict:
    """Each method's phase-2 metric against ``reference``'s, paired by run (run r of every
    method has the same seeded streams): mean difference (method - reference), its 95%
    interval, the two-sided paired t-test's p-value and Holm's adjustment over the family."""
    base = entries[reference]["runs"]["phase2"]
    out = {method: paired_difference(entries[method]["runs"]["phase2"], base)
           for method in entries if method != reference}
    return {"test": "paired t-test over runs, two-sided, Holm-corrected", "alpha": alpha,
            "methods": with_holm(out, alpha)}


# -- command line ---------------------------------------------------------------------------
def config_from_args(args, chosen: dict[str, dict]) -> Fig2bConfig:
    """The experiment of the command line's settings (see :mod:`imitation_ros.cli.fig2b`) with
    the ``chosen`` settings of each method (:func:`imitation_ros.experiments.tuned.for_report`)."""
    kwargs = {"map_text": load_map(args.map_file).text} if args.map_file is not None else {}
    return Fig2bConfig(slip=args.slip, seed=args.seed, runs=args.runs, methods=args.methods,
                       method_settings={m: s for m, s in chosen.items() if m in args.methods},
                       **kwargs)


#: What two runs must share for their methods to sit in one results.json (``--update``).
SHARED = ("map_text", "slip", "gamma", "seed", "runs", "phase1_steps", "phase2_steps",
          "imitation_steps", "block", "map_name")


def settings_used(method: str, hyperparameters: dict) -> dict:
    """The settings a run of ``method`` used, by the names of its search space (ParamImit's
    nested protocol options by their setting names)."""
    if method not in PARAMIMIT:
        return hyperparameters
    used = {}
    for path, name in PROTOCOL_PARAMETERS.items():
        parent, _, leaf = path.rpartition(".")
        if leaf in hyperparameters.get(parent, {}):
            used[name] = hyperparameters[parent][leaf]
    return used


def check_mergeable(previous: dict, config: Fig2bConfig, recorded: dict,
                    chosen: dict[str, dict]) -> None:
    """--update: ``previous`` results.json was made as a run of ``config`` will be, and each
    method it keeps ran with the ``chosen`` settings (the tuned file's)."""
    expected = {**asdict(config), **recorded}
    differ = [k for k in SHARED if previous["config"].get(k) != expected.get(k)]
    if differ:
        raise UserError(f"--update: results.json was made with another {', '.join(differ)}; "
                        "run every method again instead")
    for method, entry in previous["methods"].items():
        wanted = chosen.get(method, {})
        used = settings_used(method, entry["hyperparameters"])
        if method not in config.methods and any(used.get(k) != v for k, v in wanted.items()):
            raise UserError(f"--update: {method} ran with other settings than --tuned gives it; "
                            "add it to --methods")


def merge_results(previous: dict, results: dict) -> dict:
    """``results`` with the methods of ``previous`` it did not run (the same experiment: every
    run is seeded, so a method's runs do not depend on which other methods ran)."""
    methods = {**previous["methods"], **results["methods"]}
    order = [m for m in METHODS if m in methods] + [m for m in methods if m not in METHODS]
    config = {**results["config"], "methods": order,
              "updated": [*(m for m in previous["config"].get("updated", [])
                            if m not in results["methods"]), *results["methods"]],
              "wall_seconds": previous["config"]["wall_seconds"]
              + results["config"]["wall_seconds"]}
    merged = {m: methods[m] for m in order}
    return {**results, "config": config, "methods": merged, "comparisons": comparisons(merged)}


def main(args) -> int:
    """Run every method (with --update: only --methods, keeping the others of --out's
    results.json), write results.json and fig2b.png, print the summary table."""
    chosen, tuning = tuned.for_report(args.tuned, args.seed)
    config = config_from_args(args, chosen)
    recorded = {"map_name": args.map_file.stem if args.map_file else "FlagWorld",
                "tuning": tuning}
    previous = None
    if args.update and (args.out / "results.json").exists():
        previous = json.loads((args.out / "results.json").read_text())
        check_mergeable(previous, config, recorded, chosen)
    results = run_experiment(config, Backend.from_args(args))
    results["config"].update(recorded)
    if previous is not None:
        results = merge_results(previous, results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    plot_fig2b(results, args.out / "fig2b.png")
    print(summary_table(results))
    print(f"wrote {args.out / 'results.json'} and {args.out / 'fig2b.png'} "
          f"({results['config']['wall_seconds']:.1f} s)")
    return 0


def summary_table(results: dict) -> str:
    """A Markdown table: both phases, the paired tests against ParamImit (factored and not),
    the share of EM fits that converged and CPU seconds per run."""
    refs = [r for r in ("paramimit", "paramimit_factored") if r in results.get("comparisons", {})]
    lines = ["| method | steps, phase 1 + 2 | phase 2, discounted / 200 steps [95% CI] | "
             "phase 1, discounted | phase 2, undiscounted | " +
             "".join(f"vs `{r}`: difference, Holm p | " for r in refs) +
             "EM fits converged | CPU s / run |",
             "|---|---|---:|---:|---:|" + "---|" * len(refs) + "---:|---:|"]
    for method, e in results["methods"].items():
        steps = e["steps"]
        frozen = "" if steps["learning_in_phase2"] or method == "mentor" else " (frozen)"
        p2, p1, u2 = e["phase2"], e["phase1"], e["phase2_undiscounted"]
        tests = ""
        for ref in refs:
            c = results["comparisons"][ref]["methods"].get(method)
            tests += "- | " if c is None else \
                f"{c['difference']:+.2f}, {_p(c['p_holm'])} ({c['verdict']}) | "
        fits = e.get("em_fits")
        share = "-" if fits is None else f"{100 * fits['converged_share']:.0f}%"
        lines.append(f"| `{method}` | {steps['phase1']:,} + {steps['phase2']:,}{frozen} | "
                     f"**{p2['mean']:.2f}** [{p2['lo']:.2f}, {p2['hi']:.2f}] | "
                     f"{p1['mean']:.2f} | {u2['mean']:.1f} | {tests}{share} | "
                     f"{e['seconds']['per_run']:.1f} |")
    return "\n".join(lines)


def _p(p: float) -> str:
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


FAMILY_COLOURS = {"model-free": "tab:blue", "bayesian": "tab:purple", "model-based": "tab:green",
                  "observation": "tab:orange", "ours": "tab:red", "mentor": "black"}


def family(method: str) -> str:
    if method in PARAMIMIT:
        return "ours"
    if method == "mentor":
        return "mentor"
    if method in ("bco", "implicit_imitation"):
        return "observation"
    if method.startswith("bayes_"):
        return "bayesian"
    if method in ("prioritized_sweeping", "model_based_bayes", "rmax", "psrl"):
        return "model-based"
    return "model-free"


def plot_fig2b(results: dict, path: Path) -> Path:
    """Bars: phase-2 metric per method with 95% intervals; diamonds: phase 1."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    methods = list(results["methods"])
    entries = [results["methods"][m] for m in methods]
    x = np.arange(len(methods))

    def column(phase, key):
        return np.array([e[phase][key] for e in entries], dtype=float)

    fig, ax = plt.subplots(figsize=(max(6, 0.65 * len(methods) + 2), 4.8),
                           constrained_layout=True)
    mean2 = column("phase2", "mean")
    err2 = np.vstack([mean2 - column("phase2", "lo"), column("phase2", "hi") - mean2])
    colours = [FAMILY_COLOURS[family(m)] for m in methods]
    ax.bar(x, mean2, yerr=err2, color=colours, alpha=0.85, capsize=3,
           error_kw={"linewidth": 1})
    mean1 = column("phase1", "mean")
    err1 = np.vstack([mean1 - column("phase1", "lo"), column("phase1", "hi") - mean1])
    ax.errorbar(x, mean1, yerr=err1, fmt="D", color="dimgray", markersize=4, capsize=2,
                linewidth=0.8, label="phase 1")
    labels = [f"{m}\n({e['steps']['phase1'] // 1000}k)" if m in IMITATION else m
              for m, e in zip(methods, entries)]
    ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=8)
    config = results["config"]
    ax.set_ylabel(f"average discounted reward per {config['block']} steps")
    fits = [e["em_fits"] for e in entries if e.get("em_fits")]
    share = sum(f["converged"] for f in fits) / max(sum(f["fits"] for f in fits), 1)
    converged = f"; EM fits converged: {100 * share:.0f}%" if fits else ""
    ax.set_title(f"Fig. 2b on {config.get('map_name', 'FlagWorld')}: phase 2 (bars) after "
                 f"{config['phase1_steps']:,} steps, imitation after "
                 f"{config['imitation_steps']:,} ({config['runs']} runs, 95% CI{converged})",
                 fontsize=9)
    handles = [Patch(color=c, label=f) for f, c in FAMILY_COLOURS.items()
               if any(family(m) == f for m in methods)]
    handles.append(ax.get_legend_handles_labels()[0][0])
    ax.legend(handles=handles, fontsize=7, loc="upper left")
    ax.grid(axis="y", alpha=0.3)
    path = Path(path)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


__all__ = ["Fig2bConfig", "METHODS", "block_rewards", "run_experiment", "run_one",
           "summary_table", "plot_fig2b"]
