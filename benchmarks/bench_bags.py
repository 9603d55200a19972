"""Recording speed: the recorder node over DDS against writing the same messages directly with
the mcap library, in one run; and whether the recorder keeps every step of mentor_sim running
free at its top rate.

- ``mcap_direct``: the serialized mentor/state messages into an mcap Writer (chunked, indexed,
  uncompressed, like our bags), messages per second.
- ``bag_writer``: the same through our BagWriter (rosbag2 layout on top of mcap).
- ``reading``: that bag read back in log-time order by the mcap library's reader and by our
  BagReader, which checks every size before it reads or decompresses anything (messages per
  second, best of 3).
- ``recorder``: the recorder node in this process, fed over DDS by a publisher process sending
  one burst (reliable, a history deep enough to resend anything); messages per second from its
  first written message to its last, and how many arrived.
- ``top_rate``: mentor_sim in free mode with an unreachable rate, recorded by the recorder
  process; the steps per second it reached and the steps missing from the bag (must be 0).
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

QUICK = {"messages": 5000, "sim_steps": 2000}
FULL = {"messages": 50000, "sim_steps": 20000}
TIMEOUT = 120.0
#: Seconds without a new message after which a recording is taken to be over.
IDLE = 3.0

PUBLISHER = """
import sys, time, rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile
from imitation_ros.ros import contract
n = int(sys.argv[1])
rclpy.init()
node = rclpy.create_node("bench_bags_publisher")
# reliable with a history of every message: a reader that falls behind gets the rest resent,
# so the burst measures the recorder, and nothing is lost
pub = node.create_publisher(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                            QoSProfile(depth=n))
deadline = time.monotonic() + 30
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.01)
for i in range(n):
    pub.publish(contract.encode_mentor_state(i, i == 0, i % 264))
pub.wait_for_all_acked(Duration(seconds=60))
rclpy.shutdown()
"""


def serialized_messages(n: int) -> list[bytes]:
    from rclpy.serialization import serialize_message

    from imitation_ros.ros import contract
    return [serialize_message(contract.encode_mentor_state(i, i == 0, i % 264)) for i in range(n)]


def mcap_direct(messages: list[bytes]) -> float:
    from imitation_ros.bags import message_definition
    started = time.perf_counter()
    writer = Writer(io.BytesIO(), chunk_size=768 * 1024, compression=CompressionType.NONE)
    writer.start(profile="ros2")
    schema = writer.register_schema("std_msgs/msg/Int64MultiArray", "ros2msg",
                                    message_definition("std_msgs/msg/Int64MultiArray").encode())
    channel = writer.register_channel("/mentor/state", "cdr", schema)
    for i, data in enumerate(messages):
        writer.add_message(channel, log_time=i, data=data, publish_time=i)
    writer.finish()
    return len(messages) / (time.perf_counter() - started)


def bag_writer(messages: list[bytes], directory: Path) -> float:
    from imitation_ros.bags import BagWriter
    from imitation_ros.ros import contract
    started = time.perf_counter()
    with BagWriter(directory / "bag_writer") as writer:
        writer.add_topic("/mentor/state", "std_msgs/msg/Int64MultiArray",
                         [contract.MENTOR_STATE.qos])
        for i, data in enumerate(messages):
            writer.write("/mentor/state", data, log_time=i)
    return len(messages) / (time.perf_counter() - started)


def reading(bag: Path) -> dict:
    """Messages per second reading ``bag`` (one MCAP file) in log-time order, best of 3."""
    from mcap.reader import make_reader

    from imitation_ros.bags import BagReader

    def mcap_library() -> int:
        with open(next(bag.glob("*.mcap")), "rb") as stream:
            return sum(1 for _ in make_reader(stream).iter_messages(log_time_order=True))

    def ours() -> int:
        return sum(1 for _ in BagReader(bag).messages())

    rates = {}
    for name, read in (("mcap_reader", mcap_library), ("bag_reader", ours)):
        best = float("inf")
        for _ in range(3):
            started = time.perf_counter()
            count = read()
            best = min(best, time.perf_counter() - started)
        rates[name] = count / best
    return rates


def recorder_over_dds(n: int, directory: Path) -> dict:
    """The Recorder node here, a publisher process sending n messages; written msgs/s."""
    import rclpy

    from imitation_ros.ros.nodes.recorder import Recorder

    bag = directory / "recorded"
    rclpy.init(args=["--ros-args", "-p", f"bag:={bag}", "-p", "topics:=[mentor/state]"])
    try:
        recorder = Recorder()
        executor = Recorder.executor_class()
        executor.add_node(recorder)
        publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(n)],
                                     env=os.environ.copy())
        first = last = None
        deadline = time.monotonic() + TIMEOUT
        try:
            # until all are written, or the publisher is done and nothing came for a while
            while recorder.writer.message_count < n and time.monotonic() < deadline:
                before = recorder.writer.message_count
                executor.spin_once(timeout_sec=0.1)
                count = recorder.writer.message_count
                if count > before:
                    last = (time.perf_counter(), count)
                    first = first or (last[0], count)
                elif publisher.poll() is not None and last and \
                        time.perf_counter() - last[0] > IDLE:
                    break
        finally:
            publisher.wait(TIMEOUT)
        recorder.on_shutdown()
        written = recorder.writer.message_count
        recorder.destroy_node()
    finally:
        rclpy.try_shutdown()
    rate = (last[1] - first[1]) / (last[0] - first[0]) if last and last[0] > first[0] else 0.0
    return {"messages": n, "written": written, "msgs_per_s": rate}


def simulator_top_rate(steps: int, directory: Path) -> dict:
    """mentor_sim free at an unreachable rate with the recorder process: steps/s, steps lost.
    A subscriber here watches for the last step (the simulator waits for both to match)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import deserialize_message

    from imitation_ros.bags import BagReader
    from imitation_ros.ros import contract

    bag = directory / "top_rate"
    context = rclpy.Context()
    rclpy.init(context=context)
    watcher = rclpy.create_node("bench_bags_watcher", context=context)
    last = [-1]
    watcher.create_subscription(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                                lambda m: last.__setitem__(0, int(m.data[0])),
                                contract.MENTOR_STATE.qos)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(watcher)
    recorder = subprocess.Popen(_node("recorder", "-p", f"bag:={bag}", "-p",
                                      "topics:=[mentor/state, mentor/pose, map]"),
                                env=os.environ.copy())
    mentor = subprocess.Popen(_node("mentor_sim", "-p", "mode:=free", "-p", f"t_max:={steps}",
                                    "-p", "rate:=1000000.0", "-p", "wait_for_learner:=false",
                                    "-p", "min_subscribers:=2"), env=os.environ.copy())
    try:
        deadline = time.monotonic() + TIMEOUT
        while last[0] < steps and time.monotonic() < deadline and mentor.poll() is None:
            executor.spin_once(timeout_sec=0.1)
    finally:
        for proc in (mentor, recorder):
            proc.send_signal(signal.SIGINT)
            proc.wait(TIMEOUT)
        executor.shutdown()
        watcher.destroy_node()
        rclpy.shutdown(context=context)
    reader = BagReader(bag)
    recorded = [(m.log_time, deserialize_message(m.data, contract.MENTOR_STATE.msg_type).data[0])
                for m in reader.messages(["/mentor/state"])]
    span = (recorded[-1][0] - recorded[0][0]) / 1e9 if len(recorded) > 1 else 0.0
    return {"steps": steps, "recorded": len(recorded),
            "missing": len(set(range(steps + 1)) - {step for _, step in recorded}),
            "steps_per_s": (len(recorded) - 1) / span if span else 0.0}


def _node(executable: str, *ros_args: str) -> list[str]:
    return [sys.executable, "-m", f"imitation_ros.ros.nodes.{executable}", "--ros-args", *ros_args]


def run(quick: bool) -> dict:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sizes = QUICK if quick else FULL
    messages = serialized_messages(sizes["messages"])
    with tempfile.TemporaryDirectory(prefix="bench-bags-") as tmp:
        directory = Path(tmp)
        direct = mcap_direct(messages)
        ours = bag_writer(messages, directory)
        read = reading(directory / "bag_writer")
        recorder = recorder_over_dds(sizes["messages"], directory)
        top = simulator_top_rate(sizes["sim_steps"], directory)
    return {"messages": sizes["messages"], "mcap_direct_msgs_per_s": direct,
            "bag_writer_msgs_per_s": ours, "reading_msgs_per_s": read, "recorder": recorder,
            "recorder_vs_mcap": recorder["msgs_per_s"] / direct, "top_rate": top}


def table(result: dict) -> str:
    rec, top = result["recorder"], result["top_rate"]
    return "\n".join([
        f"recording {result['messages']} mentor/state messages (msgs/s):",
        f"  mcap Writer directly     {result['mcap_direct_msgs_per_s']:>10.0f}",
        f"  our BagWriter            {result['bag_writer_msgs_per_s']:>10.0f}",
        "reading it back in log-time order (msgs/s):",
        f"  mcap reader              {result['reading_msgs_per_s']['mcap_reader']:>10.0f}",
        f"  our BagReader (checked)  {result['reading_msgs_per_s']['bag_reader']:>10.0f}",
        f"  recorder node over DDS   {rec['msgs_per_s']:>10.0f}   "
        f"({result['recorder_vs_mcap']:.2f} x mcap; {rec['written']}/{rec['messages']} written)",
        f"mentor_sim free at its top rate: {top['steps_per_s']:.0f} steps/s, "
        f"{top['recorded']} of {top['steps'] + 1} steps recorded, {top['missing']} missing",
    ])
