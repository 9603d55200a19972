"""`ros2 launch imitation_ros imitation.launch.py [mode:=free] [model:=factored] [seed:=3] ...`:
the recorder, em_learner, mentor_tracker (observation_model:=cell|location|pose only),
mentor_sim and observer_agent with config/imitation.yaml, the same
system `imitation-ros launch` starts, stopped the same way at t_max.

Nodes, arguments (with their descriptions and defaults) and per-node parameters come from
imitation_ros.ros.system and the settings table, as `imitation-ros launch` takes them; `bag`
and `namespace` too (the bag path is made absolute, default bags/rosbag2_<date>-<time> under the
directory ros2 launch runs in). At t_max the simulators exit (system.LAUNCHED); the exit of
system.END_OF_RUN sends the learner SIGINT (it publishes its final estimate), and the learner's
exit shuts the launch down (the recorder closes the bag)."""

import os
import signal

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import LaunchConfigurationNotEquals
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown, matches_action
from launch.events.process import SignalProcess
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
    defaults = {"bag": str(system.timestamped_bag()), "namespace": ""}
    arguments = [_argument(name) for name in system.LAUNCH_ARGUMENTS] + [
        DeclareLaunchArgument(name, default_value=defaults[name], description=text)
        for name, text in system.RUN_ARGUMENTS.items()]
    nodes = {}
    for executable in system.NODES:
        overrides = {name: LaunchConfiguration(name) for name in system.arguments_for(executable)}
        # no monitor here: the learner waits for the recorder only
        overrides.update(system.node_parameters(executable, recorder=True, monitor=False))
        if executable == "recorder":
            overrides["bag"] = LaunchConfiguration("bag")
        # the tracker only where the learner sees the mentor through a sensor (system.runs)
        condition = {"condition": LaunchConfigurationNotEquals("observation_model", "exact")} \
            if executable == system.TRACKER else {}
        nodes[executable] = Node(package="imitation_ros", executable=executable, output="screen",
                                 namespace=LaunchConfiguration("namespace"),
                                 parameters=[params, overrides], **condition)
    stop = [
        RegisterEventHandler(OnProcessExit(
            target_action=nodes[system.END_OF_RUN],
            on_exit=[EmitEvent(event=SignalProcess(
                signal_number=signal.SIGINT,
                process_matcher=matches_action(nodes["em_learner"])))])),
        RegisterEventHandler(OnProcessExit(
            target_action=nodes["em_learner"],
            on_exit=[EmitEvent(event=Shutdown(reason="the run is over"))])),
    ]
    return LaunchDescription(arguments + list(nodes.values()) + stop)
