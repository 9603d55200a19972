"""The ``recorder`` node: subscribes (raw, no deserialization) to the run's topics and writes a
rosbag2-compatible bag (:mod:`imitation_ros.bags`).

Topics of the contract are subscribed at once with the contract's QoS (which is what their
publishers offer), so nothing published after the recorder starts is missed; any other topic is
subscribed once a publisher appears, with a QoS adapted to the offers as rosbag2 does. Each topic
enters the bag at its first message, with the QoS its publishers offer as DDS reports it.
On SIGINT or SIGTERM the recorder takes what is still queued, then closes the bag (summary,
indexes, metadata.yaml).

What a SIGKILL can lose is bounded by size and by time: the file's header and the run's
settings are on disk from the start, and the open chunk is written out once it exceeds
``chunk_size`` and at least every ``chunk_seconds``. ``max_bag_size`` and ``max_bag_duration``
split the bag into files of about that size or time span; ``max_total_size`` stops the
recording (the bag closed, the node still running) before the bag grows past it. The run's
settings (``run_config``) go into metadata.yaml's ``custom_data`` and an MCAP metadata record.
"""

from __future__ import annotations

import sys
import time
from datetime import datetime
from functools import partial

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from imitation_ros.bags import (
    BagWriter,
    DefinitionNotFound,
    message_class,
    message_definition,
    type_name_of,
)
from imitation_ros.bags.format import METADATA_RECORD, RUN_CONFIG_KEY, run_custom_data
from imitation_ros.errors import UserError
from imitation_ros.ros.contract import TOPICS
from imitation_ros.ros.runtime import declare, run_node

#: At most this many queued messages are taken per executor callback (then others get a turn).
BATCH = 1000


class Recorder(Node):
    #: the events executor cannot hand callbacks the MessageInfo that carries the send time
    executor_class = SingleThreadedExecutor

    def __init__(self):
        super().__init__("recorder")
        self.params = declare(self, "recorder")
        bag = self.params.bag or datetime.now().strftime("bags/rosbag2_%Y_%m_%d-%H_%M_%S")
        try:
            self.writer = BagWriter(bag, chunk_size=self.params.chunk_size,
                                    compression=self.params.compression,
                                    custom_data=run_custom_data(self.params.run_config),
                                    max_bag_size=self.params.max_bag_size,
                                    max_bag_duration=self.params.max_bag_duration)
        except (OSError, ValueError) as exc:
            raise UserError(f"cannot create the bag: {exc}") from None
        if self.params.run_config:
            self.writer.add_metadata(METADATA_RECORD, {RUN_CONFIG_KEY: self.params.run_config})
        self.recorded: list = []      # the subscriptions
        self.waiting: list[str] = []
        for name in self.params.topics:
            topic = TOPICS.get(name)
            if topic is None:
                self.waiting.append(self.resolve_topic_name(name))
            else:
                self._subscribe(name, type_name_of(topic.msg_type), topic.qos)
        self.discovery = (self.create_timer(self.params.discovery_period, self._discover)
                          if self.waiting else None)
        self.flusher = (self.create_timer(self.params.chunk_seconds, self.writer.flush)
                        if self.params.chunk_seconds else None)
        self.get_logger().info(f"recording {len(self.params.topics)} topics to {bag}")

    def _subscribe(self, name: str, msgtype: str, qos: QoSProfile) -> None:
        # Reliability and durability decide matching; the queue is the reader's own. A deep one
        # lets a burst wait here instead of overwriting messages not yet written. (Not KEEP_ALL:
        # Fast DDS acknowledges those only after they are taken, which stalls publishers that
        # wait for acknowledgements.)
        request = QoSProfile(depth=max(qos.depth, self.params.depth),
                             reliability=qos.reliability, durability=qos.durability)
        message_definition(msgtype)     # read the definition now, not during the first burst
        subscription = self.create_subscription(message_class(msgtype), name, _unset, request,
                                                raw=True)
        # the bag keeps fully qualified names, as rosbag2 does
        subscription.callback = partial(self._on_message, subscription, msgtype, qos)
        self.recorded.append(subscription)

    def _on_message(self, subscription, msgtype: str, qos: QoSProfile, data: bytes,
                    info: dict) -> None:
        if self.writer.closed:      # stopped at max_total_size (a message already taken)
            return
        topic = subscription.topic_name
        if not self.writer.has_topic(topic):
            self.writer.add_topic(topic, msgtype, self._offered_qos(topic, qos))
        self._write(topic, data, info)
        # The executor's round trip per message (wait set, task) costs far more than writing
        # one: take what else is already queued on this subscription here.
        with subscription.handle:
            for _ in range(BATCH):
                if self.writer.closed:
                    break
                taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is None:
                    break
                self._write(topic, *taken)

    def _write(self, topic: str, data: bytes, info: dict) -> None:
        limit = self.params.max_total_size
        if limit and self.writer.size + len(data) > limit:
            self._stop_recording()
            return
        received = info.get("received_timestamp") or self.get_clock().now().nanoseconds
        self.writer.write(topic, data, log_time=received,
                          publish_time=info.get("source_timestamp") or received,
                          sequence=info.get("publication_sequence_number") or 0)

    def _stop_recording(self) -> None:
        """At max_total_size: close the bag and take no more messages (the node keeps running
        until it is stopped, as the run it records does)."""
        self.get_logger().warning(f"the bag reached max_total_size ({self.params.max_total_size}"
                                  " bytes): recording stopped")
        self._stop_timers()
        for subscription in self.recorded:      # (one taking a message now goes once it is done)
            self.destroy_subscription(subscription)
        self.recorded.clear()
        self.close()

    def _offered_qos(self, topic: str, requested: QoSProfile) -> list[QoSProfile]:
        """The publishers' QoS as DDS reports it; DDS does not announce history and depth, so
        those are taken from the subscription (for contract topics, the publishers' own)."""
        offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
        for profile in offered:
            if profile.history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
                profile.history, profile.depth = requested.history, requested.depth
        return offered or [requested]

    def _discover(self) -> None:
        known = dict(self.get_topic_names_and_types())
        for topic in list(self.waiting):
            publishers = self.get_publishers_info_by_topic(topic)
            if topic not in known or not publishers:
                continue
            self.waiting.remove(topic)
            try:
                self._subscribe(topic, known[topic][0], _adapted_qos(publishers))
            except DefinitionNotFound as exc:      # a publisher's type, not installed here
                self.get_logger().warning(f"not recording {topic}: {exc}")
        if not self.waiting:
            self.destroy_timer(self.discovery)
            self.discovery = None

    def on_shutdown(self) -> None:
        """Take the messages still queued (sent before the stop), then close the bag."""
        # (without timers, a turn of the executor that takes nothing means nothing is queued)
        self._stop_timers()
        deadline = time.monotonic() + self.params.drain_timeout
        while time.monotonic() < deadline and not self.writer.closed:
            before = self.writer.message_count
            self.executor.spin_once(timeout_sec=0.05)
            if self.writer.message_count == before:
                break
        self.close()

    def _stop_timers(self) -> None:
        for timer in (self.discovery, self.flusher):
            if timer is not None:
                self.destroy_timer(timer)
        self.discovery = self.flusher = None

    def close(self) -> None:
        if not self.writer.closed:
            self.writer.close()
            files = self.writer.files
            self.get_logger().info(f"closed {self.writer.path}: {self.writer.message_count} "
                                   f"messages in {len(files)} file{'s' * (len(files) > 1)}")

    def destroy_node(self):
        self.close()        # after a failure too, so what was recorded stays readable
        return super().destroy_node()


def _unset(data, info) -> None:
    """Placeholder callback; the real one needs the subscription itself."""


def _adapted_qos(publishers) -> QoSProfile:
    """Reliable / transient local only if every publisher offers it (rosbag2's rule)."""
    profiles = [p.qos_profile for p in publishers]
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(
        depth=1,        # the subscription's own depth is the recorder's `depth`
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def main(args=None) -> int:
    return run_node(Recorder, args)


if __name__ == "__main__":
    sys.exit(main())
