"""/diagnostics by the ROS convention, over DDS: every node sends one status a second named
``<its full name>: <task>`` with the host as hardware_id; WARN when gaps or rejections grew since
the status before, ERROR when a stream it expects has stopped; the learner's fits go there too."""

import socket
import statistics

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from std_msgs.msg import Int64MultiArray

from imitation_ros.ros import contract, diagnostics
from imitation_ros.ros.monitor import spin_until
from support.ros_support import node_command

pytestmark = pytest.mark.ros
OK, WARN, ERROR = (int.from_bytes(level, "little") for level in
                   (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR))


class Statuses:
    """Every status on /diagnostics, with its header stamp (seconds)."""

    def __init__(self, node: Node):
        self.seen: list[tuple[float, dict, str]] = []
        node.create_subscription(DiagnosticArray, diagnostics.TOPIC, self._on_message, 100)

    def _on_message(self, msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        for status, raw in zip(contract.decode_diagnostics(msg), msg.status):
            self.seen.append((stamp, status, raw.hardware_id))

    def named(self, name: str) -> list[dict]:
        return [status for _, status, _ in self.seen if status["name"] == name]

    def wait_for(self, executor, name: str, alive, level=None, text="", timeout=30.0) -> dict:
        def found():
            return next((s for s in self.named(name) if (level is None or s["level"] == level)
                         and text in s["message"]), None)
        assert spin_until(executor, lambda: found() is not None, timeout, alive), \
            f"no status {name!r} (level {level}, {text!r}); seen: {self.named(name)[-3:]}"
        return found()


@pytest.fixture
def ros(ros_context):
    context, executor = ros_context
    node = Node("diagnostics_test", namespace="/d", context=context)
    executor.add_node(node)
    return node, executor, Statuses(node)


def test_learner_statuses_warn_on_gaps_and_rejections_and_error_when_a_stream_stops(ros, nodes):
    node, executor, statuses = ros
    nodes.start("em_learner", node_command(
        "em_learner", "-r", "__ns:=/d", "-p", "mode:=free", "-p", "refit_every:=5",
        "-p", "min_subscribers:=0", "-p", "stale_after:=2.0"))
    learner, fit = "/d/em_learner: learner", "/d/em_learner: fit"
    statuses.wait_for(executor, learner, nodes.alive, OK)
    mentor = node.create_publisher(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                                   contract.MENTOR_STATE.qos)
    assert spin_until(executor, lambda: mentor.get_subscription_count() >= 1, 20, nodes.alive)
    for step in range(6):
        mentor.publish(contract.encode_mentor_state(step, step == 0, step))
    # (the estimate before any data goes out as fit 0, heard or not, depending on when this
    # node's subscription matched)
    first_fit = statuses.wait_for(executor, fit, nodes.alive, text="fit 1 ")
    assert (first_fit["fit"], first_fit["T"]) == (1, 5), first_fit
    mentor.publish(contract.encode_mentor_state(9, False, 9))       # steps 6..8 lost: a gap
    gap = statuses.wait_for(executor, learner, nodes.alive, WARN, "mentor_gaps +1")
    assert gap["mentor_gaps"] == 1
    mentor.publish(Int64MultiArray(data=[1, 2]))                    # not the contract's layout
    rejected = statuses.wait_for(executor, learner, nodes.alive, WARN, "rejected +1")
    assert rejected["rejected"] == 1
    # nothing more: the mentor's stream has stopped
    stopped = statuses.wait_for(executor, learner, nodes.alive, ERROR, "/d/mentor/state stopped")
    assert stopped["stopped"] == "/d/mentor/state"
    # the observer's stream never started: it is not reported stopped
    assert "observer" not in stopped["message"]
    assert nodes.stop("em_learner") == 0, nodes.describe()

    ours = [(stamp, hardware) for stamp, status, hardware in statuses.seen
            if status["name"] in (learner, fit)]
    assert {hardware for _, hardware in ours} == {socket.gethostname()}
    periodic = [stamp for stamp, status, _ in statuses.seen if status["name"] == learner]
    assert len(periodic) >= 4
    # once a second (the median step: a loaded machine may delay one status)
    assert 0.5 <= statistics.median(np.diff(periodic)) <= 2.0


def test_every_node_reports_and_a_sync_simulator_errors_when_the_policy_stops(ros, nodes,
                                                                            tmp_path):
    node, executor, statuses = ros
    common = ["-r", "__ns:=/d", "-p", "min_subscribers:=0", "-p", "stale_after:=2.0"]
    nodes.start("recorder", node_command("recorder", "-r", "__ns:=/d",
                                         "-p", f"bag:={tmp_path / 'bag'}"))
    nodes.start("visualizer", node_command("visualizer", "-r", "__ns:=/d"))
    for simulator in ("mentor_sim", "observer_agent"):
        nodes.start(simulator, node_command(simulator, *common, "-p", "t_max:=400"))
    for name, task in (("recorder", "recorder"), ("visualizer", "visualizer"),
                       ("mentor_sim", "simulator"), ("observer_agent", "simulator")):
        statuses.wait_for(executor, f"/d/{name}: {task}", nodes.alive, OK)
    # one estimate releases the first phase; no second one comes
    policy = node.create_publisher(contract.POLICY.msg_type, contract.POLICY.name,
                                   contract.POLICY.qos)
    policy.publish(contract.encode_policy(np.full((264, 4), 0.25)))
    for name in ("mentor_sim", "observer_agent"):
        status = statuses.wait_for(executor, f"/d/{name}: simulator", nodes.alive, ERROR,
                                   "/d/learner/policy stopped")
        assert status["t"] == 200
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()
    assert {hardware for _, _, hardware in statuses.seen} == {socket.gethostname()}


def test_the_tracker_relays_the_sensors_frames_and_reports_like_every_node(ros, nodes):
    """mentor_tracker over DDS: one frame per mentor step, each what the core's sensor draws
    from the run's sensor stream (missed ones not detected); a repeated step (a resend) sends
    its frame again unchanged, a step back is not sampled, both counted (WARN); a mentor that
    falls silent is reported stopped (ERROR)."""
    from imitation_ros.config import ProtocolConfig
    from imitation_ros.domain.sensor import make_sensor, observation_frame
    from imitation_ros.seeding import component_rng

    node, executor, statuses = ros
    frames = []
    topic = contract.MENTOR_OBSERVATION
    node.create_subscription(topic.msg_type, topic.name,
                             lambda msg: frames.append(contract.decode_observation(msg, 0.5)),
                             topic.qos)
    nodes.start("mentor_tracker", node_command(
        "mentor_tracker", "-r", "__ns:=/d", "-p", "observation_model:=pose",
        "-p", "observation_noise:=0.4", "-p", "observation_dropout:=0.3", "-p", "seed:=9",
        "-p", "observation_period:=0.5", "-p", "stale_after:=2.0"))
    tracker = "/d/mentor_tracker: tracker"
    statuses.wait_for(executor, tracker, nodes.alive, OK)
    mentor = node.create_publisher(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                                   contract.MENTOR_STATE.qos)
    assert spin_until(executor, lambda: mentor.get_subscription_count() >= 1, 20, nodes.alive)
    states = [(step * 7) % 264 for step in range(20)]
    for step, state in enumerate(states):
        mentor.publish(contract.encode_mentor_state(step, step == 0, state))
    assert spin_until(executor, lambda: len(frames) >= 20, 20, nodes.alive), nodes.describe()
    sensor = make_sensor(ProtocolConfig().grid(), "pose", 0.4, 0.3)
    rng = component_rng(9, "sensor", 0)
    expected = [observation_frame(sensor, step, sensor.sample(state, rng))
                for step, state in enumerate(states)]
    assert frames == expected and any(f.position is None for f in frames)
    mentor.publish(contract.encode_mentor_state(19, False, 3))        # a resend: the same frame
    assert spin_until(executor, lambda: len(frames) == 21, 20, nodes.alive), nodes.describe()
    assert frames[20] == frames[19]
    mentor.publish(contract.encode_mentor_state(4, False, 3))         # behind: not sampled
    warned = statuses.wait_for(executor, tracker, nodes.alive, WARN, "rejected +1")
    assert warned["relayed"] == 21 and warned["resent"] == 1
    assert warned["missed"] == sum(f.position is None for f in frames[:20])
    statuses.wait_for(executor, tracker, nodes.alive, ERROR, "/d/mentor/state stopped")
    assert len(frames) == 21
    assert nodes.stop("mentor_tracker") == 0, nodes.describe()


def test_a_learner_on_mentor_observation_counts_frames_it_cannot_use(ros, nodes):
    """em_learner with a location sensor over DDS: frames of any tracker are read by frame, stamp
    and position; another frame, a non-finite pose, a position in a wall and a step back are
    rejected by kind, and the good frames (a not-detected one among them) make the fit."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from imitation_ros.domain.gridmap import flagworld
    from imitation_ros.messages import ObservationFrame, cell_centre

    node, executor, statuses = ros
    nodes.start("em_learner", node_command(
        "em_learner", "-r", "__ns:=/d", "-p", "mode:=free", "-p", "refit_every:=4",
        "-p", "observation_model:=location", "-p", "observation_noise:=0.1"))
    frames = node.create_publisher(PoseWithCovarianceStamped, contract.MENTOR_OBSERVATION.name,
                                   contract.MENTOR_OBSERVATION.qos)
    assert spin_until(executor, lambda: frames.get_subscription_count() >= 1, 20, nodes.alive)
    grid = flagworld()
    wall = tuple(int(v) for v in np.argwhere(grid.walls)[0])
    cell = tuple(grid.cells[0])

    def frame(step, at=cell, detected=True):
        position = cell_centre(at, grid.shape[0]) if detected else None
        return contract.encode_observation(ObservationFrame(step, position, (0.1, 0, 0, 0.1)),
                                           1.0)

    other = frame(2)
    other.header.frame_id = "odom"
    broken = frame(2)
    broken.pose.pose.position.x = float("nan")
    for msg in (frame(0), frame(1, detected=False), other, broken, frame(2, wall), frame(0),
                frame(3), frame(4)):
        frames.publish(msg)
    fit = statuses.wait_for(executor, "/d/em_learner: fit", nodes.alive, text="fit 1")
    # steps 0..4: step 1 not detected, step 2 (every frame of it rejected) missing
    assert (fit["T"], fit["n_mentor_frames"], fit["rejected"]) == (4, 5, 4)
    assert {key: fit[key] for key in fit if key.startswith("rejected_")} == {
        "rejected_mentor_bad_layout": 1, "rejected_mentor_bad_value": 1,
        "rejected_mentor_bad_observation": 1, "rejected_mentor_backwards_step": 1}
    assert nodes.stop("em_learner") == 0, nodes.describe()
