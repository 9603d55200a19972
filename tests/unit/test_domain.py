"""Maps, the MDP's dynamics and rewards, the state encoding."""

import numpy as np
import pytest

from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import MAX_STATES, MapError, flagworld, load_map, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP

N, E, S, W = range(4)


@pytest.fixture(scope="module")
def mdp():
    return FlagWorldMDP(flagworld())


def test_flagworld_layout(mdp):
    grid = mdp.grid
    assert grid.shape == (6, 7)
    assert grid.n_locations == 33 and grid.n_flags == 3 and mdp.n_states == 264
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
