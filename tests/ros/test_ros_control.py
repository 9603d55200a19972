"""Run-time control over real DDS, driven by our own rclpy clients as `ros2 param`, `ros2 service`
and `ros2 lifecycle` would: writable parameters (rcl_interfaces SetParameters and
DescribeParameters), the learner's std_srvs/Trigger services, and the managed em_learner
(lifecycle_msgs ChangeState and GetState)."""

from __future__ import annotations

import re
import signal
import time

import pytest
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, SetParameters
from std_srvs.srv import Trigger

from imitation_ros import settings
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.ros.monitor import spin_until
from support.ros_support import node_command, params_file

pytestmark = pytest.mark.ros

WAIT = 60.0


def free_params(t_max: int, rate: float, **changes) -> dict:
    """A free-mode factored run's parameters (the learner evaluates unless told otherwise)."""
    run = RunConfig(ProtocolConfig(t_max=t_max, seed=1), model="factored", mode="free",
                    rate=rate)
    return {**run.parameters(), **changes}


def call(executor, node, srv_type, name: str, request=None, alive=lambda: True):
    """Call service ``name`` and return its response (fails the test if there is none)."""
    client = node.create_client(srv_type, name)
    assert spin_until(executor, client.service_is_ready, WAIT, alive), f"no service {name}"
    future = client.call_async(request if request is not None else srv_type.Request())
    assert spin_until(executor, future.done, WAIT, alive), f"{name}: no response"
    node.destroy_client(client)
    return future.result()


def value(python_value) -> ParameterValue:
    if isinstance(python_value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=python_value)
    if isinstance(python_value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=python_value)
    if isinstance(python_value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=python_value)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=python_value)


def set_parameter(executor, node, target: str, name: str, python_value, alive=lambda: True):
    """(successful, reason) of setting one parameter of node ``target`` (e.g. /em_learner)."""
    request = SetParameters.Request(parameters=[Parameter(name=name, value=value(python_value))])
    result = call(executor, node, SetParameters, f"{target}/set_parameters", request,
                  alive).results[0]
    return result.successful, result.reason


def test_writable_parameters_take_effect_and_the_rest_say_why_not(nodes, monitor, tmp_path):
    """Free mode: the learner's writable settings change through SetParameters before the
    simulators start; the first phase keeps its length (200), the next ones have the new one
    (100); evaluation, the learner's epsilon and dynamics_every apply from the first fit. Read-only
    and out-of-range values are refused with a reason, and DescribeParameters says which are
    which, as the table does."""
    node, executor = monitor
    checkpoint = tmp_path / "learner.npz"
    params = params_file(tmp_path / "params.yaml", free_params(t_max=1000, rate=1000.0,
                                                               evaluate=False))
    nodes.start("em_learner", node_command("em_learner", "--params-file", str(params),
                                           "-p", f"checkpoint_path:={checkpoint}",
                                           "-p", "checkpoint_every:=0"))
    alive = nodes.alive
    for name, new in (("refit_every", 100), ("evaluate", True), ("epsilon_start", 0.5),
                      ("epsilon_end", 0.5), ("dynamics_every", 1)):
        assert set_parameter(executor, node, "/em_learner", name, new, alive) == (True, ""), name
    ok, reason = set_parameter(executor, node, "/em_learner", "model", "factored", alive)
    assert not ok and "read-only" in reason
    ok, reason = set_parameter(executor, node, "/em_learner", "dynamics_every", -1, alive)
    assert not ok and reason
    ok, reason = set_parameter(executor, node, "/em_learner", "refit_every", 1.5, alive)
    assert not ok and reason
    described = call(executor, node, DescribeParameters, "/em_learner/describe_parameters",
                     DescribeParameters.Request(names=["refit_every", "model", "evaluate"]),
                     alive).descriptors
    for descriptor in described:
        setting = settings.get(descriptor.name, "em_learner")
        assert descriptor.read_only == (descriptor.name == "model")
        assert descriptor.description == setting.description("em_learner")
    assert "read-only: the learner's counts" in described[1].description

    # the first estimate is out before any data (latched; the change made no fit)
    assert spin_until(executor, lambda: node.policy is not None, WAIT, alive), nodes.describe()
    for exe in ("mentor_sim", "observer_agent"):
        nodes.start(exe, node_command(exe, "--params-file", str(params)))
    assert spin_until(executor, lambda: node.last_T >= 1000, WAIT, nodes.alive), nodes.describe()
    fitted = [status for status in node.fits if status["fit"] > 0]
    assert [status["T"] for status in fitted[:3]] == [200, 300, 400]
    assert all(status["epsilon"] == 0.5 and "pi_error" in status for status in fitted)
    assert node.dynamics is not None

    # the services: a refit now, tau on request, the checkpoint now
    before = len(node.fits)
    response = call(executor, node, Trigger, "/learner/refit", alive=alive)
    assert response.success and response.message.startswith(f"fit {fitted[-1]['fit'] + 1} ")
    assert spin_until(executor, lambda: len(node.fits) > before, WAIT, alive)
    assert node.fits[-1]["fit"] == fitted[-1]["fit"] + 1
    node.dynamics = None
    response = call(executor, node, Trigger, "/learner/publish_dynamics", alive=alive)
    assert response.success and "/learner/dynamics" in response.message
    assert spin_until(executor, lambda: node.dynamics is not None, WAIT, alive)
    assert not checkpoint.exists()
    response = call(executor, node, Trigger, "/learner/save_checkpoint", alive=alive)
    assert response.success and checkpoint.exists(), response.message

    # the simulators: rate is writable in free mode, refit_every is not writable there
    assert set_parameter(executor, node, "/mentor_sim", "rate", 50.0, alive) == (True, "")
    ok, reason = set_parameter(executor, node, "/mentor_sim", "refit_every", 50, alive)
    assert not ok and "read-only" in reason
    assert set_parameter(executor, node, "/observer_agent", "epsilon_half_life", 10.0,
                         alive) == (True, "")
    codes = nodes.stop_all(signal.SIGINT)
    assert set(codes.values()) == {0}, nodes.describe()


def test_sync_mode_refuses_what_would_break_the_lockstep(nodes, ros_context, tmp_path):
    """Sync mode: refit_every on the learner, rate on a simulator and a refit on request would
    each break the lockstep: refused, with the reason; a checkpoint without a path is refused."""
    context, executor = ros_context
    from rclpy.node import Node
    node = Node("control_client", context=context)
    executor.add_node(node)
    nodes.start("em_learner", node_command("em_learner"))
    nodes.start("mentor_sim", node_command("mentor_sim", "-p", "min_subscribers:=0"))
    alive = nodes.alive
    ok, reason = set_parameter(executor, node, "/em_learner", "refit_every", 100, alive)
    assert not ok and "sync mode" in reason
    ok, reason = set_parameter(executor, node, "/mentor_sim", "rate", 100.0, alive)
    assert not ok and "sync mode" in reason
    response = call(executor, node, Trigger, "/learner/refit", alive=alive)
    assert not response.success and "sync mode" in response.message
    response = call(executor, node, Trigger, "/learner/save_checkpoint", alive=alive)
    assert not response.success and "checkpoint_path" in response.message
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()


def lifecycle_state(executor, node, alive) -> int:
    return call(executor, node, GetState, "/em_learner/get_state", alive=alive).current_state.id


def transition(executor, node, transition_id: int, alive) -> bool:
    request = ChangeState.Request(transition=Transition(id=transition_id))
    return call(executor, node, ChangeState, "/em_learner/change_state", request, alive).success


def test_managed_learner_goes_through_its_lifecycle(nodes, monitor, tmp_path):
    """configure builds it (nothing published), activate starts learning (the simulators wait
    for its first estimate), deactivate pauses with the counts kept, cleanup drops them (a new
    configure starts from none), shutdown publishes the final tau and the process exits 0."""
    node, executor = monitor
    params = params_file(tmp_path / "params.yaml", free_params(t_max=0, rate=400.0,
                                                               refit_every=100))
    nodes.start("em_learner", node_command("em_learner_managed", "--params-file", str(params)))
    alive = nodes.alive
    assert lifecycle_state(executor, node, alive) == State.PRIMARY_STATE_UNCONFIGURED
    for exe in ("mentor_sim", "observer_agent"):
        nodes.start(exe, node_command(exe, "--params-file", str(params)))
    assert transition(executor, node, Transition.TRANSITION_CONFIGURE, alive)
    assert lifecycle_state(executor, node, alive) == State.PRIMARY_STATE_INACTIVE
    response = call(executor, node, Trigger, "/learner/refit", alive=alive)
    assert not response.success and "inactive" in response.message
    assert not node.fits

    assert transition(executor, node, Transition.TRANSITION_ACTIVATE, alive)
    assert lifecycle_state(executor, node, alive) == State.PRIMARY_STATE_ACTIVE
    assert spin_until(executor, lambda: node.last_T >= 300, WAIT, alive), nodes.describe()
    assert transition(executor, node, Transition.TRANSITION_DEACTIVATE, alive)
    response = call(executor, node, Trigger, "/learner/publish_dynamics", alive=alive)
    assert response.success, response.message
    paused_at = int(re.search(r"fit (\d+),", response.message).group(1))
    # (the status of the last fit before the pause may still be on its way)
    assert spin_until(executor, lambda: node.fits[-1]["fit"] == paused_at, WAIT, alive)
    learnt = node.fits[-1]

    assert transition(executor, node, Transition.TRANSITION_ACTIVATE, alive)
    assert spin_until(executor, lambda: node.fits[-1]["fit"] >= learnt["fit"] + 2, WAIT, alive)
    assert node.fits[-1]["n_mentor"] > learnt["n_mentor"]      # kept and added to
    assert node.fits[-1]["mentor_gaps"] >= 1                   # what came while paused

    assert transition(executor, node, Transition.TRANSITION_DEACTIVATE, alive)
    assert transition(executor, node, Transition.TRANSITION_CLEANUP, alive)
    assert lifecycle_state(executor, node, alive) == State.PRIMARY_STATE_UNCONFIGURED
    node_before = node.fits[-1]
    node.fits.clear()
    assert transition(executor, node, Transition.TRANSITION_CONFIGURE, alive)
    assert transition(executor, node, Transition.TRANSITION_ACTIVATE, alive)
    assert spin_until(executor, lambda: node.fits, WAIT, alive), nodes.describe()
    # counts dropped: fits count from 0 again, with what came since the new configure (the
    # first status of the new publisher may come before the monitor matched it)
    first = node.fits[0]
    assert first["fit"] <= 1 < node_before["fit"] and first["n_mentor"] < node_before["n_mentor"]

    node.dynamics = None
    assert transition(executor, node, Transition.TRANSITION_ACTIVE_SHUTDOWN, alive)
    assert nodes.procs["em_learner"].wait(WAIT) == 0, nodes.describe()
    assert spin_until(executor, lambda: node.dynamics is not None, WAIT)
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()


def wait_for_log(nodes, name: str, text: str, timeout: float = WAIT) -> bool:
    """Whether ``text`` shows in the stderr of process ``name`` within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and nodes.procs[name].poll() is None:
        if text in nodes.stderr(name):
            return True
        time.sleep(0.2)
    return text in nodes.stderr(name)


def test_start_up_says_what_it_waits_for(nodes):
    """A mentor alone says it waits for the learner's estimate and a subscriber of its stream; a
    learner told to wait for a diagnostics subscriber, on simulated time without /clock, says
    both; once the learner is there, the mentor says it starts."""
    nodes.start("mentor_sim", node_command("mentor_sim"))
    assert wait_for_log(nodes, "mentor_sim", "waiting for the learner's first estimate on "
                                             "/learner/policy"), nodes.describe()
    assert "1 subscriber(s) of /mentor/state, 0 so far" in nodes.stderr("mentor_sim")
    nodes.start("em_learner", node_command("em_learner", "-p", "min_subscribers:=1",
                                           "-p", "use_sim_time:=true"))
    assert wait_for_log(nodes, "em_learner", "1 subscriber(s) of /learner/diagnostics, 0 so "
                                             "far"), nodes.describe()
    assert "waiting for /clock (use_sim_time is true" in nodes.stderr("em_learner")
    nodes.stop("em_learner")
    nodes.start("learner", node_command("em_learner"))
    assert wait_for_log(nodes, "mentor_sim", "starting: what it waited for is there"), \
        nodes.describe()
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()
