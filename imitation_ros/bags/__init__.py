"""rosbag2-compatible bags (MCAP storage) without a running ROS context.

:class:`BagWriter` writes a rosbag2 directory the way rosbag2's MCAP storage does;
:class:`BagReader` reads one back (raw CDR bytes in log-time order).
"""

from imitation_ros.bags.definitions import (DefinitionNotFound, full_type_name, message_class, message_definition,
                          type_hash, type_name_of)
from imitation_ros.bags.qos import dump_profiles, load_profiles, qos_from_dict, qos_to_dict
from imitation_ros.bags.reader import BagError, BagMessage, BagReader, TopicInfo
from imitation_ros.bags.writer import DEFAULT_CHUNK_SIZE, METADATA_VERSION, BagWriter

__all__ = ["BagError", "BagMessage", "BagReader", "BagWriter", "DEFAULT_CHUNK_SIZE",
           "DefinitionNotFound", "METADATA_VERSION", "TopicInfo", "dump_profiles",
           "full_type_name", "load_profiles", "message_class", "message_definition",
           "qos_from_dict", "qos_to_dict", "type_hash", "type_name_of"]
