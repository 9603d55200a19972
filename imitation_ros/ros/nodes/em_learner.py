"""em_learner: estimates (tau, pi^m) by EM from mentor/state and observer/experience.

It knows only n_states, n_actions and, for the factored model, the factoring: from a JSON file
(``factoring_file``, the output of ``LocationFactoring.to_dict``) or derived from ``map_file``
(n_states too, when ``n_states`` is 0). The true world (``map_file``, ``slip``, ``gamma``) and the
observer's epsilon schedule are read only with ``evaluate`` true, to report errors.

Publishes learner/policy after every fit (and the estimate before any data at start-up, which in
sync mode releases phase 1), learner/diagnostics (one status per fit) and learner/dynamics at
shutdown and, if ``dynamics_every`` > 0, every that many fits.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

from rclpy.duration import Duration
from rclpy.node import Node

from imitation_ros.config import em_settings, epsilon_schedule
from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.errors import UserError
from imitation_ros.learning.checkpoint import save_checkpoint
from imitation_ros.learning.evaluation import Evaluation
from imitation_ros.learning.session import LearnerSession
from imitation_ros.ros import contract
from imitation_ros.ros.nodes.simulator import WAIT_PERIOD
from imitation_ros.ros.runtime import declare, run_node, world_mdp

#: Rejected messages are logged at most once per this many seconds (the diagnostics count all).
REJECTION_LOG_PERIOD = 5.0
#: How long shutdown waits for subscribers to acknowledge the final estimate.
#: (a lost fragment of a large message is resent at Fast DDS's 3 s heartbeat)
FINAL_ACK_SECONDS = 5.0


class EMLearner(Node):
    def __init__(self):
        super().__init__("em_learner")
        p = self.params = declare(self, "em_learner")
        mode = p.mode
        mdp = world_mdp(p) if (p.evaluate or p.n_states <= 0 or
                               (p.model == "factored" and not p.factoring_file)) else None
        n_states = p.n_states if p.n_states > 0 else mdp.n_states
        factoring = self._factoring(mdp) if p.model == "factored" else None
        evaluation = None
        if p.evaluate:
            if mdp.n_states != n_states or p.n_actions != mdp.n_actions:
                raise UserError(f"evaluate: the map has {mdp.n_states} states x "
                                f"{mdp.n_actions} actions, the learner {n_states} x "
                                f"{p.n_actions}")
            evaluation = Evaluation(mdp, Mentor.solve(mdp, p.value_tol), epsilon_schedule(p))
        em_options = asdict(em_settings(p))
        try:
            self.session = LearnerSession(n_states, p.n_actions, factoring, p.seed, p.run,
                                          p.refit_every, mode, em_options, evaluation)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        self._restore_checkpoint()
        self.rejections_logged = sum(self.session.learner.rejected.values())
        self.policy_pub = self._publisher(contract.POLICY)
        self.dynamics_pub = self._publisher(contract.DYNAMICS)
        self.diagnostics_pub = self._publisher(contract.DIAGNOSTICS)
        self.create_subscription(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                                 self._on_mentor, contract.MENTOR_STATE.qos)
        self.create_subscription(contract.OBSERVER_EXPERIENCE.msg_type,
                                 contract.OBSERVER_EXPERIENCE.name, self._on_experience,
                                 contract.OBSERVER_EXPERIENCE.qos)
        self.start_timer = self.create_timer(WAIT_PERIOD, self._start)
        self.get_logger().info(f"{mode} mode, {p.model} model, {n_states} states, "
                               f"refit every {p.refit_every} mentor steps")

    def _publisher(self, topic: contract.Topic):
        return self.create_publisher(topic.msg_type, topic.name, topic.qos)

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

    def _save_checkpoint(self) -> None:
        if self.params.checkpoint_path:
            save_checkpoint(self.session.learner, self.params.checkpoint_path)

    # -- streams -------------------------------------------------------------------------------
    def _start(self) -> None:
        """Publish the estimate before any data (or the one resumed from a checkpoint) once the
        diagnostics' subscribers are there."""
        if self.diagnostics_pub.get_subscription_count() >= self.params.min_subscribers:
            self.start_timer.cancel()
            self._publish_fit(self.session.values(self.session.target - self.params.refit_every))

    def _on_mentor(self, msg) -> None:
        try:
            self.session.mentor(contract.decode_mentor_state(msg))
        except contract.ContractError as exc:
            self.session.reject("mentor", exc.kind)
        self._fit_if_due()

    def _on_experience(self, msg) -> None:
        try:
            self.session.experience(contract.decode_experience(msg))
        except contract.ContractError as exc:
            self.session.reject("observer", exc.kind)
        self._fit_if_due()

    def _fit_if_due(self) -> None:
        while self.session.fit_due():
            values = self.session.fit()
            every = self.params.checkpoint_every
            if every > 0 and values["fit"] % every == 0:
                self._save_checkpoint()     # first: a fit anyone has seen survives a crash
            self._publish_fit(values)
            every = self.params.dynamics_every
            if every > 0 and values["fit"] % every == 0:
                self.dynamics_pub.publish(contract.encode_dynamics(self.session.dynamics()))
        self._warn_rejections()

    def _warn_rejections(self) -> None:
        """Log the rejection counts when they have grown, at most every REJECTION_LOG_PERIOD s."""
        rejected = self.session.learner.rejected
        total = sum(rejected.values())
        if total > self.rejections_logged:
            self.rejections_logged = total
            kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(rejected.items()))
            self.get_logger().warning(f"{total} stream messages rejected so far ({kinds})",
                                      throttle_duration_sec=REJECTION_LOG_PERIOD)

    def _publish_fit(self, values: dict) -> None:
        stamp = self.get_clock().now().to_msg()
        self.policy_pub.publish(contract.encode_policy(self.session.learner.pi_hat))
        message = f"fit {values['fit']} at T={values['T']}"
        self.diagnostics_pub.publish(contract.encode_diagnostics(
            self.get_fully_qualified_name(), message, values, stamp=stamp))

    def on_shutdown(self) -> None:
        """Write the checkpoint, publish the final tau and give subscribers a moment to take it."""
        self._save_checkpoint()
        self.dynamics_pub.publish(contract.encode_dynamics(self.session.dynamics()))
        self.dynamics_pub.wait_for_all_acked(Duration(seconds=FINAL_ACK_SECONDS))
        self.get_logger().info(f"{self.session.learner.fits} fits")


def main(args=None) -> int:
    return run_node(EMLearner, args)


if __name__ == "__main__":
    sys.exit(main())
