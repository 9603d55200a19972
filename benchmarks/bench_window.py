"""The windowed forward-backward (ObservedImitationEM's ``window``) against the full one in a long
run: what it costs in accuracy and what it saves in time.

Data (FlagWorld, 264 states, seed 0): the optimal mentor seen through a pose sensor (sigma = 0.5
cells, the flags hidden) and a uniformly random observer; the factored model. Two learners
(:class:`ImitationLearner` with the sensor, the same seeded stream, EM cap 2000, tol 1e-6) see
the same frames and refit every ``step`` frames up to T: one with full forward-backward fits,
one per window W with windowed fits (the frames older than W settled once by the previous fit).

Recorded at every refit, for each learner: the fit's wall seconds, its EM iterations, the
frames it smoothed and its lattice's edges (what an iteration costs), and its pi error against
the mentor's policy on the states the mentor visited (the experiments' ``pi_error_visited``);
for each windowed learner, the difference of its estimate from the full learner's at the same
T: the per-state L1 distance of pi averaged over those states, the mean absolute difference of
tau (dense; factored: over locations). As a yardstick, the same differences between two full
fits from different random initialisations (EM's own spread) at the last T.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from benchmarks.bench_em import simulate
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.gridmap import flagworld
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.domain.sensor import PoseSensor
from imitation_ros.learning.evaluation import mean_over, policy_errors
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.learning.observed import ObservedImitationEM
from imitation_ros.seeding import component_rng

SEED = 0
SIGMA = 0.5


@dataclass(frozen=True)
class Settings:
    t_max: int
    step: int
    windows: tuple[int, ...]


FULL = Settings(t_max=20000, step=2000, windows=(1000, 4000))
QUICK = Settings(t_max=1200, step=400, windows=(300,))


def differences(model, reference, visited: np.ndarray) -> dict:
    """The differences between two fits: of pi, the mean over ``visited`` of the per-state L1
    distance (as the pi errors); of tau, the mean absolute difference."""
    return {"pi": mean_over(policy_errors(model.pi_, reference.pi_), visited),
            "tau": float(np.mean(np.abs(model.tau_.dense() - reference.tau_.dense())))}


def run(quick: bool) -> dict:
    settings = QUICK if quick else FULL
    mdp = FlagWorldMDP(flagworld())
    sensor = PoseSensor(mdp.grid, sigma=SIGMA)
    history = simulate(mdp, settings.t_max)
    mentor = Mentor.solve(mdp)
    windows = (None,) + settings.windows
    learners = {w: ImitationLearner(mdp.n_states, mdp.n_actions, factoring=mdp.factoring(),
                                    rng=component_rng(SEED, "learner"), sensor=sensor, window=w)
                for w in windows}
    sensor_rng = component_rng(SEED, "sensor")
    visited = np.zeros(mdp.n_states, dtype=bool)
    rows = []
    for learner in learners.values():
        learner.observe_observer(0, int(history.observer[0]), -1, episode_start=True)
    bar = tqdm(total=settings.t_max, desc="long run, full and windowed fits", unit="step",
               leave=False, mininterval=1.0)
    for t in range(settings.t_max):
        observation = sensor.sample(int(history.mentor[t]), sensor_rng)
        visited[history.mentor[t]] = True
        for learner in learners.values():
            learner.observe_mentor_observation(t, observation, t == 0)
            if t > 0:
                learner.observe_observer(t, int(history.observer[t]),
                                         int(history.observer_actions[t - 1]))
        bar.update()
        if (t + 1) % settings.step:
            continue
        reports = {w: learner.fit() for w, learner in learners.items()}
        full = learners[None].model
        for w, learner in learners.items():
            model = learner.model
            rows.append({"T": t + 1, "window": w, "fit_s": reports[w].seconds,
                         "iterations": reports[w].iterations,
                         "converged": bool(reports[w].converged),
                         "frames_smoothed": int(model.lattice_.n_frames),
                         "edges": int(model.lattice_.n_edges),
                         "pi_error_visited": mean_over(policy_errors(model.pi_, mentor.policy),
                                                       visited),
                         **({} if w is None else differences(model, full, visited))})
    bar.close()
    # EM's own spread: the last full fit again from another initialisation
    learner = learners[None]
    started = time.perf_counter()
    other = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, factoring=mdp.factoring(),
                                random_state=SEED + 1).fit(learner.stats, learner.observations)
    spread = {**differences(other, learner.model, visited),
              "fit_s": time.perf_counter() - started}
    return {"config": {"map": "flagworld", "seed": SEED, "sigma": SIGMA, "model": "factored",
                       "quick": quick, "t_max": settings.t_max, "step": settings.step,
                       "windows": list(settings.windows)},
            "fits": rows, "init_spread": spread}


def table(result: dict) -> str:
    config = result["config"]
    lines = [f"windowed forward-backward, FlagWorld, pose sigma {config['sigma']}, factored, "
             f"refit every {config['step']} to T = {config['t_max']}",
             f"{'T':>7} {'window':>7} {'frames':>7} {'iters':>6} {'fit s':>8} {'s/iter':>8} "
             f"{'edges':>9} {'|dpi|':>9} {'|dtau|':>9} {'pi err':>7}"]
    for row in result["fits"]:
        per = row["fit_s"] / max(row["iterations"], 1)
        window = "full" if row["window"] is None else row["window"]
        lines.append(f"{row['T']:>7} {window:>7} {row['frames_smoothed']:>7} "
                     f"{row['iterations']:>6} {row['fit_s']:>8.2f} {per * 1e3:>6.1f}ms "
                     f"{row['edges']:>9} {row.get('pi', float('nan')):>9.2e} "
                     f"{row.get('tau', float('nan')):>9.2e} {row['pi_error_visited']:>7.3f}")
    spread = result["init_spread"]
    lines.append(f"two full fits from different initialisations at T = {config['t_max']}: "
                 f"|dpi| {spread['pi']:.2e}, |dtau| {spread['tau']:.2e}")
    return "\n".join(lines)
