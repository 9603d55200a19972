"""The imitation learner: sufficient statistics fed one message at a time, refit by EM.

One class serves the batch experiments, the ROS ``em_learner`` node and offline refits from bags.
Each stream message carries a step counter and an episode-start mark; a transition is formed only
between consecutive steps of one episode, never across a gap.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.statistics import TransitionCounts


class StreamTracker:
    """Joins consecutive messages of one stream into transitions and notices gaps.

    ``episode_start`` begins a new chain whatever the step counter says (a restarted publisher
    counts from 0 again); otherwise the step must grow: a jump is a gap (no transition), a repeat
    or a step backwards is rejected.
    """

    def __init__(self):
        self.last_step: int | None = None
        self.last_payload = None
        self.gaps = 0
        self.lost_steps = 0
        self.episodes = 0

    def check(self, step: int, episode_start: bool) -> str | None:
        """The reason this message must be rejected, or None."""
        if step < 0:
            return "negative_step"
        if episode_start or self.last_step is None:
            return None
        if step == self.last_step:
            return "repeated_step"
        if step < self.last_step:
            return "backwards_step"
        return None

    def joins(self, step: int, episode_start: bool) -> bool:
        """Whether this message follows the previous one (so the two form a transition)."""
        return not episode_start and self.last_step is not None and step == self.last_step + 1

    def push(self, step: int, episode_start: bool, payload):
        """Record an accepted message; return the previous payload if it forms a transition."""
        previous = None
        if episode_start or self.last_step is None:
            self.episodes += 1
        elif self.joins(step, episode_start):
            previous = self.last_payload
        else:
            self.gaps += 1
            self.lost_steps += step - self.last_step - 1
        self.last_step, self.last_payload = step, payload
        return previous


@dataclass(frozen=True)
class FitReport:
    iterations: int
    converged: bool
    log_likelihood: float
    objective: float
    seconds: float
    n_mentor: int
    n_observer: int


class ImitationLearner:
    """Accumulates mentor and observer streams and estimates (tau, pi^m) on demand.

    ``em_options`` go to :class:`ImitationEM` (n_iter, tol, tau_prior, pi_prior, init). Every
    refit starts from a fresh initialisation drawn from ``rng``: warm starts lock in wrong actions,
    since EM cannot revive a probability that has collapsed to near zero.
    """

    def __init__(self, n_states: int, n_actions: int, factoring: LocationFactoring | None = None,
                 rng: np.random.Generator | None = None, **em_options):
        self.n_states, self.n_actions, self.factoring = n_states, n_actions, factoring
        self.rng = rng if rng is not None else np.random.default_rng()
        self.em_options = em_options
        self.stats = TransitionCounts(n_states, n_actions)
        self.mentor_stream, self.observer_stream = StreamTracker(), StreamTracker()
        self.rejected: collections.Counter[str] = collections.Counter()
        # the estimate before any data (uniform); bad EM options fail here, not at the first refit
        self.model: ImitationEM = self._estimator(random_state=None).fit(self.stats)
        self.fits = 0

    def _estimator(self, random_state) -> ImitationEM:
        return ImitationEM(self.n_states, self.n_actions, factoring=self.factoring,
                           random_state=random_state, **self.em_options)

    # -- evidence ------------------------------------------------------------------------------
    def observe_mentor(self, step: int, state: int, episode_start: bool = False) -> str | None:
        """Feed one mentor state; returns None if accepted, else the reason it was rejected."""
        previous = self._admit("mentor", self.mentor_stream, step, state, episode_start)
        if isinstance(previous, int):
            self.stats.add_mentor(previous, state)
        return previous if isinstance(previous, str) else None

    def observe_observer(self, step: int, state: int, action: int,
                         episode_start: bool = False) -> str | None:
        """Feed one observer step: the state reached and the action, taken at the previous step,
        that led to it (ignored on an episode start, where it is -1 by convention)."""
        previous = self._admit("observer", self.observer_stream, step, state, episode_start,
                               action)
        if isinstance(previous, int):
            self.stats.add_observer(previous, action, state)
        return previous if isinstance(previous, str) else None

    def invalid(self, step: int, state: int, action: int | None = None,
                episode_start: bool = False) -> str | None:
        """What is wrong with a message by itself, whatever came before it (the reason), or None.
        A receiver that holds messages back checks this first, so a bad one is never held."""
        if action is not None and not episode_start and not 0 <= action < self.n_actions:
            return "action_out_of_range"
        if not 0 <= state < self.n_states:
            return "state_out_of_range"
        return "negative_step" if step < 0 else None

    def _admit(self, who: str, stream: StreamTracker, step: int, state: int,
               episode_start: bool, action: int | None = None):
        """Check and record one message: the rejection reason (str), or the previous state (int)
        when the message completes a transition, or None."""
        reason = self.invalid(step, state, action, episode_start) or \
            stream.check(step, episode_start)
        if reason is None and stream.joins(step, episode_start) and \
                not self._possible(stream.last_payload, state):
            reason = "impossible_transition"
        if reason is not None:
            self.rejected[f"{who}_{reason}"] += 1
            return reason
        return stream.push(step, episode_start, int(state))

    def _possible(self, state: int, next_state: int) -> bool:
        if self.factoring is None:
            return True
        loc = self.factoring.location_of_state[next_state]
        return bool(self.factoring.successor[state, loc] == next_state)

    # -- estimation ----------------------------------------------------------------------------
    def fit(self) -> FitReport:
        """Refit (tau, pi^m) on everything so far, from a fresh seeded initialisation."""
        seed = int(self.rng.integers(2 ** 63 - 1))
        self.model = self._estimator(random_state=seed).fit(self.stats)
        self.fits += 1
        m = self.model
        return FitReport(m.n_iter_, m.converged_, m.log_likelihood_, m.objective_,
                         m.fit_seconds_, self.stats.n_mentor, self.stats.n_observer)

    @property
    def pi_hat(self) -> np.ndarray:
        return self.model.pi_
