"""The compact policy (what learner/policy carries) is the dense one exactly, and the observer
acting around it draws what it drew around the dense array: the same greedy sets, the same
actions from the same random stream."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from imitation_ros.control.exploration import EpsilonSchedule, ObserverPolicy, greedy_sets
from imitation_ros.messages import CompactPolicy

N_ACTIONS = 4


def random_estimate(seed: int, n_states: int) -> np.ndarray:
    """Uniform rows, fitted ones, and ties (two actions at 0.5)."""
    rng = np.random.default_rng(seed)
    pi = np.full((n_states, N_ACTIONS), 1.0 / N_ACTIONS)
    fitted = rng.choice(n_states, n_states // 2, replace=False)
    pi[fitted] = rng.dirichlet(np.ones(N_ACTIONS), len(fitted))
    pi[fitted[: len(fitted) // 3]] = [0.5, 0.0, 0.5, 0.0]
    return pi


def reference_actions(pi: np.ndarray, epsilon: float, rng, states) -> list[int]:
    """Epsilon-greedy as the observer always drew it: every state's choices listed up front."""
    choices = [np.flatnonzero(row) for row in greedy_sets(pi)]
    out = []
    for state in states:
        if rng.random() < epsilon:
            out.append(int(rng.integers(N_ACTIONS)))
        else:
            c = choices[state]
            out.append(int(c[0] if len(c) == 1 else c[rng.integers(len(c))]))
    return out


@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 60))
def test_compact_is_the_dense_policy_exactly(seed, n_states):
    pi = random_estimate(seed, n_states)
    compact = CompactPolicy.of(pi)
    assert np.array_equal(compact.dense(), pi)
    assert np.array_equal(compact.states, np.flatnonzero((pi != 0.25).any(axis=1)))
    states = np.random.default_rng(seed).integers(0, n_states, 50)
    assert np.array_equal(compact.rows_at(states), pi[states])


@given(st.integers(0, 2 ** 32 - 1), st.integers(0, 20000))
def test_observer_draws_the_same_around_the_compact_policy(seed, steps_taken):
    n_states = 40
    pi = random_estimate(seed, n_states)
    states = np.random.default_rng(seed + 1).integers(0, n_states, 300)
    schedule = EpsilonSchedule()
    expected = reference_actions(pi, schedule(steps_taken), np.random.default_rng(seed), states)
    for estimate in (pi, CompactPolicy.of(pi)):
        observer = ObserverPolicy(n_states, N_ACTIONS, schedule, np.random.default_rng(seed))
        observer.set_estimate(estimate, steps_taken)
        assert np.array_equal(observer.greedy(), greedy_sets(pi))
        assert [observer.act(int(s)) for s in states] == expected
