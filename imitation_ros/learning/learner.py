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
from imitation_ros.learning.em import EMState, ImitationEM
from imitation_ros.learning.statistics import TransitionCounts


@dataclass(frozen=True)
class Admission:
    """What became of one stream message: rejected for ``reason``, or accepted; an accepted
    message that follows the previous one completes a transition from the ``previous`` state."""

    reason: str | None = None
    previous: int | None = None

    @property
    def accepted(self) -> bool:
        return self.reason is None


@dataclass(frozen=True)
class StreamState:
    """A :class:`StreamTracker`'s state; ``last_step`` and ``last_payload`` are None before the
    first accepted message."""

    last_step: int | None
    last_payload: int | None
    gaps: int
    lost_steps: int
    episodes: int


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

    def to_state(self) -> StreamState:
        return StreamState(self.last_step, self.last_payload, self.gaps, self.lost_steps,
                           self.episodes)

    @classmethod
    def from_state(cls, state: StreamState, n_states: int, name: str) -> "StreamTracker":
        """A tracker in ``state``, whose payloads are states below ``n_states``; a ValueError
        naming the stream (``name``) if it is not a state a tracker can be in."""
        started = state.last_step is not None
        if started != (state.last_payload is not None):
            raise ValueError(f"{name} stream state is inconsistent")
        if (started and (state.last_step < 0 or not 0 <= state.last_payload < n_states)) or \
                min(state.gaps, state.lost_steps, state.episodes) < 0:
            raise ValueError(f"{name} stream state is out of range")
        stream = cls()
        stream.last_step, stream.last_payload = state.last_step, state.last_payload
        stream.gaps, stream.lost_steps, stream.episodes = state.gaps, state.lost_steps, \
            state.episodes
        return stream


@dataclass(frozen=True)
class LearnerState:
    """Everything an :class:`ImitationLearner` knows, so that another one built with the same
    settings continues exactly where it was (:meth:`ImitationLearner.to_state`, ``load_state``).

    ``counts`` are :meth:`TransitionCounts.to_arrays`, ``rng`` the random stream's
    ``bit_generator.state``, ``model`` the current estimate.
    """

    settings: dict
    factoring: LocationFactoring | None
    counts: dict[str, np.ndarray]
    mentor_stream: StreamState
    observer_stream: StreamState
    rejected: dict[str, int]
    fits: int
    rng: dict
    model: EMState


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
    since EM cannot revive a probability that has collapsed to near zero. :meth:`to_state` and
    :meth:`load_state` hand everything it knows to another learner with the same settings.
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
    def observe_mentor(self, step: int, state: int, episode_start: bool = False) -> Admission:
        """Feed one mentor state; the admission says whether it was taken and whether it
        completed a transition."""
        admission = self._admit("mentor", self.mentor_stream, step, state, episode_start)
        if admission.previous is not None:
            self.stats.add_mentor(admission.previous, state)
        return admission

    def observe_observer(self, step: int, state: int, action: int,
                         episode_start: bool = False) -> Admission:
        """Feed one observer step: the state reached and the action, taken at the previous step,
        that led to it (ignored on an episode start, where it is -1 by convention); the admission
        as for :meth:`observe_mentor`."""
        admission = self._admit("observer", self.observer_stream, step, state, episode_start,
                                action)
        if admission.previous is not None:
            self.stats.add_observer(admission.previous, action, state)
        return admission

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
               episode_start: bool, action: int | None = None) -> Admission:
        """Check one message and record it in ``stream`` (accepted) or the counters (not)."""
        reason = self.invalid(step, state, action, episode_start) or \
            stream.check(step, episode_start)
        if reason is None and stream.joins(step, episode_start) and \
                not self._possible(stream.last_payload, state):
            reason = "impossible_transition"
        if reason is not None:
            self.rejected[f"{who}_{reason}"] += 1
            return Admission(reason=reason)
        return Admission(previous=stream.push(step, episode_start, int(state)))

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

    # -- state ---------------------------------------------------------------------------------
    @property
    def settings(self) -> dict:
        """What the learner was built with, as plain values: its sizes, whether it is factored
        and its EM options (``em.<name>``)."""
        return {"n_states": self.n_states, "n_actions": self.n_actions,
                "factored": self.factoring is not None,
                **{f"em.{name}": value for name, value in self.em_options.items()}}

    def to_state(self) -> LearnerState:
        """Everything the learner knows, as copies."""
        return LearnerState(self.settings, self.factoring, self.stats.to_arrays(),
                            self.mentor_stream.to_state(), self.observer_stream.to_state(),
                            dict(self.rejected), self.fits, self.rng.bit_generator.state,
                            self.model.to_state())

    def load_state(self, state: LearnerState) -> None:
        """Continue from ``state``, the :meth:`to_state` of a learner with the same settings.
        Everything is checked before anything changes: a ValueError or TypeError (saying what
        is wrong) leaves the learner as it was."""
        self._check_settings(state)
        stats = TransitionCounts.from_arrays(state.counts)
        if (stats.n_states, stats.n_actions) != (self.n_states, self.n_actions):
            raise ValueError("the counts are for another state or action space")
        streams = [StreamTracker.from_state(stream, self.n_states, who) for who, stream in
                   (("mentor", state.mentor_stream), ("observer", state.observer_stream))]
        kind = type(self.rng.bit_generator)
        saved_kind = state.rng.get("bit_generator") if isinstance(state.rng, dict) else None
        if saved_kind != kind.__name__:
            raise ValueError(f"random stream of type {saved_kind!r}, the learner uses "
                             f"{kind.__name__}")
        kind().state = state.rng   # raises on a malformed state, leaving our stream alone
        model = self._estimator(random_state=None).load_state(state.model)
        if not isinstance(state.rejected, dict) or not all(
                isinstance(k, str) and isinstance(v, int) and v >= 0
                for k, v in state.rejected.items()):
            raise ValueError("rejection counters must be non-negative integers")
        if not isinstance(state.fits, int) or state.fits < 0:
            raise ValueError("the fit count must be a non-negative integer")
        self.stats = stats
        self.mentor_stream, self.observer_stream = streams
        self.rng.bit_generator.state = state.rng
        self.model = model
        self.rejected.clear()
        self.rejected.update(state.rejected)
        self.fits = state.fits

    def _check_settings(self, state: LearnerState) -> None:
        current, saved = self.settings, state.settings
        if not isinstance(saved, dict):
            raise ValueError("the settings must be a mapping")
        differing = sorted(k for k in current.keys() | saved.keys()
                           if current.get(k) != saved.get(k))
        if differing:
            described = "; ".join(f"{k}: checkpoint {saved.get(k)!r}, learner "
                                  f"{current.get(k)!r}" for k in differing)
            raise ValueError(f"written for other settings ({described})")
        if self.factoring is not None:
            for name in ("location_of_state", "successor"):
                if state.factoring is None or not np.array_equal(
                        getattr(state.factoring, name), getattr(self.factoring, name)):
                    raise ValueError(f"written for another factoring ({name} differs)")
