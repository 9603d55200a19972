"""Reading our bags (any rosbag2 MCAP bag, in fact): topics, counts, QoS, metadata records, and
the messages in log-time order, raw or decoded from the bag's own schemas. No ROS is needed.

The files are read through :mod:`imitation_ros.bags.mcapfile`, which checks every size before
reading or decompressing anything: a crafted or damaged bag is a :class:`BagError` (one line),
never a traceback, an exhausted memory or a hang. The files a bag's metadata.yaml names must be
in the bag's directory.
"""

from __future__ import annotations

import heapq
import re
import reprlib
import struct
from array import array
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, NamedTuple

import numpy as np
import yaml
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, Schema
from mcap.summary import Summary
from mcap_ros2.decoder import DecoderFactory

from imitation_ros.bags.format import (
    BAGFILE_INFORMATION,
    MAX_CUSTOM_DATA,
    MAX_METADATA_BYTES,
    MCAP_STORAGE,
    METADATA_FILE,
    ROSBAG2_RECORD,
    load_profiles,
)
from imitation_ros.bags.mcapfile import (
    MESSAGE_FIELDS,
    PREFIX,
    Damaged,
    McapFile,
    TooLarge,
    chunk_limit,
    describe_size,
    walk,
)
from imitation_ros.errors import UserError

#: A message record's channel id, sequence and log time (what ordering needs).
_MESSAGE_KEY = struct.Struct("<HIQ")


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
    """A rosbag2 directory (metadata.yaml + .mcap files) or a bare .mcap file.

    ``max_chunk_bytes`` (default :func:`~imitation_ros.bags.mcapfile.chunk_limit`: 256 MiB, or
    ``IMITATION_ROS_MAX_CHUNK_BYTES``) bounds the decompressed chunk data held at once.
    """

    def __init__(self, path: Path | str, max_chunk_bytes: int | None = None):
        self.path = Path(path)
        self.max_chunk_bytes = chunk_limit(max_chunk_bytes)
        #: metadata.yaml's rosbag2_bagfile_information (None: a bare file, or a directory
        #: without one)
        self.info = bag_metadata(self.path) if self.path.is_dir() else None
        self.files = _bag_files(self.path, self.info)
        self.topics: dict[str, TopicInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.message_count, self.start_time, self.end_time = 0, None, None
        self._summaries: dict[Path, Summary] = {}
        for file in self.files:
            self._read_summary(file)
        self._hashes_from_metadata()

    @property
    def custom_data(self) -> dict[str, str]:
        """rosbag2's ``custom_data`` string pairs: metadata.yaml's, or (a bare file, or a
        directory without metadata.yaml) those of the files' ``rosbag2`` records."""
        if self.info is not None:
            return string_pairs(self.info.get("custom_data"))
        pairs: dict[str, str] = {}
        for name, record in self.metadata.items():
            if name == ROSBAG2_RECORD:
                try:
                    info = yaml.safe_load(record.get("serialized_metadata", ""))
                except (yaml.YAMLError, ValueError, RecursionError):
                    continue
                if isinstance(info, dict):
                    pairs.update(string_pairs(info.get("custom_data")))
        return pairs

    def _hashes_from_metadata(self) -> None:
        """A channel without ``topic_type_hash`` (rosbags-convert leaves it out) takes the
        type_description_hash metadata.yaml states for its topic."""
        for entry in (self.info or {}).get("topics_with_message_count") or ():
            topic = entry.get("topic_metadata") if isinstance(entry, dict) else None
            if not isinstance(topic, dict):
                continue
            known = self.topics.get(topic.get("name"))
            digest = topic.get("type_description_hash")
            if known is not None and not known.type_hash and isinstance(digest, str):
                self.topics[known.name] = replace(known, type_hash=digest)

    @property
    def duration(self) -> int:
        """Nanoseconds from the first to the last message's log time."""
        return 0 if self.start_time is None else self.end_time - self.start_time

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The raw messages (optionally of some topics only) in log-time order, ties in the
        order they were written, across every file of a split bag (whose files overlap in time
        where it was split). A chunk is decompressed only once its messages are due, and at
        most ``max_chunk_bytes`` of chunks that overlap in time are held at once."""
        wanted = None if topics is None else set(topics)
        pending = []
        for number, file in enumerate(self.files):
            summary = self._summaries[file]
            channels = {channel_id: (channel.topic, summary.schemas[channel.schema_id].name
                                     if channel.schema_id else "")
                        for channel_id, channel in summary.channels.items()}
            ids = {channel_id for channel_id, (topic, _) in channels.items()
                   if wanted is None or topic in wanted}
            # a chunk's index names its channels (without one, only reading it tells)
            pending += [(index.message_start_time, number, index.chunk_start_offset, index, file,
                         ids, channels) for index in summary.chunk_indexes
                        if not index.message_index_offsets or
                        ids.intersection(index.message_index_offsets)]
        pending = deque(sorted(pending, key=lambda chunk: chunk[:3]))
        heap: list = []     # (log time, file number, chunk offset, position in its order, chunk)
        held = 0
        while pending or heap:
            # every chunk that may hold a message due before the next one is opened first
            while pending and (not heap or pending[0][0] <= heap[0][0]):
                _, number, offset, index, file, ids, channels = pending.popleft()
                if held and held + index.uncompressed_size > self.max_chunk_bytes:
                    raise BagError(
                        f"{file}: the chunk at byte {offset} overlaps in time with chunks held "
                        f"to merge them into log-time order, and together they hold "
                        f"{describe_size(held + index.uncompressed_size)} decompressed, more "
                        f"than the limit of {describe_size(self.max_chunk_bytes)}")
                chunk = self._chunk(file, index, ids, channels)
                if chunk.times.size:
                    held += len(chunk.data)
                    heapq.heappush(heap, (int(chunk.times[0]), number, offset, 0, chunk))
            if not heap:
                continue
            _, number, offset, position, chunk = heapq.heappop(heap)
            yield chunk.message(position)
            if position + 1 < chunk.times.size:
                heapq.heappush(heap, (int(chunk.times[position + 1]), number, offset,
                                      position + 1, chunk))
            else:
                held -= len(chunk.data)

    def _chunk(self, file: Path, index: ChunkIndex, ids: set[int], channels: dict) -> "_Chunk":
        try:
            with McapFile(file, self.max_chunk_bytes) as mcap:
                return _Chunk(mcap.chunk(index), index, ids, channels)
        except TooLarge as exc:
            raise BagError(f"{file}: {exc}") from None
        except Damaged as exc:
            raise BagError(f"{file}: damaged: {exc}") from None
        except OSError as exc:
            raise BagError(f"{file}: cannot be read: {exc.strerror or exc}") from None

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
        try:
            with McapFile(file, self.max_chunk_bytes) as mcap:
                (header, _), summary = mcap.header(), mcap.summary()
                records = [mcap.metadata(index) for index in summary.metadata_indexes] \
                    if summary else []
        except Damaged as exc:
            raise BagError(f"{file} is not a readable MCAP file: {exc}") from None
        except OSError as exc:
            raise BagError(f"{file} is not a readable MCAP file: {exc.strerror or exc}") from None
        if header.profile != "ros2":
            raise BagError(f"{file}: MCAP profile is {reprlib.repr(header.profile)}, not 'ros2'")
        if summary is None or summary.statistics is None:
            raise BagError(f"{file} has no summary (was the recording closed cleanly?)")
        stats = summary.statistics
        if stats.message_count and not summary.chunk_indexes:
            raise BagError(f"{file}: its messages are not in chunks, which this reader needs "
                           "(imitation-ros bag repair rewrites it chunked)")
        self._summaries[file] = summary
        self.metadata.update((record.name, dict(record.metadata)) for record in records)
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
            where = f"{file}: {channel.topic[:200]}"
            try:
                offered = load_profiles(channel.metadata.get("offered_qos_profiles", ""))
                definition = schema.data.decode("utf-8") if schema else ""
            except ValueError as exc:       # (UnicodeDecodeError is one)
                raise BagError(f"{where}: {exc}") from None
            self.topics[channel.topic] = TopicInfo(
                name=channel.topic, msgtype=schema.name if schema else "", message_count=count,
                offered_qos_profiles=offered,
                type_hash=channel.metadata.get("topic_type_hash", ""), definition=definition,
                message_encoding=channel.message_encoding,
                schema_encoding=schema.encoding if schema else "")


class _Chunk:
    """A decompressed chunk's wanted messages, by log time (16 bytes each beside the data)."""

    def __init__(self, data, index: ChunkIndex, ids: set[int], channels: dict):
        offset = index.chunk_start_offset
        times, positions = array("Q"), array("Q")
        for opcode, position, length in walk(data, offset):
            if opcode != Opcode.MESSAGE:
                continue
            if length < MESSAGE_FIELDS.size:
                raise Damaged(f"a message in the chunk at byte {offset} is shorter than its "
                              "fields", offset)
            channel_id, _, log_time = _MESSAGE_KEY.unpack_from(data, position + PREFIX.size)
            if channel_id not in channels:
                raise Damaged(f"a message in the chunk at byte {offset} is on channel "
                              f"{channel_id}, which the file does not define", offset)
            if not index.message_start_time <= log_time <= index.message_end_time:
                # the merge opens chunks by their stated start: a message before it would be
                # out of order
                raise Damaged(f"a message in the chunk at byte {offset} is logged at {log_time},"
                              f" outside the chunk's stated time range", offset)
            if channel_id in ids:
                times.append(log_time)
                positions.append(position)
        times = np.frombuffer(times, np.uint64)
        order = np.argsort(times, kind="stable")
        self.times, self.positions = times[order], np.frombuffer(positions, np.uint64)[order]
        # (copies come out of a memoryview once, where slicing a bytearray would copy twice)
        self.data, self.view, self.channels = data, memoryview(data), channels

    def message(self, i: int) -> BagMessage:
        position = int(self.positions[i])
        _, length = PREFIX.unpack_from(self.data, position)
        channel_id, _, log_time, publish_time = MESSAGE_FIELDS.unpack_from(
            self.data, position + PREFIX.size)
        topic, msgtype = self.channels[channel_id]
        start = position + PREFIX.size + MESSAGE_FIELDS.size
        return BagMessage(topic, msgtype, bytes(self.view[start:position + PREFIX.size + length]),
                          log_time, publish_time)


def string_pairs(data) -> dict[str, str]:
    """The string pairs of rosbag2's ``custom_data`` (anything else in it left out), up to
    MAX_CUSTOM_DATA characters (YAML aliases let a small file stand for far more)."""
    kept, budget = {}, MAX_CUSTOM_DATA
    for key, value in (data.items() if isinstance(data, dict) else ()):
        if isinstance(key, str) and isinstance(value, str):
            budget -= len(key) + len(value)
            if budget < 0:
                break
            kept[key] = value
    return kept


def open_bag(path: Path | str, max_chunk_bytes: int | None = None) -> BagReader:
    """A reader of the bag at ``path``: a :class:`BagReader` for MCAP storage, a
    :class:`~imitation_ros.bags.foreign.RosbagsBagReader` (through rosbags) for what rosbag2
    also writes: sqlite3 storage, whole-file or per-message compression."""
    path = Path(path)
    info = bag_metadata(path) if path.is_dir() else None
    if info is not None and (info.get("storage_identifier") != MCAP_STORAGE or
                             info.get("compression_mode") not in (None, "", "none")):
        from imitation_ros.bags.foreign import RosbagsBagReader
        return RosbagsBagReader(path, info)
    return BagReader(path, max_chunk_bytes)


def bag_metadata(directory: Path) -> dict | None:
    """The ``rosbag2_bagfile_information`` of a bag directory's metadata.yaml (None without
    one); BagError if it is not rosbag2 metadata."""
    metadata = directory / METADATA_FILE
    if not metadata.is_file():
        return None
    try:
        size = metadata.stat().st_size
        if size > MAX_METADATA_BYTES:
            raise BagError(f"{metadata} is {describe_size(size)}, more than the "
                           f"{describe_size(MAX_METADATA_BYTES)} rosbag2 metadata may take")
        info = yaml.safe_load(metadata.read_text(encoding="utf-8"))[BAGFILE_INFORMATION]
    except (OSError, ValueError, yaml.YAMLError, KeyError, TypeError, RecursionError) as exc:
        # (ValueError: not UTF-8, or an integer of more digits than Python converts)
        raise BagError(f"{metadata} is not rosbag2 metadata: {reprlib.repr(exc)}") from None
    if not isinstance(info, dict):
        raise BagError(f"{metadata} is not rosbag2 metadata: {BAGFILE_INFORMATION} is "
                       f"{type(info).__name__}")
    return info


def mcap_files(directory: Path) -> list[Path]:
    """The MCAP files in a bag directory, in the order a split bag was written (by name, with
    numbers compared as numbers: ``bag_2`` before ``bag_10``)."""
    def key(path: Path):
        return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]
    files = sorted(directory.glob("*.mcap"), key=key)
    for file in files:
        _check_inside(directory, file, file.name)
    return files


def _check_inside(directory: Path, file: Path, name: str) -> None:
    """BagError unless ``file`` (named ``name`` in the bag) is a file in ``directory``: a bag's
    files are its own, not whatever a link or ``../`` points at."""
    try:
        inside = file.resolve().is_relative_to(directory.resolve()) and file.is_file()
    except (OSError, ValueError) as exc:        # (a name with a NUL byte: ValueError)
        raise BagError(f"{directory}: cannot open {reprlib.repr(name)}: {exc}") from None
    if not inside:
        where = "missing" if not file.exists() else "not a file in the bag directory"
        raise BagError(f"{directory}: {reprlib.repr(name)} is {where}")


def _bag_files(path: Path, info: dict | None) -> list[Path]:
    """The MCAP files of the bag at ``path`` (``info``: its metadata.yaml's, if any)."""
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"no bag at {path}")
    if info is None:
        files = mcap_files(path)
    else:
        if info.get("storage_identifier") != MCAP_STORAGE:
            raise BagError(f"{path}: storage {reprlib.repr(info.get('storage_identifier'))} is "
                           "not mcap (open_bag reads it through rosbags)")
        files = listed_files(path, info)
    if not files:
        raise BagError(f"{path}: no MCAP file in the bag")
    return files


def listed_files(path: Path, info: dict) -> list[Path]:
    """The files metadata.yaml's ``relative_file_paths`` names, each checked to be a file in
    the bag's directory."""
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
        raise BagError(f"{path / METADATA_FILE} is not rosbag2 metadata: "
                       "relative_file_paths is not a list of file names")
    if len(set(names)) != len(names):
        raise BagError(f"{path / METADATA_FILE}: relative_file_paths names a file twice")
    files = [path / name for name in names]
    for name, file in zip(names, files):
        _check_inside(path, file, name)
    return files


__all__ = ["BagError", "BagMessage", "BagReader", "TopicInfo", "bag_metadata", "listed_files",
           "mcap_files", "open_bag", "string_pairs"]
