"""The paper's batch protocol (section 3.1), one run at a time.

A run has three components, each with its own seeded stream (:func:`component_rng`): the mentor
follows pi^m in its copy of the world, the observer acts epsilon-greedy around the latest
estimate in its own copy, and the learner refits (tau, pi^m) after every phase of ``step`` steps
on all data so far. The ROS nodes in sync mode run exactly these components and give the same
numbers.
"""

from __future__ import annotations

import functools
from dataclasses import asdict

import numpy as np

from imitation_ros.config import MODELS, ProtocolConfig
from imitation_ros.control.exploration import ObserverPolicy
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.errors import UserError
from imitation_ros.learning.evaluation import PhaseMetrics, TruthCache, phase_metrics
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.seeding import component_rng


def solved_world(config: ProtocolConfig) -> tuple[FlagWorldMDP, Mentor]:
    """The config's MDP and its solved mentor, built once per process: on a large map solving the
    mentor costs far more than a run (81 s at 10^6 states), and every run of a sweep that a
    worker process takes shares its world. Neither is changed by a run."""
    return _solved_world(config.map_text, config.slip, config.gamma, config.value_tol)


@functools.lru_cache(maxsize=2)
def _solved_world(map_text: str, slip: float, gamma: float, value_tol: float):
    mdp = ProtocolConfig(map_text=map_text, slip=slip, gamma=gamma).mdp()
    return mdp, Mentor.solve(mdp, value_tol)


class ImitationRun:
    """One run of the protocol for one model. Call :meth:`phase` ``t_max / step`` times."""

    def __init__(self, config: ProtocolConfig, model: str, run: int = 0,
                 mdp: FlagWorldMDP | None = None, mentor: Mentor | None = None):
        if model not in MODELS:
            raise UserError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
        self.config, self.model_name, self.run = config, model, run
        if mdp is None and mentor is None:
            mdp, mentor = solved_world(config)
        self.mdp = mdp or config.mdp()
        self.mentor = mentor or Mentor.solve(self.mdp, config.value_tol)
        #: kept across the phases' evaluations (the LUs of the blocks whose policy stays)
        self.truth = TruthCache(self.mdp)
        mdp, seed = self.mdp, config.seed
        self.mentor_env = GridEnvironment(mdp, component_rng(seed, "mentor", run))
        observer_rng = component_rng(seed, "observer", run)
        self.observer_env = GridEnvironment(mdp, observer_rng)
        self.observer = ObserverPolicy(mdp.n_states, mdp.n_actions, config.epsilon, observer_rng)
        factoring = mdp.factoring() if model == "factored" else None
        self.learner = ImitationLearner(mdp.n_states, mdp.n_actions, factoring=factoring,
                                        rng=component_rng(seed, "learner", run),
                                        **self.learner_options(), **asdict(config.em))
        #: ParamImit+R (``config.plan.policy == "plan"``): the observer acts around its plan
        self.planner = config.plan.planner(mdp)
        self.t = 0
        self.observe_mentor(0, self.mentor_env.state, episode_start=True)
        self.learner.observe_observer(0, self.observer_env.state, -1, episode_start=True)

    def learner_options(self) -> dict:
        """More options of the learner (a subclass's: its sensor)."""
        return {}

    def observe_mentor(self, t: int, state: int, episode_start: bool = False) -> None:
        """Hand the learner the mentor's state at ``t`` (here as it is)."""
        self.learner.observe_mentor(t, state, episode_start=episode_start)

    def mentor_step(self) -> tuple[int, float]:
        return self.mentor_env.step(int(self.mentor.actions[self.mentor_env.state]))

    def observer_step(self) -> tuple[int, int, float]:
        action = self.observer.act(self.observer_env.state)
        state, reward = self.observer_env.step(action)
        return state, action, reward

    def phase(self) -> PhaseMetrics:
        """``step`` more steps of mentor and observer, a refit, and the metrics at the new T."""
        reward = mentor_reward = 0.0
        for _ in range(self.config.step):
            self.t += 1
            state, r = self.mentor_step()
            self.observe_mentor(self.t, state)
            mentor_reward += r
            state, action, r = self.observer_step()
            self.learner.observe_observer(self.t, state, action)
            reward += r
        report = self.learner.fit()
        self.observer.set_estimate(self.behaviour(), steps_taken=self.t)
        return self.metrics(reward, mentor_reward, report.seconds, report.iterations,
                            report.converged)

    def metrics(self, reward: float = 0.0, mentor_reward: float = 0.0, fit_seconds: float = 0.0,
                iterations: int = 0, converged: bool = True) -> PhaseMetrics:
        return phase_metrics(self.mdp, self.mentor, self.learner, self.observer, self.t, reward,
                             mentor_reward, fit_seconds, iterations, converged, truth=self.truth)

    def behaviour(self, explore: bool = True) -> np.ndarray:
        """[S, A]: what the observer acts around, pi-hat^m or (ParamImit+R) the plan;
        ``explore`` False: the plan without its optimism."""
        if self.planner is None:
            return self.learner.pi_hat
        return self.planner.policy(self.learner, explore=explore)

    def freeze(self) -> None:
        """The observer learns no more (Fig. 2b's phase 2): ParamImit+R drops the optimism,
        which promised only what trying would teach; epsilon stays where it is."""
        if self.planner is not None:
            self.observer.set_estimate(self.behaviour(explore=False), steps_taken=self.t)

    def run_all(self) -> list[PhaseMetrics]:
        """The metrics at T = 0, step, 2 step, ..., t_max."""
        curve = [self.metrics()]
        for _ in range(self.config.t_max // self.config.step):
            curve.append(self.phase())
        return curve
