"""Property-based tests of EM on random valid counts: normalised parameters, monotone objective."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from imitation_ros.domain.gridmap import parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.statistics import TransitionCounts
from support.strategies import map_texts

PROPERTY = settings(max_examples=150, deadline=None)

priors = st.one_of(st.just((0.0, 0.0)),
                   st.tuples(st.floats(1e-4, 2.0), st.floats(1e-4, 2.0)),
                   st.tuples(st.just(0.0), st.floats(1e-4, 2.0)),
                   st.tuples(st.floats(1e-4, 2.0), st.just(0.0)))
counts = st.integers(1, 50)


@st.composite
def unfactored_problems(draw):
    S, A = draw(st.integers(1, 6)), draw(st.integers(1, 4))
    state = st.integers(0, S - 1)
    stats = TransitionCounts(S, A)
    for s, s_next, n in draw(st.lists(st.tuples(state, state, counts), max_size=20)):
        stats.add_mentor(s, s_next, n)
    for s, a, s_next, n in draw(st.lists(st.tuples(state, st.integers(0, A - 1), state, counts),
                                         max_size=20)):
        stats.add_observer(s, a, s_next, n)
    return stats, None


@st.composite
def factored_problems(draw):
    """Counts on a small random map that respect its factoring (any location may follow)."""
    mdp = FlagWorldMDP(parse_map(draw(map_texts(max_side=4, max_flags=2))))
    factoring = mdp.factoring()
    state, location = st.integers(0, mdp.n_states - 1), st.integers(0, mdp.n_locations - 1)
    stats = TransitionCounts(mdp.n_states, mdp.n_actions)
    for s, l_next, n in draw(st.lists(st.tuples(state, location, counts), max_size=20)):
        stats.add_mentor(s, factoring.successor(s, l_next), n)
    for s, a, l_next, n in draw(st.lists(st.tuples(state, st.integers(0, 3), location, counts),
                                         max_size=20)):
        stats.add_observer(s, a, factoring.successor(s, l_next), n)
    return stats, factoring


def fit(problem, prior_pair, n_iter, seed):
    stats, factoring = problem
    tau_prior, pi_prior = prior_pair
    model = ImitationEM(stats.n_states, stats.n_actions, factoring, n_iter=n_iter, tol=0.0,
                        tau_prior=tau_prior, pi_prior=pi_prior, random_state=seed)
    return model.fit(stats)


def assert_normalised(model):
    assert np.all(model.pi_ >= 0)
    np.testing.assert_allclose(model.pi_.sum(axis=1), 1.0, rtol=0, atol=1e-9)
    tau = model.tau_.dense()
    assert np.all(tau >= 0)
    np.testing.assert_allclose(tau.sum(axis=2), 1.0, rtol=0, atol=1e-9)


def assert_never_decreases(history):
    """Each EM iteration keeps or raises the objective (up to rounding: 1e-9 relative)."""
    h = np.asarray(history)
    assert np.all(np.isfinite(h)), h
    slack = 1e-9 * np.abs(h[:-1]) + 1e-12
    assert np.all(h[1:] >= h[:-1] - slack), np.diff(h)


problems = st.one_of(unfactored_problems(), factored_problems())


@PROPERTY
@given(problems, priors, st.integers(0, 30), st.integers(0, 2 ** 32 - 1))
def test_parameters_stay_normalised(problem, prior_pair, n_iter, seed):
    assert_normalised(fit(problem, prior_pair, n_iter, seed))


@PROPERTY
@given(problems, st.integers(1, 30), st.integers(0, 2 ** 32 - 1))
def test_likelihood_never_decreases_without_priors(problem, n_iter, seed):
    model = fit(problem, (0.0, 0.0), n_iter, seed)
    assert_never_decreases(model.monitor_.history)
    # without priors the objective is the incomplete-data log-likelihood itself
    assert model.monitor_.history[-1] == model.log_likelihood_
    np.testing.assert_allclose(model.score(problem[0]), model.log_likelihood_, rtol=1e-9,
                               atol=1e-12)


@PROPERTY
@given(problems, priors, st.integers(1, 30), st.integers(0, 2 ** 32 - 1))
def test_objective_never_decreases_with_priors(problem, prior_pair, n_iter, seed):
    model = fit(problem, prior_pair, n_iter, seed)
    assert_never_decreases(model.monitor_.history)
    assert model.monitor_.history[-1] == model.objective_
