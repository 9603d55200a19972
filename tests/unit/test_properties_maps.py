"""Property-based tests of map parsing: valid maps round-trip, invalid ones name where they fail."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imitation_ros.domain.gridmap import MAP_CHARACTERS, MapError, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from support.strategies import grid_text, map_grids, map_texts

PROPERTY = settings(max_examples=150, deadline=None)

unknown_characters = st.characters(exclude_characters="".join(MAP_CHARACTERS) + "\n\r",
                                   exclude_categories=("Cs",)).filter(lambda ch: not ch.isspace())


def positions(grid, char):
    return [(r, c) for r, row in enumerate(grid) for c, ch in enumerate(row) if ch == char]


def raises_at(text, line, column, words):
    try:
        parse_map(text)
    except MapError as exc:
        assert (exc.line, exc.column) == (line, column), str(exc)
        assert words in str(exc), str(exc)
        return
    raise AssertionError(f"no MapError for {text!r}")


@PROPERTY
@given(map_grids())
def test_valid_maps_parse_and_round_trip(grid):
    text = grid_text(grid)
    parsed = parse_map(text)
    assert parsed.text == text
    np.testing.assert_array_equal(parsed.walls, np.array(grid) == "#")
    assert [parsed.start] == positions(grid, "S") and [parsed.goal] == positions(grid, "G")
    assert list(parsed.flags) == positions(grid, "F")        # numbered in reading order
    # Windows line ends and trailing blank lines change nothing
    again = parse_map(text.replace("\n", "\r\n") + "\n \n")
    assert again.text == text and again.flags == parsed.flags
    # locations are the open cells in reading order, and the index inverts them
    index = parsed.location_index()
    assert [index[cell] for cell in parsed.cells] == list(range(parsed.n_locations))
    assert np.all((index == -1) == parsed.walls)


@PROPERTY
@given(map_texts(max_side=5, max_flags=3))
def test_state_encoding_round_trips(text):
    mdp = FlagWorldMDP(parse_map(text))
    states = np.arange(mdp.n_states)
    location, mask = mdp.decode(states)
    assert np.all((0 <= location) & (location < mdp.n_locations))
    assert np.all((0 <= mask) & (mask < 2 ** mdp.n_flags))
    np.testing.assert_array_equal(mdp.encode(location, mask), states)
    assert mdp.decode(mdp.start_state) == (mdp.start_location, 0)
    assert mdp.cell_of_state(mdp.encode(mdp.goal_location, mdp.n_masks - 1)) == mdp.grid.goal


@PROPERTY
@given(map_texts(max_side=5, max_flags=3))
def test_max_states_is_the_exact_bound_on_the_states(text):
    """A map passes a limit of exactly its MDP's number of states, and not one less."""
    states = FlagWorldMDP(parse_map(text)).n_states
    grid = parse_map(text, max_states=states)
    assert grid.n_locations << grid.n_flags == states
    with pytest.raises(MapError, match=f"make {states:,} states"):
        parse_map(text, max_states=states - 1)


@PROPERTY
@given(map_grids(), st.data())
def test_ragged_rows_name_the_row_and_column(grid, data):
    rows, width = len(grid), len(grid[0])
    if rows < 2:
        grid = grid + [["#"] * width]
        rows += 1
    r = data.draw(st.integers(1, rows - 1), label="row")
    length = data.draw(st.integers(1, width + 3).filter(lambda n: n != width), label="length")
    lines = ["".join(row) for row in grid]
    lines[r] = (lines[r] + "#" * 3)[:length]
    raises_at("\n".join(lines) + "\n", r + 1, min(length, width) + 1, "same length")


@PROPERTY
@given(map_grids(), st.data(), unknown_characters)
def test_unknown_characters_name_their_line_and_column(grid, data, char):
    r = data.draw(st.integers(0, len(grid) - 1), label="row")
    c = data.draw(st.integers(0, len(grid[0]) - 1), label="column")
    grid[r][c] = char
    raises_at(grid_text(grid), r + 1, c + 1, "unknown character")


@PROPERTY
@given(map_grids(), st.sampled_from(["S", "G"]))
def test_a_missing_start_or_goal_is_an_error(grid, char):
    (r, c), = positions(grid, char)
    grid[r][c] = "."
    raises_at(grid_text(grid), None, None, "no start" if char == "S" else "no goal")


@PROPERTY
@given(map_grids(), st.sampled_from(["S", "G"]), st.data())
def test_a_second_start_or_goal_names_the_later_one(grid, char, data):
    others = positions(grid, ".") + positions(grid, "#") + positions(grid, "F")
    if not others:
        return
    extra = data.draw(st.sampled_from(others), label="extra")
    first, = positions(grid, char)
    grid[extra[0]][extra[1]] = char
    later = max(first, extra)
    raises_at(grid_text(grid), later[0] + 1, later[1] + 1,
              "second start" if char == "S" else "second goal")


@PROPERTY
@given(st.integers(1, 5), st.integers(1, 3), st.integers(1, 3), st.data())
def test_an_unreachable_goal_names_the_goal(rows, left, right, data):
    """S left of a full wall column, G right of it: no path between them."""
    cells = st.sampled_from(["#", ".", "F"])
    grid = [[data.draw(cells) for _ in range(left)] + ["#"] +
            [data.draw(cells) for _ in range(right)] for _ in range(rows)]
    s = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, left - 1)))
    g = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(left + 1, left + right)))
    grid[s[0]][s[1]], grid[g[0]][g[1]] = "S", "G"
    raises_at(grid_text(grid), g[0] + 1, g[1] + 1, "unreachable")


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from("#.SGF\n\r x\t"), max_size=60))
def test_any_text_either_parses_or_is_a_map_error(text):
    try:
        grid = parse_map(text)
    except MapError as exc:
        assert str(exc).startswith("<map>")
        return
    assert grid.start != grid.goal and not grid.walls[grid.start] and not grid.walls[grid.goal]
