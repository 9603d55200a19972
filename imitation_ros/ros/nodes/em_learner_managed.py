"""em_learner as a managed (lifecycle) node: the same learner, driven through the ROS 2
lifecycle by a lifecycle manager or ``ros2 lifecycle set /em_learner <transition>``
(lifecycle_msgs ChangeState and GetState on ``em_learner/change_state`` and
``em_learner/get_state``). It starts unconfigured, with its parameters declared.

- configure: build the learner (resumed from ``checkpoint_path`` if it exists), its publishers,
  subscriptions and services; inactive: stream messages are dropped, nothing is fit;
- activate: learn. The first activation publishes the first estimate (once ``min_subscribers``
  listen), which in sync mode releases the simulators' first phase;
- deactivate: pause. Stream messages are dropped (gaps on reactivation), nothing is published
  but what ``learner/publish_dynamics`` is asked for; the counts and the estimate are kept;
- cleanup: drop the learner, its counts and estimate (a checkpoint on disk stays: the next
  configure resumes from it);
- shutdown (from any state): what the plain node does when stopped (the final checkpoint and
  tau-hat, if configured), then the process exits 0. SIGINT or SIGTERM take this transition too.

Only the writable parameters change while it runs, the others are read-only whatever the state.
The plain node (``em_learner``, what ``ros2 run`` and ``imitation-ros launch`` start) takes
configure and activate at start.
"""

from __future__ import annotations

import sys

from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node

from imitation_ros.errors import UserError
from imitation_ros.ros.nodes.em_learner import EMLearner
from imitation_ros.ros.runtime import run_node


class ManagedEMLearner(LifecycleNodeMixin, EMLearner):
    def __init__(self):
        Node.__init__(self, "em_learner")
        LifecycleNodeMixin.__init__(self)
        self.declare_learner_parameters()
        self.finished = False

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure_learning()
        except UserError as exc:
            # a setting that cannot work (a map that does not fit, a checkpoint that cannot be
            # restored): the node stays unconfigured and says why
            self.get_logger().error(f"cannot configure: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.activate_learning()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.deactivate_learning()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.cleanup_learning()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState | None = None):
        """Both hooks of that name: the lifecycle's shutdown transition (``state`` given) and
        run_node's at the end of the process (none), which takes that transition unless it has
        been taken."""
        if state is None:
            if self._state_machine.current_state[1] != "finalized":
                self.trigger_shutdown()
            return None
        if self.configured:
            self.active = False
            EMLearner.on_shutdown(self)
        self.finished = True        # run_node's loop ends: the process exits 0
        return TransitionCallbackReturn.SUCCESS


def main(args=None) -> int:
    return run_node(ManagedEMLearner, args)


if __name__ == "__main__":
    sys.exit(main())
