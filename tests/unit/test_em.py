"""EM on the imitation DBN: monotone objective, recovery, factoring, estimator behaviour."""

import dataclasses

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from imitation_ros.config import ProtocolConfig
from imitation_ros.control.planning import value_iteration
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP, LocationFactoring
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.em import ConvergenceMonitor, ImitationEM
from imitation_ros.learning.evaluation import dynamics_errors, policy_errors
from imitation_ros.learning.learner import (
    Admission,
    Held,
    ImitationLearner,
    StreamState,
    StreamTracker,
)
from imitation_ros.learning.statistics import TransitionCounts

SMALL_MAP = "S..#\n.#F.\n...G\n"


def simulate(mdp, t, seed, observer_ratio=1.0):
    """Mentor transitions under the optimal policy and a uniformly random observer."""
    _, _, policy = value_iteration(mdp)
    rng = np.random.default_rng(seed)
    stats = TransitionCounts(mdp.n_states, mdp.n_actions)
    mentor, observer = GridEnvironment(mdp, rng), GridEnvironment(mdp, rng)
    for _ in range(t):
        s = mentor.state
        stats.add_mentor(s, mentor.step(int(policy[s]))[0])
    for _ in range(int(t * observer_ratio)):
        s, a = observer.state, int(rng.integers(mdp.n_actions))
        stats.add_observer(s, a, observer.step(a)[0])
    return stats, policy


@pytest.mark.parametrize("map_text, t, seed", [
    (flagworld().text, 400, 0), (flagworld().text, 2000, 1), (SMALL_MAP, 300, 2),
    ("S.F\n.#.\nF.G\n", 800, 3)])
@pytest.mark.parametrize("factored", [False, True])
def test_likelihood_never_decreases(map_text, t, seed, factored):
    mdp = FlagWorldMDP(parse_map(map_text))
    stats, _ = simulate(mdp, t, seed, observer_ratio=0.3)
    factoring = mdp.factoring() if factored else None
    # pure maximum likelihood: the incomplete-data log-likelihood itself is monotone
    ml = ImitationEM(mdp.n_states, 4, factoring, n_iter=60, tol=0, tau_prior=0, pi_prior=0,
                     random_state=seed).fit(stats)
    assert np.all(np.diff(ml.monitor_.history) >= -1e-9 * abs(ml.monitor_.history[-1]))
    assert ml.monitor_.history[-1] > ml.monitor_.history[0]
    # with Dirichlet priors, the log posterior is
    mapem = ImitationEM(mdp.n_states, 4, factoring, n_iter=60, tol=0, random_state=seed).fit(stats)
    assert np.all(np.diff(mapem.monitor_.history) >= -1e-9 * abs(mapem.monitor_.history[-1]))


def test_score_is_the_fitted_log_likelihood():
    mdp = FlagWorldMDP(flagworld())
    stats, _ = simulate(mdp, 500, 4)
    for factoring in (None, mdp.factoring()):
        model = ImitationEM(mdp.n_states, 4, factoring, random_state=0).fit(stats)
        assert model.score(stats) == pytest.approx(model.log_likelihood_, rel=1e-12)


def test_a_fit_does_not_depend_on_the_blas_thread_count():
    """A sum of more than 10^4 terms is one BLAS splits between its threads when np.dot does it:
    20,000 mentor pairs here, so the log-likelihood, and with it where EM stops, would follow
    the thread count in its last bits."""
    rng = np.random.default_rng(3)
    S, A = 2000, 4
    stats = TransitionCounts(S, A)
    for s, s_next in rng.integers(S, size=(20_000, 2)):
        stats.add_mentor(s, s_next)
    for s, a, s_next in zip(rng.integers(S, size=5000), rng.integers(A, size=5000),
                            rng.integers(S, size=5000)):
        stats.add_observer(s, a, s_next)
    fits = []
    for threads in (1, 2):
        with threadpool_limits(threads):
            model = ImitationEM(S, A, n_iter=5, tol=0, random_state=0).fit(stats)
            fits.append((model.monitor_.history, model.score(stats), model.pi_))
    assert fits[0][:2] == fits[1][:2] and np.array_equal(fits[0][2], fits[1][2])


def test_recovers_tau_and_pi_on_the_states_the_mentor_visits():
    mdp = FlagWorldMDP(parse_map(SMALL_MAP))
    stats, policy = simulate(mdp, 20_000, 5, observer_ratio=1.0)
    ms, _, mc = stats.mentor_arrays()
    visits = np.bincount(ms, weights=mc, minlength=mdp.n_states)
    # the mentor's action is identifiable only where no other action has the same dynamics
    # (from the goal, for one, every action leads to the start)
    dense = mdp.transition_matrix()
    mentor_rows = dense[np.arange(mdp.n_states), policy]
    distinct = np.array([all(np.abs(dense[s, a] - mentor_rows[s]).sum() > 0.5
                             for a in range(4) if a != policy[s]) for s in range(mdp.n_states)])
    often = (visits >= 200) & distinct
    assert often.sum() >= 4
    truth = np.eye(4)[policy]
    for factoring in (None, mdp.factoring()):
        model = ImitationEM(mdp.n_states, 4, factoring, random_state=1).fit(stats)
        assert policy_errors(model.pi_, truth)[often].max() < 0.1
        tau_err = dynamics_errors(model, mdp)
        assert tau_err[often, policy[often]].max() < 0.1


def test_factored_tau_error_falls_faster_than_unfactored():
    config = ProtocolConfig(t_max=1000)
    for run in range(3):
        errors = {m: ImitationRun(config, m, run).run_all()[-1].tau_error
                  for m in ("unfactored", "factored")}
        assert errors["factored"] < 0.5 * errors["unfactored"]


def test_no_data_gives_uniform_parameters():
    mdp = FlagWorldMDP(flagworld())
    for factoring, n_out in ((None, mdp.n_states), (mdp.factoring(), mdp.n_locations)):
        model = ImitationEM(mdp.n_states, 4, factoring).fit(TransitionCounts(mdp.n_states, 4))
        np.testing.assert_allclose(model.pi_, 0.25)
        np.testing.assert_allclose(model.tau_.dense(), 1.0 / n_out)
    truth = np.eye(4)[value_iteration(mdp)[2]]
    assert policy_errors(model.pi_, truth).mean() == pytest.approx(1.5)


def test_parameters_stay_normalised():
    mdp = FlagWorldMDP(flagworld())
    stats, _ = simulate(mdp, 1000, 6)
    for factoring in (None, mdp.factoring()):
        model = ImitationEM(mdp.n_states, 4, factoring, random_state=2).fit(stats)
        np.testing.assert_allclose(model.pi_.sum(axis=1), 1.0)
        np.testing.assert_allclose(model.tau_.dense().sum(axis=2), 1.0)
        s = np.arange(mdp.n_states)
        full = np.stack([model.state_transition_probs(np.repeat(s, mdp.n_states), a,
                                                      np.tile(s, mdp.n_states))
                         for a in range(4)], axis=1).reshape(mdp.n_states, mdp.n_states, 4)
        np.testing.assert_allclose(full.sum(axis=1), 1.0)


def test_fit_does_not_depend_on_arrival_order():
    mdp = FlagWorldMDP(flagworld())
    stats, _ = simulate(mdp, 800, 7)
    ms, mns, mc = stats.mentor_arrays()
    os_, oa, ons, oc = stats.observer_arrays()
    reordered = TransitionCounts(mdp.n_states, 4)
    for i in np.random.default_rng(0).permutation(len(ms)):
        reordered.add_mentor(ms[i], mns[i], mc[i])
    for i in np.random.default_rng(1).permutation(len(os_))[::-1]:
        reordered.add_observer(os_[i], oa[i], ons[i], oc[i])
    a = ImitationEM(mdp.n_states, 4, random_state=3).fit(stats)
    b = ImitationEM(mdp.n_states, 4, random_state=3).fit(reordered)
    np.testing.assert_array_equal(a.pi_, b.pi_)
    np.testing.assert_array_equal(a.tau_.values, b.tau_.values)


def test_fit_reports_iterations_and_convergence():
    mdp = FlagWorldMDP(flagworld())
    stats, _ = simulate(mdp, 600, 8)
    model = ImitationEM(mdp.n_states, 4, n_iter=500, tol=1e-4, random_state=0).fit(stats)
    assert model.converged_ and 0 < model.n_iter_ < 500
    capped = ImitationEM(mdp.n_states, 4, n_iter=3, tol=0, random_state=0).fit(stats)
    assert capped.n_iter_ == 3 and not capped.converged_


@pytest.mark.parametrize("kwargs", [{"n_iter": -1}, {"tol": -1}, {"tau_prior": -0.1},
                                    {"init": "warm"}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        ImitationEM(10, 4, **kwargs)


def test_counts_for_another_model_are_refused():
    with pytest.raises(ValueError, match="counts are for"):
        ImitationEM(10, 4).fit(TransitionCounts(11, 4))


def test_learner_forms_no_transition_across_gaps_or_episode_starts():
    learner = ImitationLearner(10, 4, rng=np.random.default_rng(0))
    for step, state, start in [(0, 1, True), (1, 2, False), (3, 4, False), (4, 5, False),
                               (6, 6, True)]:
        assert learner.observe_mentor(step, state, start).accepted
    # a restart counting from 0 again is held until its next step confirms it
    assert learner.observe_mentor(0, 7, True) == Admission("unconfirmed_restart")
    assert learner.observe_mentor(1, 8) == Admission(previous=7, resumed=True)
    ms, mns, _ = learner.stats.mentor_arrays()
    assert sorted(zip(ms.tolist(), mns.tolist())) == [(1, 2), (4, 5), (7, 8)]
    assert learner.mentor_stream.gaps == 1 and learner.mentor_stream.lost_steps == 1
    assert learner.mentor_stream.episodes == 3 and not learner.rejected
    assert learner.observe_mentor(1, 3) == Admission("repeated_step")
    assert learner.observe_mentor(0, 3) == Admission("backwards_step")
    assert learner.observe_mentor(2, 99) == Admission("state_out_of_range")
    assert learner.observe_observer(0, 1, -1, episode_start=True) == Admission()
    assert learner.observe_observer(1, 2, 7) == Admission("action_out_of_range")
    assert learner.observe_observer(1, 2, 3) == Admission(previous=1)
    assert learner.stats.observer_arrays()[1].tolist() == [3]
    assert learner.rejected["mentor_repeated_step"] == 1


def test_learner_refuses_transitions_the_factoring_forbids():
    mdp = FlagWorldMDP(flagworld())
    learner = ImitationLearner(mdp.n_states, 4, factoring=mdp.factoring())
    start = mdp.start_state
    assert learner.observe_mentor(0, start, True) == Admission()
    # a flag bit appearing away from its flag's cell is impossible
    assert learner.observe_mentor(1, start + 0b010) == Admission("impossible_transition")


def test_monitor_counts_iterations_after_the_initial_objective():
    monitor = ConvergenceMonitor(tol=1e-3, n_iter=10)
    monitor.report(-10.0)                       # the initial parameters: no iteration yet
    assert (monitor.iter, monitor.converged, monitor.done) == (0, False, False)
    monitor.report(-5.0)
    monitor.report(-4.0)
    assert (monitor.iter, monitor.converged, monitor.done) == (2, False, False)
    monitor.report(-4.0)                        # no improvement: converged before n_iter
    assert (monitor.iter, monitor.converged, monitor.done) == (3, True, True)
    capped = ConvergenceMonitor(tol=0, n_iter=1)
    capped.report(-10.0)
    capped.report(-5.0)
    assert (capped.iter, capped.converged, capped.done) == (1, False, True)


@pytest.mark.parametrize("n_iter, tol", [(0, 0), (1, 0), (7, 0), (500, 1e-4)])
def test_fit_runs_the_iterations_its_monitor_counts(n_iter, tol):
    mdp = FlagWorldMDP(flagworld())
    stats, _ = simulate(mdp, 300, 9)
    model = ImitationEM(mdp.n_states, 4, n_iter=n_iter, tol=tol, random_state=0).fit(stats)
    assert model.n_iter_ == model.monitor_.iter == len(model.monitor_.history) - 1
    assert model.converged_ == model.monitor_.converged
    assert (model.n_iter_ == n_iter) if tol == 0 else (model.n_iter_ < n_iter)


def test_em_state_moves_a_fit_to_another_estimator():
    mdp = FlagWorldMDP(flagworld())
    stats, _ = simulate(mdp, 500, 10)
    for factoring in (None, mdp.factoring()):
        fitted = ImitationEM(mdp.n_states, 4, factoring, random_state=4).fit(stats)
        state = fitted.to_state()
        loaded = ImitationEM(mdp.n_states, 4, factoring).load_state(state)
        assert_same_state(loaded.to_state(), state)
        assert loaded.score(stats) == fitted.score(stats)
        np.testing.assert_array_equal(loaded.state_transition_probs([0, 1], [2, 3], [1, 0]),
                                      fitted.state_transition_probs([0, 1], [2, 3], [1, 0]))
        assert loaded.monitor_.history == fitted.monitor_.history
        state.pi[:] = 0.0                       # the state is a copy, not the fit itself
        assert fitted.pi_.sum() == pytest.approx(mdp.n_states)


def assert_same_state(a, b):
    """Two states (dataclasses of arrays, plain values and nested states) are identical."""
    assert type(a) is type(b)
    for name, value in vars(a).items():
        other = getattr(b, name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, other)
        elif hasattr(value, "__dataclass_fields__") and not isinstance(value, LocationFactoring):
            assert_same_state(value, other)
        elif isinstance(value, dict) and any(isinstance(v, np.ndarray) for v in value.values()):
            assert value.keys() == other.keys()
            for key in value:
                np.testing.assert_array_equal(value[key], other[key])
        else:
            assert value == other, name


@pytest.mark.parametrize("change, problem", [
    ({"pi": np.full((3, 4), 0.25)}, "policy"),
    ({"n_iter": 1}, "iteration count"),
    ({"converged": False}, "convergence"),
    ({"history": ()}, "history"),
])
def test_em_state_that_does_not_fit_is_refused_and_changes_nothing(change, problem):
    mdp = FlagWorldMDP(flagworld())
    stats, _ = simulate(mdp, 200, 11)
    state = ImitationEM(mdp.n_states, 4, tol=1e-4, random_state=5).fit(stats).to_state()
    assert state.converged and state.n_iter > 1
    target = ImitationEM(mdp.n_states, 4, tol=1e-4).fit(TransitionCounts(mdp.n_states, 4))
    before = target.to_state()
    with pytest.raises(ValueError, match=problem):
        target.load_state(dataclasses.replace(state, **change))
    assert_same_state(target.to_state(), before)


def test_bad_dynamics_in_an_em_state_are_refused():
    mdp = FlagWorldMDP(flagworld())
    state = ImitationEM(mdp.n_states, 4).fit(TransitionCounts(mdp.n_states, 4)).to_state()
    model = ImitationEM(mdp.n_states, 4, factoring=mdp.factoring())
    with pytest.raises(ValueError, match="dynamics must be"):   # over states, not locations
        model.load_state(state)
    tau = state.tau
    unsorted = dataclasses.replace(tau, keys=np.array([5, 3]), values=np.array([0.5, 0.5]))
    with pytest.raises(ValueError, match="keys are malformed"):
        ImitationEM(mdp.n_states, 4).load_state(dataclasses.replace(state, tau=unsorted))


def learner_with_data(mdp, factoring, seed=0):
    """A learner fed 150 steps of a mentor and a random observer (with a gap and a rejection),
    and the two environments, to go on from."""
    learner = ImitationLearner(mdp.n_states, 4, factoring=factoring,
                               rng=np.random.default_rng(seed), n_iter=40)
    policy = value_iteration(mdp)[2]
    rng = np.random.default_rng(12)
    mentor, observer = GridEnvironment(mdp, rng), GridEnvironment(mdp, rng)
    learner.observe_mentor(0, mentor.state, True)
    learner.observe_observer(0, observer.state, -1, True)
    for t in range(1, 150):
        learner.observe_mentor(t, mentor.step(int(policy[mentor.state]))[0])
        action = int(rng.integers(4))
        learner.observe_observer(t + (t > 100), observer.step(action)[0], action)  # one gap
    learner.observe_mentor(3, 0)                # a rejection
    return learner, mentor, observer


@pytest.mark.parametrize("factored", [False, True])
def test_learner_state_round_trip_continues_with_identical_fits(factored):
    mdp = FlagWorldMDP(flagworld())
    factoring = mdp.factoring() if factored else None
    original, mentor, _ = learner_with_data(mdp, factoring)
    original.fit()
    state = original.to_state()
    restored = ImitationLearner(mdp.n_states, 4, factoring=factoring,
                                rng=np.random.default_rng(99), n_iter=40)
    restored.load_state(state)
    assert_same_state(restored.to_state(), state)
    assert restored.rejected == original.rejected and restored.fits == 1
    for learner in (original, restored):       # the same next message, the same next fit
        learner.observe_mentor(150, mentor.state)
        learner.fit()
    assert_same_state(untimed(restored.to_state()), untimed(original.to_state()))
    assert restored.model.monitor_.history == original.model.monitor_.history
    # the state was a copy: it still holds what the learner knew then
    assert state.fits == 1
    assert TransitionCounts.from_arrays(state.counts).n_mentor == original.stats.n_mentor - 1


def untimed(state):
    """``state`` but for how long its fit took."""
    return dataclasses.replace(state, model=dataclasses.replace(state.model, fit_seconds=0.0))


@pytest.mark.parametrize("change, problem", [
    (lambda s: {"settings": {**s.settings, "em.n_iter": 41}}, "other settings"),
    (lambda s: {"counts": {**s.counts, "shape": np.array([3, 4])}}, "counts"),
    (lambda s: {"mentor_stream": dataclasses.replace(s.mentor_stream, last_payload=None)},
     "mentor stream state is inconsistent"),
    (lambda s: {"observer_stream": dataclasses.replace(s.observer_stream, gaps=-1)},
     "observer stream state is out of range"),
    (lambda s: {"rng": {**s.rng, "bit_generator": "MT19937"}}, "random stream"),
    (lambda s: {"model": dataclasses.replace(s.model, n_iter=s.model.n_iter + 1)},
     "iteration count"),
    (lambda s: {"rejected": {"mentor_repeated_step": -1}}, "rejection counters"),
    (lambda s: {"fits": 1.5}, "fit count"),
    (lambda s: {"model": dataclasses.replace(s.model, pi=s.model.pi * 2)},
     "policy is not a distribution"),
    (lambda s: {"model": dataclasses.replace(s.model, pi=-s.model.pi)},
     "policy is not a distribution"),
    (lambda s: {"model": dataclasses.replace(s.model, tau=dataclasses.replace(
        s.model.tau, default=np.full_like(s.model.tau.default, np.nan)))},
     "dynamics are not a distribution"),
    (lambda s: {"mentor_stream": dataclasses.replace(s.mentor_stream, last_step=10 ** 15)},
     "beyond the horizon"),
])
def test_learner_state_that_does_not_fit_is_refused_and_changes_nothing(change, problem):
    mdp = FlagWorldMDP(flagworld())
    state = learner_with_data(mdp, None, seed=1)[0].to_state()
    target = learner_with_data(mdp, None, seed=2)[0]
    before = target.to_state()
    with pytest.raises(ValueError, match=problem):
        target.load_state(dataclasses.replace(state, **change(state)))
    assert_same_state(target.to_state(), before)


def test_admissions_tell_rejections_starts_transitions_and_gaps_apart():
    learner = ImitationLearner(10, 4, rng=np.random.default_rng(0))
    start = learner.observe_mentor(0, 1, True)
    joined = learner.observe_mentor(1, 2)
    gap = learner.observe_mentor(3, 4)
    repeat = learner.observe_mentor(3, 5)
    assert (start, joined, gap) == (Admission(), Admission(previous=1), Admission())
    assert start.accepted and joined.accepted and gap.accepted
    assert repeat == Admission("repeated_step") and not repeat.accepted
    assert repeat.previous is None
    assert learner.observe_observer(0, 3, -1, True) == Admission()
    assert learner.observe_observer(1, 6, 2) == Admission(previous=3)
    assert learner.observe_observer(2, 6, 9) == Admission("action_out_of_range")


def test_a_forged_step_beyond_the_horizon_is_never_adopted():
    learner = ImitationLearner(10, 4, rng=np.random.default_rng(0), max_step_jump=100)
    assert learner.observe_mentor(101, 1, True) == Admission("step_jump")   # ahead of 0
    assert learner.observe_mentor(0, 1, True).accepted
    for forged in ((10 ** 15, 3, False), (10 ** 15, 3, True), (101, 3, False)):
        assert learner.observe_mentor(*forged) == Admission("step_jump")
    assert learner.observe_mentor(1, 2) == Admission(previous=1)    # the real stream goes on
    assert learner.observe_mentor(101, 3) == Admission()            # within the horizon: a gap
    assert learner.rejected == {"mentor_step_jump": 4}
    assert learner.mentor_stream.to_state() == StreamState(101, 3, 1, 99, 1, jumped_from=1)


def test_a_forged_step_within_the_horizon_costs_one_transition():
    learner = ImitationLearner(10, 4, rng=np.random.default_rng(0))
    real = [(step, step % 10) for step in range(12)]
    for step, state in real[:5]:
        learner.observe_mentor(step, state, step == 0)
    assert learner.observe_mentor(5000, 9) == Admission()           # forged: a gap
    assert learner.observe_mentor(*real[5]) == Admission("backwards_step")   # held: inside it
    assert learner.observe_mentor(*real[6]) == Admission(previous=5, resumed=True)
    for step, state in real[7:]:
        assert learner.observe_mentor(step, state).accepted
    ms, mns, _ = learner.stats.mentor_arrays()
    expected = {(s, s_next) for (_, s), (_, s_next) in zip(real, real[1:])} - {(4, 5)}
    assert set(zip(ms.tolist(), mns.tolist())) == expected and not learner.rejected


def test_a_forged_restart_is_dropped_when_the_stream_goes_on():
    learner = ImitationLearner(10, 4, rng=np.random.default_rng(0))
    for step in range(5):
        learner.observe_mentor(step, step, step == 0)
    assert learner.observe_mentor(0, 9, True) == Admission("unconfirmed_restart")
    assert learner.observe_mentor(5, 5) == Admission(previous=4)
    assert learner.observe_mentor(1, 9) == Admission("backwards_step")   # confirms nothing now
    assert learner.rejected == {"mentor_unconfirmed_restart": 1, "mentor_backwards_step": 1}
    assert learner.mentor_stream.episodes == 1 and learner.stats.n_mentor == 5


def test_stream_state_round_trip_and_refusals():
    tracker = StreamTracker()
    for step, start in ((0, True), (1, False), (4, False)):
        tracker.admit(step, start, step + 10, lambda s, s_next: True)
    assert tracker.admit(2, False, 12, lambda s, s_next: True) == Admission("backwards_step")
    state = tracker.to_state()
    assert state == StreamState(4, 14, 1, 2, 1, jumped_from=1, held=Held(2, 12, False))
    assert vars(StreamTracker.from_state(state, 15, "mentor")) == vars(tracker)
    fresh = StreamTracker()
    assert vars(StreamTracker.from_state(fresh.to_state(), 15, "mentor")) == vars(fresh)
    for bad, problem in ((StreamState(4, None, 1, 2, 1), "inconsistent"),
                         (StreamState(4, 15, 1, 2, 1), "out of range"),
                         (StreamState(-2, 3, 1, 2, 1), "out of range"),
                         (StreamState(4, 14, 1, -2, 1), "out of range"),
                         (StreamState(4, 14, 1, 2, 1, jumped_from=4), "out of range"),
                         (StreamState(4, 14, 1, 2, 1, held=Held(5, 1, True)), "out of range")):
        with pytest.raises(ValueError, match=f"observer stream state is {problem}"):
            StreamTracker.from_state(bad, 15, "observer")
    # 3 transitions, 1 gap and 1 episode: at most 5 jumps of max_jump steps each
    for bad in (StreamState(51, 1, 1, 2, 1), StreamState(4, 14, 1, 10, 1)):
        with pytest.raises(ValueError, match="beyond the horizon"):
            StreamTracker.from_state(bad, 15, "mentor", max_jump=10, n_transitions=3)
    assert StreamTracker.from_state(StreamState(50, 1, 1, 9, 1), 15, "mentor", max_jump=10,
                                    n_transitions=3).last_step == 50
