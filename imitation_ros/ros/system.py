"""The ROS 2 system of one run, described once: which nodes, in which order, with which launch
arguments and per-node parameters. ``imitation-ros launch`` (:mod:`imitation_ros.ros.launcher`)
and ``launch/imitation.launch.py`` both build the run from this description, so they start the
same system with the same defaults.

No rclpy here: the launch file imports this module inside ``ros2 launch``.
"""

from __future__ import annotations

import sys

from imitation_ros import settings
from imitation_ros.config import RUN_FIXED

#: Start order; stopped in the reverse order (the recorder last, so the bag gets everything).
NODES = settings.SYSTEM_NODES
#: Stop order: each group is stopped and waited for before the next.
STOP_GROUPS = (settings.SIMULATORS, ("em_learner",), ("recorder",))
#: The settings a run is launched with (``imitation-ros launch`` flags, launch-file arguments).
LAUNCH_ARGUMENTS = ("mode", "model", "seed", "t_max", "refit_every", "rate", "slip", "map_file")


def listeners(node: str, recorder: bool, monitor: bool) -> int:
    """How many subscribers ``node`` waits for before its first message: the learner (for the
    simulators' streams), the recorder, and a monitor (``imitation-ros launch`` runs one; the
    learner's diagnostics are for it)."""
    if node == "em_learner":
        return int(recorder) + int(monitor)
    return 1 + int(recorder)


def node_parameters(node: str, recorder: bool, monitor: bool) -> dict:
    """The parameters a launched ``node`` gets on top of the shared ones."""
    declared = {s.name for s in settings.for_node(node)}
    params = {name: value for name, value in RUN_FIXED.items() if name in declared}
    if "min_subscribers" in declared:
        params["min_subscribers"] = listeners(node, recorder, monitor)
    return params


def arguments_for(node: str) -> tuple[str, ...]:
    """The launch arguments ``node`` declares."""
    declared = {s.name for s in settings.for_node(node)}
    return tuple(name for name in LAUNCH_ARGUMENTS if name in declared)


def node_command(executable: str, *ros_args: str) -> list[str]:
    """The command running one of our nodes with this Python, with ``--ros-args ros_args``."""
    return [sys.executable, "-m", f"imitation_ros.ros.nodes.{executable}", "--ros-args",
            *ros_args]
