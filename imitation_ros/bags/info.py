"""`imitation-ros bag info BAG`: what a bag holds (topics, types, counts, QoS, duration)."""

from __future__ import annotations

from datetime import datetime, timezone

from imitation_ros.bags.format import ROSBAG2_RECORD


def describe(reader) -> str:
    """A bag's summary, one topic a line."""
    start = ("-" if reader.start_time is None else
             datetime.fromtimestamp(reader.start_time / 1e9, timezone.utc).isoformat())
    lines = [f"bag:      {reader.path}",
             f"files:    {', '.join(f.name for f in reader.files)}",
             f"messages: {reader.message_count}",
             f"duration: {reader.duration / 1e9:.3f} s",
             f"start:    {start}",
             "topics:"]
    width = max((len(name) for name in reader.topics), default=0)
    for name, topic in sorted(reader.topics.items()):
        offers = {_offer(profile) for profile in topic.offered_qos_profiles} or {"-"}
        lines.append(f"  {name:<{width}}  {topic.msgtype}  {topic.message_count} msgs  "
                     f"[{'; '.join(sorted(offers))}]")
    records = sorted(name for name in reader.metadata if name != ROSBAG2_RECORD)
    if records:
        lines.append(f"metadata: {', '.join(records)}")
    if reader.custom_data:
        lines.append(f"custom data: {', '.join(sorted(reader.custom_data))}")
    return "\n".join(lines)


def _offer(profile: dict) -> str:
    """One offered profile (rosbag2's mapping) in short: reliability, durability, history."""
    def policy(name: str) -> str:
        return str(profile.get(name, "?"))

    depth = f" {profile.get('depth', '?')}" if policy("history") == "keep_last" else ""
    return f"{policy('reliability')}, {policy('durability')}, {policy('history')}{depth}"
