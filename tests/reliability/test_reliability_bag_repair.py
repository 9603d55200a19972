"""`bag repair`: what survives of a truncated or damaged MCAP becomes a valid, indexed bag again."""

import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from imitation_ros.bags import BagReader, BagWriter
from imitation_ros.bags.format import METADATA_FILE
from imitation_ros.bags.repair import repair
from imitation_ros.cli.main import main
from imitation_ros.errors import UserError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
Int64MultiArray = TYPESTORE.types["std_msgs/msg/Int64MultiArray"]
String = TYPESTORE.types["std_msgs/msg/String"]
N_MESSAGES = 300
CHUNK_SIZE = 2048
QOS = {"history": "keep_last", "depth": 1000, "reliability": "reliable",
       "durability": "volatile", "deadline": {"sec": 0, "nsec": 0},
       "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "automatic",
       "liveliness_lease_duration": {"sec": 0, "nsec": 0},
       "avoid_ros_namespace_conventions": False}


def message(i):
    """(topic, type, CDR bytes) of the i-th message: log time i + 1 tells them apart."""
    if i % 3 == 2:
        return "chatter", "std_msgs/msg/String", TYPESTORE.serialize_cdr(
            String(data=f"message {i}"), "std_msgs/msg/String")
    topic = "mentor/state" if i % 3 == 0 else "observer/experience"
    layout = TYPESTORE.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    data = np.array([i, int(i == 0), i % 7], dtype=np.int64)
    return topic, "std_msgs/msg/Int64MultiArray", TYPESTORE.serialize_cdr(
        Int64MultiArray(layout=layout, data=data), "std_msgs/msg/Int64MultiArray")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A complete bag directory written by the project's BagWriter, in several chunks."""
    path = tmp_path_factory.mktemp("bags") / "run"
    with BagWriter(path, chunk_size=CHUNK_SIZE) as bag:
        bag.add_metadata("imitation_ros/run", {"config": "{\"seed\": 3}"})
        for i in range(N_MESSAGES):
            topic, msgtype, data = message(i)
            if not bag.has_topic(topic):
                bag.add_topic(topic, msgtype, offered_qos=[QOS])
            bag.write(topic, data, log_time=i + 1, publish_time=i + 1, sequence=i)
    mcap_file, = path.glob("*.mcap")
    with open(mcap_file, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) >= 5
    return path, mcap_file, chunks


def killed_copy(recorded, tmp_path, cut):
    """The bag as a SIGKILL leaves it: the file cut at ``cut`` bytes, no metadata.yaml."""
    path, mcap_file, _ = recorded
    bag = tmp_path / f"killed-{cut}"
    bag.mkdir()
    (bag / mcap_file.name).write_bytes(mcap_file.read_bytes()[:cut])
    return bag


def complete_chunk_messages(chunks, cut):
    """Messages in the chunks wholly before ``cut`` (log times run 1, 2, ... in write order)."""
    return sum(c.message_end_time - c.message_start_time + 1 for c in chunks
               if c.chunk_start_offset + c.chunk_length <= cut)


def check_repaired(bag, expected):
    """The repaired bag holds exactly the first ``expected`` messages (or, given a list, the
    messages of those indices), and every reader agrees."""
    kept = list(range(expected)) if isinstance(expected, int) else expected
    mcap_file, = bag.glob("*.mcap")
    with open(mcap_file, "rb") as stream:
        reader = make_reader(stream)          # the seeking reader: needs summary and indexes
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(kept)
        assert not kept or summary.chunk_indexes
        assert reader.get_header().profile == "ros2"
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert times == [i + 1 for i in kept]
    assert metadata["imitation_ros/run"] == {"config": "{\"seed\": 3}"}
    with RosbagsReader(bag) as bag_reader:          # an independent reader, on the directory
        decoded = [(connection.topic, TYPESTORE.deserialize_cdr(raw, connection.msgtype))
                   for connection, _, raw in bag_reader.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles for c in bag_reader.connections}
    assert len(decoded) == len(kept)
    for i, (topic, msg) in zip(kept, decoded):
        assert topic == message(i)[0]
        assert (msg.data == f"message {i}") if topic == "chatter" else (msg.data[0] == i)
    assert all(len(profiles) == 1 and profiles[0].depth == 1000 for profiles in qos.values())
    ours = BagReader(bag)
    assert ours.message_count == len(kept)
    assert sum(t.message_count for t in ours.topics.values()) == len(kept)


def outside(chunk):
    """The indices of the messages not in ``chunk`` (log time i + 1 is message i)."""
    return [i for i in range(N_MESSAGES)
            if not chunk.message_start_time <= i + 1 <= chunk.message_end_time]


def test_intact_bag_repairs_to_the_same_messages(recorded, tmp_path):
    path, _, _ = recorded
    reports = repair(path, tmp_path / "out")
    assert reports[0].complete and reports[0].messages == N_MESSAGES
    check_repaired(tmp_path / "out", N_MESSAGES)
    # the metadata is what the project's bag writer wrote for the same messages
    assert yaml.safe_load((tmp_path / "out" / METADATA_FILE).read_text()) == \
        yaml.safe_load((path / METADATA_FILE).read_text())


def test_truncated_bag_keeps_every_message_of_complete_chunks(recorded, tmp_path):
    _, mcap_file, chunks = recorded
    size = mcap_file.stat().st_size
    data_end = max(c.chunk_start_offset + c.chunk_length for c in chunks)
    cuts = sorted({chunks[0].chunk_start_offset + 5,                       # in the first chunk
                   chunks[1].chunk_start_offset,                           # just after chunk 0
                   chunks[2].chunk_start_offset + chunks[2].chunk_length // 2,   # mid-chunk
                   chunks[3].chunk_start_offset + chunks[3].chunk_length,  # at a chunk's end
                   chunks[-1].chunk_start_offset + chunks[-1].chunk_length - 1,
                   data_end + 40, size - 10})                               # in the summary
    kept = {}
    for cut in cuts:
        bag = killed_copy(recorded, tmp_path, cut)
        original = (bag / mcap_file.name).read_bytes()
        out = tmp_path / f"repaired-{cut}"
        report, = repair(bag, out)
        expected = complete_chunk_messages(chunks, cut)
        assert report.messages == expected, cut
        assert not report.complete and report.bytes_intact <= cut
        check_repaired(out, expected)
        assert (bag / mcap_file.name).read_bytes() == original    # the input is left alone
        assert not (bag / METADATA_FILE).exists()
        kept[cut] = expected
    first = chunks[0]
    assert kept[first.chunk_start_offset + 5] == 0
    assert kept[chunks[1].chunk_start_offset] == \
        first.message_end_time - first.message_start_time + 1 > 0
    assert kept[data_end + 40] == kept[size - 10] == N_MESSAGES
    print("messages kept by cut offset:", kept, "of", N_MESSAGES, "in", size, "bytes")


def test_a_corrupt_chunk_costs_only_itself(recorded, tmp_path):
    _, mcap_file, chunks = recorded
    bag = killed_copy(recorded, tmp_path, mcap_file.stat().st_size)
    damaged = bytearray((bag / mcap_file.name).read_bytes())
    damaged[chunks[2].chunk_start_offset + chunks[2].chunk_length - 20] ^= 0xFF
    (bag / mcap_file.name).write_bytes(bytes(damaged))
    report, = repair(bag, tmp_path / "out")
    assert "crc" in report.stopped_by.lower() and report.complete
    # reading resumed at the next chunk
    assert [(start, end) for start, end, _ in report.unreadable] == \
        [(chunks[2].chunk_start_offset, chunks[3].chunk_start_offset)]
    check_repaired(tmp_path / "out", outside(chunks[2]))


@pytest.mark.parametrize("corrupt, lost", [(lambda length: 2 ** 60, True),
                                           (lambda length: length - 100, True),
                                           (lambda length: length + 100, False)],
                         ids=["past the file", "shorter", "longer, within the file"])
def test_a_corrupted_chunk_length_costs_at_most_that_chunk(recorded, tmp_path, capsys, corrupt,
                                                           lost):
    """The length field of the third chunk overwritten: one that runs past the file or cuts
    the chunk's own fields short loses that chunk; one that swallows the start of the records
    after it (message indexes, padding to the chunk) loses those, which repair does not need."""
    _, mcap_file, chunks = recorded
    bag = killed_copy(recorded, tmp_path, mcap_file.stat().st_size)
    damaged = bytearray((bag / mcap_file.name).read_bytes())
    field = slice(chunks[2].chunk_start_offset + 1, chunks[2].chunk_start_offset + 9)
    damaged[field] = corrupt(int.from_bytes(damaged[field], "little")).to_bytes(8, "little")
    (bag / mcap_file.name).write_bytes(bytes(damaged))
    assert main(["bag", "repair", str(bag), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    # where reading stopped: at the chunk, or 100 bytes into what follows it
    start = chunks[2].chunk_start_offset + (0 if lost else chunks[2].chunk_length + 100)
    assert f"bytes {start} to {chunks[3].chunk_start_offset} of" in out, out
    check_repaired(tmp_path / "out", outside(chunks[2]) if lost else N_MESSAGES)


def test_bare_compressed_mcap_file(tmp_path):
    source = tmp_path / "bare.mcap"
    with open(source, "wb") as stream:
        writer = Writer(stream, chunk_size=1024, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        channel = writer.register_channel("chatter", "cdr", schema, {"topic_type_hash": ""})
        for i in range(200):
            writer.add_message(channel, i + 1, message(2)[2], i + 1)
        writer.finish()
    cut = source.stat().st_size // 2
    source.write_bytes(source.read_bytes()[:cut])
    report, = repair(source)
    out = tmp_path / "bare.repaired.mcap"
    with open(out, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary().statistics.message_count == report.messages > 0
        assert {c.compression for c in reader.get_summary().chunk_indexes} == {"zstd"}
        assert len(list(reader.iter_messages())) == report.messages


def test_in_place_replaces_the_bag(recorded, tmp_path):
    _, mcap_file, chunks = recorded
    cut = chunks[3].chunk_start_offset + 7
    bag = killed_copy(recorded, tmp_path, cut)
    report, = repair(bag, in_place=True)
    check_repaired(bag, complete_chunk_messages(chunks, cut))
    assert sorted(p.name for p in bag.iterdir()) == sorted([mcap_file.name, METADATA_FILE])


@pytest.mark.parametrize("content, words", [
    (b"", "not an MCAP file"), (b"garbage, not a bag" * 50, "not an MCAP file"),
    (b"\x89MCAP0\r\n\x01", "header did not survive")])
def test_non_mcap_input_is_a_user_error_and_writes_nothing(tmp_path, content, words):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(content)
    with pytest.raises(UserError, match=words) as info:
        repair(bag, tmp_path / "out")
    assert str(bag / "bag_0.mcap") in str(info.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]
    with pytest.raises(UserError, match=words):
        repair(bag, in_place=True)
    assert [p.name for p in bag.iterdir()] == ["bag_0.mcap"]
    assert (bag / "bag_0.mcap").read_bytes() == content


def test_existing_output_is_never_overwritten(recorded, tmp_path):
    path, _, _ = recorded
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(UserError, match="already exists"):
        repair(path, out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_command_line(recorded, tmp_path, capsys):
    _, mcap_file, chunks = recorded
    cut = chunks[2].chunk_start_offset + 3
    bag = killed_copy(recorded, tmp_path, cut)
    assert main(["bag", "repair", str(bag), "--out", str(tmp_path / "fixed")]) == 0
    out = capsys.readouterr().out
    assert f"{complete_chunk_messages(chunks, cut)} messages kept" in out
    check_repaired(tmp_path / "fixed", complete_chunk_messages(chunks, cut))
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"nope")
    assert main(["bag", "repair", str(garbage)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("imitation-ros: error:") and len(err.strip().splitlines()) == 1
    assert main(["bag", "repair", str(tmp_path / "absent")]) == 2
    shutil.rmtree(tmp_path / "fixed")


KILLED_WRITER = """
import sys
from rosbags.typesys import Stores, get_typestore
from imitation_ros.bags import BagWriter
store = get_typestore(Stores.ROS2_JAZZY)
String = store.types["std_msgs/msg/String"]
bag = BagWriter(sys.argv[1], chunk_size=int(sys.argv[3]))
bag.add_topic("chatter", "std_msgs/msg/String")
for i in range(int(sys.argv[2])):
    data = store.serialize_cdr(String(data=f"message {i:06d}"), "std_msgs/msg/String")
    bag.write("chatter", data, log_time=i + 1)
print("written", flush=True)
sys.stdin.read()      # wait, the bag still open, for the SIGKILL
"""


def test_sigkilled_writer_loses_at_most_the_open_chunk(tmp_path):
    n, chunk_size = 3000, 4096
    bag = tmp_path / "killed"
    writer = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(bag), str(n),
                               str(chunk_size)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)
    try:
        assert writer.stdout.readline().strip() == "written"
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait(30)
    assert not (bag / METADATA_FILE).exists()
    report, = repair(bag, tmp_path / "repaired")
    # a message record in a chunk: opcode, length, channel, sequence, two times, then the CDR
    record_size = 9 + 22 + len(TYPESTORE.serialize_cdr(String(data="message 000000"),
                                                       "std_msgs/msg/String"))
    print(report.summary())
    assert 0 < n - report.messages <= chunk_size // record_size + 1, report.summary()
    with RosbagsReader(tmp_path / "repaired") as reader:
        times = [t for _, t, _ in reader.messages()]
    assert times == list(range(1, report.messages + 1))
