"""EM when the mentor is seen through a sensor: forward-backward (Baum-Welch) over its chain.

The mentor's state is hidden behind an observation model P(O_t | S^m_t)
(:mod:`imitation_ros.domain.sensor`). Within a segment of consecutive frames the hidden chain is

    P(s' | s) = sum_a pi^m(a | s) tau(s' | s, a),

with a flat prior on each segment's first state. The E-step runs forward-backward over every
segment and gives the expected count of each mentor pair and action,

    E[n(s, a, s')] = sum_t alpha_t(s) pi^m(a|s) tau(s'|s,a) P(o_{t+1}|s') beta_{t+1}(s') / c_{t+1},

which the M-step of :class:`~imitation_ros.learning.em.ImitationEM` takes as it takes today's
counts times responsibilities (tau tied with the observer's exact counts, pi^m from the mentor's
expected (s, a) counts). In the factored model the chain runs over full states too: the next
state is ``successor(s, l')``, so the flags follow from the cell history by the deterministic CPT.

Sparse: the lattice's nodes at frame t are the states the observation allows (those of non-zero
likelihood; a missing frame allows every state), its edges the pairs between consecutive frames
that the model allows. The distinct pairs become the evidence's mentor pairs, so the M-step works
on them as on observed pairs. The recursions are compiled with numba
(:mod:`imitation_ros.learning.recursions`): a step costs O(edges).
With the exact sensor every frame allows one state, and the fit is today's EM (same
initialisation, same iterations) up to rounding.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.domain.sensor import Likelihood, Sensor
from imitation_ros.learning.em import ImitationEM, _Evidence, _Parameters
from imitation_ros.learning.statistics import TransitionCounts


class MentorObservations:
    """The mentor's observations in segments of consecutive frames (``None``: a missing frame).

    :meth:`add` follows a stream's step counter: an episode start, or the first frame, opens a
    segment; a step ahead by more than one fills the steps between with missing frames (they are
    steps of the chain the sensor said nothing about, not a cut); a step that does not go forward
    is refused.
    """

    def __init__(self):
        self.segments: list[list] = []
        self.last_step: int | None = None

    def add(self, step: int, observation, episode_start: bool = False) -> None:
        if self.last_step is not None and step <= self.last_step:
            raise ValueError(f"step {step} does not follow step {self.last_step}")
        if episode_start or self.last_step is None:
            self.segments.append([observation])
        else:
            self.segments[-1].extend([None] * (step - self.last_step - 1))
            self.segments[-1].append(observation)
        self.last_step = int(step)

    def copy(self) -> "MentorObservations":
        other = MentorObservations()
        other.segments = [list(segment) for segment in self.segments]
        other.last_step = self.last_step
        return other

    @property
    def n_frames(self) -> int:
        return sum(len(segment) for segment in self.segments)

    def frames(self) -> list:
        """Every frame, segment after segment."""
        return [o for segment in self.segments for o in segment]


@dataclass(frozen=True)
class Lattice:
    """The frames' supports and the edges between them: the nodes of frame t are
    ``node_state[frame_start[t]:frame_start[t + 1]]`` with likelihoods ``node_like``;
    ``segment_first[t]`` marks a segment's first frame. The edges into frame t are
    ``edge_start[t]:edge_start[t + 1]`` of ``edge_source``, ``edge_target`` (node indices) and
    ``edge_pair`` (the index of the edge's (s, s') in ``pairs`` [J, 2], the distinct pairs, sorted
    by s * S + s')."""

    node_state: np.ndarray
    node_like: np.ndarray
    frame_start: np.ndarray
    segment_first: np.ndarray
    edge_start: np.ndarray
    edge_source: np.ndarray
    edge_target: np.ndarray
    edge_pair: np.ndarray
    pairs: np.ndarray
    supports: list[Likelihood]

    @property
    def n_frames(self) -> int:
        return len(self.frame_start) - 1

    @property
    def n_edges(self) -> int:
        """What one forward or backward pass visits."""
        return len(self.edge_pair)


def build_lattice(observations: MentorObservations, sensor: Sensor,
                  factoring: LocationFactoring | None) -> Lattice:
    """The lattice of ``observations`` under ``sensor`` (see :class:`Lattice`)."""
    n_states = sensor.n_states
    cache: dict = {}
    supports, first = [], []
    for segment in observations.segments:
        for t, observation in enumerate(segment):
            key = _cache_key(observation)
            if key is None:
                support = sensor.likelihood(observation)
            elif key not in cache:
                support = cache[key] = sensor.likelihood(observation)
            else:
                support = cache[key]
            supports.append(support)
            first.append(t == 0)
    sizes = np.array([len(s.states) for s in supports], dtype=np.int64)
    frame_start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    node_state = np.concatenate([s.states for s in supports]).astype(np.int64) if supports \
        else np.zeros(0, np.int64)
    node_like = np.concatenate([s.weights for s in supports]).astype(np.float64) if supports \
        else np.zeros(0)
    segment_first = np.array(first, dtype=np.bool_)
    if factoring is None:
        picked, n_masks, clearing = np.zeros(1, np.int64), 1, -1
    else:
        picked, n_masks, clearing = factoring.picked, factoring.n_masks, \
            factoring.clearing_location
    factored = factoring is not None
    from imitation_ros.learning import recursions  # (numba: see recursions.py)
    edge_start = recursions.count_edges(node_state, frame_start, segment_first, factored,
                                        n_masks, picked, clearing)
    source, target, key = recursions.list_edges(node_state, frame_start, segment_first,
                                                factored, n_masks, picked, clearing, edge_start,
                                                n_states)
    keys, edge_pair = np.unique(key, return_inverse=True)
    pairs = np.stack(np.divmod(keys, n_states), axis=1).astype(np.int64)
    return Lattice(node_state, node_like, frame_start, segment_first, edge_start, source, target,
                   edge_pair.astype(np.int32), pairs, supports)


def _cache_key(observation):
    """A hashable key of a discrete observation (a pose is not cached)."""
    if observation is None or isinstance(observation, (int, np.integer)):
        return observation if observation is None else ("code", int(observation))
    return None


@dataclass(frozen=True)
class SettledPast:
    """The mentor's frames before ``n_frames``, summed up for a windowed fit: the expected
    crossings of each pair (``pair_keys`` s * S + s', ``pair_counts``), their log-likelihood,
    the forward message at frame ``n_frames - 1`` (``boundary``: the states of that frame's
    support and their filtered probabilities; None before any frame is settled) and the
    estimate (``pi``, ``tau``) of the fit that left it, which settles the next frames."""

    n_frames: int
    pair_keys: np.ndarray
    pair_counts: np.ndarray
    log_likelihood: float
    boundary: Likelihood | None
    pi: np.ndarray
    tau: object


def chain_weights(pairs: np.ndarray, pi: np.ndarray, tau,
                  factoring: LocationFactoring | None) -> np.ndarray:
    """P(s' | s) = sum_a pi(a | s) tau(s' | s, a) of each pair (s, s') of ``pairs`` [J, 2], with
    a fitted ``pi`` [S, A] and ``tau`` (:class:`~imitation_ros.learning.em.DynamicsEstimate`;
    factored: over locations, the flags following by the CPT)."""
    s, s_next = pairs[:, 0], pairs[:, 1]
    if factoring is None:
        context, outcome = s, s_next
    else:
        context, outcome = factoring.location_of_state[s], factoring.location_of_state[s_next]
    actions = np.arange(pi.shape[1])
    return np.sum(pi[s] * tau.prob(context[:, None], actions[None, :], outcome[:, None]), axis=1)


def _tail(observations: MentorObservations, start: int) -> MentorObservations:
    """The frames from ``start`` on, with their segments (the first frame opens one)."""
    tail = MentorObservations()
    seen = 0
    for segment in observations.segments:
        if seen + len(segment) > start:
            tail.segments.append(list(segment[max(start - seen, 0):]))
        seen += len(segment)
    tail.last_step = observations.last_step
    return tail


# -- the estimator ---------------------------------------------------------------------------------
class ObservedImitationEM(ImitationEM):
    """:class:`ImitationEM` with the mentor seen through ``sensor``: :meth:`fit` takes the
    observer's counts (their mentor part is not used) and the mentor's
    :class:`MentorObservations`. Same parameters, same attributes after a fit, plus
    ``noise_`` (the sensor's noise value used or learned) and ``lattice_``.

    ``learn_noise``: also estimate the sensor's one noise parameter (rho or sigma) by EM,
    starting from the sensor's value; its support stays that of the initial value.

    ``window``: bound a fit's cost in a long run. With ``fit(..., settled=previous.settled_)``
    only the last ``window`` frames are re-smoothed at every iteration; the frames before are
    the settled past (:class:`SettledPast`), their expected pair crossings fixed once, with the
    previous fit's estimate and every frame seen so far, and added to the window's at every
    E-step (their actions are still re-split by the current (pi, tau), as observed pairs are).
    A fit without ``settled`` is a full one. After a fit ``settled_`` is what the next fit takes.
    None (the default): every fit is full.
    """

    def __init__(self, n_states: int, n_actions: int, sensor: Sensor,
                 factoring: LocationFactoring | None = None, learn_noise: bool = False,
                 window: int | None = None, **options):
        super().__init__(n_states, n_actions, factoring=factoring, **options)
        if sensor.n_states != n_states:
            raise ValueError(f"the sensor is for {sensor.n_states} states, the model for "
                             f"{n_states}")
        if learn_noise and sensor.noise_name is None:
            raise ValueError(f"{type(sensor).__name__} has no noise parameter to learn")
        if window is not None and window < 1:
            raise ValueError(f"window must be >= 1 frame, got {window}")
        if window is not None and learn_noise:
            raise ValueError("learn_noise with a window is not supported (the settled frames "
                             "would need their own noise statistics)")
        self.sensor, self.learn_noise, self.window = sensor, learn_noise, window

    def fit(self, stats: TransitionCounts, observations: MentorObservations,
            settled: SettledPast | None = None,
            previous: ImitationEM | None = None) -> "ObservedImitationEM":
        self._check_stats(stats)
        started = time.perf_counter()
        self._sensor = self.sensor
        if self.window is not None and settled is not None:
            if settled.n_frames > observations.n_frames:
                raise ValueError(f"{settled.n_frames} frames settled, only "
                                 f"{observations.n_frames} observed")
            settled = self._settle(observations, settled,
                                   max(settled.n_frames, observations.n_frames - self.window))
        else:
            settled = None
        start = 0 if settled is None else settled.n_frames
        self.lattice_ = lattice = self._window_lattice(observations, settled)
        self._observations = observations.frames()
        n_states = self.n_states
        pair_keys = lattice.pairs[:, 0] * n_states + lattice.pairs[:, 1]
        self._settled_counts = np.zeros(len(pair_keys))
        self._settled_log_likelihood = 0.0
        if settled is not None and len(settled.pair_keys):
            # the settled pairs join the window's: one list of the evidence's mentor pairs
            union = np.union1d(pair_keys, settled.pair_keys)
            lattice = self.lattice_ = replace(
                lattice, pairs=np.stack(np.divmod(union, n_states), axis=1).astype(np.int64),
                edge_pair=np.searchsorted(union, pair_keys)[lattice.edge_pair].astype(np.int32))
            pair_keys = union
            self._settled_counts = np.zeros(len(union))
            self._settled_counts[np.searchsorted(union, settled.pair_keys)] = settled.pair_counts
        if settled is not None:
            self._settled_log_likelihood = settled.log_likelihood
        arrays = stats.to_arrays()
        arrays.update(mentor_keys=pair_keys, mentor_counts=np.ones(len(pair_keys), np.int64))
        ev = _Evidence(TransitionCounts.from_arrays(arrays), self.factoring)
        # the initial responsibilities are weighted by the pairs' counts under a flat chain
        # (with the exact sensor: the counts themselves)
        *_, first_counts = self._run(np.ones(len(pair_keys)))
        self._fit_evidence(ev, first_counts, started,
                           scale=float(observations.n_frames + stats.n_observer),
                           previous=previous)
        self.noise_ = self._sensor.noise
        if self.window is not None:
            past = settled or SettledPast(0, np.zeros(0, np.int64), np.zeros(0), 0.0, None,
                                          self.pi_, self.tau_)
            self.settled_ = replace(past, pi=self.pi_, tau=self.tau_)
        self.window_start_ = start
        return self

    def _window_lattice(self, observations: MentorObservations,
                        settled: SettledPast | None) -> Lattice:
        """The lattice of the frames from ``settled.n_frames`` on (all without ``settled``),
        led by the boundary frame whose 'likelihood' is the settled forward message."""
        if settled is None or settled.boundary is None:
            return build_lattice(observations, self.sensor, self.factoring)
        tail = _tail(observations, settled.n_frames - 1)
        lattice = build_lattice(tail, self.sensor, self.factoring)
        boundary = settled.boundary
        like = lattice.node_like.copy()
        first = lattice.node_state[:lattice.frame_start[1]]
        found = np.searchsorted(boundary.states, first)
        like[:lattice.frame_start[1]] = boundary.weights[np.clip(found, 0,
                                                                 len(boundary.states) - 1)]
        return replace(lattice, node_like=like)

    def _settle(self, observations: MentorObservations, settled: SettledPast,
                cut: int) -> SettledPast:
        """``settled`` with the frames before ``cut`` added: one forward-backward from its
        boundary over every frame seen, with the estimate of the fit that left it."""
        if cut <= settled.n_frames:
            return settled
        lattice = self._window_lattice(observations, settled)
        offset = settled.n_frames - 1 if settled.boundary is not None else 0
        s, s_next = lattice.pairs[:, 0], lattice.pairs[:, 1]
        weight = chain_weights(lattice.pairs, settled.pi, settled.tau, self.factoring)
        args = (lattice.node_like, lattice.frame_start, lattice.segment_first,
                lattice.edge_start, lattice.edge_source, lattice.edge_target, lattice.edge_pair)
        from imitation_ros.learning import recursions
        alpha, beta, scale, _ = recursions.forward_backward(*args, weight)
        first, last = settled.n_frames - offset, cut - offset
        crossings = recursions.edge_posteriors(lattice.node_like, lattice.frame_start,
                                               lattice.edge_start, lattice.edge_source,
                                               lattice.edge_target, lattice.edge_pair, weight,
                                               alpha, beta, scale, first, last)
        keys = np.concatenate([settled.pair_keys, s * self.n_states + s_next])
        keys, inverse = np.unique(keys, return_inverse=True)
        counts = np.bincount(inverse, weights=np.concatenate([settled.pair_counts, crossings]),
                             minlength=len(keys))
        with np.errstate(divide="ignore"):
            log_likelihood = settled.log_likelihood + float(np.sum(np.log(scale[first:last])))
        nodes = slice(lattice.frame_start[last - 1], lattice.frame_start[last])
        boundary = Likelihood(lattice.node_state[nodes].copy(), alpha[nodes].copy())
        return SettledPast(cut, keys, counts, log_likelihood, boundary, settled.pi,
                           settled.tau)

    def _e_step_state(self):
        return self._sensor, getattr(self, "_node_like", None)

    def _begin_run(self) -> None:
        self._sensor = self.sensor

    def _end_run(self, state) -> None:
        self._sensor, self._node_like = state

    def _run(self, pair_weight: np.ndarray):
        lattice = self.lattice_
        like = lattice.node_like if self._sensor is self.sensor else self._node_like
        from imitation_ros.learning import recursions
        alpha, beta, scale, posterior = recursions.forward_backward(
            like, lattice.frame_start, lattice.segment_first, lattice.edge_start,
            lattice.edge_source, lattice.edge_target, lattice.edge_pair, pair_weight)
        return alpha, beta, scale, posterior + self._settled_counts

    def _mentor_expectations(self, ev: _Evidence, params: _Parameters):
        joint = params.pi[ev.mentor_state_index] * params.values[ev.mentor_key_index]   # [J, A]
        weight = joint.sum(axis=1)
        alpha, beta, scale, posterior = self._run(weight)
        with np.errstate(divide="ignore", invalid="ignore"):
            ll = float(np.sum(np.log(scale))) + self._settled_log_likelihood
            weighted = np.nan_to_num(posterior[:, None] * joint / weight[:, None])
        if self.learn_noise:
            self._update_noise(alpha * beta)
        return weighted, ll

    def _update_noise(self, node_posterior: np.ndarray) -> None:
        """The noise's M-step from this E-step's state posteriors; the next E-step uses it."""
        lattice = self.lattice_
        starts = lattice.frame_start
        posteriors = [node_posterior[starts[t]:starts[t + 1]] for t in range(len(starts) - 1)]
        value = self._sensor.fit_noise(self._observations, lattice.supports, posteriors)
        self._sensor = self.sensor.with_noise(value)
        self._node_like = self._sensor.node_likelihood(self._observations, lattice.supports)
