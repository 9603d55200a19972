"""Crafted bags against every reader of bags: `imitation-ros learn`, `bag info`, `bag repair` and
the replayer. Each file is built here, by hand, and is tiny (what it claims is not).

A bad file gives one line, exit 2, no traceback, in bounded memory and time: every command runs
in a process whose address space is limited to 1.5 GB, so a size believed before it is checked
shows as a MemoryError (or a kill), not as a slow machine. `bag repair` instead writes what it
could read and names what it could not (exit 0). A bad message in a good bag is what it is to
the live learner: rejected and counted; a forged estimate is left out of the comparison.
The commands of a case run side by side with those of the others (support/side_by_side.py).
"""

import os
import resource
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
import yaml
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.writer import MCAP0_MAGIC
from rclpy.serialization import serialize_message

from imitation_ros.bags import BagReader, BagWriter, message_definition, type_name_of
from imitation_ros.bags.format import MAX_CUSTOM_DATA, METADATA_FILE, METADATA_RECORD
from imitation_ros.bags.refit import session_settings
from imitation_ros.config import MAX_RUN_JSON, ProtocolConfig, RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.session import LearnerSession
from imitation_ros.messages import Experience, MentorState
from imitation_ros.ros import contract
from imitation_ros.ros.system import node_command
from support.bag_support import DEFAULT_FLAGS
from support.side_by_side import Command, side_by_side

#: `learn` on a crafted bag (which holds no run settings)
LEARN = ("learn", *DEFAULT_FLAGS)

INT64 = "std_msgs/msg/Int64MultiArray"
TOPIC = "/mentor/state"
#: The address space of every command run here: numpy, the learner and DDS fit in it, a
#: believed 4 GiB does not.
ADDRESS_SPACE = 1_500_000_000
GiB = 2 ** 30
MAGIC_STRINGS = ("Traceback", "MemoryError", "RecursionError")


# -- building MCAP files by hand ----------------------------------------------------------------
def records(*items) -> bytes:
    """The records ``items`` (mcap's, or bytes as they are) as a file holds them."""
    builder = RecordBuilder()
    for item in items:
        if isinstance(item, bytes):
            builder.write(item)
        else:
            item.write(builder)
    return builder.end()


def raw(opcode: int, length: int, body: bytes) -> bytes:
    """A record whose length field says ``length``, whatever ``body`` holds."""
    return struct.pack("<BQ", opcode, length) + body


def state(step: int) -> bytes:
    return serialize_message(contract.encode_mentor_state(step, step == 0, step % 7))


def content(*messages: Message) -> bytes:
    """A chunk's records: the schema and channel of /mentor/state, then ``messages``."""
    return records(Schema(1, message_definition(INT64).encode(), "ros2msg", INT64),
                   Channel(1, TOPIC, "cdr", {}, 1), *messages)


def plain(data: bytes, start: int = 1, end: int = 100) -> Chunk:
    return Chunk("", data, end, start, zlib.crc32(data), len(data))


def rle_zstd(blocks: int, frame_size: int | None = None) -> bytes:
    """A zstd frame of ``blocks`` RLE blocks of 128 KiB of zeros each (4 bytes a block), with
    ``frame_size`` as its header's content size if given: a bomb written in microseconds."""
    descriptor = 0x00 if frame_size is None else 0xC0      # no content size, or 8 bytes of it
    out = struct.pack("<IB", 0xFD2FB528, descriptor) + bytes([7 << 3])     # 128 KiB window
    if frame_size is not None:
        out += struct.pack("<Q", frame_size)

    def block(last: int) -> bytes:
        return struct.pack("<I", (128 * 1024) << 3 | 1 << 1 | last)[:3] + b"\0"

    return out + block(0) * (blocks - 1) + block(1)


def mcap(chunks=(), metadata=(), statistics=None, summary_extra=()) -> bytes:
    """An MCAP file: header, metadata records, ``chunks``, and a summary that indexes them and
    holds the schema and channel of :func:`content`, as our writer lays a file out."""
    out = bytearray(MCAP0_MAGIC) + records(Header("ros2", "crafted"))
    indexes = []
    for record in metadata:
        indexes.append(MetadataIndex(len(out), len(records(record)), record.name))
        out += records(record)
    for chunk in chunks:
        data = records(chunk)
        indexes.append(ChunkIndex(
            chunk_length=len(data), chunk_start_offset=len(out), compression=chunk.compression,
            compressed_size=len(chunk.data), message_end_time=chunk.message_end_time,
            message_index_length=0, message_index_offsets={},
            message_start_time=chunk.message_start_time,
            uncompressed_size=chunk.uncompressed_size))
        out += data
    out += records(DataEnd(0))
    summary_start = len(out)
    statistics = statistics or Statistics(
        attachment_count=0, channel_count=1, channel_message_counts={1: len(chunks)},
        chunk_count=len(chunks), message_count=len(chunks), message_end_time=100,
        message_start_time=1, metadata_count=len(metadata), schema_count=1)
    out += records(Schema(1, message_definition(INT64).encode(), "ros2msg", INT64),
                   Channel(1, TOPIC, "cdr", {}, 1), statistics, *indexes, *summary_extra)
    return bytes(out + records(Footer(summary_start, 0, 0)) + MCAP0_MAGIC)


def write(path, data: bytes):
    path.write_bytes(data)
    return path


# -- running the commands, bounded ---------------------------------------------------------------
def _limit_address_space():
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


def run(command: list[str], env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(command, capture_output=True, text=True, timeout=120,
                          preexec_fn=_limit_address_space, env={**os.environ, **(env or {})})


def imitation_ros(*args, env=None) -> subprocess.CompletedProcess:
    return run(cli(*args).argv, env)


def cli(*args, env=None) -> Command:
    """`imitation-ros ARGS`, bounded, to run side by side."""
    return Command([sys.executable, "-m", "imitation_ros.cli.main", *map(str, args)], env or {},
                   preexec_fn=_limit_address_space)


def replayer(bag, *ros_args) -> Command:
    """The replayer of ``bag``, bounded, to run side by side."""
    return Command(node_command("replayer", "-p", f"bag:={bag}", *ros_args),
                   preexec_fn=_limit_address_space)


def refused(proc, *words) -> str:
    """Exit 2 and one error line naming the problem; the line."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert not any(word in proc.stderr for word in MAGIC_STRINGS), proc.stderr
    # (tqdm's bar, erased with carriage returns, may share the line)
    errors = [line for line in proc.stderr.split("\n") if "error" in line]
    assert len(errors) == 1, proc.stderr
    for word in words:
        assert word in errors[0], (word, proc.stderr)
    return errors[0]


def repaired(proc, *words) -> str:
    """`bag repair` wrote a bag (exit 0) and its report names each of ``words``."""
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr)
    assert not any(word in proc.stderr for word in MAGIC_STRINGS), proc.stderr
    for word in words:
        assert word in proc.stdout, (word, proc.stdout)
    return proc.stdout


# -- chunks that claim, or expand to, far more than they hold ------------------------------------
BOMBS = {
    # 4 GiB of zeros in 128 KB, and the chunk says so
    "honest 4 GiB": (lambda: Chunk("zstd", rle_zstd(32768), 100, 1, 0, 4 * GiB),
                     "holds 4 GiB decompressed, more than the limit of 256 MiB"),
    # the same frame (its header says 4 GiB too) in a chunk that claims 1000 bytes
    "4 GiB claiming 1000 bytes": (
        lambda: Chunk("zstd", rle_zstd(32768, 4 * GiB), 100, 1, 0, 1000),
        "decompresses to more than 1000 bytes, not the 1000 it states"),
    # a chunk whose uncompressed length is 2**40
    "2**40 bytes": (lambda: Chunk("zstd", rle_zstd(8), 100, 1, 0, 2 ** 40),
                    "holds 1 TiB decompressed"),
    # 100 MiB of zeros (under the limit): records of opcode 0, 9 bytes each, once skipped
    "100 MiB of zeroed records": (
        lambda: Chunk("zstd", rle_zstd(800), 100, 1, zlib.crc32(bytes(800 * 128 * 1024)),
                      800 * 128 * 1024),
        "holds a record of opcode 0x00, which no chunk holds"),
}


def every_reader_of_a_bomb(case, name):
    make, _ = BOMBS[name]
    bag = write(case.directory / "bomb.mcap", mcap([make()]))
    return {"learn": cli(*LEARN, bag), "info": cli("bag", "info", bag),
            "repair": cli("bag", "repair", bag, "--out", case.directory / "out.mcap"),
            "replayer": replayer(bag)}


@side_by_side(every_reader_of_a_bomb)
@pytest.mark.parametrize("name", BOMBS)
def test_a_chunk_bomb_is_refused_before_it_is_decompressed(outcome, name):
    _, words = BOMBS[name]
    bag, procs = outcome.directory / "bomb.mcap", outcome.procs
    assert bag.stat().st_size < 200_000
    line = refused(procs["learn"], words)
    assert str(bag) in line
    # the summary alone is sound: bag info needs no chunk
    assert procs["info"].returncode == 0
    report = repaired(procs["repair"], "0 messages kept", "unreadable", words)
    assert "no readable summary" not in report      # the file was closed; its chunk is bad
    assert BagReader(outcome.directory / "out.mcap").message_count == 0
    refused(procs["replayer"], words)


def readers_with_chunk_limits(case):
    data = content(*(Message(1, step + 1, state(step), step + 1, step) for step in range(200)))
    bag = write(case.directory / "bag.mcap", mcap([plain(data, 1, 200)]))
    case.notes["chunk"] = len(data)
    return {"small": cli(*LEARN, bag, env={"IMITATION_ROS_MAX_CHUNK_BYTES": "4096"}),
            "replayer": replayer(bag, "-p", "max_chunk_bytes:=4096"),
            "lots": cli(*LEARN, bag, env={"IMITATION_ROS_MAX_CHUNK_BYTES": "lots"}),
            "enough": cli(*LEARN, bag, env={"IMITATION_ROS_MAX_CHUNK_BYTES": str(len(data))})}


@side_by_side(readers_with_chunk_limits)
def test_the_chunk_limit_can_be_lowered_and_raised(outcome):
    """IMITATION_ROS_MAX_CHUNK_BYTES for the commands, max_chunk_bytes for the replayer."""
    procs = outcome.procs
    assert outcome.notes["chunk"] > 4096
    refused(procs["small"], "more than the limit of 4 KiB")
    refused(procs["replayer"], "more than the limit of 4 KiB")
    refused(procs["lots"], "IMITATION_ROS_MAX_CHUNK_BYTES must be a positive number of bytes")
    done = procs["enough"]
    assert done.returncode == 0 and "199 mentor" in done.stdout, done.stderr


def learn_three_overlapping_chunks(case):
    chunks = [plain(content(Message(1, t, state(t), t, t)), 1, 100) for t in (1, 50, 100)]
    bag = write(case.directory / "bag.mcap", mcap(chunks))
    size = chunks[0].uncompressed_size
    return {held: cli(*LEARN, bag, env={"IMITATION_ROS_MAX_CHUNK_BYTES": str(held * size)})
            for held in (2, 3)}


@side_by_side(learn_three_overlapping_chunks)
def test_overlapping_chunks_count_together_against_the_limit(outcome):
    """Merging chunks into log-time order holds every chunk whose time range overlaps."""
    refused(outcome.procs[2], "overlaps in time with chunks held")
    assert outcome.procs[3].returncode == 0


# -- records that lie about what they hold ---------------------------------------------------------
def learn_and_repair_a_message_without_channel(case):
    bag = write(case.directory / "bag.mcap",
                mcap([plain(content(Message(7, 1, state(0), 1, 0)))]))
    return {"learn": cli(*LEARN, bag),
            "repair": cli("bag", "repair", bag, "--out", case.directory / "out.mcap")}


@side_by_side(learn_and_repair_a_message_without_channel)
def test_a_message_on_an_unknown_channel(outcome):
    refused(outcome.procs["learn"], "on channel 7, which the file does not define")
    repaired(outcome.procs["repair"], "0 messages kept", "1 message without a channel dropped")


SUMMARY_LIES = {
    "a record of 2**60 bytes": raw(0x0B, 2 ** 60, bytes(40)),
    "a schema name of 2**31 bytes": raw(0x03, 6, struct.pack("<HI", 2, 2 ** 31)),
    "zeroed bytes": bytes(40),
}


def readers_of_a_lying_summary(case, name):
    bag = write(case.directory / "bag.mcap",
                mcap([plain(content(Message(1, 1, state(0), 1, 0)))],
                     summary_extra=[SUMMARY_LIES[name]]))
    return {"learn": cli("learn", bag), "info": cli("bag", "info", bag),
            "repair": cli("bag", "repair", bag, "--out", case.directory / "out.mcap")}


@side_by_side(readers_of_a_lying_summary)
@pytest.mark.parametrize("name", SUMMARY_LIES)
def test_a_summary_that_lies_about_a_length(outcome, name):
    for command in ("learn", "info"):
        refused(outcome.procs[command], "not a readable MCAP file")
    repaired(outcome.procs["repair"], "1 messages kept", "unreadable", "no readable summary")


def info_on_a_chunk_index_outside_the_data(case):
    chunk = plain(content(Message(1, 1, state(0), 1, 0)))
    index = ChunkIndex(chunk_length=100, chunk_start_offset=10 ** 12, compression="",
                       compressed_size=1, message_end_time=1, message_index_length=0,
                       message_index_offsets={}, message_start_time=1, uncompressed_size=1)
    return cli("bag", "info", write(case.directory / "bag.mcap",
                                    mcap([chunk], summary_extra=[index])))


@side_by_side(info_on_a_chunk_index_outside_the_data)
def test_a_chunk_index_pointing_outside_the_data(outcome):
    refused(outcome.proc, "outside the data section")


# -- bad messages in a good bag ------------------------------------------------------------------
def learn_junk_and_an_oversized_message(case):
    values = 25 * 2 ** 20
    huge = Message(1, 3, b"\0\1\0\0" + struct.pack("<IIIxxxx", 0, 0, values) +
                   bytes(8 * values), 3, 2)
    data = content(Message(1, 1, state(0), 1, 0), Message(1, 2, b"\0\1\0\0junk\xff\xff", 2, 1),
                   huge, Message(1, 4, state(1), 4, 3))
    chunk = Chunk("zstd", zstandard.ZstdCompressor().compress(data), 4, 1, zlib.crc32(data),
                  len(data))
    return cli(*LEARN, write(case.directory / "bag.mcap", mcap([chunk])))


@side_by_side(learn_junk_and_an_oversized_message)
def test_junk_cdr_and_an_oversized_message_are_rejected_and_counted(outcome):
    """Junk where a mentor/state message should be, and an Int64MultiArray of 25 million
    zeros (200 MiB: compressed, 6 KB), which decoding would make a list of."""
    assert (outcome.directory / "bag.mcap").stat().st_size < 100_000
    done = outcome.proc
    assert done.returncode == 0, done.stderr
    assert "rejected: mentor_bad_layout 1, mentor_undecodable 1" in done.stdout, done.stdout
    assert "1 mentor and 0 observer transitions" in done.stdout


def live_bag(path, forged):
    """A recorded run (its config, the learner's input streams, the fits and estimates a
    learner fed them published) followed by ``forged`` learner/policy and diagnostics."""
    config = RunConfig(ProtocolConfig(t_max=200, step=100, seed=2))
    session = LearnerSession(**session_settings(config))
    run_ = ImitationRun(config.protocol, config.model)
    with BagWriter(path) as writer:
        writer.add_metadata(METADATA_RECORD, {"config": config.to_json()})
        for name in ("mentor/state", "observer/experience", "learner/policy",
                     "learner/diagnostics"):
            spec = contract.TOPICS[name]
            writer.add_topic(f"/{name}", type_name_of(spec.msg_type), [spec.qos])
        clock = iter(range(1, 10 ** 6))

        def publish(name, msg):
            writer.write(f"/{name}", serialize_message(msg), next(clock))

        publish("mentor/state", contract.encode_mentor_state(0, True, run_.mentor_env.state))
        session.mentor(MentorState(0, True, run_.mentor_env.state))
        publish("observer/experience",
                contract.encode_experience(0, True, run_.observer_env.state, -1))
        session.experience(Experience(0, True, run_.observer_env.state, -1))
        for step in range(1, 201):
            mentor, _ = run_.mentor_step()
            publish("mentor/state", contract.encode_mentor_state(step, False, mentor))
            session.mentor(MentorState(step, False, mentor))
            observer, action, _ = run_.observer_step()
            publish("observer/experience",
                    contract.encode_experience(step, False, observer, action))
            session.experience(Experience(step, False, observer, action))
            while session.fit_due():
                fit = session.fit()
                publish("learner/policy", contract.encode_policy(session.learner.pi_hat))
                publish("learner/diagnostics", contract.encode_diagnostics("em_learner", "fit",
                                                                           fit))
        for name, msg in forged:
            publish(name, msg)
    return path


def learn_a_run_with_forged_estimates(case):
    mdp = ProtocolConfig().mdp()
    nan = np.full((mdp.n_states, mdp.n_actions), 1 / mdp.n_actions)
    nan[3, 1] = np.nan
    forged_fit = contract.encode_diagnostics("em_learner", "fit", {"fit": 1})
    forged_fit.status[0].values[0].value = "not a number"
    return cli("learn", live_bag(case.directory / "bag", [
        ("learner/policy", contract.encode_policy(nan)),
        ("learner/policy", contract.encode_policy(np.full((3, 5), 0.2))),
        ("learner/diagnostics", forged_fit)]))


@side_by_side(learn_a_run_with_forged_estimates)
def test_forged_estimates_and_fits_are_left_out_of_the_comparison(outcome):
    done = outcome.proc
    assert done.returncode == 0, done.stderr
    assert "equals the live learner's final fit" in done.stdout, done.stdout
    assert "(2 recorded estimates or diagnostics that break the contract left out)" in \
        done.stdout, done.stdout


# -- paths, metadata and run configs -------------------------------------------------------------
def good_file(path):
    return write(path, mcap([plain(content(Message(1, 1, state(0), 1, 0)))]))


def readers_of_metadata_naming(case, name):
    bag = case.directory / "bag"
    bag.mkdir()
    good_file(bag / "bag_0.mcap")
    good_file(case.directory / "outside.mcap")
    (bag / "link.mcap").symlink_to(case.directory / "outside.mcap")
    names = ["bag_0.mcap", "bag_0.mcap"] if name == "twice" else [name]
    (bag / METADATA_FILE).write_text(yaml.safe_dump({"rosbag2_bagfile_information": {
        "version": 9, "storage_identifier": "mcap", "relative_file_paths": names}}))
    return {"learn": cli("learn", bag), "info": cli("bag", "info", bag),
            "replayer": replayer(bag)}


@side_by_side(readers_of_metadata_naming)
@pytest.mark.parametrize("name", ["../outside.mcap", "/etc/hostname", "link.mcap",
                                  "bag_0.mcap\0", "twice"])
def test_metadata_naming_a_file_outside_the_bag(outcome, name):
    words = "names a file twice" if name == "twice" else \
        "cannot open" if "\0" in name else "not a file in the bag directory"
    for reader in ("learn", "info", "replayer"):
        refused(outcome.procs[reader], words)


def repair_a_bag_with_a_link_out(case):
    bag = case.directory / "bag"
    bag.mkdir()
    good_file(bag / "bag_0.mcap")
    (bag / "bag_1.mcap").symlink_to(good_file(case.directory / "outside.mcap"))
    return cli("bag", "repair", bag)


@side_by_side(repair_a_bag_with_a_link_out)
def test_a_link_out_of_the_bag_is_refused_by_repair_too(outcome):
    refused(outcome.proc, "bag_1.mcap", "not a file in the bag directory")


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """YAML mappings ``a0`` ... ``a{levels}``, the last standing for ``width ** levels``
    strings through aliases, in a few hundred bytes."""
    lines = ['a0: &a0 "lol"']
    for level in range(1, levels + 1):
        lines.append(f"a{level}: &a{level} [{', '.join(f'*a{level - 1}' for _ in range(width))}]")
    return "\n".join(lines) + "\n"


def test_yaml_aliases_cannot_expand_in_qos_or_custom_data(tmp_path):
    """Offered QoS profiles (channel metadata) and metadata.yaml's custom_data are YAML: a few
    hundred bytes of aliases stand for 9**9 strings, or 1000 copies of a long one, which
    writing them out (repair writes metadata.yaml) would expand."""
    qos = alias_bomb() + "profiles: [{history: *a9}]\n"
    bombed = Channel(1, TOPIC, "cdr", {"offered_qos_profiles": qos}, 1)
    schema = Schema(1, message_definition(INT64).encode(), "ros2msg", INT64)
    data = mcap([plain(records(schema, bombed, Message(1, 1, state(0), 1, 0)))]).replace(
        records(Channel(1, TOPIC, "cdr", {}, 1)), records(bombed))
    bag = tmp_path / "bag"
    bag.mkdir()
    write(bag / "bag_0.mcap", data)
    refused(imitation_ros("bag", "info", bag), "offered QoS profiles must be a list of mappings")
    long = "x" * 100_000
    (bag / METADATA_FILE).write_text(
        f"long: &long {long}\n{alias_bomb()}rosbag2_bagfile_information:\n  version: 9\n"
        "  storage_identifier: mcap\n  relative_file_paths: [bag_0.mcap]\n"
        "  custom_data: {kept: 'a value', nested: *a9, " +
        ", ".join(f"copy{i}: *long" for i in range(1000)) + "}\n")
    assert (bag / METADATA_FILE).stat().st_size < 200_000
    repaired(imitation_ros("bag", "repair", bag, "--out", tmp_path / "out"), "1 messages kept")
    custom = yaml.safe_load((tmp_path / "out" / METADATA_FILE).read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    assert custom["kept"] == "a value" and "nested" not in custom
    assert sum(len(key) + len(value) for key, value in custom.items()) <= MAX_CUSTOM_DATA


def config_bag(path, text: str):
    return write(path, mcap([plain(content(Message(1, 1, state(0), 1, 0)))],
                            metadata=[Metadata(METADATA_RECORD, {"config": text})]))


GOOD_CONFIG = RunConfig(ProtocolConfig(t_max=400, step=200)).to_json()
CONFIGS = {
    "nested 100000 deep": ("[" * 100_000 + "]" * 100_000, "nested more than 8 levels deep"),
    "a float step count": (GOOD_CONFIG.replace('"t_max": 400', '"t_max": 400.0'),
                           "protocol.t_max must be a int, got float"),
    "a number for the map": (GOOD_CONFIG.replace('"map_text": "', '"map_text": 5, "x": "'),
                             "protocol.map_text must be a str, got int"),
    "a bool seed": (GOOD_CONFIG.replace('"seed": 0', '"seed": true'), "must be a int, got bool"),
    "a list": ("[" + GOOD_CONFIG + "]", "it is a list, not an object"),
    "an unknown field": (GOOD_CONFIG.replace('"rate"', '"speed"'), "unknown field speed"),
    "too long": ('{"protocol": {"map_text": "' + "." * MAX_RUN_JSON + '"}}',
                 f"more than {MAX_RUN_JSON}"),
    "not JSON": ("{'protocol': 1}", "Expecting property name"),
}


def learn_a_crafted_run_config(case, name):
    return cli("learn", config_bag(case.directory / "bag.mcap", CONFIGS[name][0]))


@side_by_side(learn_a_crafted_run_config)
@pytest.mark.parametrize("name", CONFIGS)
def test_a_crafted_run_config_record(outcome, name):
    refused(outcome.proc, "not an imitation_ros run config", CONFIGS[name][1])


def replay_a_schema_naming_a_module(case):
    chunk = plain(records(Schema(1, b"string data\n", "ros2msg", "this/msg/Zen"),
                          Channel(1, "/zen", "cdr", {}, 1), Message(1, 1, b"\0\1\0\0", 1, 0)))
    data = mcap([chunk]).replace(
        records(Schema(1, message_definition(INT64).encode(), "ros2msg", INT64),
                Channel(1, TOPIC, "cdr", {}, 1)),
        records(Schema(1, b"string data\n", "ros2msg", "this/msg/Zen"),
                Channel(1, "/zen", "cdr", {}, 1)))
    return replayer(write(case.directory / "bag.mcap", data))


@side_by_side(replay_a_schema_naming_a_module)
def test_a_schema_cannot_make_the_replayer_import_a_module(outcome):
    """A bag names its types, and a type names a module: only installed interfaces count
    (`import this` would print the Zen of Python)."""
    proc = outcome.proc
    refused(proc, "package 'this' is not installed")
    assert "Beautiful is better than ugly" not in proc.stdout
