"""A learned tabular model: transition counts with a Dirichlet posterior, and observed rewards.

The model keeps, for every (s, a), the successors seen so far and their counts in padded arrays
``successors [S, A, K]`` / ``counts [S, A, K]`` (K grows as needed). A :class:`TabularModel` built
from them has the layout of the true MDP, so planning on it uses the core's planning functions.

The Dirichlet prior puts ``prior_count`` pseudo-counts on every one of the S possible successors,
the same kind of flat prior as the EM learner's ``tau_prior``. When sampling, the prior mass of
the successors not yet seen is drawn as one Gamma(prior_count * n_unseen) weight, and that
outcome leaves the agent where it is (so an untried pair is a self-loop paying a reward drawn
from the reward prior). Sending it to a uniformly drawn state instead, the literal reading of
the flat prior, makes every untried pair a "wormhole" to the best state of the sample: on
FlagWorld posterior sampling then believes in a start value of 20 to 40 (the truth is 7.8) and
never stops exploring in 40,000 steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imitation_ros.control.planning import (
    TabularMDP,
    deterministic_policy,
    evaluate_policy,
    q_values,
)

#: Policy iteration stops after this many improvements even if ties keep it moving.
MAX_IMPROVEMENTS = 100


@dataclass(frozen=True)
class TabularModel(TabularMDP):
    """A learned model in the core's tabular layout, solved by policy iteration."""

    def solve(self, initial_actions: np.ndarray | None = None):
        """(V, Q) of an optimal policy by policy iteration from ``initial_actions``.

        Learners replan after small changes of their model, so the previous greedy policy is
        nearly optimal: a few exact evaluations (the core's :func:`evaluate_policy`, a sparse
        solve) beat the thousands of sweeps value iteration needs at gamma = 0.99.
        """
        actions = np.zeros(self.n_states, dtype=np.int64) if initial_actions is None else \
            np.asarray(initial_actions, dtype=np.int64)
        rows = np.arange(self.n_states)
        for _ in range(MAX_IMPROVEMENTS):
            values = evaluate_policy(self, deterministic_policy(actions, self.n_actions))
            q = q_values(self, values)
            best = np.argmax(q, axis=1)
            # switch only on a real improvement, so ties cannot make the policy cycle
            better = q[rows, best] > q[rows, actions] + 1e-9 * (1 + np.abs(values))
            if not better.any():
                break
            actions = np.where(better, best, actions)
        return values, q


class DirichletModel:
    """Counts of own transitions (s, a, s') and rewards, with a flat Dirichlet prior over s'."""

    def __init__(self, n_states: int, n_actions: int, prior_count: float = 1e-3):
        if prior_count <= 0:
            raise ValueError("prior_count must be positive")
        self.n_states, self.n_actions, self.prior_count = n_states, n_actions, prior_count
        self.visits = np.zeros((n_states, n_actions))
        self.reward_sum = np.zeros((n_states, n_actions))
        self.n_successors = np.zeros((n_states, n_actions), dtype=np.int64)
        self.successors = np.zeros((n_states, n_actions, 4), dtype=np.int64)
        self.counts = np.zeros((n_states, n_actions, 4))
        #: predecessors[s'] = {(s, a)} seen leading to s' (prioritized sweeping walks them)
        self.predecessors: list[set] = [set() for _ in range(n_states)]

    def add(self, state: int, action: int, reward: float, next_state: int) -> None:
        k = self.n_successors[state, action]
        seen = np.flatnonzero(self.successors[state, action, :k] == next_state)
        if len(seen):
            self.counts[state, action, seen[0]] += 1
        else:
            if k == self.successors.shape[2]:
                self._grow()
            self.successors[state, action, k] = next_state
            self.counts[state, action, k] = 1
            self.n_successors[state, action] = k + 1
            self.predecessors[next_state].add((state, action))
        self.visits[state, action] += 1
        self.reward_sum[state, action] += reward

    def _grow(self):
        pad = self.successors.shape[2]
        self.successors = np.concatenate([self.successors, np.zeros_like(self.successors)], 2)
        self.counts = np.concatenate([self.counts, np.zeros((*self.counts.shape[:2], pad))], 2)

    # -- point estimates ---------------------------------------------------------------------
    def mean_reward(self) -> np.ndarray:
        """The observed mean reward of each pair (0 where never tried)."""
        return np.divide(self.reward_sum, self.visits, out=np.zeros_like(self.reward_sum),
                         where=self.visits > 0)

    def transition_probs(self) -> np.ndarray:
        """[S, A, K] maximum-likelihood probabilities of the listed successors (0 if untried)."""
        visits = np.maximum(self.visits, 1)[:, :, None]
        return self.counts / visits

    def probability(self, state: int, action: int, next_state: int) -> float:
        """The maximum-likelihood tau(next_state | state, action) (0 if never seen)."""
        k = self.n_successors[state, action]
        hit = np.flatnonzero(self.successors[state, action, :k] == next_state)
        return float(self.counts[state, action, hit[0]] / self.visits[state, action]) \
            if len(hit) else 0.0

    def posterior_mean(self) -> np.ndarray:
        """Dense [S, A, S] posterior-mean tau (small models and tests only)."""
        dense = np.full((self.n_states, self.n_actions, self.n_states), self.prior_count)
        s, a, k = np.nonzero(self.counts)
        np.add.at(dense, (s, a, self.successors[s, a, k]), self.counts[s, a, k])
        return dense / dense.sum(axis=2, keepdims=True)

    def optimistic_model(self, gamma: float, known: np.ndarray, r_max: float) -> TabularModel:
        """Empirical model where ``known``; elsewhere a self-loop paying ``r_max``, whose value is
        r_max / (1 - gamma), the most any policy can earn (R-max's fictitious state)."""
        next_states, probs = self.successors.copy(), self.transition_probs()
        rewards = self.mean_reward()
        unknown = ~known
        next_states[unknown] = 0
        next_states[unknown, 0] = np.nonzero(unknown)[0]
        probs[unknown] = 0.0
        probs[unknown, 0] = 1.0
        rewards[unknown] = r_max
        return TabularModel(next_states, probs, rewards, gamma)

    # -- posterior samples -------------------------------------------------------------------
    def sample(self, rng: np.random.Generator, gamma: float, reward_prior_sd: float = 1.0,
               reward_noise_sd: float = 0.0) -> TabularModel:
        """One model from the posterior: tau from the Dirichlet (see the module docstring) and
        each mean reward from its normal posterior, prior N(0, reward_prior_sd^2) and
        observation noise ``reward_noise_sd``; with noise 0 (deterministic rewards, as in
        FlagWorld) a tried pair's reward is the one observed and only untried ones are drawn."""
        S, A, K = self.counts.shape
        listed = np.arange(K)[None, None, :] < self.n_successors[:, :, None]
        weights = np.where(listed, rng.gamma(np.where(listed, self.counts + self.prior_count,
                                                      1.0)), 0.0)
        unseen = self.prior_count * (S - self.n_successors)
        lump = rng.gamma(unseen)
        total = weights.sum(axis=2) + lump
        # a tiny Gamma shape can underflow to 0: an untried pair is then a plain self-loop
        empty = total <= 0
        lump[empty], total[empty] = 1.0, 1.0
        stay = np.broadcast_to(np.arange(S)[:, None, None], (S, A, 1))
        next_states = np.concatenate([self.successors, stay], axis=2)
        probs = np.concatenate([weights, lump[:, :, None]], axis=2) / total[:, :, None]
        noise = rng.standard_normal((S, A))
        if reward_noise_sd == 0:
            rewards = np.where(self.visits > 0, self.mean_reward(), reward_prior_sd * noise)
        else:
            shrink = (reward_noise_sd / reward_prior_sd) ** 2
            rewards = (self.reward_sum + reward_noise_sd * np.sqrt(self.visits + shrink) * noise) \
                / (self.visits + shrink)
        return TabularModel(next_states, probs, rewards, gamma)
