"""Reading our bags (any rosbag2 MCAP bag, in fact) with the mcap library: topics, counts, QoS,
metadata records, and the messages in log-time order, raw or decoded from the bag's own
schemas. No ROS is needed."""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, NamedTuple

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Schema
from mcap.stream_reader import CRCValidationError
from mcap_ros2.decoder import DecoderFactory

from imitation_ros.bags.format import BAGFILE_INFORMATION, METADATA_FILE, load_profiles
from imitation_ros.errors import UserError


class BagError(UserError, ValueError):
    """A bag that cannot be opened or read (a user error: the CLI and nodes print it)."""


class BagMessage(NamedTuple):
    topic: str
    msgtype: str
    data: bytes
    log_time: int
    publish_time: int


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    message_count: int
    offered_qos_profiles: list[dict]    # rosbag2's mappings, as the publishers offered them
    type_hash: str
    definition: str
    message_encoding: str = "cdr"
    schema_encoding: str = "ros2msg"


class BagReader:
    """A rosbag2 directory (metadata.yaml + .mcap) or a bare .mcap file."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.files = _bag_files(self.path)
        self.topics: dict[str, TopicInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.message_count, self.start_time, self.end_time = 0, None, None
        for file in self.files:
            self._read_summary(file)

    @property
    def duration(self) -> int:
        """Nanoseconds from the first to the last message's log time."""
        return 0 if self.start_time is None else self.end_time - self.start_time

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The raw messages (optionally of some topics only), in log-time order."""
        wanted = None if topics is None else list(topics)
        for file in self.files:
            with open(file, "rb") as stream:
                try:
                    # a damaged chunk must fail, not yield fewer messages: check its CRC
                    reader = make_reader(stream, validate_crcs=True)
                    for schema, channel, message in reader.iter_messages(
                            topics=wanted, log_time_order=True):
                        yield BagMessage(channel.topic, schema.name if schema else "",
                                         message.data, message.log_time, message.publish_time)
                except (McapError, CRCValidationError) as exc:
                    raise BagError(f"{file}: damaged: {exc}") from exc

    def decoder(self, topic: str) -> Callable[[bytes], Any]:
        """A function from one of the topic's messages (CDR bytes) to an object shaped like the
        ROS message (fields as attributes, sequences as lists, ``byte`` as int), built by
        mcap_ros2 from the ``ros2msg`` schema stored in the bag."""
        info = self.topics[topic]
        schema = Schema(id=1, name=info.msgtype, encoding=info.schema_encoding,
                        data=info.definition.encode("utf-8"))
        try:
            decode = DecoderFactory().decoder_for(info.message_encoding, schema)
        except Exception as exc:    # mcap_ros2's schema parser has exception classes of its own
            raise BagError(f"{self.path}: {topic}: the {info.msgtype} schema does not parse: "
                           f"{exc}") from exc
        if decode is None:
            raise BagError(f"{self.path}: {topic}: cannot decode {info.message_encoding!r} "
                           f"messages with a {info.schema_encoding!r} schema (only cdr with "
                           "ros2msg)")

        def checked(data: bytes):
            try:
                return decode(data)
            except (ValueError, IndexError, struct.error) as exc:
                raise BagError(f"{self.path}: {topic}: a message is not a valid "
                               f"{info.msgtype}: {exc}") from exc

        return checked

    def _read_summary(self, file: Path) -> None:
        with open(file, "rb") as stream:
            try:
                reader = make_reader(stream)
                header, summary = reader.get_header(), reader.get_summary()
                records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            except (McapError, OSError, ValueError) as exc:
                raise BagError(f"{file} is not a readable MCAP file: {exc}") from exc
        if header.profile != "ros2":
            raise BagError(f"{file}: MCAP profile is {header.profile!r}, not 'ros2'")
        if summary is None or summary.statistics is None:
            raise BagError(f"{file} has no summary (was the recording closed cleanly?)")
        self.metadata.update(records)
        stats = summary.statistics
        if stats.message_count:
            first, last = stats.message_start_time, stats.message_end_time
            self.start_time = first if self.start_time is None else min(first, self.start_time)
            self.end_time = last if self.end_time is None else max(last, self.end_time)
        self.message_count += stats.message_count
        for channel_id, channel in summary.channels.items():
            count = stats.channel_message_counts.get(channel_id, 0)
            if channel.topic in self.topics:     # the same topic in a later file of a split bag
                known = self.topics[channel.topic]
                self.topics[channel.topic] = replace(known,
                                                     message_count=known.message_count + count)
                continue
            schema = summary.schemas.get(channel.schema_id)
            try:
                offered = load_profiles(channel.metadata.get("offered_qos_profiles", ""))
            except ValueError as exc:
                raise BagError(f"{file}: {channel.topic}: {exc}") from exc
            self.topics[channel.topic] = TopicInfo(
                name=channel.topic, msgtype=schema.name if schema else "", message_count=count,
                offered_qos_profiles=offered,
                type_hash=channel.metadata.get("topic_type_hash", ""),
                definition=schema.data.decode("utf-8") if schema else "",
                message_encoding=channel.message_encoding,
                schema_encoding=schema.encoding if schema else "")


def bag_metadata(directory: Path) -> dict | None:
    """The ``rosbag2_bagfile_information`` of a bag directory's metadata.yaml (None without
    one); BagError if it is not rosbag2 metadata."""
    metadata = directory / METADATA_FILE
    if not metadata.is_file():
        return None
    try:
        info = yaml.safe_load(metadata.read_text(encoding="utf-8"))[BAGFILE_INFORMATION]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{metadata} is not rosbag2 metadata: {exc}") from exc
    if not isinstance(info, dict):
        raise BagError(f"{metadata} is not rosbag2 metadata: {BAGFILE_INFORMATION} is "
                       f"{type(info).__name__}")
    return info


def mcap_files(directory: Path) -> list[Path]:
    """The MCAP files in a bag directory, in the order a split bag was written (by name, with
    numbers compared as numbers: ``bag_2`` before ``bag_10``)."""
    def key(path: Path):
        return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]
    return sorted(directory.glob("*.mcap"), key=key)


def _bag_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"no bag at {path}")
    info = bag_metadata(path)
    if info is None:
        files = mcap_files(path)
    else:
        try:
            files = [path / name for name in info["relative_file_paths"]]
        except (KeyError, TypeError) as exc:
            raise BagError(f"{path / METADATA_FILE} is not rosbag2 metadata: {exc}") from exc
        if info.get("storage_identifier") != "mcap":
            raise BagError(f"{path}: storage {info.get('storage_identifier')!r} is not mcap")
    if not files:
        raise BagError(f"{path}: no MCAP file in the bag")
    for file in files:
        if not file.is_file():
            raise BagError(f"{path}: {file.name} is missing")
    return files


__all__ = ["BagError", "BagMessage", "BagReader", "TopicInfo", "bag_metadata", "mcap_files"]
