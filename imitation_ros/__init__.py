"""imitation_ros: imitation learning with graphical models (Verma & Rao, ECML 2007) for ROS 2.

The layers, each importing only those before it (docs/architecture.md):
:mod:`~imitation_ros.settings` and :mod:`~imitation_ros.messages` (every setting; the topic
contract without ROS), :mod:`~imitation_ros.domain`, :mod:`~imitation_ros.control`,
:mod:`~imitation_ros.learning`, :mod:`~imitation_ros.config`, then
:mod:`~imitation_ros.baselines`, :mod:`~imitation_ros.bags` and
:mod:`~imitation_ros.experiments`; on top the thin ROS 2 nodes of :mod:`~imitation_ros.ros`
and the command line, :mod:`~imitation_ros.cli`.
"""

__version__ = "0.1.0"
