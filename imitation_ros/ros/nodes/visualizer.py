"""visualizer: the learned policy and the agents' trails as markers for RViz and Foxglove.

Subscribes to ``map``, ``learner/policy``, ``mentor/state`` and ``observer/experience`` and
publishes ``learner/policy_markers`` (visualization_msgs/MarkerArray in ``map``): an arrow per
open cell for the greedy action of pi_hat at the flag set the mentor holds now (or
``flag_mask``), coloured by its confidence, and the last ``trail_length`` cells of the mentor and
of the observer. The geometry is :func:`imitation_ros.experiments.policy_view.policy_view`, the
one ``imitation-ros bag plot`` draws. It publishes at most ``marker_rate`` times a second, and
only once it has a map and a policy and something changed. It needs nothing but the topics: the
number of flag sets is the policy's states over the map's open cells.
"""

from __future__ import annotations

import collections
import sys

from rclpy.node import Node

from imitation_ros.experiments.policy_view import TRAIL_COLOURS, ViewError, policy_view
from imitation_ros.ros import contract
from imitation_ros.ros.diagnostics import NodeHealth
from imitation_ros.ros.runtime import declare, run_node

#: Warnings about bad messages or a picture that cannot be made, at most once per this many s.
WARN_PERIOD = 5.0


class Visualizer(Node):
    def __init__(self):
        super().__init__("visualizer")
        self.params = declare(self, "visualizer")
        self.walls = self.pi_hat = self.mentor_state = None
        self.recent = {who: collections.deque(maxlen=self.params.trail_length)
                       for who in TRAIL_COLOURS}
        self.changed = False
        self.rejected: collections.Counter[str] = collections.Counter()
        self.markers = self.create_publisher(contract.POLICY_MARKERS.msg_type,
                                             contract.POLICY_MARKERS.name,
                                             contract.POLICY_MARKERS.qos)
        for topic, callback in ((contract.MAP, self._on_map), (contract.POLICY, self._on_policy),
                                (contract.MENTOR_STATE, self._on_mentor),
                                (contract.OBSERVER_EXPERIENCE, self._on_observer)):
            self.create_subscription(topic.msg_type, topic.name, self._decoding(topic, callback),
                                     topic.qos)
        self.create_timer(1.0 / self.params.marker_rate, self._publish)
        self.health = NodeHealth(
            self, "visualizer", lambda: "showing the policy" if self.pi_hat is not None and
            self.walls is not None else "waiting for the map and a policy", dict,
            lambda: {f"rejected {topic}": n for topic, n in self.rejected.items()})
        flags = "the mentor's" if self.params.flag_mask < 0 else str(self.params.flag_mask)
        self.get_logger().info(f"{contract.POLICY_MARKERS.name}: the policy at flag set {flags}, "
                               f"trails of {self.params.trail_length} poses")

    def _decoding(self, topic: contract.Topic, callback):
        """``callback`` of a message that follows the contract; the others are counted and
        left out."""
        def receive(msg) -> None:
            try:
                callback(msg)
            except contract.ContractError as exc:
                self.rejected[topic.name] += 1
                self.get_logger().warning(
                    f"ignoring a {topic.name} message ({exc.kind}): {exc} "
                    f"({self.rejected[topic.name]} so far)", throttle_duration_sec=WARN_PERIOD)
                return
            self.changed = True
        return receive

    def _on_map(self, msg) -> None:
        self.walls = contract.decode_map(msg)

    def _on_policy(self, msg) -> None:
        self.pi_hat = contract.decode_policy(msg)

    def _on_mentor(self, msg) -> None:
        state = contract.decode_mentor_state(msg)
        self.mentor_state = state.state
        self.recent["mentor"].append((state.state, state.episode_start))

    def _on_observer(self, msg) -> None:
        experience = contract.decode_experience(msg)
        self.recent["observer"].append((experience.state, experience.episode_start))

    def _publish(self) -> None:
        if not self.changed or self.walls is None or self.pi_hat is None:
            return
        self.changed = False
        try:
            view = policy_view(self.walls, self.pi_hat, self.recent, self.params.flag_mask,
                               self.mentor_state)
        except ViewError as exc:
            self.get_logger().warning(f"nothing to show: {exc}",
                                      throttle_duration_sec=WARN_PERIOD)
            return
        self.markers.publish(contract.encode_policy_markers(view,
                                                            self.get_clock().now().to_msg()))

    def on_shutdown(self) -> None:
        """Nothing to flush: the last picture went out when it was made."""


def main(args=None) -> int:
    return run_node(Visualizer, args)


if __name__ == "__main__":
    sys.exit(main())
