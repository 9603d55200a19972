"""The imitation learner: sufficient statistics fed one message at a time, refit by EM.

One class serves the batch experiments, the ROS ``em_learner`` node and offline refits from bags.
Each stream message carries a step counter and an episode-start mark; a transition is formed only
between consecutive steps of one episode, never across a gap.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from imitation_ros import settings
from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.domain.sensor import Likelihood, Sensor
from imitation_ros.learning.em import DynamicsEstimate, EMState, ImitationEM
from imitation_ros.learning.observed import MentorObservations, ObservedImitationEM, SettledPast
from imitation_ros.learning.statistics import TransitionCounts
from imitation_ros.messages import NORMALISED_TOL


@dataclass(frozen=True)
class Admission:
    """What became of one stream message: rejected for ``reason``, or accepted; an accepted
    message that follows the previous one completes a transition from the ``previous`` state.
    ``resumed``: it confirmed a message held back before it (a restart, or a step the stream had
    jumped over), so the stream goes on from there."""

    reason: str | None = None
    previous: int | None = None
    resumed: bool = False

    @property
    def accepted(self) -> bool:
        return self.reason is None


@dataclass(frozen=True)
class Held:
    """A message rejected for going back that its stream's next message may still confirm:
    ``restart`` (an episode start) or a step inside the stream's last jump."""

    step: int
    payload: int
    restart: bool

    @property
    def reason(self) -> str:
        return "unconfirmed_restart" if self.restart else "backwards_step"


@dataclass(frozen=True)
class StreamState:
    """A :class:`StreamTracker`'s state; ``last_step`` and ``last_payload`` are None before the
    first accepted message, ``jumped_from`` while the chain has not jumped ahead since it began,
    ``held`` while no message waits for confirmation."""

    last_step: int | None
    last_payload: int | None
    gaps: int
    lost_steps: int
    episodes: int
    jumped_from: int | None = None
    held: Held | None = None


class StreamTracker:
    """Joins consecutive messages of one stream into transitions, notices gaps and trusts the
    step counter only within ``max_jump`` of the stream.

    The stream is a chain: its last accepted step and payload. A message moves it forward by
    one (a transition), by more (a gap, or an episode start ahead: no transition), or not at
    all: a repeat or a step back is rejected. A step more than ``max_jump`` ahead of the last
    step (of 0 before the first message) is never taken (:meth:`beyond_horizon`: the caller
    rejects it as ``step_jump``). There is no sender identity to go by (rclpy passes none), so a
    stream that really went back shows it by going on: an episode start at or behind the last
    step (a restarted publisher counting from 0 again), or a step inside the last jump (the steps
    a forged step ahead made the tracker skip), is rejected but held; if the stream's next message
    follows it, the stream resumes from it and the two form a transition. Anything else drops it.
    """

    def __init__(self, max_jump: int = settings.default("max_step_jump")):
        if max_jump < 1:
            raise ValueError(f"max_step_jump must be >= 1, got {max_jump}")
        self.max_jump = max_jump
        self.last_step: int | None = None
        self.last_payload = None
        self.jumped_from: int | None = None
        self.held: Held | None = None
        self.gaps = 0
        self.lost_steps = 0
        self.episodes = 0

    def beyond_horizon(self, step: int) -> bool:
        """Whether ``step`` is more than ``max_jump`` ahead of the stream."""
        return step - (self.last_step or 0) > self.max_jump

    def admit(self, step: int, episode_start: bool, payload: int,
              possible: Callable[[int, int], bool]) -> Admission:
        """Take one message that is valid by itself, not negative and within the horizon;
        ``possible(payload, next_payload)`` says whether a transition can happen at all."""
        held, self.held = self.held, None
        last = self.last_step
        if last is None or (episode_start and step > last):
            self.jumped_from = last if last is not None and step > last + 1 else None
            self.episodes += 1
            return self._move(step, payload)
        if step > last and not episode_start:
            if step > last + 1:
                self.gaps += 1
                self.lost_steps += step - last - 1
                self.jumped_from = last
                return self._move(step, payload)
            if not possible(self.last_payload, payload):
                return Admission("impossible_transition")
            return self._move(step, payload, previous=self.last_payload)
        if held is not None and not episode_start and step == held.step + 1 and \
                possible(held.payload, payload):
            if held.restart:
                self.episodes += 1
                self.jumped_from = None
            return self._move(step, payload, previous=held.payload, resumed=True)
        if episode_start or (step < last and self.jumped_from is not None and
                             step > self.jumped_from):
            self.held = Held(step, payload, restart=episode_start)
            return Admission(self.held.reason)
        return Admission("repeated_step" if step == last else "backwards_step")

    def _move(self, step: int, payload: int, previous: int | None = None,
              resumed: bool = False) -> Admission:
        self.last_step, self.last_payload = step, payload
        return Admission(previous=previous, resumed=resumed)

    def to_state(self) -> StreamState:
        return StreamState(self.last_step, self.last_payload, self.gaps, self.lost_steps,
                           self.episodes, self.jumped_from, self.held)

    @classmethod
    def from_state(cls, state: StreamState, n_states: int, name: str,
                   max_jump: int = settings.default("max_step_jump"),
                   n_transitions: int | None = None) -> "StreamTracker":
        """A tracker in ``state``, whose payloads are states below ``n_states``; a ValueError
        naming the stream (``name``) if it is not a state a tracker can be in. With
        ``n_transitions`` (the stream's transitions counted) the steps must also be reachable
        with jumps of at most ``max_jump``: each message the stream took moved it that far at
        most, and each of its messages formed a transition, a gap or an episode."""
        started = state.last_step is not None
        if started != (state.last_payload is not None):
            raise ValueError(f"{name} stream state is inconsistent")
        counters = (state.gaps, state.lost_steps, state.episodes)
        if not all(type(v) is int and v >= 0 for v in counters) or (started and (
                state.last_step < 0 or not 0 <= state.last_payload < n_states)):
            raise ValueError(f"{name} stream state is out of range")
        held, jumped_from = state.held, state.jumped_from
        if (jumped_from is not None and not (started and 0 <= jumped_from < state.last_step)) \
                or (held is not None and not (started and 0 <= held.step <= state.last_step and
                                             0 <= held.payload < n_states)):
            raise ValueError(f"{name} stream state is out of range")
        if n_transitions is not None and (
                (state.last_step or 0) > max_jump * (n_transitions + state.gaps + state.episodes)
                or state.lost_steps > (max_jump - 1) * state.gaps):
            raise ValueError(f"{name} stream state: steps beyond the horizon "
                             f"(max_step_jump {max_jump})")
        stream = cls(max_jump)
        stream.last_step, stream.last_payload = state.last_step, state.last_payload
        stream.gaps, stream.lost_steps, stream.episodes = counters
        stream.jumped_from, stream.held = jumped_from, held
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
    #: a learner with a sensor: the mentor's observations (its mentor stream is then unused)
    observations: MentorObservations | None = None
    #: a windowed learner after a fit: the past its last fit settled (with that fit's estimate,
    #: ``model``'s), which the next fit takes
    settled: SettledPast | None = None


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

    ``em_options`` go to :class:`ImitationEM` (n_iter, tol, tau_prior, pi_prior, init,
    warm_start). Every refit starts from a fresh initialisation drawn from ``rng`` (a warm start
    alone would lock in wrong actions, since EM cannot revive a probability that has collapsed to
    near zero); with ``warm_start`` it also starts from the previous fit's estimate, the fit
    started just before it, and keeps the better one. ``max_step_jump`` is
    how far ahead of a stream a step counter is believed (:class:`StreamTracker`).
    :meth:`to_state` and :meth:`load_state` hand everything it knows to another learner with the
    same settings.
    """

    def __init__(self, n_states: int, n_actions: int, factoring: LocationFactoring | None = None,
                 rng: np.random.Generator | None = None,
                 max_step_jump: int = settings.default("max_step_jump"),
                 sensor: Sensor | None = None, window: int | None = None, **em_options):
        self.n_states, self.n_actions, self.factoring = n_states, n_actions, factoring
        # with a sensor the mentor arrives as observations (observe_mentor_observation) and
        # each refit is the forward-backward EM of learning/observed.py
        self.sensor = sensor
        self.observations = MentorObservations()
        # with a sensor: refits smooth only the last ``window`` frames, the older ones settled
        # (ObservedImitationEM's window); None: every refit is a full forward-backward
        if window is not None and sensor is None:
            raise ValueError("a window (observation_window) needs a sensor: the exact "
                             "observation model has no frames to smooth; choose cell, location "
                             "or pose")
        if window is not None and window < 1:
            raise ValueError(f"window must be >= 1 frame, got {window}")
        self.window = window
        #: the past the installed fit settled (a windowed learner after its first fit)
        self.settled: SettledPast | None = None
        self.rng = rng if rng is not None else np.random.default_rng()
        self.max_step_jump = max_step_jump
        self.em_options = em_options
        self.stats = TransitionCounts(n_states, n_actions)
        self.mentor_stream = StreamTracker(max_step_jump)
        self.observer_stream = StreamTracker(max_step_jump)
        self.rejected: collections.Counter[str] = collections.Counter()
        # the estimate before any data (uniform); bad EM options fail here, not at the first refit
        self.model: ImitationEM = self._estimator(random_state=None).fit(self.stats)
        self.fits = 0
        # the fit started last, while it is not installed: the next one starts from its estimate
        self._started: FitJob | None = None

    def _estimator(self, random_state) -> ImitationEM:
        return ImitationEM(self.n_states, self.n_actions, factoring=self.factoring,
                           random_state=random_state, **self.em_options)

    # -- evidence ------------------------------------------------------------------------------
    def observe_mentor_observation(self, step: int, observation,
                                   episode_start: bool = False) -> Admission:
        """Feed what the sensor reported of the mentor at ``step`` (None: nothing); steps
        skipped are missing frames (see :class:`MentorObservations`). Rejected (counted as
        ``mentor_<reason>``): :meth:`screen_observation`'s reasons, and a step that does not go
        forward (``repeated_step``, ``backwards_step``)."""
        if self.sensor is None:
            raise ValueError("the learner has no sensor: feed states with observe_mentor")
        reason = self.screen_observation(step, observation)
        last = self.observations.last_step
        if reason is None and last is not None and step <= last:
            reason = "repeated_step" if step == last else "backwards_step"
        if reason is not None:
            self.rejected[f"mentor_{reason}"] += 1
            return Admission(reason)
        self.observations.add(step, observation, episode_start)
        return Admission()

    def screen_observation(self, step: int, observation) -> str | None:
        """Why a mentor observation must be rejected whatever comes next: a negative step, one
        beyond the horizon (``step_jump``: more than max_step_jump ahead of the last frame, or
        of 0 before the first) or an observation the sensor cannot have made
        (``bad_observation``); None if it may be taken."""
        if step < 0:
            return "negative_step"
        if step - (self.observations.last_step or 0) > self.max_step_jump:
            return "step_jump"
        if observation is not None:
            try:
                self.sensor.likelihood(observation)  # a bad observation fails here, not in fit
            except (ValueError, TypeError):
                return "bad_observation"
        return None

    @property
    def mentor_last_step(self) -> int | None:
        """The mentor stream's last step taken (its last frame's, with a sensor)."""
        return self.mentor_stream.last_step if self.sensor is None else \
            self.observations.last_step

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
        """
        if action is not None and not episode_start and not 0 <= action < self.n_actions:
            return "action_out_of_range"
        if not 0 <= state < self.n_states:
            return "state_out_of_range"
        return "negative_step" if step < 0 else None

    def screen(self, who: str, step: int, state: int, action: int | None = None,
               episode_start: bool = False) -> str | None:
        """Why a message of stream ``who`` ("mentor" or "observer") must be rejected whatever
        the stream does next: :meth:`invalid`, or ``step_jump`` (beyond the horizon); None if
        it may be taken. A receiver that holds messages back checks this first, so such a
        message is never held."""
        stream = self.mentor_stream if who == "mentor" else self.observer_stream
        return self.invalid(step, state, action, episode_start) or \
            ("step_jump" if stream.beyond_horizon(step) else None)

    def _admit(self, who: str, stream: StreamTracker, step: int, state: int,
               episode_start: bool, action: int | None = None) -> Admission:
        """Check one message and record it in ``stream`` (accepted) or the counters (not)."""
        reason = self.screen(who, step, state, action, episode_start)
        if reason is None:
            held = stream.held
            admission = stream.admit(step, episode_start, int(state), self._possible)
            if admission.resumed:
                # confirmed after all: its rejection is withdrawn
                self.rejected[f"{who}_{held.reason}"] -= 1
                if not self.rejected[f"{who}_{held.reason}"]:
                    del self.rejected[f"{who}_{held.reason}"]
            reason = admission.reason
        else:
            admission = Admission(reason)
        if reason is not None:
            self.rejected[f"{who}_{reason}"] += 1
        return admission

    def _possible(self, state: int, next_state: int) -> bool:
        if self.factoring is None:
            return True
        loc = self.factoring.location_of_state[next_state]
        return bool(self.factoring.successor(state, loc) == next_state)

    # -- estimation ----------------------------------------------------------------------------
    def fit(self) -> FitReport:
        """Refit (tau, pi^m) on everything so far, from a fresh seeded initialisation."""
        return self.finish_fit(self.start_fit().run())

    def start_fit(self) -> "FitJob":
        """A refit on everything so far, to run later, anywhere (another thread): a copy of the
        counts and an estimator seeded from :attr:`rng` now. The learner takes more evidence
        meanwhile; :meth:`finish_fit` installs what the job gives, in the order started."""
        seed = int(self.rng.integers(2 ** 63 - 1))
        # the estimate a warm start takes, and the past a windowed fit goes on from: those of
        # the fit started before this one (the jobs run in the order started), else the
        # installed one's, or none before the first fit
        previous = self._started or (self.model if self.fits else None)
        if self.sensor is None:
            job = FitJob(self._estimator(random_state=seed), self.stats.copy(), previous=previous)
        else:
            job = FitJob(ObservedImitationEM(self.n_states, self.n_actions, self.sensor,
                                             factoring=self.factoring, random_state=seed,
                                             window=self.window, **self.em_options),
                         self.stats.copy(), self.observations.copy(),
                         self._started or self.settled, previous)
        self._started = job
        return job

    def finish_fit(self, fitted: "Fitted") -> FitReport:
        """Make a finished job's estimate the current one."""
        self.model = fitted.model
        self.settled = getattr(fitted.model, "settled_", None)
        self.fits += 1
        if self._started is not None and self._started.fitted is fitted:
            self._started = None
        return fitted.report()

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
                **{f"em.{name}": value for name, value in self.em_options.items()},
                **({} if self.sensor is None else _sensor_settings(self.sensor)),
                # (only a windowed learner's: the checkpoints of the others read as before)
                **({} if self.window is None else {"window": self.window})}

    def to_state(self) -> LearnerState:
        """Everything the learner knows, as copies."""
        return LearnerState(self.settings, self.factoring, self.stats.to_arrays(),
                            self.mentor_stream.to_state(), self.observer_stream.to_state(),
                            dict(self.rejected), self.fits, self.rng.bit_generator.state,
                            self.model.to_state(),
                            None if self.sensor is None else self.observations.copy(),
                            self.settled)

    def load_state(self, state: LearnerState) -> None:
        """Continue from ``state``, the :meth:`to_state` of a learner with the same settings.
        Everything is checked before anything changes: a ValueError or TypeError (saying what
        is wrong) leaves the learner as it was."""
        self.check_settings(state.settings)
        if self.factoring is not None and state.factoring != self.factoring:
            raise ValueError("written for another factoring (its flags' CPT differs)")
        stats = TransitionCounts.from_arrays(state.counts)
        if (stats.n_states, stats.n_actions) != (self.n_states, self.n_actions):
            raise ValueError("the counts are for another state or action space")
        streams = [StreamTracker.from_state(stream, self.n_states, who, self.max_step_jump,
                                            n_transitions)
                   for who, stream, n_transitions in (
                       ("mentor", state.mentor_stream, stats.n_mentor),
                       ("observer", state.observer_stream, stats.n_observer))]
        kind = type(self.rng.bit_generator)
        saved_kind = state.rng.get("bit_generator") if isinstance(state.rng, dict) else None
        if saved_kind != kind.__name__:
            raise ValueError(f"random stream of type {saved_kind!r}, the learner uses "
                             f"{kind.__name__}")
        kind().state = state.rng   # raises on a malformed state, leaving our stream alone
        model = self._estimator(random_state=None).load_state(state.model)
        _check_estimate(model)
        if not isinstance(state.rejected, dict) or not all(
                isinstance(k, str) and isinstance(v, int) and v >= 0
                for k, v in state.rejected.items()):
            raise ValueError("rejection counters must be non-negative integers")
        if not isinstance(state.fits, int) or state.fits < 0:
            raise ValueError("the fit count must be a non-negative integer")
        observations = self._checked_observations(state.observations)
        settled = self._checked_settled(state.settled, state.fits, model, observations)
        self.stats = stats
        self.mentor_stream, self.observer_stream = streams
        self.rng.bit_generator.state = state.rng
        self.model = model
        self._started = None
        self.rejected.clear()
        self.rejected.update(state.rejected)
        self.fits = state.fits
        if observations is not None:
            self.observations = observations
        self.settled = settled

    def _checked_observations(self, observations) -> MentorObservations | None:
        """A copy of a state's mentor observations, checked as :meth:`observe_mentor_observation`
        checks each (None for a learner without a sensor, which must have none)."""
        if self.sensor is None:
            if observations is not None:
                raise ValueError("mentor observations for a learner without a sensor")
            return None
        if not isinstance(observations, MentorObservations):
            raise ValueError("a learner with a sensor needs its mentor observations")
        last, frames = observations.last_step, observations.n_frames
        if (last is None) != (frames == 0) or any(not s for s in observations.segments) or \
                (last is not None and not (isinstance(last, int) and frames - 1 <= last)):
            raise ValueError("the mentor observations' steps are inconsistent")
        for observation in observations.frames():
            if observation is not None:
                try:
                    self.sensor.likelihood(observation)
                except (ValueError, TypeError) as exc:
                    raise ValueError(f"a mentor observation the sensor cannot make: {exc}") \
                        from None
        return observations.copy()

    def _checked_settled(self, settled, fits: int, model: ImitationEM,
                         observations: MentorObservations | None) -> SettledPast | None:
        """A state's settled past, checked against the learner and the rest of the state
        (``model``, ``observations``: already checked): what the windowed fit that left it
        could have settled. Its estimate must be ``model``'s, the fit that left it; it is
        returned with ``model``'s arrays."""
        if self.window is None:
            if settled is not None:
                raise ValueError("a settled past for a learner without a window")
            return None
        if settled is None:
            if fits:
                raise ValueError("a windowed learner's state after a fit needs the past that "
                                 "fit settled")
            return None
        if not isinstance(settled, SettledPast):
            raise ValueError("the settled past must be a SettledPast")
        n_frames = settled.n_frames
        keys, counts = np.asarray(settled.pair_keys), np.asarray(settled.pair_counts)
        if type(n_frames) is not int or not 0 <= n_frames <= observations.n_frames:
            raise ValueError(f"the settled past's {n_frames!r} frames are not among the "
                             f"{observations.n_frames} observed")
        n_states = self.n_states
        if keys.ndim != 1 or keys.dtype.kind != "i" or counts.shape != keys.shape or \
                counts.dtype.kind != "f" or np.any(np.diff(keys) <= 0) or \
                (keys.size and not 0 <= keys[0] <= keys[-1] < n_states * n_states):
            raise ValueError("the settled past's pairs are malformed")
        if not (np.all(np.isfinite(counts)) and np.all(counts >= 0)):
            raise ValueError("the settled past's crossings must be finite and non-negative")
        if self.factoring is not None:
            s, s_next = np.divmod(keys, n_states)
            successor = self.factoring.successor(s, self.factoring.location_of_state[s_next])
            if not np.array_equal(successor, s_next):
                raise ValueError("the settled past crosses pairs the factored model forbids")
        if not isinstance(settled.log_likelihood, float) or np.isnan(settled.log_likelihood) \
                or settled.log_likelihood == np.inf:
            raise ValueError("the settled past's log-likelihood is not a number below infinity")
        boundary = settled.boundary
        if (boundary is None) != (n_frames == 0):
            raise ValueError("the settled past needs its boundary message exactly when it "
                             "settled frames")
        if boundary is not None:
            # the forward message at the last settled frame: over that frame's support
            support = self.sensor.likelihood(observations.frames()[n_frames - 1]).states
            weights = np.asarray(boundary.weights)
            if not np.array_equal(np.asarray(boundary.states), support) or \
                    weights.shape != support.shape or weights.dtype.kind != "f" or \
                    not (np.all(np.isfinite(weights)) and np.all(weights >= 0)):
                raise ValueError("the settled past's boundary message is not one over its last "
                                 "frame's states")
        if not same_estimate(settled.pi, settled.tau, model.pi_, model.tau_):
            raise ValueError("the settled past was left by another estimate than the state's")
        return replace(settled, pair_keys=keys.astype(np.int64), pair_counts=counts.copy(),
                       boundary=None if boundary is None else
                       Likelihood(support, weights.astype(np.float64)),
                       pi=model.pi_, tau=model.tau_)

    def check_settings(self, saved: dict) -> None:
        """A ValueError naming what differs unless ``saved`` are this learner's
        :attr:`settings`."""
        current = self.settings
        if not isinstance(saved, dict):
            raise ValueError("the settings must be a mapping")
        differing = sorted(k for k in current.keys() | saved.keys()
                           if current.get(k) != saved.get(k))
        if differing:
            described = "; ".join(f"{k}: checkpoint {saved.get(k)!r}, learner "
                                  f"{current.get(k)!r}" for k in differing)
            raise ValueError(f"written for other settings ({described})")


@dataclass(frozen=True)
class Fitted:
    """A fitted estimator and the counts it was fitted on: what evaluating a fit reads
    (``model``, ``stats``, ``pi_hat``, as of an :class:`ImitationLearner` just after it)."""

    model: ImitationEM
    stats: TransitionCounts

    @property
    def pi_hat(self) -> np.ndarray:
        return self.model.pi_

    def report(self) -> FitReport:
        m = self.model
        return FitReport(m.n_iter_, m.converged_, m.log_likelihood_, m.objective_,
                         m.fit_seconds_, self.stats.n_mentor, self.stats.n_observer)


@dataclass
class FitJob:
    """One refit's inputs, fixed when it was started (:meth:`ImitationLearner.start_fit`): it
    shares nothing with the learner, so it may run in another thread. Jobs run in the order
    they were started: one starting from the estimate of the job before needs that one done."""

    estimator: ImitationEM
    stats: TransitionCounts
    #: the mentor's observations, for a learner with a sensor (its estimator is observed EM)
    observations: MentorObservations | None = None
    #: a windowed observed EM: the past the previous fit settled, or the job started before
    #: this one (whose fit leaves it); None: a full fit
    settled: "SettledPast | FitJob | None" = None
    #: the warm start's estimate: a fitted estimator, or the job started before this one
    previous: "FitJob | ImitationEM | None" = None
    #: what :meth:`run` gave
    fitted: Fitted | None = None

    def run(self) -> Fitted:
        previous, settled = self.previous, self.settled
        if isinstance(previous, FitJob):
            previous = previous.done().model
        if isinstance(settled, FitJob):
            settled = getattr(settled.done().model, "settled_", None)
        # the chain of jobs is not kept: each holds a copy of the counts
        self.previous, self.settled = None, settled
        if self.observations is None:
            model = self.estimator.fit(self.stats, previous=previous)
        else:
            model = self.estimator.fit(self.stats, self.observations, settled=settled,
                                       previous=previous)
        self.fitted = Fitted(model, self.stats)
        return self.fitted

    def done(self) -> Fitted:
        """What :meth:`run` gave; a RuntimeError if it has not run (a job that needs it ran
        first)."""
        if self.fitted is None:
            raise RuntimeError("a fit ran before the one started before it")
        return self.fitted


def same_estimate(pi, tau, other_pi, other_tau) -> bool:
    """Whether (``pi``, ``tau``) is (``other_pi``, ``other_tau``), bit for bit (``tau``s are
    :class:`DynamicsEstimate`s)."""
    return isinstance(tau, DynamicsEstimate) and np.array_equal(pi, other_pi) and \
        (tau.n_contexts, tau.n_actions, tau.n_outcomes) == \
        (other_tau.n_contexts, other_tau.n_actions, other_tau.n_outcomes) and \
        all(np.array_equal(getattr(tau, name), getattr(other_tau, name))
            for name in ("keys", "values", "default"))


def _sensor_settings(sensor: Sensor) -> dict:
    """The sensor a learner was built with, as plain values (a checkpoint resumes only with
    it)."""
    core = getattr(sensor, "inner", None) or sensor
    return {"sensor.model": type(core).__name__, "sensor.noise": float(sensor.noise),
            "sensor.dropout": float(getattr(sensor, "delta", 0.0))}


def _check_estimate(model: ImitationEM) -> None:
    """A ValueError unless pi and tau are distributions: finite, non-negative, every row summing
    to 1 (as the receivers of learner/policy and learner/dynamics require)."""
    tau = model.tau_
    if not (np.all(np.isfinite(model.pi_)) and np.all(model.pi_ >= 0) and
            np.allclose(model.pi_.sum(axis=1), 1.0, rtol=0.0, atol=NORMALISED_TOL)):
        raise ValueError("the policy is not a distribution over actions in every state")
    rows = tau.keys // tau.n_outcomes
    n_rows = tau.n_contexts * tau.n_actions
    listed = np.bincount(rows, minlength=n_rows)
    totals = np.bincount(rows, weights=tau.values, minlength=n_rows) + \
        (tau.n_outcomes - listed) * tau.default.ravel()
    probabilities = np.concatenate([tau.values, tau.default.ravel()])
    if not (np.all(np.isfinite(probabilities)) and np.all(probabilities >= 0) and
            np.allclose(totals, 1.0, rtol=0.0, atol=NORMALISED_TOL)):
        raise ValueError("the dynamics are not a distribution over outcomes for every context "
                         "and action")
