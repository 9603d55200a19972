"""Bags in the rosbag2 forms our MCAP reader does not read, read through rosbags: sqlite3
storage (rosbag2's other storage, and rosbags-convert's default) and rosbag2's whole-file or
per-message zstd compression. :class:`RosbagsBagReader` has :class:`BagReader`'s interface
(topics, counts, raw messages in log-time order, decoders from the stored definitions), so
``learn`` and ``bag info`` read these bags as they read ours.

Where our reader checks every size before believing it, here rosbags' own checks apply (a
sqlite3 file has no chunks to bound; a whole-file compressed bag is decompressed to a temporary
file by rosbags). Those storages keep no publish time: a message's is its log time. No ROS is
needed: rosbags is pure Python.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Iterable, Iterator

from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.typesys import Stores, get_typestore

from imitation_ros.bags.format import METADATA_FILE, load_profiles
from imitation_ros.bags.reader import BagError, BagMessage, BagReader, TopicInfo, listed_files

try:        # the zstd rosbags decompresses with: the standard library's from Python 3.14 on
    from compression.zstd import ZstdError
except ImportError:
    from backports.zstd import ZstdError

#: What rosbags raises for a bag it cannot read, besides its ReaderError.
_READ_ERRORS = (ReaderError, sqlite3.Error, ZstdError, OSError, ValueError, KeyError, TypeError,
                AttributeError, EOFError)


class RosbagsBagReader(BagReader):
    """A rosbag2 directory that rosbags reads (``info``: its metadata.yaml's
    rosbag2_bagfile_information). MCAP metadata records do not exist in these storages:
    ``metadata`` is empty."""

    def __init__(self, path: Path | str, info: dict):
        self.path, self.info = Path(path), info
        self.max_chunk_bytes = None
        self.files = listed_files(self.path, info)     # (in the bag's directory, none twice)
        self.metadata = {}
        try:
            with Reader(self.path) as reader:
                self.message_count = reader.message_count
                self._connections = list(reader.connections)
                # rosbags' duration counts the last nanosecond
                self.start_time = reader.start_time if reader.message_count else None
                self.end_time = reader.end_time - 1 if reader.message_count else None
        except _READ_ERRORS as exc:
            raise BagError(f"{self.path}: rosbags cannot read the bag: {exc}") from None
        offered = {}
        for entry in info.get("topics_with_message_count") or ():
            topic = entry.get("topic_metadata", {}) if isinstance(entry, dict) else {}
            try:
                offered[topic.get("name")] = load_profiles(topic.get("offered_qos_profiles"))
            except (ValueError, AttributeError) as exc:
                raise BagError(f"{self.path / METADATA_FILE}: {exc}") from None
        self.topics = {}
        for connection in self._connections:
            known = self.topics.get(connection.topic)
            if known is not None:       # (one topic on several connections)
                self.topics[connection.topic] = TopicInfo(
                    known.name, known.msgtype, known.message_count + connection.msgcount,
                    known.offered_qos_profiles, known.type_hash, known.definition)
                continue
            self.topics[connection.topic] = TopicInfo(
                name=connection.topic, msgtype=connection.msgtype,
                message_count=connection.msgcount,
                offered_qos_profiles=offered.get(connection.topic, []),
                type_hash=connection.digest or "", definition=_definition(connection))

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The raw messages (optionally of some topics only) in log-time order."""
        wanted = None if topics is None else set(topics)
        connections = [c for c in self._connections if wanted is None or c.topic in wanted]
        if not connections:
            return
        try:
            with Reader(self.path) as reader:
                # (rosbags matches connections by content, so ours serve its new reader)
                for connection, log_time, data in reader.messages(connections=connections):
                    yield BagMessage(connection.topic, connection.msgtype, bytes(data),
                                     log_time, log_time)
        except _READ_ERRORS as exc:
            raise BagError(f"{self.path}: rosbags cannot read a message: {exc}") from None


def _definition(connection) -> str:
    """The ``ros2msg`` text of a connection's type: as stored, else (a bag older than rosbag2
    storing definitions) as rosbags' Jazzy type store has it; "" for a type unknown to both."""
    stored = connection.msgdef
    if stored is not None and stored.format == MessageDefinitionFormat.MSG and stored.data:
        return stored.data
    typestore = get_typestore(Stores.ROS2_JAZZY)
    if connection.msgtype not in typestore.fielddefs:
        return ""
    return typestore.generate_msgdef(connection.msgtype, ros_version=2)[0]
