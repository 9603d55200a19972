"""`imitation-ros launch` against a hostile user, over real DDS on localhost.

- Whatever anyone publishes on the learner's topics (policies that break the contract, statuses
  that are not the learner's, lack values, are out of range or replay old ones) neither crashes,
  stalls nor changes the run: the launcher leaves it out, counts it in the summary, and the run's
  results are those of a clean run.
- SIGINT (to the launcher, or to its whole process group as a terminal's Ctrl-C), SIGTERM and
  SIGHUP while the run is under way: every node stops, clean exits are reported clean, the exit
  code is 128 + the signal's number, no process is left behind and the bag is closed.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.duration import Duration

from imitation_ros.bags import BagReader
from imitation_ros.config import RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.ros import contract
from imitation_ros.ros.launcher import LEARNER, RUN_FILE, STATUS_NUMBERS, status_check
from imitation_ros.ros.monitor import MONITOR_NODE, RunMonitor, spin_until
from support.processes import descendants
from support.reliability_support import MDP

pytestmark = pytest.mark.ros
LAUNCH = [sys.executable, "-m", "imitation_ros.cli.main", "launch"]
WAIT = 120.0
#: A status with every value the launcher reads (numbers as plausible as any).
PLAUSIBLE = {"name": LEARNER, **{key: 0.0 for key in STATUS_NUMBERS}, "fit": 1, "T": 200}


def test_the_launcher_keeps_only_the_learners_statuses_in_order():
    accept = status_check(t_max=400)
    assert accept(PLAUSIBLE, None) is None
    assert accept({**PLAUSIBLE, "name": "/impostor"}, None) == f"not from {LEARNER}"
    assert accept({**PLAUSIBLE, "pi_error": "low"}, None) == "pi_error missing or not a number"
    assert accept({k: v for k, v in PLAUSIBLE.items() if k != "reward"}, None) == \
        "reward missing or not a number"
    assert accept({**PLAUSIBLE, "T": 401}, None) == "T beyond t_max"
    assert accept(PLAUSIBLE, PLAUSIBLE) == "not after the last status"
    assert accept({**PLAUSIBLE, "T": 0, "fit": 0}, PLAUSIBLE) == "not after the last status"
    # a forged fit number holds back none of the learner's later statuses
    assert accept({**PLAUSIBLE, "T": 400, "fit": 2}, {**PLAUSIBLE, "fit": 10 ** 6}) is None


def _start(tmp_path: Path, *args: str) -> subprocess.Popen:
    """The launcher in a session (a process group) of its own, its output in files."""
    with open(tmp_path / "launch.out", "w") as out, open(tmp_path / "launch.err", "w") as err:
        return subprocess.Popen([*LAUNCH, *args], stdout=out, stderr=err,
                                stdin=subprocess.DEVNULL, cwd=tmp_path, start_new_session=True)


def _output(tmp_path: Path) -> str:
    return (tmp_path / "launch.out").read_text() + (tmp_path / "launch.err").read_text()[-3000:]


def _start_time(pid: int) -> str | None:
    """When process ``pid`` started (None if it is gone or a zombie): tells it from a later
    process given the same pid."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] == "Z" else fields[19]


def _end(proc: subprocess.Popen, nodes: dict[int, str | None]) -> list[int]:
    """Kill the launcher's group if the launcher still runs, and any node of ``nodes``
    (pid -> start time) still alive; the pids of those nodes."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(WAIT)
    left = [pid for pid, started in nodes.items() if started and _start_time(pid) == started]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


def _bad_policies() -> list:
    """A policy with a NaN, one of the wrong shape, one with values missing."""
    uniform = np.full((MDP.n_states, MDP.n_actions), 1 / MDP.n_actions)
    nan = uniform.copy()
    nan[3, 1] = np.nan
    short = contract.encode_policy(uniform)
    short.data = short.data[:-1]
    return [contract.encode_policy(nan), contract.encode_policy(uniform[:10]), short]


def test_forged_and_broken_learner_messages_change_nothing(tmp_path, ros_context):
    import rclpy

    context, executor = ros_context
    forger = rclpy.create_node("forger", context=context)
    executor.add_node(forger)
    policies = forger.create_publisher(contract.POLICY.msg_type, contract.POLICY.name,
                                       contract.POLICY.qos)
    statuses = forger.create_publisher(contract.DIAGNOSTICS.msg_type, contract.DIAGNOSTICS.name,
                                       contract.DIAGNOSTICS.qos)
    forged = contract.encode_diagnostics(LEARNER, "no values", {})
    for name, values in (("/impostor", PLAUSIBLE), (LEARNER, {**PLAUSIBLE, "fit": "x"}),
                         (LEARNER, {**PLAUSIBLE, "tau_error": "none"}),
                         (LEARNER, {**PLAUSIBLE, "T": 10 ** 9}),
                         (LEARNER, {**PLAUSIBLE, "T": -5})):
        forged.status += contract.encode_diagnostics(name, "forged", values).status
    bag = tmp_path / "bag"
    proc = _start(tmp_path, "--t-max", "400", "--model", "factored", "--seed", "2",
                  "--bag", str(bag))
    try:
        # the launcher's monitor subscribes before the nodes start: this comes while they start.
        # Any subscriber would do for a count (the recorder subscribes too): wait until the
        # monitor's own subscriptions are in the graph and every subscriber there is matched
        def reaches_the_monitor(publisher, topic):
            readers = forger.get_subscriptions_info_by_topic("/" + topic.name)
            return any(r.node_name == MONITOR_NODE for r in readers) and \
                publisher.get_subscription_count() >= len(readers)

        assert spin_until(executor, lambda: reaches_the_monitor(statuses, contract.DIAGNOSTICS)
                          and reaches_the_monitor(policies, contract.POLICY), WAIT,
                          lambda: proc.poll() is None), _output(tmp_path)
        statuses.publish(forged)
        for policy in _bad_policies():
            policies.publish(policy)
        assert statuses.wait_for_all_acked(Duration(seconds=30))
        code = proc.wait(WAIT)
    finally:
        _end(proc, {})
    stdout = (tmp_path / "launch.out").read_text()
    assert code == 0, _output(tmp_path)
    assert "Traceback" not in _output(tmp_path)
    assert "ignored by the monitor: learner/diagnostics 6 (T beyond t_max 1, T is not a count " \
           "1, fit is not a count 1, no fit 1, not from /em_learner 1, tau_error missing or not " \
           "a number 1)" in stdout
    assert ", learner/policy " in stdout        # (a reader keeps one policy: 1 to 3 of them)
    # the run is the clean run: the batch protocol's, same seed, same model
    run = RunConfig.from_json((bag / RUN_FILE).read_text())
    final = ImitationRun(run.protocol, "factored").run_all()[-1]
    assert f"final (T=400, 2 fits): pi error {final.pi_error:.3f}" in stdout
    assert f"tau error {final.tau_error:.3f}" in stdout
    assert BagReader(bag).topics["/mentor/state"].message_count == 401


@pytest.mark.parametrize("sig,target,t_max", [(signal.SIGINT, "launcher", 20000),
                                              (signal.SIGTERM, "launcher", 20000),
                                              (signal.SIGHUP, "launcher", 20000),
                                              (signal.SIGINT, "group", 20000),
                                              (signal.SIGINT, "launcher", 0)],
                         ids=["SIGINT", "SIGTERM", "SIGHUP", "SIGINT-to-the-group",
                              "SIGINT-no-limit"])
def test_a_signal_stops_every_node_and_closes_the_bag(tmp_path, ros_context, sig, target,
                                                      t_max):
    context, executor = ros_context
    monitor = RunMonitor("signal_test_monitor", context=context)
    executor.add_node(monitor)
    bag = tmp_path / "bag"
    proc = _start(tmp_path, "--mode", "free", "--rate", "100", "--t-max", str(t_max),
                  "--bag", str(bag))
    nodes: dict[int, str | None] = {}
    try:
        # under way: both simulators stream, and each of them waits for the learner and the
        # recorder to listen first
        assert spin_until(executor, lambda: any(fit.get("n_mentor", 0) > 0 and
                                                fit.get("n_observer", 0) > 0
                                                for fit in monitor.fits),
                          WAIT, lambda: proc.poll() is None), _output(tmp_path)
        nodes = {pid: _start_time(pid) for pid in descendants(proc.pid)}
        assert len(nodes) == 4, nodes
        if target == "group":
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        code = proc.wait(WAIT)
    finally:
        left = _end(proc, nodes)
    assert not left, f"nodes left running: {left}"
    assert code == 128 + sig, _output(tmp_path)
    stdout = (tmp_path / "launch.out").read_text()
    # (the launcher's own monitor may not have taken the first fit yet when the signal comes:
    # then it says "before the learner's first estimate" instead of "at T=...")
    assert f"interrupted by {sig.name} " in stdout, _output(tmp_path)
    if t_max == 0 and "interrupted by SIGINT at T=" in stdout:
        assert " of no limit; " in stdout, _output(tmp_path)
    assert "; every node stopped cleanly" in stdout, _output(tmp_path)
    assert "Traceback" not in _output(tmp_path)
    assert (bag / "metadata.yaml").is_file() and (bag / RUN_FILE).is_file()
    assert BagReader(bag).topics["/mentor/state"].message_count > 0


def test_a_ctrl_c_while_the_nodes_start_stops_them_cleanly(tmp_path):
    """SIGINT the moment the four nodes are spawned, while they still import: the launcher
    signals each only once it has joined the ROS graph, so none dies mid-import."""
    proc = _start(tmp_path, "--mode", "free", "--t-max", "0", "--bag", str(tmp_path / "bag"))
    nodes: dict[int, str | None] = {}
    try:
        deadline = time.monotonic() + WAIT
        while len(nodes) < 4 and time.monotonic() < deadline and proc.poll() is None:
            nodes = {pid: _start_time(pid) for pid in descendants(proc.pid)}
            time.sleep(0.01)
        assert len(nodes) == 4, _output(tmp_path)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(WAIT)
    finally:
        left = _end(proc, nodes)
    assert not left, f"nodes left running: {left}"
    assert code == 130, _output(tmp_path)
    assert "; every node stopped cleanly" in _output(tmp_path), _output(tmp_path)
    assert "Traceback" not in _output(tmp_path)
