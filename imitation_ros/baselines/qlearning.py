"""Model-free Q-learning with the classic exploration rules of Dearden, Friedman & Russell (1998).

All four learn a table Q[s, a] by Watkins' update with a constant learning rate ``alpha``,

    Q(s, a) <- Q(s, a) + alpha * (r + gamma * max_a' Q(s', a') - Q(s, a)),

and differ only in how they pick actions: uniformly at random [uniform], epsilon-greedy
("semi-uniform") with a decaying epsilon [epsilon_greedy], Boltzmann (softmax) [boltzmann], or
greedily in an upper confidence bound (interval estimation, IEQL+) [ieql_plus].
"""

from __future__ import annotations

import numpy as np
from scipy import special

from imitation_ros.baselines.agent import Agent
from imitation_ros.control.exploration import EpsilonSchedule


class QLearning(Agent):
    """Tabular Q-learning; subclasses choose the exploration rule in :meth:`act`."""

    def __init__(self, n_states, n_actions, gamma, rng, alpha: float = 0.1,
                 q_init: float = 0.0):
        super().__init__(n_states, n_actions, gamma, rng)
        if not 0 < alpha <= 1:
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        self.alpha, self.q_init = alpha, q_init
        self.q = np.full((n_states, n_actions), float(q_init))

    @property
    def hyperparameters(self) -> dict:
        return {"alpha": self.alpha, "q_init": self.q_init}

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        target = reward + self.gamma * self.q[next_state].max()
        self.q[state, action] += self.alpha * (target - self.q[state, action])

    def greedy_actions(self) -> np.ndarray:
        return np.argmax(self.q, axis=1)


class UniformQLearning(QLearning):
    """[uniform] Every action uniformly at random; Q is learned off-policy (the floor)."""

    method_id = "uniform"

    def act(self, state):
        return self.random_action()


class EpsilonGreedyQLearning(QLearning):
    """[epsilon_greedy] A random action with probability epsilon(t), else a greedy one.

    epsilon(t) decays as the observer's does in the paper (:class:`EpsilonSchedule`), over this
    agent's own steps.
    """

    method_id = "epsilon_greedy"

    def __init__(self, n_states, n_actions, gamma, rng, alpha: float = 0.1,
                 epsilon: EpsilonSchedule = EpsilonSchedule(1.0, 0.05, 2000.0), **kwargs):
        super().__init__(n_states, n_actions, gamma, rng, alpha=alpha, **kwargs)
        self.epsilon = epsilon

    @property
    def hyperparameters(self) -> dict:
        s = self.epsilon
        return {**super().hyperparameters, "epsilon_start": s.start, "epsilon_end": s.end,
                "epsilon_half_life": s.half_life}

    def act(self, state):
        if self.rng.random() < self.epsilon(self.steps):
            return self.random_action()
        return self.argmax(self.q[state])


class BoltzmannQLearning(QLearning):
    """[boltzmann] P(a | s) proportional to exp(Q(s, a) / temperature)."""

    method_id = "boltzmann"

    def __init__(self, n_states, n_actions, gamma, rng, alpha: float = 0.1,
                 temperature: float = 0.1, **kwargs):
        super().__init__(n_states, n_actions, gamma, rng, alpha=alpha, **kwargs)
        if temperature <= 0:
            raise ValueError("temperature must be positive")
        self.temperature = temperature

    @property
    def hyperparameters(self) -> dict:
        return {**super().hyperparameters, "temperature": self.temperature}

    def action_probabilities(self, state) -> np.ndarray:
        return special.softmax(self.q[state] / self.temperature)

    def act(self, state):
        p = self.action_probabilities(state)
        return int(np.searchsorted(np.cumsum(p), self.rng.random() * p.sum(), side="right")
                   .clip(max=self.n_actions - 1))


class IEQLPlus(QLearning):
    """[ieql_plus] Interval-estimation Q-learning with back-propagated bounds (Meuleau & Bourgine
    1999, as used by Dearden et al. 1998).

    For every (s, a) the agent tracks the mean and variance of its backed-up targets
    ``y = r + gamma * max_a' U(s', a')`` with the learning rate ``alpha`` (exponentially
    weighted, since the targets move as the bounds shrink) and acts greedily in the upper end of
    a Student-t confidence interval, ``U = mean + t_{n-1}(confidence) * sd / sqrt(n)`` after n
    tries. Pairs tried fewer than twice have the optimistic bound ``u_init``. Because the
    targets are built from the bounds themselves, the exploration bonus propagates back along
    paths (the "+" of IEQL+). The mean (the Q table) is what :meth:`greedy_actions` uses.
    """

    method_id = "ieql_plus"

    def __init__(self, n_states, n_actions, gamma, rng, alpha: float = 0.1,
                 confidence: float = 0.95, u_init: float = 10.0):
        super().__init__(n_states, n_actions, gamma, rng, alpha=alpha)
        if not 0.5 < confidence < 1:
            raise ValueError("confidence must be in (0.5, 1)")
        self.confidence, self.u_init = confidence, u_init
        self.count = np.zeros((n_states, n_actions))
        self.variance = np.zeros((n_states, n_actions))
        self.upper = np.full((n_states, n_actions), float(u_init))

    @property
    def hyperparameters(self) -> dict:
        return {"alpha": self.alpha, "confidence": self.confidence, "u_init": self.u_init}

    def act(self, state):
        return self.argmax(self.upper[state])

    def observe(self, state, action, reward, next_state):
        self.steps += 1
        target = reward + self.gamma * self.upper[next_state].max()
        n = self.count[state, action] + 1
        # the first target sets the mean; later ones move it (and the variance) at rate alpha
        rate = 1.0 if n == 1 else self.alpha
        delta = target - self.q[state, action]
        self.q[state, action] += rate * delta
        self.variance[state, action] = (1 - rate) * (self.variance[state, action]
                                                     + rate * delta * delta)
        self.count[state, action] = n
        if n >= 2:
            self.upper[state, action] = self.q[state, action] + special.stdtrit(
                n - 1, self.confidence) * np.sqrt(self.variance[state, action] / n)
