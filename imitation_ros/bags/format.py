"""The bag format, written once: rosbag2's (Jazzy) directory layout and metadata, its QoS form,
and the records imitation_ros adds. The writer, the reader, repair and info all take their
constants, the metadata layout and the YAML dump from here. Nothing here needs ROS.

A bag directory holds MCAP files and ``metadata.yaml``, whose ``rosbag2_bagfile_information``
(:func:`bagfile_information`) is also stored, as YAML text, in each MCAP file's ``rosbag2``
metadata record. A topic's offered QoS profiles are mappings in rosbag2's form
(:data:`QOS_FIELDS`, :func:`rosbag2_qos`): YAML text in the MCAP channel's metadata, a YAML
list in metadata.yaml.
"""

from __future__ import annotations

import enum
import reprlib
from collections.abc import Mapping
from dataclasses import dataclass, field

import yaml

#: rosbag2's metadata version in Jazzy (QoS policies stored by name).
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
METADATA_FILE = "metadata.yaml"
#: The key of metadata.yaml's one mapping.
BAGFILE_INFORMATION = "rosbag2_bagfile_information"
#: rosbag2's default MCAP chunk size.
DEFAULT_CHUNK_SIZE = 768 * 1024
#: The recorder closes its open chunk at least this often (seconds), so that a SIGKILL loses
#: at most this much of the recording.
DEFAULT_CHUNK_SECONDS = 1.0
#: The most decompressed chunk data a reader holds at once (one chunk, or the chunks whose time
#: ranges overlap while their messages are merged into log-time order): a 100 KB compressed
#: chunk can claim, or expand to, terabytes.
MAX_CHUNK_BYTES = 256 * 2 ** 20
#: The environment variable that sets another limit for the commands (`learn`, `bag info`,
#: `bag repair`); the replayer has the parameter ``max_chunk_bytes``.
MAX_CHUNK_BYTES_VARIABLE = "IMITATION_ROS_MAX_CHUNK_BYTES"
#: The largest metadata.yaml a reader parses (one of thousands of split files is a few MB).
MAX_METADATA_BYTES = 16 * 2 ** 20
#: The most characters of custom_data (rosbag2's string pairs) bag repair carries over.
MAX_CUSTOM_DATA = 2 ** 20
#: Name of the MCAP metadata record in which rosbag2 keeps its serialized metadata.
ROSBAG2_RECORD = "rosbag2"
#: Name of the MCAP metadata record holding the run config (key :data:`RUN_CONFIG_KEY`: the
#: JSON), written when each file starts (so a killed recording keeps it); the same name is the
#: key of metadata.yaml's ``custom_data`` that holds the JSON too, the one place rosbag2's own
#: tools carry over.
METADATA_RECORD = "imitation_ros/run"
RUN_CONFIG_KEY = "config"
#: Storage identifiers of metadata.yaml: our own reader's, and those read through rosbags
#: (another storage, or rosbag2's whole-file or per-message compression).
MCAP_STORAGE = "mcap"
SQLITE3_STORAGE = "sqlite3"
#: The fields of one offered QoS profile, in rosbag2's order. Policies are lower-case names
#: (numbers before version 9), durations ``{sec, nsec}`` mappings.
QOS_FIELDS = ("history", "depth", "reliability", "durability", "deadline", "lifespan",
              "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions")


@dataclass
class TopicSummary:
    """A topic as metadata.yaml describes it, with the messages counted so far."""

    name: str
    msgtype: str
    serialization_format: str
    offered_qos_profiles: list[dict]
    type_hash: str
    message_count: int = 0


@dataclass
class FileSummary:
    """One MCAP file of a bag: its name in the bag, its topics and its messages' log times."""

    path: str
    topics: dict[str, TopicSummary] = field(default_factory=dict)
    message_count: int = 0
    start: int = 0
    end: int = 0

    def add(self, topic: TopicSummary, log_time: int) -> None:
        """Count one message of ``topic`` logged at ``log_time``."""
        self.start = log_time if self.message_count == 0 else min(self.start, log_time)
        self.end = max(self.end, log_time)
        self.message_count += 1
        topic.message_count += 1


def bagfile_information(files: list[FileSummary], custom_data: dict | None = None) -> dict:
    """``rosbag2_bagfile_information`` (version 9) of a bag made of ``files``; a topic in several
    files is described by its first and counted in all."""
    topics: dict[str, dict] = {}
    for file in files:
        for topic in file.topics.values():
            entry = topics.setdefault(topic.name, {
                "topic_metadata": {"name": topic.name, "type": topic.msgtype,
                                   "serialization_format": topic.serialization_format,
                                   "offered_qos_profiles": topic.offered_qos_profiles,
                                   "type_description_hash": topic.type_hash},
                "message_count": 0})
            entry["message_count"] += topic.message_count
    written = [file for file in files if file.message_count]
    start = min((file.start for file in written), default=0)
    end = max((file.end for file in written), default=0)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": MCAP_STORAGE,
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(file.message_count for file in files),
        "topics_with_message_count": list(topics.values()),
        # chunk compression belongs to the storage plugin, as in rosbag2's MCAP storage
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file.path for file in files],
        "files": [{"path": file.path,
                   "starting_time": {"nanoseconds_since_epoch": file.start},
                   "duration": {"nanoseconds": file.end - file.start},
                   "message_count": file.message_count} for file in files],
        "custom_data": dict(custom_data or {}),
        "ros_distro": ROS_DISTRO,
    }


def metadata_yaml(info: dict) -> str:
    """The text of metadata.yaml for ``info`` (:func:`bagfile_information`)."""
    return dump_yaml({BAGFILE_INFORMATION: info})


class _Dumper(yaml.SafeDumper):
    # A mapping used twice (one profile offered on two topics) would otherwise become a YAML
    # anchor and alias; rosbag2 never writes those.
    def ignore_aliases(self, data) -> bool:
        return True


def dump_yaml(data) -> str:
    """Block-style YAML, keys in the given order, no anchors."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


def rosbag2_qos(profile) -> dict:
    """One offered QoS profile in rosbag2's form, from a mapping with the :data:`QOS_FIELDS` or
    an object with them as attributes (an rclpy QoSProfile: enum policies, durations with
    ``nanoseconds``); ValueError if a field is missing."""
    values = profile if isinstance(profile, Mapping) else {
        name: getattr(profile, name) for name in QOS_FIELDS if hasattr(profile, name)}
    missing = [name for name in QOS_FIELDS if name not in values]
    if missing:
        raise ValueError(f"QoS profile {profile!r} lacks {', '.join(missing)}")
    return {name: _qos_value(values[name]) for name in QOS_FIELDS}


def _qos_value(value):
    """A policy enum by its lower-case name, a duration as ``{sec, nsec}``; values already in
    rosbag2's form as they are."""
    if isinstance(value, enum.Enum):
        return value.name.lower()
    if hasattr(value, "nanoseconds"):
        sec, nsec = divmod(int(value.nanoseconds), 1_000_000_000)
        return {"sec": sec, "nsec": nsec}
    return value


def dump_profiles(profiles: list[dict]) -> str:
    """The YAML text of offered QoS profiles (the MCAP channel's ``offered_qos_profiles``)."""
    return dump_yaml(list(profiles)).strip() if profiles else ""


def load_profiles(text) -> list[dict]:
    """Offered QoS profiles from YAML text or an already parsed list; empty for "" or None.
    Raises ValueError for anything but a list of mappings of :data:`QOS_FIELDS` to plain values
    (durations ``{sec, nsec}``); keeping to that form also keeps YAML aliases (``*a``) from
    standing for more data than the text holds."""
    try:
        items = yaml.safe_load(text) if isinstance(text, str) else text
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        raise ValueError(f"offered QoS profiles are not YAML: {exc}") from exc
    items = items or []
    if not isinstance(items, list) or not all(_is_profile(item) for item in items):
        # (reprlib: the repr of nested aliases would be as large as what they stand for)
        raise ValueError(f"offered QoS profiles must be a list of mappings of "
                         f"{', '.join(QOS_FIELDS)}, got {reprlib.repr(items)}")
    return items


def _is_profile(item) -> bool:
    def plain(value) -> bool:
        return value is None or isinstance(value, (str, int, float))

    return isinstance(item, dict) and all(
        name in QOS_FIELDS and (plain(value) or isinstance(value, dict) and all(
            key in ("sec", "nsec") and plain(part) for key, part in value.items()))
        for name, value in item.items())


def run_custom_data(run_config: str) -> dict[str, str]:
    """metadata.yaml's ``custom_data`` of a bag recording a run whose settings are the JSON
    ``run_config`` (none for "")."""
    return {METADATA_RECORD: run_config} if run_config else {}


def split_file_name(bag_name: str, index: int) -> str:
    """The name of a bag's ``index``-th MCAP file, as rosbag2 names them: ``<bag>_0.mcap``,
    ``<bag>_1.mcap``, ..."""
    return f"{bag_name}_{index}.mcap"
