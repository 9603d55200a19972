"""The recorder as a real node over DDS (localhost): what a SIGKILL early in a run leaves (the
header and settings at once, the open chunk at least every `chunk_seconds`), bags split by size
(`max_bag_size`) as every reader of bags reads them, split by duration (`max_bag_duration`),
a recording stopped at `max_total_size`, and a recorder that stalls mid-run missing no estimate."""

import shutil
import signal
import time

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from imitation_ros.bags import BagReader
from imitation_ros.bags.format import METADATA_FILE, METADATA_RECORD
from imitation_ros.bags.mcapfile import McapFile
from imitation_ros.bags.repair import repair
from imitation_ros.cli.main import main
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.ros import contract
from imitation_ros.ros.monitor import spin_until
from imitation_ros.settings import SIMULATORS
from support.ros_support import node_command, params_file, start_as_launched

pytestmark = pytest.mark.ros
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
RUN_CONFIG = RunConfig(ProtocolConfig(t_max=400, step=200)).to_json()


@pytest.fixture
def publishers(ros_context):
    """mentor/state and observer/experience publishers on a node of the test's own."""
    context, executor = ros_context
    node = Node("recorder_test", context=context)
    executor.add_node(node)
    return executor, [node.create_publisher(spec.msg_type, spec.name, spec.qos)
                      for spec in (contract.MENTOR_STATE, contract.OBSERVER_EXPERIENCE)]


def recorder(nodes, bag, **parameters):
    """The recorder of the two streams into ``bag``, with the run's settings (JSON: through a
    parameter file, as the launcher passes them) and ``parameters``."""
    params = params_file(bag.with_name(f"{bag.name}.params.yaml"), {
        "bag": str(bag), "topics": ["mentor/state", "observer/experience"],
        "run_config": RUN_CONFIG, **parameters})
    return nodes.start("recorder", node_command("recorder", "--params-file", str(params)))


def publish(executor, publishers, nodes, steps):
    """Each step on both topics, once the recorder's subscriptions match; until acknowledged."""
    assert spin_until(executor, lambda: all(p.get_subscription_count() for p in publishers),
                      20, nodes.alive), nodes.describe()
    mentor, observer = publishers
    for step in steps:
        mentor.publish(contract.encode_mentor_state(step, step == 0, step % 11))
        observer.publish(contract.encode_experience(step, step == 0, step % 13, step % 4))
    for publisher in publishers:
        assert publisher.wait_for_all_acked(Duration(seconds=20))


def steps_in(bag, topic="/mentor/state") -> list[int]:
    with RosbagsReader(bag) as reader:
        return [int(TYPESTORE.deserialize_cdr(raw, c.msgtype).data[0])
                for c, _, raw in reader.messages() if c.topic == topic]


def kept_after_repair(bag, scratch) -> int:
    """The messages `bag repair` gets back from a copy of the bag's files as they are now (a
    file being started has another name until its header is in it)."""
    shutil.rmtree(scratch, ignore_errors=True)
    (scratch / "bag").mkdir(parents=True)
    for file in bag.glob("*.mcap"):
        shutil.copyfile(file, scratch / "bag" / file.name)
    return sum(report.messages for report in repair(scratch / "bag", scratch / "repaired"))


def test_an_early_sigkill_leaves_a_bag_repair_reads(publishers, nodes, tmp_path):
    """Killed a second or two in, with far less than a chunk recorded (the default 768 KiB):
    the header and the run's settings were on disk from the start, the messages once the open
    chunk was flushed (`chunk_seconds`, 1 s)."""
    executor, pubs = publishers
    bag = tmp_path / "bag"
    proc = recorder(nodes, bag)
    mcap_file = bag / "bag_0.mcap"
    assert spin_until(executor, lambda: mcap_file.is_file() and mcap_file.stat().st_size > 0,
                      20, nodes.alive), nodes.describe()
    assert spin_until(executor, lambda: kept_after_repair(bag, tmp_path / "empty") == 0, 5)
    with McapFile(mcap_file, 2 ** 20) as mcap:          # on disk before any message
        header, _ = mcap.header()
    assert header.profile == "ros2"
    n = 200
    publish(executor, pubs, nodes, range(n))
    # every message acknowledged; within a chunk_seconds or so they are in the file
    assert spin_until(executor, lambda: kept_after_repair(bag, tmp_path / "copy") == 2 * n, 15,
                      nodes.alive, period=0.2), nodes.describe()
    proc.kill()
    assert proc.wait(15) == -signal.SIGKILL
    assert not (bag / METADATA_FILE).exists()
    reports = repair(bag, tmp_path / "repaired")
    assert sum(report.messages for report in reports) == 2 * n
    assert steps_in(tmp_path / "repaired") == list(range(n))
    reader = BagReader(tmp_path / "repaired")
    assert reader.metadata[METADATA_RECORD] == {"config": RUN_CONFIG}
    assert reader.custom_data == {METADATA_RECORD: RUN_CONFIG}     # (from the record)


def test_a_split_bag_is_read_by_every_reader_of_bags(publishers, nodes, tmp_path, capsys):
    executor, pubs = publishers
    bag = tmp_path / "split"
    max_bag_size = 16 * 1024
    recorder(nodes, bag, max_bag_size=max_bag_size, chunk_size=2048)
    n = 1000
    publish(executor, pubs, nodes, range(n))
    assert nodes.stop("recorder") == 0, nodes.describe()
    info = yaml.safe_load((bag / METADATA_FILE).read_text())["rosbag2_bagfile_information"]
    names = info["relative_file_paths"]
    assert len(names) >= 4 and names == [f"split_{i}.mcap" for i in range(len(names))]
    assert sorted(p.name for p in bag.glob("*.mcap")) == sorted(names)
    assert [f["path"] for f in info["files"]] == names
    assert sum(f["message_count"] for f in info["files"]) == info["message_count"] == 2 * n
    for name in names[:-1]:         # split once over the size: by at most a chunk and a summary
        assert max_bag_size <= (bag / name).stat().st_size < max_bag_size + 2048 + 8192, name
    # every file is a bag of its own: the run's settings, and every topic known when it began
    # (a topic enters at its first message)
    topics = []
    for name in names:
        single = BagReader(bag / name)
        assert single.metadata[METADATA_RECORD] == {"config": RUN_CONFIG}
        assert set(topics[-1] if topics else ()) <= set(single.topics)
        topics.append(single.topics)
    assert set(topics[-1]) == {"/mentor/state", "/observer/experience"}
    assert steps_in(bag) == list(range(n)) == steps_in(bag, "/observer/experience")
    reader = BagReader(bag)
    assert reader.message_count == 2 * n and reader.files == [bag / name for name in names]
    assert [m.log_time for m in reader.messages()] == sorted(m.log_time
                                                            for m in reader.messages())
    assert main(["bag", "info", str(bag)]) == 0
    assert f"files:    {', '.join(names)}" in capsys.readouterr().out
    assert main(["learn", str(bag), "--out", str(tmp_path / "estimates.json")]) == 0
    assert f"{n - 1} mentor and {n - 1} observer transitions" in capsys.readouterr().out
    assert main(["bag", "repair", str(bag), "--out", str(tmp_path / "repaired")]) == 0
    assert capsys.readouterr().out.count("(the file was complete)") == len(names)
    assert steps_in(tmp_path / "repaired") == list(range(n))


def test_a_sigkilled_split_bag_loses_only_the_open_chunk(publishers, nodes, tmp_path):
    executor, pubs = publishers
    bag = tmp_path / "split"
    proc = recorder(nodes, bag, max_bag_size=16384, chunk_size=2048)
    n = 600
    publish(executor, pubs, nodes, range(n))
    assert spin_until(executor, lambda: kept_after_repair(bag, tmp_path / "copy") == 2 * n, 15,
                      nodes.alive, period=0.2), nodes.describe()
    proc.kill()
    assert proc.wait(15) == -signal.SIGKILL
    reports = repair(bag, tmp_path / "repaired")
    assert len(reports) >= 3 and all(r.complete for r in reports[:-1])
    assert not reports[-1].complete
    assert steps_in(tmp_path / "repaired") == list(range(n))


def test_the_recording_stops_at_max_total_size(publishers, nodes, tmp_path):
    executor, pubs = publishers
    bag = tmp_path / "capped"
    limit = 40 * 1024
    recorder(nodes, bag, max_total_size=limit, chunk_size=4096)
    n = 1000        # (no more than the publishers' depth: DDS drops what a keep-last history
    #                  holds no more, acknowledged or not)
    publish(executor, pubs, nodes, range(n))
    assert spin_until(executor, lambda: (bag / METADATA_FILE).exists(), 15, nodes.alive), \
        nodes.describe()
    assert nodes.alive()                # the bag is closed, the node still runs
    assert nodes.stop("recorder") == 0, nodes.describe()
    assert "max_total_size" in nodes.stderr("recorder")
    size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
    # the records stop short of the limit; the summary and indexes written at close come on top
    assert size < limit + 8192, size
    # what was recorded of each stream is where it began (the recorder takes a topic's queued
    # messages in batches: the limit may come before the other topic's first)
    streams = [steps_in(bag, topic) for topic in ("/mentor/state", "/observer/experience")]
    assert 0 < sum(map(len, streams)) < n
    assert all(steps == list(range(len(steps))) for steps in streams)


def test_a_bag_split_by_duration_keeps_the_settings_in_custom_data(publishers, nodes, tmp_path,
                                                                   capsys):
    """`max_bag_duration` as `ros2 bag record --max-bag-duration`: four bursts 0.4 s apart into
    files of at most 0.3 s each, every file starting with the first message more than 0.3 s
    after the previous file's first; the run's settings in metadata.yaml's custom_data."""
    executor, pubs = publishers
    bag = tmp_path / "timed"
    recorder(nodes, bag, max_bag_duration=0.3, chunk_size=2048)
    bursts, n = 4, 50
    for burst in range(bursts):
        if burst:
            time.sleep(0.4)
        publish(executor, pubs, nodes, range(burst * n, (burst + 1) * n))
    assert nodes.stop("recorder") == 0, nodes.describe()
    info = yaml.safe_load((bag / METADATA_FILE).read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"] == {METADATA_RECORD: RUN_CONFIG}
    starts = []
    for file in BagReader(bag).files:
        times = [m.log_time for m in BagReader(file).messages()]
        assert times[-1] - times[0] <= 0.3e9, file
        starts.append(times[0])
    assert len(starts) >= bursts
    assert all(later - earlier > 0.3e9 for earlier, later in zip(starts, starts[1:]))
    assert steps_in(bag) == list(range(bursts * n))
    assert main(["learn", str(bag)]) == 0       # (its settings from custom_data)
    assert "equals" not in capsys.readouterr().out      # (no learner was recorded)


def test_a_recorder_that_stalls_misses_no_estimate(nodes, monitor, tmp_path):
    """The estimate topics keep one message, so a recorder that has not acknowledged an estimate
    when the next is published would lose it. The learner waits for every subscriber's
    acknowledgement first (em_learner.ESTIMATE_ACK_SECONDS at most): a recorder stopped
    (SIGSTOP) for a second and a half in a free run, while fits go on, still records every
    estimate the learner reported."""
    node, executor = monitor
    bag = tmp_path / "bag"
    run = RunConfig(ProtocolConfig(t_max=3000, step=200, seed=1), mode="free", rate=500.0)
    start_as_launched(nodes, tmp_path, run, bag, monitor=True)
    assert spin_until(executor, lambda: len(node.fits) >= 3, 120, nodes.alive), nodes.describe()
    frozen = nodes.procs["recorder"]
    frozen.send_signal(signal.SIGSTOP)
    try:        # (fits fall due meanwhile: a stall, not a check)
        spin_until(executor, lambda: False, 1.5, nodes.alive)
    finally:
        frozen.send_signal(signal.SIGCONT)
    for simulator in SIMULATORS:
        assert nodes.procs[simulator].wait(120) == 0, nodes.describe()
    assert nodes.stop("em_learner") == 0, nodes.describe()
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()
    spin_until(executor, lambda: False, 0.5)    # the last statuses in
    reader = BagReader(bag)
    statuses = [contract.decode_diagnostics(deserialize_message(m.data, DiagnosticArray))[0]
                for m in reader.messages(["/learner/diagnostics"])]
    policies = list(reader.messages(["/learner/policy"]))
    assert [s["fit"] for s in statuses] == list(range(len(statuses))), statuses
    assert len(statuses) >= len(node.fits) and statuses[-1]["T"] == 3000
    assert len(policies) == len(statuses), [m.log_time for m in policies]
