"""The FlagWorld MDP over (location, picked-flag set) states, for any valid map.

State encoding (the ROS messages carry it, so it is part of the public API)::

    state = location * 2**n_flags + flag_mask

``location`` is the index of an open cell in row-major order (:attr:`GridMap.cells`) and bit ``i``
of ``flag_mask`` is set once flag ``i`` (row-major numbering) has been picked up. Actions are
0..3 = N, E, S, W.

Dynamics: the intended move with probability ``1 - slip``, each perpendicular move with
``slip / 2``; a move into a wall or off the grid stays put; entering a flag's cell picks the flag
up. From a goal state every action leads to (start, no flags). Reward ``R(s, a)`` = number of flags
held when ``s`` is a goal state, else 0; discount ``gamma`` (0.99), continuing task.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from imitation_ros.domain.gridmap import ACTION_NAMES, GridMap, OnGrid

N_ACTIONS = len(ACTION_NAMES)
#: Outcomes per (state, action): intended move, then the two perpendicular slips.
N_OUTCOMES = 3


def transition_operator(next_states: np.ndarray, probs: np.ndarray) -> sparse.csr_matrix:
    """tau as an [S * A, S] sparse matrix from successor lists ``next_states``/``probs
    [S, A, K]``: row ``s * A + a`` holds tau(. | s, a), one entry per listed outcome of non-zero
    probability, in the order listed (a next state listed twice stays two entries)."""
    n_states, n_actions, _ = next_states.shape
    probs = probs.reshape(n_states * n_actions, -1)
    listed = probs != 0
    indptr = np.concatenate([[0], np.cumsum(listed.sum(axis=1))])
    return sparse.csr_matrix((probs[listed], next_states.reshape(probs.shape)[listed], indptr),
                             shape=(n_states * n_actions, n_states))


def _merge_outcomes(states: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of (next state, probability) outcomes with repeated next states merged: ``[R, K]``
    arrays sorted by next state within each row, each run of one next state carrying the sum of
    its probabilities at its last entry and 0 at the others.

    The probabilities of a next state are added in the order the row lists them. The rows are
    sorted by odd-even transposition: K passes of compare-and-swap between neighbours, swapping
    only the strictly greater, so equal states keep their order.
    """
    # (in the order listed: the sums of earlier versions to the last bit, so results stay the
    # same; for K = 3 the passes are several times cheaper than argsort or np.unique)
    n = states.shape[1]
    # one contiguous array per position: the passes below go column by column
    states = [np.ascontiguousarray(states[:, i]) for i in range(n)]
    sums = [np.ascontiguousarray(probs[:, i]) for i in range(n)]
    for k in range(n):
        for i in range(k % 2, n - 1, 2):
            swap = states[i] > states[i + 1]
            for column in (states, sums):
                column[i], column[i + 1] = (np.where(swap, column[i + 1], column[i]),
                                            np.where(swap, column[i], column[i + 1]))
    for i in range(1, n):
        repeated = states[i] == states[i - 1]
        sums[i] = np.where(repeated, sums[i - 1] + sums[i], sums[i])
        sums[i - 1] = np.where(repeated, 0.0, sums[i - 1])
    return np.stack(states, axis=1), np.stack(sums, axis=1)


@dataclass(frozen=True, eq=False)
class LocationFactoring:
    """How a state splits into a location and the flags held, and the flags' deterministic CPT
    (paper section 3.2).

    States are ``location * n_masks + flag_mask``. The factored model learns ``tau(l' | l, a)``
    over locations; the flags of the next state follow from the state left and the next location:
    entering location ``l'`` picks up the flags ``picked[l']`` (a bit mask, 0 for none), and
    leaving ``clearing_location`` (the goal) drops every flag held. :meth:`successor` computes the
    state reached, so the description takes O(n_locations) numbers, not a table of n_states x
    n_locations. Nothing else about the domain is needed by the learner.
    """

    n_masks: int
    picked: np.ndarray              # int [n_locations]
    clearing_location: int
    location_of_state: np.ndarray = field(init=False, repr=False)   # int [n_states]

    def __post_init__(self):
        picked = np.asarray(self.picked)
        if type(self.n_masks) is not int or self.n_masks < 1 or \
                self.n_masks & (self.n_masks - 1):
            raise ValueError(f"factoring: n_masks must be a power of 2, got {self.n_masks!r}")
        if picked.ndim != 1 or picked.size == 0 or picked.dtype.kind not in "iu":
            raise ValueError("factoring: picked must be a non-empty list of integers, one per "
                             "location")
        if picked.min() < 0 or picked.max() >= self.n_masks:
            raise ValueError(f"factoring: picked flags must be masks below n_masks "
                             f"({self.n_masks})")
        if type(self.clearing_location) is not int or \
                not 0 <= self.clearing_location < picked.size:
            raise ValueError(f"factoring: clearing_location must be a location in "
                             f"[0, {picked.size}), got {self.clearing_location!r}")
        object.__setattr__(self, "picked", picked.astype(np.int64))
        n_states = picked.size * self.n_masks
        object.__setattr__(self, "location_of_state", np.arange(n_states) // self.n_masks)

    @property
    def n_locations(self) -> int:
        return self.picked.size

    @property
    def n_states(self) -> int:
        return self.n_locations * self.n_masks

    def successor(self, states, next_locations) -> np.ndarray:
        """The state reached from ``states`` when the next location is ``next_locations``
        (elementwise, ints or arrays)."""
        location, mask = np.divmod(np.asarray(states, dtype=np.int64), self.n_masks)
        next_locations = np.asarray(next_locations, dtype=np.int64)
        kept = np.where(location == self.clearing_location, 0, mask)
        return next_locations * self.n_masks + (kept | self.picked[next_locations])

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The description as plain arrays (a checkpoint stores them, without pickle)."""
        return {"n_masks": np.array(self.n_masks), "picked": self.picked.copy(),
                "clearing_location": np.array(self.clearing_location)}

    @classmethod
    def from_arrays(cls, arrays) -> "LocationFactoring":
        """The factoring of :meth:`to_arrays`; a ValueError if it is not one."""
        scalars = {}
        for name in ("n_masks", "clearing_location"):
            value = np.asarray(arrays[name])
            if value.shape != () or value.dtype.kind not in "iu":
                raise ValueError(f"factoring: {name} must be one integer")
            scalars[name] = int(value)
        return cls(scalars["n_masks"], np.asarray(arrays["picked"]),
                   scalars["clearing_location"])

    def to_dict(self) -> dict:
        return {"n_masks": self.n_masks, "picked": self.picked.tolist(),
                "clearing_location": self.clearing_location}

    @classmethod
    def from_dict(cls, data: dict) -> "LocationFactoring":
        """The factoring of :meth:`to_dict` (JSON); a ValueError (KeyError for a missing entry)
        if it is not one."""
        picked = np.asarray(data["picked"])
        if picked.dtype.kind not in "iu":
            raise ValueError("factoring: picked must be a list of integers")
        return cls.from_arrays({"n_masks": np.asarray(data["n_masks"]), "picked": picked,
                                "clearing_location": np.asarray(data["clearing_location"])})

    def __eq__(self, other) -> bool:
        return isinstance(other, LocationFactoring) and self.n_masks == other.n_masks and \
            self.clearing_location == other.clearing_location and \
            np.array_equal(self.picked, other.picked)


@dataclass(frozen=True)
class FlagWorldMDP(OnGrid):
    """The true MDP of a map. Transitions are kept as three outcomes per (state, action)."""

    grid: GridMap
    slip: float = 0.1
    gamma: float = 0.99
    next_states: np.ndarray = field(init=False, repr=False)   # int [S, A, 3]
    probs: np.ndarray = field(init=False, repr=False)         # float [S, A, 3]
    rewards: np.ndarray = field(init=False, repr=False)       # float [S, A]

    def __post_init__(self):
        if not 0.0 <= self.slip <= 1.0:
            raise ValueError(f"slip must be in [0, 1], got {self.slip}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        next_states, probs = self._build_transitions()
        held = np.array([bin(m).count("1") for m in range(self.n_masks)], dtype=float)
        rewards = np.zeros((self.n_states, N_ACTIONS))
        goal_states = self.encode(self.goal_location, np.arange(self.n_masks))
        rewards[goal_states, :] = held[:, None]
        object.__setattr__(self, "next_states", next_states)
        object.__setattr__(self, "probs", probs)
        object.__setattr__(self, "rewards", rewards)

    # -- the state encoding (sizes: OnGrid) ---------------------------------------------------
    @property
    def n_actions(self) -> int:
        return N_ACTIONS

    @property
    def start_location(self) -> int:
        return int(self.grid.location_index()[self.grid.start])

    @property
    def goal_location(self) -> int:
        return int(self.grid.location_index()[self.grid.goal])

    @property
    def start_state(self) -> int:
        return self.start_location * self.n_masks

    def encode(self, location, flag_mask):
        """State index of (location, flag mask); ints or arrays."""
        return location * self.n_masks + flag_mask

    def decode(self, state):
        """(location, flag mask) of a state index; ints or arrays."""
        return divmod(state, self.n_masks)

    def cell_of_state(self, state: int) -> tuple[int, int]:
        return self.grid.cells[int(state) // self.n_masks]

    def is_goal(self, state) -> np.ndarray | bool:
        return np.asarray(state) // self.n_masks == self.goal_location

    # -- dynamics ------------------------------------------------------------------------------
    def _flag_bits(self) -> np.ndarray:
        """int [n_locations]: the bit of the flag at each location (0 where there is none)."""
        loc_index = self.grid.location_index()
        flag_bit = np.zeros(self.n_locations, dtype=np.int64)
        for i, cell in enumerate(self.grid.flags):
            flag_bit[loc_index[cell]] = 1 << i
        return flag_bit

    def _build_transitions(self):
        grid, n_masks = self.grid, self.n_masks
        loc_index = grid.location_index()
        flag_bit = self._flag_bits()
        # moved[l, a]: the location a deterministic move of action a reaches from l
        moved = np.array([[loc_index[grid.move(cell, a)] for a in range(N_ACTIONS)]
                          for cell in grid.cells], dtype=np.int64)
        directions = np.array([[a, (a + 1) % N_ACTIONS, (a + 3) % N_ACTIONS]
                               for a in range(N_ACTIONS)])
        p = np.array([1.0 - self.slip, self.slip / 2, self.slip / 2])
        locs, masks = np.divmod(np.arange(self.n_states), n_masks)
        next_loc = moved[locs[:, None, None], directions[None, :, :]]        # [S, A, 3]
        next_states = next_loc * n_masks + (masks[:, None, None] | flag_bit[next_loc])
        del next_loc   # S x A x 3 ints: freed before the probabilities take as much
        probs = np.broadcast_to(p, next_states.shape).copy()
        at_goal = locs == self.goal_location
        next_states[at_goal] = self.start_state
        probs[at_goal] = (1.0, 0.0, 0.0)
        return next_states, probs

    def factoring(self) -> LocationFactoring:
        """The location factoring of this MDP: flags follow a deterministic CPT."""
        return LocationFactoring(self.n_masks, self._flag_bits(), self.goal_location)

    def transition_matrix(self) -> np.ndarray:
        """Dense tau[s, a, s'] (small maps only: S * A * S floats; tests compare against it)."""
        dense = np.zeros((self.n_states, N_ACTIONS, self.n_states))
        s, a = np.indices(self.next_states.shape[:2])
        for k in range(N_OUTCOMES):
            np.add.at(dense, (s, a, self.next_states[:, :, k]), self.probs[:, :, k])
        return dense

    def transition_outcomes(self, start: int = 0, stop: int | None = None,
                            states: np.ndarray | None = None):
        """The distinct (s, a, s') of the states ``start`` to ``stop`` (default: all), or of the
        increasing ``states``, with their probabilities: four aligned arrays, sorted by
        (s, a, s'). O(states x A x K) time and memory, so a caller can go through a large MDP in
        blocks of states."""
        if states is None:
            states = np.arange(start, self.n_states if stop is None else stop)
        n_rows = len(states) * N_ACTIONS
        next_states, probs = _merge_outcomes(self.next_states[states].reshape(n_rows, -1),
                                             self.probs[states].reshape(n_rows, -1))
        keep = probs > 0
        rows = np.broadcast_to(np.arange(n_rows)[:, None], next_states.shape)[keep]
        s, a = np.divmod(rows, N_ACTIONS)
        return states[s], a, next_states[keep], probs[keep]

    def policy_matrix(self, policy: np.ndarray) -> sparse.csr_matrix:
        """P_pi[s, s'] = sum_a pi(a|s) tau(s'|s,a) as a sparse matrix (reads only
        ``next_states`` and ``probs``, so models of the same layout can use it)."""
        policy = np.asarray(policy, dtype=float)
        n_states, n_actions = policy.shape
        # P_pi = Pi tau with Pi[s, s * A + a] = pi(a|s): the product adds the terms of an entry
        # in (a, outcome) order, as building P_pi from its (s, s') terms did
        weights = sparse.csr_matrix((policy.ravel(), np.arange(n_states * n_actions),
                                     np.arange(0, n_states * n_actions + 1, n_actions)),
                                    shape=(n_states, n_states * n_actions))
        matrix = weights @ transition_operator(self.next_states, self.probs)
        matrix.sort_indices()
        return matrix

    def flag_blocks(self) -> tuple[np.ndarray, int]:
        """(block [S], restart): the block of a state is its flag mask, and ``restart`` is
        :attr:`start_state`. Flags are only picked up, so every transition leads to a block at
        least as high (a superset of the flags held) but the restart from the goal, which drops
        them. Policy evaluation solves the blocks from the highest down
        (:class:`~imitation_ros.control.planning.PolicyEvaluator`)."""
        return np.arange(self.n_states) % self.n_masks, self.start_state

    def sample_next(self, state: int, action: int, u: float) -> int:
        """The next state for a uniform draw ``u`` in [0, 1) (the simulators' one source of
        chance)."""
        p = self.probs[state, action]
        if u < p[0]:
            return int(self.next_states[state, action, 0])
        if u < p[0] + p[1]:
            return int(self.next_states[state, action, 1])
        return int(self.next_states[state, action, 2])
