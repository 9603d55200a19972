"""Every node declares exactly its settings of the table, with the table's default, type, range
(as a ROS descriptor: integer_range / floating_point_range), choices, help and writability
(read-only unless the table makes it writable on that node, saying why or when); and `-p` values
outside a range are refused with the setting's words. Each node is built in a process of its own
(real rclpy, no DDS traffic needed), which prints what it declared."""

import json
import math
import subprocess
import sys

import pytest

from imitation_ros import settings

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


def declared(kind: str, *ros_args: str) -> dict:
    done = subprocess.run([sys.executable, "-c", DUMP, kind, *ros_args], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("kind", settings.NODES)
def test_declared_parameters_are_the_table(kind, tmp_path):
    args = ("-p", f"bag:={tmp_path / 'bag'}") if kind == "recorder" else ()
    got = declared(kind, *args)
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


def test_overrides_inside_the_range_are_taken():
    got = declared("em_learner", "-p", "em_n_iter:=7", "-p", "model:=factored",
                   "-p", "tau_prior:=0.5")
    assert (got["em_n_iter"][0], got["model"][0], got["tau_prior"][0]) == (7, "factored", 0.5)


@pytest.mark.parametrize("namespace", [[], ["-r", "__ns:=/a"], ["-r", "__ns:=/robots/b"]])
def test_command_line_beats_the_shipped_yaml_in_any_namespace(namespace, tmp_path):
    """The documented precedence: the shipped YAML's values reach a node in any namespace (a
    copy with one value changed shows it), and ``-p`` overrides them."""
    from support import REPO
    edited = tmp_path / "imitation.yaml"
    text = (REPO / "config/imitation.yaml").read_text()
    edited.write_text(text.replace("    em_n_iter: 2000\n", "    em_n_iter: 77\n"))
    got = declared("em_learner", "--params-file", str(edited), *namespace,
                   "-p", "model:=factored", "-p", "min_subscribers:=3")
    assert (got["em_n_iter"][0], got["model"][0], got["min_subscribers"][0]) == \
        (77, "factored", 3)
    got = declared("mentor_sim", "--params-file", str(REPO / "config/imitation.yaml"),
                   *namespace, "-p", "t_max:=300")
    assert got["t_max"][0] == 300
