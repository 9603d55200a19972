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
from imitation_ros.control.planning import evaluate_policy
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.learner import FitReport, Fitted, ImitationLearner


def policy_errors(pi_hat: np.ndarray, pi_true: np.ndarray) -> np.ndarray:
    """Per-state L1 distance between two [S, A] policies."""
    return np.abs(np.asarray(pi_hat) - np.asarray(pi_true)).sum(axis=1)


#: States per block in :func:`dynamics_errors`: a few MB of memory, whatever the size of the MDP.
ERROR_BLOCK_STATES = 1 << 14


def dynamics_errors(model: ImitationEM, mdp: FlagWorldMDP) -> np.ndarray:
    """Per-(s, a) L1 distance [S, A] between the fitted full-state tau and the true one.

    Both rows sum to one, so sum_s' |est - true| = sum over the true support of |est - true|
    plus the estimated mass outside it; the estimate is only read on the true support, a block
    of states at a time (O(S x A x K) time, bounded memory).
    """
    n_actions = mdp.n_actions
    errors = np.empty((mdp.n_states, n_actions))
    for start in range(0, mdp.n_states, ERROR_BLOCK_STATES):
        stop = min(start + ERROR_BLOCK_STATES, mdp.n_states)
        s, a, s_next, p = mdp.transition_outcomes(start, stop)
        est = model.state_transition_probs(s, a, s_next)
        rows = (s - start) * n_actions + a
        n_rows = (stop - start) * n_actions
        on_support = np.bincount(rows, weights=np.abs(est - p), minlength=n_rows)
        mass_on_support = np.bincount(rows, weights=est, minlength=n_rows)
        errors[start:stop] = (on_support + 1.0 - mass_on_support).reshape(-1, n_actions)
    return errors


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



def phase_metrics(mdp: FlagWorldMDP, mentor: Mentor, learner: ImitationLearner | Fitted,
                  observer: ObserverPolicy, T: int, reward: float = 0.0,
                  mentor_reward: float = 0.0, fit_seconds: float = 0.0, iterations: int = 0,
                  converged: bool = True) -> PhaseMetrics:
    """The metrics of a learner's current estimate (or of a :class:`Fitted` job's) against the
    truth, with ``observer`` acting around it (the ROS em_learner evaluates with this too)."""
    model = learner.model
    visited = np.zeros(mdp.n_states, dtype=bool)
    visited[learner.stats.mentor_visited_states()] = True
    pi_err = policy_errors(model.pi_, mentor.policy)
    tau_err = dynamics_errors(model, mdp)
    pairs = np.zeros((mdp.n_states, mdp.n_actions), dtype=bool)
    pairs[visited, mentor.actions[visited]] = True
    obs_s, obs_a, _, _ = learner.stats.observer_arrays()
    pairs[obs_s, obs_a] = True
    start = mdp.start_state
    greedy = epsilon_greedy_policy(greedy_sets(model.pi_), 0.0)
    return PhaseMetrics(
        T=T, pi_error=mean_over(pi_err), pi_error_visited=mean_over(pi_err, visited),
        tau_error=mean_over(tau_err), tau_error_visited=mean_over(tau_err, pairs),
        reward=reward, mentor_reward=mentor_reward, log_likelihood=model.log_likelihood_,
        value_start=float(evaluate_policy(mdp, observer.policy_matrix())[start]),
        value_start_greedy=float(evaluate_policy(mdp, greedy)[start]),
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
                                 report.converged)
        return phase_metrics(self.mdp, self.mentor, learner, observer, T)


def metrics_from_values(values: dict) -> PhaseMetrics:
    """The PhaseMetrics in one fit's diagnostic values (of a learner that was evaluating)."""
    return PhaseMetrics(**{name: values[name] for name in METRIC_FIELDS})
