"""Split bags: the writer splits by duration as `ros2 bag record --max-bag-duration` does (and by
size), and `learn`, `bag info` and `bag repair` read a split bag as the one it was split from.
(The replayer: tests/ros/test_bags_ros.py; the recorder: there and in
tests/reliability/test_reliability_recorder.py.) No DDS."""

import json

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from imitation_ros.bags import BagReader, BagWriter
from imitation_ros.bags.format import METADATA_FILE
from imitation_ros.cli.main import main
from imitation_ros.config import ProtocolConfig, RunConfig
from support.bag_support import write_live_bag

CONFIG = RunConfig(ProtocolConfig(t_max=200, step=100, seed=3))


def expected_files(times: list[int], max_duration_ns: int) -> list[list[int]]:
    """rosbag2's rule, written out: a message logged more than the duration after the first
    message of the open file starts the next file."""
    files: list[list[int]] = []
    for t in times:
        if not files or t - files[-1][0] > max_duration_ns:
            files.append([])
        files[-1].append(t)
    return files


@given(st.lists(st.integers(0, 5000), min_size=1, max_size=60),
       st.integers(1, 2000))
@settings(max_examples=30, deadline=None)
def test_split_by_duration_as_rosbag2(tmp_path_factory, gaps, max_duration_us):
    times = [1_000_000_000 + 1000 * sum(gaps[:i + 1]) for i in range(len(gaps))]
    bag = tmp_path_factory.mktemp("split") / "bag"
    with BagWriter(bag, max_bag_duration=max_duration_us * 1e-6) as writer:
        writer.add_topic("/t", "std_msgs/msg/String")
        for i, t in enumerate(times):
            writer.write("/t", i.to_bytes(4, "little"), log_time=t)
    expected = expected_files(times, max_duration_us * 1000)
    reader = BagReader(bag)
    assert [f.name for f in reader.files] == [f"bag_{i}.mcap" for i in range(len(expected))]
    assert [[m.log_time for m in BagReader(f).messages()] for f in reader.files] == expected
    assert [m.data for m in reader.messages()] == [i.to_bytes(4, "little")
                                                  for i in range(len(times))]
    info = yaml.safe_load((bag / METADATA_FILE).read_text())["rosbag2_bagfile_information"]
    assert [f["message_count"] for f in info["files"]] == [len(f) for f in expected]
    assert [f["duration"]["nanoseconds"] for f in info["files"]] == \
        [f[-1] - f[0] for f in expected]


def resplit(source, target, **options):
    """``source``'s messages, metadata records and custom_data written again, split as
    ``options`` say."""
    reader = BagReader(source)
    with BagWriter(target, chunk_size=4096, custom_data=reader.custom_data, **options) as writer:
        for name, record in reader.metadata.items():
            if name != "rosbag2":
                writer.add_metadata(name, record)
        for topic, info in reader.topics.items():
            writer.add_topic(topic, info.msgtype, info.offered_qos_profiles, info.type_hash)
        for m in reader.messages():
            writer.write(m.topic, m.data, m.log_time, m.publish_time)
    return target


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """One live bag whole, split by size and split by duration, and `learn`'s estimates on
    the whole one."""
    root = tmp_path_factory.mktemp("live")
    whole = root / "whole"
    write_live_bag(whole, CONFIG, spacing_ns=1000)
    out = {"whole": whole, "by_size": resplit(whole, root / "by_size", max_bag_size=16 * 1024),
           "by_duration": resplit(whole, root / "by_duration", max_bag_duration=50e-6)}
    assert main(["learn", str(whole), "--out", str(root / "whole.json")]) == 0
    return out, json.loads((root / "whole.json").read_text())["models"]["unfactored"]


@pytest.mark.parametrize("name", ["by_size", "by_duration"])
def test_learn_info_and_repair_read_a_split_bag_as_the_whole(bags, name, tmp_path, capsys):
    paths, whole_estimates = bags
    whole, split = BagReader(paths["whole"]), BagReader(paths[name])
    assert len(split.files) >= 3 and len(whole.files) == 1
    assert list(split.messages()) == list(whole.messages())

    out = tmp_path / "estimates.json"
    assert main(["learn", str(paths[name]), "--out", str(out)]) == 0
    assert "equals the live learner's final fit" in capsys.readouterr().out
    estimates = json.loads(out.read_text())["models"]["unfactored"]
    timing = ("fit_seconds",)
    assert {k: v for k, v in estimates.items() if k != "fit_report"} == \
        {k: v for k, v in whole_estimates.items() if k != "fit_report"}
    assert estimates["recorded"]["same_policy"] and estimates["recorded"]["same_fit"]
    assert {k: v for k, v in estimates["fit_report"].items() if k not in timing} == \
        {k: v for k, v in whole_estimates["fit_report"].items() if k not in timing}

    assert main(["bag", "info", str(paths[name])]) == 0
    printed = capsys.readouterr().out
    assert f"files:    {', '.join(f.name for f in split.files)}\n" in printed
    assert f"messages: {whole.message_count}\n" in printed
    for topic, info in whole.topics.items():
        assert f"  {info.msgtype}  {info.message_count} msgs  " in printed, topic
    assert "custom data: imitation_ros/run" in printed

    # repair: a complete split bag comes back whole; with its last file cut short, every file
    # before it whole and a prefix of the last
    assert main(["bag", "repair", str(paths[name]), "--out", str(tmp_path / "repaired")]) == 0
    repaired = BagReader(tmp_path / "repaired")
    assert repaired.files == [tmp_path / "repaired" / f.name for f in split.files]
    assert list(repaired.messages()) == list(whole.messages())
    assert repaired.custom_data == split.custom_data
    killed = tmp_path / "killed"
    killed.mkdir()
    for file in split.files[:-1]:
        (killed / file.name).write_bytes(file.read_bytes())
    last = split.files[-1].read_bytes()
    (killed / split.files[-1].name).write_bytes(last[:len(last) // 2])
    capsys.readouterr()
    assert main(["bag", "repair", str(killed), "--out", str(tmp_path / "killed_repaired")]) == 0
    kept_bag = BagReader(tmp_path / "killed_repaired")
    kept = list(kept_bag.messages())
    # no metadata.yaml to take custom_data from: the run's settings come from their record
    assert kept_bag.custom_data == split.custom_data != {}
    before_last = sum(BagReader(f).message_count for f in split.files[:-1])
    assert before_last <= len(kept) < whole.message_count
    assert kept == list(whole.messages())[:len(kept)]
