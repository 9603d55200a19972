"""The mentor: the optimal deterministic policy of the true MDP, which the observer watches."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imitation_ros.control.planning import deterministic_policy, value_iteration
from imitation_ros.domain.mdp import FlagWorldMDP


@dataclass(frozen=True)
class Mentor:
    """The mentor's optimal deterministic policy on the true MDP, and its value."""

    actions: np.ndarray     # int [S]
    policy: np.ndarray      # one-hot [S, A]
    values: np.ndarray      # V*[S]

    @classmethod
    def solve(cls, mdp: FlagWorldMDP, tol: float = 1e-10) -> "Mentor":
        values, _, actions = value_iteration(mdp, tol=tol)
        return cls(actions, deterministic_policy(actions, mdp.n_actions), values)
