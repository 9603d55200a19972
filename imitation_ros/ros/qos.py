"""rclpy QoS profiles from the plain mappings bags store them as (rosbag2's form, see
:mod:`imitation_ros.bags.format`), for offering again what publishers offered when a bag was
recorded. The other way needs no rclpy: :func:`imitation_ros.bags.format.rosbag2_qos`."""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

_POLICIES = {"history": HistoryPolicy, "reliability": ReliabilityPolicy,
             "durability": DurabilityPolicy, "liveliness": LivelinessPolicy}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def qos_from_dict(data: dict) -> QoSProfile:
    """The profile of one rosbag2 QoS mapping (policies by name, or by number before
    metadata version 9); ValueError if it is malformed."""
    try:
        kwargs = {}
        for name, policy in _POLICIES.items():
            value = data[name]
            kwargs[name] = policy(value) if isinstance(value, int) else policy[value.upper()]
        for name in _DURATIONS:
            kwargs[name] = Duration(seconds=int(data[name]["sec"]),
                                    nanoseconds=int(data[name]["nsec"]))
        kwargs["depth"] = int(data["depth"])
        kwargs["avoid_ros_namespace_conventions"] = bool(data["avoid_ros_namespace_conventions"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"malformed QoS profile {data!r}: {exc}") from exc
    return QoSProfile(**kwargs)
