"""The recorder and replayer as real nodes over DDS (localhost), `imitation-ros learn` against the
core learner, and a replay into a live em_learner against `learn`."""

import json
import signal

import numpy as np
import pytest
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Int64MultiArray, String

from imitation_ros import settings
from imitation_ros.bags import BagReader, BagWriter, type_hash, type_name_of
from imitation_ros.bags.format import METADATA_RECORD
from imitation_ros.bags.refit import dynamics_from_json, policy_from_json, refit
from imitation_ros.cli.main import main
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.ros import contract
from imitation_ros.ros.monitor import spin_until
from support.bag_support import rosbags_convert, settings_flags
from support.ros_support import node_command, params_file

pytestmark = pytest.mark.ros
N = 500
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture
def ros(ros_context):
    """A node and executor on a context of their own."""
    context, executor = ros_context
    node = Node("bags_test", context=context)
    executor.add_node(node)
    return node, executor


def wait_matched(executor, publishers, alive, timeout=20.0):
    assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in publishers),
                      timeout, alive), "no subscriber matched"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_records_everything_and_closes_the_bag_on_a_signal(ros, nodes, tmp_path,
                                                                   sig):
    node, executor = ros
    bag = tmp_path / "bag"
    grid = node.create_publisher(contract.MAP.msg_type, contract.MAP.name, contract.MAP.qos)
    grid.publish(contract.encode_map(np.eye(3, dtype=bool)))     # before the recorder: latched
    nodes.start("recorder", node_command("recorder", "-p", f"bag:={bag}", "-p",
                                         "topics:=[map, mentor/state, observer/experience, "
                                         "chatter]", "-p", "discovery_period:=0.1"))
    mentor = node.create_publisher(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                                   contract.MENTOR_STATE.qos)
    observer = node.create_publisher(contract.OBSERVER_EXPERIENCE.msg_type,
                                     contract.OBSERVER_EXPERIENCE.name,
                                     contract.OBSERVER_EXPERIENCE.qos)
    # not in the contract
    chatter = node.create_publisher(String, "chatter", QoSProfile(depth=100))
    wait_matched(executor, [mentor, observer, chatter], nodes.alive)
    for step in range(N):
        mentor.publish(contract.encode_mentor_state(step, step == 0, step % 11))
        observer.publish(contract.encode_experience(step, step == 0, step % 13, step % 4))
    chatter.publish(String(data="hello"))
    for publisher in (mentor, observer, chatter):
        assert publisher.wait_for_all_acked(Duration(seconds=10))
    assert nodes.stop("recorder", sig) == 0, nodes.describe()
    assert "Traceback" not in nodes.stderr("recorder")

    with RosbagsReader(bag) as reader:          # the independent reader
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {"/map": 1, "/mentor/state": N, "/observer/experience": N,
                          "/chatter": 1}
        by_topic = {c.topic: c for c in reader.connections}
        steps = {"/mentor/state": [], "/observer/experience": []}
        for connection, _, raw in reader.messages():
            message = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            if connection.topic in steps:
                steps[connection.topic].append(int(message.data[0]))
    assert steps["/mentor/state"] == list(range(N)) == steps["/observer/experience"]
    latched = by_topic["/map"].ext.offered_qos_profiles[0]
    assert (latched.durability.name, latched.reliability.name, latched.depth) == \
        ("TRANSIENT_LOCAL", "RELIABLE", 1)
    assert by_topic["/chatter"].ext.offered_qos_profiles[0].reliability.name == "RELIABLE"
    # the hash we store is the one DDS announces for the publisher
    announced = node.get_publishers_info_by_topic("/mentor/state")[0].topic_type_hash
    assert by_topic["/mentor/state"].digest == str(announced) == type_hash(
        "std_msgs/msg/Int64MultiArray")
    ours = BagReader(bag)
    assert ours.message_count == 2 * N + 2
    times = [(m.log_time, m.publish_time) for m in ours.messages(["/mentor/state"])]
    assert all(sent <= received for received, sent in times)
    assert (bag / "metadata.yaml").is_file()


def test_recorder_refuses_an_existing_bag(nodes, tmp_path):
    bag = tmp_path / "taken"
    bag.mkdir()
    (bag / "something").write_text("x")
    proc = nodes.start("recorder", node_command("recorder", "-p", f"bag:={bag}"))
    assert proc.wait(30) == 2
    error = nodes.stderr("recorder").strip()
    assert "already exists" in error and "Traceback" not in error and len(error.splitlines()) == 1


def write_stream_bag(path, n, spacing_ns=500_000, max_bag_size=0):
    """mentor/state 0..n-1 (more than one publisher depth when n > 1000) and the map, split
    into files of ``max_bag_size`` bytes if given."""
    with BagWriter(path, chunk_size=4096 if max_bag_size else 768 * 1024,
                   max_bag_size=max_bag_size) as writer:
        writer.add_topic("/map", "nav_msgs/msg/OccupancyGrid", [contract.MAP.qos])
        writer.add_topic("/mentor/state", "std_msgs/msg/Int64MultiArray",
                         [contract.MENTOR_STATE.qos])
        writer.write("/map", serialize_message(contract.encode_map(np.eye(2, dtype=bool))), 1)
        for step in range(n):
            data = serialize_message(contract.encode_mentor_state(step, step == 0, step % 7))
            writer.write("/mentor/state", data, log_time=2 + step * spacing_ns)
    return path


@pytest.mark.parametrize("rate, max_bag_size", [(0.0, 0), (5.0, 0), (0.0, 32 * 1024)],
                         ids=["as fast as acknowledged", "5 x recorded", "split bag"])
def test_replayer_delivers_every_message_in_order(ros, nodes, tmp_path, rate, max_bag_size):
    node, executor = ros
    n = 1500 if rate == 0 else 300
    bag = write_stream_bag(tmp_path / "bag", n, max_bag_size=max_bag_size)
    assert len(list(bag.glob("*.mcap"))) >= (4 if max_bag_size else 1)
    received, grids = [], []
    # DDS gives a publisher no backpressure from a keep-last reader that falls behind: the
    # subscriber's queue must hold what it has not taken yet
    node.create_subscription(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                             lambda m: received.append(m.data[0]), QoSProfile(depth=n))
    node.create_subscription(contract.MAP.msg_type, contract.MAP.name, grids.append,
                             contract.MAP.qos)
    proc = nodes.start("replayer", node_command("replayer", "-p", f"bag:={bag}", "-p",
                                                f"rate:={rate}", "-p", "min_subscribers:=1"))
    assert spin_until(executor, lambda: len(received) >= n and grids, 60,
                      lambda: proc.poll() in (None, 0)), nodes.describe()
    assert received == list(range(n))
    assert contract.decode_map(grids[0]).shape == (2, 2)
    assert proc.wait(30) == 0, nodes.describe()


def recorded_protocol_bag(path, config: ProtocolConfig, model: str):
    """Run the core batch protocol, recording the learner's input stream as messages in a bag
    with the run's settings; returns the run (its learner fed directly)."""
    run = ImitationRun(config, model)
    streams = [("/mentor/state", contract.encode_mentor_state(0, True, run.mentor_env.state)),
               ("/observer/experience",
                contract.encode_experience(0, True, run.observer_env.state, -1))]
    learner = run.learner
    observe_mentor, observe_observer = learner.observe_mentor, learner.observe_observer

    def mentor(step, state, episode_start=False):
        streams.append(("/mentor/state", contract.encode_mentor_state(step, episode_start,
                                                                      state)))
        return observe_mentor(step, state, episode_start)

    def observer(step, state, action, episode_start=False):
        streams.append(("/observer/experience",
                        contract.encode_experience(step, episode_start, state, action)))
        return observe_observer(step, state, action, episode_start)

    learner.observe_mentor, learner.observe_observer = mentor, observer
    run.run_all()
    with BagWriter(path) as writer:
        writer.add_metadata(METADATA_RECORD, {"config": RunConfig(config, model=model).to_json()})
        for topic in ("/mentor/state", "/observer/experience"):
            writer.add_topic(topic, type_name_of(Int64MultiArray), [contract.STREAM_QOS])
        for i, (topic, msg) in enumerate(streams):
            writer.write(topic, serialize_message(msg), log_time=1000 * (i + 1))
    return run


@pytest.fixture(scope="module")
def protocol_bag(tmp_path_factory):
    config = ProtocolConfig(t_max=300, step=100, seed=4)
    path = tmp_path_factory.mktemp("protocol") / "bag"
    run = recorded_protocol_bag(path, config, "factored")
    return path, config, run


def test_learn_equals_the_core_learner_fed_directly(protocol_bag, tmp_path):
    path, config, run = protocol_bag
    result = refit(BagReader(path), RunConfig(config, model="factored"))
    assert result["fits"] == run.learner.fits == 3
    np.testing.assert_array_equal(policy_from_json(result["pi_hat"]).dense(), run.learner.pi_hat)
    np.testing.assert_array_equal(dynamics_from_json(result["tau_hat"]).dense(),
                                  run.learner.model.tau_.dense())
    assert result["counts"]["n_mentor"] == run.learner.stats.n_mentor == 300
    out = tmp_path / "estimates.json"
    assert main(["learn", str(path), "--out", str(out)]) == 0
    saved = json.loads(out.read_text())["models"]["factored"]
    assert saved["pi_hat"] == result["pi_hat"] and saved["seed"] == 4


def test_learn_reports_a_bad_bag_in_one_line(tmp_path, capsys):
    assert main(["learn", str(tmp_path / "missing")]) == 2
    assert "no bag at" in capsys.readouterr().err


def replay_into_a_learner(nodes, monitor, tmp_path, run_config: RunConfig, bag) -> None:
    """Start an em_learner with the run's settings, then a replayer of ``bag``; wait until the
    learner has fitted at t_max."""
    node, executor = monitor
    params = params_file(tmp_path / "params.yaml", run_config.parameters())
    nodes.start("em_learner", node_command("em_learner", "--params-file", str(params),
                                           "-p", "min_subscribers:=1"))
    # the learner's first estimate (before any data) tells us it is up
    assert spin_until(executor, lambda: node.fits, 30, nodes.alive), nodes.describe()
    nodes.start("replayer", node_command("replayer", "-p", f"bag:={bag}", "-p", "rate:=0.0",
                                         "-p", "min_subscribers:=1"))
    assert spin_until(executor, lambda: node.last_T >= run_config.protocol.t_max, 60,
                      lambda: nodes.procs["em_learner"].poll() is None), nodes.describe()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_replaying_into_a_live_em_learner_equals_learn(protocol_bag, nodes, monitor, tmp_path,
                                                       storage):
    recorded, config, _ = protocol_bag
    # (a sqlite3 copy made by rosbags-convert: the replayer reads it through rosbags)
    path = recorded if storage == "mcap" else rosbags_convert(recorded, tmp_path / "sqlite3")
    node, executor = monitor
    run_config = RunConfig(config, model="factored")
    expected = refit(BagReader(recorded), run_config)
    replay_into_a_learner(nodes, monitor, tmp_path, run_config, path)
    live = node.fits[-1]
    assert live["fit"] == expected["fits"] and live["mentor_gaps"] == 0
    assert live["log_likelihood"] == expected["fit_report"]["log_likelihood"]
    pi_hat = policy_from_json(expected["pi_hat"]).dense()
    # the last fit's policy travels on its own topic: wait for it
    assert spin_until(executor, lambda: node.policy is not None and
                      np.array_equal(node.policy, pi_hat), 10)
    assert nodes.stop("em_learner") == 0


def recorded_sensed_bag(path, run_config: RunConfig, with_settings: bool = True):
    """The sensed batch protocol (the mentor through ``run_config``'s sensor), its learner's
    input recorded as the nodes publish it: mentor/observation frames (missed ones as not
    detected) and observer/experience, and (``with_settings``) the run's settings; returns the
    run."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from imitation_ros.domain.sensor import observation_frame
    from imitation_ros.experiments.noise import SensedRun

    config, sensor = run_config.protocol, run_config.sensor()
    streams = []

    class Recorded(SensedRun):
        def observe_mentor(self, t, state, episode_start=False):
            learner = self.learner
            take = learner.observe_mentor_observation

            def observed(step, observation, start=False):
                frame = observation_frame(sensor, step, observation)
                streams.append(("/mentor/observation", contract.encode_observation(
                    frame, run_config.observation_period)))
                return take(step, observation, start)

            learner.observe_mentor_observation = observed
            super().observe_mentor(t, state, episode_start)
            learner.observe_mentor_observation = take

    run = Recorded(config, run_config.model, 0, sensor, "aware",
                   window=run_config.observation_window)
    observe_observer = run.learner.observe_observer

    def observer(step, state, action, episode_start=False):
        streams.append(("/observer/experience",
                        contract.encode_experience(step, episode_start, state, action)))
        return observe_observer(step, state, action, episode_start)

    streams.append(("/observer/experience",
                    contract.encode_experience(0, True, run.observer_env.state, -1)))
    run.learner.observe_observer = observer
    run.run_all()
    with BagWriter(path) as writer:
        if with_settings:
            writer.add_metadata(METADATA_RECORD, {"config": run_config.to_json()})
        writer.add_topic("/mentor/observation", type_name_of(PoseWithCovarianceStamped),
                         [contract.STREAM_QOS])
        writer.add_topic("/observer/experience", type_name_of(Int64MultiArray),
                         [contract.STREAM_QOS])
        for i, (topic, msg) in enumerate(streams):
            writer.write(topic, serialize_message(msg), log_time=1000 * (i + 1))
    return run


def test_a_bag_of_sensor_frames_is_learned_and_replayed_as_the_live_learner_saw_it(
        nodes, monitor, tmp_path):
    """A bag of mentor/observation frames: `learn` equals the sensed batch learner fed directly,
    and a replay into a live em_learner with the run's sensor settings equals `learn`."""
    run_config = RunConfig(ProtocolConfig(t_max=300, step=100, seed=8), model="factored",
                           observation_model="cell", observation_noise=0.2,
                           observation_dropout=0.3)
    path = tmp_path / "bag"
    run = recorded_sensed_bag(path, run_config)
    expected = refit(BagReader(path), run_config)
    assert expected["fits"] == run.learner.fits == 3
    np.testing.assert_array_equal(policy_from_json(expected["pi_hat"]).dense(),
                                  run.learner.pi_hat)
    assert expected["fit_report"]["n_mentor_frames"] == 301

    node, executor = monitor
    replay_into_a_learner(nodes, monitor, tmp_path, run_config, path)
    live = node.fits[-1]
    assert live["fit"] == 3 and live["rejected"] == 0
    assert live["log_likelihood"] == expected["fit_report"]["log_likelihood"]
    assert spin_until(executor, lambda: node.policy is not None and
                      np.array_equal(node.policy, policy_from_json(expected["pi_hat"]).dense()),
                      10)
    assert nodes.stop("em_learner") == 0


def test_learn_takes_the_sensor_from_flags_for_a_bag_of_frames_without_settings(tmp_path, capsys):
    """A bag of frames that lost the run's settings: learn names the sensor flags, and with them
    (and the estimate's settings) equals the sensed learner fed directly, a windowed one here
    (its second fit settles the first 81 frames)."""
    run_config = RunConfig(ProtocolConfig(t_max=200, step=100, seed=4), model="factored",
                           observation_model="pose", observation_noise=0.5,
                           observation_dropout=0.2, observation_window=120)
    path = tmp_path / "bag"
    run = recorded_sensed_bag(path, run_config, with_settings=False)
    estimate_flags = settings_flags(run_config, settings.ESTIMATE_SETTINGS)
    assert main(["learn", str(path), *estimate_flags]) == 2
    assert "give --observation, --noise and --dropout as it ran" in capsys.readouterr().err
    out = tmp_path / "estimates.json"
    assert "--window" in settings_flags(run_config)
    assert run.learner.settled.n_frames == 81
    assert main(["learn", str(path), *settings_flags(run_config), "--out", str(out)]) == 0
    refitted = json.loads(out.read_text())["models"]["factored"]
    assert refitted["fits"] == run.learner.fits == 2
    np.testing.assert_array_equal(policy_from_json(refitted["pi_hat"]).dense(),
                                  run.learner.pi_hat)
