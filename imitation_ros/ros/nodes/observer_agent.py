"""observer_agent: the observer exploring epsilon-greedy around the latest learner/policy.

Publishes ``observer/experience`` every step (the state reached and the action that led to it)
and ``observer/pose``. The epsilon schedule may change while it runs: the next estimate's epsilon
comes from the new one. Environment and exploration share ``component_rng(seed, "observer", run)``,
as in the batch protocol.
"""

from __future__ import annotations

import sys

from imitation_ros.config import epsilon_schedule
from imitation_ros.control.exploration import ObserverPolicy
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.ros import contract
from imitation_ros.ros.nodes.simulator import SimulatorNode
from imitation_ros.ros.runtime import run_node
from imitation_ros.seeding import component_rng


class ObserverAgent(SimulatorNode):
    stream_topic = contract.OBSERVER_EXPERIENCE
    pose_topic = contract.OBSERVER_POSE
    diagnostics_topic = contract.OBSERVER_DIAGNOSTICS

    def __init__(self):
        super().__init__("observer_agent")
        p = self.params
        rng = component_rng(p.seed, "observer", p.run)
        self.env = GridEnvironment(self.mdp, rng)
        self.policy = ObserverPolicy(self.mdp.n_states, self.mdp.n_actions,
                                     epsilon_schedule(p), rng)
        self.get_logger().info(f"{self.mode} mode, {self.mdp.n_states} states")

    @property
    def state(self) -> int:
        return self.env.state

    def first_message(self):
        return contract.encode_experience(0, True, self.env.state, -1)

    def step(self):
        action = self.policy.act(self.env.state)
        state, _ = self.env.step(action)
        return contract.encode_experience(self.t, False, state, action)

    def on_policy(self, pi_hat) -> None:
        self.policy.set_estimate(pi_hat, steps_taken=self.t)

    def apply_changes(self, changed: dict) -> None:
        """A new epsilon schedule applies from the next estimate (the next phase) on."""
        super().apply_changes(changed)
        if any(name.startswith("epsilon_") for name in changed):
            self.policy.schedule = epsilon_schedule(self.params)


def main(args=None) -> int:
    return run_node(ObserverAgent, args)


if __name__ == "__main__":
    sys.exit(main())
