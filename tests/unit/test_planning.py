"""Value iteration and exact policy evaluation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import sparse
from scipy.sparse.linalg import spsolve

from imitation_ros.baselines.model import TabularModel
from imitation_ros.control.exploration import EpsilonSchedule, ObserverPolicy
from imitation_ros.control.planning import (
    PolicyEvaluator,
    deterministic_policy,
    evaluate_policy,
    q_values,
    value_iteration,
)
from imitation_ros.domain.gridmap import flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP, transition_operator
from support.strategies import map_texts

PROPERTY = settings(max_examples=25, deadline=None)


@pytest.fixture(scope="module")
def mdp():
    return FlagWorldMDP(flagworld())


def test_value_iteration_satisfies_bellman_optimality(mdp):
    values, q, policy = value_iteration(mdp, tol=1e-10)
    np.testing.assert_allclose(q_values(mdp, values).max(axis=1), values, atol=1e-9)
    assert (q[np.arange(mdp.n_states), policy] >= q.max(axis=1) - 1e-12).all()


def test_optimal_policy_evaluates_to_the_optimal_values(mdp):
    values, _, policy = value_iteration(mdp)
    exact = evaluate_policy(mdp, deterministic_policy(policy, mdp.n_actions))
    np.testing.assert_allclose(exact, values, atol=1e-8)


def test_exact_evaluation_matches_iterative_evaluation_for_stochastic_policies(mdp):
    rng = np.random.default_rng(0)
    policy = rng.dirichlet(np.ones(mdp.n_actions), size=mdp.n_states)
    exact = evaluate_policy(mdp, policy)
    dense = mdp.transition_matrix()
    p_pi = np.einsum("sa,sat->st", policy, dense)
    r_pi = (policy * mdp.rewards).sum(axis=1)
    v = np.zeros(mdp.n_states)
    for _ in range(5000):
        v = r_pi + mdp.gamma * p_pi @ v
    np.testing.assert_allclose(exact, v, atol=1e-6)


def test_mentor_collects_all_three_flags(mdp):
    values, _, policy = value_iteration(mdp)
    state, flags_at_goal = mdp.start_state, None
    for _ in range(200):   # follow the intended moves only
        state = int(mdp.next_states[state, policy[state], 0])
        if mdp.is_goal(state):
            flags_at_goal = mdp.decode(state)[1]
            break
    assert flags_at_goal == 0b111
    assert values[mdp.start_state] > 0


def test_bad_policies_are_refused(mdp):
    with pytest.raises(ValueError):
        evaluate_policy(mdp, np.ones((mdp.n_states, mdp.n_actions)))
    with pytest.raises(ValueError):
        evaluate_policy(mdp, np.ones((3, 4)) / 4)


def test_observer_policy_matrix_is_what_it_draws():
    pi_hat = np.array([[0.7, 0.1, 0.1, 0.1], [0.25, 0.25, 0.25, 0.25]])
    policy = ObserverPolicy(2, 4, EpsilonSchedule(start=0.3, end=0.3), np.random.default_rng(1))
    policy.set_estimate(pi_hat, steps_taken=0)
    draws = np.array([[policy.act(s) for _ in range(20000)] for s in range(2)])
    freq = np.stack([np.bincount(d, minlength=4) / d.size for d in draws])
    np.testing.assert_allclose(freq, policy.policy_matrix(), atol=0.015)
    np.testing.assert_allclose(policy.policy_matrix()[0], [0.775, 0.075, 0.075, 0.075])


def test_epsilon_schedule_decays_to_its_floor():
    schedule = EpsilonSchedule(start=1.0, end=0.05, half_life=100)
    assert schedule(0) == 1.0 and schedule(100) == pytest.approx(0.5)
    assert schedule(10_000) == 0.05
    with pytest.raises(ValueError):
        EpsilonSchedule(half_life=0)


def test_q_values_are_the_dense_bellman_backup(mdp):
    values = np.random.default_rng(1).random(mdp.n_states)
    expected = mdp.rewards + mdp.gamma * mdp.transition_matrix() @ values
    operator = transition_operator(mdp.next_states, mdp.probs)
    np.testing.assert_allclose(q_values(mdp, values), expected, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(q_values(mdp, values, operator), q_values(mdp, values))


def test_value_iteration_plans_on_any_model_of_the_layout(mdp):
    # a model with five listed outcomes per pair, two of them of probability 0
    model = TabularModel(np.concatenate([mdp.next_states, mdp.next_states[:, :, :2]], axis=2),
                         np.concatenate([mdp.probs, np.zeros_like(mdp.probs[:, :, :2])],
                                        axis=2), mdp.rewards, mdp.gamma)
    values, q, policy = value_iteration(model)
    expected_values, _, expected_policy = value_iteration(mdp)
    np.testing.assert_array_equal(policy, expected_policy)
    np.testing.assert_allclose(values, expected_values, rtol=0, atol=1e-12)


def _dense_values(mdp, policy):
    """V^pi by a dense solve of (I - gamma P_pi) V = r_pi (small maps)."""
    p_pi = np.einsum("sa,sat->st", policy, mdp.transition_matrix())
    return np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * p_pi,
                           (policy * mdp.rewards).sum(axis=1))


def _spsolve_values(mdp, policy):
    """V^pi by one spsolve of the whole system."""
    system = sparse.identity(mdp.n_states, format="csc") - mdp.gamma * mdp.policy_matrix(policy)
    return spsolve(system.tocsc(), (policy * mdp.rewards).sum(axis=1))


def _near_uniform(rng, mdp, n_changed):
    policy = np.full((mdp.n_states, mdp.n_actions), 1 / mdp.n_actions)
    changed = rng.choice(mdp.n_states, size=n_changed, replace=False)
    policy[changed] = rng.dirichlet(np.full(mdp.n_actions, 0.3), size=n_changed)
    return policy


@PROPERTY
@given(map_texts(max_side=5, max_flags=3), st.integers(0, 2**32 - 1))
def test_block_evaluation_is_the_exact_solution(text, seed):
    """By blocks of flag sets, reusing the LUs of unchanged blocks from policy to policy, the
    values are those of a dense solve and of spsolve on the whole system, to rounding."""
    mdp = FlagWorldMDP(parse_map(text))
    rng = np.random.default_rng(seed)
    evaluator = PolicyEvaluator(mdp)
    policies = [_near_uniform(rng, mdp, rng.integers(0, mdp.n_states + 1)) for _ in range(3)]
    policies.append(policies[0])      # a policy again: every block from its stored LU
    for pair in zip(policies, policies[1:]):
        together = evaluator.evaluate_many(list(pair))
        fresh = PolicyEvaluator(mdp).evaluate_many(list(pair))
        for policy, values, again in zip(pair, together, fresh):
            scale = 1 + np.max(np.abs(values))
            np.testing.assert_allclose(values, _dense_values(mdp, policy), rtol=0,
                                       atol=1e-11 * scale)
            np.testing.assert_allclose(values, _spsolve_values(mdp, policy), rtol=0,
                                       atol=1e-11 * scale)
            np.testing.assert_array_equal(values, again)


def test_blocks_are_reused_only_for_the_same_policy_rows(mdp):
    evaluator = PolicyEvaluator(mdp)
    policy = np.full((mdp.n_states, mdp.n_actions), 0.25)
    evaluator.evaluate(policy)
    kept = [systems[0] for systems in evaluator._systems]
    changed = policy.copy()
    changed[mdp.encode(3, 0b101)] = [0.7, 0.1, 0.1, 0.1]    # a state of the block 0b101
    together = evaluator.evaluate_many([policy, changed])
    systems = [[system for system in systems if all(system is not old for old in kept)]
               for systems in evaluator._systems]
    # only the block 0b101 (third from the top of eight) has a new system, for ``changed``
    assert [len(new) for new in systems] == [0, 0, 1, 0, 0, 0, 0, 0]
    np.testing.assert_allclose(together[1], _dense_values(mdp, changed), rtol=0, atol=1e-11)
    for values, fresh in zip(together, PolicyEvaluator(mdp).evaluate_many([policy, changed])):
        np.testing.assert_array_equal(values, fresh)


def test_blocks_that_transitions_do_not_respect_fall_back_to_one_solve(mdp):
    # labels against the flags (each state's block the complement of its mask): transitions
    # lead to lower blocks, and the evaluator solves the whole system instead
    policy = np.random.default_rng(2).dirichlet(np.ones(mdp.n_actions), size=mdp.n_states)
    wrong = (mdp.n_masks - 1 - np.arange(mdp.n_states) % mdp.n_masks, mdp.start_state)
    values = PolicyEvaluator(mdp, blocks=wrong).evaluate(policy)
    np.testing.assert_array_equal(values, _spsolve_values(mdp, policy))
    np.testing.assert_allclose(values, _dense_values(mdp, policy), rtol=0, atol=1e-11)


def test_a_model_of_the_layout_is_evaluated_by_one_solve(mdp):
    model = TabularModel(mdp.next_states, mdp.probs, mdp.rewards, mdp.gamma)
    policy = np.random.default_rng(3).dirichlet(np.ones(mdp.n_actions), size=mdp.n_states)
    np.testing.assert_array_equal(evaluate_policy(model, policy), _spsolve_values(model, policy))
