"""The pacing both simulators share (mentor_sim, observer_agent).

A simulator publishes its first message (step 0, episode start) once ``min_subscribers`` match
its stream topic and the learner's first estimate has arrived (free mode: unless
``wait_for_learner`` is false), then steps:

- ``sync``: a phase of ``refit_every`` steps for every learner/policy received (the first policy,
  the learner's estimate before any data, releases phase 1), up to ``t_max``. The learner fits
  once it has a phase's last step, so if that one message is lost the lockstep would stall: a
  simulator that hears no new policy ``resend_after`` seconds after finishing a phase sends that
  message again (a learner that did get it ignores the repeat, counted as ``repeated_step``);
- ``free``: one step per timer tick at ``rate`` Hz, up to ``t_max`` (0 = no limit).

Until its first message it logs what it waits for (runtime's StartupReport).
In free mode ``rate`` may change while it runs (``ros2 param set``): from the next step on; sync
mode refuses it, as the learner's estimates pace the steps there.

learner/policy is read with a reliable KEEP_ALL history (acknowledged once taken), so a publisher
flooding the topic cannot push the learner's estimate out of a shared queue before it is taken;
an error escaping the policy callback is logged, counted (``internal_error``) and survived.
"""

from __future__ import annotations

import collections
import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile

from imitation_ros.ros import contract
from imitation_ros.ros.runtime import (
    StartupReport,
    accept_changes,
    declare,
    guarded,
    waiting_for_clock,
    world_mdp,
)

#: How often a waiting simulator checks whether its subscribers have arrived.
WAIT_PERIOD = 0.02
#: Rejected policies are logged at most once per this many seconds (the diagnostics count all).
REJECTION_LOG_PERIOD = 5.0


class LogThrottle:
    """Whether to log now: yes at most once per ``period`` seconds. Asked before a log call that
    could come once per received message: an rclpy log call inspects its caller's frame every
    time, throttled or not (some 0.2 ms), and a flood of messages would spend its time there."""

    def __init__(self, period: float):
        self.period, self.next = period, 0.0

    def __call__(self) -> bool:
        now = time.monotonic()
        if now < self.next:
            return False
        self.next = now + self.period
        return True


class SimulatorNode(Node):
    """Base of the two simulators: subclasses define ``stream_topic``, ``pose_topic``,
    ``diagnostics_topic``, ``state`` (the current state), :meth:`first_message` and :meth:`step`
    (one step; returns the message to publish)."""

    stream_topic: contract.Topic
    pose_topic: contract.Topic
    diagnostics_topic: contract.Topic

    def __init__(self, name: str):
        super().__init__(name)
        self.params = declare(self, name)
        self.mode = self.params.mode
        self.mdp = world_mdp(self.params)
        self.n_rows = self.mdp.grid.shape[0]
        self.limit = self.params.t_max if self.params.t_max > 0 else math.inf
        self.t = 0
        self.started = False
        self.policies = 0
        self.last_stream_msg, self.last_sent, self.resent = None, 0.0, 0
        self.stream = self.create_publisher(self.stream_topic.msg_type, self.stream_topic.name,
                                            self.stream_topic.qos)
        self.pose = self.create_publisher(self.pose_topic.msg_type, self.pose_topic.name,
                                          self.pose_topic.qos)
        self.rejected: collections.Counter[str] = collections.Counter()
        self.rejection_log = LogThrottle(REJECTION_LOG_PERIOD)
        self.internal_errors = 0
        qos = contract.POLICY.qos
        self.policy_sub = self.create_subscription(
            contract.POLICY.msg_type, contract.POLICY.name,
            guarded(self, self._on_policy_message, self._internal_error),
            QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=qos.reliability,
                       durability=qos.durability))
        self.diagnostics = self.create_publisher(self.diagnostics_topic.msg_type,
                                                 self.diagnostics_topic.name,
                                                 self.diagnostics_topic.qos)
        if self.mode == "free":
            self.timer = self.create_timer(1.0 / self.params.rate, self._free_tick)
        else:
            self.timer = self.create_timer(WAIT_PERIOD, self._advance)
        accept_changes(self, name, self.params, self.refuse_change, self.apply_changes)
        self.startup = StartupReport(self, self._waiting_for)

    # -- subclass interface -------------------------------------------------------------------
    def first_message(self):
        raise NotImplementedError

    def step(self):
        raise NotImplementedError

    def on_policy(self, pi_hat: contract.CompactPolicy) -> None:
        """A new estimate pi_hat (compact, of this world's S x A) arrived (the observer acts
        around it)."""

    def refuse_change(self, name: str, value) -> str | None:
        """Why a writable parameter may not change now (None: it may)."""
        if name == "rate" and self.mode == "sync":
            return "sync mode: the learner's estimates pace the steps, rate applies in free mode"
        return None

    def apply_changes(self, changed: dict) -> None:
        """Use changed parameters (``self.params`` has them) from the next step or phase on."""
        if "rate" in changed and not self.timer.is_canceled():
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / self.params.rate, self._free_tick)

    def _waiting_for(self) -> list[str]:
        """What keeps the first message back (empty once it is sent)."""
        if self.started:
            return []
        missing = waiting_for_clock(self)
        if not self.policies and (self.mode == "sync" or self.params.wait_for_learner):
            missing.append(f"the learner's first estimate on {self.policy_sub.topic_name} (is "
                           "em_learner running, in this domain and namespace?"
                           + (" wait_for_learner:=false starts without it)" if
                              self.mode == "free" else ")"))
        have, need = self.stream.get_subscription_count(), self.params.min_subscribers
        if have < need:
            missing.append(f"{need} subscriber(s) of {self.stream.topic_name}, {have} so far "
                           "(the learner, and a recorder if one is expected; min_subscribers "
                           "sets how many)")
        return missing

    # -- pacing --------------------------------------------------------------------------------
    def _ready(self) -> bool:
        if not self.started and (self.policies or not self.params.wait_for_learner) and \
                self.stream.get_subscription_count() >= self.params.min_subscribers:
            self.started = True
            self._publish(self.first_message(), self.state)
        return self.started

    def _publish(self, msg, state: int) -> None:
        self.stream.publish(msg)
        self.last_stream_msg, self.last_sent = msg, time.monotonic()
        self.pose.publish(contract.encode_pose(self.mdp.cell_of_state(state), self.n_rows,
                                               self.get_clock().now().to_msg()))

    def _step_once(self) -> None:
        self.t += 1
        msg = self.step()
        self._publish(msg, self.state)
        if self.t >= self.limit and self.mode == "free":
            self.timer.cancel()     # done: idle without waking up

    def _free_tick(self) -> None:
        if self._ready() and self.t < self.limit:
            self._step_once()

    def _advance(self) -> None:
        """Sync mode: run every phase the received policies have released."""
        if not self._ready():
            return
        released = self.policies * self.params.refit_every
        while self.t < min(self.limit, released):
            self._step_once()
        if self.t >= released and self.t > 0 and self.t % self.params.refit_every == 0:
            self._resend_if_unanswered()
        elif self.t >= self.limit:
            self.timer.cancel()     # the last phase is answered: idle without waking up

    def _resend_if_unanswered(self) -> None:
        """Sync mode, waiting for the policy that closes a phase: send the phase's last
        message again once ``resend_after`` seconds have passed without it."""
        period = self.params.resend_after
        if period > 0 and time.monotonic() - self.last_sent >= period:
            self.resent += 1
            self.get_logger().warning(
                f"no {contract.POLICY.name} {period:g} s after step {self.t}: sending it again "
                f"(resend {self.resent})", throttle_duration_sec=REJECTION_LOG_PERIOD)
            self.stream.publish(self.last_stream_msg)
            self.last_sent = time.monotonic()

    def _on_policy_message(self, msg) -> None:
        try:
            pi_hat = contract.decode_policy(msg, (self.mdp.n_states, self.mdp.n_actions))
        except contract.ContractError as exc:
            self._reject(exc)
            return
        self.policies += 1
        self.on_policy(pi_hat)
        if self.mode == "sync":
            self._advance()

    def _reject(self, exc: contract.ContractError) -> None:
        """Count a policy that is not one, log it (throttled) and report the counts."""
        self.rejected[exc.kind] += 1
        if self.rejection_log():
            self.get_logger().warning(f"ignoring a learner/policy message ({exc.kind}): {exc}")
        self._report(f"rejected a {contract.POLICY.name} message: {exc}")

    def _internal_error(self) -> None:
        self.internal_errors += 1
        self._report(f"internal error on a {contract.POLICY.name} message")

    def _report(self, message: str) -> None:
        """A WARN status with the counts of what went wrong with learner/policy messages."""
        values = {"rejected": sum(self.rejected.values()), "policies": self.policies, "t": self.t,
                  "internal_error": self.internal_errors,
                  **{f"rejected_policy_{kind}": n for kind, n in sorted(self.rejected.items())}}
        self.diagnostics.publish(contract.encode_diagnostics(
            self.get_fully_qualified_name(), message, values, level=DiagnosticStatus.WARN,
            stamp=self.get_clock().now().to_msg()))

    def on_shutdown(self) -> None:
        """Nothing to flush: every step was published when taken."""
