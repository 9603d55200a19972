"""Writing rosbag2 bags: a directory with MCAP files (one, or several for a split bag) and
metadata.yaml, laid out the way rosbag2's MCAP storage (Jazzy) writes them, so
``ros2 bag info/play`` and Foxglove open it.

:class:`BagFileWriter` writes one MCAP file and keeps its summary; :class:`BagWriter` (the
directory) and :mod:`imitation_ros.bags.repair` both write through it. No ROS context is needed:
messages arrive already serialized (CDR bytes, as a ``raw=True`` subscription or
``rclpy.serialization.serialize_message`` gives them). Only :meth:`BagWriter.add_topic` reads
the installed interface files (:mod:`imitation_ros.bags.definitions`).
"""

from __future__ import annotations

import os
from pathlib import Path

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from imitation_ros import __version__
from imitation_ros.bags.format import (
    DEFAULT_CHUNK_SIZE,
    METADATA_FILE,
    ROSBAG2_RECORD,
    FileSummary,
    TopicSummary,
    bagfile_information,
    dump_profiles,
    dump_yaml,
    load_profiles,
    metadata_yaml,
    rosbag2_qos,
    split_file_name,
)

#: BagWriter's ``compression`` choices.
COMPRESSIONS = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD}
#: A message record's bytes besides its data (opcode, length, channel, sequence, two times),
#: and its message index entry: what a message adds to a file, uncompressed.
MESSAGE_OVERHEAD = 9 + 22 + 16


class BagFileWriter:
    """One MCAP file of a bag, written to the binary ``stream`` (which the caller opens and
    closes).

    It registers schemas and channels and writes messages, counting them into ``summary`` (the
    file's :class:`~imitation_ros.bags.format.FileSummary`, named as the file is in the bag);
    :meth:`finish` adds rosbag2's metadata record and the MCAP summary and indexes.
    """

    def __init__(self, stream, summary: FileSummary, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: CompressionType = CompressionType.NONE, profile: str = "ros2",
                 library: str = f"imitation_ros {__version__}; {LIBRARY_IDENTIFIER}"):
        self._mcap = Writer(stream, chunk_size=chunk_size, compression=compression)
        self._mcap.start(profile=profile, library=library)
        self.summary = summary
        self._channels: dict[int, TopicSummary] = {}
        self._schemas: dict[str, int] = {}      # the ros2msg schemas of add_topic, by type

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema; its id in this file."""
        return self._mcap.register_schema(name=name, encoding=encoding, data=data)

    def add_channel(self, topic: str, schema_id: int, msgtype: str, message_encoding: str,
                    metadata: dict[str, str]) -> int:
        """Register a channel (``schema_id`` 0: none); its id in this file. The first channel of
        a topic describes it in the summary, with the offered QoS and type hash of its rosbag2
        ``metadata``."""
        channel_id = self._mcap.register_channel(topic=topic, message_encoding=message_encoding,
                                                 schema_id=schema_id, metadata=metadata)
        summary = self.summary.topics.get(topic)
        if summary is None:
            try:
                offered = load_profiles(metadata.get("offered_qos_profiles", ""))
            except ValueError:      # a foreign or damaged channel: the text stays in the file
                offered = []
            summary = self.summary.topics[topic] = TopicSummary(
                topic, msgtype, message_encoding, offered, metadata.get("topic_type_hash", ""))
        self._channels[channel_id] = summary
        return channel_id

    def add_topic(self, topic: str, msgtype: str, definition: str, type_hash: str,
                  offered_qos: list[dict]) -> int:
        """A CDR channel as rosbag2 registers it: a ``ros2msg`` schema with ``definition`` (one
        per type) and the offered QoS profiles and type hash as channel metadata."""
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self.add_schema(msgtype, "ros2msg",
                                                     definition.encode("utf-8"))
        return self.add_channel(topic, self._schemas[msgtype], msgtype, "cdr",
                                {"offered_qos_profiles": dump_profiles(offered_qos),
                                 "topic_type_hash": type_hash})

    def write(self, channel_id: int, data: bytes, log_time: int, publish_time: int,
              sequence: int = 0) -> None:
        """One serialized message; times in nanoseconds since the epoch."""
        self._mcap.add_message(channel_id=channel_id, log_time=log_time, data=data,
                               publish_time=publish_time, sequence=sequence & 0xFFFFFFFF)
        self.summary.add(self._channels[channel_id], log_time)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record (string key-value pairs)."""
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        self._mcap.add_attachment(create_time, log_time, name, media_type, data)

    def flush(self) -> None:
        """Write the open chunk (if it holds a message) and everything buffered to the file."""
        self._mcap.flush()

    def finish(self, custom_data: dict | None = None) -> dict:
        """Write rosbag2's metadata record, then the summary, indexes and footer; returns the
        bag information of this file (``custom_data`` included) as stored in the record."""
        info = bagfile_information([self.summary], custom_data)
        # rosbag2 reads this record to learn the metadata version (and so how to parse QoS)
        self._mcap.add_metadata(ROSBAG2_RECORD, {"serialized_metadata": dump_yaml(info)})
        self._mcap.finish()
        return info


class BagWriter:
    """Writes one rosbag2 directory. Use as a context manager or call :meth:`close`.

    ``chunk_size`` bounds the uncompressed chunks (a chunk is closed once it exceeds it, so every
    chunk holds at least one message and is larger than any message in it); ``compression`` is
    ``"none"`` (rosbag2's default) or ``"zstd"``. ``custom_data`` goes into metadata.yaml.

    ``max_bag_size`` > 0 splits the bag as rosbag2's ``--max-bag-size`` does: once a file holds
    that many bytes (its summary comes after), the next message starts the next file,
    ``<bag>_1.mcap``, ``<bag>_2.mcap``, ..., with every topic and metadata record again.
    ``max_bag_duration`` > 0 (seconds) splits as ``--max-bag-duration`` does: a message logged
    more than that after the file's first message starts the next file. A file
    has its header and metadata records on disk as soon as it starts, so a SIGKILL at any time
    leaves files that ``bag repair`` reads; :meth:`flush` puts the open chunk there too.
    """

    def __init__(self, path: Path | str, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: str = "none", custom_data: dict[str, str] | None = None,
                 max_bag_size: int = 0, max_bag_duration: float = 0.0):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, "
                             f"got {compression!r}")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        if max_bag_size < 0:
            raise ValueError(f"max_bag_size must be 0 (no split) or positive, got {max_bag_size}")
        if not max_bag_duration >= 0:
            raise ValueError(f"max_bag_duration must be 0 (no split) or positive, got "
                             f"{max_bag_duration}")
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise FileExistsError(f"bag directory {self.path} already exists and is not empty")
        self.path.mkdir(parents=True, exist_ok=True)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.chunk_size, self.compression = chunk_size, COMPRESSIONS[compression]
        self.max_bag_size = max_bag_size
        self.max_bag_duration = round(max_bag_duration * 1e9)      # nanoseconds
        self._topics: dict[str, tuple] = {}       # BagFileWriter.add_topic's arguments, by topic
        self._records: list[tuple[str, dict[str, str]]] = []
        self._closed_files: list[FileSummary] = []
        self._closed_bytes = 0
        self.closed = False
        self._start_file()

    def _start_file(self) -> None:
        name = split_file_name(self.path.name, len(self._closed_files))
        # the file gets its name once its header is in it: a SIGKILL never leaves an empty
        # .mcap (which bag repair could not take for one) beside the others
        starting = self.path / f".{name}.starting"
        self._stream = open(starting, "wb")
        self._file = BagFileWriter(self._stream, FileSummary(name), self.chunk_size,
                                   self.compression)
        self._channels = {topic: self._file.add_topic(topic, *spec)
                          for topic, spec in self._topics.items()}
        for record in self._records:
            self._file.add_metadata(*record)
        self._stream.flush()
        os.replace(starting, self.path / name)
        self._written = self._stream.tell()     # bytes in the file (the open chunk not yet)
        self._open_chunk = 0                    # estimated bytes of the open chunk

    # -- topics and messages ---------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, offered_qos=(),
                  topic_type_hash: str | None = None) -> None:
        """Register a topic of an installed message type. ``offered_qos``: the publishers'
        profiles, as rosbag2's mappings or rclpy QoSProfiles (see
        :func:`~imitation_ros.bags.format.rosbag2_qos`); the type hash defaults to the installed
        type description's."""
        # only writing needs the installed interface files (and ament_index_python)
        from imitation_ros.bags.definitions import full_type_name, message_definition, type_hash

        if topic in self._channels:
            raise ValueError(f"topic {topic!r} is already in the bag")
        msgtype = full_type_name(msgtype)
        digest = type_hash(msgtype) if topic_type_hash is None else topic_type_hash
        self._topics[topic] = (msgtype, message_definition(msgtype), digest,
                               [rosbag2_qos(profile) for profile in offered_qos])
        self._channels[topic] = self._file.add_topic(topic, *self._topics[topic])

    def has_topic(self, topic: str) -> bool:
        return topic in self._channels

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None,
              sequence: int = 0) -> None:
        """One serialized message. ``log_time``: when it was received, ``publish_time``: when it
        was sent (defaults to ``log_time``), both in nanoseconds since the epoch."""
        if self._split_due(log_time):
            self._finish_file()
            self._start_file()
        self._file.write(self._channels[topic], data, log_time,
                         log_time if publish_time is None else publish_time, sequence)
        self._open_chunk += MESSAGE_OVERHEAD + len(data)
        self._count_written()

    def _split_due(self, log_time: int) -> bool:
        """Whether a message logged at ``log_time`` starts the next file (never the first)."""
        file = self._file.summary
        if not file.message_count:
            return False
        return bool(self.max_bag_size and self._written + self._open_chunk >= self.max_bag_size
                    or self.max_bag_duration and log_time - file.start > self.max_bag_duration)

    def _count_written(self) -> None:
        written = self._stream.tell()
        if written != self._written:        # the open chunk went into the file
            self._written, self._open_chunk = written, 0

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record (string key-value pairs), e.g. the run's configuration; in
        every file of a split bag, and on disk at once."""
        record = (name, {str(k): str(v) for k, v in data.items()})
        self._records.append(record)
        self._file.add_metadata(*record)
        self._stream.flush()
        self._count_written()

    def flush(self) -> None:
        """Close the open chunk and write everything so far to the file (not fsync: what a
        SIGKILL would lose, not a power cut). Nothing once the bag is closed."""
        if self.closed:
            return
        self._file.flush()
        self._count_written()

    @property
    def message_count(self) -> int:
        return sum(f.message_count for f in self._closed_files) + self._file.summary.message_count

    @property
    def size(self) -> int:
        """The bag's bytes so far: its files, the open chunk estimated uncompressed."""
        return self._closed_bytes + self._written + self._open_chunk

    @property
    def files(self) -> list[str]:
        """The names of the bag's MCAP files so far."""
        return [f.path for f in self._closed_files] + [self._file.summary.path]

    # -- closing ---------------------------------------------------------------------------------
    def _finish_file(self) -> None:
        try:
            self._file.finish(self.custom_data)
            self._closed_bytes += self._stream.tell()
        finally:
            self._stream.close()
        self._closed_files.append(self._file.summary)

    def close(self) -> None:
        """Write the summary and indexes, then metadata.yaml. Safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self._finish_file()
        temporary = self.path / f".{METADATA_FILE}.tmp"
        temporary.write_text(metadata_yaml(bagfile_information(self._closed_files,
                                                               self.custom_data)),
                             encoding="utf-8")
        os.replace(temporary, self.path / METADATA_FILE)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
