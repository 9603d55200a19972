"""Sufficient statistics of the imitation DBN: transition counts, never histories.

The evidence is the mentor's state pairs ``(s, s')`` (its actions are hidden) and the observer's
complete transitions ``(s, a, s')``. EM needs nothing else, so memory is bounded by the number of
distinct transitions and an EM iteration costs O(distinct transitions x |A|), whatever T is.
"""

from __future__ import annotations

import collections

import numpy as np


class TransitionCounts:
    """Counts of mentor ``(s, s')`` and observer ``(s, a, s')`` transitions, grown one at a time.

    The arrays handed to EM are sorted by key, so a fit depends only on the counts and not on
    the order in which transitions arrived (a live node and a bag replay agree exactly).
    """

    def __init__(self, n_states: int, n_actions: int):
        if n_states < 1 or n_actions < 1:
            raise ValueError("n_states and n_actions must be positive")
        self.n_states, self.n_actions = int(n_states), int(n_actions)
        self._mentor: collections.Counter[int] = collections.Counter()
        self._observer: collections.Counter[int] = collections.Counter()
        self._cache: dict[str, tuple] = {}

    # -- growing ------------------------------------------------------------------------------
    def add_mentor(self, state: int, next_state: int, count: int = 1) -> None:
        self._check_state(state)
        self._check_state(next_state)
        self._mentor[int(state) * self.n_states + int(next_state)] += int(count)
        self._cache.pop("mentor", None)

    def add_observer(self, state: int, action: int, next_state: int, count: int = 1) -> None:
        self._check_state(state)
        self._check_state(next_state)
        if not 0 <= action < self.n_actions:
            raise ValueError(f"action {action} out of range [0, {self.n_actions})")
        key = (int(state) * self.n_actions + int(action)) * self.n_states + int(next_state)
        self._observer[key] += int(count)
        self._cache.pop("observer", None)

    def copy(self) -> "TransitionCounts":
        """The counts as they are now, apart from these (O(distinct transitions))."""
        out = TransitionCounts(self.n_states, self.n_actions)
        out._mentor, out._observer = self._mentor.copy(), self._observer.copy()
        return out

    def _check_state(self, state: int) -> None:
        if not 0 <= state < self.n_states:
            raise ValueError(f"state {state} out of range [0, {self.n_states})")

    # -- reading ------------------------------------------------------------------------------
    def mentor_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, s', count) of the distinct mentor transitions, sorted by (s, s')."""
        if "mentor" not in self._cache:
            keys, counts = _sorted_items(self._mentor)
            s, s_next = np.divmod(keys, self.n_states)
            self._cache["mentor"] = (s, s_next, counts)
        return self._cache["mentor"]

    def observer_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(s, a, s', count) of the distinct observer transitions, sorted by (s, a, s')."""
        if "observer" not in self._cache:
            keys, counts = _sorted_items(self._observer)
            sa, s_next = np.divmod(keys, self.n_states)
            s, a = np.divmod(sa, self.n_actions)
            self._cache["observer"] = (s, a, s_next, counts)
        return self._cache["observer"]

    @property
    def n_mentor(self) -> int:
        """Mentor transitions seen (with repeats)."""
        return int(sum(self._mentor.values()))

    @property
    def n_observer(self) -> int:
        return int(sum(self._observer.values()))

    @property
    def n_distinct(self) -> int:
        return len(self._mentor) + len(self._observer)

    def mentor_visited_states(self) -> np.ndarray:
        """Sorted states the mentor has left at least once."""
        return np.unique(self.mentor_arrays()[0])

    # -- persistence (plain arrays: safe to store as npz without pickle) ----------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        mk, mc = _sorted_items(self._mentor)
        ok, oc = _sorted_items(self._observer)
        return {"shape": np.array([self.n_states, self.n_actions]), "mentor_keys": mk,
                "mentor_counts": mc, "observer_keys": ok, "observer_counts": oc}

    @classmethod
    def from_arrays(cls, arrays) -> "TransitionCounts":
        n_states, n_actions = (int(x) for x in arrays["shape"])
        stats = cls(n_states, n_actions)
        limits = {"mentor": n_states * n_states, "observer": n_states * n_actions * n_states}
        for name, counter in (("mentor", stats._mentor), ("observer", stats._observer)):
            keys = np.asarray(arrays[f"{name}_keys"], dtype=np.int64)
            counts = np.asarray(arrays[f"{name}_counts"], dtype=np.int64)
            if keys.shape != counts.shape or (keys.size and (keys.min() < 0 or
                                                             keys.max() >= limits[name])):
                raise ValueError(f"{name} counts are malformed")
            if counts.size and counts.min() < 1:
                raise ValueError(f"{name} counts must be positive")
            counter.update(dict(zip(keys.tolist(), counts.tolist())))
        return stats

    def __eq__(self, other) -> bool:
        return (isinstance(other, TransitionCounts) and self.n_states == other.n_states
                and self.n_actions == other.n_actions and self._mentor == other._mentor
                and self._observer == other._observer)


def _sorted_items(counter: collections.Counter) -> tuple[np.ndarray, np.ndarray]:
    if not counter:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    keys = np.fromiter(counter.keys(), dtype=np.int64, count=len(counter))
    counts = np.fromiter(counter.values(), dtype=np.int64, count=len(counter))
    order = np.argsort(keys)
    return keys[order], counts[order]
