"""`ros2 launch imitation_ros imitation.launch.py [mode:=free] [model:=factored] [seed:=3]`:
mentor_sim, observer_agent, em_learner and the recorder with config/imitation.yaml, the same
system `imitation-ros launch` starts (which also stops it at t_max and summarises the run).
The recorder writes bags/rosbag2_<date>-<time> in the current directory."""

import os

from ament_index_python.packages import get_package_share_directory
from launch_ros.actions import Node

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

ARGUMENTS = {"mode": "sync", "model": "unfactored", "seed": "0", "t_max": "5000",
             "rate": "100.0", "evaluate": "true"}


def generate_launch_description():
    params = os.path.join(get_package_share_directory("imitation_ros"), "config", "imitation.yaml")
    arg = {name: LaunchConfiguration(name) for name in ARGUMENTS}
    shared = {"mode": arg["mode"], "seed": arg["seed"]}
    stream = {**shared, "t_max": arg["t_max"], "rate": arg["rate"], "min_subscribers": 2}

    def node(executable, overrides):
        return Node(package="imitation_ros", executable=executable, output="screen",
                    parameters=[params, overrides])

    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=value) for name, value in ARGUMENTS.items()]
        + [node("recorder", {}),
           node("em_learner", {**shared, "model": arg["model"], "evaluate": arg["evaluate"],
                               "min_subscribers": 1}),
           node("mentor_sim", stream),
           node("observer_agent", stream)])
