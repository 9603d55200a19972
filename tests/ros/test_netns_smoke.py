"""Two test hosts in network namespaces: the link works, rclpy talks over it, teardown is clean."""

import json
import subprocess

import pytest

from support.netns import NamespacesUnavailable, VethLink, namespaces, root_interfaces

pytestmark = pytest.mark.ros

TOPIC = "netns_smoke"
LISTEN_SECONDS = 20.0

TALKER = """
import sys, time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64
rclpy.init()
node = rclpy.create_node("netns_talker")
publisher = node.create_publisher(Int64, sys.argv[1], QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE))
deadline, count = time.monotonic() + float(sys.argv[2]), 0
try:
    while time.monotonic() < deadline:
        publisher.publish(Int64(data=count))
        count += 1
        rclpy.spin_once(node, timeout_sec=0.05)
except KeyboardInterrupt:
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""

LISTENER = """
import json, sys, time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64
rclpy.init()
node = rclpy.create_node("netns_listener")
received = []
node.create_subscription(Int64, sys.argv[1], lambda msg: received.append(msg.data), QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE))
deadline, wanted = time.monotonic() + float(sys.argv[2]), int(sys.argv[3])
while time.monotonic() < deadline and len(received) < wanted:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps(received), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def create_link() -> VethLink:
    try:
        return VethLink.create()
    except NamespacesUnavailable as exc:
        pytest.skip(f"cannot create network namespaces here: {exc}")


@pytest.fixture
def link():
    link = create_link()
    try:
        yield link
    finally:
        link.delete()


def listen(link, talker_host, listener_host, seconds, wanted, discovery="SUBNET"):
    """The messages the listener got from a talker on the other host (the fixture stops both
    processes, whatever happens here)."""
    talker = link.python(talker_host, TALKER, TOPIC, seconds + 10, discovery=discovery)
    listener = link.python(listener_host, LISTENER, TOPIC, seconds, wanted, discovery=discovery,
                           stdout=subprocess.PIPE, text=True)
    out, _ = listener.communicate(timeout=seconds + 20)
    assert listener.returncode == 0 and talker.poll() is None, "a ROS process died"
    return json.loads(out)


def test_link_connects_the_namespaces_and_leaves_the_machine_alone():
    before = root_interfaces()
    link = create_link()
    try:
        assert {link.a.namespace, link.b.namespace} <= set(namespaces())
        assert root_interfaces() == before       # the veth ends live only in the namespaces
        assert link.reachable(link.a, link.b) and link.reachable(link.b, link.a)
        sleeper = link.spawn(link.a, ["sleep", "60"])
    finally:
        link.delete()
    assert sleeper.poll() is not None                    # teardown stops what ran inside
    assert not {link.a.namespace, link.b.namespace} & set(namespaces())
    assert root_interfaces() == before


def test_rclpy_talks_across_the_link(link):
    received_before = link.received_packets(link.b)
    received = listen(link, link.a, link.b, LISTEN_SECONDS, wanted=20)
    assert len(received) == 20 and received == sorted(received)
    # the messages crossed the veth pair (UDP only, no shared memory)
    assert link.received_packets(link.b) - received_before >= 20


def test_localhost_discovery_does_not_cross_the_link(link):
    """The control: each namespace has its own loopback, so LOCALHOST stays inside one."""
    received = listen(link, link.a, link.b, 5.0, wanted=1, discovery="LOCALHOST")
    assert received == []
