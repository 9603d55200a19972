"""A run seen from outside: every learner/diagnostics status, the latest learner/policy and,
if asked, the latest learner/dynamics.

The launcher shows progress with it; the tests check runs with it.
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node

from imitation_ros.ros import contract


class RunMonitor(Node):
    def __init__(self, name: str = "imitation_monitor", namespace: str = "", context=None,
                 dynamics: bool = False):
        super().__init__(name, namespace=namespace, context=context)
        self.fits: list[dict] = []
        self.policy: np.ndarray | None = None
        self.dynamics: np.ndarray | None = None
        self.create_subscription(contract.DIAGNOSTICS.msg_type, contract.DIAGNOSTICS.name,
                                 self._on_diagnostics, contract.DIAGNOSTICS.qos)
        self.create_subscription(contract.POLICY.msg_type, contract.POLICY.name,
                                 self._on_policy, contract.POLICY.qos)
        if dynamics:
            # large (S*A*S doubles unfactored): only when asked for
            self.create_subscription(contract.DYNAMICS.msg_type, contract.DYNAMICS.name,
                                     self._on_dynamics, contract.DYNAMICS.qos)

    def _on_diagnostics(self, msg) -> None:
        self.fits.extend(contract.decode_diagnostics(msg))

    def _on_policy(self, msg) -> None:
        self.policy = contract.decode_policy(msg)

    def _on_dynamics(self, msg) -> None:
        self.dynamics = contract.decode_dynamics(msg)

    @property
    def last_T(self) -> int:
        return self.fits[-1]["T"] if self.fits else -1


def spin_until(executor, done, timeout: float, alive=lambda: True, period: float = 0.05) -> bool:
    """Spin ``executor`` until ``done()`` holds (True), ``alive()`` fails or ``timeout`` seconds
    pass (False)."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline or not alive():
            return False
        executor.spin_once(timeout_sec=period)
    return True
