"""The em_learner's logic without ROS: feeds decoded stream messages to the core's
:class:`ImitationLearner`, decides when to refit, and reports each fit as diagnostic values.

The live node, a bag replay and an offline refit from a bag all run this class, so given the same
messages they fit at the same points and give the same estimates.

When to refit, every ``refit_every`` mentor steps:

- ``sync``: when both streams have reached the next multiple of ``refit_every`` (the phase is
  complete). Messages beyond it are held back until that fit is done, so the fits see exactly the
  data up to each phase whatever order the two streams arrive in.
- ``free``: as soon as the mentor's step counter reaches (or, after lost messages, passes) the
  next multiple; the observer's stream is taken as far as it has arrived.
"""

from __future__ import annotations

import collections
from dataclasses import asdict

import numpy as np

from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.learning.checkpoint import restore_checkpoint
from imitation_ros.learning.evaluation import Evaluation
from imitation_ros.learning.learner import FitReport, ImitationLearner
from imitation_ros.messages import Experience, MentorState
from imitation_ros.seeding import component_rng


class LearnerSession:
    def __init__(self, n_states: int, n_actions: int, factoring: LocationFactoring | None,
                 seed: int, run: int, refit_every: int, mode: str, em_options: dict,
                 evaluation: Evaluation | None = None):
        if refit_every < 1:
            raise ValueError(f"refit_every must be >= 1, got {refit_every}")
        self.learner = ImitationLearner(n_states, n_actions, factoring=factoring,
                                        rng=component_rng(seed, "learner", run), **em_options)
        self.refit_every, self.sync = refit_every, mode == "sync"
        self.evaluation = evaluation
        self.target = refit_every
        self.held = {"mentor": collections.deque(), "observer": collections.deque()}
        self.reward = self.mentor_reward = 0.0

    # -- evidence ------------------------------------------------------------------------------
    def reject(self, who: str, kind: str) -> None:
        """Count a message that could not even be decoded (``kind`` from ContractError)."""
        self.learner.rejected[f"{who}_{kind}"] += 1

    def mentor(self, msg: MentorState) -> None:
        if self._hold("mentor", msg):
            return
        admission = self.learner.observe_mentor(msg.step, msg.state, msg.episode_start)
        previous = admission.previous
        if previous is not None and self.evaluation is not None:
            mdp, actions = self.evaluation.mdp, self.evaluation.mentor.actions
            self.mentor_reward += float(mdp.rewards[previous, actions[previous]])
        if admission.accepted and not self.sync and msg.episode_start and \
                msg.step < self.target - self.refit_every:
            # a restarted mentor counts from its new step
            self.target = (msg.step // self.refit_every + 1) * self.refit_every

    def experience(self, msg: Experience) -> None:
        if self._hold("observer", msg, msg.action):
            return
        previous = self.learner.observe_observer(msg.step, msg.state, msg.action,
                                                 msg.episode_start).previous
        if previous is not None and self.evaluation is not None:
            self.reward += float(self.evaluation.mdp.rewards[previous, msg.action])

    def _hold(self, who: str, msg, action: int | None = None) -> bool:
        """In sync mode, keep messages of the next phase until this phase's fit is done. A message
        wrong by itself is not held but rejected at once: held, it would complete the phase."""
        if self.sync and not self.learner.invalid(msg.step, msg.state, action,
                                                  msg.episode_start) and \
                (self.held[who] or msg.step > self.target):
            self.held[who].append(msg)
            return True
        return False

    def restore(self, path) -> None:
        """Resume from a checkpoint of this learner (``learning/checkpoint.py``); the next fit is
        due where it would have been had the learner not stopped."""
        restore_checkpoint(self.learner, path)
        if self.sync:
            self.target = (self.learner.fits + 1) * self.refit_every
        else:
            last = self.learner.mentor_stream.last_step or 0
            self.target = (last // self.refit_every + 1) * self.refit_every

    # -- fitting -------------------------------------------------------------------------------
    def _reached(self, who: str, stream) -> bool:
        return bool(self.held[who]) or (stream.last_step is not None and
                                        stream.last_step >= self.target)

    def fit_due(self) -> bool:
        if not self._reached("mentor", self.learner.mentor_stream):
            return False
        return not self.sync or self._reached("observer", self.learner.observer_stream)

    def fit(self) -> dict:
        """Refit now; return the fit's diagnostic values. Then release held messages."""
        report = self.learner.fit()
        T = self.target if self.sync else self.learner.mentor_stream.last_step
        values = self.values(T, report)
        self.reward = self.mentor_reward = 0.0
        self.target = (T // self.refit_every + 1) * self.refit_every
        if self.sync:
            held, self.held = self.held, {"mentor": collections.deque(),
                                          "observer": collections.deque()}
            for msg in held["mentor"]:
                self.mentor(msg)
            for msg in held["observer"]:
                self.experience(msg)
        return values

    def values(self, T: int = 0, report: FitReport | None = None) -> dict:
        """Diagnostic values of the current estimate (``report`` None: before any fit)."""
        learner = self.learner
        mentor, observer = learner.mentor_stream, learner.observer_stream
        values = {
            "fit": learner.fits, "T": T,
            "mentor_step": -1 if mentor.last_step is None else mentor.last_step,
            "observer_step": -1 if observer.last_step is None else observer.last_step,
            "n_mentor": learner.stats.n_mentor, "n_observer": learner.stats.n_observer,
            "n_distinct": learner.stats.n_distinct,
            "mentor_gaps": mentor.gaps, "mentor_lost_steps": mentor.lost_steps,
            "observer_gaps": observer.gaps, "observer_lost_steps": observer.lost_steps,
            "mentor_episodes": mentor.episodes, "observer_episodes": observer.episodes,
            "rejected": sum(learner.rejected.values()),
            **{f"rejected_{kind}": n for kind, n in sorted(learner.rejected.items())},
            "em_iterations": 0 if report is None else report.iterations,
            "converged": True if report is None else report.converged,
            "log_likelihood": learner.model.log_likelihood_,
            "objective": learner.model.objective_,
            "fit_seconds": 0.0 if report is None else report.seconds,
        }
        if self.evaluation is not None:
            steps = max(observer.last_step or 0, 0)
            metrics = self.evaluation.metrics(learner, T, steps, self.reward, self.mentor_reward,
                                              report)
            values.update(asdict(metrics))
            values["value_start_mentor"] = self.evaluation.value_start_mentor
        return values

    def dynamics(self) -> np.ndarray:
        """The current tau estimate, dense [contexts, actions, outcomes]."""
        return self.learner.model.tau_.dense()
