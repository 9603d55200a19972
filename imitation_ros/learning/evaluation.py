"""Errors of learned parameters against the true MDP (paper Fig. 2a).

Error = mean absolute difference: for each state (pi^m) or state-action pair (tau), the sum over
outcomes of |estimate - truth|, averaged over all states or pairs, or over a subset (the ones
the data visited). Factored estimates are always measured on the full-state tau they expand to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imitation_ros.control.exploration import (
    EpsilonSchedule,
    ObserverPolicy,
    epsilon_greedy_policy,
    greedy_sets,
)
from imitation_ros.control.mentor import Mentor
from imitation_ros.control.planning import PolicyEvaluator
from imitation_ros.domain.mdp import FlagWorldMDP, LocationFactoring
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.learner import FitReport, Fitted, ImitationLearner


def policy_errors(pi_hat: np.ndarray, pi_true: np.ndarray) -> np.ndarray:
    """Per-state L1 distance between two [S, A] policies."""
    return np.abs(np.asarray(pi_hat) - np.asarray(pi_true)).sum(axis=1)


#: States per block in :func:`dynamics_errors`: a few MB of memory, whatever the size of the MDP.
ERROR_BLOCK_STATES = 1 << 14


def dynamics_errors(model: ImitationEM, mdp: FlagWorldMDP,
                    states: np.ndarray | None = None) -> np.ndarray:
    """Per-(s, a) L1 distance [S, A] (or [len(states), A] for the increasing ``states``) between
    the fitted full-state tau and the true one.

    Both rows sum to one, so sum_s' |est - true| = sum over the true support of |est - true|
    plus the estimated mass outside it; the estimate is only read on the true support, a block
    of states at a time (O(S x A x K) time, bounded memory).
    """
    n_actions, every_state = mdp.n_actions, states is None
    states = np.arange(mdp.n_states) if every_state else np.asarray(states)
    errors = np.empty((len(states), n_actions))
    for start in range(0, len(states), ERROR_BLOCK_STATES):
        stop = min(start + ERROR_BLOCK_STATES, len(states))
        s, a, s_next, p = mdp.transition_outcomes(states=states[start:stop])
        est = model.state_transition_probs(s, a, s_next)
        local = s - start if every_state else np.searchsorted(states[start:stop], s)
        rows = local * n_actions + a
        n_rows = (stop - start) * n_actions
        on_support = np.bincount(rows, weights=np.abs(est - p), minlength=n_rows)
        mass_on_support = np.bincount(rows, weights=est, minlength=n_rows)
        errors[start:stop] = (on_support + 1.0 - mass_on_support).reshape(-1, n_actions)
    return errors


def same_at_every_flag_set(mdp: FlagWorldMDP, factoring: LocationFactoring) -> bool:
    """Whether the true transitions of every state are those of its location with no flags held,
    the flags following ``factoring``'s CPT: then a factored estimate, which shares tau across
    flag sets, has the same errors at every flag set of a location (see :class:`TruthCache`).
    O(S x A x K) time, a block of locations at a time."""
    n_masks = mdp.n_masks
    if factoring.n_masks != n_masks or factoring.n_locations != mdp.n_locations:
        return False
    step = max(ERROR_BLOCK_STATES // n_masks, 1)
    for first in range(0, mdp.n_locations, step):
        states = slice(first * n_masks, min(first + step, mdp.n_locations) * n_masks)
        shape = (-1, n_masks) + mdp.next_states.shape[1:]
        next_states = mdp.next_states[states].reshape(shape)
        probs = mdp.probs[states].reshape(shape)
        next_locations = next_states // n_masks
        source = np.arange(states.start, states.stop).reshape(-1, n_masks, 1, 1)
        if not (np.array_equal(probs, np.broadcast_to(probs[:, :1], probs.shape)) and
                np.array_equal(next_locations,
                               np.broadcast_to(next_locations[:, :1], next_locations.shape)) and
                np.all((probs == 0) |
                       (factoring.successor(source, next_locations) == next_states))):
            return False
    return True


def mean_over(errors: np.ndarray, mask: np.ndarray | None = None) -> float:
    """The mean of ``errors`` where ``mask`` holds (NaN if it holds nowhere)."""
    if mask is None:
        return float(np.mean(errors))
    return float(np.mean(errors[mask])) if np.any(mask) else float("nan")


@dataclass(frozen=True)
class PhaseMetrics:
    T: int
    pi_error: float
    pi_error_visited: float
    tau_error: float
    tau_error_visited: float
    reward: float
    mentor_reward: float
    log_likelihood: float
    value_start: float
    value_start_greedy: float
    epsilon: float
    fit_seconds: float
    em_iterations: int
    converged: bool



class TruthCache:
    """The true MDP, with what evaluating one estimate after another against it can keep: a
    :class:`~imitation_ros.control.planning.PolicyEvaluator` (the LUs of the blocks whose policy
    did not change) and, per factoring, whether the truth is the same at every flag set
    (:func:`same_at_every_flag_set`). If it is, a factored estimate's tau errors are computed at
    the states with no flags, one per location, and repeated over the flag sets: the same
    numbers, bit for bit, as computing them at every state (the same outcomes, in the same
    order, with the same estimates), in O(locations) instead of O(S)."""

    def __init__(self, mdp: FlagWorldMDP):
        self.mdp = mdp
        self.policies = PolicyEvaluator(mdp)
        #: (factoring, same_at_every_flag_set) of the factorings met so far
        self._checked: list[tuple[LocationFactoring, bool]] = []

    def values_start(self, *policies: np.ndarray) -> list[float]:
        """V^pi(start state) of each policy (evaluated together)."""
        start = self.mdp.start_state
        return [float(values[start]) for values in self.policies.evaluate_many(list(policies))]

    def dynamics_errors(self, model: ImitationEM) -> np.ndarray:
        """:func:`dynamics_errors` of ``model`` against the MDP."""
        factoring, mdp = model.factoring, self.mdp
        if factoring is None or not self._shares_flag_sets(factoring):
            return dynamics_errors(model, mdp)
        per_location = dynamics_errors(model, mdp, np.arange(mdp.n_locations) * mdp.n_masks)
        return np.repeat(per_location, mdp.n_masks, axis=0)

    def _shares_flag_sets(self, factoring: LocationFactoring) -> bool:
        for known, answer in self._checked:
            if known == factoring:
                return answer
        answer = same_at_every_flag_set(self.mdp, factoring)
        self._checked.append((factoring, answer))
        return answer


def phase_metrics(mdp: FlagWorldMDP, mentor: Mentor, learner: ImitationLearner | Fitted,
                  observer: ObserverPolicy, T: int, reward: float = 0.0,
                  mentor_reward: float = 0.0, fit_seconds: float = 0.0, iterations: int = 0,
                  converged: bool = True, truth: TruthCache | None = None) -> PhaseMetrics:
    """The metrics of a learner's current estimate (or of a :class:`Fitted` job's) against the
    truth, with ``observer`` acting around it (the ROS em_learner evaluates with this too).
    ``truth``: a :class:`TruthCache` of ``mdp`` kept from one evaluation to the next."""
    truth = TruthCache(mdp) if truth is None else truth
    model = learner.model
    visited = np.zeros(mdp.n_states, dtype=bool)
    visited[learner.stats.mentor_visited_states()] = True
    pi_err = policy_errors(model.pi_, mentor.policy)
    tau_err = truth.dynamics_errors(model)
    pairs = np.zeros((mdp.n_states, mdp.n_actions), dtype=bool)
    pairs[visited, mentor.actions[visited]] = True
    obs_s, obs_a, _, _ = learner.stats.observer_arrays()
    pairs[obs_s, obs_a] = True
    greedy = epsilon_greedy_policy(greedy_sets(model.pi_), 0.0)
    value_start, value_start_greedy = truth.values_start(observer.policy_matrix(), greedy)
    return PhaseMetrics(
        T=T, pi_error=mean_over(pi_err), pi_error_visited=mean_over(pi_err, visited),
        tau_error=mean_over(tau_err), tau_error_visited=mean_over(tau_err, pairs),
        reward=reward, mentor_reward=mentor_reward, log_likelihood=model.log_likelihood_,
        value_start=value_start, value_start_greedy=value_start_greedy,
        epsilon=observer.epsilon, fit_seconds=fit_seconds, em_iterations=iterations,
        converged=converged)


#: The diagnostic values that are PhaseMetrics fields (present when evaluating).
METRIC_FIELDS = tuple(PhaseMetrics.__dataclass_fields__)


class Evaluation:
    """The truth a run hands the learner to report errors: the MDP, the mentor, and the
    observer's exploration schedule (to evaluate the observer's policy around the estimate)."""

    def __init__(self, mdp: FlagWorldMDP, mentor: Mentor, schedule: EpsilonSchedule):
        self.mdp, self.mentor, self.schedule = mdp, mentor, schedule
        self.value_start_mentor = float(mentor.values[mdp.start_state])
        self.truth = TruthCache(mdp)

    def metrics(self, learner: ImitationLearner | Fitted, T: int, observer_steps: int,
                reward: float, mentor_reward: float, report: FitReport | None,
                behaviour: np.ndarray | None = None) -> PhaseMetrics:
        """``behaviour``: what the observer acts around (default pi-hat^m)."""
        observer = ObserverPolicy(self.mdp.n_states, self.mdp.n_actions, self.schedule, rng=None)
        if report is not None:
            observer.set_estimate(learner.pi_hat if behaviour is None else behaviour,
                                  steps_taken=observer_steps)
            return phase_metrics(self.mdp, self.mentor, learner, observer, T, reward,
                                 mentor_reward, report.seconds, report.iterations,
                                 report.converged, truth=self.truth)
        return phase_metrics(self.mdp, self.mentor, learner, observer, T, truth=self.truth)


def metrics_from_values(values: dict) -> PhaseMetrics:
    """The PhaseMetrics in one fit's diagnostic values (of a learner that was evaluating)."""
    return PhaseMetrics(**{name: values[name] for name in METRIC_FIELDS})
