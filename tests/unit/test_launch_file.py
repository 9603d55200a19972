"""launch/imitation.launch.py starts the system `imitation-ros launch` starts: the same nodes in
the same order, the same arguments with the same defaults and descriptions, the same per-node
parameters (but for the monitor, which only `imitation-ros launch` runs), and stops it the same
way at t_max (the simulators exit; then the learner is stopped, then the rest).

launch and launch_ros cannot be installed here (they come with a ROS distribution, not PyPI), so
the launch file is loaded with a minimal stand-in for the four names it uses, which records the
actions it is given. The package share directory it reads is a real ament prefix made in the
test.
"""

import argparse
import importlib.util
import signal
import sys
import types
from pathlib import Path

import pytest

from imitation_ros import settings
from imitation_ros.cli.main import build_parser
from imitation_ros.ros import system
from support import REPO


class Recorded:
    """What a stand-in launch action was built with."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration(Recorded):
    def __eq__(self, other):
        return isinstance(other, LaunchConfiguration) and self.args == other.args


class Node(Recorded):
    """launch_ros's Node: compared by identity, as launch matches actions."""


class MatchesAction(Recorded):
    """launch.events.matches_action(action)."""


class NotEquals(Recorded):
    """launch.conditions.LaunchConfigurationNotEquals(name, value)."""


def by_kind(description, kind) -> list:
    return [a for a in description.args[0] if isinstance(a, kind)]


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
        "launch.actions": {"DeclareLaunchArgument": Recorded, "EmitEvent": Recorded,
                           "RegisterEventHandler": Recorded},
        "launch.conditions": {"LaunchConfigurationNotEquals": NotEquals},
        "launch.event_handlers": {"OnProcessExit": Recorded},
        "launch.events": {"Shutdown": Recorded, "matches_action": MatchesAction},
        "launch.events.process": {"SignalProcess": Recorded},
        "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
        "launch_ros.actions": {"Node": Node},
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


def test_launch_file_declares_the_launchers_arguments(launch_description):
    description, _ = launch_description
    arguments = [a for a in description.args[0] if type(a) is Recorded and "default_value" in
                 a.kwargs]
    names = [a.args[0] for a in arguments]
    assert names == [*system.LAUNCH_ARGUMENTS, *system.RUN_ARGUMENTS]
    for argument in arguments[:len(system.LAUNCH_ARGUMENTS)]:
        setting = settings.get(argument.args[0], "mentor_sim")
        default = setting.ros_default
        assert argument.kwargs["default_value"] == (str(default).lower()
                                                    if isinstance(default, bool) else str(default))
        assert argument.kwargs["description"] == setting.help
    bag, namespace = arguments[len(system.LAUNCH_ARGUMENTS):]
    assert bag.kwargs["description"] == system.RUN_ARGUMENTS["bag"]
    assert Path(bag.kwargs["default_value"]).is_absolute()
    assert Path(bag.kwargs["default_value"]).parent == Path.cwd() / "bags"
    assert namespace.kwargs["default_value"] == ""


def test_imitation_ros_launch_takes_the_same_arguments(launch_description):
    """Every launch argument is a flag of `imitation-ros launch` with the same default and help;
    the flags beyond them are --no-bag and --timeout only."""
    parser = build_parser(["launch"])
    launch = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)
                  ).choices["launch"]
    flags = {a.dest: a for a in launch._actions if a.option_strings and a.dest != "help"}
    assert set(flags) == {*system.LAUNCH_ARGUMENTS, *system.RUN_ARGUMENTS, "no_bag", "timeout"}
    for name in system.LAUNCH_ARGUMENTS:
        setting = settings.get(name, "mentor_sim")
        assert flags[name].help.startswith(setting.help) or name == "map_file"
        assert flags[name].default == (None if name == "map_file" else setting.default)
    for name, text in system.RUN_ARGUMENTS.items():
        assert flags[name].help == text
    assert flags["namespace"].default == ""


def test_launch_file_stops_at_t_max_as_the_launcher_does(launch_description):
    description, _ = launch_description
    nodes = {n.kwargs["executable"]: n for n in by_kind(description, Node)}
    handlers = [a.args[0] for a in description.args[0]
                if type(a) is Recorded and a.args and type(a.args[0]) is Recorded]
    (end_of_run, after_learner) = handlers
    # the simulators exit at t_max by themselves
    for simulator in settings.SIMULATORS:
        assert nodes[simulator].kwargs["parameters"][1]["exit_at_t_max"] is True
    # END_OF_RUN's exit: SIGINT to the learner
    assert end_of_run.kwargs["target_action"] is nodes[system.END_OF_RUN]
    (emit,) = end_of_run.kwargs["on_exit"]
    sent = emit.kwargs["event"]
    assert sent.kwargs["signal_number"] == signal.SIGINT
    assert sent.kwargs["process_matcher"].args == (nodes["em_learner"],)
    # the learner's exit: the rest shuts down
    assert after_learner.kwargs["target_action"] is nodes["em_learner"]
    (emit,) = after_learner.kwargs["on_exit"]
    assert set(emit.kwargs["event"].kwargs) == {"reason"}
    # the launcher's order: END_OF_RUN among the first group stopped, then the learner, then
    # the recorder
    assert system.END_OF_RUN in system.STOP_GROUPS[0]
    assert system.STOP_GROUPS[1:] == (("em_learner",), ("recorder",))


def test_launch_file_starts_the_launchers_nodes_with_its_parameters(launch_description):
    description, share = launch_description
    nodes = by_kind(description, Node)
    assert [n.kwargs["executable"] for n in nodes] == list(system.NODES)
    for node in nodes:
        executable = node.kwargs["executable"]
        assert node.kwargs["namespace"] == LaunchConfiguration("namespace")
        yaml_file, overrides = node.kwargs["parameters"]
        assert yaml_file == str(share / "imitation_ros/config/imitation.yaml")
        expected = {name: LaunchConfiguration(name) for name in system.arguments_for(executable)}
        expected.update(system.node_parameters(executable, recorder=True, monitor=False))
        if executable == "recorder":
            expected["bag"] = LaunchConfiguration("bag")
        assert overrides == expected, executable
        # the tracker runs where the launcher starts it: unless the observation model is exact
        condition = node.kwargs.get("condition")
        if executable == system.TRACKER:
            assert condition.args == ("observation_model", "exact")
            assert not system.runs(executable, "exact") and system.runs(executable, "pose")
        else:
            assert condition is None and system.runs(executable, "exact")
        # the launcher's parameters for the same node differ only by the monitor it runs
        launched = system.node_parameters(executable, recorder=True, monitor=True)
        assert {k: v for k, v in launched.items() if k != "min_subscribers"} == \
            {k: v for k, v in expected.items()
             if k != "min_subscribers" and not isinstance(v, LaunchConfiguration)}


@pytest.mark.parametrize("policy", ["imitate", "plan"])
def test_the_launchers_observer_policy_reaches_the_learners_parameters(policy):
    """--observer-policy (as the launch file's observer_policy:=) is in the parameter file the
    launcher writes, which the learner reads (the launch file passes it to the learner only)."""
    from imitation_ros.config import RunConfig
    from imitation_ros.ros.launcher import _protocol_config, node_parameters
    args = build_parser(["launch"]).parse_args(["launch", "--observer-policy", policy])
    config = _protocol_config(args)
    assert config.plan.policy == policy
    shared = node_parameters(RunConfig(config), None)["/**"]["ros__parameters"]
    assert shared["observer_policy"] == policy
    assert "observer_policy" in system.arguments_for("em_learner")
    assert "observer_policy" not in system.arguments_for("mentor_sim")
