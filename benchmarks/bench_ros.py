"""The ROS system's speed against raw rclpy on this machine, in one run.

- ``raw``: round trips per second of std_msgs/Int64MultiArray ping-ponged between this process
  and another (reliable, the streams' QoS, rclpy's events executor as in the nodes).
- ``sync`` / ``free``: the closed loop, mentor_sim + observer_agent + em_learner as separate
  processes (no recorder), steps per second from the learner's first estimate to its fit at
  t_max, and that rate over the raw round-trip rate. Sync: the whole protocol (refit every 200
  steps, evaluation against the truth included); free: the simulators asked for FREE_RATE Hz
  (above it the learner, busy fitting, starts losing steps: they are counted as lost).
- the wall time of the sync run of the whole protocol (T = 5000), start-up and shutdown included.
- ``intake``: the CPU time a process spends per message one subscription takes from another
  process's publisher (reliable, KEEP_ALL on both sides, so the sender waits for the taker and
  nothing is lost), three ways: em_learner's (events executor, raw, checked and decoded by
  ``RawStream``), rclpy's deserialized message then the contract's decoder (the learner's former
  intake), and the single-threaded executor handing the callback each message's info, as a
  sender's identity would need (rclpy 7.1's message info holds no publisher GID, and the events
  executor passes none at all); as ratios to the learner's.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

QUICK = {"round_trips": 2000, "sync_t_max": 2000, "free_t_max": 2000, "intake": 20000}
FULL = {"round_trips": 10000, "sync_t_max": 5000, "free_t_max": 5000, "intake": 100000}
FREE_RATE = 1000.0
TIMEOUT = 120.0

PONG = """
import rclpy
from rclpy.experimental import EventsExecutor
from imitation_ros.ros import contract
rclpy.init()
node = rclpy.create_node("bench_ros_pong")
pub = node.create_publisher(contract.MENTOR_STATE.msg_type, "bench_ros/pong", contract.STREAM_QOS)


def echo(msg):
    pub.publish(msg)


node.create_subscription(contract.MENTOR_STATE.msg_type, "bench_ros/ping", echo,
                         contract.STREAM_QOS)
executor = EventsExecutor()
executor.add_node(node)
while True:     # spin_once, as the nodes' main loop does
    executor.spin_once(timeout_sec=0.1)
"""


def raw_round_trips(n: int) -> float:
    """Round trips per second between this process and a pong process."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    from imitation_ros.ros import contract

    pong = subprocess.Popen([sys.executable, "-c", PONG], env=os.environ.copy())
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("bench_ros_ping", context=context)
        pub = node.create_publisher(contract.MENTOR_STATE.msg_type, "bench_ros/ping",
                                    contract.STREAM_QOS)
        replies = []
        node.create_subscription(contract.MENTOR_STATE.msg_type, "bench_ros/pong",
                                 replies.append, contract.STREAM_QOS)
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + TIMEOUT
        warmup = 100
        started = None
        while len(replies) < n + warmup:
            if time.monotonic() > deadline:
                raise RuntimeError("the pong process did not answer in time")
            if len(replies) == warmup and started is None:
                started = time.perf_counter()
            if pub.get_subscription_count() and node.count_publishers("bench_ros/pong"):
                pub.publish(contract.encode_mentor_state(len(replies), False, 0))
                count = len(replies)
                while len(replies) == count and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.5)
            else:
                executor.spin_once(timeout_sec=0.05)
        seconds = time.perf_counter() - started
        executor.shutdown()
        node.destroy_node()
        return n / seconds
    finally:
        rclpy.shutdown(context=context)
        pong.kill()     # it holds nothing: no need to shut it down gently
        pong.wait(TIMEOUT)


#: Sends argv[1] mentor/state messages on bench_ros/intake as fast as a KEEP_ALL reliable
#: publisher can (it waits for the taker: a publish that waited too long is tried again), once a
#: subscriber matches.
INTAKE_SENDER = """
import sys, time, rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from imitation_ros.ros import contract
rclpy.init()
node = rclpy.create_node("bench_ros_sender")
qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(contract.MENTOR_STATE.msg_type, "bench_ros/intake", qos)
while pub.get_subscription_count() < 1:
    time.sleep(0.01)
time.sleep(0.5)
for step in range(int(sys.argv[1])):
    msg = contract.encode_mentor_state(step, step == 0, step % 200)
    while True:
        try:
            pub.publish(msg)
            break
        except RuntimeError:     # (rclpy's RCLError: the publish waited too long)
            time.sleep(0.001)
time.sleep(3600)    # (killed once taken)
"""
INTAKE_WAYS = ("learner", "deserialized", "with_info")


def intake(way: str, n: int) -> dict:
    """This process's CPU microseconds per message, and the messages per second, as one
    subscription here takes the sender's ``n`` messages ``way`` (one of INTAKE_WAYS)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from imitation_ros.ros import contract
    from imitation_ros.ros.nodes.em_learner import TEMPLATE_VALUES, RawStream

    stream = RawStream(contract.MENTOR_STATE, contract.encode_mentor_state(*TEMPLATE_VALUES[:3]),
                       contract.decode_mentor_state)
    taken = []
    callbacks = {"learner": lambda raw: taken.append(stream.read(raw)),
                 "deserialized": lambda msg: taken.append(contract.decode_mentor_state(msg)),
                 "with_info": lambda msg, info: taken.append(contract.decode_mentor_state(msg))}
    sender = subprocess.Popen([sys.executable, "-c", INTAKE_SENDER, str(n)],
                              env=os.environ.copy())
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("bench_ros_intake", context=context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(contract.MENTOR_STATE.msg_type, "bench_ros/intake",
                                 callbacks[way], qos, raw=way == "learner")
        executor = (SingleThreadedExecutor if way == "with_info" else EventsExecutor)(
            context=context)
        executor.add_node(node)
        deadline = time.monotonic() + TIMEOUT
        while not taken and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        started, cpu, first = time.perf_counter(), time.process_time(), len(taken)
        while len(taken) < n and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if len(taken) < n:
            raise RuntimeError(f"{way}: took {len(taken)} of {n} messages in time")
        result = {"cpu_us": (time.process_time() - cpu) / (n - first) * 1e6,
                  "per_s": (n - first) / (time.perf_counter() - started)}
        executor.shutdown()
        node.destroy_node()
        return result
    finally:
        rclpy.shutdown(context=context)
        sender.kill()
        sender.wait(TIMEOUT)


def closed_loop(mode: str, t_max: int) -> dict:
    """One run of the three nodes: the learner's fits and the seconds of each stage."""
    import yaml

    from imitation_ros.config import ProtocolConfig, RunConfig
    from imitation_ros.ros.launcher import StopSignals, node_parameters, run_nodes

    run_config = RunConfig(ProtocolConfig(t_max=t_max), mode=mode, rate=FREE_RATE)
    with tempfile.TemporaryDirectory(prefix="bench-ros-") as tmp:
        params = Path(tmp) / "params.yaml"
        params.write_text(yaml.safe_dump(node_parameters(run_config, bag=None)))
        started = time.perf_counter()
        with StopSignals() as signals:
            outcome = run_nodes(run_config, run_config.protocol.mdp(), params, None, Path(tmp),
                                TIMEOUT, os.environ.copy(), signals)
        fits, timing = outcome.fits, outcome.timing
        wall = time.perf_counter() - started
    last = fits[-1]
    return {"t_max": t_max, "steps_per_s": t_max / timing["run"], "run_s": timing["run"],
            "startup_s": timing["startup"], "shutdown_s": timing["shutdown"], "wall_s": wall,
            "fits": last["fit"], "fit_seconds_total": sum(f["fit_seconds"] for f in fits),
            "lost_steps": last["mentor_lost_steps"] + last["observer_lost_steps"]}


def run(quick: bool) -> dict:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sizes = QUICK if quick else FULL
    raw = raw_round_trips(sizes["round_trips"])
    result = {"raw_round_trips_per_s": raw, "round_trips": sizes["round_trips"]}
    for mode in ("sync", "free"):
        loop = closed_loop(mode, sizes[f"{mode}_t_max"])
        loop["ratio_to_raw"] = loop["steps_per_s"] / raw
        result[mode] = loop
    ways = {way: intake(way, sizes["intake"]) for way in INTAKE_WAYS}
    result["intake"] = {"messages": sizes["intake"], **ways,
                        "cpu_ratio_to_learner": {way: w["cpu_us"] / ways["learner"]["cpu_us"]
                                                 for way, w in ways.items()}}
    return result


def table(result: dict) -> str:
    raw = result["raw_round_trips_per_s"]
    lines = [f"raw rclpy round trips (Int64MultiArray, 2 processes): {raw:.0f} /s",
             f"{'mode':<5} {'T':>6} {'steps/s':>8} {'x raw':>6} {'run s':>6} {'fits':>5} "
             f"{'EM s':>5} {'lost':>5} {'wall s':>6}"]
    for mode in ("sync", "free"):
        r = result[mode]
        lines.append(f"{mode:<5} {r['t_max']:>6} {r['steps_per_s']:>8.0f} "
                     f"{r['ratio_to_raw']:>6.2f} {r['run_s']:>6.2f} {r['fits']:>5} "
                     f"{r['fit_seconds_total']:>5.2f} {r['lost_steps']:>5} {r['wall_s']:>6.1f}")
    lines.append("(steps/s from the learner's first estimate to its fit at T; wall s includes "
                 "process start-up and shutdown)")
    intake_ = result["intake"]
    lines.append(f"intake of {intake_['messages']} mentor/state messages from another process "
                 "(CPU per message, and messages/s):")
    lines += [f"  {way:<13} {intake_[way]['cpu_us']:>6.1f} us "
              f"({intake_['cpu_ratio_to_learner'][way]:.2f} x the learner's), "
              f"{intake_[way]['per_s']:>6.0f} /s" for way in INTAKE_WAYS]
    return "\n".join(lines)
