"""A stepping simulator of an MDP with its own random stream (one per agent)."""

from __future__ import annotations

import numpy as np

from imitation_ros.domain.mdp import FlagWorldMDP


class GridEnvironment:
    """One agent's copy of the world. ``step`` draws exactly one uniform number per call, so
    the same seed gives the same transitions in every simulator built on this class."""

    def __init__(self, mdp: FlagWorldMDP, rng: np.random.Generator):
        self.mdp, self.rng = mdp, rng
        self.state = mdp.start_state
        self.steps = 0

    def reset(self) -> int:
        self.state = self.mdp.start_state
        return self.state

    def step(self, action: int) -> tuple[int, float]:
        """Take ``action``; return (next state, reward R(s, a) of the state left)."""
        if not 0 <= action < self.mdp.n_actions:
            raise ValueError(f"action {action} out of range [0, {self.mdp.n_actions})")
        reward = float(self.mdp.rewards[self.state, action])
        self.state = self.mdp.sample_next(self.state, action, self.rng.random())
        self.steps += 1
        return self.state, reward
