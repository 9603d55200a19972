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

from imitation_ros.domain.gridmap import ACTION_NAMES, GridMap

N_ACTIONS = len(ACTION_NAMES)
#: Outcomes per (state, action): intended move, then the two perpendicular slips.
N_OUTCOMES = 3


@dataclass(frozen=True)
class LocationFactoring:
    """How a state splits into a location and a deterministic remainder (paper section 3.2).

    The factored model learns ``tau(l' | l, a)`` over locations; the rest of the next state follows
    a known deterministic CPT, given here as ``successor[s, l']``: the state reached from ``s``
    when the next location is ``l'``. Nothing else about the domain is needed by the learner.
    """

    location_of_state: np.ndarray   # int [n_states]
    successor: np.ndarray           # int [n_states, n_locations]

    @property
    def n_locations(self) -> int:
        return self.successor.shape[1]

    def to_dict(self) -> dict:
        return {"location_of_state": self.location_of_state.tolist(),
                "successor": self.successor.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "LocationFactoring":
        loc = np.asarray(data["location_of_state"], dtype=np.int64)
        succ = np.asarray(data["successor"], dtype=np.int64)
        if succ.ndim != 2 or succ.shape[0] != loc.shape[0]:
            raise ValueError("factoring: successor must be [n_states, n_locations]")
        if loc.min() < 0 or loc.max() >= succ.shape[1]:
            raise ValueError("factoring: location_of_state out of range")
        if succ.min() < 0 or succ.max() >= loc.shape[0]:
            raise ValueError("factoring: successor states out of range")
        return cls(loc, succ)


@dataclass(frozen=True)
class FlagWorldMDP:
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

    # -- the state encoding ------------------------------------------------------------------
    @property
    def n_flags(self) -> int:
        return self.grid.n_flags

    @property
    def n_masks(self) -> int:
        return 1 << self.n_flags

    @property
    def n_locations(self) -> int:
        return self.grid.n_locations

    @property
    def n_states(self) -> int:
        return self.n_locations * self.n_masks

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
    def _build_transitions(self):
        grid, n_masks = self.grid, self.n_masks
        cells = grid.cells
        loc_index = grid.location_index()
        flag_bit = np.zeros(self.n_locations, dtype=np.int64)
        for i, cell in enumerate(grid.flags):
            flag_bit[loc_index[cell]] = 1 << i
        # moved[l, a]: the location a deterministic move of action a reaches from l
        moved = np.array([[loc_index[grid.move(cell, a)] for a in range(N_ACTIONS)]
                          for cell in cells], dtype=np.int64)
        directions = np.array([[a, (a + 1) % N_ACTIONS, (a + 3) % N_ACTIONS]
                               for a in range(N_ACTIONS)])
        p = np.array([1.0 - self.slip, self.slip / 2, self.slip / 2])
        locs, masks = np.divmod(np.arange(self.n_states), n_masks)
        next_loc = moved[locs[:, None, None], directions[None, :, :]]        # [S, A, 3]
        next_mask = masks[:, None, None] | flag_bit[next_loc]
        next_states = next_loc * n_masks + next_mask
        probs = np.broadcast_to(p, next_states.shape).copy()
        at_goal = locs == self.goal_location
        next_states[at_goal] = self.start_state
        probs[at_goal] = (1.0, 0.0, 0.0)
        return next_states, probs

    def factoring(self) -> LocationFactoring:
        """The location factoring of this MDP: flags follow a deterministic CPT."""
        loc_index = self.grid.location_index()
        flag_bit = np.zeros(self.n_locations, dtype=np.int64)
        for i, cell in enumerate(self.grid.flags):
            flag_bit[loc_index[cell]] = 1 << i
        locs, masks = np.divmod(np.arange(self.n_states), self.n_masks)
        # leaving the goal clears the flags; entering a flag's cell sets its bit
        kept = np.where(locs == self.goal_location, 0, masks)
        successor = np.arange(self.n_locations)[None, :] * self.n_masks \
            + (kept[:, None] | flag_bit[None, :])
        return LocationFactoring(location_of_state=locs, successor=successor)

    def transition_matrix(self) -> np.ndarray:
        """Dense tau[s, a, s'] (small maps only: S * A * S floats)."""
        dense = np.zeros((self.n_states, N_ACTIONS, self.n_states))
        s, a = np.indices(self.next_states.shape[:2])
        for k in range(N_OUTCOMES):
            np.add.at(dense, (s, a, self.next_states[:, :, k]), self.probs[:, :, k])
        return dense

    def transition_outcomes(self):
        """The distinct (s, a, s') with their probabilities: four aligned arrays."""
        s, a, _ = np.indices(self.next_states.shape)
        keys = (s * N_ACTIONS + a) * self.n_states + self.next_states
        uniq, inverse = np.unique(keys.ravel(), return_inverse=True)
        p = np.bincount(inverse, weights=self.probs.ravel())
        keep = p > 0
        uniq, p = uniq[keep], p[keep]
        sa, s_next = np.divmod(uniq, self.n_states)
        return sa // N_ACTIONS, sa % N_ACTIONS, s_next, p

    def policy_matrix(self, policy: np.ndarray) -> sparse.csr_matrix:
        """P_pi[s, s'] = sum_a pi(a|s) tau(s'|s,a) as a sparse matrix."""
        policy = np.asarray(policy, dtype=float)
        weights = policy[:, :, None] * self.probs
        rows = np.broadcast_to(np.arange(self.n_states)[:, None, None], weights.shape)
        return sparse.csr_matrix((weights.ravel(), (rows.ravel(), self.next_states.ravel())),
                                 shape=(self.n_states, self.n_states))

    def sample_next(self, state: int, action: int, u: float) -> int:
        """The next state for a uniform draw ``u`` in [0, 1) (the simulators' one source of
        chance)."""
        p = self.probs[state, action]
        if u < p[0]:
            return int(self.next_states[state, action, 0])
        if u < p[0] + p[1]:
            return int(self.next_states[state, action, 1])
        return int(self.next_states[state, action, 2])
