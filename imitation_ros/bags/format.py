"""The bag format, written once: rosbag2's (Jazzy) directory layout and metadata, and the records
imitation_ros adds. The writer, the reader, repair and info all take their constants and the
metadata layout from here."""

from __future__ import annotations

#: rosbag2's metadata version in Jazzy (QoS policies stored by name).
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
METADATA_FILE = "metadata.yaml"
#: rosbag2's default MCAP chunk size.
DEFAULT_CHUNK_SIZE = 768 * 1024
#: Name of the MCAP metadata record in which rosbag2 keeps its serialized metadata.
ROSBAG2_RECORD = "rosbag2"
#: Name of the MCAP metadata record holding the run config (key ``config``: the JSON).
METADATA_RECORD = "imitation_ros/run"
