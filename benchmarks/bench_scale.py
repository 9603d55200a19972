"""Scale: time and memory of the core from 10^3 to 10^6 states, against linear growth.

For random maps of about 10^3, 10^4, 10^5 and 10^6 states (:func:`random_map`: a connected
blob of open cells grown at random, 3, 5, 7 and 9 flags), each stage is timed (wall and CPU
seconds) and its memory measured from the process's resident set (Linux: the peak is reset before
each stage), so that memory C libraries such as SuperLU take for themselves counts too:
``rss_mb`` is the peak during the stage, ``peak_mb`` that peak less what was resident when the
stage began (what the stage itself needed at most). The stages:

- ``build``: parse the map, build the MDP and its location factoring;
- ``mentor``: solve the mentor by value iteration (tolerance 1e-10, the protocol's);
- ``stream``: feed T = 5000 steps of the mentor and of a uniformly random observer to a factored
  and an unfactored learner;
- ``fit_factored`` / ``fit_unfactored``: one EM fit on them;
- ``observer``: ``ObserverPolicy.set_estimate`` around the fitted estimate;
- ``evaluation``: one ``phase_metrics`` of the factored learner (pi and tau errors, V(start) of
  the observer's and the greedy policy by exact solves) with a fresh ``TruthCache``: every
  block of the policy evaluation factorized (the first evaluation of a run);
- ``evaluation_kept``: the next one with the same cache, after a refit (as after the next
  phase): the blocks whose policy rows stayed keep their LUs (every evaluation of a run but the
  first);
- ``protocol`` (the two largest sizes): one ``ImitationRun`` of the factored model, T = 5000 in
  25 phases of 200 steps, a fit and an evaluation after each (the mentor given);
- ``protocol_before`` (the second largest size): the same run evaluated as before the blocks
  (:class:`WholeSystemTruth`), the baseline in the same run.

Policy evaluation is compared on the system (I - gamma P_pi) V = r_pi of the observer's policy
around the fitted estimate: ``spsolve`` of the whole system (what evaluation did before), the
``PolicyEvaluator`` by blocks of flag sets (``blocks``: every block factorized; ``blocks_kept``:
then the greedy policy, which differs from it in the rows of the mentor's states, the other
blocks' LUs kept), iterative evaluation (V <- r_pi + gamma P_pi V, stopped as value iteration
stops) and, where the matrix fits (S <= DENSE_MAX), a dense solve. ``linear_ratio`` of a stage
is its growth in CPU time from 10^4 to 10^6 states divided by the growth of S: 1 is linear, the
target is at most 2. Times are compared in CPU seconds: on a machine shared with other jobs the
wall time of a stage depends on them.

The full run writes the log-log plot ``docs/scale/scale.png``; ``--quick`` stops at 10^4
states with T = 1000 and writes no plot.
"""

from __future__ import annotations

import collections
import time
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from imitation_ros.config import ProtocolConfig
from imitation_ros.control.exploration import (
    EpsilonSchedule,
    ObserverPolicy,
    epsilon_greedy_policy,
    greedy_sets,
)
from imitation_ros.control.mentor import Mentor
from imitation_ros.control.planning import PolicyEvaluator
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import ACTION_OFFSETS, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.evaluation import TruthCache, dynamics_errors, phase_metrics
from imitation_ros.learning.learner import ImitationLearner

#: (open cells, flags) of the maps: cells x 2^flags states.
SIZES = ((125, 3), (312, 5), (781, 7), (1953, 9))
QUICK_SIZES = SIZES[:2]
T_FULL, T_QUICK = 5000, 1000
#: The largest S at which the dense solve is run (its matrix takes 8 S^2 bytes, twice).
DENSE_MAX = 10_000
SEED = 0
PLOT = Path(__file__).resolve().parent.parent / "docs" / "scale" / "scale.png"
STAGES = ("build", "mentor", "stream", "fit_factored", "fit_unfactored", "observer",
          "evaluation", "evaluation_kept", "protocol", "protocol_before")
SOLVERS = ("spsolve", "blocks", "blocks_kept", "iterative", "dense")


def random_map(n_cells: int, n_flags: int, seed: int = 0) -> str:
    """The text of a random map with exactly ``n_cells`` open cells, all connected: a blob
    grown from the middle of a square one random frontier cell at a time, the start, the goal
    and the flags on distinct random cells of it."""
    if n_cells < n_flags + 2:
        raise ValueError("the map needs a cell for the start, the goal and each flag")
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_cells / 0.6))) + 2
    origin = (side // 2, side // 2)
    open_cells, frontier, in_frontier = [origin], [], set()
    seen = {origin}

    def grow(cell):
        for dr, dc in ACTION_OFFSETS:
            nxt = (cell[0] + dr, cell[1] + dc)
            if 0 < nxt[0] < side - 1 and 0 < nxt[1] < side - 1 and nxt not in seen \
                    and nxt not in in_frontier:
                in_frontier.add(nxt)
                frontier.append(nxt)

    grow(origin)
    while len(open_cells) < n_cells:
        # swap-remove a random frontier cell: O(1) per cell
        i = int(rng.integers(len(frontier)))
        frontier[i], frontier[-1] = frontier[-1], frontier[i]
        cell = frontier.pop()
        in_frontier.discard(cell)
        seen.add(cell)
        open_cells.append(cell)
        grow(cell)
    grid = np.full((side, side), "#")
    for cell in open_cells:
        grid[cell] = "."
    marks = rng.choice(n_cells, size=n_flags + 2, replace=False)
    for mark, index in zip("SG" + "F" * n_flags, marks):
        grid[open_cells[index]] = mark
    return "\n".join("".join(row) for row in grid) + "\n"


def _status_mb(field: str) -> float:
    """A size from /proc/self/status (Linux), in MB."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def measure(function):
    """(result, {wall_s, cpu_s, peak_mb, rss_mb}) of calling ``function``."""
    try:
        with open("/proc/self/clear_refs", "w") as refs:
            refs.write("5")   # the peak resident set starts again from the current one
    except OSError:
        pass
    before = _status_mb("VmRSS")
    wall, cpu = time.perf_counter(), time.process_time()
    result = function()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    peak = _status_mb("VmHWM")
    return result, {"wall_s": wall, "cpu_s": cpu, "peak_mb": peak - before, "rss_mb": peak}


def _stream(mdp: FlagWorldMDP, mentor: Mentor, steps: int) -> dict[str, ImitationLearner]:
    """A factored and an unfactored learner fed ``steps`` steps of the mentor and of a
    uniformly random observer."""
    learners = {"factored": ImitationLearner(mdp.n_states, mdp.n_actions, mdp.factoring(),
                                             rng=np.random.default_rng(SEED)),
                "unfactored": ImitationLearner(mdp.n_states, mdp.n_actions,
                                               rng=np.random.default_rng(SEED))}
    mentor_env = GridEnvironment(mdp, np.random.default_rng(SEED + 1))
    observer_env = GridEnvironment(mdp, np.random.default_rng(SEED + 2))
    actions = np.random.default_rng(SEED + 3).integers(mdp.n_actions, size=steps).tolist()
    for learner in learners.values():
        learner.observe_mentor(0, mentor_env.state, episode_start=True)
        learner.observe_observer(0, observer_env.state, -1, episode_start=True)
    for t, action in enumerate(actions, start=1):
        mentor_state, _ = mentor_env.step(int(mentor.actions[mentor_env.state]))
        observer_state, _ = observer_env.step(action)
        for learner in learners.values():
            learner.observe_mentor(t, mentor_state)
            learner.observe_observer(t, observer_state, action)
    return learners


def compare_solvers(mdp: FlagWorldMDP, policy: np.ndarray, changed: np.ndarray,
                    tol: float) -> dict:
    """Seconds of spsolve, block, iterative and (S <= DENSE_MAX) dense evaluation of ``policy``,
    their iterations and largest differences from spsolve; ``blocks_kept``: the evaluation of
    ``changed`` by the same evaluator, after ``policy``."""
    reward = np.sum(policy * mdp.rewards, axis=1)
    p_pi = mdp.policy_matrix(policy)
    system = (sparse.identity(mdp.n_states, format="csc") - mdp.gamma * p_pi).tocsc()
    exact, row = measure(lambda: np.asarray(spsolve(system, reward)))
    out = {"spsolve": row}
    evaluator = PolicyEvaluator(mdp)
    values, row = measure(lambda: evaluator.evaluate(policy))
    out["blocks"] = {**row, "max_diff": float(np.max(np.abs(values - exact)))}
    _, row = measure(lambda: evaluator.evaluate(changed))
    differ = np.any(policy != changed, axis=1)
    out["blocks_kept"] = {**row, "blocks": len(evaluator._systems),
                          "refactorized": len(np.unique(mdp.decode(np.flatnonzero(differ))[1]))}
    evaluator = None  # its LUs freed before the next solvers

    def iterate():
        values, threshold = np.zeros(mdp.n_states), tol * (1 - mdp.gamma) / mdp.gamma
        for iteration in range(1, 100_000):
            new_values = reward + mdp.gamma * (p_pi @ values)
            delta = np.max(np.abs(new_values - values))
            values = new_values
            if delta < threshold:
                return values, iteration
        raise RuntimeError("iterative evaluation did not converge")

    (values, iterations), row = measure(iterate)
    out["iterative"] = {**row, "iterations": iterations,
                        "max_diff": float(np.max(np.abs(values - exact)))}
    if mdp.n_states <= DENSE_MAX:
        dense, row = measure(lambda: np.linalg.solve(system.toarray(), reward))
        out["dense"] = {**row, "max_diff": float(np.max(np.abs(dense - exact)))}
    return out


class WholeSystemTruth(TruthCache):
    """Evaluation as it was before the blocks (the same-run baseline of ``protocol_before``):
    V(start) by one ``spsolve`` of the whole system a policy, the tau errors at every state."""

    def values_start(self, *policies: np.ndarray) -> list[float]:
        mdp, values = self.mdp, []
        for policy in policies:
            system = sparse.identity(mdp.n_states, format="csc") - \
                mdp.gamma * mdp.policy_matrix(policy)
            reward = np.sum(policy * mdp.rewards, axis=1)
            values.append(float(spsolve(system.tocsc(), reward)[mdp.start_state]))
        return values

    def dynamics_errors(self, model) -> np.ndarray:
        return dynamics_errors(model, self.mdp)


def measure_size(n_cells: int, n_flags: int, steps: int, protocol: bool | str) -> dict:
    """The stages at one size; ``protocol``: True for a protocol run, "with baseline" for the
    run with the evaluation of before too."""
    text = random_map(n_cells, n_flags, SEED)
    stages = {}

    def build():
        mdp = FlagWorldMDP(parse_map(text, max_states=2 * n_cells << n_flags))
        return mdp, mdp.factoring()

    (mdp, _), stages["build"] = measure(build)
    config = ProtocolConfig(t_max=steps)
    mentor, stages["mentor"] = measure(lambda: Mentor.solve(mdp, config.value_tol))
    learners, stages["stream"] = measure(lambda: _stream(mdp, mentor, steps))
    for model, learner in learners.items():
        report, stages[f"fit_{model}"] = measure(learner.fit)
        stages[f"fit_{model}"]["em_iterations"] = report.iterations
    learner = learners["factored"]
    observer = ObserverPolicy(mdp.n_states, mdp.n_actions, EpsilonSchedule(), rng=None)
    _, stages["observer"] = measure(lambda: observer.set_estimate(learner.pi_hat, steps))
    truth = TruthCache(mdp)
    _, stages["evaluation"] = measure(lambda: phase_metrics(mdp, mentor, learner, observer,
                                                            steps, truth=truth))
    policy = observer.policy_matrix()
    greedy = epsilon_greedy_policy(greedy_sets(learner.pi_hat), 0.0)
    learner.fit()      # a refit from the next start (as each phase refits): pi-hat moves a little
    observer.set_estimate(learner.pi_hat, steps + 200)
    _, stages["evaluation_kept"] = measure(lambda: phase_metrics(mdp, mentor, learner, observer,
                                                                 steps + 200, truth=truth))
    truth = None      # its LUs freed before the next stages
    for stage, baseline in (("protocol", False), ("protocol_before", True)):
        if protocol and (stage == "protocol" or protocol == "with baseline"):
            run = ImitationRun(config, "factored", mdp=mdp, mentor=mentor)
            if baseline:
                run.truth = WholeSystemTruth(mdp)
            curve, stages[stage] = measure(run.run_all)
            stages[stage].update(fits=len(curve) - 1, value_start=curve[-1].value_start)
    solvers = compare_solvers(mdp, policy, greedy, config.value_tol)
    return {"n_states": mdp.n_states, "n_cells": n_cells, "n_flags": n_flags, "T": steps,
            "model_nonzeros": int(np.count_nonzero(mdp.probs)), "stages": stages,
            "solvers": solvers}


def linear_ratios(sizes: list[dict]) -> dict[str, float]:
    """Per stage: its CPU-time growth from the second size (10^4 states; the first if there are
    only two) to the largest, over the growth of S (1 = linear)."""
    small, large = sizes[1 if len(sizes) > 2 else 0], sizes[-1]
    growth = large["n_states"] / small["n_states"]
    ratios = {}
    for stage in STAGES:
        if stage in small["stages"] and stage in large["stages"]:
            ratios[stage] = large["stages"][stage]["cpu_s"] / \
                max(small["stages"][stage]["cpu_s"], 1e-9) / growth
    for solver in SOLVERS[:-1]:
        ratios[solver] = large["solvers"][solver]["cpu_s"] / \
            max(small["solvers"][solver]["cpu_s"], 1e-9) / growth
    return ratios


def plot(result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = result["sizes"]
    states = np.array([r["n_states"] for r in sizes])
    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 5))
    series = collections.OrderedDict(
        (stage, [r["stages"].get(stage) for r in sizes]) for stage in STAGES)
    series["spsolve (one policy)"] = [r["solvers"]["spsolve"] for r in sizes]
    series["by blocks (one policy)"] = [r["solvers"]["blocks"] for r in sizes]
    series["by blocks, LUs kept"] = [r["solvers"]["blocks_kept"] for r in sizes]
    series["iterative evaluation"] = [r["solvers"]["iterative"] for r in sizes]
    series["dense solve"] = [r["solvers"].get("dense") for r in sizes]
    colours = plt.get_cmap("tab20").colors
    for number, (name, rows) in enumerate(series.items()):
        have = [i for i, row in enumerate(rows) if row is not None]
        if not have:
            continue
        # the three ways of evaluating a policy dashed, the stages solid
        style = "s" if len(have) == 1 else ("o--" if number >= len(STAGES) else "o-")
        options = {"label": name, "color": colours[2 * number % 20 + number * 2 // 20]}
        left.plot(states[have], [max(rows[i]["cpu_s"], 1e-3) for i in have], style, **options)
        right.plot(states[have], [max(rows[i]["peak_mb"], 0.1) for i in have], style, **options)
    for axis, label in ((left, "CPU seconds"), (right, "MB the stage adds at its peak")):
        reference = states / states[0]
        first = axis.get_lines()[0].get_ydata()[0]
        axis.plot(states, first * reference, "k:", label="linear")
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_xlabel("states S")
        axis.set_ylabel(label)
        axis.grid(True, which="both", alpha=0.3)
    left.legend(fontsize=7)
    left.set_title("time per stage")
    right.set_title("memory per stage")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)


def run(quick: bool) -> dict:
    sizes_spec, steps = (QUICK_SIZES, T_QUICK) if quick else (SIZES, T_FULL)
    # protocol runs at the two largest sizes, the second also with the evaluation of before
    sizes = [measure_size(cells, flags, steps,
                          protocol={len(sizes_spec) - 1: True,
                                    len(sizes_spec) - 2: "with baseline"}.get(i, False))
             for i, (cells, flags) in enumerate(sizes_spec)]
    result = {"config": {"quick": quick, "T": steps, "seed": SEED}, "sizes": sizes,
              "linear_ratio": linear_ratios(sizes)}
    if not quick:
        plot(result, PLOT)
        result["plot"] = str(PLOT)
    return result


def table(result: dict) -> str:
    lines = [f"CPU seconds / MB added at the peak / peak resident MB per stage, T = "
             f"{result['config']['T']}"]
    header = f"{'stage':<16}" + "".join(f"{r['n_states']:>24,}" for r in result["sizes"])
    lines.append(header)

    def cell(row):
        if row is None:
            return f"{'-':>24}"
        return f"{row['cpu_s']:>9.2f} {row['peak_mb']:>7.0f} {row['rss_mb']:>6.0f}"

    for stage in STAGES:
        lines.append(f"{stage:<16}" + "".join(cell(r["stages"].get(stage))
                                              for r in result["sizes"]))
    for solver in SOLVERS:
        lines.append(f"{'eval ' + solver:<16}" + "".join(cell(r["solvers"].get(solver))
                                                         for r in result["sizes"]))
    iterative = [r["solvers"]["iterative"] for r in result["sizes"]]
    lines.append(f"iterative evaluation: {[r['iterations'] for r in iterative]} iterations; "
                 f"largest difference from spsolve {max(r['max_diff'] for r in iterative):.1e}")
    blocks = [r["solvers"]["blocks"]["max_diff"] for r in result["sizes"]]
    kept = [(r["solvers"]["blocks_kept"]["refactorized"], r["solvers"]["blocks_kept"]["blocks"])
            for r in result["sizes"]]
    lines.append(f"by blocks: largest difference from spsolve {max(blocks):.1e}; blocks "
                 f"factorized again / blocks, LUs kept: {kept}")
    lines.append("CPU time growth / growth of S, to the largest size (1 = linear): " + ", ".join(
        f"{stage} {ratio:.2f}" for stage, ratio in result["linear_ratio"].items()))
    return "\n".join(lines)
