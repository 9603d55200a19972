"""EM on the imitation DBN: monotone objective, recovery, factoring, estimator behaviour."""

import numpy as np
import pytest

from imitation_ros.config import ProtocolConfig
from imitation_ros.control.planning import value_iteration
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.evaluation import dynamics_errors, policy_errors
from imitation_ros.learning.learner import ImitationLearner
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
                               (0, 7, True), (1, 8, False)]:
        assert learner.observe_mentor(step, state, start) is None
    ms, mns, _ = learner.stats.mentor_arrays()
    assert sorted(zip(ms.tolist(), mns.tolist())) == [(1, 2), (4, 5), (7, 8)]
    assert learner.mentor_stream.gaps == 1 and learner.mentor_stream.lost_steps == 1
    assert learner.observe_mentor(1, 3) == "repeated_step"
    assert learner.observe_mentor(0, 3) == "backwards_step"
    assert learner.observe_mentor(2, 99) == "state_out_of_range"
    assert learner.observe_observer(0, 1, -1, episode_start=True) is None
    assert learner.observe_observer(1, 2, 7) == "action_out_of_range"
    assert learner.observe_observer(1, 2, 3) is None
    assert learner.stats.observer_arrays()[1].tolist() == [3]
    assert learner.rejected["mentor_repeated_step"] == 1


def test_learner_refuses_transitions_the_factoring_forbids():
    mdp = FlagWorldMDP(flagworld())
    learner = ImitationLearner(mdp.n_states, 4, factoring=mdp.factoring())
    start = mdp.start_state
    assert learner.observe_mentor(0, start, True) is None
    # a flag bit appearing away from its flag's cell is impossible
    assert learner.observe_mentor(1, start + 0b010) == "impossible_transition"
