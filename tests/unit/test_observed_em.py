"""The mentor seen through a sensor: the observation models and the forward-backward EM.

References: brute-force enumeration of every hidden path on tiny maps, today's ImitationEM for
the exact sensor, and the models' own definitions (each P(o | s) sums to one over o)."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imitation_ros.domain.gridmap import flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.domain.sensor import (
    CellNoise,
    Dropout,
    ExactSensor,
    LocationOnly,
    PoseSensor,
    make_sensor,
)
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.observed import (
    MentorObservations,
    ObservedImitationEM,
    build_lattice,
)
from imitation_ros.learning.recursions import forward_backward
from imitation_ros.learning.statistics import TransitionCounts
from imitation_ros.messages import cell_centre
from support.strategies import map_texts

MODELS = ("unfactored", "factored")


def observe(sensor, states, seed=0):
    rng = np.random.default_rng(seed)
    observations = MentorObservations()
    for t, state in enumerate(states):
        observations.add(t, sensor.sample(int(state), rng), t == 0)
    return observations


def simulate(mdp, n_steps, seed=0):
    """A mentor on a random policy and a random observer: true mentor states and the observer's
    counts."""
    rng = np.random.default_rng(seed)
    stats = TransitionCounts(mdp.n_states, mdp.n_actions)
    mentor = [mdp.start_state]
    observer = mdp.start_state
    policy = rng.integers(mdp.n_actions, size=mdp.n_states)
    for _ in range(n_steps):
        mentor.append(mdp.sample_next(mentor[-1], int(policy[mentor[-1]]), rng.random()))
        action = int(rng.integers(mdp.n_actions))
        following = mdp.sample_next(observer, action, rng.random())
        stats.add_observer(observer, action, following)
        observer = following
    return np.array(mentor), stats, policy


@pytest.fixture(scope="module")
def mdp():
    return FlagWorldMDP(flagworld())


# -- the sensors --------------------------------------------------------------------------------
@pytest.mark.parametrize("sensor", [CellNoise(flagworld(), rho=0.3),
                                    LocationOnly(flagworld(), rho=0.2),
                                    ExactSensor(flagworld())], ids=lambda s: type(s).__name__)
def test_each_state_s_likelihoods_sum_to_one_over_the_observations(sensor):
    codes = range(sensor.n_states) if sensor.flags else range(sensor.n_locations)
    total = np.zeros(sensor.n_states)
    for code in codes:
        support = sensor.likelihood(code)
        total[support.states] += support.weights
    assert np.allclose(total, 1.0)


def test_cell_noise_samples_follow_its_likelihood(mdp):
    sensor = CellNoise(mdp.grid, rho=0.3)
    state = mdp.encode(9, 2)
    rng = np.random.default_rng(1)
    seen = np.bincount([sensor.sample(state, rng) for _ in range(20000)],
                       minlength=sensor.n_states) / 20000
    expected = np.array([dict(zip(*sensor.likelihood(o))).get(state, 0.0)
                         for o in range(sensor.n_states)])
    assert np.max(np.abs(seen - expected)) < 0.015
    assert np.all(seen[expected == 0] == 0)          # flags observed, only open neighbours


def test_pose_likelihood_at_a_border_between_two_cells_is_even():
    grid = parse_map("S.G\n")
    for method in ("centre", "integral"):
        sensor = PoseSensor(grid, sigma=0.4, method=method)
        x0, y = cell_centre((0, 0), 1)
        support = sensor.likelihood(sensor.observe(x0 + 0.5, y))      # the border of 0 and 1
        weights = dict(zip(support.states.tolist(), support.weights.tolist()))
        assert weights[0] == pytest.approx(weights[1], rel=1e-12)
        assert weights[1] > weights.get(2, 0.0)


def test_pose_likelihood_by_integral_is_the_cell_mass():
    grid = parse_map("S.G\n")
    sensor = PoseSensor(grid, sigma=0.3, method="integral", truncate=10)
    x, y = cell_centre((0, 1), 1)
    weights = sensor.likelihood(sensor.observe(x, y)).weights
    inner = math.erf(0.5 / (0.3 * math.sqrt(2)))
    outer = 0.5 * (math.erf(1.5 / (0.3 * math.sqrt(2))) - inner)
    # within the row: the middle cell's interval in x, times the row's interval in y
    assert weights[1] == pytest.approx(inner * inner, rel=1e-12)
    assert weights[0] == pytest.approx(outer * inner, rel=1e-12)


def test_pose_in_a_wall_gives_weight_to_the_open_cells_around_it_only():
    grid = parse_map("S#G\n...\n")
    sensor = PoseSensor(grid, sigma=0.5)
    x, y = cell_centre((0, 1), 2)                       # the wall's centre
    support = sensor.likelihood(sensor.observe(x, y))
    cells = {grid.cells[s // sensor.n_masks] for s in support.states.tolist()}
    assert (0, 1) not in cells and (1, 1) in cells
    weights = dict(zip(support.states.tolist(), support.weights.tolist()))
    index = grid.location_index()
    assert weights[index[0, 0]] == pytest.approx(weights[index[0, 2]])
    assert weights[index[0, 0]] == pytest.approx(weights[index[1, 1]])
    assert sensor.naive_state(sensor.observe(x, y)) in {index[0, 0], index[0, 2], index[1, 1]}


def test_a_far_off_pose_still_says_the_nearest_cell():
    sensor = PoseSensor(parse_map("S.G\n"), sigma=0.1)
    support = sensor.likelihood(sensor.observe(100.0, 0.5))
    assert support.states.tolist() == [2] and support.weights[0] > 0


def test_dropout_reports_nothing_at_the_rate_given(mdp):
    sensor = make_sensor(mdp.grid, "cell", 0.1, dropout=0.3)
    rng = np.random.default_rng(2)
    missing = np.mean([sensor.sample(5, rng) is None for _ in range(5000)])
    assert abs(missing - 0.3) < 0.02
    assert len(sensor.likelihood(None).states) == mdp.n_states


def test_missing_steps_are_frames_not_cuts():
    observations = MentorObservations()
    observations.add(0, 3, episode_start=True)
    observations.add(3, 4)
    observations.add(5, 4, episode_start=True)
    assert observations.segments == [[3, None, None, 4], [4]]
    with pytest.raises(ValueError):
        observations.add(5, 1)


# -- forward-backward against enumeration ------------------------------------------------------
@st.composite
def tiny_problems(draw):
    mdp = FlagWorldMDP(parse_map(draw(map_texts(max_side=3, max_flags=1))))
    kind = draw(st.sampled_from(["cell", "location", "pose"]))
    noise = draw(st.floats(0.05, 0.6)) if kind == "pose" else draw(st.sampled_from([0, 0.1, 0.5]))
    sensor = make_sensor(mdp.grid, kind, noise, draw(st.sampled_from([0.0, 0.3, 1.0])))
    n_frames = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2 ** 16))
    factored = draw(st.booleans())
    return mdp, sensor, n_frames, seed, factored


def enumerate_paths(lattice, chain):
    """log P(observations) and each pair's expected crossings, summing over every hidden path
    of each segment (the flat prior on its first state, as the lattice's forward pass)."""
    starts, first = lattice.frame_start, lattice.segment_first
    frames = [(lattice.node_state[starts[t]:starts[t + 1]],
               lattice.node_like[starts[t]:starts[t + 1]]) for t in range(len(starts) - 1)]
    segments = np.split(np.arange(len(frames)), np.flatnonzero(first)[1:])
    log_z, crossings = 0.0, {}
    for segment in segments:
        z, counts = 0.0, {}
        for path in itertools.product(*(range(len(frames[t][0])) for t in segment)):
            states = [frames[t][0][i] for t, i in zip(segment, path)]
            p = np.prod([frames[t][1][i] for t, i in zip(segment, path)])
            p *= np.prod([chain[s, s2] for s, s2 in zip(states, states[1:])])
            z += p
            for s, s2 in zip(states, states[1:]):
                counts[s, s2] = counts.get((s, s2), 0.0) + p
        log_z += math.log(z)
        for pair, value in counts.items():
            crossings[pair] = crossings.get(pair, 0.0) + value / z
    return log_z, crossings


@settings(max_examples=60, deadline=None)
@given(tiny_problems())
def test_posterior_equals_enumeration_on_tiny_chains(problem):
    mdp, sensor, n_frames, seed, factored = problem
    rng = np.random.default_rng(seed)
    factoring = mdp.factoring() if factored else None
    # a walk the factoring allows (any next location; the flags by its CPT)
    states = [int(rng.integers(mdp.n_states))]
    for _ in range(n_frames - 1):
        states.append(int(mdp.factoring().successor(states[-1], rng.integers(mdp.n_locations))))
    observations = MentorObservations()
    for t, state in enumerate(states):
        # a segment boundary now and then
        observations.add(t, sensor.sample(int(state), rng), t == 0 or rng.random() < 0.2)
    lattice = build_lattice(observations, sensor, factoring)
    chain = rng.random((mdp.n_states, mdp.n_states)) + 0.01
    if factored:
        allowed = np.array([[factoring.successor(s, s2 // mdp.n_masks) == s2
                             for s2 in range(mdp.n_states)] for s in range(mdp.n_states)])
        chain = np.where(allowed, chain, 0.0)
    weight = chain[lattice.pairs[:, 0], lattice.pairs[:, 1]]
    alpha, beta, scale, posterior = forward_backward(
        lattice.node_like, lattice.frame_start, lattice.segment_first, lattice.edge_start,
        lattice.edge_source, lattice.edge_target, lattice.edge_pair, weight)
    log_z, crossings = enumerate_paths(lattice, chain)
    assert np.sum(np.log(scale)) == pytest.approx(log_z, rel=1e-10, abs=1e-10)
    expected = np.array([crossings.get(tuple(pair), 0.0) for pair in lattice.pairs.tolist()])
    assert np.allclose(posterior, expected, rtol=1e-9, atol=1e-12)
    crossed = {(int(s), int(s2)) for (s, s2), value in crossings.items() if value > 0}
    assert crossed <= set(map(tuple, lattice.pairs.tolist()))
    # each frame's node posteriors sum to one
    node = alpha * beta
    for t in range(len(lattice.frame_start) - 1):
        assert node[lattice.frame_start[t]:lattice.frame_start[t + 1]].sum() == \
            pytest.approx(1.0, rel=1e-9)


def test_full_dropout_gives_the_prior():
    """Every frame missing: the likelihood is 1 and each frame's posterior is the chain's
    marginal from the flat start."""
    mdp = FlagWorldMDP(parse_map("SF.\n.#G\n"))
    sensor = Dropout(mdp.grid, inner=CellNoise(mdp.grid, rho=0.2), delta=1.0)
    observations = observe(sensor, [mdp.start_state] * 6)
    assert observations.frames() == [None] * 6
    lattice = build_lattice(observations, sensor, None)
    rng = np.random.default_rng(4)
    chain = rng.random((mdp.n_states, mdp.n_states))
    chain /= chain.sum(axis=1, keepdims=True)
    weight = chain[lattice.pairs[:, 0], lattice.pairs[:, 1]]
    alpha, beta, scale, _ = forward_backward(
        lattice.node_like, lattice.frame_start, lattice.segment_first, lattice.edge_start,
        lattice.edge_source, lattice.edge_target, lattice.edge_pair, weight)
    marginal = np.full(mdp.n_states, 1.0 / mdp.n_states)
    for t in range(6):
        node = (alpha * beta)[lattice.frame_start[t]:lattice.frame_start[t + 1]]
        assert np.allclose(node, marginal, atol=1e-12)
        marginal = marginal @ chain
    assert np.sum(np.log(scale[1:])) == pytest.approx(0.0, abs=1e-12)


# -- the EM -------------------------------------------------------------------------------------
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("init", ["random", "prior"])
def test_exact_sensor_gives_todays_estimate(mdp, model, init):
    states, stats, _ = simulate(mdp, 1500, seed=3)
    mentor = stats_with_mentor(stats, states)
    factoring = mdp.factoring() if model == "factored" else None
    options = dict(factoring=factoring, n_iter=40, tol=0.0, init=init, random_state=11)
    today = ImitationEM(mdp.n_states, mdp.n_actions, **options).fit(mentor)
    observed = ObservedImitationEM(mdp.n_states, mdp.n_actions, ExactSensor(mdp.grid),
                                   **options).fit(stats, observe(ExactSensor(mdp.grid), states))
    assert observed.n_iter_ == today.n_iter_ == 40
    assert np.max(np.abs(observed.pi_ - today.pi_)) < 1e-12
    assert np.max(np.abs(observed.tau_.dense() - today.tau_.dense())) < 1e-12
    assert observed.log_likelihood_ == pytest.approx(today.log_likelihood_, rel=1e-12)
    assert np.allclose(observed.monitor_.history[1:], today.monitor_.history[1:], rtol=1e-12)


def stats_with_mentor(stats, states):
    arrays = stats.to_arrays()
    n = stats.n_states
    keys, counts = np.unique(states[:-1] * n + states[1:], return_counts=True)
    arrays.update(mentor_keys=keys, mentor_counts=counts)
    return TransitionCounts.from_arrays(arrays)


@st.composite
def em_problems(draw):
    mdp = FlagWorldMDP(parse_map(draw(map_texts(max_side=3, max_flags=2))))
    kind = draw(st.sampled_from(["exact", "cell", "location", "pose"]))
    noise = 0.0 if kind == "exact" else draw(st.sampled_from([0.1, 0.3]))
    dropout = draw(st.sampled_from([0.0, 0.3]))
    return (mdp, make_sensor(mdp.grid, kind, noise, dropout), draw(st.integers(2, 40)),
            draw(st.integers(0, 2 ** 16)), draw(st.booleans()),
            draw(st.sampled_from([(1e-3, 1e-2), (0.0, 0.0), (0.5, 1.0)])))


@settings(max_examples=40, deadline=None)
@given(em_problems())
def test_the_objective_never_decreases(problem):
    mdp, sensor, n_steps, seed, factored, (tau_prior, pi_prior) = problem
    states, stats, _ = simulate(mdp, n_steps, seed)
    model = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor,
                                factoring=mdp.factoring() if factored else None, n_iter=15,
                                tol=0.0, tau_prior=tau_prior, pi_prior=pi_prior,
                                random_state=seed).fit(stats, observe(sensor, states, seed))
    history = np.array(model.monitor_.history)
    assert np.all(np.isfinite(history))
    assert np.all(np.diff(history) >= -1e-9 * np.maximum(1.0, np.abs(history[1:])))
    assert np.allclose(model.pi_.sum(axis=1), 1.0)


@pytest.mark.heavy
def test_rho_is_recovered_when_learned(mdp):
    """rho's EM is slow (the posteriors start sharp around the reported cells): 400 iterations
    bring 0.05 to within 0.03 of the truth."""
    states, stats, _ = simulate(mdp, 3000, seed=7)
    observations = observe(make_sensor(mdp.grid, "cell", 0.2), states, seed=8)
    model = ObservedImitationEM(mdp.n_states, mdp.n_actions, make_sensor(mdp.grid, "cell", 0.05),
                                factoring=mdp.factoring(), learn_noise=True, n_iter=400, tol=0.0,
                                random_state=1).fit(stats, observations)
    assert abs(model.noise_ - 0.2) < 0.03
    history = np.array(model.monitor_.history)
    assert np.all(np.diff(history) >= -1e-9 * np.abs(history[1:]))


@pytest.mark.heavy
def test_sigma_is_recovered_when_learned(mdp):
    """sigma's EM, started above the truth (the support is the initial sigma's 3 sigma): 100
    iterations bring 0.6 to within 0.02 of 0.4 (T = 2000; measured 0.404)."""
    states, stats, _ = simulate(mdp, 2000, seed=7)
    observations = observe(PoseSensor(mdp.grid, sigma=0.4), states, seed=8)
    model = ObservedImitationEM(mdp.n_states, mdp.n_actions, PoseSensor(mdp.grid, sigma=0.6),
                                factoring=mdp.factoring(), learn_noise=True, n_iter=100, tol=0.0,
                                random_state=1).fit(stats, observations)
    assert abs(model.noise_ - 0.4) < 0.02
    history = np.array(model.monitor_.history)
    assert np.all(np.diff(history) >= -1e-9 * np.abs(history[1:]))


@pytest.mark.parametrize("method", ["centre", "integral"])
def test_pose_node_likelihood_is_the_likelihood_on_a_fixed_support(mdp, method):
    """The vectorised re-weighting equals the likelihood computed per frame: at the support's own
    sigma exactly its weights; at another sigma the likelihood of that sigma where it allows
    the state, a tracker's own covariance and missing frames untouched."""
    rng = np.random.default_rng(3)
    wide = PoseSensor(mdp.grid, sigma=0.8, method=method)
    frames = [wide.sample(int(s), rng) for s in rng.integers(mdp.n_states, size=30)]
    frames[4] = None
    frames[7] = wide.observe(frames[7].x, frames[7].y, [[0.2, 0.0], [0.0, 0.3]])
    supports = [wide.likelihood(o) for o in frames]
    assert np.allclose(wide.node_likelihood(frames, supports),
                       np.concatenate([s.weights for s in supports]), rtol=1e-12, atol=0)
    narrow = wide.with_noise(0.45)
    like = narrow.node_likelihood(frames, supports)
    start = 0
    for t, (o, support) in enumerate(zip(frames, supports)):
        got = like[start:start + len(support.states)]
        start += len(support.states)
        if o is None or t == 7:
            assert np.array_equal(got, support.weights)
            continue
        if method == "centre":
            d2 = np.sum((wide.centres[support.states // wide.n_masks] - [o.x, o.y]) ** 2, axis=1)
            expected = np.exp(-0.5 * d2 / 0.45 ** 2) / (2 * math.pi * 0.45 ** 2)
        else:
            expected = np.array([np.prod([0.5 * (math.erf((c - p + 0.5) / (0.45 * math.sqrt(2)))
                                                 - math.erf((c - p - 0.5) / (0.45 * math.sqrt(2))))
                                          for c, p in zip(wide.centres[s // wide.n_masks],
                                                          (o.x, o.y))])
                                 for s in support.states])
        assert np.allclose(got, expected, rtol=1e-9, atol=1e-300)


def test_sigma_m_step_on_known_states_is_the_sample_estimate(mdp):
    """With the posterior a point mass on the true cell, the centre M-step is the maximum
    likelihood sigma of the offsets: sqrt(mean |o - c|^2 / 2); the integral M-step maximises the
    cell masses (checked against a grid of sigmas)."""
    rng = np.random.default_rng(4)
    sensor = PoseSensor(mdp.grid, sigma=0.35, truncate=10)    # every true cell in the support
    states = rng.integers(mdp.n_states, size=400)
    frames = [sensor.sample(int(s), rng) for s in states]
    supports = [sensor.likelihood(o) for o in frames]
    posteriors = [(support.states == s).astype(float) for support, s in zip(supports, states)]
    offsets = np.array([np.subtract((o.x, o.y), sensor.position(s)) for o, s in zip(frames,
                                                                                    states)])
    assert all(p.sum() == 1 for p in posteriors)
    assert sensor.fit_noise(frames, supports, posteriors) == pytest.approx(
        math.sqrt(np.mean(np.sum(offsets ** 2, axis=1)) / 2), rel=1e-12)
    integral = PoseSensor(mdp.grid, sigma=0.35, method="integral", truncate=10)

    def log_mass(sigma):
        return np.sum(np.log(integral._cell_mass(offsets, sigma)))

    best = integral.fit_noise(frames, supports, posteriors)
    assert log_mass(best) >= max(log_mass(s) for s in np.linspace(0.1, 1.0, 200)) - 1e-9


def test_an_exact_sensor_has_no_noise_to_learn(mdp):
    with pytest.raises(ValueError, match="no noise parameter"):
        ObservedImitationEM(mdp.n_states, mdp.n_actions, ExactSensor(mdp.grid),
                            learn_noise=True)
