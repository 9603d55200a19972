"""Every node declares exactly its settings of the table, with the table's default, type, range
(as a ROS descriptor: integer_range / floating_point_range), choices, help and writability
(read-only unless the table makes it writable on that node, saying why or when); and `-p` values
outside a range are refused with the setting's words. Each node is built in a process of its own
(real rclpy, no DDS traffic needed), which prints what it declared; the module's processes run
side by side (support/side_by_side.py)."""

import json
import math
import subprocess
import sys

import pytest

from imitation_ros import settings
from support import REPO
from support.side_by_side import side_by_side

pytestmark = pytest.mark.ros

#: Builds one node (or, for the replayer, which needs a bag, declares its settings on a plain
#: node) and prints {name: [value, descriptor fields]}.
DUMP = """
import json, sys
import rclpy
from rclpy.node import Node
from imitation_ros.ros import runtime
kind, args = sys.argv[1], sys.argv[2:]
rclpy.init(args=["--ros-args", *args])
if kind == "replayer":
    node = Node("replayer")
    runtime.declare(node, "replayer")
else:
    module = __import__(f"imitation_ros.ros.nodes.{kind}", fromlist=["main"])
    classes = {"mentor_sim": "MentorSim", "observer_agent": "ObserverAgent",
               "em_learner": "EMLearner", "recorder": "Recorder", "visualizer": "Visualizer",
               "mentor_tracker": "MentorTracker"}
    node = getattr(module, classes[kind])()
names = sorted(n for n in node._parameters
               if n not in ("use_sim_time", "start_type_description_service"))
out = {}
for name, d in zip(names, node.describe_parameters(names)):
    out[name] = [node.get_parameter(name).value, d.description, d.read_only,
                 d.additional_constraints,
                 [[r.from_value, r.to_value, r.step] for r in d.integer_range],
                 [[r.from_value, r.to_value, r.step] for r in d.floating_point_range]]
print(json.dumps(out))
if hasattr(node, "writer"):
    node.writer.close()
node.destroy_node()
rclpy.shutdown()
"""


def dump(kind: str, *ros_args: str) -> list[str]:
    """The command printing what node ``kind`` declares, given ``ros_args``."""
    return [sys.executable, "-c", DUMP, kind, *ros_args]


def declared(done: subprocess.CompletedProcess) -> dict:
    """What a :func:`dump` printed."""
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def node_of_kind(case, kind):
    return dump(kind, *(("-p", f"bag:={case.directory / 'bag'}") if kind == "recorder" else ()))


@side_by_side(node_of_kind)
@pytest.mark.parametrize("kind", settings.NODES)
def test_declared_parameters_are_the_table(outcome, kind):
    got = declared(outcome.proc)
    table = {s.name: s for s in settings.for_node(kind)}
    assert set(got) == set(table)
    for name, (value, help_text, read_only, constraint, int_range, float_range) in got.items():
        setting = table[name]
        if not (kind == "recorder" and name == "bag"):
            assert value == setting.ros_default and type(value) is setting.type, name
        assert help_text == setting.description(kind), name
        assert read_only == (not setting.writable_on(kind)), name
        assert constraint == setting.constraint(), name
        if setting.low is not None and setting.type is int:
            assert int_range == [[setting.low, setting.high, 1]] and not float_range, name
        elif setting.low is not None:
            high = setting.high if math.isfinite(setting.high) else sys.float_info.max
            assert float_range == [[setting.low, high, 0.0]] and not int_range, name
        else:
            assert not int_range and not float_range, name


def learner_with_overrides(case):
    return dump("em_learner", "-p", "em_n_iter:=7", "-p", "model:=factored",
                "-p", "tau_prior:=0.5")


@side_by_side(learner_with_overrides)
def test_overrides_inside_the_range_are_taken(outcome):
    got = declared(outcome.proc)
    assert (got["em_n_iter"][0], got["model"][0], got["tau_prior"][0]) == (7, "factored", 0.5)


def nodes_on_the_yaml_and_the_command_line(case, namespace):
    """A learner on a copy of the shipped YAML with one value changed, a mentor on the shipped
    one, both with ``-p`` overrides, in ``namespace``."""
    edited = case.directory / "imitation.yaml"
    text = (REPO / "config/imitation.yaml").read_text()
    edited.write_text(text.replace("    em_n_iter: 2000\n", "    em_n_iter: 77\n"))
    return {"em_learner": dump("em_learner", "--params-file", str(edited), *namespace,
                               "-p", "model:=factored", "-p", "min_subscribers:=3"),
            "mentor_sim": dump("mentor_sim", "--params-file",
                               str(REPO / "config/imitation.yaml"), *namespace,
                               "-p", "t_max:=300")}


@side_by_side(nodes_on_the_yaml_and_the_command_line)
@pytest.mark.parametrize("namespace", [[], ["-r", "__ns:=/a"], ["-r", "__ns:=/robots/b"]])
def test_command_line_beats_the_shipped_yaml_in_any_namespace(outcome, namespace):
    """The documented precedence: the shipped YAML's values reach a node in any namespace (a
    copy with one value changed shows it), and ``-p`` overrides them."""
    got = declared(outcome.procs["em_learner"])
    assert (got["em_n_iter"][0], got["model"][0], got["min_subscribers"][0]) == \
        (77, "factored", 3)
    got = declared(outcome.procs["mentor_sim"])
    assert got["t_max"][0] == 300
