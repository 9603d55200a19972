"""Shared by the reliability tests: a context of our own for test-side nodes, the streams the
simulators publish (reproduced with the core), and the reference learner they must agree with."""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from imitation_ros.config import EMSettings, ProtocolConfig
from imitation_ros.control.exploration import EpsilonSchedule, ObserverPolicy
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.seeding import component_rng

#: The world every node builds with default parameters.
MDP = FlagWorldMDP(flagworld(), slip=ProtocolConfig.slip, gamma=ProtocolConfig.gamma)


def mentor_states(n_steps: int, seed: int, run: int = 0) -> list[int]:
    """The states mentor_sim publishes at steps 0..n_steps (default world)."""
    mentor = Mentor.solve(MDP, ProtocolConfig.value_tol)
    env = GridEnvironment(MDP, component_rng(seed, "mentor", run))
    states = [env.state]
    for _ in range(n_steps):
        states.append(env.step(int(mentor.actions[env.state]))[0])
    return states


def observer_sync_stream(policies: list[np.ndarray], refit_every: int, seed: int,
                         run: int = 0) -> list[tuple[int, bool, int, int]]:
    """observer_agent's messages in sync mode given the policies it received, one phase each."""
    rng = component_rng(seed, "observer", run)
    env = GridEnvironment(MDP, rng)
    observer = ObserverPolicy(MDP.n_states, MDP.n_actions, EpsilonSchedule(), rng)
    stream, t = [], 0
    for pi_hat in policies:
        observer.set_estimate(pi_hat, steps_taken=t)
        if t == 0:
            stream.append((0, True, env.state, -1))
        for _ in range(refit_every):
            action = observer.act(env.state)
            t += 1
            stream.append((t, False, env.step(action)[0], action))
    return stream


def random_observer_stream(n_steps: int, seed: int) -> list[tuple[int, bool, int, int]]:
    """An observer acting uniformly at random: (step, episode_start, state, action)."""
    rng = np.random.default_rng(seed)
    env = GridEnvironment(MDP, rng)
    stream = [(0, True, env.state, -1)]
    for t in range(1, n_steps + 1):
        action = int(rng.integers(MDP.n_actions))
        stream.append((t, False, env.step(action)[0], action))
    return stream


def reference_learner(model: str, seed: int, run: int = 0) -> ImitationLearner:
    """The learner em_learner builds with default EM settings."""
    return ImitationLearner(MDP.n_states, MDP.n_actions,
                            factoring=MDP.factoring() if model == "factored" else None,
                            rng=component_rng(seed, "learner", run), **asdict(EMSettings()))


def sync_reference_fits(learner: ImitationLearner, mentor, observer, refit_every: int,
                        n_fits: int) -> list[dict]:
    """What a sync-mode learner does with these (clean) streams: phase k takes the messages with
    step in ((k-1) R, k R] (phase 1 also step 0), then refits. One dict per fit."""
    def phase(step):
        return max(1, math.ceil(step / refit_every))

    fits = []
    for k in range(1, n_fits + 1):
        for step, start, state in (m for m in mentor if phase(m[0]) == k):
            learner.observe_mentor(step, state, start)
        for step, start, state, action in (m for m in observer if phase(m[0]) == k):
            learner.observe_observer(step, state, action, start)
        learner.fit()
        fits.append(fit_summary(learner))
    return fits


def fit_summary(learner: ImitationLearner) -> dict:
    """The fields of a fit that a live learner's diagnostics report too."""
    return {"fit": learner.fits, "n_mentor": learner.stats.n_mentor,
            "n_observer": learner.stats.n_observer, "n_distinct": learner.stats.n_distinct,
            "log_likelihood": learner.model.log_likelihood_,
            "objective": learner.model.objective_}


def comparable_metrics(metrics) -> dict:
    """A fit's PhaseMetrics but its wall time, NaN (no visited state yet) as None so it
    compares."""
    return {k: None if isinstance(v, float) and math.isnan(v) else v
            for k, v in asdict(metrics).items() if k != "fit_seconds"}


def diagnostics_summary(values: dict) -> dict:
    return {key: values[key] for key in ("fit", "n_mentor", "n_observer", "n_distinct",
                                         "log_likelihood", "objective")}



def free_reference_fits(learner: ImitationLearner, mentor, refit_every: int) -> list[dict]:
    """What a free-mode learner does with a (clean) mentor stream alone: it refits whenever the
    step reaches a multiple of refit_every. One dict per fit."""
    fits = []
    for step, start, state in mentor:
        learner.observe_mentor(step, state, start)
        if step and step % refit_every == 0:
            learner.fit()
            fits.append(fit_summary(learner))
    return fits
