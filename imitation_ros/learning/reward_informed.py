"""ParamImit+R: the imitation learner's estimate (tau-hat, pi-hat^m) and the observer's own
rewards, turned into the policy the observer acts around (docs/model.md, "ParamImit+R").

From a fitted :class:`ImitationLearner` this module reads

- the observer's own count n^o of each row of tau-hat (a factored row pools the flag sets of
  its location); a pair is *known* when n^o(row of (s, a)) >= ``m_known``, and a known row is
  planned on the observer's own counts (:func:`successor_lists`);
- the rows the observer's own outcomes contradict (:func:`contradicted_rows`): EM can put the
  mentor's moves on the wrong hidden action (a local optimum, drawn anew at every refit from a
  random start), which pi-hat^m shares;
- R-hat(s, a): the reward the observer received on (s, a), for the pairs it has tried;
- the mentor's support: the states the mentor left at least ``support_visits`` times, with the
  actions of pi-hat^m's greedy set; its ties are guided there, on the known rows no own
  outcome contradicts;

and plans on them with :func:`~imitation_ros.control.reward_planning.reward_informed_policy`.

The observer's rewards are a deterministic function R(s, a) here (FlagWorld's), so the learner
takes them as ``rewards[s, a]`` at the pairs the observer tried: exactly what the observer
received there, without a reward field in the experience stream.
"""

from __future__ import annotations

import numpy as np

from imitation_ros.control.exploration import greedy_sets
from imitation_ros.control.reward_planning import GUIDE_RTOL, Q_TIE_RTOL, reward_informed_policy
from imitation_ros.learning.learner import ImitationLearner


def successor_lists(learner: ImitationLearner, own_rows: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """tau-hat of ``learner`` as [S, A, K] successors and probabilities over full states (the
    listed outcomes of each row, renormalised; rows without any: a self-loop). Where
    ``own_rows`` [S, A] holds, the observer's own empirical tau of the row instead."""
    tau, A = learner.model.tau_, learner.n_actions
    rows, outcomes = np.divmod(tau.keys, tau.n_outcomes)
    next_states, probs = _expand_rows(learner, rows, outcomes, tau.values)
    if own_rows is not None and own_rows.any():
        os_, oa, ons, oc = learner.stats.observer_arrays()
        context = _context(learner)
        own_keys, inverse = np.unique((context[os_] * A + oa) * tau.n_outcomes + context[ons],
                                      return_inverse=True)
        own_counts = np.bincount(inverse, weights=oc, minlength=len(own_keys))
        own_next, own_probs = _expand_rows(learner, *np.divmod(own_keys, tau.n_outcomes),
                                           own_counts)
        width = max(next_states.shape[2], own_next.shape[2])
        next_states, probs, own_next, own_probs = (
            np.pad(x, ((0, 0), (0, 0), (0, width - x.shape[2])))
            for x in (next_states, probs, own_next, own_probs))
        next_states = np.where(own_rows[:, :, None], own_next, next_states)
        probs = np.where(own_rows[:, :, None], own_probs, probs)
    return next_states, probs


def _expand_rows(learner: ImitationLearner, rows: np.ndarray, outcomes: np.ndarray,
                 weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted (row, outcome) lists with weights, as [S, A, K] full-state successors and
    probabilities (each row's weights normalised; a row without any: a self-loop)."""
    A, S = learner.n_actions, learner.n_states
    context = _context(learner)
    n_rows = (int(context.max()) + 1) * A
    per_row = np.bincount(rows, minlength=n_rows)
    width = max(int(per_row.max(initial=0)), 1)
    starts = np.concatenate([[0], np.cumsum(per_row)[:-1]])
    slot = np.arange(len(rows)) - starts[rows]
    row_outcomes = np.zeros((n_rows, width), dtype=np.int64)
    row_probs = np.zeros((n_rows, width))
    row_outcomes[rows, slot] = outcomes
    row_probs[rows, slot] = weights
    totals = row_probs.sum(axis=1, keepdims=True)
    row_probs = np.divide(row_probs, totals, out=np.zeros_like(row_probs), where=totals > 0)
    row_probs[totals[:, 0] <= 0, 0] = 1.0
    state_rows = context[:, None] * A + np.arange(A)[None, :]                     # [S, A]
    outcomes_of = row_outcomes[state_rows]                                        # [S, A, K]
    if learner.factoring is None:
        next_states = outcomes_of
    else:
        next_states = learner.factoring.successor(
            np.broadcast_to(np.arange(S)[:, None, None], outcomes_of.shape), outcomes_of)
    empty = totals[state_rows, 0] <= 0
    next_states[empty, 0] = np.broadcast_to(np.arange(S)[:, None], empty.shape)[empty]
    return next_states, row_probs[state_rows]


def _context(learner: ImitationLearner) -> np.ndarray:
    """The row context of every full state: itself, or its location when factored."""
    if learner.factoring is None:
        return np.arange(learner.n_states)
    return learner.factoring.location_of_state


def own_counts(learner: ImitationLearner) -> np.ndarray:
    """[S, A]: the observer's own transitions in the row of tau-hat that (s, a) uses."""
    A, context = learner.n_actions, _context(learner)
    own = np.zeros((int(context.max()) + 1) * A)
    os_, oa, _, oc = learner.stats.observer_arrays()
    np.add.at(own, context[os_] * A + oa, oc)
    return own[context[:, None] * A + np.arange(A)[None, :]]


def contradicted_rows(learner: ImitationLearner, own: np.ndarray) -> np.ndarray:
    """[S, A]: the rows the observer has tried where none of the outcomes it saw most often is
    a most likely outcome under tau-hat (EM put the mentor's moves on the wrong hidden action,
    a local optimum that pi-hat^m shares). ``own`` [S, A]: the observer's own count of the row,
    as :func:`own_counts` gives it."""
    tau, A = learner.model.tau_, learner.n_actions
    context = _context(learner)
    n_rows = (int(context.max()) + 1) * A
    best = np.zeros(n_rows)
    np.maximum.at(best, tau.keys // tau.n_outcomes, tau.values)
    os_, oa, ons, oc = learner.stats.observer_arrays()
    keys, inverse = np.unique((context[os_] * A + oa) * tau.n_outcomes + context[ons],
                              return_inverse=True)
    counts = np.bincount(inverse, weights=oc, minlength=len(keys))
    rows, outcomes = np.divmod(keys, tau.n_outcomes)
    most = np.zeros(n_rows)
    np.maximum.at(most, rows, counts)
    likely = tau.prob(rows // A, rows % A, outcomes) >= best[rows] * (1 - 1e-9)
    agrees = np.zeros(n_rows, dtype=bool)
    agrees[rows[(counts >= most[rows]) & likely]] = True
    state_rows = context[:, None] * A + np.arange(A)[None, :]
    return (own >= 1) & ~agrees[state_rows]


class RewardInformedPlanner:
    """ParamImit+R's policy for the observer from a fitted learner.

    rewards : [S, A] the observer's reward R(s, a), read only where the observer tried (s, a).
    gamma : the discount the observer plans with.
    m_known : the observer's own transitions a row needs to count as known.
    r_max : the reward an optimistic pair promises per step (R-max's; default the largest
        reward in ``rewards``, the task's, as R-max is given it).
    """

    def __init__(self, rewards: np.ndarray, gamma: float, m_known: float = 3.0,
                 support_visits: int = 10, r_max: float | None = None):
        self.rewards = np.asarray(rewards, dtype=float)
        if m_known < 0:
            raise ValueError(f"m_known must be >= 0, got {m_known}")
        self.gamma, self.m_known, self.support_visits = gamma, float(m_known), support_visits
        self.r_max = float(self.rewards.max()) if r_max is None else float(r_max)

    def inputs(self, learner: ImitationLearner, explore: bool = True) -> dict:
        """The arrays :func:`reward_informed_policy` takes, read from ``learner``."""
        S, A = learner.n_states, learner.n_actions
        if self.rewards.shape != (S, A):
            raise ValueError(f"rewards must be [{S}, {A}], got {self.rewards.shape}")
        tried = np.zeros((S, A), dtype=bool)
        os_, oa, _, _ = learner.stats.observer_arrays()
        tried[os_, oa] = True
        ms, _, mc = learner.stats.mentor_arrays()
        regular = np.bincount(ms, weights=mc, minlength=S) >= self.support_visits
        support = regular[:, None] & greedy_sets(learner.pi_hat)
        own = own_counts(learner)
        contradicted = contradicted_rows(learner, own)
        known = own >= self.m_known
        next_states, probs = successor_lists(learner, known)
        return {"next_states": next_states, "probs": probs, "rewards": self.rewards,
                "known": known, "tried": tried,
                "support": support if explore else np.zeros_like(support),
                "pi_hat": learner.pi_hat, "guided": regular[:, None] & known & ~contradicted}

    def policy(self, learner: ImitationLearner, explore: bool = True) -> np.ndarray:
        """[S, A]: the policy the observer acts around (uniform over its chosen actions);
        ``explore`` False: for an observer that learns no more, without the optimism and with
        pi-hat^m's guided choice kept where the plan's Q is within ``GUIDE_RTOL`` of the best."""
        return reward_informed_policy(**self.inputs(learner, explore), gamma=self.gamma,
                                      r_max=self.r_max,
                                      guide_rtol=Q_TIE_RTOL if explore else GUIDE_RTOL)
