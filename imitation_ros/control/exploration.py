"""The observer's exploration: epsilon-greedy around the learned mentor policy (paper 3.1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imitation_ros import settings
from imitation_ros.messages import CompactPolicy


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
    """Epsilon-greedy around the latest estimate of pi^m, drawing from its own random stream.

    It needs only the greedy set of each state: an estimate comes as a
    :class:`~imitation_ros.messages.CompactPolicy` (or a dense [S, A] array, made compact), the
    greedy sets of its listed rows are computed at once and each state's choices when
    :meth:`act` first needs them, so a new estimate costs O(listed rows), not O(S)."""

    def __init__(self, n_states: int, n_actions: int, schedule: EpsilonSchedule,
                 rng: np.random.Generator):
        self.n_actions, self.schedule, self.rng = n_actions, schedule, rng
        self.set_estimate(CompactPolicy.uniform(n_states, n_actions), steps_taken=0)

    def set_estimate(self, pi_hat: np.ndarray | CompactPolicy, steps_taken: int) -> None:
        """Act around a new estimate of pi^m, with epsilon for ``steps_taken`` observer steps."""
        self.epsilon = self.schedule(steps_taken)
        estimate = CompactPolicy.of(pi_hat)
        self.n_states = estimate.n_states
        self._default_greedy = greedy_sets(estimate.default[None])[0]
        self._default_choices = np.flatnonzero(self._default_greedy)
        self._listed, self._listed_greedy = estimate.states, greedy_sets(estimate.rows)
        self._choices: dict[int, np.ndarray] = {}

    def _choices_at(self, state: int) -> np.ndarray:
        choices = self._choices.get(state)
        if choices is None:
            at = int(np.searchsorted(self._listed, state))
            listed = at < len(self._listed) and self._listed[at] == state
            choices = np.flatnonzero(self._listed_greedy[at]) if listed else \
                self._default_choices
            self._choices[state] = choices
        return choices

    def act(self, state: int) -> int:
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        choices = self._choices_at(state)
        return int(choices[0] if len(choices) == 1 else choices[self.rng.integers(len(choices))])

    def greedy(self) -> np.ndarray:
        """bool [S, A]: the greedy set of every state."""
        out = np.repeat(self._default_greedy[None], self.n_states, axis=0)
        out[self._listed] = self._listed_greedy
        return out

    def policy_matrix(self) -> np.ndarray:
        """The [S, A] distribution of the actions :meth:`act` draws."""
        return epsilon_greedy_policy(self.greedy(), self.epsilon)
