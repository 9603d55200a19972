"""FlagWorld as a Gymnasium environment, so any Gymnasium agent can run on it.

Importing the package registers ``imitation_ros/FlagWorld-v0`` (Gymnasium 1.x style)::

    import gymnasium as gym
    import imitation_ros

    gym.register_envs(imitation_ros)
    env = gym.make("imitation_ros/FlagWorld-v0")                  # the paper's maze
    env = gym.make("imitation_ros/FlagWorld-v0", map_file="my.map", slip=0.2)
    observation, info = env.reset(seed=0)

Spaces: ``Discrete(n_states)`` observations (the package's state index,
``location * 2**n_flags + flag_mask``) and ``Discrete(4)`` actions (N, E, S, W). The reward of a
step is R(s, a) of the state left, as in :class:`GridEnvironment`, and the dynamics are the
same: one uniform draw from ``self.np_random`` per step, so a seed gives exactly the transitions
of ``GridEnvironment(mdp, numpy.random.default_rng(seed))``.

The task is continuing, as in the paper (from the goal every action leads back to the start):
by default an episode never terminates and is cut by the registered ``max_episode_steps``
(truncation). ``episodic=True`` instead terminates on the step that leaves the goal, the step
that pays the flags.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
from gymnasium import spaces

from imitation_ros import ENV_ID
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import ACTION_NAMES, flagworld, load_map, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP


class FlagWorldEnv(gym.Env):
    """FlagWorld (or any map) with Gymnasium's API and seeding conventions.

    Parameters: ``map_file`` (a map file path) or ``map_text`` (the map itself; default the
    shipped FlagWorld), ``slip``, ``gamma`` (kept for agents that read it; Gymnasium itself does
    not discount), ``episodic`` (see the module docstring), ``render_mode`` (None or "ansi").
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, map_file: str | Path | None = None, map_text: str | None = None,
                 slip: float = 0.1, gamma: float = 0.99, episodic: bool = False,
                 render_mode: str | None = None):
        if map_file is not None and map_text is not None:
            raise ValueError("give map_file or map_text, not both")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        grid = load_map(map_file) if map_file is not None else \
            parse_map(map_text) if map_text is not None else flagworld()
        self.mdp = FlagWorldMDP(grid, slip=slip, gamma=gamma)
        self.episodic, self.render_mode = episodic, render_mode
        self.observation_space = spaces.Discrete(self.mdp.n_states)
        self.action_space = spaces.Discrete(self.mdp.n_actions)
        self._world: GridEnvironment | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # the world draws from the environment's own generator (Gymnasium's convention)
        self._world = GridEnvironment(self.mdp, self.np_random)
        return self._world.reset(), self._info()

    def step(self, action):
        if self._world is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        left_goal = bool(self.mdp.is_goal(self._world.state))
        state, reward = self._world.step(int(action))
        terminated = self.episodic and left_goal
        return state, reward, terminated, False, self._info()

    def _info(self) -> dict:
        location, mask = self.mdp.decode(self._world.state)
        return {"location": int(location), "cell": self.mdp.cell_of_state(self._world.state),
                "flags": int(mask)}

    def render(self):
        if self.render_mode != "ansi" or self._world is None:
            return None
        rows = [list(line) for line in self.mdp.grid.text.splitlines()]
        r, c = self.mdp.cell_of_state(self._world.state)
        rows[r][c] = "A"
        return "\n".join("".join(row) for row in rows) + "\n"


__all__ = ["ACTION_NAMES", "ENV_ID", "FlagWorldEnv"]
