"""The observer's exploration: epsilon-greedy around the learned mentor policy (paper 3.1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imitation_ros import settings


@dataclass(frozen=True)
class EpsilonSchedule:
    """epsilon(t) = max(end, start * 0.5 ** (t / half_life)) after t observer steps.

    Starting from pure exploration (epsilon = 1) matters: an observer that starts greedy around a
    random estimate gets trapped near the start and learns almost nothing.
    """

    start: float = settings.default("epsilon_start")
    end: float = settings.default("epsilon_end")
    half_life: float = settings.default("epsilon_half_life")

    def __post_init__(self):
        for name in ("start", "end", "half_life"):
            settings.get(f"epsilon_{name}").check(getattr(self, name))

    def __call__(self, t: int) -> float:
        return max(self.end, self.start * 0.5 ** (t / self.half_life))


def greedy_sets(pi_hat: np.ndarray, atol: float = 1e-12) -> np.ndarray:
    """bool [S, A]: the actions of maximal estimated mentor probability in each state."""
    return pi_hat >= pi_hat.max(axis=1, keepdims=True) - atol


def epsilon_greedy_policy(greedy: np.ndarray, epsilon: float) -> np.ndarray:
    """The observer's stochastic policy [S, A]: uniform w.p. epsilon, else a uniformly chosen
    action of the greedy set (exactly the distribution :class:`ObserverPolicy` draws from)."""
    n_actions = greedy.shape[1]
    return epsilon / n_actions + (1 - epsilon) * greedy / greedy.sum(axis=1, keepdims=True)


class ObserverPolicy:
    """Epsilon-greedy around the latest estimate of pi^m, drawing from its own random stream."""

    def __init__(self, n_states: int, n_actions: int, schedule: EpsilonSchedule,
                 rng: np.random.Generator):
        self.n_actions, self.schedule, self.rng = n_actions, schedule, rng
        self.set_estimate(np.full((n_states, n_actions), 1.0 / n_actions), steps_taken=0)

    def set_estimate(self, pi_hat: np.ndarray, steps_taken: int) -> None:
        """Act around a new estimate of pi^m, with epsilon for ``steps_taken`` observer steps."""
        self.epsilon = self.schedule(steps_taken)
        self._greedy = greedy_sets(np.asarray(pi_hat, dtype=float))
        self._choices = [np.flatnonzero(row) for row in self._greedy]

    def act(self, state: int) -> int:
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        choices = self._choices[state]
        return int(choices[0] if len(choices) == 1 else choices[self.rng.integers(len(choices))])

    def policy_matrix(self) -> np.ndarray:
        """The [S, A] distribution of the actions :meth:`act` draws."""
        return epsilon_greedy_policy(self._greedy, self.epsilon)
