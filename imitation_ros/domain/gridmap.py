"""ASCII grid maps: parsing, validation and the location index.

A map is a rectangle of characters, one row per line::

    #  wall            .  free cell
    S  start (once)    G  goal (once)
    F  flag (any number; numbered 0, 1, ... in row-major reading order)

Blank lines at the end and trailing ``\\r`` are ignored; anything else that is not a rectangle of
these characters is an error that names its line and column (1-based).

A map has ``open cells x 2**flags`` states (:mod:`imitation_ros.domain.mdp`), and everything built
on it grows with that number: a map with more than ``max_states`` (:data:`MAX_STATES` unless the
caller passes another limit) is refused before any of it is allocated.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from imitation_ros.errors import UserError

WALL, FREE, START, GOAL, FLAG = "#", ".", "S", "G", "F"
MAP_CHARACTERS = (WALL, FREE, START, GOAL, FLAG)

#: Row and column offsets of the actions N, E, S, W, in that order (row 0 is the top).
ACTION_NAMES = ("N", "E", "S", "W")
ACTION_OFFSETS = ((-1, 0), (0, 1), (1, 0), (0, -1))
#: The most states a map may have unless the caller of :func:`parse_map` or :func:`load_map`
#: allows more: the MDP of 2,000,000 states takes 1.2 GB to build, and the learner more.
MAX_STATES = 2_000_000


class MapError(UserError, ValueError):
    """A map that cannot be used; the message names the source, line and column."""

    def __init__(self, message: str, source: str = "<map>", line: int | None = None,
                 column: int | None = None):
        self.source, self.line, self.column = source, line, column
        where = source
        if line is not None:
            where += f":{line}"
            if column is not None:
                where += f":{column}"
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True)
class GridMap:
    """A validated map. Cells are ``(row, column)``; locations are the open cells, row-major."""

    text: str
    walls: np.ndarray            # bool [rows, cols]
    start: tuple[int, int]
    goal: tuple[int, int]
    flags: tuple[tuple[int, int], ...]
    name: str = "map"

    @property
    def shape(self) -> tuple[int, int]:
        return self.walls.shape

    @property
    def cells(self) -> list[tuple[int, int]]:
        """The open cells in row-major order: location ``i`` is ``cells[i]``."""
        rows, cols = np.nonzero(~self.walls)
        return list(zip(rows.tolist(), cols.tolist()))

    @property
    def n_locations(self) -> int:
        return int((~self.walls).sum())

    @property
    def n_flags(self) -> int:
        return len(self.flags)

    @property
    def n_masks(self) -> int:
        """The flag sets a location can hold: a state is ``location * n_masks + mask``."""
        return 1 << self.n_flags

    @property
    def n_states(self) -> int:
        return self.n_locations * self.n_masks

    def location_index(self) -> np.ndarray:
        """int [rows, cols]: the location of each open cell, -1 for walls."""
        index = np.full(self.walls.shape, -1, dtype=np.int64)
        index[~self.walls] = np.arange(self.n_locations)
        return index

    def move(self, cell: tuple[int, int], action: int) -> tuple[int, int]:
        """The cell reached by a deterministic move; into a wall or off the grid stays put."""
        dr, dc = ACTION_OFFSETS[action]
        r, c = cell[0] + dr, cell[1] + dc
        rows, cols = self.walls.shape
        if 0 <= r < rows and 0 <= c < cols and not self.walls[r, c]:
            return (r, c)
        return cell


def parse_map(text: str, source: str = "<map>", name: str | None = None,
              max_states: int = MAX_STATES) -> GridMap:
    """Parse and validate map text; raise :class:`MapError` naming the line and column, or the
    size of a map with more than ``max_states`` states."""
    lines = [line.rstrip("\r") for line in text.split("\n")]
    while lines and lines[-1].strip() == "":
        lines.pop()
    if not lines:
        raise MapError("the map is empty", source)
    _check_size(lines, source, max_states)
    width = len(lines[0])
    if width == 0:
        raise MapError("the first row is empty", source, 1, 1)
    start = goal = None
    flags = []
    for r, line in enumerate(lines):
        if len(line) != width:
            column = min(len(line), width) + 1
            raise MapError(f"row has {len(line)} characters, the first row has {width} "
                           "(rows must all have the same length)", source, r + 1, column)
        for c, ch in enumerate(line):
            if ch not in MAP_CHARACTERS:
                raise MapError(f"unknown character {ch!r} (expected one of "
                               f"{' '.join(MAP_CHARACTERS)})", source, r + 1, c + 1)
            if ch == START:
                if start is not None:
                    raise MapError(f"a second start 'S' (the first is at line {start[0] + 1}, "
                                   f"column {start[1] + 1})", source, r + 1, c + 1)
                start = (r, c)
            elif ch == GOAL:
                if goal is not None:
                    raise MapError(f"a second goal 'G' (the first is at line {goal[0] + 1}, "
                                   f"column {goal[1] + 1})", source, r + 1, c + 1)
                goal = (r, c)
            elif ch == FLAG:
                flags.append((r, c))
    if start is None:
        raise MapError("the map has no start 'S'", source)
    if goal is None:
        raise MapError("the map has no goal 'G'", source)
    walls = np.array([[ch == WALL for ch in line] for line in lines], dtype=bool)
    grid = GridMap(text="\n".join(lines) + "\n", walls=walls, start=start, goal=goal,
                   flags=tuple(flags), name=name or Path(source).stem)
    if goal not in _reachable(grid, start):
        raise MapError("the goal is unreachable from the start", source, goal[0] + 1, goal[1] + 1)
    return grid


def _check_size(lines: list[str], source: str, max_states: int) -> None:
    """Refuse a map of more than ``max_states`` states, counted before the map is checked cell
    by cell (that check, too, takes time and memory in proportion to the map)."""
    flags = sum(line.count(FLAG) for line in lines)
    cells = sum(len(line) - line.count(WALL) for line in lines)
    # 2**flags alone exceeds the limit past its bit length: no need to build a huge number
    if flags >= max_states.bit_length() or cells << flags > max_states:
        states = f"{cells << flags:,}" if flags < 64 else f"{cells:,} x 2^{flags}"
        raise MapError(f"the map is too large: {cells:,} open cells and {flags} flags make "
                       f"{states} states (open cells x 2^flags), more than the limit of "
                       f"{max_states:,}", source)


def _reachable(grid: GridMap, origin: tuple[int, int]) -> set[tuple[int, int]]:
    seen = {origin}
    queue = collections.deque([origin])
    while queue:
        cell = queue.popleft()
        for action in range(len(ACTION_OFFSETS)):
            nxt = grid.move(cell, action)
            if nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return seen


def load_map(path: str | Path, max_states: int = MAX_STATES) -> GridMap:
    """Read a map file (see :func:`parse_map`); a missing, unreadable or non-UTF-8 file is a
    :class:`MapError` too."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapError(f"cannot read the map file: {exc.strerror or exc}", str(path)) from None
    except UnicodeDecodeError as exc:
        raise MapError(f"cannot read the map file: not UTF-8 text (byte "
                       f"0x{exc.object[exc.start]:02x} at offset {exc.start})", str(path)) from None
    return parse_map(text, source=str(path), name=path.stem, max_states=max_states)


def builtin_map_path(name: str = "flagworld") -> Path:
    """The path of a map shipped with the package (``flagworld`` is the paper's maze)."""
    return Path(str(resources.files("imitation_ros.domain") / "maps" / f"{name}.map"))


def flagworld() -> GridMap:
    """The FlagWorld maze of the paper (Dearden, Friedman & Russell 1998): 6x7, 33 cells,
    3 flags."""
    return load_map(builtin_map_path("flagworld"))


class OnGrid:
    """The sizes of what is built on a map (``self.grid``): the MDP, a sensor."""

    grid: GridMap

    @property
    def n_flags(self) -> int:
        return self.grid.n_flags

    @property
    def n_masks(self) -> int:
        return self.grid.n_masks

    @property
    def n_locations(self) -> int:
        return self.grid.n_locations

    @property
    def n_states(self) -> int:
        return self.grid.n_states
