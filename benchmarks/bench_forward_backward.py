"""The observed-mentor EM's forward-backward against hmmlearn and a dense NumPy reference.

Data (FlagWorld, 264 states, seed 0): the optimal mentor for T steps, seen through cell noise
(rho = 0.1, flags observed), and a uniformly random observer for the same T; the unfactored
model, whose chain P(s' | s) = sum_a pi(a|s) tau(s'|s,a) is a full 264 x 264 matrix once EM has
run (every transition keeps its prior mass). The chain is that of ObservedImitationEM after a few
iterations, so all three work on the same numbers.

1. Agreement: the pair posteriors (expected crossings of each (s, s')) and the log-likelihood of
   our sparse forward-backward against a dense NumPy forward-backward over all 264 states,
   which must agree to 1e-9. hmmlearn's CategoricalHMM with the same transition matrix,
   emission matrix P(o | s) and a uniform start must give the same log-likelihood (less
   log 264, our flat start being unnormalised).
2. Speed: one EM iteration. Ours: ObservedImitationEM (E-step on the sparse lattice plus the
   tied M-step), timed as (fit with k + 1 iterations - fit with 1) / k. hmmlearn: one
   Baum-Welch iteration of CategoricalHMM (``implementation="scaling"``, its faster one; dense
   transitions), timed the same way. Dense: one forward-backward pass of the NumPy reference.
3. Growth with T: our time per iteration at each T, and the lattice's edges: a fit costs
   O(edges) = O(T x support^2) per iteration.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass

import numpy as np

from benchmarks.bench_em import simulate
from imitation_ros.domain.gridmap import flagworld
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.domain.sensor import CellNoise
from imitation_ros.learning.observed import (
    MentorObservations,
    ObservedImitationEM,
)
from imitation_ros.learning.recursions import forward_backward
from imitation_ros.seeding import component_rng

SEED = 0
RHO = 0.1
AGREE = 1e-9


@dataclass(frozen=True)
class Settings:
    sizes: tuple[int, ...]        # T of the growth rows
    compare_T: int                # T of the agreement and hmmlearn rows
    iterations: int               # k in the timing difference (ours)
    repeats: int                  # best of (ours)
    hmm_iterations: int           # the same for hmmlearn (seconds per iteration)
    hmm_repeats: int


FULL = Settings(sizes=(1000, 5000, 20000, 100000), compare_T=5000, iterations=20, repeats=3,
                hmm_iterations=2, hmm_repeats=1)
QUICK = Settings(sizes=(500, 2000), compare_T=500, iterations=10, repeats=2, hmm_iterations=1,
                 hmm_repeats=1)


def observed(mdp, sensor, states) -> MentorObservations:
    rng = component_rng(SEED, "sensor")
    observations = MentorObservations()
    for t, state in enumerate(states):
        observations.add(t, sensor.sample(int(state), rng), t == 0)
    return observations


def chain_matrix(model: ObservedImitationEM) -> np.ndarray:
    """P(s' | s) of a fitted unfactored model, dense [S, S]."""
    return np.einsum("sa,sat->st", model.pi_, model.tau_.dense())


def emission_matrix(sensor: CellNoise) -> np.ndarray:
    """P(o | s) as [S, O] (O = S: observations are state codes)."""
    emission = np.zeros((sensor.n_states, sensor.n_states))
    for code in range(sensor.n_states):
        support = sensor.likelihood(code)
        emission[support.states, code] = support.weights
    return emission


def dense_forward_backward(chain: np.ndarray, emission: np.ndarray, codes: np.ndarray):
    """The textbook scaled forward-backward over every state: (log-likelihood, expected
    crossings [S, S]), flat start."""
    n_frames, n_states = len(codes), chain.shape[0]
    like = emission[:, codes].T                                    # [T, S]
    alpha = np.empty((n_frames, n_states))
    scale = np.empty(n_frames)
    alpha[0] = like[0]
    scale[0] = alpha[0].sum()
    alpha[0] /= scale[0]
    for t in range(1, n_frames):
        alpha[t] = (alpha[t - 1] @ chain) * like[t]
        scale[t] = alpha[t].sum()
        alpha[t] /= scale[t]
    beta = np.ones(n_states)
    crossings = np.zeros((n_states, n_states))
    for t in range(n_frames - 2, -1, -1):
        weighted = like[t + 1] * beta / scale[t + 1]
        crossings += np.outer(alpha[t], weighted)
        beta = chain @ weighted
    return float(np.log(scale).sum()), crossings * chain


def hmmlearn_model(chain, emission, n_iter):
    from hmmlearn import hmm
    # (its warnings say that 264 states are many for so little data: true, and not the point)
    logging.getLogger("hmmlearn").setLevel(logging.ERROR)
    model = hmm.CategoricalHMM(n_components=chain.shape[0], n_iter=n_iter, tol=-np.inf,
                               init_params="", params="ste", implementation="scaling")
    model.n_features = emission.shape[1]
    model.startprob_ = np.full(chain.shape[0], 1.0 / chain.shape[0])
    model.transmat_ = chain
    model.emissionprob_ = emission
    return model


def best_time(function, repeats):
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - started)
    return best


def per_iteration(fit, iterations, repeats) -> float:
    """(time of a fit with 1 + iterations) - (time with 1), per iteration."""
    return max(best_time(lambda: fit(1 + iterations), repeats) -
               best_time(lambda: fit(1), repeats), 0.0) / iterations


def run(quick: bool) -> dict:
    settings = QUICK if quick else FULL
    mdp = FlagWorldMDP(flagworld())
    sensor = CellNoise(mdp.grid, rho=RHO)
    history = simulate(mdp, max(settings.sizes + (settings.compare_T,)))

    def model(n_iter):
        return ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, n_iter=n_iter, tol=0.0,
                                   random_state=SEED)

    # (the first fit compiles the kernels, or loads them from numba's cache)
    data = history.prefix(settings.compare_T)
    stats = data.counts(mdp.n_states, mdp.n_actions)
    observations = observed(mdp, sensor, data.mentor)
    fitted = model(3).fit(stats, observations)
    chain, emission = chain_matrix(fitted), emission_matrix(sensor)
    codes = np.array(observations.frames(), dtype=np.int64)
    lattice = fitted.lattice_
    weight = chain[lattice.pairs[:, 0], lattice.pairs[:, 1]]
    started = time.perf_counter()
    _, _, scale, posterior = forward_backward(
        lattice.node_like, lattice.frame_start, lattice.segment_first, lattice.edge_start,
        lattice.edge_source, lattice.edge_target, lattice.edge_pair, weight)
    ours_pass_s = time.perf_counter() - started
    started = time.perf_counter()
    dense_ll, dense_crossings = dense_forward_backward(chain, emission, codes)
    dense_s = time.perf_counter() - started
    ours_crossings = np.zeros_like(dense_crossings)
    ours_crossings[lattice.pairs[:, 0], lattice.pairs[:, 1]] = posterior
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hmm_ll = float(hmmlearn_model(chain, emission, 1).score(codes[:, None]))

    def hmm_fit(n_iter):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            hmmlearn_model(chain, emission, n_iter).fit(codes[:, None])

    ours_iter = per_iteration(lambda n: model(n).fit(stats, observations), settings.iterations,
                              settings.repeats)
    hmm_iter = per_iteration(hmm_fit, settings.hmm_iterations, settings.hmm_repeats)
    ours_ll = float(np.log(scale).sum())
    comparison = {
        "T": settings.compare_T, "n_states": mdp.n_states, "edges": lattice.n_edges,
        "pairs": len(lattice.pairs),
        "max_abs_crossings_diff": float(np.max(np.abs(ours_crossings - dense_crossings))),
        "abs_log_likelihood_diff": abs(ours_ll - dense_ll),
        "hmmlearn_log_likelihood_diff": abs(hmm_ll - (ours_ll - np.log(mdp.n_states))),
        "ours_iter_s": ours_iter, "ours_pass_s": ours_pass_s, "dense_pass_s": dense_s,
        "hmmlearn_iter_s": hmm_iter,
        "hmmlearn_over_ours": hmm_iter / ours_iter if ours_iter > 0 else None,
        "dense_over_ours_pass": dense_s / ours_pass_s if ours_pass_s > 0 else None,
    }
    growth = []
    for n_steps in settings.sizes:
        data = history.prefix(n_steps)
        stats = data.counts(mdp.n_states, mdp.n_actions)
        observations = observed(mdp, sensor, data.mentor)
        edges = model(0).fit(stats, observations).lattice_.n_edges
        growth.append({"T": n_steps, "edges": edges, "iter_s": per_iteration(
            lambda n: model(n).fit(stats, observations), settings.iterations,
            settings.repeats)})
    import hmmlearn
    return {"config": {"map": "flagworld", "seed": SEED, "rho": RHO, "quick": quick,
                       "sizes": list(settings.sizes), "compare_T": settings.compare_T,
                       "iterations": settings.iterations, "repeats": settings.repeats,
                       "hmm_iterations": settings.hmm_iterations,
                       "hmmlearn_version": hmmlearn.__version__},
            "comparison": comparison, "growth": growth}


def table(result: dict) -> str:
    c = result["comparison"]
    lines = [f"forward-backward EM, FlagWorld {c['n_states']} states, cell noise rho "
             f"{result['config']['rho']}, T = {c['T']} ({c['edges']} lattice edges, "
             f"{c['pairs']} pairs)",
             f"agreement with the dense reference: crossings {c['max_abs_crossings_diff']:.1e}, "
             f"log-likelihood {c['abs_log_likelihood_diff']:.1e}; with hmmlearn's "
             f"log-likelihood {c['hmmlearn_log_likelihood_diff']:.1e}",
             f"one EM iteration: ours {c['ours_iter_s'] * 1e3:.2f} ms, hmmlearn "
             f"{result['config']['hmmlearn_version']} CategoricalHMM "
             f"{c['hmmlearn_iter_s'] * 1e3:.1f} ms: hmmlearn/ours "
             f"{c['hmmlearn_over_ours']:.0f}x",
             f"one forward-backward pass: ours {c['ours_pass_s'] * 1e3:.2f} ms, dense NumPy "
             f"{c['dense_pass_s'] * 1e3:.1f} ms: dense/ours {c['dense_over_ours_pass']:.0f}x",
             f"{'T':>8} {'edges':>10} {'ours/iter':>10}"]
    for row in result["growth"]:
        lines.append(f"{row['T']:>8} {row['edges']:>10} {row['iter_s'] * 1e3:>8.2f}ms")
    return "\n".join(lines)
