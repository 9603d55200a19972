"""use_sim_time: a live run recorded by `imitation-ros launch`, its streams replayed with /clock
from the bag into an em_learner run with use_sim_time:=true, gives the estimates the live learner
published (recorded in the bag), and the replayed learner stamps them in the bag's time."""

import subprocess
import sys

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from imitation_ros.bags import BagReader
from imitation_ros.ros import contract
from imitation_ros.ros.monitor import spin_until
from support.ros_support import node_command

pytestmark = pytest.mark.ros
T_MAX = 400


def recorded(bag, topic: str, msg_type) -> list:
    return [deserialize_message(m.data, msg_type) for m in BagReader(bag).messages([topic])]


@pytest.fixture(scope="module")
def live_bag(tmp_path_factory):
    """A live sync run's bag, recorded before any subscriber of this test joins the domain (the
    learner waits for the launcher's monitor and the recorder only)."""
    bag = tmp_path_factory.mktemp("sim_time") / "live"
    live = subprocess.run([sys.executable, "-m", "imitation_ros.cli.main", "launch", "--t-max",
                           str(T_MAX), "--seed", "3", "--bag", str(bag)], capture_output=True,
                          text=True, timeout=240, cwd=bag.parent)
    assert live.returncode == 0, live.stdout + live.stderr
    return bag


def test_replay_with_clock_into_a_sim_time_learner_gives_the_live_estimates(live_bag, nodes,
                                                                            monitor):
    bag = live_bag
    live_fits = [status for msg in recorded(bag, "/learner/diagnostics", DiagnosticArray)
                 for status in contract.decode_diagnostics(msg)]
    live_policy = contract.decode_policy(recorded(bag, "/learner/policy", Float64MultiArray)[-1])
    log_times = [m.log_time for m in BagReader(bag).messages()]

    node, executor = monitor
    stamps = []
    watcher = Node("stamps", context=node.context)
    watched = watcher.create_subscription(
        contract.DIAGNOSTICS.msg_type, contract.DIAGNOSTICS.name,
        lambda msg: stamps.append((contract.decode_diagnostics(msg)[0]["T"],
                                   msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)),
        contract.DIAGNOSTICS.qos)
    executor.add_node(watcher)
    nodes.start("em_learner", node_command("em_learner", "--params-file",
                                           str(bag / "params.yaml"), "-p", "use_sim_time:=true",
                                           "-p", "min_subscribers:=2"))
    # every subscriber here matched before the replay: the learner fits as the data comes
    assert spin_until(executor, lambda: watched.get_publisher_count() >= 1 and
                      watcher.count_publishers(contract.POLICY.name) >= 1, 30, nodes.alive)
    nodes.start("replayer", node_command("replayer", "-p", f"bag:={bag}", "-p", "rate:=0.0",
                                         "-p", "clock:=100.0", "-p", "min_subscribers:=1", "-p",
                                         "topics:=[/mentor/state, /observer/experience]"))
    assert spin_until(executor, lambda: node.last_T >= T_MAX, 90,
                      lambda: nodes.procs["em_learner"].poll() is None), nodes.describe()
    assert nodes.procs["replayer"].wait(30) == 0, nodes.describe()

    # (the estimate before any data waits for the first /clock, which comes with the data: its
    # counts differ; every fit is the live one)
    keys = ("fit", "T", "n_mentor", "n_observer", "log_likelihood", "pi_error", "tau_error")
    assert [tuple(s[k] for k in keys) for s in node.fits if s["fit"]] == \
        [tuple(s[k] for k in keys) for s in live_fits if s["fit"]]
    assert len(live_fits) == T_MAX // 200 + 1
    # the last fit's policy travels on its own topic: wait for it
    assert spin_until(executor, lambda: node.policy is not None and
                      np.array_equal(node.policy, live_policy), 10), nodes.describe()
    # the fits are stamped with /clock: the bag's time, not now's (the watcher may have matched
    # the learner after its first statuses, never after the last)
    assert spin_until(executor, lambda: T_MAX in dict(stamps), 10), stamps
    fit_stamps = dict(stamps)
    assert all(log_times[0] <= fit_stamps[T] <= log_times[-1]
                                       for T in fit_stamps if T > 0), (stamps, log_times[0],
                                                                       log_times[-1])
    assert nodes.stop("em_learner") == 0, nodes.describe()
