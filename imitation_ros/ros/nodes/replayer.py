"""The ``replayer`` node: republishes a bag's raw messages in log-time order, each topic with the
QoS its publishers offered when it was recorded.

``rate`` > 0 keeps the recorded timing, sped up by that factor. ``rate`` 0 publishes as fast as
the subscribers acknowledge: a reliable publisher never has more unacknowledged messages than its
depth, so none is dropped from its history before every matched subscriber has it. Either way
``min_subscribers`` makes it wait, before the first message, until that many subscribers match
every replayed topic. The node exits when the bag is done.

``clock`` > 0 makes it a time source, as ``ros2 bag play --clock``: /clock carries the bag's time
at the replayed position, ``clock`` times per second of bag time: the first message's log time
before it, then before each message whose log time is a period past the last /clock sent (and,
at ``rate`` > 0, between messages as the recorded timing runs). Nodes run with ``use_sim_time``
then stamp and time what they do in the recording's time; ``min_subscribers`` waits for /clock's
subscribers too.
"""

from __future__ import annotations

import sys
import time

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException, ParameterUninitializedException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock

from imitation_ros.bags import DefinitionNotFound, message_class, open_bag
from imitation_ros.errors import UserError
from imitation_ros.ros.diagnostics import NodeHealth
from imitation_ros.ros.qos import qos_from_dict
from imitation_ros.ros.runtime import declare, run_node

TOPICS_DESCRIPTION = "topics to replay (fully qualified, as in the bag); empty = all"
#: Timer period: the resolution of the replayed timing.
TICK = 0.002
#: The longest a tick keeps publishing before returning to the spin loop.
SLICE = 0.05
#: What time sources offer on /clock (rclcpp's ClockQoS; rclpy's time source subscribes so).
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


class Replayer(Node):
    #: measured here: publishing from a timer callback of rclpy's events executor costs ~2 ms a
    #: message, of the wait-set executor ~30 us
    executor_class = SingleThreadedExecutor

    def __init__(self):
        super().__init__("replayer")
        self.params = declare(self, "replayer")
        self.declare_parameter("topics", Parameter.Type.STRING_ARRAY,
                               ParameterDescriptor(description=TOPICS_DESCRIPTION,
                                                   read_only=True))
        if not self.params.bag:
            raise UserError("parameter 'bag' is required")
        # a bad bag is a BagError, itself a UserError; so is a chunk past max_chunk_bytes, here
        # and while replaying
        # (MCAP as we write it; sqlite3 and compressed bags, as rosbag2 also writes them,
        # through rosbags)
        reader = open_bag(self.params.bag, max_chunk_bytes=self.params.max_chunk_bytes)
        try:
            wanted = self.get_parameter("topics").value
        except ParameterUninitializedException:     # declared by type only: not given
            wanted = list(reader.topics)
        unknown = sorted(set(wanted) - set(reader.topics))
        if unknown:
            raise UserError(f"not in the bag: {', '.join(unknown)} (it has "
                            f"{', '.join(sorted(reader.topics))})")
        self.outputs = {}
        for name in wanted:
            info = reader.topics[name]
            qos = self._replay_qos(name, info.offered_qos_profiles)
            try:
                self.outputs[name] = (self.create_publisher(message_class(info.msgtype), name,
                                                            qos), qos)
            except (DefinitionNotFound, InvalidTopicNameException) as exc:
                # (the bag names the topics and their types: anything)
                raise UserError(f"{name[:200]}: {' '.join(str(exc).split())[:300]}") from None
        self.messages = reader.messages(wanted)
        self.pending = next(self.messages, None)
        self.unacked = dict.fromkeys(wanted, 0)
        self.first_log_time = self.pending.log_time if self.pending else 0
        self.started_at: float | None = None
        self.count, self.finished = 0, False
        self.clock = (self.create_publisher(Clock, "/clock", CLOCK_QOS)
                      if self.params.clock > 0 else None)
        #: the bag time /clock last carried (ns), and its period in bag time
        self.clock_time, self.clock_period = None, int(1e9 / max(self.params.clock, 1e-9))
        self.wait_deadline = time.monotonic() + self.params.wait_timeout
        self.create_timer(TICK, self._tick)
        total = sum(reader.topics[t].message_count for t in wanted)
        self.health = NodeHealth(self, "replayer", lambda: f"{self.count} of {total} messages "
                                 "replayed", lambda: {"messages": self.count, "total": total})
        self.get_logger().info(f"replaying {total} messages on {len(wanted)} topics at rate "
                               f"{self.params.rate}")

    def _replay_qos(self, topic: str, recorded: list[dict]) -> QoSProfile:
        """The recorded offer if every publisher offered the same (rosbag2's rule), else
        reliable / volatile."""
        try:
            offered = [qos_from_dict(profile) for profile in recorded]
        except ValueError as exc:
            raise UserError(f"{topic}: {exc}") from None
        if offered and all(_compatibility(p) == _compatibility(recorded[0]) for p in recorded):
            qos = offered[0]
            if qos.history != HistoryPolicy.KEEP_ALL and qos.depth < 1:
                qos.history, qos.depth = HistoryPolicy.KEEP_LAST, self.params.depth
            return qos
        return QoSProfile(depth=self.params.depth, reliability=ReliabilityPolicy.RELIABLE)

    def _tick(self) -> None:
        if self.started_at is None:
            if not self._subscribers_ready():
                return
            self.started_at = time.monotonic()
            self._publish_clock(self.first_log_time)
        elif self.params.rate > 0 and self.pending is not None:
            # the recorded timing: the bag's time runs on between messages
            self._publish_clock(min(self.pending.log_time, self.first_log_time + int(
                (time.monotonic() - self.started_at) * self.params.rate * 1e9)))
        slice_end = time.monotonic() + SLICE
        while self.pending is not None:
            now = time.monotonic()
            if self.params.rate > 0 and now < self._due(self.pending):
                return
            if now > slice_end:     # let the spin loop see a stop signal
                return
            self._publish(self.pending)
            self.pending = next(self.messages, None)
        self._finish()

    def _publish_clock(self, bag_time: int) -> None:
        """/clock at ``bag_time`` (ns), if it is a clock period past the last one sent."""
        if self.clock is not None and (self.clock_time is None or
                                       bag_time >= self.clock_time + self.clock_period):
            self.clock_time = bag_time
            self.clock.publish(Clock(clock=Time(nanoseconds=bag_time).to_msg()))

    def _due(self, message) -> float:
        return self.started_at + (message.log_time - self.first_log_time) / (
            1e9 * self.params.rate)

    def _publish(self, message) -> None:
        publisher, qos = self.outputs[message.topic]
        self._publish_clock(message.log_time)
        publisher.publish(message.data)
        self.count += 1
        if qos.reliability != ReliabilityPolicy.RELIABLE or self.params.rate > 0:
            return
        self.unacked[message.topic] += 1
        if qos.history == HistoryPolicy.KEEP_ALL or self.unacked[message.topic] < qos.depth:
            return
        self._wait_acked(publisher)
        self.unacked[message.topic] = 0

    def _wait_acked(self, publisher) -> None:
        if not publisher.wait_for_all_acked(Duration(seconds=self.params.wait_timeout)):
            raise UserError(f"{publisher.topic_name}: subscribers did not acknowledge within "
                            f"{self.params.wait_timeout} s")

    def _subscribers_ready(self) -> bool:
        needed = self.params.min_subscribers
        # (with a clock, its subscribers too: a sim-time node must have the bag's time first)
        waited = {name: p for name, (p, _) in self.outputs.items()}
        if self.clock is not None:
            waited[self.clock.topic_name] = self.clock
        if all(p.get_subscription_count() >= needed for p in waited.values()):
            return True
        if time.monotonic() > self.wait_deadline:
            missing = [name for name, p in waited.items() if p.get_subscription_count() < needed]
            raise UserError(f"no {needed} subscriber(s) on {', '.join(missing)} within "
                            f"{self.params.wait_timeout} s")
        return False

    def _finish(self) -> None:
        # a reliable message is only delivered once acknowledged: wait before exiting
        for publisher, qos in self.outputs.values():
            if qos.reliability == ReliabilityPolicy.RELIABLE and publisher.get_subscription_count():
                self._wait_acked(publisher)
        self.get_logger().info(f"replayed {self.count} messages")
        self.finished = True


    def on_shutdown(self) -> None:
        if not self.finished:
            self.get_logger().info(f"stopped after {self.count} messages")


def _compatibility(profile: dict) -> tuple:
    """The recorded policies that decide whether endpoints match (history and lifespan do
    not)."""
    return tuple(str(profile[k]) for k in ("reliability", "durability", "deadline", "liveliness",
                                           "liveliness_lease_duration"))


def main(args=None) -> int:
    return run_node(Replayer, args)


if __name__ == "__main__":
    sys.exit(main())
