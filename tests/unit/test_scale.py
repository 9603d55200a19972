"""Scale: the core's memory grows with the model (S x A x 3 outcomes), not with S^2 or S x L."""

import time
import tracemalloc

import numpy as np
import pytest

from benchmarks.bench_scale import random_map
from imitation_ros.control.exploration import EpsilonSchedule, ObserverPolicy
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import parse_map
from imitation_ros.domain.mdp import FlagWorldMDP, LocationFactoring
from imitation_ros.learning.evaluation import (
    TruthCache,
    dynamics_errors,
    phase_metrics,
    same_at_every_flag_set,
)
from imitation_ros.learning.learner import ImitationLearner

#: The heavy test's map: 1953 open cells and 9 flags, 999,936 states.
MILLION = (1953, 9)
#: Its budget for the peak of the numpy arrays and Python objects it allocates at once. The true
#: model is 12 M outcomes (about 200 MB as successor lists); the exact sparse solves of the
#: evaluation take their own memory besides (SuperLU's, which tracemalloc does not see), checked
#: against the process's peak resident set.
MILLION_TRACED_BUDGET = 2.5 * 2**30
MILLION_RSS_BUDGET = 3.5 * 2**30


@pytest.mark.parametrize("cells, flags", [(10, 0), (125, 3), (781, 7)])
def test_random_maps_have_the_size_asked_for(cells, flags):
    text = random_map(cells, flags, seed=cells)
    grid = parse_map(text)
    assert grid.n_locations == cells and grid.n_flags == flags
    assert random_map(cells, flags, seed=cells) == text != random_map(cells, flags, seed=1)


def _stream(mdp, mentor, learner, steps, seed=0):
    mentor_env = GridEnvironment(mdp, np.random.default_rng(seed))
    observer_env = GridEnvironment(mdp, np.random.default_rng(seed + 1))
    actions = np.random.default_rng(seed + 2).integers(mdp.n_actions, size=steps)
    learner.observe_mentor(0, mentor_env.state, episode_start=True)
    learner.observe_observer(0, observer_env.state, -1, episode_start=True)
    for t, action in enumerate(actions.tolist(), start=1):
        learner.observe_mentor(t, mentor_env.step(int(mentor.actions[mentor_env.state]))[0])
        learner.observe_observer(t, observer_env.step(action)[0], action)


def _traced_peak(function) -> int:
    tracemalloc.start()
    try:
        function()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_building_and_the_errors_take_memory_linear_in_the_states():
    # 64 times the states: the peak grows with S (a dense S x L table would grow 8 times more)
    peaks = {}
    for cells, flags in ((125, 3), (1000, 6)):
        text = random_map(cells, flags)

        def build_and_measure():
            mdp = FlagWorldMDP(parse_map(text))
            learner = ImitationLearner(mdp.n_states, mdp.n_actions, mdp.factoring())
            dynamics_errors(learner.model, mdp)

        peaks[cells << flags] = _traced_peak(build_and_measure)
    (small, small_peak), (large, large_peak) = sorted(peaks.items())
    assert large_peak / large < 2500          # bytes per state
    assert large_peak / small_peak < 1.5 * large / small


def test_a_fit_leaves_the_rows_without_evidence_at_the_prior():
    mdp = FlagWorldMDP(parse_map(random_map(125, 3)))
    mentor = Mentor.solve(mdp)
    learner = ImitationLearner(mdp.n_states, mdp.n_actions, mdp.factoring(),
                               rng=np.random.default_rng(0))
    _stream(mdp, mentor, learner, 300)
    learner.fit()
    unvisited = np.ones(mdp.n_states, bool)
    unvisited[learner.stats.mentor_visited_states()] = False
    assert unvisited.any() and (learner.pi_hat[unvisited] == 0.25).all()
    tau = learner.model.tau_
    rows = np.zeros(tau.default.size, bool)
    rows[np.unique(tau.keys // tau.n_outcomes)] = True
    assert (tau.default.ravel()[~rows] == 1.0 / tau.n_outcomes).all()


@pytest.mark.parametrize("cells, flags", [(40, 2), (125, 3)])
def test_factored_tau_errors_at_one_flag_set_are_those_at_every_state(cells, flags):
    mdp = FlagWorldMDP(parse_map(random_map(cells, flags, seed=cells)))
    mentor = Mentor.solve(mdp)
    learner = ImitationLearner(mdp.n_states, mdp.n_actions, mdp.factoring(),
                               rng=np.random.default_rng(0))
    _stream(mdp, mentor, learner, 400)
    learner.fit()
    truth = TruthCache(mdp)
    assert same_at_every_flag_set(mdp, mdp.factoring())
    np.testing.assert_array_equal(truth.dynamics_errors(learner.model),
                                  dynamics_errors(learner.model, mdp))
    # a CPT that is not the MDP's (a flag where the map has none): every state computed
    picked = mdp.factoring().picked.copy()
    picked[mdp.start_location] = 1
    wrong = LocationFactoring(mdp.n_masks, picked, mdp.goal_location)
    assert not same_at_every_flag_set(mdp, wrong)
    other = ImitationLearner(mdp.n_states, mdp.n_actions, wrong, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(truth.dynamics_errors(other.model),
                                  dynamics_errors(other.model, mdp))


def test_phase_metrics_with_a_kept_truth_are_those_of_a_fresh_one():
    mdp = FlagWorldMDP(parse_map(random_map(125, 3)))
    mentor = Mentor.solve(mdp)
    learner = ImitationLearner(mdp.n_states, mdp.n_actions, mdp.factoring(),
                               rng=np.random.default_rng(0))
    observer = ObserverPolicy(mdp.n_states, mdp.n_actions, EpsilonSchedule(), rng=None)
    truth = TruthCache(mdp)
    for steps in (100, 200, 300):
        _stream(mdp, mentor, learner, steps, seed=steps)
        learner.fit()
        observer.set_estimate(learner.pi_hat, steps)
        kept = phase_metrics(mdp, mentor, learner, observer, steps, truth=truth)
        assert kept == phase_metrics(mdp, mentor, learner, observer, steps)


def _rss_peak_bytes() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


@pytest.mark.heavy
@pytest.mark.timeout(600)
def test_a_million_states_build_solve_fit_and_evaluate_within_the_memory_budget():
    """The MDP, the mentor, one factored fit on a short stream and one evaluation at 999,936
    states. The mentor is solved to within 1.0 of optimal: value iteration's memory does not
    depend on its tolerance, its time does (the protocol's 1e-10 takes about 3,000 sweeps, two
    minutes here)."""
    text = random_map(*MILLION)
    try:
        with open("/proc/self/clear_refs", "w") as refs:
            refs.write("5")   # resets the peak resident set (Linux)
    except OSError:
        pytest.skip("the peak resident set cannot be reset here")
    rss_before = _rss_peak_bytes()
    started = time.perf_counter()

    def everything():
        mdp = FlagWorldMDP(parse_map(text, max_states=2_000_000))
        assert mdp.n_states == 999_936
        mentor = Mentor.solve(mdp, tol=1.0)
        learner = ImitationLearner(mdp.n_states, mdp.n_actions, mdp.factoring(),
                                   rng=np.random.default_rng(0))
        _stream(mdp, mentor, learner, 1000)
        report = learner.fit()
        observer = ObserverPolicy(mdp.n_states, mdp.n_actions, EpsilonSchedule(), rng=None)
        observer.set_estimate(learner.pi_hat, 1000)
        metrics = phase_metrics(mdp, mentor, learner, observer, 1000, iterations=report.iterations)
        assert 0 <= metrics.value_start_greedy and np.isfinite(metrics.tau_error)

    peak = _traced_peak(everything)
    assert peak < MILLION_TRACED_BUDGET, f"{peak / 2**30:.2f} GB traced"
    rss = _rss_peak_bytes()
    assert rss < MILLION_RSS_BUDGET, f"{rss / 2**30:.2f} GB resident (before: " \
                                     f"{rss_before / 2**30:.2f} GB)"
    print(f"999,936 states: {time.perf_counter() - started:.0f} s, {peak / 2**30:.2f} GB traced, "
          f"{rss / 2**30:.2f} GB resident at the peak")
