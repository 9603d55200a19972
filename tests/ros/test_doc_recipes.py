"""The nodes' recipes of README.md and docs/*.md, run as written over real DDS.

A recipe is every command of a shell block that starts one of our nodes (``ros2 run imitation_ros
NODE ...`` or the console script ``NODE ...``); the block's node commands run together, as the
terminals a reader would open, and so do its ``imitation-ros launch`` commands when the block is
a recipe rather than a tour of commands (it has no other ``imitation-ros`` command). Each runs as
``python -m imitation_ros.ros.nodes.NODE``, with two substitutions only: the installed
``config/imitation.yaml`` is the repository's, and ``bags/<run>`` a bag ``imitation-ros launch``
recorded here. The block's ``ros2 lifecycle set|get`` lines are then done in order by this test's
own lifecycle_msgs client (ros2cli cannot be installed here). A recipe works when every learner
publishes an estimate (and, with a mentor_sim in the recipe, a fit; seen by a monitor in its
namespace), every replayer ends its bag by itself, every visualizer sends markers and every
launch ends by itself; then the nodes still running are stopped with SIGINT, the last started
first, and every process must exit 0 without a traceback.
"""

from __future__ import annotations

import re
import shlex
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import rclpy

from imitation_ros import messages
from imitation_ros.ros.monitor import RunMonitor, spin_until
from support import REPO
from support.doc_pages import PAGES, SHELL, blocks, shell_commands
from support.ros_support import node_command

pytestmark = pytest.mark.ros

PACKAGE = "imitation_ros"
INSTALLED_SHARE = f"install/{PACKAGE}/share/{PACKAGE}/"
BAG_PLACEHOLDER = "bags/<run>"
#: Seconds a recipe may take to show it works (the nodes' start-up on a loaded machine included).
WAIT = 120.0
CLI = [sys.executable, "-m", "imitation_ros.cli.main"]


def node_names() -> set[str]:
    """The console scripts that start a node (setup.py's)."""
    text = (REPO / "setup.py").read_text()
    return set(re.findall(r'"(\w+) = imitation_ros\.ros\.nodes\.', text))


NODES = node_names()


@dataclass(frozen=True)
class Command:
    words: tuple[str, ...]
    kind: str               # "node", "launch" (imitation-ros launch) or "lifecycle"
    node: str = ""          # the node it starts (kind "node")

    @property
    def namespace(self) -> str:
        for option, value in zip(self.words, self.words[1:]):
            if option == "-r" and value.startswith("__ns:="):
                return value.partition(":=")[2]
        return "/"

    def argv(self, bag: Path | None) -> list[str]:
        def fill(word: str) -> str:
            word = word.replace(INSTALLED_SHARE, f"{REPO}/")
            return word.replace(BAG_PLACEHOLDER, str(bag)) if bag is not None else word

        words = [fill(word) for word in self.words]
        if self.kind == "launch":
            return CLI + words[1:]
        after = words[words.index(self.node) + 1:]
        return node_command(self.node, *after[1:]) if after else node_command(self.node)[:-1]


def command_of(words: list[str]) -> Command | None:
    if words[:3] == ["ros2", "run", PACKAGE] and words[3] in NODES:
        return Command(tuple(words), "node", words[3])
    if words[0] in NODES:
        return Command(tuple(words), "node", words[0])
    if words[:2] == ["imitation-ros", "launch"]:
        return Command(tuple(words), "launch")
    if words[:2] == ["ros2", "lifecycle"]:
        return Command(tuple(words), "lifecycle")
    return None


def _recipes():
    out = []
    for page in PAGES:
        for block in blocks(page):
            if block.language not in SHELL:
                continue
            commands = shell_commands(block)
            found = [command_of(words) for words in commands]
            started = [c for c in found if c is not None and c.kind == "node"]
            if not started:
                continue
            tour = any(words[0] == "imitation-ros" and c is None
                       for words, c in zip(commands, found))
            # each node command of a tour is a recipe of its own
            groups = [[c] for c in started] if tour else [[c for c in found if c is not None]]
            for group in groups:
                out.append(pytest.param(tuple(group), id=f"{page.name}:{block.line} " + " | ".join(
                    c.node or c.kind for c in group)))
    return out


RECIPES = _recipes()


@pytest.fixture(scope="module")
def recorded_bag(tmp_path_factory) -> Path:
    """A short sync run recorded by ``imitation-ros launch`` (what bags/<run> stands for)."""
    bag = tmp_path_factory.mktemp("recipes") / "run"
    done = subprocess.run(CLI + ["launch", "--t-max", "600", "--bag", str(bag)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return bag


def test_there_are_recipes():
    pages = {param.id.split(":")[0] for param in RECIPES}
    assert {"ros.md", "bags.md", "README.md"} <= pages
    assert any(c.kind == "lifecycle" for param in RECIPES for c in param.values[0])


def lifecycle(executor, node, command: Command, alive) -> None:
    """What ``ros2 lifecycle set NODE TRANSITION`` or ``get NODE`` does, by our own client."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    verb, target = command.words[2], command.words[3]
    if verb == "set":
        request = ChangeState.Request(transition=Transition(label=command.words[4]))
        response = call(executor, node, ChangeState, f"{target}/change_state", request, alive)
        assert response.success, shlex.join(command.words)
    else:
        assert verb == "get", shlex.join(command.words)
        call(executor, node, GetState, f"{target}/get_state", GetState.Request(), alive)


def call(executor, node, srv_type, name: str, request, alive):
    client = node.create_client(srv_type, name)
    assert spin_until(executor, client.service_is_ready, WAIT, alive), f"no service {name}"
    future = client.call_async(request)
    assert spin_until(executor, future.done, WAIT, alive), f"{name}: no response"
    node.destroy_client(client)
    return future.result()


@pytest.mark.parametrize("recipe", RECIPES)
def test_recipe_runs_as_written(recipe, nodes, ros_context, request, tmp_path):
    context, executor = ros_context
    bag = request.getfixturevalue("recorded_bag") if any(
        BAG_PLACEHOLDER in word for command in recipe for word in command.words) else None
    monitors, markers = {}, {}
    for command in recipe:
        namespace = command.namespace
        if command.node.startswith("em_learner") and namespace not in monitors:
            monitors[namespace] = RunMonitor(f"recipe_monitor_{len(monitors)}",
                                             namespace=namespace, context=context)
            executor.add_node(monitors[namespace])
        if command.node == "visualizer" and namespace not in markers:
            markers[namespace] = _marker_counter(context, namespace)
            executor.add_node(markers[namespace].node)
    client = next(iter(monitors.values()), None)
    ours = {m.get_name() for m in monitors.values()} | {c.node.get_name()
                                                         for c in markers.values()}
    graph = client
    if graph is None:
        graph = rclpy.create_node("recipe_graph", context=context)
        request.addfinalizer(graph.destroy_node)
    ours.add(graph.get_name())
    started_nodes = sum(1 for c in recipe if c.kind == "node")
    names, ends_alone = [], set()
    for index, command in enumerate(c for c in recipe if c.kind != "lifecycle"):
        name = f"{index}_{command.node or command.kind}"
        names.append(name)
        if command.kind == "launch" or command.node == "replayer":
            ends_alone.add(name)
        nodes.start(name, command.argv(bag), cwd=tmp_path)

    def alive() -> bool:
        return all(p.poll() is None or (name in ends_alone and p.returncode == 0)
                   for name, p in nodes.procs.items())

    for command in recipe:
        if command.kind == "lifecycle":
            lifecycle(executor, client, command, alive)
    fits_needed = 1 if any(c.node == "mentor_sim" for c in recipe) else 0

    def joined() -> bool:
        """Every node the recipe started is in the graph: it runs rclpy and takes SIGINT as a
        stop (still importing, it would die of it)."""
        others = [n for n, _ in graph.get_node_names_and_namespaces() if n not in ours]
        return len(others) >= started_nodes

    def done() -> bool:
        return joined() and \
            all(m.policy is not None and (not fits_needed or m.fits and m.fits[-1]["fit"] >= 1)
                for m in monitors.values()) and \
            all(counter.count for counter in markers.values()) and \
            all(nodes.procs[name].poll() is not None for name in ends_alone)

    assert spin_until(executor, done, WAIT, alive), \
        f"{shlex.join(recipe[0].words)} ...:\n{nodes.describe()}"
    codes = {name: nodes.stop(name, signal.SIGINT) for name in reversed(names)}
    assert set(codes.values()) == {0}, nodes.describe()
    assert not any("Traceback" in nodes.stderr(name) for name in names), nodes.describe()


@dataclass
class _Counter:
    node: object
    count: int = 0


def _marker_counter(context, namespace: str) -> _Counter:
    """A node counting the visualizer's marker arrays in ``namespace``."""
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import MarkerArray

    counter = _Counter(Node(f"recipe_markers_{abs(hash(namespace))}", namespace=namespace,
                            context=context))

    def count(msg) -> None:
        counter.count += 1

    counter.node.create_subscription(
        MarkerArray, messages.POLICY_MARKERS, count,
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    return counter
