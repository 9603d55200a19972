"""Hypothesis strategies shared by the property-based tests: random valid maps."""

from hypothesis import strategies as st


@st.composite
def map_grids(draw, max_side: int = 6, max_flags: int = 3) -> list[list[str]]:
    """A valid map as a grid of characters: random walls, S and G joined by a carved path."""
    rows = draw(st.integers(1, max_side))
    cols = draw(st.integers(2 if rows == 1 else 1, max_side))
    cells = [(r, c) for r in range(rows) for c in range(cols)]
    walls = draw(st.lists(st.booleans(), min_size=len(cells), max_size=len(cells)))
    grid = [["#" if walls[r * cols + c] else "." for c in range(cols)] for r in range(rows)]
    start, goal = draw(st.lists(st.sampled_from(cells), min_size=2, max_size=2, unique=True))
    # an L-shaped corridor (down or up the start's column, then along the goal's row)
    step_r = 1 if goal[0] >= start[0] else -1
    for r in range(start[0], goal[0] + step_r, step_r):
        grid[r][start[1]] = "."
    step_c = 1 if goal[1] >= start[1] else -1
    for c in range(start[1], goal[1] + step_c, step_c):
        grid[goal[0]][c] = "."
    grid[start[0]][start[1]], grid[goal[0]][goal[1]] = "S", "G"
    free = [cell for cell in cells if grid[cell[0]][cell[1]] == "."]
    if free:
        for r, c in draw(st.lists(st.sampled_from(free), unique=True,
                                  max_size=min(max_flags, len(free)))):
            grid[r][c] = "F"
    return grid


def grid_text(grid: list[list[str]]) -> str:
    return "".join("".join(row) + "\n" for row in grid)


def map_texts(max_side: int = 6, max_flags: int = 3):
    return map_grids(max_side, max_flags).map(grid_text)
