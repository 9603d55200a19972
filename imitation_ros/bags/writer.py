"""A rosbag2 bag writer: a directory with one MCAP file and metadata.yaml, laid out the way
rosbag2's MCAP storage (Jazzy) writes them, so ``ros2 bag info/play`` and Foxglove open it.

No ROS context is needed: messages arrive already serialized (CDR bytes, as a ``raw=True``
subscription or ``rclpy.serialization.serialize_message`` gives them).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from imitation_ros import __version__
from imitation_ros.bags.definitions import full_type_name, message_definition, type_hash
from imitation_ros.bags.qos import dump_profiles, qos_to_dict

#: rosbag2's metadata version in Jazzy (QoS policies stored by name).
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
#: rosbag2's default MCAP chunk size.
DEFAULT_CHUNK_SIZE = 768 * 1024
COMPRESSIONS = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD}
METADATA_FILE = "metadata.yaml"
#: Name of the MCAP metadata record in which rosbag2 keeps its serialized metadata.
ROSBAG2_RECORD = "rosbag2"


@dataclass
class _Topic:
    name: str
    msgtype: str
    channel_id: int
    offered_qos: list
    type_hash: str
    message_count: int = 0


@dataclass
class _Span:
    """The log-time range of the messages written so far."""

    count: int = 0
    start: int = 0
    end: int = 0

    def add(self, log_time: int) -> None:
        self.start = log_time if self.count == 0 else min(self.start, log_time)
        self.end = max(self.end, log_time)
        self.count += 1


class BagWriter:
    """Writes one rosbag2 directory. Use as a context manager or call :meth:`close`.

    ``chunk_size`` bounds the uncompressed chunks (a chunk is closed once it exceeds it, so every
    chunk holds at least one message and is larger than any message in it); ``compression`` is
    ``"none"`` (rosbag2's default) or ``"zstd"``. ``custom_data`` goes into metadata.yaml.
    """

    def __init__(self, path: Path | str, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: str = "none", custom_data: dict[str, str] | None = None):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, "
                             f"got {compression!r}")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise FileExistsError(f"bag directory {self.path} already exists and is not empty")
        self.path.mkdir(parents=True, exist_ok=True)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.file_name = f"{self.path.name}_0.mcap"
        self._stream = open(self.path / self.file_name, "wb")
        self._mcap = Writer(self._stream, chunk_size=chunk_size,
                            compression=COMPRESSIONS[compression])
        self._mcap.start(profile="ros2",
                         library=f"imitation_ros {__version__}; {LIBRARY_IDENTIFIER}")
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._span = _Span()
        self.closed = False

    # -- topics and messages ---------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, offered_qos=(),
                  topic_type_hash: str | None = None) -> None:
        """Register a topic. ``offered_qos``: the publishers' QoSProfiles; the type hash defaults to
        the installed type description's."""
        if topic in self._topics:
            raise ValueError(f"topic {topic!r} is already in the bag")
        msgtype = full_type_name(msgtype)
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._mcap.register_schema(
                name=msgtype, encoding="ros2msg",
                data=message_definition(msgtype).encode("utf-8"))
        digest = type_hash(msgtype) if topic_type_hash is None else topic_type_hash
        offered_qos = list(offered_qos)
        channel_id = self._mcap.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype],
            metadata={"offered_qos_profiles": dump_profiles(offered_qos),
                      "topic_type_hash": digest})
        self._topics[topic] = _Topic(topic, msgtype, channel_id, offered_qos, digest)

    def has_topic(self, topic: str) -> bool:
        return topic in self._topics

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None,
              sequence: int = 0) -> None:
        """One serialized message. ``log_time``: when it was received, ``publish_time``: when it
        was sent (defaults to ``log_time``), both in nanoseconds since the epoch."""
        entry = self._topics[topic]
        self._mcap.add_message(channel_id=entry.channel_id, log_time=log_time, data=data,
                               publish_time=log_time if publish_time is None else publish_time,
                               sequence=sequence & 0xFFFFFFFF)
        entry.message_count += 1
        self._span.add(log_time)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record (string key-value pairs), e.g. the run's configuration."""
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    @property
    def message_count(self) -> int:
        return self._span.count

    # -- closing ---------------------------------------------------------------------------------
    def bag_info(self) -> dict:
        """The rosbag2 metadata (the content of metadata.yaml's ``rosbag2_bagfile_information``)."""
        span = self._span

        def duration():     # fresh mappings each time, so the YAML has no anchors
            return {"nanoseconds": span.end - span.start}

        def start():
            return {"nanoseconds_since_epoch": span.start}

        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": duration(),
            "starting_time": start(),
            "message_count": span.count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.msgtype,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": [qos_to_dict(q) for q in t.offered_qos],
                                    "type_description_hash": t.type_hash},
                 "message_count": t.message_count}
                for t in self._topics.values()],
            # chunk compression belongs to the storage plugin, as in rosbag2's MCAP storage
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{"path": self.file_name, "starting_time": start(), "duration": duration(),
                       "message_count": span.count}],
            "custom_data": self.custom_data,
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Write the summary and indexes, then metadata.yaml. Safe to call twice."""
        if self.closed:
            return
        self.closed = True
        info = self.bag_info()
        try:
            # rosbag2 reads this record to learn the metadata version (and so how to parse QoS)
            self._mcap.add_metadata(ROSBAG2_RECORD, {"serialized_metadata": _dump(info)})
            self._mcap.finish()
        finally:
            self._stream.close()
        temporary = self.path / f".{METADATA_FILE}.tmp"
        temporary.write_text(_dump({"rosbag2_bagfile_information": info}), encoding="utf-8")
        os.replace(temporary, self.path / METADATA_FILE)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _dump(data: dict) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)
