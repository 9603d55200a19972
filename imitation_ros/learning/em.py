"""EM for the imitation DBN of Verma & Rao (2007), sections 2 and 3.

Parameters theta = (tau, pi^m). ``tau`` is tied between mentor and observer. The mentor's actions
are hidden: the E-step computes, for every distinct mentor pair ``(s, s')``,

    q(a | s, s')  proportional to  pi^m(a | s) * tau(s' | s, a),

and the M-step re-estimates both parameters from the expected counts plus the observer's complete
counts. With a location factoring (section 3.2) ``tau`` is learned over locations,
``tau(l' | l, a)``, shared across flag sets, while ``pi^m`` stays over full states.

Unvisited rows and priors: every row of ``tau`` gets a symmetric Dirichlet pseudo-count
``tau_prior`` per outcome and every row of ``pi^m`` ``pi_prior`` per action, so an unvisited row is
uniform. The estimate is the MAP under Dirichlet(prior + 1); the objective EM increases is the log
posterior ``log P(evidence | theta) + tau_prior * sum log tau + pi_prior * sum log pi`` (with both
priors 0 it is the incomplete-data log-likelihood itself). The observer's own policy terms are
constant in theta and left out of the likelihood.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.learning.statistics import TransitionCounts


class ConvergenceMonitor:
    """Records the EM objective, counts the iterations and decides when EM stops (in the style of
    hmmlearn's monitor).

    ``history[0]`` is the objective of the initial parameters, ``history[k]`` the one after
    iteration ``k``, and ``iter`` the number of iterations reported. Converged when the objective
    per observed transition improved by less than ``tol``; done when converged or after ``n_iter``
    iterations.
    """

    def __init__(self, tol: float, n_iter: int, scale: float = 1.0):
        self.tol, self.n_iter, self.scale = tol, n_iter, max(scale, 1.0)
        self.history: list[float] = []
        self.iter = 0

    def report(self, objective: float) -> None:
        """Record the objective of the current parameters: the first report is of the initial
        ones, every later one of one more iteration."""
        if self.history:
            self.iter += 1
        self.history.append(float(objective))

    @property
    def converged(self) -> bool:
        return len(self.history) >= 2 and \
            (self.history[-1] - self.history[-2]) / self.scale < self.tol

    @property
    def done(self) -> bool:
        return self.converged or self.iter >= self.n_iter


@dataclass
class DynamicsEstimate:
    """tau over (context, action, outcome), stored sparsely: listed keys and a per-row default.

    Unfactored, context = state and outcome = next state; factored, both are locations.
    """

    n_contexts: int
    n_actions: int
    n_outcomes: int
    keys: np.ndarray       # sorted int keys (context * A + a) * O + outcome
    values: np.ndarray     # tau at keys
    default: np.ndarray    # [n_contexts, n_actions]: tau of every outcome not listed

    def prob(self, context, action, outcome) -> np.ndarray:
        """tau(outcome | context, action), elementwise."""
        context, action, outcome = (np.asarray(x, dtype=np.int64)
                                    for x in (context, action, outcome))
        key = (context * self.n_actions + action) * self.n_outcomes + outcome
        pos = np.clip(np.searchsorted(self.keys, key), 0, max(len(self.keys) - 1, 0))
        found = self.keys[pos] == key if len(self.keys) else np.zeros(key.shape, bool)
        listed = self.values[pos] if len(self.keys) else 0.0
        return np.where(found, listed, self.default[context, action])

    def dense(self) -> np.ndarray:
        """tau as a dense [n_contexts, n_actions, n_outcomes] array."""
        out = np.repeat(self.default[:, :, None], self.n_outcomes, axis=2)
        out.reshape(-1)[self.keys] = self.values
        return out


@dataclass(frozen=True)
class EMState:
    """The results of a fit (not the estimator's settings): what :meth:`ImitationEM.to_state`
    gives and :meth:`ImitationEM.load_state` takes back. ``history`` and ``scale`` are the
    convergence monitor's."""

    pi: np.ndarray
    tau: DynamicsEstimate
    log_likelihood: float
    objective: float
    n_iter: int
    converged: bool
    fit_seconds: float
    history: tuple[float, ...]
    scale: float


def weighted_log_sum(weights: np.ndarray, probs: np.ndarray) -> float:
    """sum(weights * log(probs)), with the same last bits on every machine. np.dot would hand a
    long sum to BLAS, which splits it between its threads, so the result (and, where the
    convergence test is on its edge, EM's iteration count) would follow the thread count."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.sum(weights * np.log(probs)))


def _without_counts(n_outcomes: int, prior: float) -> float:
    """The M-step's probability of each outcome in a row without counts."""
    denom = prior * n_outcomes
    return prior / denom if denom > 0 else 1.0 / n_outcomes


@dataclass(frozen=True)
class _Parameters:
    """(pi, tau) during a fit, on the rows the evidence reaches: ``pi`` [visited states, A],
    ``values`` tau at the evidence's keys, ``default`` [rows] tau of each listed row's other
    outcomes."""

    pi: np.ndarray
    values: np.ndarray
    default: np.ndarray


@dataclass(frozen=True)
class _Run:
    """The end of EM from one start: its parameters, log-likelihood, objective and monitor, and
    what the E-step kept of its own (see :meth:`ImitationEM._e_step_state`)."""

    params: _Parameters
    log_likelihood: float
    objective: float
    monitor: ConvergenceMonitor
    e_step_state: object


class _Evidence:
    """The counts laid out for EM: index arrays built once per fit."""

    def __init__(self, stats: TransitionCounts, factoring: LocationFactoring | None):
        A = stats.n_actions
        ms, mns, self.mentor_counts = stats.mentor_arrays()
        os_, oa, ons, self.observer_counts = stats.observer_arrays()
        if factoring is None:
            self.n_contexts = self.n_outcomes = stats.n_states
            mctx, mout, octx, oout = ms, mns, os_, ons
        else:
            loc = factoring.location_of_state
            self.n_contexts = self.n_outcomes = factoring.n_locations
            mctx, mout, octx, oout = loc[ms], loc[mns], loc[os_], loc[ons]
            for s, out, s_next, who in ((ms, mout, mns, "mentor"), (os_, oout, ons, "observer")):
                bad = factoring.successor(s, out) != s_next
                if np.any(bad):
                    i = int(np.argmax(bad))
                    raise ValueError(f"{who} transition {int(s[i])} -> {int(s_next[i])} is "
                                     "impossible under the factoring's deterministic CPT")
        O = self.n_outcomes
        mentor_keys = ((mctx[:, None] * A + np.arange(A)[None, :]) * O + mout[:, None])
        observer_keys = (octx * A + oa) * O + oout
        self.keys, inverse = np.unique(np.concatenate([mentor_keys.ravel(), observer_keys]),
                                       return_inverse=True)
        self.mentor_key_index = inverse[:mentor_keys.size].reshape(mentor_keys.shape)
        self.observer_key_index = inverse[mentor_keys.size:]
        self.key_row = self.keys // O                     # (context * A + a) of each key
        self.observer_key_counts = np.bincount(self.observer_key_index,
                                               weights=self.observer_counts,
                                               minlength=len(self.keys))
        self.n_observations = float(self.mentor_counts.sum() + self.observer_counts.sum())
        # the rows of tau and pi the evidence reaches; every other row stays at the prior, the
        # same in all of them, so an iteration costs O(distinct transitions), not O(S x A)
        self.rows, self.key_row_index = np.unique(self.key_row, return_inverse=True)
        self.listed_per_row = np.bincount(self.key_row_index, minlength=len(self.rows))
        self.visited, self.mentor_state_index = np.unique(ms, return_inverse=True)


class ImitationEM:
    """Maximum a-posteriori EM for (tau, pi^m) from mentor states and observer experience.

    Estimator API in the style of hmmlearn / scikit-learn: :meth:`fit` returns ``self`` and sets
    ``pi_`` (dense [S, A]), ``tau_`` (:class:`DynamicsEstimate`), ``log_likelihood_``,
    ``objective_``, ``n_iter_``, ``converged_``, ``fit_seconds_`` and ``monitor_``; :meth:`score`
    gives the incomplete-data log-likelihood of a data set under the fitted parameters.
    :meth:`to_state` and :meth:`load_state` carry a fit's results from one estimator to another
    with the same settings (a checkpoint in between).

    Parameters
    ----------
    n_states, n_actions : sizes of the state and action spaces.
    factoring : a :class:`LocationFactoring` for the factored model, or None (unfactored).
    n_iter, tol : at most ``n_iter`` EM iterations; stop once the objective per observed
        transition improves by less than ``tol``.
    tau_prior, pi_prior : Dirichlet pseudo-counts per outcome and per action (>= 0).
    init : ``"random"`` (responsibilities drawn from a flat Dirichlet, then an M-step) or
        ``"prior"`` (uniform responsibilities; only the observer's data breaks the symmetry).
    random_state : a seed or numpy Generator for the random initialisation.
    warm_start : with ``fit(..., previous=estimate)``, also run EM from the responsibilities
        ``previous`` (an earlier fit's ``pi_`` and ``tau_``) gives the new data, and keep
        whichever of the two fits has the higher objective (the initialisation's fit on a tie).
        EM from one start can end in a local optimum that attaches the mentor's moves on a state
        to a wrong action; a refit starting where the last one ended rarely falls back into
        one, while the fresh start keeps a collapsed probability from locking in
        (docs/noise.md, "The exact learner's low tail"). ``start_`` says which fit was kept
        and ``n_iter_total_`` counts both fits' iterations.
    """

    def __init__(self, n_states: int, n_actions: int, factoring: LocationFactoring | None = None,
                 n_iter: int = 2000, tol: float = 1e-6, tau_prior: float = 1e-3,
                 pi_prior: float = 1e-2, init: str = "random", random_state=None,
                 warm_start: bool = True):
        if n_iter < 0:
            raise ValueError("n_iter must be >= 0")
        if tol < 0 or tau_prior < 0 or pi_prior < 0:
            raise ValueError("tol, tau_prior and pi_prior must be >= 0")
        if init not in ("random", "prior"):
            raise ValueError(f"init must be 'random' or 'prior', got {init!r}")
        if factoring is not None and factoring.location_of_state.shape[0] != n_states:
            raise ValueError("the factoring does not match n_states")
        self.n_states, self.n_actions, self.factoring = n_states, n_actions, factoring
        self.n_iter, self.tol, self.init = n_iter, tol, init
        self.tau_prior, self.pi_prior = tau_prior, pi_prior
        self.random_state, self.warm_start = random_state, warm_start

    # -- the two steps -------------------------------------------------------------------------
    # Both work on _Parameters: pi on the visited states, tau at the evidence's keys and rows.
    # Every other row is at the prior's uniform (_without_counts, the arithmetic of a row
    # without counts), so the expanded estimate is the one a dense M-step would give.
    def _m_step(self, ev: _Evidence, weighted: np.ndarray) -> _Parameters:
        """The MAP parameters of the expected mentor counts ``weighted`` [J, A] (of each mentor
        pair and action) and the observer's complete counts."""
        A, O = self.n_actions, ev.n_outcomes
        key_counts = np.bincount(ev.mentor_key_index.ravel(), weights=weighted.ravel(),
                                 minlength=len(ev.keys)) + ev.observer_key_counts
        row_totals = np.bincount(ev.key_row_index, weights=key_counts, minlength=len(ev.rows))
        denom = row_totals + self.tau_prior * O
        safe = np.where(denom > 0, denom, 1.0)
        values = np.where(denom[ev.key_row_index] > 0,
                          (key_counts + self.tau_prior) / safe[ev.key_row_index], 1.0 / O)
        default = np.where(denom > 0, self.tau_prior / safe, 1.0 / O)
        n_visited = len(ev.visited)
        pi_counts = np.bincount((ev.mentor_state_index[:, None] * A + np.arange(A)).ravel(),
                                weights=weighted.ravel(), minlength=n_visited * A)
        pi_counts = pi_counts.reshape(n_visited, A)
        pi_denom = pi_counts.sum(axis=1, keepdims=True) + self.pi_prior * A
        pi = np.where(pi_denom > 0, (pi_counts + self.pi_prior) / np.where(pi_denom > 0,
                                                                            pi_denom, 1.0), 1 / A)
        return _Parameters(pi, values, default)

    def _mentor_expectations(self, ev: _Evidence, params: _Parameters):
        """The expected mentor counts [J, A] and the mentor's log-likelihood: here each pair
        is observed, so its responsibilities are q(a | s, s')."""
        joint = params.pi[ev.mentor_state_index] * params.values[ev.mentor_key_index]   # [J, A]
        evidence = joint.sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            resp = joint / evidence[:, None]
        ll = weighted_log_sum(ev.mentor_counts, evidence)
        return ev.mentor_counts[:, None] * np.nan_to_num(resp), ll

    def _e_step(self, ev: _Evidence, params: _Parameters):
        """Expected mentor counts, log-likelihood and objective of the parameters."""
        weighted, ll = self._mentor_expectations(ev, params)
        ll += weighted_log_sum(ev.observer_counts, params.values[ev.observer_key_index])
        return weighted, ll, self._log_prior(ev, params, ll)

    def _log_prior(self, ev: _Evidence, params: _Parameters, objective: float) -> float:
        """``objective`` (the log-likelihood) plus the Dirichlet priors' part."""
        A, O = self.n_actions, ev.n_outcomes
        with np.errstate(divide="ignore"):
            if self.tau_prior > 0:
                # sum of log tau over every (context, action, outcome), listed or not
                unlisted_rows = ev.n_contexts * A - len(ev.rows)
                objective += self.tau_prior * float(
                    np.sum(np.log(params.values)) +
                    np.sum((O - ev.listed_per_row) * np.log(params.default)) +
                    unlisted_rows * O * np.log(_without_counts(O, self.tau_prior)))
            if self.pi_prior > 0:
                unvisited = self.n_states - len(ev.visited)
                objective += self.pi_prior * float(
                    np.sum(np.log(params.pi)) +
                    unvisited * A * np.log(_without_counts(A, self.pi_prior)))
        return objective

    def _expand(self, ev: _Evidence, params: _Parameters) -> tuple[np.ndarray, DynamicsEstimate]:
        """The dense pi [S, A] and the DynamicsEstimate of the parameters."""
        A, O = self.n_actions, ev.n_outcomes
        pi = np.full((self.n_states, A), _without_counts(A, self.pi_prior))
        pi[ev.visited] = params.pi
        default = np.full(ev.n_contexts * A, _without_counts(O, self.tau_prior))
        default[ev.rows] = params.default
        return pi, DynamicsEstimate(ev.n_contexts, A, O, ev.keys, params.values,
                                    default.reshape(ev.n_contexts, A))

    # -- estimator API -------------------------------------------------------------------------
    def fit(self, stats: TransitionCounts, previous: "ImitationEM | None" = None) -> "ImitationEM":
        """EM on ``stats``; with ``previous`` (a fitted estimator) and ``warm_start``, also from
        ``previous``'s estimate, the better fit kept."""
        self._check_stats(stats)
        started = time.perf_counter()
        ev = _Evidence(stats, self.factoring)
        return self._fit_evidence(ev, ev.mentor_counts, started, previous=previous)

    def _fit_evidence(self, ev: _Evidence, pair_counts: np.ndarray, started: float,
                      scale: float | None = None,
                      previous: "ImitationEM | None" = None) -> "ImitationEM":
        """EM on ``ev`` from the initialisation: responsibilities (seeded random or uniform)
        weighted by ``pair_counts`` [J], the (expected) count of each mentor pair, then an
        M-step; and from ``previous`` (see ``warm_start``). ``scale``: the observations the
        convergence test divides by (default the evidence's transitions)."""
        J, A = len(ev.mentor_counts), self.n_actions
        if self.init == "random":
            rng = np.random.default_rng(self.random_state)
            resp = rng.dirichlet(np.ones(A), size=J) if J else np.zeros((0, A))
        else:
            resp = np.full((J, A), 1.0 / A)
        scale = ev.n_observations if scale is None else scale
        self.start_ = "initialisation"
        kept = self._em(ev, self._m_step(ev, pair_counts[:, None] * resp), scale)
        total = kept.monitor.iter
        if previous is not None and self.warm_start:
            self._begin_run()
            weighted, _ = self._mentor_expectations(ev, self._parameters_of(ev, previous))
            warm = self._em(ev, self._m_step(ev, weighted), scale)
            total += warm.monitor.iter
            if warm.objective > kept.objective:
                kept, self.start_ = warm, "previous"
        self._end_run(kept.e_step_state)
        self.monitor_ = kept.monitor
        self.pi_, self.tau_ = self._expand(ev, kept.params)
        self.log_likelihood_, self.objective_ = kept.log_likelihood, kept.objective
        self.n_iter_, self.n_iter_total_ = self.monitor_.iter, total
        self.converged_ = self.monitor_.converged
        self.fit_seconds_ = time.perf_counter() - started
        return self

    def _em(self, ev: _Evidence, params: _Parameters, scale: float) -> "_Run":
        """EM iterations from ``params`` until the monitor says done."""
        monitor = ConvergenceMonitor(self.tol, self.n_iter, scale=scale)
        while True:
            weighted, ll, objective = self._e_step(ev, params)
            monitor.report(objective)
            if monitor.done:
                break
            params = self._m_step(ev, weighted)
        return _Run(params, ll, objective, monitor, self._e_step_state())

    def _parameters_of(self, ev: _Evidence, fitted: "ImitationEM") -> _Parameters:
        """A fitted estimator's (pi, tau) on the rows and keys of ``ev``."""
        A, O = self.n_actions, ev.n_outcomes
        tau = fitted.tau_
        if (tau.n_contexts, tau.n_actions, tau.n_outcomes) != (ev.n_contexts, A, O) or \
                fitted.pi_.shape != (self.n_states, A):
            raise ValueError("the previous estimate is for another model")
        context, action = np.divmod(ev.rows, A)
        key_context, key_action = np.divmod(ev.key_row, A)
        return _Parameters(fitted.pi_[ev.visited],
                           tau.prob(key_context, key_action, ev.keys % O),
                           tau.default[context, action])

    # What an E-step keeps of its own between iterations (the observed EM's learned noise): a
    # fit from a second start begins without it, and the kept fit's is put back.
    def _e_step_state(self):
        return None

    def _begin_run(self) -> None:
        pass

    def _end_run(self, state) -> None:
        pass

    def to_state(self) -> EMState:
        """The fitted results, as copies."""
        tau = self.tau_
        return EMState(self.pi_.copy(),
                       DynamicsEstimate(tau.n_contexts, tau.n_actions, tau.n_outcomes,
                                        tau.keys.copy(), tau.values.copy(), tau.default.copy()),
                       self.log_likelihood_, self.objective_, self.n_iter_,
                       bool(self.converged_), self.fit_seconds_, tuple(self.monitor_.history),
                       self.monitor_.scale)

    def load_state(self, state: EMState) -> "ImitationEM":
        """Take the results of an earlier fit with these settings, as if :meth:`fit` had just
        given them; returns ``self``. Raises ValueError, changing nothing, if they cannot be."""
        S, A = self.n_states, self.n_actions
        C = S if self.factoring is None else self.factoring.n_locations
        # copies: the state stays the caller's
        pi = np.array(state.pi, dtype=np.float64)
        tau = state.tau
        keys = np.array(tau.keys)
        values = np.array(tau.values, dtype=np.float64)
        default = np.array(tau.default, dtype=np.float64)
        if pi.shape != (S, A) or not np.all(np.isfinite(pi)):
            raise ValueError(f"the policy must be finite [{S}, {A}], got shape {pi.shape}")
        if (tau.n_contexts, tau.n_actions, tau.n_outcomes) != (C, A, C) or \
                default.shape != (C, A):
            raise ValueError(f"the dynamics must be [{C}, {A}, {C}]")
        if keys.dtype.kind != "i" or keys.ndim != 1 or values.shape != keys.shape or \
                np.any(np.diff(keys) <= 0) or (keys.size and not 0 <= keys[0] <= keys[-1] <
                                               C * A * C):
            raise ValueError("the dynamics' keys are malformed")
        monitor = ConvergenceMonitor(self.tol, self.n_iter, scale=float(state.scale))
        for objective in state.history:
            monitor.report(objective)
        if not monitor.history or (monitor.iter, monitor.converged) != \
                (int(state.n_iter), bool(state.converged)):
            raise ValueError("the fit's iteration count and convergence do not match its "
                             "objective history")
        self.pi_ = pi
        self.tau_ = DynamicsEstimate(C, A, C, keys.astype(np.int64), values, default)
        self.log_likelihood_, self.objective_ = float(state.log_likelihood), \
            float(state.objective)
        self.n_iter_, self.converged_ = monitor.iter, monitor.converged
        self.fit_seconds_ = float(state.fit_seconds)
        self.monitor_ = monitor
        return self

    def score(self, stats: TransitionCounts) -> float:
        """log P(mentor states, observer states and actions | fitted theta)."""
        self._check_stats(stats)
        ms, mns, mc = stats.mentor_arrays()
        os_, oa, ons, oc = stats.observer_arrays()
        ctx, out = self._context_outcome
        joint = sum(self.pi_[ms, a] * self.tau_.prob(ctx(ms), a, out(mns))
                    for a in range(self.n_actions))
        return weighted_log_sum(mc, joint) + \
            weighted_log_sum(oc, self.tau_.prob(ctx(os_), oa, out(ons)))

    @property
    def _context_outcome(self):
        if self.factoring is None:
            return (lambda s: s), (lambda s: s)
        loc = self.factoring.location_of_state
        return (lambda s: loc[s]), (lambda s: loc[s])

    def _check_stats(self, stats: TransitionCounts) -> None:
        if (stats.n_states, stats.n_actions) != (self.n_states, self.n_actions):
            raise ValueError(f"counts are for {stats.n_states} states x {stats.n_actions} actions,"
                             f" the model for {self.n_states} x {self.n_actions}")

    def state_transition_probs(self, states, actions, next_states) -> np.ndarray:
        """tau(s' | s, a) over full states, elementwise (the factored tau expanded)."""
        states, next_states = np.asarray(states), np.asarray(next_states)
        ctx, out = self._context_outcome
        p = self.tau_.prob(ctx(states), actions, out(next_states))
        if self.factoring is not None:
            p = np.where(self.factoring.successor(states, out(next_states)) == next_states, p, 0.0)
        return p
