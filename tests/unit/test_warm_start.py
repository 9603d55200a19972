"""The warm start: a refit also runs EM from the previous fit's estimate and keeps the better fit.

A fit with ``previous`` must equal the fresh fit or beat it by its objective; the jobs of a
learner must give the same fits queued as run one by one (the em_learner's worker queue against
the batch protocol), and the learner's first fit has nothing to start from.
"""

import numpy as np
import pytest

from imitation_ros.control.planning import value_iteration
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.domain.sensor import CellNoise, ExactSensor
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.learning.observed import MentorObservations, ObservedImitationEM
from imitation_ros.learning.statistics import TransitionCounts

MODELS = ("unfactored", "factored")


@pytest.fixture(scope="module")
def mdp():
    return FlagWorldMDP(flagworld())


def walks(mdp, n_steps, seed):
    """The mentor's states under its optimal policy and a random observer's counts."""
    policy = value_iteration(mdp)[2]
    rng = np.random.default_rng(seed)
    mentor, observer = GridEnvironment(mdp, rng), GridEnvironment(mdp, rng)
    stats = TransitionCounts(mdp.n_states, mdp.n_actions)
    states = [mentor.state]
    for _ in range(n_steps):
        states.append(mentor.step(int(policy[mentor.state]))[0])
        s, a = observer.state, int(rng.integers(mdp.n_actions))
        stats.add_observer(s, a, observer.step(a)[0])
    return states, stats


def with_mentor(stats, states):
    out = stats.copy()
    for s, s_next in zip(states, states[1:]):
        out.add_mentor(s, s_next)
    return out


def fit(mdp, model, stats, seed, previous=None, **options):
    factoring = mdp.factoring() if model == "factored" else None
    return ImitationEM(mdp.n_states, mdp.n_actions, factoring=factoring, random_state=seed,
                       **options).fit(stats, previous=previous)


@pytest.mark.parametrize("model", MODELS)
def test_a_warm_fit_is_the_fresh_fit_or_a_better_one(mdp, model):
    states, observer = walks(mdp, 3000, seed=4)
    early, late = with_mentor(observer, states[:1500]), with_mentor(observer, states)
    outcomes = set()
    for seed in range(12):
        previous = fit(mdp, model, early, seed=100 + seed)
        fresh = fit(mdp, model, late, seed)
        warm = fit(mdp, model, late, seed, previous=previous)
        outcomes.add(warm.start_)
        assert warm.n_iter_total_ > warm.n_iter_ and warm.converged_
        if warm.start_ == "initialisation":
            # the fresh fit itself, to the last bit
            assert warm.monitor_.history == fresh.monitor_.history
            assert np.array_equal(warm.pi_, fresh.pi_)
            assert warm.n_iter_total_ > fresh.n_iter_ == warm.n_iter_
        else:
            assert warm.objective_ > fresh.objective_
            assert warm.n_iter_ == len(warm.monitor_.history) - 1
        # the kept fit is a converged EM run of its own: its objective never fell
        history = np.array(warm.monitor_.history)
        assert np.all(np.diff(history) >= -1e-9 * abs(history[-1]))
    assert outcomes == {"initialisation", "previous"}, outcomes


def test_without_warm_start_the_previous_estimate_is_not_used(mdp):
    states, observer = walks(mdp, 1500, seed=5)
    stats = with_mentor(observer, states)
    previous = fit(mdp, "factored", with_mentor(observer, states[:500]), seed=1)
    plain = fit(mdp, "factored", stats, seed=2)
    off = fit(mdp, "factored", stats, seed=2, previous=previous, warm_start=False)
    assert off.monitor_.history == plain.monitor_.history
    assert off.start_ == "initialisation" and off.n_iter_total_ == plain.n_iter_


def test_a_warm_start_from_another_model_is_refused(mdp):
    states, observer = walks(mdp, 300, seed=6)
    stats = with_mentor(observer, states)
    unfactored = fit(mdp, "unfactored", stats, seed=0)
    with pytest.raises(ValueError, match="another model"):
        fit(mdp, "factored", stats, seed=0, previous=unfactored)


def test_a_warm_start_recovers_the_truth_a_bad_start_misses(mdp):
    """From the true (pi, tau), EM on enough data ends at least as high as any random start:
    the warm fit must keep that end, whatever its fresh start finds."""
    states, observer = walks(mdp, 4000, seed=7)
    stats = with_mentor(observer, states)
    truth = fit(mdp, "factored", stats, seed=0, n_iter=0)   # an estimator to carry the truth
    policy = value_iteration(mdp)[2]
    truth.pi_ = np.full_like(truth.pi_, 1e-3)
    truth.pi_[np.arange(mdp.n_states), policy] = 1 - 3e-3
    location = mdp.factoring().location_of_state
    full = mdp.transition_matrix()
    dense = np.zeros((mdp.factoring().n_locations, mdp.n_actions, mdp.factoring().n_locations))
    for loc in range(dense.shape[0]):        # with no flags held: the flags do not move tau
        np.add.at(dense[loc], (slice(None), location), full[mdp.encode(loc, 0)])
    dense = (dense + 1e-6) / (dense + 1e-6).sum(axis=2, keepdims=True)
    truth.tau_ = type(truth.tau_)(dense.shape[0], dense.shape[1], dense.shape[2],
                                  np.arange(dense.size), dense.ravel(),
                                  np.zeros(dense.shape[:2]))
    for seed in range(5):
        fresh = fit(mdp, "factored", stats, seed)
        warm = fit(mdp, "factored", stats, seed, previous=truth)
        assert warm.objective_ >= fresh.objective_
        assert np.mean(np.argmax(warm.pi_[states], axis=1) == policy[states]) >= \
            np.mean(np.argmax(fresh.pi_[states], axis=1) == policy[states])


@pytest.mark.parametrize("sensor_kind", ["exact", "cell"])
def test_the_observed_em_keeps_the_better_fit_too(mdp, sensor_kind):
    states, observer = walks(mdp, 1200, seed=8)
    sensor = ExactSensor(mdp.grid) if sensor_kind == "exact" else \
        CellNoise(mdp.grid, rho=0.1)
    rng = np.random.default_rng(3)
    observations = MentorObservations()
    for step, s in enumerate(states):
        observations.add(step, sensor.sample(s, rng), step == 0)
    options = dict(factoring=mdp.factoring(), learn_noise=sensor_kind == "cell")
    previous = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, random_state=50,
                                   **options).fit(observer, observations)
    # (with the cell sensor seed 5 keeps the fresh fit, 0 and 1 the warm one: both are checked)
    for seed in (0, 1, 5):
        fresh = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, random_state=seed,
                                    **options).fit(observer, observations)
        warm = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, random_state=seed,
                                   **options).fit(observer, observations, previous=previous)
        if warm.start_ == "initialisation":
            assert warm.monitor_.history == fresh.monitor_.history
            # the learned noise is the kept fit's, not the last one run
            assert warm.noise_ == fresh.noise_
        else:
            assert warm.objective_ > fresh.objective_
    if sensor_kind == "exact":
        # with the exact sensor the observed EM is today's, warm start included
        mentor = with_mentor(observer, states)
        today = fit(mdp, "factored", mentor, seed=0, previous=fit(mdp, "factored", mentor, 50))
        observed = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, random_state=0,
                                       factoring=mdp.factoring()).fit(
            observer, observations, previous=ObservedImitationEM(
                mdp.n_states, mdp.n_actions, sensor, random_state=50,
                factoring=mdp.factoring()).fit(observer, observations))
        assert observed.start_ == today.start_
        assert np.max(np.abs(observed.pi_ - today.pi_)) < 1e-9


def feed(learner, mdp, seed, steps):
    """``steps`` (first, last) of a mentor and a random observer, drawn from ``seed``."""
    policy = value_iteration(mdp)[2]
    rng = np.random.default_rng(seed)
    mentor, observer = GridEnvironment(mdp, rng), GridEnvironment(mdp, rng)
    for t in range(*steps):
        learner.observe_mentor(t, mentor.state if t == 0 else
                               mentor.step(int(policy[mentor.state]))[0], t == 0)
        action = int(rng.integers(mdp.n_actions))
        learner.observe_observer(t, observer.state if t == 0 else observer.step(action)[0],
                                 -1 if t == 0 else action, t == 0)


def learner(mdp):
    return ImitationLearner(mdp.n_states, mdp.n_actions, factoring=mdp.factoring(),
                            rng=np.random.default_rng(21))


def test_queued_fits_equal_fits_run_one_by_one(mdp):
    """The em_learner's worker runs a fit while the next is started (free mode); the batch
    protocol fits inline. Each fit must start from the one started before it either way."""
    inline, queued = learner(mdp), learner(mdp)
    feed(inline, mdp, 1, (0, 600))
    feed(queued, mdp, 1, (0, 600))
    # a replay, fed again from the same stream: the steps go on where they stopped
    reports = [inline.fit()]
    feed(inline, mdp, 2, (600, 1200))
    reports.append(inline.fit())
    first = queued.start_fit()
    feed(queued, mdp, 2, (600, 1200))
    second = queued.start_fit()
    with pytest.raises(RuntimeError, match="started before"):
        learner_copy = learner(mdp)
        feed(learner_copy, mdp, 1, (0, 600))
        learner_copy.start_fit()
        learner_copy.start_fit().run()
    queued_reports = [queued.finish_fit(job.run()) for job in (first, second)]
    assert [r.iterations for r in queued_reports] == [r.iterations for r in reports]
    assert np.array_equal(queued.pi_hat, inline.pi_hat)
    assert queued.model.monitor_.history == inline.model.monitor_.history


def test_the_first_fit_has_nothing_to_start_from(mdp):
    fresh = learner(mdp)
    feed(fresh, mdp, 1, (0, 400))
    job = fresh.start_fit()
    assert job.previous is None
    fresh.finish_fit(job.run())
    assert fresh.model.start_ == "initialisation"
    assert fresh.model.n_iter_total_ == fresh.model.n_iter_
    feed(fresh, mdp, 2, (400, 800))
    assert fresh.start_fit().previous is fresh.model
