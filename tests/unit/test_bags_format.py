"""Our bags against independent readers: rosbags (rosbag2 directories), mcap / mcap_ros2 (MCAP and
its ros2msg schemas), and the installed interface files. No DDS here."""

import itertools
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import OccupancyGrid
from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Float64MultiArray, Int64MultiArray, MultiArrayDimension

from imitation_ros import messages
from imitation_ros.bags import (
    BagError,
    BagReader,
    BagWriter,
    message_definition,
    type_hash,
    type_name_of,
)
from imitation_ros.bags.definitions import SEPARATOR
from imitation_ros.bags.format import (
    FileSummary,
    TopicSummary,
    bagfile_information,
    dump_profiles,
    load_profiles,
    rosbag2_qos,
)
from imitation_ros.bags.repair import repair
from imitation_ros.ros import contract
from imitation_ros.ros.qos import qos_from_dict

SHARE = Path(sys.prefix) / "share"
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def sample_messages():
    """(topic, message, qos) covering every message type the run uses."""
    grid = OccupancyGrid()
    grid.header.frame_id = "map"
    grid.info.width, grid.info.height, grid.info.resolution = 3, 2, 1.0
    grid.data = [0, 100, 0, 0, 0, 100]
    pose = PoseStamped()
    pose.header.frame_id = "map"
    pose.header.stamp.sec, pose.header.stamp.nanosec = 12, 345
    pose.pose.position.x, pose.pose.position.y = 2.5, 3.5
    policy = Float64MultiArray(data=[0.25] * 8)
    policy.layout.dim = [MultiArrayDimension(label="states", size=2, stride=8),
                         MultiArrayDimension(label="actions", size=4, stride=4)]
    diagnostics = DiagnosticArray(status=[DiagnosticStatus(
        level=DiagnosticStatus.OK, name="em_learner", message="fit 1",
        values=[KeyValue(key="fits", value="1"), KeyValue(key="log_likelihood", value="-3.5")])])
    out = [("map", grid, LATCHED)]
    for step in range(50):
        state = Int64MultiArray(data=[step, int(step == 0), step % 7])
        state.layout.dim = [MultiArrayDimension(label="step,episode_start,state", size=3,
                                                stride=3)]
        out.append(("mentor/state", state, RELIABLE))
        out.append(("observer/experience",
                    Int64MultiArray(data=[step, int(step == 0), step % 5, step % 4]), RELIABLE))
        out.append(("mentor/pose", pose, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)))
    out += [("learner/policy", policy, LATCHED), ("learner/diagnostics", diagnostics, RELIABLE)]
    return out


def write_bag(path, messages, **options):
    with BagWriter(path, **options) as writer:
        for i, (topic, msg, qos) in enumerate(messages):
            if not writer.has_topic(topic):
                writer.add_topic(topic, type_name_of(msg), [qos])
            writer.write(topic, serialize_message(msg), log_time=1_000_000 + 1000 * i,
                         publish_time=999_000 + 1000 * i, sequence=i)
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("bags") / "run", sample_messages())


def fields_of(msg, like=None):
    """A message as plain nested data, for comparing ROS and rosbags objects; ``like`` (a ROS
    message) names the fields to take (rosbags classes also carry the constants)."""
    like = msg if like is None else like
    if hasattr(like, "get_fields_and_field_types"):
        return {name: fields_of(getattr(msg, name), getattr(like, name))
                for name in like.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple, np.ndarray)) or type(msg).__name__ == "array":
        return [fields_of(x, y) for x, y in itertools.zip_longest(msg, like)]
    if isinstance(msg, bytes) and len(msg) == 1:     # a ROS `byte` field: rclpy bytes, rosbags int
        return msg[0]
    return msg.item() if isinstance(msg, np.generic) else msg


def test_rosbags_reads_and_decodes_every_message(bag):
    messages = sample_messages()
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(bag) as reader:
        assert reader.message_count == len(messages)
        by_topic = {c.topic: c for c in reader.connections}
        assert set(by_topic) == {t for t, _, _ in messages}
        decoded = [(c.topic, typestore.deserialize_cdr(raw, c.msgtype), t)
                   for c, t, raw in reader.messages()]
    assert [topic for topic, _, _ in decoded] == [topic for topic, _, _ in messages]
    for (_, ours, _), (_, theirs, stamp), i in zip(messages, decoded, range(len(messages))):
        assert fields_of(theirs, like=ours) == fields_of(ours)
        assert stamp == 1_000_000 + 1000 * i
    qos = by_topic["map"].ext.offered_qos_profiles[0]
    assert (qos.depth, qos.durability.name, qos.reliability.name) == (1, "TRANSIENT_LOCAL",
                                                                      "RELIABLE")
    assert by_topic["mentor/state"].digest == type_hash("std_msgs/msg/Int64MultiArray")


def test_rosbags_parses_our_schemas_and_computes_the_same_type_hashes(bag):
    """rosbags builds types from the schema text alone and hashes them (RIHS01) itself."""
    from rosbags.typesys import get_types_from_msg
    with RosbagsReader(bag) as reader:
        connections = reader.connections
    for connection in connections:
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        assert store.hash_rihs01(connection.msgtype) == connection.digest != ""


def test_mcap_ros2_decodes_every_message_from_the_schema_alone(bag):
    messages = sample_messages()
    with open(bag / "run_0.mcap", "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages(log_time_order=True))
    assert len(decoded) == len(messages)
    for (_, ours, _), item in zip(messages, decoded):
        assert item.channel.message_encoding == "cdr"
        assert item.schema.encoding == "ros2msg"
        if isinstance(ours, Int64MultiArray):
            assert list(item.decoded_message.data) == list(ours.data)
        if isinstance(ours, OccupancyGrid):
            assert item.decoded_message.header.frame_id == "map"
            assert list(item.decoded_message.data) == list(ours.data)


@pytest.mark.parametrize("msgtype", ["nav_msgs/msg/OccupancyGrid", "geometry_msgs/msg/PoseStamped",
                                     "std_msgs/msg/Int64MultiArray",
                                     "diagnostic_msgs/msg/DiagnosticArray"])
def test_schema_text_is_the_installed_msg_files_with_each_dependency_once(msgtype):
    text = message_definition(msgtype)
    package, _, name = msgtype.split("/")
    sections = text.split(f"\n{SEPARATOR}\n")
    assert sections[0] == (SHARE / package / "msg" / f"{name}.msg").read_text()
    seen = []
    for section in sections[1:]:
        header, body = section.split("\n", 1)
        assert header.startswith("MSG: ")
        dep_package, dep_name = header[len("MSG: "):].split("/")
        assert body == (SHARE / dep_package / "msg" / f"{dep_name}.msg").read_text()
        seen.append(f"{dep_package}/msg/{dep_name}")
    description = json.loads((SHARE / package / "msg" / f"{name}.json").read_text())
    referenced = [t["type_name"] for t in description["type_description_msg"]
                  ["referenced_type_descriptions"]]
    assert sorted(seen) == sorted(referenced)      # every nested type, once
    if msgtype == "geometry_msgs/msg/PoseStamped":
        assert "MSG: std_msgs/Header" in text and "MSG: builtin_interfaces/Time" in text


def test_summary_indexes_chunks_and_rosbag2_metadata(bag):
    with open(bag / "run_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        header, summary = reader.get_header(), reader.get_summary()
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert summary.statistics.message_count == len(sample_messages())
    assert summary.chunk_indexes and all(c.message_index_offsets for c in summary.chunk_indexes)
    assert all(c.compression == "" for c in summary.chunk_indexes)
    for channel in summary.channels.values():
        assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
    serialized = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert serialized == info
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run_0.mcap"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts == {"map": 1, "mentor/state": 50, "observer/experience": 50, "mentor/pose": 50,
                      "learner/policy": 1, "learner/diagnostics": 1}
    n = len(sample_messages())
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_000_000
    assert info["duration"]["nanoseconds"] == 1000 * (n - 1)
    assert info["files"][0]["message_count"] == n
    mentor = next(t for t in info["topics_with_message_count"]
                  if t["topic_metadata"]["name"] == "mentor/state")["topic_metadata"]
    assert mentor["offered_qos_profiles"][0]["reliability"] == "reliable"


def test_round_trip_with_our_reader(bag):
    """In the style of rosbag2_py's tests: what was written comes back, in time order."""
    messages = sample_messages()
    reader = BagReader(bag)
    assert reader.message_count == len(messages)
    assert reader.topics["mentor/state"].message_count == 50
    assert reader.topics["map"].msgtype == "nav_msgs/msg/OccupancyGrid"
    assert reader.duration == 1000 * (len(messages) - 1)
    read = list(reader.messages())
    for i, ((topic, msg, _), item) in enumerate(zip(messages, read)):
        assert item.topic == topic and item.msgtype == type_name_of(msg)
        assert (item.log_time, item.publish_time) == (1_000_000 + 1000 * i, 999_000 + 1000 * i)
        assert fields_of(deserialize_message(item.data, type(msg))) == fields_of(msg)
    only = list(reader.messages(["observer/experience"]))
    assert [deserialize_message(m.data, Int64MultiArray).data[0] for m in only] == list(range(50))
    assert reader.topics["map"].offered_qos_profiles == [rosbag2_qos(LATCHED)]


@given(st.lists(st.tuples(st.integers(0, 2 ** 40), st.lists(st.integers(-2 ** 63, 2 ** 63 - 1),
                                                            max_size=20)),
                min_size=1, max_size=60),
       st.sampled_from(["none", "zstd"]), st.integers(64, 4096), st.sampled_from([0, 512, 4096]))
@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_any_messages_round_trip_sorted_by_log_time(tmp_path_factory, items, compression,
                                                    chunk_size, max_bag_size):
    """Written in any order, into one file or split into several: read back in log-time order
    (ties in the order written), across the files."""
    path = tmp_path_factory.mktemp("h") / "bag"
    with BagWriter(path, compression=compression, chunk_size=chunk_size,
                   max_bag_size=max_bag_size) as writer:
        writer.add_topic("a", "std_msgs/msg/Int64MultiArray", [RELIABLE])
        for t, data in items:
            writer.write("a", serialize_message(Int64MultiArray(data=data)), log_time=t)
    reader = BagReader(path)
    read = [(m.log_time, list(deserialize_message(m.data, Int64MultiArray).data))
            for m in reader.messages()]
    assert read == sorted(items, key=lambda item: item[0])
    assert len(reader.files) == 1 or max_bag_size
    with RosbagsReader(path) as reader:          # (which reads a split bag file after file)
        times = [t for _, t, _ in reader.messages()]
    assert sorted(times) == sorted(t for t, _ in items) and (max_bag_size or times == sorted(times))


def test_a_split_bag_as_rosbag2_splits_one(tmp_path):
    """max_bag_size: files `<bag>_0.mcap`, `<bag>_1.mcap`, ... each a bag of its own (every
    topic known when it began, every metadata record), listed in metadata.yaml."""
    path = tmp_path / "split"
    with BagWriter(path, chunk_size=1024, max_bag_size=8192) as writer:
        writer.add_metadata("imitation_ros/run", {"config": "{}"})
        writer.add_topic("a", "std_msgs/msg/Int64MultiArray", [RELIABLE])
        for i in range(400):
            if i == 200:
                writer.add_topic("b", "std_msgs/msg/Int64MultiArray", [RELIABLE])
            # b's messages are logged earlier than a's: the files overlap in time
            topic, t = ("a", 1000 + i) if i < 200 or i % 2 else ("b", 500 + i)
            writer.write(topic, serialize_message(Int64MultiArray(data=[i])), log_time=t)
        assert writer.files == [f"split_{i}.mcap" for i in range(len(writer.files))]
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    names = info["relative_file_paths"]
    assert len(names) >= 4 and [f["path"] for f in info["files"]] == names
    assert sorted(p.name for p in path.iterdir()) == sorted([*names, "metadata.yaml"])
    assert info["message_count"] == 400 == sum(f["message_count"] for f in info["files"])
    for name in names[:-1]:     # over by a message at most, then the summary (8 KiB at most)
        assert 8192 <= (path / name).stat().st_size < 8192 + 1024 + 8192
    for name in names:
        single = BagReader(path / name)
        assert single.metadata["imitation_ros/run"] == {"config": "{}"}
        assert "a" in single.topics
    assert "b" in BagReader(path / names[-1]).topics
    reader = BagReader(path)
    times = [m.log_time for m in reader.messages()]
    assert len(times) == 400 and times == sorted(times)
    with RosbagsReader(path) as rosbags:
        assert {c.topic: c.msgcount for c in rosbags.connections} == {"a": 300, "b": 100}


def test_the_header_is_on_disk_at_once_and_flush_writes_the_open_chunk(tmp_path):
    """What a SIGKILL leaves of a bag being written: a file that `bag repair` reads, with every
    message written before the last flush."""
    writer = BagWriter(tmp_path / "bag")
    writer.add_metadata("imitation_ros/run", {"config": "{}"})

    def repaired() -> BagReader:
        copy = tmp_path / f"copy{len(list(tmp_path.iterdir()))}"
        copy.mkdir()
        (copy / "bag_0.mcap").write_bytes((tmp_path / "bag" / "bag_0.mcap").read_bytes())
        repair(copy, copy.with_name(copy.name + ".repaired"))
        return BagReader(copy.with_name(copy.name + ".repaired"))

    assert repaired().metadata["imitation_ros/run"] == {"config": "{}"}
    writer.add_topic("a", "std_msgs/msg/Int64MultiArray")
    for i in range(10):
        writer.write("a", serialize_message(Int64MultiArray(data=[i])), log_time=i + 1)
    assert repaired().message_count == 0          # in the open chunk (768 KiB), in memory
    writer.flush()
    assert repaired().message_count == 10
    writer.close()
    writer.flush()                                # nothing once closed
    assert BagReader(tmp_path / "bag").message_count == 10


def test_a_message_larger_than_the_chunk_size_gets_an_indexed_chunk(tmp_path):
    big = Float64MultiArray(data=[1.0] * 300_000)          # 2.4 MB > 768 KiB
    path = tmp_path / "big"
    with BagWriter(path) as writer:
        writer.add_topic("learner/dynamics", "std_msgs/msg/Float64MultiArray", [LATCHED])
        writer.add_topic("mentor/state", "std_msgs/msg/Int64MultiArray", [RELIABLE])
        writer.write("mentor/state", serialize_message(Int64MultiArray(data=[0, 1, 2])), 1)
        writer.write("learner/dynamics", serialize_message(big), 2)
        writer.write("mentor/state", serialize_message(Int64MultiArray(data=[1, 0, 2])), 3)
    with open(path / "big_0.mcap", "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    # Jazzy's reader needs a message index in every chunk (rosbag2 issue 2040)
    assert all(c.message_index_offsets for c in chunks)
    size = len(serialize_message(big))
    assert any(c.uncompressed_size > size for c in chunks)
    with RosbagsReader(path) as reader:
        assert reader.message_count == 3


@given(st.sampled_from(list(HistoryPolicy)[1:3]), st.integers(0, 5000),
       st.sampled_from(list(ReliabilityPolicy)), st.sampled_from(list(DurabilityPolicy)),
       st.sampled_from(list(LivelinessPolicy)), st.integers(0, 2 ** 63 - 1), st.booleans())
@settings(max_examples=50, deadline=None)
def test_qos_profiles_round_trip_through_rosbag2_yaml(history, depth, reliability, durability,
                                                      liveliness, nanoseconds, avoid):
    profile = QoSProfile(history=history, depth=depth, reliability=reliability,
                         durability=durability, liveliness=liveliness,
                         deadline=Duration(nanoseconds=nanoseconds),
                         lifespan=Duration(nanoseconds=nanoseconds // 3),
                         liveliness_lease_duration=Duration(nanoseconds=nanoseconds // 7),
                         avoid_ros_namespace_conventions=avoid)
    text = dump_profiles([rosbag2_qos(profile)])
    assert yaml.safe_load(text)[0]["reliability"] == reliability.name.lower()
    (back,) = load_profiles(text)
    assert rosbag2_qos(qos_from_dict(back)) == rosbag2_qos(profile) == rosbag2_qos(back)


def test_reader_rejects_what_is_not_a_closed_bag(tmp_path):
    with pytest.raises(BagError, match="no bag"):
        BagReader(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no MCAP file"):
        BagReader(tmp_path / "empty")
    writer = BagWriter(tmp_path / "open")
    writer.add_topic("a", "std_msgs/msg/Int64MultiArray")
    writer.write("a", serialize_message(Int64MultiArray(data=[1])), 1)
    writer.flush()                           # a recording that was killed before closing
    with pytest.raises(BagError):
        BagReader(tmp_path / "open")
    writer.close()
    assert BagReader(tmp_path / "open").message_count == 1
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "open")


def test_offered_qos_as_mappings_or_rclpy_profiles_make_the_same_bag(tmp_path):
    shared = rosbag2_qos(RELIABLE)
    for name, offered in (("mappings", shared), ("profiles", RELIABLE)):
        with BagWriter(tmp_path / name / "bag") as writer:
            writer.add_topic("a", "std_msgs/msg/Int64MultiArray", [offered])
            writer.add_topic("b", "std_msgs/msg/Int64MultiArray", [offered])
            writer.write("a", serialize_message(Int64MultiArray(data=[1])), 1)
    texts = [(tmp_path / name / "bag/metadata.yaml").read_text()
             for name in ("mappings", "profiles")]
    assert texts[0] == texts[1] and "&id" not in texts[0]      # one mapping twice: no anchors
    assert BagReader(tmp_path / "mappings/bag").topics["b"].offered_qos_profiles == [shared]
    partial = {k: v for k, v in shared.items() if k != "depth"}
    with BagWriter(tmp_path / "partial") as writer, pytest.raises(ValueError, match="depth"):
        writer.add_topic("a", "std_msgs/msg/Int64MultiArray", [partial])


def test_bagfile_information_of_a_split_bag_counts_every_file():
    topic = {"serialization_format": "cdr", "offered_qos_profiles": [], "type_hash": "h"}
    first, second, empty = FileSummary("b_0.mcap"), FileSummary("b_1.mcap"), FileSummary("b_2")
    for file, times in ((first, [5, 3]), (second, [9, 7, 8])):
        file.topics["a"] = TopicSummary("a", "std_msgs/msg/String", **topic)
        for log_time in times:
            file.add(file.topics["a"], log_time)
    second.topics["b"] = TopicSummary("b", "std_msgs/msg/Int64MultiArray", **topic)
    info = bagfile_information([first, second, empty], {"k": "v"})
    assert info["message_count"] == 5 and info["relative_file_paths"] == ["b_0.mcap",
                                                                          "b_1.mcap", "b_2"]
    assert info["starting_time"] == {"nanoseconds_since_epoch": 3}
    assert info["duration"] == {"nanoseconds": 6}
    assert [(t["topic_metadata"]["name"], t["message_count"])
            for t in info["topics_with_message_count"]] == [("a", 5), ("b", 0)]
    assert [(f["starting_time"]["nanoseconds_since_epoch"], f["duration"]["nanoseconds"],
             f["message_count"]) for f in info["files"]] == [(3, 2, 2), (7, 2, 3), (0, 0, 0)]
    assert info["custom_data"] == {"k": "v"} and info["version"] == 9


def test_messages_decoded_from_the_bags_schemas_decode_as_rclpy_messages_do(tmp_path):
    """What the offline refit decodes (mcap_ros2, the bag's schema) gives the contract's
    decoders the same values, bit for bit, as the live learner's rclpy messages."""
    rng = np.random.default_rng(3)
    pi = rng.dirichlet(np.ones(4), size=5)
    tau = rng.dirichlet(np.ones(3), size=(3, 4))
    wrong = contract.encode_mentor_state(1, False, 2)
    wrong.layout.dim[0].label = "state"
    sent = [("/mentor/state", contract.encode_mentor_state(7, True, 3),
             messages.decode_mentor_state),
            ("/mentor/state", wrong, messages.decode_mentor_state),
            ("/observer/experience", contract.encode_experience(8, False, 2, 1),
             messages.decode_experience),
            ("/learner/policy", contract.encode_policy(pi), messages.decode_policy),
            ("/learner/dynamics", contract.encode_dynamics(tau), messages.decode_dynamics),
            ("/learner/diagnostics", contract.encode_diagnostics(
                "em_learner", "fit 1", {"fit": 1, "log_likelihood": -1 / 3, "converged": True},
                level=DiagnosticStatus.WARN), messages.decode_diagnostics)]
    with BagWriter(tmp_path / "bag") as writer:
        for i, (topic, msg, _) in enumerate(sent):
            if not writer.has_topic(topic):
                writer.add_topic(topic, type_name_of(msg))
            writer.write(topic, serialize_message(msg), log_time=i + 1)
    reader = BagReader(tmp_path / "bag")
    decoders = {topic: reader.decoder(topic) for topic in reader.topics}

    def outcome(decode, msg):
        try:
            return decode(msg)
        except messages.ContractError as exc:
            return exc.kind

    for (topic, msg, decode), item in zip(sent, reader.messages()):
        ours, theirs = outcome(decode, decoders[topic](item.data)), outcome(decode, msg)
        if isinstance(theirs, np.ndarray):
            assert ours.tobytes() == theirs.tobytes()
        else:
            assert ours == theirs
    assert outcome(messages.decode_mentor_state, wrong) == "bad_layout"
    (status,) = messages.decode_diagnostics(decoders["/learner/diagnostics"](item.data))
    assert status["level"] == messages.WARN and status["log_likelihood"] == -1 / 3


def test_reader_reports_what_it_cannot_decode_or_parse(tmp_path):
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="test")
        idl = writer.register_schema("pkg/msg/Thing", "ros2idl", b"module pkg {};")
        text = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        writer.register_channel("idl", "cdr", idl)
        writer.register_channel("text", "cdr", text)
        writer.finish()
    reader = BagReader(path)
    with pytest.raises(BagError, match="ros2idl"):
        reader.decoder("idl")
    with pytest.raises(BagError, match="not a valid std_msgs/msg/String"):
        reader.decoder("text")(b"\x00\x01\x00\x00\x03\x00\x00\x00\xff\xfe\x00")  # not UTF-8
    bad = tmp_path / "bad_qos.mcap"
    with open(bad, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        writer.register_channel("a", "cdr", schema, {"offered_qos_profiles": "depth: [1"})
        writer.finish()
    with pytest.raises(BagError, match="a: offered QoS profiles are not YAML"):
        BagReader(bad)
