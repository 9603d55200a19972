"""Every baseline learns a near-optimal policy on a small deterministic chain in bounded steps,
and the learners' building blocks do what they claim."""

import numpy as np
import pytest

from imitation_ros.baselines import BASELINES, make_agent
from imitation_ros.baselines.model import TabularModel
from imitation_ros.baselines.model_based import stack_models
from imitation_ros.control.mentor import Mentor
from imitation_ros.control.planning import deterministic_policy, evaluate_policy, value_iteration
from imitation_ros.domain.gridmap import flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from support.baseline_support import explore

#: A chain where the flag lies behind the start: the agent must discover that going west first
#: (two steps) pays more than walking straight to the goal.
CHAIN = "F.S..G\n"
STEPS = 6000


@pytest.fixture(scope="module")
def chain():
    mdp = FlagWorldMDP(parse_map(CHAIN), slip=0.0)
    return mdp, Mentor.solve(mdp)


def train(method, mdp, mentor, steps=STEPS, seed=0):
    agent = make_agent(method, mdp, np.random.default_rng(seed), mentor_actions=mentor.actions)
    return explore(agent, mdp, steps, seed=seed + 1, mentor=mentor)


@pytest.mark.parametrize("method", sorted(BASELINES))
def test_learns_a_near_optimal_policy_on_a_chain(chain, method):
    mdp, mentor = chain
    agent = train(method, mdp, mentor)
    greedy = deterministic_policy(agent.greedy_actions(), mdp.n_actions)
    value = evaluate_policy(mdp, greedy)[mdp.start_state]
    optimum = mentor.values[mdp.start_state]
    # walking straight to the goal (no flag) is worth 0: near-optimal means taking the flag
    assert value >= 0.95 * optimum, f"{method}: V(start) {value:.3f} of {optimum:.3f}"
    assert set(agent.hyperparameters) >= set(BASELINES[method][1]) - {"epsilon"}


def test_ties_are_broken_at_random_from_the_agents_own_stream(chain):
    mdp, mentor = chain
    picks = {make_agent("uniform", mdp, np.random.default_rng(s)).argmax(np.zeros(4))
             for s in range(30)}
    assert picks == {0, 1, 2, 3}


def test_stacked_models_solve_like_each_model_alone():
    mdp = FlagWorldMDP(parse_map("S.F\n.#G\n"), slip=0.2)
    other = FlagWorldMDP(parse_map("S.F\n.#G\n"), slip=0.0)
    values, _, _ = value_iteration(stack_models([mdp, other]), tol=1e-9)
    n = mdp.n_states
    assert np.allclose(values[:n], value_iteration(mdp, tol=1e-9)[0], atol=1e-7)
    assert np.allclose(values[n:], value_iteration(other, tol=1e-9)[0], atol=1e-7)


def test_policy_iteration_finds_the_optimum_from_any_start():
    mdp = FlagWorldMDP(flagworld(), slip=0.1)
    model = TabularModel(mdp.next_states, mdp.probs, mdp.rewards, mdp.gamma)
    v_star, q_star, _ = value_iteration(mdp, tol=1e-10)
    for start in (None, np.random.default_rng(0).integers(4, size=mdp.n_states)):
        values, q = model.solve(start)
        assert np.allclose(values, v_star, atol=1e-8) and np.allclose(q, q_star, atol=1e-8)


def test_unknown_method_and_bad_settings_are_rejected(chain):
    mdp, _ = chain
    with pytest.raises(ValueError, match="unknown baseline"):
        make_agent("nope", mdp, np.random.default_rng(0))
    with pytest.raises(ValueError):
        make_agent("epsilon_greedy", mdp, np.random.default_rng(0), alpha=0.0)
    with pytest.raises(ValueError):
        make_agent("bayes_vpi_mom", mdp, np.random.default_rng(0), prior_alpha=1.0)
    with pytest.raises(ValueError, match="mentor"):
        make_agent("mentor", mdp, np.random.default_rng(0))
