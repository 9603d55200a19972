"""A run seen from outside: every learner/diagnostics status, the latest learner/policy and,
if asked, the latest learner/dynamics.

The launcher shows progress with it; the tests check runs with it. Anyone on the DDS domain may
publish on these topics, so nothing read is trusted: a status without non-negative integers
``fit`` and ``T``, one the caller's ``accept`` refuses, and an estimate that breaks the topic
contract are left out and counted in :attr:`RunMonitor.ignored`.
"""

from __future__ import annotations

import collections
import time
from typing import Callable

from rclpy.node import Node

from imitation_ros.ros import contract

#: ``accept(status, last)``: why a status (with integer ``fit`` and ``T``) is not to be kept,
#: or None to keep it; ``last`` is the status kept before it (None for the first).
Acceptance = Callable[[dict, dict | None], str | None]

#: The monitor's node name (the launcher's monitor keeps it).
MONITOR_NODE = "imitation_monitor"


class RunMonitor(Node):
    """The monitor node. ``accept`` (an :data:`Acceptance`) may refuse statuses; a policy of
    another shape than ``policy_shape`` [S, A], if given, is refused too."""

    def __init__(self, name: str = MONITOR_NODE, namespace: str = "", context=None,
                 dynamics: bool = False, accept: Acceptance | None = None,
                 policy_shape: tuple[int, int] | None = None):
        super().__init__(name, namespace=namespace, context=context)
        self.fits: list[dict] = []
        self.policy: contract.CompactPolicy | None = None
        self.dynamics: contract.CompactDynamics | None = None
        #: (topic, reason) -> how many statuses or messages were left out for it
        self.ignored: collections.Counter[tuple[str, str]] = collections.Counter()
        self._accept = accept
        self._policy_shape = policy_shape
        self.create_subscription(contract.DIAGNOSTICS.msg_type, contract.DIAGNOSTICS.name,
                                 self._on_diagnostics, contract.DIAGNOSTICS.qos)
        self.create_subscription(contract.POLICY.msg_type, contract.POLICY.name,
                                 self._on_policy, contract.POLICY.qos)
        if dynamics:
            # large (S*A*S doubles unfactored): only when asked for
            self.create_subscription(contract.DYNAMICS.msg_type, contract.DYNAMICS.name,
                                     self._on_dynamics, contract.DYNAMICS.qos)

    def _on_diagnostics(self, msg) -> None:
        for status in contract.decode_diagnostics(msg):
            reason = _counter_problem(status, "fit") or _counter_problem(status, "T")
            if reason is None and self._accept is not None:
                reason = self._accept(status, self.fits[-1] if self.fits else None)
            if reason is None:
                self.fits.append(status)
            else:
                self.ignored[contract.DIAGNOSTICS.name, reason] += 1

    def _on_policy(self, msg) -> None:
        try:
            self.policy = contract.decode_policy(msg, self._policy_shape)
        except contract.ContractError as exc:
            self.ignored[contract.POLICY.name, exc.kind] += 1

    def _on_dynamics(self, msg) -> None:
        try:
            self.dynamics = contract.decode_dynamics(msg)
        except contract.ContractError as exc:
            self.ignored[contract.DYNAMICS.name, exc.kind] += 1

    @property
    def last_T(self) -> int:
        return self.fits[-1]["T"] if self.fits else -1

    def describe_ignored(self) -> str:
        """The ignored statuses and messages in words, by topic and reason ("" if none)."""
        totals: collections.Counter[str] = collections.Counter()
        reasons: dict[str, list[str]] = {}
        for (topic, reason), n in sorted(self.ignored.items()):
            totals[topic] += n
            reasons.setdefault(topic, []).append(f"{reason} {n}")
        return ", ".join(f"{topic} {totals[topic]} ({', '.join(why)})"
                         for topic, why in reasons.items())


def _counter_problem(status: dict, key: str) -> str | None:
    value = status.get(key)
    if value is None:
        return f"no {key}"
    if type(value) is not int or value < 0:
        return f"{key} is not a count"
    return None


def spin_until(executor, done, timeout: float, alive=lambda: True, period: float = 0.05) -> bool:
    """Spin ``executor`` until ``done()`` holds (True), ``alive()`` fails or ``timeout`` seconds
    pass (False)."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline or not alive():
            return False
        executor.spin_once(timeout_sec=period)
    return True
