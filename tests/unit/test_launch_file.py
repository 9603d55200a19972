"""launch/imitation.launch.py starts the system `imitation-ros launch` starts: the same nodes in
the same order, the same arguments with the same defaults and descriptions, the same per-node
parameters (but for the monitor, which only `imitation-ros launch` runs).

launch and launch_ros cannot be installed here (they come with a ROS distribution, not PyPI), so
the launch file is loaded with a minimal stand-in for the four names it uses, which records the
actions it is given. The package share directory it reads is a real ament prefix made in the
test.
"""

import importlib.util
import sys
import types

import pytest

from imitation_ros import settings
from imitation_ros.ros import system
from support import REPO


class Recorded:
    """What a stand-in launch action was built with."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration(Recorded):
    def __eq__(self, other):
        return isinstance(other, LaunchConfiguration) and self.args == other.args


@pytest.fixture
def launch_description(tmp_path, monkeypatch):
    share = tmp_path / "share"
    (share / "ament_index/resource_index/packages").mkdir(parents=True)
    (share / "ament_index/resource_index/packages/imitation_ros").write_text("")
    (share / "imitation_ros/config").mkdir(parents=True)
    (share / "imitation_ros/config/imitation.yaml").write_text(settings.params_yaml())
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    stand_in = {
        "launch": {"LaunchDescription": Recorded},
        "launch.actions": {"DeclareLaunchArgument": Recorded},
        "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
        "launch_ros.actions": {"Node": Recorded},
    }
    for name, attributes in stand_in.items():
        module = types.ModuleType(name)
        module.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("imitation_launch",
                                                  REPO / "launch/imitation.launch.py")
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    return launch_file.generate_launch_description(), share


def test_launch_file_declares_the_launch_arguments(launch_description):
    description, _ = launch_description
    actions = description.args[0]
    arguments = [a for a in actions if not a.kwargs.get("executable")]
    assert [a.args[0] for a in arguments] == list(system.LAUNCH_ARGUMENTS)
    for argument in arguments:
        setting = settings.get(argument.args[0], "mentor_sim")
        default = setting.ros_default
        assert argument.kwargs["default_value"] == (str(default).lower()
                                                    if isinstance(default, bool) else str(default))
        assert argument.kwargs["description"] == setting.help


def test_launch_file_starts_the_launchers_nodes_with_its_parameters(launch_description):
    description, share = launch_description
    nodes = [a for a in description.args[0] if a.kwargs.get("executable")]
    assert [n.kwargs["executable"] for n in nodes] == list(system.NODES)
    for node in nodes:
        executable = node.kwargs["executable"]
        yaml_file, overrides = node.kwargs["parameters"]
        assert yaml_file == str(share / "imitation_ros/config/imitation.yaml")
        expected = {name: LaunchConfiguration(name) for name in system.arguments_for(executable)}
        expected.update(system.node_parameters(executable, recorder=True, monitor=False))
        assert overrides == expected, executable
        # the launcher's parameters for the same node differ only by the monitor it runs
        launched = system.node_parameters(executable, recorder=True, monitor=True)
        assert {k: v for k, v in launched.items() if k != "min_subscribers"} == \
            {k: v for k, v in expected.items()
             if k != "min_subscribers" and not isinstance(v, LaunchConfiguration)}
