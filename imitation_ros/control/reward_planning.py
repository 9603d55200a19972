"""ParamImit+R's planning step: optimal control on the learned model (tau-hat, R-hat), optimistic
on the mentor's support where the data do not cover it, with pi-hat^m to break ties.

For every pair (s, a) the caller says whether its dynamics are known (enough evidence for its
row of tau-hat: the learner's caller counts the observer's own transitions), whether the
observer has tried it (so R-hat(s, a) is the reward it received) and whether it lies on the
mentor's support (s visited by the mentor, a in the greedy set of pi-hat^m(.|s)). The planning
MDP is

    optimistic  = support and (not tried or not known):  a self-loop paying r_max
                  (worth r_max / (1 - gamma), the most any policy earns: R-max's device)
    unknown     = not optimistic and not known:          a self-loop paying 0
    known       = the rest:                              tau-hat(.|s, a) and R-hat(s, a)
                  (R-hat = 0 where untried: off the mentor's support rewards are presumed absent)

and the observer acts on its optimal Q: argmax_a Q(s, a), ties broken towards pi-hat^m's greedy
set among the guided pairs and uniformly elsewhere (the learner's caller guides the known pairs
of the states the mentor shows regularly whose rows the observer's own outcomes do not
contradict). Where nothing is known every action is worth 0, and following pi-hat^m's guess
there (from little data, or with EM's labels of the hidden actions swapped: say into a wall)
would keep the observer in place for good once epsilon has decayed; uniform ties walk it back
to where its plan has values. So the observer first walks the mentor's path and tries its
actions (they promise r_max until known), and once the path's rewards are known it follows its
own plan, which also recovers from the states the mentor never shows.
"""

from __future__ import annotations

import numpy as np

from imitation_ros.control.exploration import greedy_sets
from imitation_ros.control.planning import TabularMDP, value_iteration

#: Relative tolerance of "as good as the best" between Q-values.
Q_TIE_RTOL = 1e-9
#: Once learning stops: pi-hat^m's greedy action of a guided pair is taken when its planned Q is
#: within this relative tolerance of the best. The plan's known rows are the observer's own few
#: counts (m of them), so two routes of nearly equal value are ranked by sampling noise, while
#: pi-hat^m chose among them from the mentor's many transitions (docs/model.md, "ParamImit+R").
GUIDE_RTOL = 0.005


def planning_model(next_states: np.ndarray, probs: np.ndarray, rewards: np.ndarray,
                   known: np.ndarray, tried: np.ndarray, support: np.ndarray, gamma: float,
                   r_max: float) -> TabularMDP:
    """The planning MDP of the module docstring from the learned successor lists
    (``next_states``/``probs`` [S, A, K]), the observed rewards and the three masks [S, A]."""
    optimistic = support & ~(tried & known)
    looped = optimistic | ~known
    n_states = rewards.shape[0]
    next_states = np.where(looped[:, :, None], np.arange(n_states)[:, None, None], next_states)
    first = np.zeros(probs.shape[2], dtype=bool)
    first[0] = True
    probs = np.where(looped[:, :, None], first.astype(float), probs)
    planned_rewards = np.where(optimistic, r_max, np.where(looped | ~tried, 0.0, rewards))
    return TabularMDP(next_states, probs, planned_rewards, gamma)


def _near_best(q: np.ndarray, rtol: float) -> np.ndarray:
    """[S, A]: the pairs whose Q is within ``rtol`` (relative to the row's scale) of the best."""
    return q >= q.max(axis=1, keepdims=True) - rtol * (1 + np.abs(q).max(axis=1, keepdims=True))


def plan_policy(q: np.ndarray, pi_hat: np.ndarray, guided: np.ndarray | None = None,
                guide_rtol: float = Q_TIE_RTOL) -> np.ndarray:
    """[S, A] uniform over argmax_a Q(s, a), narrowed to pi-hat^m's greedy set where the two
    meet among the ``guided`` pairs [S, A] (default all; the matrix the observer's
    epsilon-greedy acts around). With ``guide_rtol`` above the tie tolerance, a guided greedy
    pair of pi-hat^m is taken when its Q is within ``guide_rtol`` of the best."""
    best = _near_best(q, Q_TIE_RTOL)
    preferred = _near_best(q, max(guide_rtol, Q_TIE_RTOL)) & greedy_sets(pi_hat)
    if guided is not None:
        preferred &= np.asarray(guided, dtype=bool)
    chosen = np.where(preferred.any(axis=1, keepdims=True), preferred, best)
    return chosen / chosen.sum(axis=1, keepdims=True)


def reward_informed_policy(next_states, probs, rewards, known, tried, support, pi_hat,
                           gamma: float, r_max: float, tol: float = 1e-8,
                           guided: np.ndarray | None = None,
                           guide_rtol: float = Q_TIE_RTOL) -> np.ndarray:
    """[S, A]: ParamImit+R's policy, :func:`plan_policy` of the optimal Q of
    :func:`planning_model`."""
    model = planning_model(np.asarray(next_states), np.asarray(probs, dtype=float),
                           np.asarray(rewards, dtype=float), np.asarray(known, dtype=bool),
                           np.asarray(tried, dtype=bool), np.asarray(support, dtype=bool),
                           gamma, r_max)
    _, q, _ = value_iteration(model, tol=tol)
    return plan_policy(q, pi_hat, guided, guide_rtol)
