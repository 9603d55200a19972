"""Shared by the baseline tests: run an agent in its own world, next to a mentor it may watch."""

import numpy as np

from imitation_ros.domain.environment import GridEnvironment


def explore(agent, mdp, steps, seed=0, mentor=None):
    """``steps`` steps of ``agent`` (world seeded ``seed``, the mentor's ``seed + 1``)."""
    env = GridEnvironment(mdp, np.random.default_rng(seed))
    mentor_env = GridEnvironment(mdp, np.random.default_rng(seed + 1))
    agent.reset(env.state)
    for _ in range(steps):
        if mentor is not None and agent.observes_mentor:
            s = mentor_env.state
            agent.observe_mentor(s, mentor_env.step(int(mentor.actions[s]))[0])
        s = env.state
        a = agent.act(s)
        s_next, r = env.step(a)
        agent.observe(s, a, r, s_next)
    return agent
