"""The ROS 2 system of one run, described once: which nodes, in which order, with which launch
arguments and per-node parameters. ``imitation-ros launch`` (:mod:`imitation_ros.ros.launcher`)
and ``launch/imitation.launch.py`` both build the run from this description, so they start the
same system with the same defaults.

No rclpy here: the launch file imports this module inside ``ros2 launch``.
"""

from __future__ import annotations

import re
import sys
from datetime import datetime
from pathlib import Path

from imitation_ros import settings
from imitation_ros.config import RUN_FIXED
from imitation_ros.errors import UserError

#: Start order; stopped in the reverse order (the recorder last, so the bag gets everything).
NODES = settings.SYSTEM_NODES
#: The node that runs only when the learner sees the mentor through a sensor
#: (``observation_model`` not ``exact``: :func:`runs`).
TRACKER = settings.TRACKER
#: Stop order: each group is stopped and waited for before the next.
STOP_GROUPS = ((*settings.SIMULATORS, TRACKER), ("em_learner",), ("recorder",))
#: The settings a run is launched with (``imitation-ros launch`` flags, launch-file arguments).
LAUNCH_ARGUMENTS = ("mode", "model", "seed", "t_max", "refit_every", "rate", "slip", "map_file",
                    "observer_policy", "observation_model", "observation_noise",
                    "observation_dropout", "observation_window")
#: The launch arguments that are no node's setting: name -> description (the flag's help).
RUN_ARGUMENTS = {
    "bag": "bag directory the recorder creates (made absolute: the nodes' working directory "
           "does not matter); default bags/<run name> in the current directory",
    "namespace": "ROS namespace of every node and topic of the run (e.g. run1); default none",
}
#: How a run ends: the simulators exit at t_max (in sync mode once the learner has answered the
#: last phase), the exit of END_OF_RUN stops the learner (it publishes its final estimate), the
#: learner's exit the rest (the recorder last), as STOP_GROUPS orders them.
END_OF_RUN = "mentor_sim"
#: What every launched run sets on top of RUN_FIXED (a node started by hand idles at t_max).
LAUNCHED = {"exit_at_t_max": True}
_NAMESPACE = re.compile(r"^/?([A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*)?$")


def runs(node: str, observation_model: str) -> bool:
    """Whether a run whose learner sees the mentor by ``observation_model`` starts ``node``."""
    return node != TRACKER or observation_model != "exact"


def listeners(node: str, recorder: bool, monitor: bool) -> int:
    """How many subscribers ``node`` waits for before its first message: the learner (for the
    simulators' and the tracker's streams; with a tracker, it is mentor_sim's listener in the
    learner's place), the recorder, and a monitor (``imitation-ros launch`` runs one; the
    learner's diagnostics are for it)."""
    if node == "em_learner":
        return int(recorder) + int(monitor)
    return 1 + int(recorder)


def node_parameters(node: str, recorder: bool, monitor: bool) -> dict:
    """The parameters a launched ``node`` gets on top of the shared ones."""
    declared = {s.name for s in settings.for_node(node)}
    params = {name: value for name, value in {**RUN_FIXED, **LAUNCHED}.items()
              if name in declared}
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


def namespace(text: str) -> str:
    """A run's namespace in the fully qualified form (``/run1``; ``""`` for none), or a
    UserError."""
    if not _NAMESPACE.match(text):
        raise UserError(f"namespace {text!r}: expected names of letters, digits and _ joined by /"
                        " (e.g. run1 or robots/run1)")
    return "/" + text.strip("/") if text.strip("/") else ""


def full_name(node: str, ns: str = "") -> str:
    """The fully qualified name of a run's ``node`` in namespace ``ns`` (as :func:`namespace`
    gives it)."""
    return f"{ns}/{node}"


def default_bag(name: str) -> Path:
    """Where a run's bag goes when none is given: ``bags/<name>`` under the current directory,
    absolute."""
    return Path("bags").absolute() / name


def timestamped_bag() -> Path:
    """The recorder's and the launch file's default bag: bags/rosbag2_<date>-<time>, absolute."""
    return default_bag(f"rosbag2_{datetime.now():%Y_%m_%d-%H_%M_%S}")
