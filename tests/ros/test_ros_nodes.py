"""The nodes over real DDS: free mode learns, namespaces and remapping keep several observers
apart, parameter files and errors, clean shutdown on SIGINT and SIGTERM."""

import signal

import pytest

from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.ros import contract
from imitation_ros.ros.monitor import RunMonitor, spin_until
from support import REPO
from support.ros_support import node_command, params_file
from support.side_by_side import side_by_side

pytestmark = pytest.mark.ros


def free_params(t_max=2000, rate=500.0, **changes) -> dict:
    run = RunConfig(ProtocolConfig(t_max=t_max, seed=1), model="factored", mode="free",
                    rate=rate)
    return {**run.parameters(), **changes}


def test_free_mode_learns_and_stops_on_sigterm(nodes, monitor, tmp_path):
    node, executor = monitor
    params = params_file(tmp_path / "params.yaml", free_params(min_subscribers=1))
    for exe in ("em_learner", "mentor_sim", "observer_agent"):
        nodes.start(exe, node_command(exe, "--params-file", str(params)))
    assert spin_until(executor, lambda: node.last_T >= 2000, timeout=60, alive=nodes.alive), \
        nodes.describe()
    first, last = node.fits[0], node.fits[-1]
    assert first["T"] == 0 and last["n_mentor"] >= 1900 and last["n_observer"] > 0
    assert last["pi_error"] < first["pi_error"] - 0.2
    assert last["tau_error"] < first["tau_error"] / 2
    assert last["rejected"] == 0
    codes = nodes.stop_all(signal.SIGTERM)
    assert set(codes.values()) == {0}, nodes.describe()
    assert all("Traceback" not in nodes.stderr(name) for name in codes)


def test_two_observers_side_by_side(nodes, tmp_path):
    """One mentor; in namespaces a and b an observer and a learner each, the learners remapped
    to the mentor's global topic."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    params = params_file(tmp_path / "params.yaml", free_params(t_max=1000, min_subscribers=1))
    # each observer waits for two subscribers of its stream, its learner and the test (below):
    # it runs its 1000 steps in seconds, which could be over before the test's subscription
    # matched
    for ns, seed in (("a", 5), ("b", 6)):
        for exe, extra in (("em_learner", ()), ("observer_agent", ("-p", "min_subscribers:=2"))):
            nodes.start(f"{ns}_{exe}", node_command(
                exe, "--params-file", str(params), "-p", f"seed:={seed}", *extra,
                "-r", f"__ns:=/{ns}", "-r", "mentor/state:=/mentor/state"))
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    monitors = {}
    try:
        monitors = {ns: RunMonitor(namespace=ns, context=context) for ns in "ab"}
        for m in monitors.values():
            executor.add_node(m)
        # the mentor runs its 1000 free steps in seconds: it starts once both observers step,
        # or a slow observer's learner would fit on the mentor alone
        stepping = set()
        topic = contract.OBSERVER_EXPERIENCE
        for ns in "ab":
            monitors[ns].create_subscription(topic.msg_type, f"/{ns}/{topic.name}",
                                             lambda _, ns=ns: stepping.add(ns), topic.qos)
        assert spin_until(executor, lambda: stepping == {"a", "b"}, timeout=60,
                          alive=nodes.alive), nodes.describe()
        nodes.start("mentor", node_command("mentor_sim", "--params-file", str(params),
                                           "-p", "min_subscribers:=2", "-p",
                                           "wait_for_learner:=false"))
        done = spin_until(executor, lambda: all(m.last_T >= 1000 for m in monitors.values()),
                          timeout=60, alive=nodes.alive)
        assert done, nodes.describe()
        a, b = (monitors[ns].fits[-1] for ns in "ab")
        # both learned from the one mentor stream, each from its own observer
        assert a["n_mentor"] == b["n_mentor"] and a["n_mentor"] >= 900
        assert a["n_observer"] > 0 and b["n_observer"] > 0
        assert a["log_likelihood"] != b["log_likelihood"]
        assert monitors["a"].fits[-1]["name"] == "/a/em_learner"
    finally:
        executor.shutdown()
        for m in monitors.values():
            m.destroy_node()
        rclpy.shutdown(context=context)
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()


def node_with(case, node, args, message):
    return node_command(node, *args)


@side_by_side(node_with)      # (the nodes that exit at once run side by side)
@pytest.mark.parametrize("node,args,message", [
    ("mentor_sim", ["-p", "mode:=bogus"], "parameter 'mode' must be one of sync, free"),
    ("mentor_sim", ["-p", "slip:=high"], "parameter 'slip'"),
    ("mentor_sim", ["-p", "map_file:=/nonexistent.map"], "cannot read the map file"),
    # a window without a sensor has no frames to smooth
    ("em_learner", ["-p", "observation_window:=100"],
     "a window (observation_window) needs a sensor"),
    ("em_learner", ["-p", "observation_model:=cell", "-p", "observation_window:=-1"],
     "parameter 'observation_window'"),
])
def test_bad_settings_exit_2_with_one_line(outcome, node, args, message):
    proc = outcome.proc
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def learner_with_a_bad_factoring_file(case):
    bad = case.directory / "factoring.json"
    bad.write_text('{"location_of_state": [0, 1]}')
    return node_command("em_learner", "-p", "model:=factored", "-p", f"factoring_file:={bad}")


@side_by_side(learner_with_a_bad_factoring_file)
def test_learner_rejects_a_bad_factoring_file(outcome):
    proc = outcome.proc
    assert proc.returncode == 2 and "factoring_file" in proc.stderr, proc.stderr


def test_node_sections_of_several_params_files(nodes, monitor, tmp_path):
    """The shipped config, then a file whose per-node sections override it."""
    node, executor = monitor
    override = tmp_path / "override.yaml"
    override.write_text("/**:\n  ros__parameters: {mode: free, rate: 1000.0}\n"
                        "em_learner:\n  ros__parameters: {refit_every: 100}\n"
                        "/mentor_sim:\n  ros__parameters: {t_max: 300}\n"
                        "observer_agent:\n  ros__parameters: {t_max: 300}\n")
    for exe in ("em_learner", "mentor_sim", "observer_agent"):
        nodes.start(exe, node_command(exe, "--params-file", str(REPO / "config/imitation.yaml"),
                                      "--params-file", str(override),
                                      "-p", "min_subscribers:=1"))   # (the monitor)
    assert spin_until(executor, lambda: node.last_T >= 300, timeout=60, alive=nodes.alive), \
        nodes.describe()
    assert [f["T"] for f in node.fits] == [0, 100, 200, 300]
    assert node.fits[-1]["n_mentor"] == 300
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()
