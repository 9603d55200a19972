"""Planning on a known MDP: value iteration and exact policy evaluation.

Both work on the model's successor lists (``next_states``/``probs [S, A, K]``) as sparse matrices,
so time and memory grow with S x A x K, never with S x S.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from imitation_ros.domain.mdp import FlagWorldMDP, transition_operator


@dataclass(frozen=True)
class TabularMDP:
    """An MDP in the layout of :class:`FlagWorldMDP` (successor lists), so the functions here
    work on it: a learned or planning model."""

    next_states: np.ndarray     # int [S, A, K]
    probs: np.ndarray           # float [S, A, K]
    rewards: np.ndarray         # float [S, A]
    gamma: float

    @property
    def n_states(self) -> int:
        return self.rewards.shape[0]

    @property
    def n_actions(self) -> int:
        return self.rewards.shape[1]

    # the same sparse P_pi as the true MDP's (it only reads next_states and probs)
    policy_matrix = FlagWorldMDP.policy_matrix


def q_values(mdp: FlagWorldMDP, values: np.ndarray,
             operator: sparse.csr_matrix | None = None) -> np.ndarray:
    """Q[s, a] = R(s, a) + gamma * sum_s' tau(s'|s,a) V(s'); ``operator`` is the
    :func:`~imitation_ros.domain.mdp.transition_operator` of ``mdp`` (built here if not given).
    """
    if operator is None:
        operator = transition_operator(mdp.next_states, mdp.probs)
    q = (operator @ values).reshape(mdp.rewards.shape)
    # in place: value iteration calls this thousands of times on arrays of S x A
    q *= mdp.gamma
    q += mdp.rewards
    return q


def _row_max(q: np.ndarray) -> np.ndarray:
    # a column at a time: numpy's max along a short last axis is several times slower
    best = q[:, 0].copy()
    for a in range(1, q.shape[1]):
        np.maximum(best, q[:, a], out=best)
    return best


def value_iteration(mdp: FlagWorldMDP, tol: float = 1e-10, max_iter: int = 100_000):
    """Optimal values and a deterministic optimal policy.

    Stops when the sup-norm change is below ``tol * (1 - gamma) / gamma`` (so the values are
    within ``tol`` of optimal). Ties are broken towards the lowest action index.
    ``mdp`` may be any object with ``rewards [S, A]``, ``next_states``/``probs [S, A, K]``,
    ``gamma`` and ``n_states`` (a learned model, too). An iteration costs O(S x A x K); the
    number of iterations grows with log(tol) / log(gamma), not with S.
    Returns ``(V, Q, policy)`` with ``policy`` an int array of actions.
    """
    if tol <= 0:
        raise ValueError("tol must be positive")
    operator = transition_operator(mdp.next_states, mdp.probs)
    values = np.zeros(mdp.n_states)
    threshold = tol * (1 - mdp.gamma) / max(mdp.gamma, 1e-12)
    for _ in range(max_iter):
        new_values = _row_max(q_values(mdp, values, operator))
        delta = np.max(np.abs(new_values - values))
        values = new_values
        if delta < threshold:
            break
    else:
        raise RuntimeError(f"value iteration did not converge in {max_iter} iterations")
    q = q_values(mdp, values, operator)
    return values, q, np.argmax(q, axis=1)


def deterministic_policy(actions: np.ndarray, n_actions: int) -> np.ndarray:
    """The [S, A] one-hot matrix of a deterministic policy."""
    policy = np.zeros((len(actions), n_actions))
    policy[np.arange(len(actions)), actions] = 1.0
    return policy


def evaluate_policy(mdp: FlagWorldMDP, policy: np.ndarray) -> np.ndarray:
    """Exact V^pi for a stochastic policy pi[s, a]: solves (I - gamma P_pi) V = r_pi by sparse LU
    (SuperLU, through scipy's ``spsolve``), to machine precision."""
    policy = np.asarray(policy, dtype=float)
    if policy.shape != (mdp.n_states, mdp.n_actions):
        raise ValueError(f"policy must be [{mdp.n_states}, {mdp.n_actions}], got {policy.shape}")
    if np.any(policy < -1e-12) or not np.allclose(policy.sum(axis=1), 1.0, atol=1e-9):
        raise ValueError("policy rows must be probability distributions")
    reward = np.sum(policy * mdp.rewards, axis=1)
    system = sparse.identity(mdp.n_states, format="csc") - mdp.gamma * mdp.policy_matrix(policy)
    return np.asarray(spsolve(system.tocsc(), reward))
