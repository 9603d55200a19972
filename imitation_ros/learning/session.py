"""The em_learner's logic without ROS: feeds decoded stream messages to the core's
:class:`ImitationLearner`, decides when to refit, and reports each fit as diagnostic values.

The live node, a bag replay and an offline refit from a bag all run this class, so given the same
messages they fit at the same points and give the same estimates.

When to refit, every ``refit_every`` mentor steps:

- ``sync``: when both streams have reached the next multiple of ``refit_every`` (the phase is
  complete). Messages beyond it are held back until that fit is done, so the fits see exactly the
  data up to each phase whatever order the two streams arrive in. A stream has reached the phase
  when its last step has, or when two consecutive steps beyond it are held (it went on without
  the phase's last message): one message ahead, which anyone can forge, completes no phase.
- ``free``: as soon as the mentor's step counter reaches (or, after lost messages, passes) the
  next multiple; the observer's stream is taken as far as it has arrived. A mentor stream that
  resumes from an earlier step (a restart) counts from there.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, replace
from typing import NamedTuple

import numpy as np

from imitation_ros import settings
from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.domain.sensor import Sensor, frame_observation
from imitation_ros.learning.checkpoint import restore_checkpoint
from imitation_ros.learning.em import DynamicsEstimate
from imitation_ros.learning.evaluation import Evaluation
from imitation_ros.learning.learner import (
    FitJob,
    FitReport,
    Fitted,
    ImitationLearner,
    LearnerState,
)
from imitation_ros.learning.reward_informed import RewardInformedPlanner
from imitation_ros.messages import Experience, MentorState, ObservationFrame
from imitation_ros.seeding import component_rng


class MentorObservation(NamedTuple):
    """A mentor/observation frame as the learner's sensor reads it (None: not detected)."""

    step: int
    observation: object


class LearnerSession:
    def __init__(self, n_states: int, n_actions: int, factoring: LocationFactoring | None,
                 seed: int, run: int, refit_every: int, mode: str, em_options: dict,
                 evaluation: Evaluation | None = None,
                 max_step_jump: int = settings.default("max_step_jump"),
                 planner: RewardInformedPlanner | None = None, sensor: Sensor | None = None,
                 window: int = settings.default("observation_window")):
        """``sensor``: the mentor is seen through it (frames, :meth:`mentor_frame`) and every
        refit is the forward-backward EM; None: its states arrive (:meth:`mentor`). ``window``
        (the ``observation_window`` setting, a sensor's only): each refit smooths only the last
        this many frames (0: all of them)."""
        if refit_every < 1:
            raise ValueError(f"refit_every must be >= 1, got {refit_every}")
        if planner is not None and planner.rewards.shape != (n_states, n_actions):
            raise ValueError(f"observer_policy plan: the map has {planner.rewards.shape[0]} "
                             f"states x {planner.rewards.shape[1]} actions, the learner "
                             f"{n_states} x {n_actions}")
        self.learner = ImitationLearner(n_states, n_actions, factoring=factoring,
                                        rng=component_rng(seed, "learner", run),
                                        max_step_jump=max_step_jump, sensor=sensor,
                                        window=window or None, **em_options)
        self.refit_every, self.sync = refit_every, mode == "sync"
        self.evaluation, self.planner = evaluation, planner
        self._plan: tuple[int, np.ndarray] | None = None
        self.target = refit_every
        #: sync mode: the messages beyond the phase, by stream in arrival order (at most
        #: max_step_jump each), their steps, and whether two of those are consecutive
        self.held: dict[str, list[MentorState | Experience]] = {"mentor": [], "observer": []}
        self.held_steps: dict[str, set[int]] = {"mentor": set(), "observer": set()}
        self.held_in_a_row = {"mentor": False, "observer": False}
        self.reward = self.mentor_reward = 0.0
        #: fits started and not finished yet
        self.unfinished = 0

    # -- evidence ------------------------------------------------------------------------------
    def reject(self, who: str, kind: str) -> None:
        """Count a message of stream ``who`` the learner never saw: one that could not even be
        decoded (``kind`` from ContractError), or a second one for a held step."""
        self.learner.rejected[f"{who}_{kind}"] += 1

    def mentor(self, msg: MentorState) -> None:
        if self._hold("mentor", msg):
            return
        admission = self.learner.observe_mentor(msg.step, msg.state, msg.episode_start)
        previous = admission.previous
        if previous is not None and self.evaluation is not None:
            mdp, actions = self.evaluation.mdp, self.evaluation.mentor.actions
            self.mentor_reward += float(mdp.rewards[previous, actions[previous]])
        if admission.resumed and not self.sync:
            # a restarted mentor counts from its new step
            self.target = (msg.step // self.refit_every + 1) * self.refit_every

    def mentor_frame(self, frame: ObservationFrame) -> None:
        """One mentor/observation frame (a learner with a sensor): read by the sensor (one it
        cannot have made is rejected, ``bad_observation``), then held or taken as
        :meth:`mentor` takes a state."""
        try:
            observation = frame_observation(self.learner.sensor, frame)
        except ValueError:
            self.reject("mentor", "bad_observation")
            return
        self.mentor_observation(MentorObservation(frame.step, observation))

    def mentor_observation(self, msg: MentorObservation) -> None:
        if not self._hold("mentor", msg):
            self.learner.observe_mentor_observation(msg.step, msg.observation)

    def experience(self, msg: Experience) -> None:
        if self._hold("observer", msg, msg.action):
            return
        previous = self.learner.observe_observer(msg.step, msg.state, msg.action,
                                                 msg.episode_start).previous
        if previous is not None and self.evaluation is not None:
            self.reward += float(self.evaluation.mdp.rewards[previous, msg.action])

    def _hold(self, who: str, msg, action: int | None = None) -> bool:
        """In sync mode, keep messages of the next phases until this phase's fit is done. A
        message the learner must reject whatever comes next (wrong by itself, beyond the horizon)
        is rejected at once instead, and so is one beyond max_step_jump held ones
        (``held_full``)."""
        if not self.sync or msg.step <= self.target:
            return False
        if isinstance(msg, MentorObservation):
            if self.learner.screen_observation(msg.step, msg.observation):
                return False
        elif self.learner.screen(who, msg.step, msg.state, action, msg.episode_start):
            return False
        held, steps = self.held[who], self.held_steps[who]
        if len(held) >= self.learner.max_step_jump:
            self.reject(who, "held_full")
        else:
            self.held_in_a_row[who] |= msg.step - 1 in steps or msg.step + 1 in steps
            held.append(msg)
            steps.add(msg.step)
        return True

    def restore(self, path) -> None:
        """Resume from a checkpoint of this learner (``learning/checkpoint.py``); the next fit is
        due where it would have been had the learner not stopped."""
        restore_checkpoint(self.learner, path)
        if self.sync:
            self.target = (self.learner.fits + 1) * self.refit_every
        else:
            last = self.learner.mentor_last_step or 0
            self.target = (last // self.refit_every + 1) * self.refit_every

    # -- fitting -------------------------------------------------------------------------------
    def _reached(self, who: str, last_step: int | None) -> bool:
        return self.held_in_a_row[who] or (last_step is not None and last_step >= self.target)

    def fit_due(self) -> bool:
        if not self._reached("mentor", self.learner.mentor_last_step):
            return False
        return not self.sync or self._reached("observer",
                                              self.learner.observer_stream.last_step)

    def fit(self) -> dict:
        """Refit now; return the fit's diagnostic values. Then release held messages."""
        return self.finish_fit(self.start_fit().run())

    def start_fit(self, keep_state: bool = False) -> "PendingFit":
        """Start the refit that is due: what it fits (a copy of the counts), its seed and the
        intake's diagnostic values are fixed now, and the session goes on at once (sync mode:
        the held messages of the next phase are taken). The fit itself is
        :meth:`PendingFit.run`, which may run in another thread while the session takes more
        messages; :meth:`finish_fit` installs it. Fits finish in the order they started.
        ``keep_state``: keep the learner's state as of now too, so that the fit's
        :meth:`PendingFit.learner_state` is what the learner was just after it (a checkpoint)."""
        learner = self.learner
        T = self.target if self.sync else learner.mentor_last_step
        job = learner.start_fit()
        self.unfinished += 1
        pending = PendingFit(job, self._intake_values(T, learner.fits + self.unfinished), T,
                             max(learner.observer_stream.last_step or 0, 0), self.reward,
                             self.mentor_reward,
                             # with a planner, evaluated as it finishes (around its plan)
                             self.evaluation if self.planner is None else None,
                             learner.to_state() if keep_state else None)
        self.reward = self.mentor_reward = 0.0
        self.target = (T // self.refit_every + 1) * self.refit_every
        if self.sync:
            mentor = self.mentor if learner.sensor is None else self.mentor_observation
            for who, feed in (("mentor", mentor), ("observer", self.experience)):
                held = self.held[who]
                self.held[who] = [msg for msg in held if msg.step > self.target]
                steps = self.held_steps[who] = {msg.step for msg in self.held[who]}
                self.held_in_a_row[who] = any(step + 1 in steps for step in steps)
                for msg in held:
                    if msg.step <= self.target:
                        feed(msg)
        return pending

    def finish_fit(self, pending: "PendingFit") -> dict:
        """Make a run :class:`PendingFit`'s estimate the learner's; return its diagnostic
        values."""
        report = self.learner.finish_fit(pending.fitted)
        self.unfinished -= 1
        if self.planner is not None:
            # planned on the counts the fit saw, whatever came since (as an inline fit would)
            fitted = copy.copy(self.learner)
            fitted.stats = pending.fitted.stats
            self._plan = (self.learner.fits, self.planner.policy(fitted))
            if self.evaluation is not None:
                pending.values |= _metric_values(self.evaluation, fitted, pending.T,
                                                 pending.observer_steps, pending.reward,
                                                 pending.mentor_reward, report, self._plan[1])
        return pending.values

    def values(self, T: int = 0, report: FitReport | None = None) -> dict:
        """Diagnostic values of the current estimate (``report`` None: before any fit)."""
        learner = self.learner
        values = self._intake_values(T, learner.fits) | _estimate_values(learner.model, report)
        if self.evaluation is not None:
            values |= _metric_values(self.evaluation, learner, T,
                                     max(learner.observer_stream.last_step or 0, 0),
                                     self.reward, self.mentor_reward, report, self.policy())
        return values

    def _intake_values(self, T: int, fit: int) -> dict:
        """The diagnostic values of what the streams brought so far."""
        learner = self.learner
        mentor, observer = learner.mentor_stream, learner.observer_stream
        mentor_step = learner.mentor_last_step
        frames = {} if learner.sensor is None else \
            {"n_mentor_frames": learner.observations.n_frames}
        return {
            "fit": fit, "T": T,
            "mentor_step": -1 if mentor_step is None else mentor_step,
            "observer_step": -1 if observer.last_step is None else observer.last_step,
            "n_mentor": learner.stats.n_mentor, "n_observer": learner.stats.n_observer,
            "n_distinct": learner.stats.n_distinct, **frames,
            "mentor_gaps": mentor.gaps, "mentor_lost_steps": mentor.lost_steps,
            "observer_gaps": observer.gaps, "observer_lost_steps": observer.lost_steps,
            "mentor_episodes": mentor.episodes, "observer_episodes": observer.episodes,
            "mentor_held": len(self.held["mentor"]), "observer_held": len(self.held["observer"]),
            "rejected": sum(learner.rejected.values()),
            **{f"rejected_{kind}": n for kind, n in sorted(learner.rejected.items())},
        }

    def policy(self) -> np.ndarray:
        """[S, A]: what learner/policy carries, pi-hat^m or (with a ``planner``, ParamImit+R)
        the observer's plan."""
        if self.planner is None:
            return self.learner.pi_hat
        # planned once per fit (the node publishes it and evaluates it)
        if self._plan is None or self._plan[0] != self.learner.fits:
            self._plan = (self.learner.fits, self.planner.policy(self.learner))
        return self._plan[1]

    def dynamics(self) -> DynamicsEstimate:
        """The current tau estimate (sparse: ``.dense()`` is [contexts, actions, outcomes])."""
        return self.learner.model.tau_


class PendingFit:
    """A refit :meth:`LearnerSession.start_fit` started: :meth:`run` fits (and evaluates) on
    what was fixed then, touching nothing of the session, so it may run in a worker thread;
    then ``fitted`` and ``values`` (the fit's diagnostic values) are set."""

    def __init__(self, job: FitJob, intake: dict, T: int, observer_steps: int, reward: float,
                 mentor_reward: float, evaluation: Evaluation | None,
                 state: LearnerState | None = None):
        self.job, self.intake, self.T, self.observer_steps = job, intake, T, observer_steps
        self.reward, self.mentor_reward, self.evaluation = reward, mentor_reward, evaluation
        self.state = state
        self.fitted: Fitted | None = None
        self.values: dict = {}

    def learner_state(self) -> LearnerState:
        """The learner's state just after this fit (started with ``keep_state``), whatever it
        took since: what a learner fitting inline would have checkpointed."""
        return replace(self.state, fits=self.intake["fit"], model=self.fitted.model.to_state(),
                       settled=getattr(self.fitted.model, "settled_", None))

    def run(self) -> "PendingFit":
        fitted = self.job.run()
        report = fitted.report()
        values = self.intake | _estimate_values(fitted.model, report)
        if self.evaluation is not None:
            values |= _metric_values(self.evaluation, fitted, self.T, self.observer_steps,
                                     self.reward, self.mentor_reward, report)
        self.fitted, self.values = fitted, values
        return self


def _estimate_values(model, report: FitReport | None) -> dict:
    return {
        "em_iterations": 0 if report is None else report.iterations,
        "converged": True if report is None else report.converged,
        "log_likelihood": model.log_likelihood_,
        "objective": model.objective_,
        "fit_seconds": 0.0 if report is None else report.seconds,
    }


def _metric_values(evaluation: Evaluation, fitted, T: int, observer_steps: int, reward: float,
                   mentor_reward: float, report: FitReport | None,
                   behaviour: np.ndarray | None = None) -> dict:
    metrics = evaluation.metrics(fitted, T, observer_steps, reward, mentor_reward, report,
                                 behaviour)
    return asdict(metrics) | {"value_start_mentor": evaluation.value_start_mentor}
