"""Our bags in other tools' hands: rosbags' AnyReader reads them (split ones too), rosbags-convert
turns them into another MCAP or sqlite3 bag with no message lost, and `imitation-ros learn`
reads every one of those, refusing to guess the run's settings where the conversion dropped
them (and equal to the live learner once they are given). What the conversion keeps and drops
is measured here (docs/bags.md states it). No DDS."""

import json
import shutil
import subprocess
import sys

import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_types_from_msg

from imitation_ros.bags import BagReader, open_bag
from imitation_ros.bags.format import METADATA_FILE, METADATA_RECORD
from imitation_ros.bags.refit import compact_policy_json, recorded_config
from imitation_ros.cli.main import main
from imitation_ros.config import ProtocolConfig, RunConfig
from support.bag_support import rosbags_convert, settings_flags, write_live_bag

CONFIG = RunConfig(ProtocolConfig(t_max=200, step=50, seed=11), model="factored", run=2)
#: rosbags-convert's options for each target, and the reader `learn` takes for it.
CONVERSIONS = {
    "mcap zstd": (["--dst-storage", "mcap", "--compress", "zstd", "--compress-mode", "storage"],
                  "BagReader"),
    "mcap": (["--dst-storage", "mcap"], "BagReader"),
    "sqlite3": ([], "RosbagsBagReader"),
    "mcap, zstd file": (["--dst-storage", "mcap", "--compress", "zstd", "--compress-mode",
                         "file"], "RosbagsBagReader"),
}


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A live run's bag, its estimates as `learn` gives them, and rosbags-convert's copies."""
    root = tmp_path_factory.mktemp("conversion")
    bag = root / "bag"
    session, fits = write_live_bag(bag, CONFIG, bad_at=33, spacing_ns=1000)
    estimates = root / "estimates.json"
    assert main(["learn", str(bag), "--out", str(estimates)]) == 0
    converted = {name: rosbags_convert(bag, root / name.replace(" ", "_").replace(",", ""),
                                       *options) for name, (options, _) in CONVERSIONS.items()}
    return bag, json.loads(estimates.read_text())["models"]["factored"], converted


def contents(reader):
    return [(m.topic, m.msgtype, m.data, m.log_time) for m in reader.messages()]


def fields(definition: str, msgtype: str) -> dict:
    """A definition as rosbags parses it (comments and layout aside)."""
    return get_types_from_msg(definition, msgtype)


def test_anyreader_reads_our_bags_split_or_not(tmp_path):
    for name, options in (("one", {}), ("by_size", {"max_bag_size": 8192}),
                          ("by_duration", {"max_bag_duration": 1e-4})):
        bag = tmp_path / name
        write_live_bag(bag, CONFIG, spacing_ns=1000, **options)
        ours = BagReader(bag)
        assert (len(ours.files) > 2) == bool(options), ours.files
        with AnyReader([bag]) as reader:
            theirs = [(c.topic, c.msgtype, bytes(raw), t)
                      for c, t, raw in reader.messages(reader.connections)]
            assert theirs == [(t, m, bytes(d), lt) for t, m, d, lt in contents(ours)]
            # each message decodes with the types rosbags reads from the bag's own schemas
            for (connection, _, raw), (_, _, data, _) in zip(
                    reader.messages(reader.connections), contents(ours)):
                assert reader.deserialize(raw, connection.msgtype) is not None
            counts = {c.topic: c.msgcount for c in reader.connections}
        by_topic = {}
        for topic, count in counts.items():     # (a split bag: one connection per file)
            by_topic[topic] = by_topic.get(topic, 0) + count
        assert by_topic == {t: info.message_count for t, info in ours.topics.items()}


@pytest.mark.parametrize("name", list(CONVERSIONS))
def test_rosbags_convert_loses_no_message(live, name):
    bag, _, converted = live
    original, copy = BagReader(bag), open_bag(converted[name])
    assert type(copy).__name__ == CONVERSIONS[name][1]
    assert contents(copy) == contents(original)
    with AnyReader([converted[name]]) as reader:      # rosbags reads its own output the same
        assert [(c.topic, c.msgtype, bytes(raw), t) for c, t, raw in
                reader.messages(reader.connections)] == contents(original)
    for topic, info in original.topics.items():
        kept = copy.topics[topic]
        assert (kept.msgtype, kept.message_count, kept.offered_qos_profiles, kept.type_hash) == \
            (info.msgtype, info.message_count, info.offered_qos_profiles, info.type_hash)
        assert fields(kept.definition, kept.msgtype) == fields(info.definition, info.msgtype)

    # what it drops: the run's settings, wherever they were; the publish times (sent) become
    # the log times (received); the MCAP records (a rosbag2 record is written anew)
    info = yaml.safe_load((converted[name] / METADATA_FILE).read_text())
    info = info["rosbag2_bagfile_information"]
    assert info["custom_data"] is None and info["ros_distro"] == "rosbags"
    assert METADATA_RECORD not in copy.metadata and recorded_config(copy) is None
    assert all(m.publish_time == m.log_time for m in copy.messages())
    assert any(m.publish_time != m.log_time for m in original.messages())


def learn(*args):
    command = [sys.executable, "-m", "imitation_ros.cli.main", "learn", *map(str, args)]
    return subprocess.run(command, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("name", ["mcap zstd", "sqlite3"])
def test_learn_refuses_to_guess_the_settings_a_conversion_dropped(live, name, tmp_path):
    bag, estimates, converted = live
    done = learn(converted[name])
    errors = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(errors) == 1 and "Traceback" not in done.stderr, \
        done.stderr
    assert "holds no run settings" in errors[0]
    for flag in ("--model", "--mode", "--seed", "--run", "--step", "--map", "--n-iter", "--tol",
                 "--tau-prior", "--pi-prior", "--em-init", "--em-warm-start", "--run-config"):
        assert f"{flag} " in errors[0], (flag, errors[0])
    # one flag short is still refused, naming that one
    flags = settings_flags(CONFIG)
    at = flags.index("--seed")
    done = learn(converted[name], *flags[:at], *flags[at + 2:])
    assert done.returncode == 2 and "give --run-config FILE (the run.json beside the " \
        "original bag) or --seed as" in done.stderr, done.stderr

    # with the flags, or the run's run.json, the live learner's estimates; errors against the
    # truth only with run.json (the flags do not give the world: slip, gamma, epsilon)
    run_json = tmp_path / "run.json"
    run_json.write_text(CONFIG.to_json())
    for given, evaluated in ((flags, False), (["--run-config", run_json], True)):
        out = tmp_path / "estimates.json"
        done = learn(converted[name], *given, "--out", out, "--force")
        assert done.returncode == 0, done.stderr
        assert "equals the live learner's final fit" in done.stdout, done.stdout
        result = json.loads(out.read_text())["models"]["factored"]
        for key in ("fits", "seed", "pi_hat", "tau_hat", "counts", "recorded"):
            assert result[key] == estimates[key], key
        assert ("pi_error" in result["fit_report"]) == evaluated


def test_learn_takes_the_settings_from_custom_data_alone_and_flags_override(tmp_path):
    bag = tmp_path / "bag"
    session, fits = write_live_bag(bag, CONFIG, record=False, spacing_ns=1000)
    info = yaml.safe_load((bag / METADATA_FILE).read_text())["rosbag2_bagfile_information"]
    assert RunConfig.from_json(info["custom_data"][METADATA_RECORD]) == CONFIG
    assert METADATA_RECORD not in BagReader(bag).metadata
    out = tmp_path / "estimates.json"
    done = learn(bag, "--out", out)
    assert done.returncode == 0 and "equals the live learner's final fit" in done.stdout, \
        done.stdout + done.stderr
    result = json.loads(out.read_text())["models"]["factored"]
    assert result["fits"] == len(fits) == 4
    assert result["pi_hat"] == compact_policy_json(session.learner.pi_hat)
    # a bare file keeps custom_data in its rosbag2 record
    (mcap,) = bag.glob("*.mcap")
    assert recorded_config(BagReader(mcap)) == CONFIG
    # a setting other than the run's: another refit, not compared with the live one
    done = learn(bag, "--seed", 12)
    assert done.returncode == 0 and "(seed 12)" in done.stdout and "live" not in done.stdout, \
        done.stdout
    done = learn(bag, "--seed", 11)     # the run's own: still the live learner
    assert "equals the live learner's final fit" in done.stdout, done.stdout


@pytest.mark.parametrize("name", ["sqlite3", "mcap, zstd file"])
@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_damaged_converted_bag_is_refused_in_one_line(live, name, damage, tmp_path):
    _, _, converted = live
    bag = tmp_path / "bag"
    shutil.copytree(converted[name], bag)
    (file,) = [f for f in bag.iterdir() if f.name != METADATA_FILE]
    data = file.read_bytes()
    file.write_bytes(data[:len(data) // 3] if damage == "truncated" else bytes(range(256)) * 20)
    for command in (["bag", "info", bag], ["learn", bag, *settings_flags(CONFIG)]):
        done = subprocess.run([sys.executable, "-m", "imitation_ros.cli.main",
                               *map(str, command)], capture_output=True, text=True, timeout=60)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and "rosbags cannot read" in lines[0], \
            done.stderr
