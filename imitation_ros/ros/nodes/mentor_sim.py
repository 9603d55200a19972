"""mentor_sim: the mentor following its optimal policy pi^m in its own copy of the world.

Publishes ``mentor/state`` every step, ``mentor/pose``, and the map once (latched) on ``map``.
The mentor's chance comes from ``component_rng(seed, "mentor", run)``, as in the batch protocol.
"""

from __future__ import annotations

import sys

from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.ros import contract
from imitation_ros.ros.nodes.simulator import SimulatorNode
from imitation_ros.ros.runtime import run_node
from imitation_ros.seeding import component_rng


class MentorSim(SimulatorNode):
    stream_topic = contract.MENTOR_STATE
    pose_topic = contract.MENTOR_POSE
    diagnostics_topic = contract.MENTOR_DIAGNOSTICS

    def __init__(self):
        super().__init__("mentor_sim")
        self.mentor = Mentor.solve(self.mdp, self.params.value_tol)
        self.env = GridEnvironment(self.mdp, component_rng(self.params.seed, "mentor",
                                                           self.params.run))
        self.map = self.create_publisher(contract.MAP.msg_type, contract.MAP.name,
                                         contract.MAP.qos)
        self.map.publish(contract.encode_map(self.mdp.grid.walls, self.get_clock().now().to_msg()))
        self.get_logger().info(
            f"{self.mode} mode, {self.mdp.n_states} states, V*(start) = "
            f"{self.mentor.values[self.mdp.start_state]:.3f}")

    @property
    def state(self) -> int:
        return self.env.state

    def first_message(self):
        return contract.encode_mentor_state(0, True, self.env.state)

    def step(self):
        state, _ = self.env.step(int(self.mentor.actions[self.env.state]))
        return contract.encode_mentor_state(self.t, False, state)


def main(args=None) -> int:
    return run_node(MentorSim, args)


if __name__ == "__main__":
    sys.exit(main())
