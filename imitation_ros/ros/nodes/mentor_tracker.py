"""mentor_tracker: the simulated sensor between the mentor and the learner.

Subscribes to ``mentor/state`` (the mentor's true state) and publishes, for every step it takes,
one ``mentor/observation`` frame (geometry_msgs/PoseWithCovarianceStamped in ``map``, laid out as
``imitation_ros.messages`` says): what the sensor of ``observation_model``, ``observation_noise``
and ``observation_dropout`` (:func:`imitation_ros.domain.sensor.make_sensor`) reports, drawn from
the run's ``sensor`` stream (``component_rng(seed, "sensor", run)``), as the batch protocol's
sensed runs draw it. A missed frame is published as not detected, so the learner's chain keeps
the step and a sync-mode phase completes.

Each step is sampled once, in step order. A repeat of the last step (a sync-mode simulator resends
its phase's last message when the learner's answer is late, in case it was lost) sends that
step's frame again, as drawn (``resent``: the lockstep's recovery goes through the tracker, and
the learner ignores a frame it has, as ``repeated_step``); a step behind (a restarted mentor) is
not sampled but counted (``rejected``), as is a message that breaks the contract. Frames wait in
a queue until ``min_subscribers`` match mentor/observation (the learner, a recorder), so none
misses the start. Its status on /diagnostics counts frames relayed, missed and resent, and is
ERROR once mentor/state has been silent ``stale_after`` seconds.
"""

from __future__ import annotations

import collections
import sys
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile

from imitation_ros.domain.gridmap import flagworld, load_map
from imitation_ros.domain.sensor import make_sensor, observation_frame
from imitation_ros.errors import UserError
from imitation_ros.ros import contract
from imitation_ros.ros.diagnostics import NodeHealth, Stream
from imitation_ros.ros.nodes.simulator import WAIT_PERIOD, LogThrottle
from imitation_ros.ros.runtime import declare, guarded, run_node
from imitation_ros.seeding import component_rng

#: Rejected mentor/state messages are logged at most once per this many seconds.
REJECTION_LOG_PERIOD = 5.0


class MentorTracker(Node):
    def __init__(self):
        super().__init__("mentor_tracker")
        p = self.params = declare(self, "mentor_tracker")
        grid = load_map(Path(p.map_file)) if p.map_file else flagworld()
        try:
            self.sensor = make_sensor(grid, p.observation_model, p.observation_noise,
                                      p.observation_dropout)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        self.rng = component_rng(p.seed, "sensor", p.run)
        self.last_step: int | None = None
        self.last_frame = None
        self.queue: collections.deque = collections.deque()
        self.counts = collections.Counter()
        self.rejection_log = LogThrottle(REJECTION_LOG_PERIOD)
        self.internal_errors = 0
        topic = contract.MENTOR_OBSERVATION
        self.observations = self.create_publisher(topic.msg_type, topic.name, topic.qos)
        state = contract.MENTOR_STATE
        self.subscription = self.create_subscription(
            state.msg_type, state.name, guarded(self, self._on_state, self._internal_error),
            QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=state.qos.reliability,
                       durability=state.qos.durability))
        self.flush_timer = self.create_timer(WAIT_PERIOD, self._flush)
        self.health = NodeHealth(
            self, "tracker", lambda: f"{self.counts['relayed']} frames relayed, "
            f"{self.counts['missed']} missed", lambda: {"step": -1 if self.last_step is None
                                                        else self.last_step,
                                                        "queued": len(self.queue),
                                                        "relayed": self.counts["relayed"],
                                                        "missed": self.counts["missed"]},
            lambda: {"rejected": self.counts["rejected"], "resent": self.counts["resent"],
                     "internal_error": self.internal_errors},
            [Stream(self.subscription.topic_name, lambda: self.last_step)], p.stale_after)
        self.get_logger().info(f"{p.observation_model} sensor (noise {p.observation_noise:g}, "
                               f"dropout {p.observation_dropout:g}) on {grid.n_locations} cells")

    def _on_state(self, msg) -> None:
        """Sample the sensor at one mentor state and queue the frame."""
        try:
            state = contract.decode_mentor_state(msg)
            if not 0 <= state.state < self.sensor.n_states or state.step < 0:
                raise contract.ContractError("bad_value", "state or step out of range")
        except contract.ContractError as exc:
            self._reject(f"a {contract.MENTOR_STATE.name} message ({exc.kind}): {exc}")
            return
        if self.last_step is not None and state.step <= self.last_step:
            if state.step < self.last_step:
                self._reject(f"step {state.step} after step {self.last_step} (not sampled)")
                return
            self.counts["resent"] += 1
            self.queue.append(self.last_frame)
        else:
            self.last_step = state.step
            observation = self.sensor.sample(state.state, self.rng)
            self.counts["missed"] += observation is None
            self.last_frame = contract.encode_observation(
                observation_frame(self.sensor, state.step, observation),
                self.params.observation_period)
            self.queue.append(self.last_frame)
        self._flush()

    def _flush(self) -> None:
        """Publish the queued frames once the subscribers are there."""
        if self.queue and self.observations.get_subscription_count() >= \
                self.params.min_subscribers:
            while self.queue:
                self.observations.publish(self.queue.popleft())
                self.counts["relayed"] += 1

    def _reject(self, why: str) -> None:
        self.counts["rejected"] += 1
        if self.rejection_log():
            self.get_logger().warning(f"ignoring {why}")

    def _internal_error(self) -> None:
        self.internal_errors += 1

    def on_shutdown(self) -> None:
        """Nothing to flush: frames without subscribers have no one to go to."""


def main(args=None) -> int:
    return run_node(MentorTracker, args)


if __name__ == "__main__":
    sys.exit(main())
