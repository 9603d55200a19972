"""Model-based learners: their models converge to the true dynamics on visited pairs; BCO's
inverse model recovers actions on deterministic moves."""

import numpy as np
import pytest

from imitation_ros.baselines import make_agent
from imitation_ros.baselines.model import DirichletModel
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from support.baseline_support import explore

ROOM = "S..\n.#F\n..G\n"


def l1_errors(model: DirichletModel, mdp: FlagWorldMDP, min_visits: int):
    """Per visited pair: sum over s' of |estimated - true tau|, for pairs tried >= min_visits."""
    truth = mdp.transition_matrix()
    estimate = np.zeros_like(truth)
    s, a, k = np.nonzero(model.counts)
    np.add.at(estimate, (s, a, model.successors[s, a, k]), model.transition_probs()[s, a, k])
    visited = model.visits >= min_visits
    return np.abs(estimate - truth).sum(axis=2)[visited], visited


def test_counts_converge_to_the_truth_on_flagworld():
    mdp = FlagWorldMDP(flagworld(), slip=0.1)
    model = DirichletModel(mdp.n_states, mdp.n_actions)
    env = GridEnvironment(mdp, np.random.default_rng(1))
    rng = np.random.default_rng(2)
    for _ in range(30_000):
        s, a = env.state, int(rng.integers(4))
        s_next, r = env.step(a)
        model.add(s, a, r, s_next)
    errors, visited = l1_errors(model, mdp, 100)
    assert visited.sum() >= 10
    assert errors.mean() < 0.1 and errors.max() < 0.3
    # the posterior mean is the same estimate, shrunk a little towards uniform
    dense = model.posterior_mean()[visited]
    assert np.abs(dense - mdp.transition_matrix()[visited]).sum(axis=1).mean() < 0.1
    assert np.allclose(model.mean_reward()[model.visits > 0],
                       mdp.rewards[model.visits > 0])


@pytest.mark.parametrize("method", ["prioritized_sweeping", "rmax", "psrl", "model_based_bayes",
                                    "implicit_imitation"])
def test_agents_models_converge_on_visited_pairs(method):
    mdp = FlagWorldMDP(parse_map(ROOM), slip=0.2)
    mentor = Mentor.solve(mdp)
    agent = explore(make_agent(method, mdp, np.random.default_rng(3),
                               mentor_actions=mentor.actions), mdp, 4000, mentor=mentor)
    model = agent.own if method == "implicit_imitation" else agent.model
    errors, visited = l1_errors(model, mdp, 100)
    assert visited.sum() >= 5, f"{method} tried too few pairs 100 times"
    assert errors.mean() < 0.15 and errors.max() < 0.4


def test_posterior_samples_concentrate_on_the_counts():
    mdp = FlagWorldMDP(parse_map(ROOM), slip=0.2)
    model = DirichletModel(mdp.n_states, mdp.n_actions, prior_count=0.01)
    env = GridEnvironment(mdp, np.random.default_rng(4))
    rng = np.random.default_rng(5)
    for _ in range(5000):
        s, a = env.state, int(rng.integers(4))
        s_next, r = env.step(a)
        model.add(s, a, r, s_next)
    samples = [model.sample(np.random.default_rng(i), mdp.gamma) for i in range(300)]
    mean_probs = np.mean([m.probs[:, :, :model.counts.shape[2]] for m in samples], axis=0)
    expected = (model.counts + model.prior_count) / (
        model.visits + model.prior_count * mdp.n_states)[:, :, None]
    listed = np.arange(model.counts.shape[2])[None, None, :] < model.n_successors[:, :, None]
    assert np.allclose(mean_probs[listed], expected[listed], atol=0.02)
    # tried pairs keep their observed (deterministic) reward; untried ones draw from the prior
    tried = model.visits > 0
    assert all(np.array_equal(m.rewards[tried], model.mean_reward()[tried]) for m in samples[:5])
    # an untried pair is a self-loop in every sample
    untried = np.argwhere(~tried)
    for s, a in untried[:5]:
        assert samples[0].next_states[s, a, -1] == s and samples[0].probs[s, a, -1] == 1.0


def test_bco_inverse_model_recovers_deterministic_actions():
    mdp = FlagWorldMDP(flagworld(), slip=0.0)
    mentor = Mentor.solve(mdp)
    bco = explore(make_agent("bco", mdp, np.random.default_rng(6)), mdp, 5000, mentor=mentor)
    checked = 0
    for s, a in zip(*np.nonzero(bco.own.visits)):
        s_next = int(mdp.next_states[s, a, 0])
        # a move is identifiable when no other action leads from s to the same state
        if np.sum(mdp.next_states[s, :, 0] == s_next) == 1:
            assert bco.infer_action(int(s), s_next) == a
            checked += 1
    assert checked > 100
    assert bco.infer_action(mdp.start_state, mdp.start_state + 8 * 20) is None


def test_bco_clones_the_mentor_where_it_has_labels():
    mdp = FlagWorldMDP(flagworld(), slip=0.0)
    mentor = Mentor.solve(mdp)
    bco = explore(make_agent("bco", mdp, np.random.default_rng(7)), mdp, 5000, mentor=mentor)
    labelled = bco.policy_actions >= 0
    assert labelled.sum() > 10
    # on deterministic moves every label is right except where moves are not identifiable
    agree = bco.policy_actions[labelled] == mentor.actions[labelled]
    assert agree.mean() > 0.9
