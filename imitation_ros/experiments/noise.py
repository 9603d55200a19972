"""`imitation-ros experiment noise`: imitation when the mentor is seen through a sensor (issue 10).

Each run is the batch protocol (:class:`~imitation_ros.experiments.protocol.ImitationRun`) with
the mentor's true states passed through a sensor (:mod:`imitation_ros.domain.sensor`) drawing
from its own seeded stream; the observer's own experience stays exact. Two learners see the same
observations:

- **naive**: today's EM fed each observation as if it were the state
  (:meth:`~imitation_ros.domain.sensor.Sensor.naive_state`: the reported cell, no flags where
  they are hidden); a missing frame is a gap, and a transition the factored model calls
  impossible is dropped and counted (``impossible``);
- **aware**: the forward-backward EM with the sensor's model
  (:class:`~imitation_ros.learning.observed.ObservedImitationEM`).

The metrics at T = t_max, mean and 95% interval over runs: V(start) of the observer's policy
around the estimate over the mentor's V*(start) (``value_start_ratio``), the pi^m error on the
states the mentor truly visited (``pi_error_visited``) and the tau error over all pairs
(``tau_error``). The two learners share each run's seeded streams, so ``paired`` compares
them run by run (:func:`paired_tests`).
"""

from __future__ import annotations

import itertools
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from tqdm import tqdm

from imitation_ros.config import ProtocolConfig
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.sensor import make_sensor
from imitation_ros.experiments.fig2a import config_from_args
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.experiments.summary import (
    em_fits,
    mean_interval,
    paired_difference,
    with_holm,
    write_outputs,
)
from imitation_ros.learning.evaluation import mean_over, policy_errors
from imitation_ros.seeding import component_rng

LEARNERS = ("naive", "aware")
METRICS = ("value_start_ratio", "pi_error_visited", "tau_error", "impossible", "fit_seconds")
#: per run, summed over runs rather than averaged: the EM fits and how many converged
FIT_COUNTS = ("fits", "converged")
#: the metrics each record keeps run by run, and the paired tests compare (-> higher is better)
PAIRED_METRICS = {"value_start_ratio": True, "pi_error_visited": False}


class SensedRun(ImitationRun):
    """One run of the protocol with the mentor seen through ``sensor`` by the ``learner`` kind
    (``"naive"`` or ``"aware"``); ``window``: the aware learner's (``observation_window``, 0:
    every refit smooths every frame)."""

    def __init__(self, config: ProtocolConfig, model: str, run: int, sensor, learner: str,
                 mdp=None, mentor=None, window: int = 0):
        if learner not in LEARNERS:
            raise ValueError(f"learner must be one of {', '.join(LEARNERS)}, got {learner!r}")
        if window and learner != "aware":
            raise ValueError("a window is the aware learner's")
        self.sensor, self.kind, self.window = sensor, learner, window
        self.sensor_rng = component_rng(config.seed, "sensor", run)
        self.visited: set[int] = set()
        super().__init__(config, model, run, mdp=mdp, mentor=mentor)

    def learner_options(self) -> dict:
        return {"sensor": self.sensor, "window": self.window or None} \
            if self.kind == "aware" else {}

    def observe_mentor(self, t: int, state: int, episode_start: bool = False) -> None:
        self.visited.add(int(state))
        observation = self.sensor.sample(state, self.sensor_rng)
        if self.kind == "aware":
            self.learner.observe_mentor_observation(t, observation, episode_start)
        elif observation is not None:
            self.learner.observe_mentor(t, self.sensor.naive_state(observation), episode_start)

    def final(self) -> dict:
        """Run to t_max; the metrics at the end."""
        seconds, converged = 0.0, []
        for _ in range(self.config.t_max // self.config.step):
            phase = self.phase()
            seconds += phase.fit_seconds
            converged.append(phase.converged)
        metrics = self.metrics()
        mentor_value = float(self.mentor.values[self.mdp.start_state])
        visited = np.zeros(self.mdp.n_states, dtype=bool)
        visited[list(self.visited)] = True
        return {"value_start_ratio": metrics.value_start / mentor_value,
                "pi_error_visited": mean_over(policy_errors(self.learner.pi_hat,
                                                            self.mentor.policy), visited),
                "tau_error": metrics.tau_error,
                "impossible": self.learner.rejected.get("mentor_impossible_transition", 0),
                "fit_seconds": seconds, "fits": len(converged), "converged": int(sum(converged))}


def _one_run(task):
    config_dict, observation, noise, dropout, model, learner, run = task
    config = ProtocolConfig.from_dict(config_dict)
    sensor = make_sensor(config.grid(), observation, noise, dropout)
    return task[1:], SensedRun(config, model, run, sensor, learner).final()


def run_experiment(config: ProtocolConfig, observation: str, noises, dropouts, models, runs: int,
                   workers: int = 1, progress: bool = True) -> dict:
    """Every run of every (noise, dropout, model, learner); the results.json content."""
    mdp = config.mdp()
    make_sensor(mdp.grid, observation, max(noises), max(dropouts))   # bad values fail now
    mentor = Mentor.solve(mdp, config.value_tol)
    tasks = [(config.to_dict(), observation, noise, dropout, model, learner, run)
             for noise, dropout, model, learner, run in
             itertools.product(noises, dropouts, models, LEARNERS, range(runs))]
    # the slow ones (dropout, then noise) first, so the workers finish together
    tasks.sort(key=lambda t: (-t[3], -t[2], t[4] == "factored"))
    outcomes: dict[tuple, list[dict]] = {}
    bar = tqdm(total=len(tasks), desc="noise runs", unit="run", disable=not progress)
    if workers > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
            for key, result in pool.map(_one_run, tasks):
                outcomes.setdefault(key[:-1], []).append(result)
                bar.update()
    else:
        for task in tasks:
            key, result = _one_run(task)
            outcomes.setdefault(key[:-1], []).append(result)
            bar.update()
    bar.close()
    records = []
    for noise, dropout, model, learner in itertools.product(noises, dropouts, models, LEARNERS):
        results = outcomes[(observation, noise, dropout, model, learner)]
        record = {"observation": observation, "noise": noise, "dropout": dropout,
                  "model": model, "learner": learner}
        for name in METRICS:
            interval = mean_interval([[r[name]] for r in results])
            record[name] = {key: values[0] for key, values in interval.items()}
        record["em_fits"] = em_fits(results)
        # run r of both learners shares its seeded streams: kept for the paired tests
        record["runs"] = {name: [r[name] for r in results] for name in PAIRED_METRICS}
        records.append(record)
    return {"config": {**config.to_dict(), "observation": observation, "noise": list(noises),
                       "dropout": list(dropouts), "models": list(models), "runs": runs},
            "mentor_value_start": float(mentor.values[mdp.start_state]),
            "em_fits": em_fits([r["em_fits"] for r in records]),
            "results": records, "paired": paired_tests(records)}


def paired_tests(records: list[dict], alpha: float = 0.05) -> list[dict]:
    """Aware against naive on each metric of :data:`PAIRED_METRICS`, run by run, at every
    (noise, dropout, model) but those of the cell sensor without noise and dropout (there it is
    the exact sensor, and the two learners are one): the mean difference aware - naive, its 95%
    interval, the paired t-test's p-value and Holm's adjustment over the cells (one family per
    metric)."""
    by_cell = {(r["noise"], r["dropout"], r["model"], r["learner"]): r for r in records}
    exact = {(r["noise"], r["dropout"], r["model"]) for r in records
             if r["observation"] == "cell" and not r["noise"] and not r["dropout"]}
    cells = [cell[:3] for cell in by_cell if cell[3] == "aware" and cell[:3] not in exact]
    out = [{"noise": noise, "dropout": dropout, "model": model} for noise, dropout, model in cells]
    for metric, higher_is_better in PAIRED_METRICS.items():
        family = {cell: paired_difference(by_cell[(*cell, "aware")]["runs"][metric],
                                          by_cell[(*cell, "naive")]["runs"][metric])
                  for cell in cells}
        for entry, tested in zip(out, with_holm(family, alpha, higher_is_better).values()):
            entry[metric] = tested
    return out


def main(args) -> int:
    """Run the experiment, write results.json and noise.png, print the table."""
    config = config_from_args(args)
    started = time.perf_counter()
    results = run_experiment(config, args.observation, args.noise, args.dropout, args.models,
                             args.runs, workers=args.workers)
    results["wall_seconds"] = time.perf_counter() - started
    results["config"]["map_name"] = args.map_file.stem if args.map_file else "FlagWorld"
    from imitation_ros.experiments.plots import plot_noise
    written = write_outputs(args.out, results, "noise.png", plot_noise)
    print(summary_table(results))
    print(written)
    return 0


def summary_table(results: dict) -> str:
    """One line per record: the metrics' means and intervals."""
    noise_name = "sigma" if results["config"]["observation"] == "pose" else "rho"
    lines = [f"| {noise_name} | dropout | model | learner | V(start)/V* | π error (visited) | "
             "τ error | impossible | EM converged |", "|---|---|---|---|---|---|---|---|---|"]

    def cell(metric, digits=3):
        return f"{metric['mean']:.{digits}f} [{metric['lo']:.{digits}f}, {metric['hi']:.{digits}f}]"

    for r in results["results"]:
        lines.append(f"| {r['noise']} | {r['dropout']} | {r['model']} | {r['learner']} | "
                     f"{cell(r['value_start_ratio'])} | {cell(r['pi_error_visited'])} | "
                     f"{cell(r['tau_error'])} | {r['impossible']['mean']:.0f} | "
                     f"{100 * r['em_fits']['converged_share']:.0f}% |")
    paired = results.get("paired") or []
    if paired:
        lines += ["", f"| {noise_name} | dropout | model | aware - naive, V(start)/V* | "
                  "Holm p | aware - naive, π error | Holm p |", "|---|---|---|---|---|---|---|"]

        def difference(c):
            return (f"{c['difference']:+.3f} [{c['lo']:+.3f}, {c['hi']:+.3f}] | "
                    f"{c['p_holm']:.2g} ({c['verdict']})")

        for p in paired:
            lines.append(f"| {p['noise']} | {p['dropout']} | {p['model']} | "
                         f"{difference(p['value_start_ratio'])} | "
                         f"{difference(p['pi_error_visited'])} |")
    return "\n".join(lines)
