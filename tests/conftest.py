"""Test-wide safety: DDS never leaves this machine, each run has a domain of its own, and no
process a test started outlives it.

This runs before any test module imports rclpy; every process a test starts inherits it.
"""

import os
import re
import signal
import time

import pytest
from hypothesis import settings

from support.processes import command_line, descendants
from support.ros_support import NodeProcesses
from support.side_by_side import outcomes_of

# property tests draw new examples every run, except in CI (CI set), where a failure must be one
# every rerun sees; "seeds" is for runs under an explicit --hypothesis-seed, CI or not
settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("seeds", derandomize=False, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "default")

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 80))


@pytest.fixture(autouse=True)
def no_process_outlives_its_test():
    """Fail a test that leaves a process running (and end that process, so that it cannot
    publish into the next test's DDS domain)."""
    yield
    deadline = time.monotonic() + 5.0
    left = descendants(os.getpid())
    while left and time.monotonic() < deadline:   # processes already signalled may be exiting
        time.sleep(0.1)
        left = descendants(os.getpid())
    if left:
        commands = [command_line(pid) for pid in left]
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        pytest.fail("the test left processes running: " + "; ".join(commands), pytrace=False)


@pytest.fixture
def nodes(tmp_path):
    procs = NodeProcesses(tmp_path)
    yield procs
    procs.kill_all()


#: Seconds one command run side by side may take (several share the machine meanwhile).
SIDE_BY_SIDE_TIMEOUT = 120.0


@pytest.fixture(scope="module")
def side_by_side_outcomes(request, tmp_path_factory):
    """The commands of every selected test of the module marked ``@side_by_side(prepare)``
    (support/side_by_side.py), run side by side, all done before the first test checks its
    outcome: node id -> Outcome."""
    items = [item for item in request.session.items
             if item.module is request.module and hasattr(item.function, "prepare")]
    return outcomes_of(items, lambda name: tmp_path_factory.mktemp(re.sub(r"\W", "_", name)[:40]),
                       request.getfixturevalue, SIDE_BY_SIDE_TIMEOUT)


@pytest.fixture
def outcome(side_by_side_outcomes, request):
    """This test's Outcome (its directory, its command's completed process)."""
    found = side_by_side_outcomes[request.node.nodeid]
    if isinstance(found, BaseException):
        raise found
    return found


@pytest.fixture
def ros_context():
    """(context, executor) of our own: test-side nodes join it; torn down after the test."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    yield context, executor
    nodes = executor.get_nodes()        # (shutdown forgets them, and a node left alive stays
    executor.shutdown()                 # matched: a later test would count its subscriptions)
    for node in nodes:
        node.destroy_node()
    rclpy.shutdown(context=context)


@pytest.fixture
def monitor(ros_context):
    """A RunMonitor on its own rclpy context, with its executor."""
    from imitation_ros.ros.monitor import RunMonitor

    context, executor = ros_context
    node = RunMonitor(context=context, dynamics=True)
    executor.add_node(node)
    return node, executor
