"""``imitation-ros bag repair``: rebuild a valid bag from what survives of a killed recording.

A recorder killed with SIGKILL leaves an MCAP file without its summary and footer, possibly cut
in the middle of a record, and no metadata.yaml. The records before the cut are intact: repair
streams them in order and stops at the first truncated or corrupt record (a chunk is kept whole
or not at all, its CRC checked). It keeps the header's profile, the schemas, the channels with
their metadata, the messages, metadata records and attachments, and writes a new chunked,
indexed MCAP with a summary; for a rosbag2 directory also metadata.yaml (rosbag2 Jazzy,
version 9, as :mod:`imitation_ros.bags` writes it) from the repaired content.

The input is never changed unless ``--in-place`` is given; then each file is replaced
atomically (written beside it, then renamed over it).
"""

from __future__ import annotations

import argparse
import itertools
import os
import shutil
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import yaml
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from imitation_ros import __version__
from imitation_ros.errors import UserError

METADATA_FILE = "metadata.yaml"
#: rosbag2 (Jazzy) metadata version: QoS policies by name, offered profiles as a YAML list.
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
#: The MCAP metadata record in which rosbag2 keeps its serialized bag metadata.
ROSBAG2_RECORD = "rosbag2"
#: rosbag2's default MCAP chunk size.
CHUNK_SIZE = 768 * 1024
_COMPRESSIONS = {"": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                 "lz4": CompressionType.LZ4}
#: What damaged data makes the mcap library (or its decompressors) raise.
_DAMAGE = (McapError, ValueError, struct.error, zstandard.ZstdError, RuntimeError)


@dataclass
class TopicCount:
    name: str
    msgtype: str
    serialization_format: str
    offered_qos_profiles: list
    type_hash: str
    message_count: int = 0


@dataclass
class FileReport:
    """What survived of one MCAP file."""

    source: Path
    name: str                    # the file's name in the repaired bag
    bytes_total: int
    bytes_intact: int = 0        # every record up to this offset was read and kept
    complete: bool = False       # the footer was reached: nothing was lost
    stopped_by: str = ""         # why reading stopped early
    messages: int = 0
    dropped: int = 0             # messages whose channel record did not survive
    start_time: int | None = None
    end_time: int = 0
    topics: dict[str, TopicCount] = field(default_factory=dict)

    def count(self, channel: Channel, schema: Schema | None, log_time: int) -> None:
        topic = self.topics.get(channel.topic)
        if topic is None:
            topic = self.topics[channel.topic] = TopicCount(
                channel.topic, schema.name if schema else "", channel.message_encoding,
                _offered_qos(channel.metadata.get("offered_qos_profiles", "")),
                channel.metadata.get("topic_type_hash", ""))
        topic.message_count += 1
        self.messages += 1
        self.start_time = log_time if self.start_time is None else min(self.start_time, log_time)
        self.end_time = max(self.end_time, log_time)

    def summary(self) -> str:
        kept = f"{self.name}: {self.messages} messages kept"
        if self.complete:
            return f"{kept} (the file was complete)"
        dropped = f", {self.dropped} messages without a channel dropped" if self.dropped else ""
        if self.bytes_intact == self.bytes_total:
            return f"{kept}; the file ends without its summary (not closed){dropped}"
        lost = f"{self.bytes_total - self.bytes_intact} of {self.bytes_total} bytes unreadable"
        return f"{kept}; {lost} after byte {self.bytes_intact} ({self.stopped_by}){dropped}"


class _ExactReads:
    """A file that raises on a short read: the mcap reader takes a short read for data, so a
    record cut by truncation would otherwise come back silently shortened."""

    def __init__(self, stream):
        self.stream, self.position = stream, 0

    def read(self, size: int) -> bytes:
        data = self.stream.read(size)
        if len(data) < size:
            raise EndOfFile(f"truncated at byte {self.position + len(data)}")
        self.position += size
        return data


class _Rewriter:
    """Copies records into a new MCAP, renumbering schemas and channels as it registers them."""

    def __init__(self, out, header: Header, compression: str, report: FileReport):
        self.writer = Writer(out, chunk_size=CHUNK_SIZE,
                             compression=_COMPRESSIONS.get(compression, CompressionType.ZSTD))
        self.writer.start(profile=header.profile,
                          library=f"imitation_ros {__version__} bag repair of: {header.library}")
        self.report = report
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def copy(self, record) -> None:
        if isinstance(record, Schema) and record.id not in self.schema_ids:
            self.schema_ids[record.id] = self.writer.register_schema(record.name, record.encoding,
                                                                     record.data)
            self.schemas[record.id] = record
        elif isinstance(record, Channel) and record.id not in self.channel_ids and \
                (record.schema_id == 0 or record.schema_id in self.schema_ids):
            self.channel_ids[record.id] = self.writer.register_channel(
                record.topic, record.message_encoding, self.schema_ids.get(record.schema_id, 0),
                dict(record.metadata))
            self.channels[record.id] = record
        elif isinstance(record, Message):
            self._message(record)
        elif isinstance(record, Metadata) and record.name != ROSBAG2_RECORD:
            # (the rosbag2 record is rewritten from the repaired content at the end)
            self.writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            self.writer.add_attachment(record.create_time, record.log_time, record.name,
                                       record.media_type, record.data)

    def _message(self, message: Message) -> None:
        channel = self.channels.get(message.channel_id)
        if channel is None:
            self.report.dropped += 1
            return
        self.writer.add_message(self.channel_ids[message.channel_id], message.log_time,
                                message.data, message.publish_time, message.sequence)
        self.report.count(channel, self.schemas.get(channel.schema_id), message.log_time)

    def finish(self) -> None:
        info = bag_info([self.report])
        self.writer.add_metadata(ROSBAG2_RECORD, {"serialized_metadata": _dump(info)})
        self.writer.finish()


def repair_file(source: Path, target: Path, name: str | None = None) -> FileReport:
    """Write to ``target`` a valid MCAP holding every record of ``source`` that survived."""
    report = FileReport(source, name or target.name, bytes_total=source.stat().st_size)
    with open(source, "rb") as raw:
        stream = _ExactReads(raw)
        records = StreamReader(stream, emit_chunks=True, validate_crcs=True,
                               record_size_limit=report.bytes_total).records
        try:
            header = next(records)
        except (StopIteration, *_DAMAGE) as exc:
            raise UserError(f"{source}: not an MCAP file, or its header did not survive "
                            f"({exc or 'the file is empty'})") from None
        if not isinstance(header, Header):
            raise UserError(f"{source}: not an MCAP file (it does not start with a header)")
        intact = _intact_records(records, report, stream)
        first = list(itertools.islice(intact, 1))
        compression = first[0].compression if first and isinstance(first[0], Chunk) else ""
        with open(target, "wb") as out:
            rewriter = _Rewriter(out, header, compression, report)
            for record in itertools.chain(first, intact):
                rewriter.copy(record)
            rewriter.finish()
            out.flush()
            os.fsync(out.fileno())
    return report


def _intact_records(records, report: FileReport, stream: _ExactReads):
    """The records up to the first damaged one (each chunk, then what it holds)."""
    while True:
        try:
            record = next(records)
            inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else []
        except StopIteration:
            report.complete, report.bytes_intact = True, stream.position
            return
        except _DAMAGE as exc:
            report.stopped_by = str(exc) or type(exc).__name__
            return
        report.bytes_intact = stream.position
        yield record
        yield from inner


# -- rosbag2 metadata ---------------------------------------------------------------------------
def bag_info(reports: list[FileReport], custom_data: dict | None = None) -> dict:
    """``rosbag2_bagfile_information`` (version 9) of the repaired files."""
    topics: dict[str, TopicCount] = {}
    for report in reports:
        for name, topic in report.topics.items():
            if name in topics:
                topics[name].message_count += topic.message_count
            else:
                topics[name] = TopicCount(**vars(topic))
    spans = [(r.start_time, r.end_time) for r in reports if r.messages]
    start = min((s for s, _ in spans), default=0)
    end = max((e for _, e in spans), default=0)

    def span(first, last):
        return {"starting_time": {"nanoseconds_since_epoch": first},
                "duration": {"nanoseconds": last - first}}

    return {
        "version": METADATA_VERSION, "storage_identifier": "mcap", **span(start, end),
        "message_count": sum(r.messages for r in reports),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype,
                                "serialization_format": t.serialization_format,
                                "offered_qos_profiles": t.offered_qos_profiles,
                                "type_description_hash": t.type_hash},
             "message_count": t.message_count} for t in topics.values()],
        # chunk compression belongs to the storage plugin, as in rosbag2's MCAP storage
        "compression_format": "", "compression_mode": "",
        "relative_file_paths": [r.name for r in reports],
        "files": [{"path": r.name, **span(r.start_time or 0, r.end_time),
                   "message_count": r.messages} for r in reports],
        "custom_data": custom_data or {},
        "ros_distro": ROS_DISTRO,
    }


def _offered_qos(text: str) -> list:
    """The channel's offered QoS profiles (YAML text) as the list metadata.yaml v9 holds."""
    try:
        profiles = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return profiles if isinstance(profiles, list) else []


def _dump(data: dict) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)


def _custom_data(bag: Path) -> dict:
    """custom_data of the input's metadata.yaml, if it has a readable one."""
    try:
        info = yaml.safe_load((bag / METADATA_FILE).read_text(encoding="utf-8"))
        return dict(info["rosbag2_bagfile_information"].get("custom_data") or {})
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError):
        return {}


# -- whole bags ---------------------------------------------------------------------------------
def default_output(bag: Path) -> Path:
    if bag.is_dir():
        return bag.with_name(f"{bag.name}.repaired")
    return bag.with_name(f"{bag.stem}.repaired{bag.suffix or '.mcap'}")


def repair(source: str | Path, target: str | Path | None = None,
           in_place: bool = False) -> list[FileReport]:
    """Repair a bag directory or a bare MCAP file into ``target`` (a new path), or in place."""
    source = Path(source)
    if not source.exists():
        raise UserError(f"{source}: no such bag")
    if in_place and target is not None:
        raise UserError("give either --out or --in-place, not both")
    target = source if in_place else Path(target) if target else default_output(source)
    if not in_place and target.exists():
        raise UserError(f"{target} already exists; repair never overwrites (choose --out)")
    if source.is_dir():
        return _repair_directory(source, target, in_place)
    return [_replace_atomically(target, lambda tmp: repair_file(source, tmp, target.name))]


def _repair_directory(source: Path, target: Path, in_place: bool) -> list[FileReport]:
    files = sorted(source.glob("*.mcap"))
    if not files:
        raise UserError(f"{source}: a bag directory without .mcap files")
    if in_place:
        return _write_bag(source, files, source)
    # build the whole bag beside the target, then rename it into place
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        reports = _write_bag(source, files, staging)
        os.rename(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return reports


def _write_bag(source: Path, files: list[Path], directory: Path) -> list[FileReport]:
    # repair every file before replacing any, so that a bad file leaves an in-place bag as it was
    temporaries: list[Path] = []
    reports: list[FileReport] = []
    try:
        for file in files:
            handle, name = tempfile.mkstemp(prefix=f".{file.name}.", suffix=".tmp", dir=directory)
            os.close(handle)
            temporaries.append(Path(name))
            reports.append(repair_file(file, temporaries[-1], file.name))
        metadata = directory / f".{METADATA_FILE}.tmp"
        temporaries.append(metadata)
        info = bag_info(reports, _custom_data(source))
        metadata.write_text(_dump({"rosbag2_bagfile_information": info}), encoding="utf-8")
    except BaseException:
        for temporary in temporaries:
            temporary.unlink(missing_ok=True)
        raise
    for temporary, report in zip(temporaries, reports):
        os.replace(temporary, directory / report.name)
    os.replace(metadata, directory / METADATA_FILE)
    return reports


def _replace_atomically(target: Path, write) -> FileReport:
    handle, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(handle)
    try:
        report = write(Path(name))
        os.replace(name, target)
    except BaseException:
        Path(name).unlink(missing_ok=True)
        raise
    return report


# -- the command ----------------------------------------------------------------------------------
