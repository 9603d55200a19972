"""`ros2 launch imitation_ros imitation.launch.py [mode:=free] [model:=factored] [seed:=3] ...`:
the recorder, em_learner, mentor_sim and observer_agent with config/imitation.yaml, the same
system `imitation-ros launch` starts (which also stops it at t_max and summarises the run).

Nodes, arguments (with their descriptions and defaults) and per-node parameters come from
imitation_ros.ros.system and the settings table, as `imitation-ros launch` takes them. The
recorder writes bags/rosbag2_<date>-<time> in the current directory."""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from imitation_ros import settings
from imitation_ros.ros import system
from launch import LaunchDescription


def _argument(name: str) -> DeclareLaunchArgument:
    setting = settings.get(name, "mentor_sim")
    value = setting.ros_default
    text = str(value).lower() if isinstance(value, bool) else str(value)
    return DeclareLaunchArgument(name, default_value=text, description=setting.help)


def generate_launch_description():
    params = os.path.join(get_package_share_directory("imitation_ros"), "config", "imitation.yaml")
    nodes = []
    for executable in system.NODES:
        overrides = {name: LaunchConfiguration(name) for name in system.arguments_for(executable)}
        # no monitor here: the learner waits for the recorder only
        overrides.update(system.node_parameters(executable, recorder=True, monitor=False))
        nodes.append(Node(package="imitation_ros", executable=executable, output="screen",
                          parameters=[params, overrides]))
    return LaunchDescription([_argument(name) for name in system.LAUNCH_ARGUMENTS] + nodes)
