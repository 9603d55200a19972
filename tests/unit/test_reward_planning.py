"""ParamImit+R: the planning MDP, its policy, what the learner hands it, and the protocol with it.
"""

from dataclasses import asdict

import numpy as np
import pytest

from imitation_ros.config import PlanSettings, ProtocolConfig
from imitation_ros.control.mentor import Mentor
from imitation_ros.control.planning import evaluate_policy, value_iteration
from imitation_ros.control.reward_planning import (
    GUIDE_RTOL,
    plan_policy,
    planning_model,
    reward_informed_policy,
)
from imitation_ros.domain.gridmap import parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.errors import UserError
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.learning.reward_informed import (
    RewardInformedPlanner,
    contradicted_rows,
    own_counts,
    successor_lists,
)

SMALL_MAP = "S.F\n..G\n"


def _chain(n=4):
    """A deterministic chain 0 -> 1 -> ... -> n-1: action 1 moves right, action 0 stays; the
    last state pays 1 and jumps back to 0."""
    next_states = np.zeros((n, 2, 1), dtype=np.int64)
    next_states[:, 0, 0] = np.arange(n)
    next_states[:, 1, 0] = np.minimum(np.arange(n) + 1, n - 1)
    next_states[n - 1, :, 0] = 0
    rewards = np.zeros((n, 2))
    rewards[n - 1] = 1.0
    return next_states, np.ones((n, 2, 1)), rewards


def test_planning_model_loops_optimistic_and_unknown_pairs():
    next_states, probs, rewards = _chain()
    known = np.ones((4, 2), bool)
    known[1, 0] = False                                  # unknown, off the support
    tried = np.ones((4, 2), bool)
    tried[2, 1] = False                                  # untried, on the support
    support = np.zeros((4, 2), bool)
    support[2, 1] = True
    model = planning_model(next_states, probs, rewards, known, tried, support, 0.9, r_max=5.0)
    assert model.next_states[2, 1, 0] == 2 and model.probs[2, 1, 0] == 1.0
    assert model.rewards[2, 1] == 5.0
    assert model.next_states[1, 0, 0] == 1 and model.rewards[1, 0] == 0.0
    assert model.next_states[0, 1, 0] == 1 and model.rewards[3, 0] == 1.0


def test_ties_follow_the_mentor_estimate_only_in_the_guided_states():
    """Nothing known at state 1: every action is worth 0 there. pi-hat^m's guess decides among
    the guided pairs (a state the mentor shows, a row the observer's data do not contradict),
    elsewhere the ties stay uniform."""
    next_states, probs, rewards = _chain()
    known = np.ones((4, 2), bool)
    known[1] = False
    everything = np.ones((4, 2), bool)
    nowhere = np.zeros((4, 2), bool)
    pi_hat = np.tile([0.9, 0.1], (4, 1))                 # guesses "stay" everywhere
    guided = np.ones((4, 2), bool)
    policy = reward_informed_policy(next_states, probs, rewards, known, everything, nowhere,
                                    pi_hat, 0.9, r_max=5.0, guided=guided)
    assert policy[1].tolist() == [1.0, 0.0]
    guided[1, 0] = False
    policy = reward_informed_policy(next_states, probs, rewards, known, everything, nowhere,
                                    pi_hat, 0.9, r_max=5.0, guided=guided)
    assert policy[1].tolist() == [0.5, 0.5]
    assert policy[2].tolist() == [0.0, 1.0]             # known: the plan decides, not the ties


def test_a_frozen_plan_keeps_the_mentors_action_within_the_guide_tolerance():
    """Two routes of nearly equal planned value: by default the plan's (noisy) best decides;
    with ``guide_rtol`` pi-hat^m's greedy action is kept where it is guided and within the
    tolerance of the best, and not where it is further off or not guided."""
    q = np.array([[10.0, 10.0 - 0.5 * GUIDE_RTOL * 11], [10.0, 10.0 - 2 * GUIDE_RTOL * 11],
                  [10.0, 10.0 - 0.5 * GUIDE_RTOL * 11]])
    pi_hat = np.tile([0.1, 0.9], (3, 1))                 # the mentor's estimate prefers action 1
    guided = np.array([[True, True], [True, True], [True, False]])
    assert plan_policy(q, pi_hat, guided).tolist() == [[1.0, 0.0]] * 3
    assert plan_policy(q, pi_hat, guided, guide_rtol=GUIDE_RTOL).tolist() == [
        [0.0, 1.0], [1.0, 0.0], [1.0, 0.0]]


def test_untried_rewards_off_the_support_count_as_zero():
    next_states, probs, rewards = _chain()
    tried = np.ones((4, 2), bool)
    tried[3] = False
    model = planning_model(next_states, probs, rewards, np.ones((4, 2), bool), tried,
                           np.zeros((4, 2), bool), 0.9, r_max=5.0)
    assert not model.rewards.any()


def test_with_everything_known_the_policy_is_optimal():
    next_states, probs, rewards = _chain()
    everything = np.ones((4, 2), bool)
    policy = reward_informed_policy(next_states, probs, rewards, everything, everything,
                                    np.zeros((4, 2), bool), np.full((4, 2), 0.5), 0.9, 1.0)
    np.testing.assert_array_equal(policy.argmax(axis=1)[:3], [1, 1, 1])


def test_an_untried_mentor_action_beats_a_known_small_reward():
    # state 0: action 0 stays and pays 0.1 (tried); action 1 (the mentor's, untried) is
    # optimistic: the observer tries it instead of settling for the known reward
    next_states = np.array([[[0], [1]], [[1], [1]]])
    rewards = np.array([[0.1, 0.0], [0.0, 0.0]])
    tried = np.array([[True, False], [True, True]])
    support = np.array([[False, True], [False, False]])
    pi_hat = np.array([[0.1, 0.9], [0.5, 0.5]])
    policy = reward_informed_policy(next_states, np.ones((2, 2, 1)), rewards,
                                    np.ones((2, 2), bool), tried, support, pi_hat, 0.9, 1.0)
    assert policy[0].argmax() == 1
    settled = reward_informed_policy(next_states, np.ones((2, 2, 1)), rewards,
                                     np.ones((2, 2), bool), tried, np.zeros((2, 2), bool),
                                     pi_hat, 0.9, 1.0)
    assert settled[0].argmax() == 0


def test_ties_go_to_the_mentor_estimate_then_uniform():
    q = np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 2.0]])
    pi_hat = np.array([[0.2, 0.7, 0.1], [0.1, 0.1, 0.8]])
    policy = plan_policy(q, pi_hat)
    np.testing.assert_allclose(policy, [[0, 1, 0], [0, 0, 1]])
    flat = plan_policy(q, np.array([[0.0, 0.0, 1.0], [1 / 3] * 3]))
    np.testing.assert_allclose(flat, [[0.5, 0.5, 0], [1 / 3] * 3])


def _fed_learner(mdp, factored, steps=3000, seed=0):
    """A learner fed the mentor's and a uniformly random observer's transitions, fitted."""
    rng = np.random.default_rng(seed)
    mentor = Mentor.solve(mdp)
    learner = ImitationLearner(mdp.n_states, mdp.n_actions,
                               factoring=mdp.factoring() if factored else None,
                               rng=np.random.default_rng(seed))
    s_m = s_o = mdp.start_state
    learner.observe_mentor(0, s_m, episode_start=True)
    learner.observe_observer(0, s_o, -1, episode_start=True)
    for t in range(1, steps + 1):
        s_m = mdp.sample_next(s_m, int(mentor.actions[s_m]), rng.random())
        learner.observe_mentor(t, s_m)
        a = int(rng.integers(mdp.n_actions))
        s_o = mdp.sample_next(s_o, a, rng.random())
        learner.observe_observer(t, s_o, a)
    learner.fit()
    return learner, mentor


@pytest.mark.parametrize("factored", [False, True])
def test_successor_lists_are_the_estimate_renormalised(factored):
    mdp = FlagWorldMDP(parse_map(SMALL_MAP))
    learner, _ = _fed_learner(mdp, factored, steps=800)
    next_states, probs = successor_lists(learner)
    np.testing.assert_allclose(probs.sum(axis=2), 1.0)
    s, a = np.indices(probs.shape[:2])
    s, a = np.broadcast_to(s[:, :, None], probs.shape), np.broadcast_to(a[:, :, None],
                                                                        probs.shape)
    listed = probs > 0
    estimate = learner.model.state_transition_probs(s[listed], a[listed], next_states[listed])
    # each listed outcome keeps its share of the row's listed mass
    ratio = probs[listed] / estimate
    rows = (s[listed] * mdp.n_actions + a[listed])
    for row in np.unique(rows):
        np.testing.assert_allclose(ratio[rows == row], ratio[rows == row][0], rtol=1e-9)


def test_own_rows_are_the_observers_counts():
    mdp = FlagWorldMDP(parse_map(SMALL_MAP))
    learner, _ = _fed_learner(mdp, False, steps=800)
    own = np.ones((mdp.n_states, mdp.n_actions), bool)
    next_states, probs = successor_lists(learner, own)
    os_, oa, ons, oc = learner.stats.observer_arrays()
    for s, a in {(int(x), int(y)) for x, y in zip(os_, oa)}:
        mask = (os_ == s) & (oa == a)
        expected = dict(zip(ons[mask].tolist(), (oc[mask] / oc[mask].sum()).tolist()))
        got = {int(n): p for n, p in zip(next_states[s, a], probs[s, a]) if p > 0}
        assert got == pytest.approx(expected)


@pytest.mark.parametrize("factored", [False, True])
def test_own_counts_count_every_observer_transition_once(factored):
    mdp = FlagWorldMDP(parse_map(SMALL_MAP))
    learner, _ = _fed_learner(mdp, factored, steps=500)
    own = own_counts(learner)
    context = mdp.factoring().location_of_state if factored else np.arange(mdp.n_states)
    _, first = np.unique(context, return_index=True)       # one state per row context
    assert own[first].sum() == pytest.approx(learner.stats.n_observer)
    os_, oa, _, oc = learner.stats.observer_arrays()
    s, a = int(os_[0]), int(oa[0])
    same_row = (context[os_] == context[s]) & (oa == a)
    assert own[s, a] == pytest.approx(oc[same_row].sum())


def _contradicted_reference(learner, own):
    """contradicted_rows by loops over the rows (unfactored: a row is a state and an action)."""
    os_, oa, ons, oc = learner.stats.observer_arrays()
    seen: dict[tuple[int, int], dict[int, float]] = {}
    for s, a, n, c in zip(os_, oa, ons, oc):
        seen.setdefault((int(s), int(a)), {}).setdefault(int(n), 0.0)
        seen[(int(s), int(a))][int(n)] += c
    tau = learner.model.tau_
    out = np.zeros(own.shape, bool)
    for (s, a), outcomes in seen.items():
        listed = [v for k, v in zip(tau.keys, tau.values) if k // tau.n_outcomes == s * 4 + a]
        frequent = [n for n, c in outcomes.items() if c == max(outcomes.values())]
        out[s, a] = not any(tau.prob(s, a, n) >= max(listed) * (1 - 1e-9) for n in frequent)
    return out & (own >= 1)


def test_contradicted_rows_are_the_tried_rows_whose_estimate_misses_what_was_seen():
    mdp = FlagWorldMDP(parse_map(SMALL_MAP))
    learner, _ = _fed_learner(mdp, False, steps=800)
    own = own_counts(learner)
    before = contradicted_rows(learner, own)
    assert (before == _contradicted_reference(learner, own)).all()
    # a row the estimate agrees with, seen 5 more times ending where tau-hat least expects
    s, a = map(int, np.argwhere((own >= 1) & ~before)[0])
    likely = learner.model.state_transition_probs(np.full(mdp.n_states, s),
                                                  np.full(mdp.n_states, a),
                                                  np.arange(mdp.n_states))
    unlikely = int(np.argmin(likely))
    for _ in range(int(own[s, a]) + 1):
        learner.stats.add_observer(s, a, unlikely)
    own = own_counts(learner)
    after = contradicted_rows(learner, own)
    assert after[s, a] and (after == _contradicted_reference(learner, own)).all()
    # the planner plans a known row on the observer's own counts, and pi-hat^m guides no tie
    # on a contradicted one
    inputs = RewardInformedPlanner(mdp.rewards, mdp.gamma, m_known=1.0).inputs(learner)
    assert inputs["known"][s, a] and not inputs["guided"][s, a]
    assert unlikely in inputs["next_states"][s, a][inputs["probs"][s, a] > 0.5]
    assert (inputs["guided"] <= inputs["known"] & ~after).all()


@pytest.mark.parametrize("factored", [False, True])
def test_with_enough_data_the_plan_is_as_good_as_the_mentor(factored):
    mdp = FlagWorldMDP(parse_map(SMALL_MAP))
    learner, mentor = _fed_learner(mdp, factored)
    planner = RewardInformedPlanner(mdp.rewards, mdp.gamma)
    policy = planner.policy(learner, explore=False)
    start = mdp.start_state
    assert evaluate_policy(mdp, policy)[start] >= 0.99 * mentor.values[start]
    # and the true optimum agrees
    assert value_iteration(mdp)[0][start] == pytest.approx(mentor.values[start])


def test_planner_checks_its_inputs():
    mdp = FlagWorldMDP(parse_map(SMALL_MAP))
    learner, _ = _fed_learner(mdp, False, steps=50)
    with pytest.raises(ValueError, match="rewards"):
        RewardInformedPlanner(np.zeros((2, 2)), 0.9).policy(learner)
    with pytest.raises(ValueError, match="m_known"):
        RewardInformedPlanner(mdp.rewards, 0.9, m_known=-1)


def test_protocol_runs_paramimit_r_and_freezes_without_optimism():
    config = ProtocolConfig(map_text=SMALL_MAP, t_max=1000, step=100).with_settings(
        {"observer_policy": "plan", "epsilon_end": 0.0, "epsilon_half_life": 200.0})
    assert config.plan == PlanSettings(policy="plan")
    run = ImitationRun(config, "factored")
    curve = run.run_all()
    run.freeze()
    mentor_value = curve[-1]
    start = run.mdp.start_state
    assert evaluate_policy(run.mdp, run.observer.policy_matrix())[start] >= \
        0.95 * run.mentor.values[start]
    assert mentor_value.converged
    # the same seed gives the same run
    again = ImitationRun(config, "factored")
    again.run_all()
    again.freeze()
    np.testing.assert_array_equal(again.observer.policy_matrix(), run.observer.policy_matrix())


def test_protocol_settings_by_name():
    config = ProtocolConfig().with_settings({"plan_known": 5.0, "em_n_iter": 10})
    assert config.plan.m_known == 5.0 and config.em.n_iter == 10
    assert ProtocolConfig.from_dict(config.to_dict()) == config
    with pytest.raises(UserError, match="not a protocol setting"):
        ProtocolConfig().with_settings({"nonsense": 1})
    with pytest.raises(UserError, match="observer_policy"):
        ProtocolConfig().with_settings({"observer_policy": "dream"})


def test_the_learner_session_publishes_the_plan_the_batch_observer_acts_around():
    """A sync LearnerSession fed a batch run's streams publishes, after each phase, the policy
    the batch observer got (the em_learner publishes session.policy() on learner/policy)."""
    from imitation_ros.learning.session import LearnerSession
    from imitation_ros.messages import Experience, MentorState

    config = ProtocolConfig(map_text=SMALL_MAP, t_max=300, step=100).with_settings(
        {"observer_policy": "plan"})
    run = ImitationRun(config, "unfactored")
    session = LearnerSession(run.mdp.n_states, run.mdp.n_actions, None, config.seed, 0,
                             config.step, "sync", asdict(config.em),
                             planner=config.plan.planner(run.mdp))
    session.mentor(MentorState(0, True, run.mentor_env.state))
    session.experience(Experience(0, True, run.observer_env.state, -1))
    for _ in range(config.t_max // config.step):
        for _ in range(config.step):
            run.t += 1
            state, _ = run.mentor_step()
            run.learner.observe_mentor(run.t, state)
            session.mentor(MentorState(run.t, False, state))
            state, action, _ = run.observer_step()
            run.learner.observe_observer(run.t, state, action)
            session.experience(Experience(run.t, False, state, action))
        run.learner.fit()
        policy = run.behaviour()
        run.observer.set_estimate(policy, steps_taken=run.t)
        assert session.fit_due()
        session.fit()
        np.testing.assert_array_equal(session.policy(), policy)
    plain = LearnerSession(run.mdp.n_states, run.mdp.n_actions, None, 0, 0, 100, "sync", {})
    np.testing.assert_array_equal(plain.policy(), plain.learner.pi_hat)
