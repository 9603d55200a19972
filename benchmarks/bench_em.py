"""EM speed: ImitationEM's cost stays flat in T; against a naive per-transition EM and pgmpy's EM.

Data (FlagWorld, slip 0.1, seed 0): the mentor follows its optimal policy (value iteration) in its
own copy of the world; the observer explores uniformly at random (epsilon = 1, where the paper's
epsilon schedule starts) in another copy for the same number of steps, as in the paper's protocol
where both take T steps. One history of the largest T is simulated and its prefixes are used.

All EMs start from the same initial parameters theta_0 (ImitationEM's seeded random
initialisation, i.e. a fit with ``n_iter=0``) and run the same number of iterations; ImitationEM
runs with ``tol=0`` so it does not stop early. Times are the best of ``em_repeats`` runs for
ImitationEM and of ``repeats`` for the references (equal at full size).

1. Scaling and the naive reference, mentor and observer data, both models, ImitationEM's default
   Dirichlet pseudo-counts: :class:`NaiveEM` does the same math as ImitationEM but visits every
   raw transition of the T-step histories in every iteration (vectorised with NumPy, so the ratio
   measures what sufficient statistics save, not interpreter overhead). The results must agree.
2. pgmpy (``pgmpy.estimators.ExpectationMaximization``) on the network S -> A, (S, A) -> S' with A
   latent, unfactored. pgmpy drops every row with a missing value in a partly observed column, so
   the observer's rows (A observed) cannot share the A column with the mentor's (A missing): the
   comparison uses the mentor's data only. Without pseudo-counts that case is degenerate (EM is
   at a fixed point after the first M-step, since P(S'|S) is saturated), so both sides use the
   same Dirichlet pseudo-count on both CPDs, pgmpy's ``apply_smoothing`` with a ``dirichlet``
   prior. pgmpy's convergence check is switched off so it runs exactly the same iterations.
   pgmpy's likelihood of P(S) is left out: it is constant in theta and not part of our model.

The naive reference costs O(T) per iteration: where its run is predicted (linearly in T from the
previous size) to exceed the settings' ``naive_budget_s`` it is skipped and marked so; nothing is
extrapolated. pgmpy works on de-duplicated rows, so its cost follows the distinct transitions and
it runs at every size (about 8 s per fit at T = 10^6).
"""

from __future__ import annotations

import functools
import time
import warnings
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from imitation_ros.control.exploration import EpsilonSchedule, ObserverPolicy
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.statistics import TransitionCounts
from imitation_ros.seeding import component_rng

SEED = 0
MODELS = ("unfactored", "factored")
#: the pseudo-count of both CPDs in the pgmpy comparison (pgmpy takes one for all CPDs)
PGMPY_PSEUDO_COUNT = 0.01


@dataclass(frozen=True)
class Settings:
    sizes: tuple[int, ...]
    n_iter: int
    repeats: int                            # runs of each reference
    em_repeats: int                         # runs of ImitationEM (milliseconds each)
    naive_budget_s: float | None = None     # None: no budget


FULL = Settings(sizes=(10**3, 10**4, 10**5, 10**6), n_iter=20, repeats=5, em_repeats=5,
                naive_budget_s=120.0)
# small enough that nothing is skipped, whatever the machine's load
QUICK = Settings(sizes=(10**3, 10**4), n_iter=10, repeats=1, em_repeats=5)


# -- data -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class History:
    """Raw trajectories: mentor states s_0..s_T; observer states and the actions between them."""

    mentor: np.ndarray
    observer: np.ndarray
    observer_actions: np.ndarray

    def prefix(self, n_steps: int) -> "History":
        n_observer = min(n_steps, len(self.observer_actions))
        return History(self.mentor[:n_steps + 1], self.observer[:n_observer + 1],
                       self.observer_actions[:n_observer])

    def mentor_only(self) -> "History":
        return History(self.mentor, self.observer[:1], self.observer_actions[:0])

    def counts(self, n_states: int, n_actions: int) -> TransitionCounts:
        """The sufficient statistics ImitationEM fits from."""
        stats = TransitionCounts(n_states, n_actions)
        pairs, n = np.unique(np.stack([self.mentor[:-1], self.mentor[1:]]), axis=1,
                             return_counts=True)
        for (state, next_state), count in zip(pairs.T.tolist(), n.tolist()):
            stats.add_mentor(state, next_state, count)
        triples, n = np.unique(np.stack([self.observer[:-1], self.observer_actions,
                                         self.observer[1:]]), axis=1, return_counts=True)
        for (state, action, next_state), count in zip(triples.T.tolist(), n.tolist()):
            stats.add_observer(state, action, next_state, count)
        return stats


def simulate(mdp: FlagWorldMDP, n_steps: int, seed: int = SEED) -> History:
    """The optimal mentor and a uniformly random observer, ``n_steps`` steps each."""
    mentor = Mentor.solve(mdp)
    mentor_env = GridEnvironment(mdp, component_rng(seed, "mentor"))
    observer_rng = component_rng(seed, "observer")
    observer_env = GridEnvironment(mdp, observer_rng)
    explorer = ObserverPolicy(mdp.n_states, mdp.n_actions, EpsilonSchedule(start=1.0, end=1.0),
                              observer_rng)
    mentor_states = np.empty(n_steps + 1, dtype=np.int64)
    observer_states = np.empty(n_steps + 1, dtype=np.int64)
    observer_actions = np.empty(n_steps, dtype=np.int64)
    mentor_states[0], observer_states[0] = mentor_env.state, observer_env.state
    for t in tqdm(range(n_steps), desc="simulating mentor and observer", unit="step",
                  leave=False, mininterval=0.5):
        mentor_states[t + 1] = mentor_env.step(int(mentor.actions[mentor_env.state]))[0]
        observer_actions[t] = explorer.act(observer_env.state)
        observer_states[t + 1] = observer_env.step(int(observer_actions[t]))[0]
    return History(mentor_states, observer_states, observer_actions)


# -- the naive reference ----------------------------------------------------------------------
def _normalise(counts: np.ndarray, prior: float) -> np.ndarray:
    """Rows of (counts + prior) normalised; a row with neither data nor prior is uniform."""
    size = counts.shape[-1]
    total = counts.sum(axis=-1, keepdims=True) + prior * size
    return np.where(total > 0, (counts + prior) / np.where(total > 0, total, 1.0), 1.0 / size)


class NaiveEM:
    """ImitationEM's math done the textbook way: every iteration visits each raw transition.

    Dense parameters: ``pi`` [S, A] and ``tau`` [C, A, C] over contexts C (states, or locations
    given ``location_of_state`` for the factored model). Same priors, same update order as
    ImitationEM: from theta_0, ``n_iter`` times an E-step then an M-step, and a last E-step for
    the log-likelihood. Each iteration costs O(T x |A|).
    """

    def __init__(self, history: History, n_states: int, n_actions: int, tau_prior: float,
                 pi_prior: float, location_of_state: np.ndarray | None = None):
        context = np.arange(n_states) if location_of_state is None else location_of_state
        self.n_states, self.n_actions = n_states, n_actions
        self.n_contexts = int(context.max()) + 1
        self.tau_prior, self.pi_prior = tau_prior, pi_prior
        actions = np.arange(n_actions)
        C, A = self.n_contexts, n_actions
        self.mentor_states = history.mentor[:-1]
        self.mentor_context = context[history.mentor[:-1]]
        self.mentor_outcome = context[history.mentor[1:]]
        # every hidden mentor action a of step t adds resp[t, a] to these cells
        self.mentor_tau_cells = (self.mentor_context[:, None] * A + actions) * C \
            + self.mentor_outcome[:, None]
        self.mentor_pi_cells = self.mentor_states[:, None] * A + actions
        self.observer_context = context[history.observer[:-1]]
        self.observer_actions = history.observer_actions
        self.observer_outcome = context[history.observer[1:]]
        self.observer_tau_cells = (self.observer_context * A + self.observer_actions) * C \
            + self.observer_outcome

    def e_step(self, pi: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, float]:
        """Posterior over each mentor step's action, and the incomplete-data log-likelihood."""
        joint = pi[self.mentor_states] * tau[self.mentor_context, :, self.mentor_outcome]
        evidence = joint.sum(axis=1)
        log_likelihood = np.log(evidence).sum() + np.log(
            tau[self.observer_context, self.observer_actions, self.observer_outcome]).sum()
        return joint / evidence[:, None], float(log_likelihood)

    def m_step(self, resp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        C, A, S = self.n_contexts, self.n_actions, self.n_states
        tau_counts = np.bincount(self.mentor_tau_cells.ravel(), weights=resp.ravel(),
                                 minlength=C * A * C) \
            + np.bincount(self.observer_tau_cells, minlength=C * A * C)
        pi_counts = np.bincount(self.mentor_pi_cells.ravel(), weights=resp.ravel(),
                                minlength=S * A)
        return (_normalise(pi_counts.reshape(S, A), self.pi_prior),
                _normalise(tau_counts.reshape(C, A, C), self.tau_prior))

    def fit(self, pi0: np.ndarray, tau0: np.ndarray, n_iter: int):
        """(pi, tau, log-likelihood) after ``n_iter`` iterations from (pi0, tau0)."""
        pi, tau = pi0, tau0
        resp, log_likelihood = self.e_step(pi, tau)
        for _ in range(n_iter):
            pi, tau = self.m_step(resp)
            resp, log_likelihood = self.e_step(pi, tau)
        return pi, tau, log_likelihood


# -- pgmpy --------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _pgmpy():
    """pgmpy's pieces, imported on first use (the import is slow and warns of deprecations)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import pandas
        import pgmpy
        from pgmpy.estimators import ExpectationMaximization
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.models import DiscreteBayesianNetwork

    class FixedIterationsEM(ExpectationMaximization):
        """pgmpy's EM with its convergence check off, counting its iterations."""

        iterations = 0

        def _is_converged(self, new_cpds, atol=1e-08):
            self.iterations += 1
            return False

    return pandas, pgmpy.__version__, FixedIterationsEM, TabularCPD, DiscreteBayesianNetwork


def pgmpy_fit(history: History, pi0: np.ndarray, tau0: np.ndarray, n_iter: int,
              pseudo_count: float):
    """pgmpy's EM on the mentor's (S, S') rows, A latent, from (pi0, tau0).

    Returns (seconds, pi [S, A], tau [S, A, S], iterations run).
    """
    pandas, _, FixedIterationsEM, TabularCPD, DiscreteBayesianNetwork = _pgmpy()
    n_states, n_actions = pi0.shape
    states, actions = list(range(n_states)), list(range(n_actions))
    data = pandas.DataFrame({"S": history.mentor[:-1], "S_next": history.mentor[1:]})
    network = DiscreteBayesianNetwork([("S", "A"), ("S", "S_next"), ("A", "S_next")],
                                      latents={"A"})
    init = {
        "A": TabularCPD("A", n_actions, pi0.T, evidence=["S"], evidence_card=[n_states],
                        state_names={"S": states, "A": actions}),
        # columns of a CPD run over its evidence with the last one fastest: (a, s) -> a * S + s
        "S_next": TabularCPD("S_next", n_states,
                             tau0.transpose(2, 1, 0).reshape(n_states, n_actions * n_states),
                             evidence=["A", "S"], evidence_card=[n_actions, n_states],
                             state_names={"S": states, "A": actions, "S_next": states}),
    }
    started = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        estimator = FixedIterationsEM(network, data, state_names={"S": states, "S_next": states})
    cpds = estimator.get_parameters(latent_card={"A": n_actions}, max_iter=n_iter,
                                    init_cpds=init, apply_smoothing=True, prior_type="dirichlet",
                                    pseudo_counts=pseudo_count, show_progress=False)
    seconds = time.perf_counter() - started
    cpd = {c.variable: c for c in cpds}
    pi = _axes(cpd["A"], ("S", "A"))
    tau = _axes(cpd["S_next"], ("S", "A", "S_next"))
    return seconds, pi, tau, estimator.iterations


def _axes(cpd, order) -> np.ndarray:
    return np.transpose(cpd.values, [cpd.variables.index(name) for name in order])


# -- measuring ----------------------------------------------------------------------------------
def best_time(function, repeats: int):
    """(best wall time over ``repeats`` calls, the last call's value)."""
    best, value = float("inf"), None
    for _ in range(repeats):
        started = time.perf_counter()
        value = function()
        best = min(best, time.perf_counter() - started)
    return best, value


class Budget:
    """Skips the naive reference where its predicted time (linear in T) exceeds the budget."""

    def __init__(self, seconds: float | None):
        self.seconds, self.last = seconds, {}

    def skip_reason(self, name: str, n_steps: int) -> str | None:
        if self.seconds is None or name not in self.last:
            return None
        previous_steps, previous_seconds = self.last[name]
        predicted = previous_seconds * n_steps / previous_steps
        if predicted <= self.seconds:
            return None
        return f"predicted {predicted:.0f} s > budget {self.seconds:.0f} s"

    def record(self, name: str, n_steps: int, seconds: float) -> None:
        self.last[name] = (n_steps, seconds)


def _differences(pi_a, tau_a, ll_a, pi_b, tau_b, ll_b) -> dict:
    return {"max_abs_param_diff": float(max(np.max(np.abs(pi_a - pi_b)),
                                            np.max(np.abs(tau_a - tau_b)))),
            "log_likelihood": ll_a, "abs_log_likelihood_diff": float(abs(ll_a - ll_b)),
            "rel_log_likelihood_diff": float(abs(ll_a - ll_b) / max(abs(ll_b), 1.0))}


def measure_model(history: History, stats: TransitionCounts, mdp: FlagWorldMDP, model: str,
                  settings: Settings, budget: Budget) -> dict:
    """ImitationEM's times at one T for one model, and the naive reference beside it."""
    S, A = mdp.n_states, mdp.n_actions
    factoring = mdp.factoring() if model == "factored" else None

    def estimator(**kwargs):
        return ImitationEM(S, A, factoring=factoring, random_state=SEED, **kwargs)

    repeats, n_iter = settings.em_repeats, settings.n_iter
    setup_s, initial = best_time(lambda: estimator(n_iter=0).fit(stats), repeats)
    fit_s, ours = best_time(lambda: estimator(n_iter=n_iter, tol=0.0).fit(stats), repeats)
    converged_s, converged = best_time(lambda: estimator().fit(stats), repeats)
    row = {"setup_s": setup_s, "fit_s": fit_s, "iterations": ours.n_iter_,
           "iter_s": max(fit_s - setup_s, 0.0) / max(ours.n_iter_, 1),
           "converged_fit_s": converged_s, "converged_iterations": converged.n_iter_,
           "converged": bool(converged.converged_)}
    name = f"naive {model}"
    row["naive_skipped"] = budget.skip_reason(name, len(history.mentor) - 1)
    if row["naive_skipped"] is None:
        location_of_state = None if factoring is None else factoring.location_of_state
        pi0, tau0 = initial.pi_, initial.tau_.dense()
        # its set-up (the cells of every raw transition) is timed, like ImitationEM's
        naive_s, (pi, tau, ll) = best_time(
            lambda: NaiveEM(history, S, A, ours.tau_prior, ours.pi_prior,
                            location_of_state).fit(pi0, tau0, ours.n_iter_),
            settings.repeats)
        budget.record(name, len(history.mentor) - 1, naive_s)
        row.update(naive_fit_s=naive_s, naive_ratio=naive_s / fit_s,
                   naive=_differences(pi, tau, ll, ours.pi_, ours.tau_.dense(),
                                      ours.log_likelihood_))
    return row


def measure_pgmpy(history: History, mdp: FlagWorldMDP, settings: Settings) -> dict:
    """ImitationEM against pgmpy at one T: mentor-only data, equal pseudo-counts, unfactored."""
    S, A = mdp.n_states, mdp.n_actions
    mentor_only = history.mentor_only()
    stats = mentor_only.counts(S, A)

    def estimator(n_iter):
        return ImitationEM(S, A, n_iter=n_iter, tol=0.0, tau_prior=PGMPY_PSEUDO_COUNT,
                           pi_prior=PGMPY_PSEUDO_COUNT, random_state=SEED)

    initial = estimator(0).fit(stats)
    fit_s, ours = best_time(lambda: estimator(settings.n_iter).fit(stats), settings.em_repeats)
    pi0, tau0 = initial.pi_, initial.tau_.dense()
    pgmpy_s, (_, pi, tau, iterations) = best_time(
        lambda: pgmpy_fit(mentor_only, pi0, tau0, ours.n_iter_, PGMPY_PSEUDO_COUNT),
        settings.repeats)
    ll = NaiveEM(mentor_only, S, A, PGMPY_PSEUDO_COUNT, PGMPY_PSEUDO_COUNT).e_step(pi, tau)[1]
    return {"fit_s": fit_s, "iterations": ours.n_iter_,
            "distinct_mentor": int(len(stats.mentor_arrays()[0])),
            "pgmpy_fit_s": pgmpy_s, "pgmpy_iterations": iterations, "ratio": pgmpy_s / fit_s,
            **_differences(pi, tau, ll, ours.pi_, ours.tau_.dense(), ours.log_likelihood_)}


def run(quick: bool) -> dict:
    settings = QUICK if quick else FULL
    mdp = FlagWorldMDP(flagworld())
    started = time.perf_counter()
    history = simulate(mdp, max(settings.sizes))
    simulate_s = time.perf_counter() - started
    budget = Budget(settings.naive_budget_s)
    rows = []
    with tqdm(settings.sizes, desc="EM benchmark", unit="T") as sizes:
        for n_steps in sizes:
            sizes.set_postfix_str(f"T={n_steps}")
            data = history.prefix(n_steps)
            stats = data.counts(mdp.n_states, mdp.n_actions)
            rows.append({
                "T": n_steps, "observer_T": len(data.observer_actions),
                "distinct_mentor": int(len(stats.mentor_arrays()[0])),
                "distinct_observer": int(len(stats.observer_arrays()[0])),
                "models": {model: measure_model(data, stats, mdp, model, settings, budget)
                           for model in MODELS},
                "pgmpy": measure_pgmpy(data, mdp, settings),
            })
    defaults = ImitationEM(mdp.n_states, mdp.n_actions)
    first, last = rows[0], rows[-1]
    return {
        "config": {"map": "flagworld", "slip": mdp.slip, "seed": SEED, "quick": quick,
                   "sizes": list(settings.sizes), "n_iter": settings.n_iter,
                   "repeats": settings.repeats, "em_repeats": settings.em_repeats,
                   "observer": "uniform random, T steps",
                   "tau_prior": defaults.tau_prior, "pi_prior": defaults.pi_prior,
                   "converged_fit": {"n_iter": defaults.n_iter, "tol": defaults.tol},
                   "pgmpy_pseudo_count": PGMPY_PSEUDO_COUNT, "pgmpy_version": _pgmpy()[1],
                   "naive_budget_s": settings.naive_budget_s},
        "simulate_s": simulate_s,
        "rows": rows,
        # from the smallest T to the largest: an iteration's time follows the distinct
        # transitions (which saturate), not T
        "growth": {"T": last["T"] / first["T"],
                   "distinct": (last["distinct_mentor"] + last["distinct_observer"])
                   / (first["distinct_mentor"] + first["distinct_observer"]),
                   "iter_s": {model: _ratio(last["models"][model]["iter_s"],
                                            first["models"][model]["iter_s"])
                              for model in MODELS}},
    }


def _ratio(numerator: float, denominator: float) -> float | None:
    """None where timer noise left nothing to divide by (a difference of two fit times)."""
    return numerator / denominator if denominator > 0 else None


# -- the table ----------------------------------------------------------------------------------
def _time(seconds) -> str:
    if seconds is None:
        return "-"
    return f"{seconds * 1e3:.2f} ms" if seconds < 1 else f"{seconds:.2f} s"


def table(result: dict) -> str:
    config = result["config"]
    lines = [f"ImitationEM on FlagWorld, {config['n_iter']} EM iterations from the same initial "
             f"parameters, best of {config['em_repeats']} (ours) / {config['repeats']} "
             f"(references); observer: {config['observer']}",
             f"{'T':>8} {'model':<10} {'distinct':>8} {'ours fit':>9} {'ours/iter':>9} "
             f"{'to conv. (iter)':>15} {'naive fit':>9} {'naive/ours':>10} {'max|dθ|':>8} "
             f"{'rel|dLL|':>8}"]
    for row in result["rows"]:
        for model, m in row["models"].items():
            distinct = row["distinct_mentor"] + row["distinct_observer"]
            capped = "" if m["converged"] else "*"
            converged = f"{_time(m['converged_fit_s'])} ({m['converged_iterations']}{capped})"
            if m["naive_skipped"]:
                naive = f"{'skipped: ' + m['naive_skipped']:>39}"
            else:
                n = m["naive"]
                naive = (f"{_time(m['naive_fit_s']):>9} {m['naive_ratio']:>9.0f}x "
                         f"{n['max_abs_param_diff']:>8.0e} {n['rel_log_likelihood_diff']:>8.0e}")
            lines.append(f"{row['T']:>8} {model:<10} {distinct:>8} {_time(m['fit_s']):>9} "
                         f"{_time(m['iter_s']):>9} {converged:>15} {naive}")
    growth = result["growth"]
    iter_growth = ", ".join(f"{model} " + ("n/a" if g is None else f"x{g:.2f}")
                            for model, g in growth["iter_s"].items())
    converged = result["config"]["converged_fit"]
    lines += [f"to conv.: a fit with the defaults (n_iter={converged['n_iter']}, "
              f"tol={converged['tol']}); * stopped at n_iter",
              f"T x{growth['T']:.0f}: distinct transitions x{growth['distinct']:.1f}, "
              f"time per iteration {iter_growth}", "",
              f"against pgmpy {config['pgmpy_version']} ExpectationMaximization, unfactored, "
              f"mentor-only data, Dirichlet pseudo-count {config['pgmpy_pseudo_count']} on both "
              "CPDs, equal iterations",
              f"{'T':>8} {'distinct':>8} {'iter':>4} {'ours fit':>9} {'pgmpy fit':>9} "
              f"{'pgmpy/ours':>10} {'max|dθ|':>8} {'|dLL|':>8} {'LL':>14}"]
    for row in result["rows"]:
        p = row["pgmpy"]
        lines.append(f"{row['T']:>8} {p['distinct_mentor']:>8} {p['iterations']:>4} "
                     f"{_time(p['fit_s']):>9} {_time(p['pgmpy_fit_s']):>9} {p['ratio']:>9.0f}x "
                     f"{p['max_abs_param_diff']:>8.0e} {p['abs_log_likelihood_diff']:>8.0e} "
                     f"{p['log_likelihood']:>14.4f}")
    return "\n".join(lines)
