"""The windowed forward-backward (ObservedImitationEM's ``window``): with the same (pi, tau) the
settled past plus the window's smoothing is fixed-lag smoothing (the reference: edge posteriors
from a forward-backward over the frames each settling saw, itself checked against enumeration in
test_observed_em),
a window longer than the run is the full fit, and a learner's windowed refits smooth a bounded
number of frames."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_observed_em import observe, simulate

from imitation_ros.domain.gridmap import flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.domain.sensor import make_sensor
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.learning.observed import (
    MentorObservations,
    ObservedImitationEM,
    build_lattice,
    chain_weights,
)
from imitation_ros.learning.recursions import forward_backward
from support.strategies import map_texts


def dense_chain(pi, tau, factoring, n_states):
    """P(s' | s) as a dense [S, S] matrix from tau's dense array (the reference of
    chain_weights); factored, only the CPT's successors."""
    dense = tau.dense()
    chain = np.zeros((n_states, n_states))
    for s in range(n_states):
        for s2 in range(n_states):
            if factoring is None:
                chain[s, s2] = pi[s] @ dense[s, :, s2]
            elif factoring.successor(s, factoring.location_of_state[s2]) == s2:
                chain[s, s2] = pi[s] @ dense[factoring.location_of_state[s],
                                             :, factoring.location_of_state[s2]]
    return chain


def crossings_into(observations, sensor, factoring, chain, first, last):
    """Each pair's expected crossings by the transitions into frames [first, last), smoothed
    with every frame of ``observations`` (edge by edge from a full forward-backward), and the
    frames' scales."""
    lattice = build_lattice(observations, sensor, factoring)
    weight = chain[lattice.pairs[:, 0], lattice.pairs[:, 1]]
    alpha, beta, scale, _ = forward_backward(
        lattice.node_like, lattice.frame_start, lattice.segment_first, lattice.edge_start,
        lattice.edge_source, lattice.edge_target, lattice.edge_pair, weight)
    frame_of_edge = np.repeat(np.arange(lattice.n_frames), np.diff(lattice.edge_start))
    src, tgt, pair = lattice.edge_source, lattice.edge_target, lattice.edge_pair
    edge = alpha[src] * weight[pair] * lattice.node_like[tgt] * beta[tgt] / scale[frame_of_edge]
    keep = (frame_of_edge >= first) & (frame_of_edge < last)
    totals = np.bincount(pair[keep], weights=edge[keep], minlength=len(weight))
    return dict(zip(map(tuple, lattice.pairs.tolist()), totals)), scale


def segmented(sensor, states, seed, cuts):
    """The sensor's observations of ``states`` with new segments at ``cuts``."""
    rng = np.random.default_rng(seed)
    observations = MentorObservations()
    for t, state in enumerate(states):
        observations.add(t, sensor.sample(int(state), rng), t == 0 or t in cuts)
    return observations


def prefix(observations, n_frames):
    """The first ``n_frames`` frames (steps are frame indices here)."""
    head = MentorObservations()
    t = 0
    for segment in observations.segments:
        for i, o in enumerate(segment):
            if t < n_frames:
                head.add(t, o, i == 0)
            t += 1
    return head


@st.composite
def window_problems(draw):
    mdp = FlagWorldMDP(parse_map(draw(map_texts(max_side=3, max_flags=1))))
    kind = draw(st.sampled_from(["cell", "location", "pose"]))
    noise = draw(st.sampled_from([0.3, 0.6])) if kind == "pose" else draw(st.sampled_from([0, 0.2]))
    sensor = make_sensor(mdp.grid, kind, noise, draw(st.sampled_from([0.0, 0.3])))
    n_frames = draw(st.integers(4, 40))
    first = draw(st.integers(1, n_frames - 2))
    second = draw(st.integers(first + 1, n_frames - 1))
    window = draw(st.integers(1, n_frames))
    cuts = set(draw(st.lists(st.integers(1, n_frames - 1), max_size=3)))
    return (mdp, sensor, n_frames, first, second, window, cuts, draw(st.booleans()),
            draw(st.integers(0, 2 ** 16)))


@settings(max_examples=40, deadline=None)
@given(window_problems())
def test_settled_past_plus_window_is_the_full_smoothing(problem):
    """Three fits on growing data (first, second, all frames); the settling of both later fits
    is made to use the first fit's (pi, tau). At those parameters the last fit's E-step (the
    window's crossings plus the settled ones) is the fixed-lag smoothing: each settled
    transition smoothed with the frames its settling fit saw, the window's with all; and its
    log-likelihood is the full forward pass's (filtering does not look ahead)."""
    mdp, sensor, n_frames, first, second, window, cuts, factored, seed = problem
    factoring = mdp.factoring() if factored else None
    states, stats, _ = simulate(mdp, n_frames - 1, seed)
    observations = segmented(sensor, states, seed, cuts)
    options = dict(factoring=factoring, window=window, n_iter=3, random_state=seed)
    fitted = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, **options).fit(
        stats, prefix(observations, first))
    theta = fitted.settled_
    middle = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, **options).fit(
        stats, prefix(observations, second), settled=theta)
    last = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, **options).fit(
        stats, observations, settled=dataclasses.replace(middle.settled_, pi=theta.pi,
                                                         tau=theta.tau))
    assert last.window_start_ == max(n_frames - window, second - window, 0)
    assert last.lattice_.frame_start.size - 1 == n_frames - last.window_start_ + \
        (last.window_start_ > 0)

    chain = dense_chain(theta.pi, theta.tau, factoring, mdp.n_states)
    # the fixed lag: the middle fit settled the transitions into its first frames with the
    # frames up to ``second``; the last one the rest with every frame
    cut_middle = middle.window_start_
    crossings, _ = crossings_into(prefix(observations, second), sensor, factoring, chain, 0,
                                  cut_middle)
    later, scale = crossings_into(observations, sensor, factoring, chain, cut_middle, n_frames)
    for pair, value in later.items():
        crossings[pair] = crossings.get(pair, 0.0) + value
    lattice = last.lattice_
    weight = chain_weights(lattice.pairs, theta.pi, theta.tau, factoring)
    assert np.allclose(weight, chain[lattice.pairs[:, 0], lattice.pairs[:, 1]], rtol=1e-12)
    _, _, window_scale, windowed = last._run(weight)
    expected = crossings
    got = dict(zip(map(tuple, lattice.pairs.tolist()), windowed))
    for pair in expected.keys() | got.keys():
        assert got.get(pair, 0.0) == pytest.approx(expected.get(pair, 0.0), rel=1e-9, abs=1e-9)
    assert np.sum(np.log(window_scale)) + last._settled_log_likelihood == \
        pytest.approx(np.sum(np.log(scale)), rel=1e-9, abs=1e-9)


def test_a_window_longer_than_the_run_is_the_full_fit():
    mdp = FlagWorldMDP(flagworld())
    states, stats, _ = simulate(mdp, 600, seed=2)
    sensor = make_sensor(mdp.grid, "cell", 0.2, 0.1)
    observations = observe(sensor, states, seed=3)
    options = dict(factoring=mdp.factoring(), n_iter=30, tol=0.0, random_state=5)
    full = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, **options).fit(
        stats, observations)
    before = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, window=1000,
                                 **options).fit(stats, prefix(observations, 300))
    windowed = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, window=1000,
                                   **options).fit(stats, observations, settled=before.settled_)
    assert windowed.window_start_ == 0 and windowed.settled_.n_frames == 0
    assert np.array_equal(windowed.pi_, full.pi_)
    assert np.array_equal(windowed.tau_.dense(), full.tau_.dense())
    assert windowed.log_likelihood_ == full.log_likelihood_


def test_a_windowed_learner_smooths_a_bounded_number_of_frames():
    """Refits every 200 steps with a window of 300: each refit after the first settles what is
    older than 300 frames, so its lattice has 301 frames (the boundary and the window)."""
    mdp = FlagWorldMDP(flagworld())
    states, _, _ = simulate(mdp, 1000, seed=4)
    sensor = make_sensor(mdp.grid, "pose", 0.4)
    rng = np.random.default_rng(6)
    learner = ImitationLearner(mdp.n_states, mdp.n_actions, factoring=mdp.factoring(),
                               rng=np.random.default_rng(1), sensor=sensor, window=300,
                               n_iter=20)
    observer = mdp.start_state
    learner.observe_observer(0, observer, -1, episode_start=True)
    frames = []
    for t, state in enumerate(states[:1000]):
        learner.observe_mentor_observation(t, sensor.sample(int(state), rng), t == 0)
        if t > 0:
            action = int(rng.integers(mdp.n_actions))
            observer = mdp.sample_next(observer, action, rng.random())
            learner.observe_observer(t, observer, action)
        if t % 200 == 199:
            learner.fit()
            frames.append((learner.model.window_start_, learner.model.lattice_.n_frames))
    assert frames[0] == (0, 200)
    assert frames[1:] == [(t - 300, 301) for t in (400, 600, 800, 1000)]
    assert learner.model.settled_.n_frames == 700
    assert np.allclose(learner.pi_hat.sum(axis=1), 1.0)


def test_a_window_with_learned_noise_is_refused():
    mdp = FlagWorldMDP(flagworld())
    with pytest.raises(ValueError, match="window"):
        ObservedImitationEM(mdp.n_states, mdp.n_actions, make_sensor(mdp.grid, "cell", 0.1),
                            learn_noise=True, window=100)
    with pytest.raises(ValueError, match="window"):
        ObservedImitationEM(mdp.n_states, mdp.n_actions, make_sensor(mdp.grid, "cell", 0.1),
                            window=0)
