"""Planning on a known MDP: value iteration and exact policy evaluation.

Both work on the model's successor lists (``next_states``/``probs [S, A, K]``) as sparse matrices,
so time and memory grow with S x A x K, never with S x S.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import SuperLU, splu, spsolve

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


def _checked_policy(mdp, policy) -> np.ndarray:
    policy = np.asarray(policy, dtype=float)
    if policy.shape != (mdp.n_states, mdp.n_actions):
        raise ValueError(f"policy must be [{mdp.n_states}, {mdp.n_actions}], got {policy.shape}")
    if np.any(policy < -1e-12) or not np.allclose(policy.sum(axis=1), 1.0, atol=1e-9):
        raise ValueError("policy rows must be probability distributions")
    return policy


#: SuperLU's column ordering for one block: a block is a grid of cells, structurally nearly
#: symmetric, where minimum degree on A^T + A fills in less than the default COLAMD (41,554
#: against 64,087 non-zeros in L + U on a block of 1953 cells).
BLOCK_ORDERING = "MMD_AT_PLUS_A"


class _BrokenBlocks(Exception):
    """A transition leads to a block not solved yet (not into the restart state)."""


@dataclass(frozen=True)
class _BlockSystem:
    """One block's part of the system, for the policy rows it was built from."""

    policy: np.ndarray              # [n, A]: the block's policy rows
    lu: SuperLU                     # of I - gamma P_pi within the block (restart column left out)
    coupling: sparse.csr_matrix     # [n, S]: gamma P_pi into the blocks solved before it
    rhs: np.ndarray                 # [n, 2]: r_pi and gamma P_pi(restart | s)


class PolicyEvaluator:
    """Exact V^pi of one policy after another on one MDP, solved by blocks of states.

    On a :class:`~imitation_ros.domain.mdp.FlagWorldMDP` (or with ``blocks`` given as (block
    [S], restart)) every transition leads to a block at least as high, but those into the
    restart state. With the restart's value x as an unknown, V = a + x b where
    (I - gamma P') a = r_pi and (I - gamma P') b = gamma P_pi[:, restart], P' being P_pi without
    the restart's column; that system is block triangular, so the blocks are solved from the
    highest down, each by a sparse LU of its own states only, and x = a[r] / (1 - b[r]). The LU
    of the whole system fills in faster than S grows (the blocks of one map are coupled into
    one); the LUs of the blocks do not fill in between blocks.

    A block whose policy rows are bit for bit those of a policy of the last call keeps its LU
    and coupling. From fit to fit, pi-hat changes only in the states the mentor was seen in (the
    others stay at the prior, uniform, and so do the observer's and the greedy policy there), so
    an evaluation after the first factorizes only the blocks of those states and solves the
    others with their stored LUs: memory for the LUs of every block (about 12 bytes a non-zero
    of L + U, some 20 non-zeros a state on the maps of 2000 cells) buys the time. Policies
    evaluated together (:meth:`evaluate_many`) share the solve of every block where their rows
    agree. The values depend only on the policies of the call, not on what was kept.

    Every solve is direct (SuperLU), to machine precision like one ``spsolve`` of the whole
    system; 1 - b[r] >= 1 - gamma, so forming V loses at most a factor 1 / (1 - gamma) of it.
    Without block structure (a model of the same layout) or when a policy's transitions break
    it, the whole system is solved at once by ``spsolve``.
    """

    def __init__(self, mdp: FlagWorldMDP, blocks: tuple[np.ndarray, int] | None = None):
        self.mdp = mdp
        if blocks is None and isinstance(mdp, FlagWorldMDP):
            blocks = mdp.flag_blocks()
        self._order = None
        if blocks is not None:
            block, restart = np.asarray(blocks[0], dtype=np.int64), int(blocks[1])
            if block.shape != (mdp.n_states,):
                raise ValueError(f"blocks must label {mdp.n_states} states")
            # the states block after block, the highest block first: a block's rows and values
            # are one slice, and every column it couples into lies before it
            self._order = np.argsort(-block, kind="stable")
            self._position = np.empty(mdp.n_states, dtype=np.int64)
            self._position[self._order] = np.arange(mdp.n_states)
            self._block = block[self._order]
            cuts = np.flatnonzero(np.diff(self._block)) + 1
            self._bounds = list(zip(np.concatenate([[0], cuts]).tolist(),
                                    np.concatenate([cuts, [mdp.n_states]]).tolist()))
            self._restart = int(self._position[restart])
            #: per block, the systems of the last call's policies
            self._systems: list[list[_BlockSystem]] = [[] for _ in self._bounds]

    def evaluate(self, policy: np.ndarray) -> np.ndarray:
        """V^pi [S] of a stochastic policy pi[s, a]."""
        return self.evaluate_many([policy])[0]

    def evaluate_many(self, policies: list[np.ndarray]) -> list[np.ndarray]:
        """V^pi [S] of each stochastic policy pi[s, a] of ``policies``."""
        policies = [_checked_policy(self.mdp, policy) for policy in policies]
        if self._order is not None:
            try:
                return self._by_blocks(policies)
            except _BrokenBlocks:
                pass
        return [_solve_whole(self.mdp, policy) for policy in policies]

    def _by_blocks(self, policies: list[np.ndarray]) -> list[np.ndarray]:
        ordered = [policy[self._order] for policy in policies]
        both = np.zeros((self.mdp.n_states, 2 * len(policies)))   # a and b of each policy
        for i, (lo, hi) in enumerate(self._bounds):
            kept, self._systems[i] = self._systems[i], []
            for system, members in self._group(kept, [policy[lo:hi] for policy in ordered],
                                               lo, hi):
                self._systems[i].append(system)
                columns = np.concatenate([[2 * m, 2 * m + 1] for m in members])
                # (the product of every column: a column selection of ``both`` would copy S rows)
                rhs = np.tile(system.rhs, len(members)) + (system.coupling @ both)[:, columns]
                both[lo:hi, columns] = system.lu.solve(rhs)
        values = []
        for m in range(len(policies)):
            a, b = both[:, 2 * m], both[:, 2 * m + 1]
            ordered_values = a + a[self._restart] / (1.0 - b[self._restart]) * b
            values.append(ordered_values[self._position])
        return values

    def _group(self, kept: list[_BlockSystem], rows: list[np.ndarray], lo: int, hi: int):
        """[(system, the policies whose rows it is)] of one block, from ``kept`` or built."""
        groups: list[tuple[_BlockSystem, list[int]]] = []
        for m, policy_rows in enumerate(rows):
            for system, members in groups:
                if np.array_equal(system.policy, policy_rows):
                    members.append(m)
                    break
            else:
                system = next((known for known in kept
                               if np.array_equal(known.policy, policy_rows)), None)
                groups.append((system or self._block_system(lo, hi, policy_rows), [m]))
        return groups

    def _block_system(self, lo: int, hi: int, rows: np.ndarray) -> _BlockSystem:
        mdp, n, states = self.mdp, hi - lo, self._order[lo:hi]
        weights = (mdp.probs[states] * rows[:, :, None]).ravel()
        targets = self._position[mdp.next_states[states].ravel()]
        sources = np.repeat(np.arange(n), weights.size // n)
        keep = weights != 0
        weights, targets, sources = weights[keep], targets[keep], sources[keep]
        to_restart = targets == self._restart
        inside = (targets >= lo) & (targets < hi) & ~to_restart
        before = (targets < lo) & ~to_restart
        if not np.all(inside | before | to_restart):
            raise _BrokenBlocks
        within = sparse.csc_matrix((weights[inside], (sources[inside], targets[inside] - lo)),
                                   shape=(n, n))
        # I - gamma P is diagonally dominant by rows: LU without pivoting is stable (growth
        # factor at most 2), and keeping the diagonal keeps the fill-reducing ordering
        lu = splu((sparse.identity(n, format="csc") - mdp.gamma * within).tocsc(),
                  permc_spec=BLOCK_ORDERING, diag_pivot_thresh=0.0)
        coupling = sparse.csr_matrix((mdp.gamma * weights[before],
                                      (sources[before], targets[before])),
                                     shape=(n, mdp.n_states))
        rhs = np.stack([np.sum(rows * mdp.rewards[states], axis=1),
                        mdp.gamma * np.bincount(sources[to_restart], weights[to_restart],
                                                minlength=n)], axis=1)
        return _BlockSystem(rows, lu, coupling, rhs)


def _solve_whole(mdp, policy: np.ndarray) -> np.ndarray:
    reward = np.sum(policy * mdp.rewards, axis=1)
    system = sparse.identity(mdp.n_states, format="csc") - mdp.gamma * mdp.policy_matrix(policy)
    return np.asarray(spsolve(system.tocsc(), reward))


def evaluate_policy(mdp: FlagWorldMDP, policy: np.ndarray) -> np.ndarray:
    """Exact V^pi for a stochastic policy pi[s, a]: solves (I - gamma P_pi) V = r_pi, to machine
    precision, by blocks on a FlagWorldMDP (:class:`PolicyEvaluator`: keep one to evaluate
    policy after policy on one MDP), else by one sparse LU (SuperLU through ``spsolve``)."""
    return PolicyEvaluator(mdp).evaluate(policy)
