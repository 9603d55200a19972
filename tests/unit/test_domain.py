"""Maps, the MDP's dynamics and rewards, the state encoding."""

import json

import numpy as np
import pytest

from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import MAX_STATES, MapError, flagworld, load_map, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP, LocationFactoring, transition_operator

N, E, S, W = range(4)


@pytest.fixture(scope="module")
def mdp():
    return FlagWorldMDP(flagworld())


def test_flagworld_layout(mdp):
    grid = mdp.grid
    assert grid.shape == (6, 7)
    assert grid.n_locations == 33 and grid.n_flags == 3 and grid.n_masks == 8
    assert grid.n_states == mdp.n_states == mdp.factoring().n_states == 264
    assert grid.start == (0, 0) and grid.goal == (0, 6)
    assert grid.flags == ((0, 2), (4, 6), (5, 0))


def test_rows_are_distributions(mdp):
    dense = mdp.transition_matrix()
    np.testing.assert_allclose(dense.sum(axis=2), 1.0)
    assert (dense >= 0).all()


def _dist(mdp, cell, mask, action):
    loc = mdp.grid.location_index()[cell]
    row = mdp.transition_matrix()[mdp.encode(loc, mask), action]
    return {(mdp.cell_of_state(s), mdp.decode(s)[1]): round(p, 12) for s in np.flatnonzero(row)
            for p in [row[s]]}


def test_slip_in_open_space(mdp):
    assert _dist(mdp, (2, 2), 0, N) == {((1, 2), 0): 0.9, ((2, 3), 0): 0.05, ((2, 1), 0): 0.05}


def test_corner_and_walls_keep_the_agent_in_place(mdp):
    # start (0,0): north and west are off the grid, east is a wall
    assert _dist(mdp, (0, 0), 0, N) == {((0, 0), 0): 1.0}
    assert _dist(mdp, (0, 0), 0, S) == {((1, 0), 0): 0.9, ((0, 0), 0): 0.1}


def test_flag_pickup_sets_its_bit(mdp):
    # (0,3) west into flag 0 at (0,2); slips go to the wall-less (1,3) or off the grid
    dist = _dist(mdp, (0, 3), 0b100, W)
    assert dist[((0, 2), 0b101)] == 0.9
    assert all(cell != (0, 2) or mask & 1 for (cell, mask) in dist)


def test_goal_resets_to_start_without_flags(mdp):
    for mask in range(8):
        for action in range(4):
            assert _dist(mdp, (0, 6), mask, action) == {((0, 0), 0): 1.0}


def test_reward_counts_flags_at_goal_only(mdp):
    goal = mdp.goal_location
    for mask in range(8):
        np.testing.assert_array_equal(mdp.rewards[mdp.encode(goal, mask)], bin(mask).count("1"))
    not_goal = np.asarray(mdp.decode(np.arange(mdp.n_states))[0]) != goal
    assert (mdp.rewards[not_goal] == 0).all()


def test_state_encoding_round_trips(mdp):
    for s in range(mdp.n_states):
        loc, mask = mdp.decode(s)
        assert mdp.encode(loc, mask) == s and 0 <= mask < 8


def test_slip_is_configurable():
    mdp = FlagWorldMDP(flagworld(), slip=0.3)
    assert _dist(mdp, (2, 2), 0, E) == {((2, 3), 0): 0.7, ((1, 2), 0): 0.15, ((3, 2), 0): 0.15}
    with pytest.raises(ValueError):
        FlagWorldMDP(flagworld(), slip=1.5)


def test_environment_follows_the_transition_probabilities(mdp):
    env = GridEnvironment(mdp, np.random.default_rng(3))
    state = mdp.encode(mdp.grid.location_index()[(2, 2)], 0)
    counts = {}
    for _ in range(4000):
        env.state = state
        nxt, _ = env.step(N)
        counts[nxt] = counts.get(nxt, 0) + 1
    row = mdp.transition_matrix()[state, N]
    for nxt, c in counts.items():
        assert abs(c / 4000 - row[nxt]) < 0.03


@pytest.mark.parametrize("n_flags", [0, 1, 6])
def test_other_maps_and_flag_counts(n_flags):
    cells = ["S", "."] + ["F"] * n_flags + [".", "G"]
    text = "".join(cells) + "\n" + "." * len(cells) + "\n"
    mdp = FlagWorldMDP(parse_map(text))
    assert mdp.n_states == 2 * len(cells) * 2 ** n_flags
    np.testing.assert_allclose(mdp.probs.sum(axis=2), 1.0)


@pytest.mark.parametrize("text, line, column, words", [
    ("S.G\n.#\n", 2, 3, "same length"),
    ("S.G\n.x.\n", 2, 2, "unknown character"),
    ("..G\n...\n", None, None, "no start"),
    ("S..\n...\n", None, None, "no goal"),
    ("S.G\nS..\n", 2, 1, "second start"),
    ("S.G\nG..\n", 2, 1, "second goal"),
    ("S#.\n##G\n", 2, 3, "unreachable"),
    ("", None, None, "empty"),
])
def test_invalid_maps_name_line_and_column(text, line, column, words):
    with pytest.raises(MapError) as info:
        parse_map(text, source="bad.map")
    assert info.value.line == line and info.value.column == column
    assert words in str(info.value) and str(info.value).startswith("bad.map")


def test_missing_map_file_is_a_map_error(tmp_path):
    with pytest.raises(MapError, match="cannot read"):
        load_map(tmp_path / "nope.map")


def test_a_map_file_that_is_not_utf8_is_a_map_error(tmp_path):
    path = tmp_path / "latin1.map"
    path.write_bytes("S.G\n.\xe9.\n".encode("latin-1"))
    with pytest.raises(MapError, match=r"latin1.map: cannot read the map file: not UTF-8 text "
                                       r"\(byte 0xe9 at offset 5\)"):
        load_map(path)


@pytest.mark.parametrize("text, words", [
    ("S" + "F" * 20 + "G\n", "22 open cells and 20 flags make 23,068,672 states"),
    ("S" + "F" * 5000 + "G\n", "5,002 open cells and 5000 flags make 5,002 x 2^5000 states"),
    ("S" + "." * 1499 + "\n" + ("." * 1500 + "\n") * 1498 + "." * 1499 + "G\n",
     "2,250,000 open cells and 0 flags make 2,250,000 states"),
])
def test_a_map_of_more_than_max_states_is_refused_with_its_size(tmp_path, text, words):
    path = tmp_path / "huge.map"
    path.write_text(text)
    with pytest.raises(MapError) as info:
        load_map(path)
    assert str(info.value) == f"{path}: the map is too large: {words} (open cells x 2^flags), " \
                              f"more than the limit of {MAX_STATES:,}"


def test_max_states_raises_or_lowers_the_limit():
    twenty = "S" + "F" * 20 + "G\n"
    assert parse_map(twenty, max_states=22 << 20).n_flags == 20
    with pytest.raises(MapError, match="more than the limit of 263"):
        parse_map(flagworld().text, max_states=263)
    assert FlagWorldMDP(parse_map(flagworld().text, max_states=264)).n_states == 264


FLAG_MAPS = [flagworld().text, "S.F.\nF#..\n..FG\n", "SFG\n"]


@pytest.mark.parametrize("text", FLAG_MAPS)
def test_the_factoring_gives_every_next_state_of_the_dynamics(text):
    mdp = FlagWorldMDP(parse_map(text))
    factoring = mdp.factoring()
    s = np.broadcast_to(np.arange(mdp.n_states)[:, None, None], mdp.next_states.shape)
    np.testing.assert_array_equal(factoring.location_of_state, mdp.decode(np.arange(
        mdp.n_states))[0])
    np.testing.assert_array_equal(
        factoring.successor(s, factoring.location_of_state[mdp.next_states]), mdp.next_states)


def test_the_factoring_is_a_flag_cpt_of_one_number_per_location(mdp):
    factoring = mdp.factoring()
    assert factoring.n_locations == 33 and factoring.n_states == 264
    loc = mdp.grid.location_index()
    assert factoring.picked[loc[(0, 2)]] == 1 and factoring.picked[loc[(4, 6)]] == 2
    assert np.count_nonzero(factoring.picked) == 3
    # leaving the goal drops the flags held; entering a flag's cell adds its bit
    goal = mdp.encode(mdp.goal_location, 0b111)
    assert factoring.successor(goal, mdp.start_location) == mdp.start_state
    assert factoring.successor(mdp.encode(loc[(0, 3)], 0b100), loc[(0, 2)]) == \
        mdp.encode(loc[(0, 2)], 0b101)


def test_the_factoring_round_trips_through_json_and_arrays(mdp):
    factoring = mdp.factoring()
    assert LocationFactoring.from_dict(json.loads(json.dumps(factoring.to_dict()))) == factoring
    assert LocationFactoring.from_arrays(factoring.to_arrays()) == factoring
    assert FlagWorldMDP(parse_map(FLAG_MAPS[1])).factoring() != factoring


@pytest.mark.parametrize("change, words", [
    ({"n_masks": 6}, "power of 2"),
    ({"n_masks": 0}, "power of 2"),
    ({"picked": [0, 9]}, "below n_masks"),
    ({"picked": [-1, 0]}, "below n_masks"),
    ({"picked": []}, "integers"),
    ({"picked": [[0, 1]]}, "one per location"),
    ({"picked": [0.5, 1]}, "integers"),
    ({"clearing_location": 2}, "clearing_location"),
    ({"clearing_location": 1.5}, "one integer"),
])
def test_a_bad_factoring_is_refused(change, words):
    data = {"n_masks": 2, "picked": [0, 1], "clearing_location": 0, **change}
    with pytest.raises(ValueError, match=words):
        LocationFactoring.from_dict(data)
    with pytest.raises(KeyError):
        LocationFactoring.from_dict({"n_masks": 2, "picked": [0, 1]})


def test_transition_outcomes_are_the_support_of_tau_in_any_blocks(mdp):
    s, a, s_next, p = mdp.transition_outcomes()
    dense = mdp.transition_matrix()
    support = np.argwhere(dense > 0)
    np.testing.assert_array_equal(np.stack([s, a, s_next], axis=1), support)
    np.testing.assert_array_equal(p, dense[dense > 0])
    blocks = [mdp.transition_outcomes(start, min(start + 50, mdp.n_states))
              for start in range(0, mdp.n_states, 50)]
    for whole, parts in zip((s, a, s_next, p), zip(*blocks)):
        np.testing.assert_array_equal(whole, np.concatenate(parts))


def test_policy_matrix_is_the_policy_weighted_transition_matrix(mdp):
    policy = np.random.default_rng(0).dirichlet(np.ones(mdp.n_actions), size=mdp.n_states)
    expected = np.einsum("sa,sat->st", policy, mdp.transition_matrix())
    matrix = mdp.policy_matrix(policy)
    assert matrix.has_canonical_format
    np.testing.assert_allclose(matrix.toarray(), expected, rtol=0, atol=1e-15)
    operator = transition_operator(mdp.next_states, mdp.probs)
    np.testing.assert_array_equal(operator.toarray().reshape(mdp.transition_matrix().shape),
                                  mdp.transition_matrix())
