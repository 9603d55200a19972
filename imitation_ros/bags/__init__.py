"""rosbag2-compatible bags (MCAP storage) without ROS.

:class:`BagWriter` writes a rosbag2 directory the way rosbag2's MCAP storage does (split by size
or duration if asked); :class:`BagReader` reads one back (raw CDR bytes in log-time order, or
decoded from the bag's own schemas), every size in it checked before it is believed
(:mod:`imitation_ros.bags.mcapfile`); :func:`open_bag` also reads, through rosbags, the forms
rosbag2 and rosbags-convert write besides (:mod:`imitation_ros.bags.foreign`: sqlite3 storage,
whole-file compression). The format itself is :mod:`imitation_ros.bags.format`. Nothing here
imports rclpy or a message package; the installed interface files
(:mod:`imitation_ros.bags.definitions`, which the writer reads when a topic is added) are
imported only when one of their names is used.
"""

from imitation_ros.bags.format import DEFAULT_CHUNK_SIZE, METADATA_VERSION
from imitation_ros.bags.reader import BagError, BagMessage, BagReader, TopicInfo, open_bag
from imitation_ros.bags.writer import BagWriter

_DEFINITIONS = ("DefinitionNotFound", "full_type_name", "message_class", "message_definition",
                "type_hash", "type_name_of")


def __getattr__(name: str):
    if name in _DEFINITIONS:
        from imitation_ros.bags import definitions
        return getattr(definitions, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BagError", "BagMessage", "BagReader", "BagWriter", "DEFAULT_CHUNK_SIZE",
           "METADATA_VERSION", "TopicInfo", "open_bag", *_DEFINITIONS]
