"""Every node's health on ``/diagnostics``, by the ROS convention (what diagnostic_updater
publishes and diagnostic_aggregator, rqt_robot_monitor and Foxglove read): one
diagnostic_msgs/DiagnosticArray on the absolute topic ``/diagnostics`` once a second, whose status
is named ``<node's fully qualified name>: <task>`` (so namespaced nodes stay apart) and carries the
machine's host name as ``hardware_id``. The learner also sends each fit there (task ``fit``), as it
sends it on ``learner/diagnostics``.

A node says what to report (:class:`NodeHealth`): its values, the counters of things that went
wrong (a counter that grew since the last status makes it WARN: gaps, rejected messages, internal
errors) and the streams it expects (one whose activity has not changed for ``stale_after``
seconds after it had started makes it ERROR). Nothing is added to the message path: a stream's
activity is a value the node keeps anyway (its last step, its count), compared once a second.

The period is on the steady clock, so a node under ``use_sim_time`` reports while it waits for
``/clock`` too; the header stamp is the node's clock (simulated time then).
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass, field
from typing import Callable

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from imitation_ros.ros import contract

#: The conventional topic (absolute: one for every namespace) and period.
TOPIC = "/diagnostics"
PERIOD = 1.0
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def hardware_id() -> str:
    """What the statuses name as their hardware: the machine the node runs on."""
    return socket.gethostname()


@dataclass
class Stream:
    """A stream the node expects: ``activity()`` changes while messages arrive; ``expected()``
    says whether more should come now (a simulator between phases expects nothing)."""

    topic: str
    activity: Callable[[], object]
    expected: Callable[[], bool] = lambda: True
    last: object = None
    changed_at: float | None = None

    def silence(self, now: float) -> float:
        """Seconds since the activity last changed, or since more became due (0 before it
        first changed: a stream that never started has not stopped)."""
        value = self.activity()
        if value != self.last:
            self.last, self.changed_at = value, now
        elif self.changed_at is not None and not self.expected():
            self.changed_at = now       # nothing is due: a silence counts from when it is
        return 0.0 if self.changed_at is None else now - self.changed_at


@dataclass
class NodeHealth:
    """The periodic status of ``node`` (task ``task``): ``values()`` its values, ``counters()``
    the counts of what went wrong, ``streams`` the streams it expects, ``summary()`` its state
    in words."""

    node: Node
    task: str
    summary: Callable[[], str]
    values: Callable[[], dict] = dict
    counters: Callable[[], dict[str, int]] = dict
    streams: list[Stream] = field(default_factory=list)
    stale_after: float = 5.0

    def __post_init__(self):
        self.prefix = self.node.get_fully_qualified_name()
        self.hardware_id = hardware_id()
        self.publisher = self.node.create_publisher(contract.DIAGNOSTICS.msg_type, TOPIC,
                                                    contract.DIAGNOSTICS_QOS)
        self.reported = dict(self.counters())
        for stream in self.streams:
            stream.last = stream.activity()
        self.timer = self.node.create_timer(PERIOD, self.report,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))

    def status(self) -> tuple[int, str, dict]:
        """The level, message and values of the status due now; the counters' growth is
        measured from the status before."""
        now = time.monotonic()
        stopped = [(s.topic, silence) for s in self.streams
                   if (silence := s.silence(now)) >= self.stale_after]
        counters = dict(self.counters())
        grown = {key: n - self.reported.get(key, 0) for key, n in counters.items()
                 if n > self.reported.get(key, 0)}
        self.reported = counters
        values = {**self.values(), **counters}
        if stopped:
            level = ERROR
            message = "; ".join(f"{topic} stopped: nothing for {silence:.1f} s"
                                for topic, silence in stopped)
        elif grown:
            level = WARN
            message = ", ".join(f"{key} +{n}" for key, n in sorted(grown.items())) + \
                " since the last status"
        else:
            level, message = OK, self.summary()
        if stopped:
            values["stopped"] = " ".join(topic for topic, _ in stopped)
        return level, message, values

    def report(self) -> None:
        """Publish the periodic status."""
        self.publish(*self.status())

    def publish(self, level: int, message: str, values: dict, task: str | None = None) -> None:
        """One status of this node (``task``: another than the periodic one, e.g. ``fit``)."""
        self.publisher.publish(contract.encode_diagnostics(
            f"{self.prefix}: {task or self.task}", message, values, level=level,
            stamp=self.node.get_clock().now().to_msg(), hardware_id=self.hardware_id))

    def destroy(self) -> None:
        """Stop reporting (a managed learner's cleanup)."""
        self.node.destroy_timer(self.timer)
        self.node.destroy_publisher(self.publisher)
