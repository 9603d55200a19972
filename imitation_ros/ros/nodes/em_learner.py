"""em_learner: estimates (tau, pi^m) by EM from mentor/state and observer/experience.

With ``observation_model`` other than ``exact`` it sees the mentor through a sensor instead: it
reads mentor/observation (PoseWithCovarianceStamped frames in ``map``, from mentor_tracker or any
tracker remapped in; the layout is in :mod:`imitation_ros.messages`) and every refit is the
forward-backward EM of :mod:`imitation_ros.learning.observed`, through the same session (with
``observation_window`` > 0, windowed: only the last that many frames are smoothed again).

It knows only n_states, n_actions and, for the factored model, the factoring: from a JSON file
(``factoring_file``, the output of ``LocationFactoring.to_dict``) or derived from ``map_file``
(n_states too, when ``n_states`` is 0). The true world (``map_file``, ``slip``, ``gamma``) and the
observer's epsilon schedule are read only with ``evaluate`` true, to report errors.

Publishes learner/policy after every fit (and the estimate before any data at start-up, which in
sync mode releases phase 1), learner/diagnostics (one status per fit, sent on /diagnostics too)
and learner/dynamics at shutdown and, if ``dynamics_every`` > 0, every that many fits; its
periodic status on /diagnostics (:mod:`imitation_ros.ros.diagnostics`) is ERROR once a stream
has been silent for ``stale_after`` seconds.

Anyone on the domain may publish on the streams, so the intake is built to be cheap and fair
(:class:`RawStream`): messages are taken raw and checked byte by byte against the contract's
layout before anything is decoded, and each stream is read with a reliable KEEP_ALL history, which
acknowledges a message only once it is taken: every publisher waits in its own history, and a
publisher flooding the topic cannot push another's messages out of a shared queue. A status
whose rejections or errors grew since the last one is a WARN; a stream rejecting more than
FLOOD_RATE messages a second is named in it (``flood``), with the publishers DDS lists on its
topic (rclpy says which publisher sent a message no more than who may have).

At run time (:class:`EMLearner`'s "run-time control" methods): the writable settings
(``refit_every`` in free mode, the epsilon schedule, ``dynamics_every``, ``evaluate``) change
through the parameter services from the next fit or phase on, and three std_srvs/Trigger
services act at once: ``learner/refit`` (free mode), ``learner/save_checkpoint`` and
``learner/publish_dynamics`` (tau-hat on request, on the latched learner/dynamics). The set-up is
split in the steps a lifecycle node takes (configure, activate, deactivate, cleanup), which this
plain node runs at start; :mod:`imitation_ros.ros.nodes.em_learner_managed` is the managed
(lifecycle) node that a lifecycle manager or ``ros2 lifecycle set`` drives through them.
"""

from __future__ import annotations

import collections
import json
import struct
import sys
import time
import traceback
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from std_srvs.srv import Trigger

from imitation_ros import messages
from imitation_ros.config import em_settings, epsilon_schedule, plan_settings
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.domain.sensor import make_sensor
from imitation_ros.errors import UserError
from imitation_ros.learning.checkpoint import save_checkpoint
from imitation_ros.learning.evaluation import Evaluation
from imitation_ros.learning.session import LearnerSession, PendingFit
from imitation_ros.ros import contract
from imitation_ros.ros.diagnostics import NodeHealth, Stream
from imitation_ros.ros.nodes.simulator import WAIT_PERIOD, LogThrottle
from imitation_ros.ros.runtime import (
    StartupReport,
    accept_changes,
    declare,
    guarded,
    run_node,
    waiting_for_clock,
    world_mdp,
)

#: Rejected messages are logged at most once per this many seconds (the diagnostics count all).
REJECTION_LOG_PERIOD = 5.0
#: How long shutdown waits for subscribers to acknowledge the final estimate.
#: (a lost fragment of a large message is resent at Fast DDS's 3 s heartbeat)
FINAL_ACK_SECONDS = 5.0
#: How long a finished fit waits for every subscriber to acknowledge the last estimate before
#: its own replaces it (the estimate topics keep one message; see _last_estimate_acknowledged).
ESTIMATE_ACK_SECONDS = 5.0
#: A stream rejecting more messages a second than this (between two statuses) is flooded.
FLOOD_RATE = 100.0
#: How often the executor looks whether the fit worker is done, while it runs.
FIT_POLL_PERIOD = 0.002
#: The most fits started and not finished (each holds a copy of the counts).
MAX_QUEUED_FITS = 8
#: CDR's little-endian encapsulation: how every rclpy publisher on this kind of machine writes.
CDR_LE = b"\x00\x01"
#: Values of the template messages RawStream checks its offsets with (none 0, all distinct).
TEMPLATE_VALUES = (0x0102030405060708, True, 0x1112131415161718, 0x2122232425262728)


def _aligned(offset: int, alignment: int) -> int:
    return -(-offset // alignment) * alignment


class RawStream:
    """How the learner reads one stream topic: raw, checked against the contract before decoding.

    A contract message has one dimension, one label, a fixed number of int64 values: in
    little-endian CDR its layout bytes are those of any other (only the alignment padding, which
    CDR leaves unset, may differ). So a message whose layout bytes are the contract's is decoded
    from its values alone, and any other little-endian one breaks the layout and is rejected
    (``bad_layout``) without being deserialized: garbage costs a comparison of some 50 bytes.
    Another encoding goes the whole way (deserialized, then decoded), and so does everything
    should this rmw serialize the template otherwise than these offsets say.
    """

    def __init__(self, topic: contract.Topic, template, decode):
        self.topic, self.decode = topic, decode
        raw = serialize_message(template)
        label = template.layout.dim[0].label.encode()
        n_values = len(template.data)
        # offsets past the 4-byte encapsulation: dimension count, label length, label and NUL;
        # (4-aligned) size, stride, data_offset, value count; (8-aligned) the values
        after_label = 8 + len(label) + 1
        counts = _aligned(after_label, 4)
        values = _aligned(counts + 16, 8)
        self.size = 4 + values + 8 * n_values
        self.layout_bytes = ((4, 4 + after_label), (4 + counts, 4 + counts + 16))
        self.template = raw
        self.values_at, self.values_format = 4 + values, f"<{n_values}q"
        dim = template.layout.dim[0]
        self.layout = SimpleNamespace(dim=[SimpleNamespace(label=dim.label, size=dim.size,
                                                           stride=dim.stride)],
                                      data_offset=template.layout.data_offset)
        self.fast = raw[:2] == CDR_LE and len(raw) == self.size and tuple(template.data) == \
            struct.unpack_from(self.values_format, raw, self.values_at)

    def read(self, raw: bytes):
        """The decoded message (the contract's plain value), or a ContractError."""
        if self.fast and raw[:2] == CDR_LE:
            if len(raw) != self.size or any(raw[a:b] != self.template[a:b]
                                            for a, b in self.layout_bytes):
                raise contract.ContractError("bad_layout", f"{self.topic.name}: not the "
                                                           "contract's layout")
            values = struct.unpack_from(self.values_format, raw, self.values_at)
            return self.decode(SimpleNamespace(layout=self.layout, data=values))
        try:
            msg = deserialize_message(raw, self.topic.msg_type)
        except RuntimeError as exc:     # rmw's: not CDR of this type at all
            raise contract.ContractError("bad_layout", f"{self.topic.name}: {exc}") from None
        return self.decode(msg)


def _rejected_by_stream(values: dict) -> dict[str, int]:
    """The rejections of each stream in a fit's diagnostic values (as of the fit's start)."""
    return {who: sum(n for key, n in values.items() if key.startswith(f"rejected_{who}_"))
            for who in ("mentor", "observer")}


def _publisher_name(info) -> str:
    """A publisher's node (namespace and name), or its GID while discovery has no node for it."""
    if info.node_name.startswith("_NODE_NAME_UNKNOWN"):
        return "gid:" + ".".join(f"{byte:02x}" for byte in info.endpoint_gid)
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


def stream_qos(topic: contract.Topic) -> QoSProfile:
    """The learner's QoS for a stream: the contract's reliability and durability (so it matches
    what the simulators offer), KEEP_ALL history (see the module's docstring)."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=topic.qos.reliability,
                      durability=topic.qos.durability)


class EMLearner(Node):
    def __init__(self):
        super().__init__("em_learner")
        self.declare_learner_parameters()
        self.configure_learning()
        self.activate_learning()

    # -- the lifecycle's steps (the plain node takes the first two at start) --------------------
    def declare_learner_parameters(self) -> None:
        """Declare the parameters (values checked) and accept changes to the writable ones."""
        self.params = declare(self, "em_learner")
        self.active, self.configured, self.world = False, False, None
        #: the evaluation a change of ``evaluate`` to true built (apply_changes installs it)
        self.next_evaluation: Evaluation | None = None
        accept_changes(self, "em_learner", self.params, self.refuse_change, self.apply_changes)

    def configure_learning(self) -> None:
        """Build the learner (resumed from the checkpoint if there is one), its publishers,
        subscriptions and services. Stream messages are taken once it is active."""
        p = self.params
        mode = p.mode
        observed = p.observation_model != "exact"
        mdp = self.world = world_mdp(p) if (p.evaluate or p.n_states <= 0 or
                                            p.observer_policy == "plan" or observed or
                                            (p.model == "factored" and not p.factoring_file)) \
            else None
        n_states = p.n_states if p.n_states > 0 else mdp.n_states
        factoring = self._factoring(mdp) if p.model == "factored" else None
        evaluation = self._evaluation(n_states) if p.evaluate else None
        em_options = asdict(em_settings(p))
        try:
            # the mentor seen through a sensor of the map (the one mentor_tracker simulates)
            sensor = make_sensor(mdp.grid, p.observation_model, p.observation_noise,
                                 p.observation_dropout) if observed else None
            self.session = LearnerSession(n_states, p.n_actions, factoring, p.seed, p.run,
                                          p.refit_every, mode, em_options, evaluation,
                                          max_step_jump=p.max_step_jump,
                                          planner=plan_settings(p).planner(mdp), sensor=sensor,
                                          window=p.observation_window)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        self._restore_checkpoint()
        self.rejections_logged = sum(self.session.learner.rejected.values())
        self.rejection_log = LogThrottle(REJECTION_LOG_PERIOD)
        self.internal_errors = self.checkpoint_errors = 0
        #: what the last status reported: its time, rejections by stream and its errors
        self.reported = (time.monotonic(), _rejected_by_stream(
            {f"rejected_{kind}": n for kind, n in self.session.learner.rejected.items()}), 0)
        self.policy_pub = self._publisher(contract.POLICY)
        self.dynamics_pub = self._publisher(contract.DYNAMICS)
        self.diagnostics_pub = self._publisher(contract.DIAGNOSTICS)
        mentor = self._subscribe_observations() if observed else \
            self._subscribe(RawStream(contract.MENTOR_STATE,
                                      contract.encode_mentor_state(*TEMPLATE_VALUES[:3]),
                                      contract.decode_mentor_state),
                            "mentor", self.session.mentor)
        self.streams = {
            "mentor": mentor,
            "observer": self._subscribe(RawStream(contract.OBSERVER_EXPERIENCE,
                                                  contract.encode_experience(*TEMPLATE_VALUES),
                                                  contract.decode_experience),
                                        "observer", self.session.experience)}
        self.triggers = [self.create_service(Trigger, name, callback) for name, callback in (
            (messages.REFIT_SERVICE, self._on_refit),
            (messages.SAVE_CHECKPOINT_SERVICE, self._on_save_checkpoint),
            (messages.PUBLISH_DYNAMICS_SERVICE, self._on_publish_dynamics))]
        self.health = self._health()
        # the fits run in a worker thread, one at a time, while the executor takes messages
        # (EM's large array operations release the GIL); each is started when it is due, as
        # inline, and they finish in that order
        self.fit_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="em_fit")
        self.fitting: collections.deque[tuple[PendingFit, Future]] = collections.deque()
        self.ack_deadline: float | None = None      # see _last_estimate_acknowledged

        def poll(_) -> None:
            self._fit_if_due()

        poll.__name__ = "the fit worker's poll"
        poll = guarded(self, poll, self._count_internal_error)
        # (steady: under use_sim_time a /clock that stops, a replay's end, must not hold fits)
        self.fit_poll = self.create_timer(FIT_POLL_PERIOD, lambda: poll(None),
                                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.fit_poll.cancel()
        self.start_timer = self.startup = None
        self.started, self.dropped_inactive, self.configured = False, 0, True
        self.get_logger().info(f"{mode} mode, {p.model} model, {n_states} states, "
                               f"refit every {p.refit_every} mentor steps")

    def activate_learning(self) -> None:
        """Take stream messages and fit; publish the first estimate (the one before any data,
        or the one resumed) once the diagnostics' subscribers are there, unless it is out
        already (sync mode: each estimate releases one phase, so a second would release one
        too many)."""
        self.active = True
        if self.dropped_inactive:
            self.get_logger().warning(f"active again: {self.dropped_inactive} stream messages "
                                      "arrived while inactive and were dropped (gaps)")
            self.dropped_inactive = 0
        if not self.started:
            self.start_timer = self.create_timer(WAIT_PERIOD, self._start)
            self.startup = StartupReport(self, self._waiting_for)
        else:
            self._fit_if_due()

    def deactivate_learning(self) -> None:
        """Pause: stream messages are dropped (counted; the streams see gaps), nothing is fit
        or published; everything learnt is kept."""
        self._drain_fits()          # (due while active)
        self.active = False
        self._stop_startup()

    def cleanup_learning(self) -> None:
        """Drop the learner (its counts and estimate) and everything configure made."""
        self._stop_startup()
        self._drain_fits()
        self.fit_worker.shutdown()
        self.destroy_timer(self.fit_poll)
        for subscription in self.streams.values():
            self.destroy_subscription(subscription)
        for publisher in (self.policy_pub, self.dynamics_pub, self.diagnostics_pub):
            self.destroy_publisher(publisher)
        for service in self.triggers:
            self.destroy_service(service)
        self.health.destroy()
        del self.session, self.streams, self.triggers, self.health
        self.active = self.configured = False

    def _stop_startup(self) -> None:
        for timer in (self.start_timer, self.startup and self.startup.timer):
            if timer is not None:
                self.destroy_timer(timer)
        self.start_timer = self.startup = None

    def _waiting_for(self) -> list[str]:
        """What keeps the first estimate back (empty once it is out)."""
        if self.started:
            return []
        have, need = self.diagnostics_pub.get_subscription_count(), self.params.min_subscribers
        return waiting_for_clock(self) + ([] if have >= need else [
            f"{need} subscriber(s) of {self.diagnostics_pub.topic_name}, {have} so far (a "
            "recorder or a monitor; min_subscribers:=0 starts without them)"])

    def _evaluation(self, n_states: int) -> Evaluation:
        """The truth to evaluate against: the world of map_file, slip and gamma (built here if
        the learner did not need it), its mentor and the observer's schedule."""
        p = self.params
        mdp = self.world = self.world or world_mdp(p)
        if mdp.n_states != n_states or p.n_actions != mdp.n_actions:
            raise UserError(f"evaluate: the map has {mdp.n_states} states x "
                            f"{mdp.n_actions} actions, the learner {n_states} x "
                            f"{p.n_actions}")
        return Evaluation(mdp, Mentor.solve(mdp, p.value_tol), epsilon_schedule(p))

    def _publisher(self, topic: contract.Topic):
        return self.create_publisher(topic.msg_type, topic.name, topic.qos)

    def _subscribe(self, stream: RawStream, who: str, feed):
        """Subscribe raw to ``stream``'s topic: each message read, fed to the session (or its
        rejection counted) and any fit it completes done, under the last-resort guard."""

        def on_message(raw: bytes) -> None:
            if not self.active:
                self.dropped_inactive += 1
                return
            try:
                feed(stream.read(raw))
            except contract.ContractError as exc:
                self.session.reject(who, exc.kind)
            self._fit_if_due()

        on_message.__name__ = f"the {stream.topic.name} callback"
        return self.create_subscription(stream.topic.msg_type, stream.topic.name,
                                        guarded(self, on_message, self._count_internal_error),
                                        stream_qos(stream.topic), raw=True)

    def _subscribe_observations(self):
        """Subscribe to mentor/observation (any PoseWithCovarianceStamped in ``map``: a real
        tracker remapped in too), deserialized, each frame fed to the session as
        :meth:`_subscribe` feeds a state."""
        topic, period = contract.MENTOR_OBSERVATION, self.params.observation_period

        def on_message(msg) -> None:
            if not self.active:
                self.dropped_inactive += 1
                return
            try:
                self.session.mentor_frame(contract.decode_observation(msg, period))
            except contract.ContractError as exc:
                self.session.reject("mentor", exc.kind)
            self._fit_if_due()

        on_message.__name__ = f"the {topic.name} callback"
        return self.create_subscription(topic.msg_type, topic.name,
                                        guarded(self, on_message, self._count_internal_error),
                                        stream_qos(topic))

    def _health(self) -> NodeHealth:
        """The periodic status on /diagnostics: WARN when gaps, rejections or errors grew,
        ERROR when a stream stopped (its last step, held or rejected messages unchanged)."""
        learner, session = self.session.learner, self.session

        def stream(who: str) -> Stream:
            def last_step():
                return learner.mentor_last_step if who == "mentor" else \
                    learner.observer_stream.last_step

            return Stream(self.streams[who].topic_name, lambda: (
                last_step(), len(session.held[who]), sum(
                    n for kind, n in learner.rejected.items() if kind.startswith(f"{who}_"))))

        def counters() -> dict[str, int]:
            return {"mentor_gaps": learner.mentor_stream.gaps,
                    "observer_gaps": learner.observer_stream.gaps,
                    "rejected": sum(learner.rejected.values()),
                    "internal_error": self.internal_errors,
                    "checkpoint_errors": self.checkpoint_errors}

        def values() -> dict:
            return {"fit": learner.fits, "n_mentor": learner.stats.n_mentor,
                    "n_observer": learner.stats.n_observer}

        return NodeHealth(self, "learner", lambda: f"{learner.fits} fits, "
                          f"{learner.stats.n_mentor} mentor and {learner.stats.n_observer} "
                          "observer transitions", values, counters,
                          [stream("mentor"), stream("observer")], self.params.stale_after)

    def _count_internal_error(self) -> None:
        self.internal_errors += 1

    def _factoring(self, mdp) -> LocationFactoring:
        path = self.params.factoring_file
        if not path:
            return mdp.factoring()
        try:
            return LocationFactoring.from_dict(json.loads(Path(path).read_text()))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise UserError(f"factoring_file {path}: {exc}") from None

    # -- checkpoints ---------------------------------------------------------------------------
    def _restore_checkpoint(self) -> None:
        """Resume from ``checkpoint_path`` if it exists. One that cannot be restored is an error
        and stays as it is: nothing is written before the restore."""
        path = Path(self.params.checkpoint_path) if self.params.checkpoint_path else None
        if path is None:
            return
        if not path.parent.is_dir():
            raise UserError(f"checkpoint_path {path}: no directory {path.parent}")
        if path.exists():
            self.session.restore(path)
            learner = self.session.learner
            self.get_logger().info(f"resumed from {path}: {learner.fits} fits, "
                                   f"{learner.stats.n_mentor} mentor and "
                                   f"{learner.stats.n_observer} observer transitions")

    def _save_checkpoint(self, state=None) -> str | None:
        """Write the checkpoint (the learner's, or ``state``: the learner's just after a fit);
        a file that cannot be written (disk full, directory gone) is logged and counted
        (``checkpoint_errors``), and learning goes on. Returns why it was not written, if it was
        not."""
        if self.params.checkpoint_path:
            try:
                save_checkpoint(self.session.learner if state is None else state,
                                self.params.checkpoint_path)
            except (UserError, OSError) as exc:
                self.checkpoint_errors += 1
                self.get_logger().error(f"checkpoint not written: {exc}",
                                        throttle_duration_sec=REJECTION_LOG_PERIOD)
                return str(exc)
        return None

    # -- streams -------------------------------------------------------------------------------
    def _start(self) -> None:
        """Publish the estimate before any data (or the one resumed from a checkpoint) once the
        diagnostics' subscribers are there."""
        if self.diagnostics_pub.get_subscription_count() >= self.params.min_subscribers:
            self.start_timer.cancel()
            self.started = True
            self._publish_fit(self.session.values(self.session.target -
                                                  self.session.refit_every))

    def _fit_if_due(self) -> None:
        """Finish the worker's fits that are done, then start every fit that is due (after
        every message, and every FIT_POLL_PERIOD while fits run). Past MAX_QUEUED_FITS waiting,
        the oldest is waited for: the intake then slows to the fits' pace."""
        self._finish_fits()
        while self.session.fit_due():
            if len(self.fitting) >= MAX_QUEUED_FITS:
                self._finish_fits(wait=True)
            every = self.params.checkpoint_every
            pending = self.session.start_fit(
                keep_state=every > 0 and (self.session.learner.fits + len(self.fitting) + 1)
                % every == 0)
            self.fitting.append((pending, self.fit_worker.submit(pending.run)))
        if self.fitting:
            self.fit_poll.reset()
        else:
            self.fit_poll.cancel()
        self._warn_rejections()

    def _finish_fits(self, wait: bool = False) -> None:
        """Finish the fits the worker is done with, in order (``wait``: the oldest one
        whatever)."""
        while self.fitting and (wait or self.fitting[0][1].done()) and \
                self._last_estimate_acknowledged(wait):
            pending, future = self.fitting.popleft()
            wait = False
            future.result()         # the worker's error, if any, is this callback's
            self._after_fit(self.session.finish_fit(pending), pending)

    def _last_estimate_acknowledged(self, wait: bool) -> bool:
        """Whether a finished fit's estimate may go out: once every subscriber has acknowledged
        the last one, or ESTIMATE_ACK_SECONDS after it was first asked (``wait``: waited for
        here). The estimate topics keep one message, so the next one replaces the last wherever
        it is not acknowledged yet: a subscriber whose copy DDS is still repairing (a frame
        dropped under load is resent at the next heartbeat) would never see it, and a recorder's
        bag would miss an estimate."""
        publishers = (self.policy_pub, self.dynamics_pub)
        if all(p.wait_for_all_acked(Duration(seconds=0)) for p in publishers):
            self.ack_deadline = None
            return True
        if wait:
            acknowledged = all(p.wait_for_all_acked(Duration(seconds=ESTIMATE_ACK_SECONDS))
                               for p in publishers)
        else:
            now = time.monotonic()
            self.ack_deadline = self.ack_deadline or now + ESTIMATE_ACK_SECONDS
            if now < self.ack_deadline:
                return False        # (the fit poll asks again)
            acknowledged = False
        if not acknowledged:
            self.get_logger().warning(
                f"a subscriber of {self.policy_pub.topic_name} or {self.dynamics_pub.topic_name}"
                f" has not acknowledged the last estimate within {ESTIMATE_ACK_SECONDS:g} s: "
                "publishing the next one, which replaces it there",
                throttle_duration_sec=REJECTION_LOG_PERIOD)
        self.ack_deadline = None
        return True

    def _drain_fits(self) -> None:
        """Finish every fit started (an error is logged: the node goes on)."""
        while self.fitting:
            try:
                self._finish_fits(wait=True)
            except Exception:       # what the guard catches during the run
                self.get_logger().error(f"a fit not finished:\n{traceback.format_exc()}")

    def _after_fit(self, values: dict, pending: PendingFit | None = None) -> None:
        """A fit is done: write the checkpoint when due (a worker's fit: the learner's state
        just after it), publish the estimate and its status, and tau-hat when due."""
        every = self.params.checkpoint_every
        try:
            if pending is not None and pending.state is not None:
                # first: a fit anyone has seen survives a crash
                self._save_checkpoint(pending.learner_state())
            elif pending is None and every > 0 and values["fit"] % every == 0:
                self._save_checkpoint()
        finally:
            # published whatever became of the checkpoint: the lockstep waits for it
            self._publish_fit(values)
        every = self.params.dynamics_every
        if every > 0 and values["fit"] % every == 0:
            self.dynamics_pub.publish(contract.encode_dynamics(self.session.dynamics()))

    def _warn_rejections(self) -> None:
        """Log the rejection counts when they have grown, at most every REJECTION_LOG_PERIOD s."""
        rejected = self.session.learner.rejected
        total = sum(rejected.values())
        if total > self.rejections_logged and self.rejection_log():
            self.rejections_logged = total
            kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(rejected.items()))
            self.get_logger().warning(f"{total} stream messages rejected so far ({kinds})")

    def _publish_fit(self, values: dict) -> None:
        stamp = self.get_clock().now().to_msg()
        self.policy_pub.publish(contract.encode_policy(self.session.policy()))
        message = f"fit {values['fit']} at T={values['T']}"
        now, rejected, errors = time.monotonic(), _rejected_by_stream(values), \
            self.internal_errors + self.checkpoint_errors
        then, rejected_then, errors_then = self.reported
        self.reported = (now, rejected, errors)
        values = {**values, "internal_error": self.internal_errors,
                  "checkpoint_errors": self.checkpoint_errors}
        warn = errors > errors_then
        for who, n in rejected.items():
            rate = (n - rejected_then[who]) / max(now - then, 1e-3)
            values[f"{who}_rejected_per_s"] = rate
            warn |= n > rejected_then[who]
            if rate > FLOOD_RATE:
                topic = self.streams[who].topic_name
                publishers = sorted(_publisher_name(info)
                                    for info in self.get_publishers_info_by_topic(topic))
                values.update(flood=topic, flood_publishers=" ".join(publishers))
                message += f"; flood on {topic}: {rate:.0f} rejected/s, its publishers " \
                           f"{', '.join(publishers)}"
                self.get_logger().warning(message, throttle_duration_sec=REJECTION_LOG_PERIOD)
        level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
        self.diagnostics_pub.publish(contract.encode_diagnostics(
            self.get_fully_qualified_name(), message, values, level=level, stamp=stamp,
            hardware_id=self.health.hardware_id))
        self.health.publish(level, message, values, task="fit")

    # -- run-time control: parameters and services ----------------------------------------------
    def refuse_change(self, name: str, value) -> str | None:
        """Why a writable parameter may not change now (None: it may). Turning ``evaluate`` on
        builds the evaluation here, so that a map that does not fit is refused with its reason."""
        if name == "refit_every" and self.params.mode == "sync":
            return ("sync mode: the simulators release phases of their own refit_every, which a "
                    "change here alone would no longer match; restart the run to change it")
        if name == "evaluate" and value and self.configured and \
                self.session.evaluation is None:
            try:
                self.next_evaluation = self._evaluation(self.session.learner.n_states)
            except UserError as exc:
                return str(exc)
        return None

    def apply_changes(self, changed: dict) -> None:
        """Use changed parameters from the next fit (refit_every: from the next phase) on; an
        unconfigured node reads them all when it is configured."""
        if not self.configured:
            return
        session = self.session
        if "refit_every" in changed:
            session.refit_every = self.params.refit_every
        if "evaluate" in changed:
            if not self.params.evaluate:
                session.evaluation = None
            elif self.next_evaluation is not None:
                session.evaluation, self.next_evaluation = self.next_evaluation, None
        if session.evaluation is not None:
            session.evaluation.schedule = epsilon_schedule(self.params)

    def _on_refit(self, request, response):
        """learner/refit: fit now on everything so far and publish it as any fit (free mode;
        the schedule of fits stays as it was)."""
        learner = self.session.learner
        if not self.active:
            reason = "inactive: activate the node first"
        elif self.params.mode == "sync":
            reason = ("sync mode: fits come at the end of each phase (an extra estimate would "
                      "release an extra phase of the simulators); free mode refits on request")
        elif learner.mentor_last_step is None:
            reason = "no mentor step yet"
        else:
            self._drain_fits()      # (fits in order)
            values = self.session.fit()
            self._after_fit(values)
            response.success = True
            response.message = (f"fit {values['fit']} at T={values['T']}: "
                                f"{values['n_mentor']} mentor and {values['n_observer']} "
                                f"observer transitions, log-likelihood "
                                f"{values['log_likelihood']!r}")
            return response
        response.success, response.message = False, reason
        return response

    def _on_save_checkpoint(self, request, response):
        """learner/save_checkpoint: write the checkpoint now."""
        path = self.params.checkpoint_path
        failed = "checkpoint_path is empty (start the node with -p checkpoint_path:=FILE.npz)" \
            if not path else self._save_checkpoint()
        response.success = failed is None
        response.message = failed or f"wrote {path} at fit {self.session.learner.fits}"
        return response

    def _on_publish_dynamics(self, request, response):
        """learner/publish_dynamics: tau-hat now on learner/dynamics (latched: subscribe with
        transient-local durability and the latest arrives at once), inactive too."""
        tau = self.session.dynamics()
        self.dynamics_pub.publish(contract.encode_dynamics(tau))
        response.success = True
        response.message = (f"published {self.dynamics_pub.topic_name}: fit "
                            f"{self.session.learner.fits}, "
                            f"{tau.n_contexts} x {tau.n_actions} x {tau.n_outcomes}")
        return response

    def on_shutdown(self) -> None:
        """Finish the fits started, write the checkpoint, publish the final tau and give
        subscribers a moment to take it."""
        self._drain_fits()
        self.fit_worker.shutdown()
        try:
            self._save_checkpoint()
        except Exception:       # what the subscriptions' guard catches during the run
            self.get_logger().error(f"final checkpoint not written:\n{traceback.format_exc()}")
        self.dynamics_pub.publish(contract.encode_dynamics(self.session.dynamics()))
        self.dynamics_pub.wait_for_all_acked(Duration(seconds=FINAL_ACK_SECONDS))
        self.get_logger().info(f"{self.session.learner.fits} fits")


def main(args=None) -> int:
    return run_node(EMLearner, args)


if __name__ == "__main__":
    sys.exit(main())
