"""The ROS system's speed against raw rclpy on this machine, in one run.

- ``raw``: round trips per second of std_msgs/Int64MultiArray ping-ponged between this process
  and another (reliable, the streams' QoS, rclpy's events executor as in the nodes).
- ``sync`` / ``free``: the closed loop, mentor_sim + observer_agent + em_learner as separate
  processes (no recorder), steps per second from the learner's first estimate to its fit at
  t_max, and that rate over the raw round-trip rate. Sync: the whole protocol (refit every 200
  steps, evaluation against the truth included); free: the simulators asked for FREE_RATE Hz
  (above it the learner, busy fitting, starts losing steps: they are counted as lost).
- the wall time of the sync run of the whole protocol (T = 5000), start-up and shutdown included.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

QUICK = {"round_trips": 2000, "sync_t_max": 2000, "free_t_max": 2000}
FULL = {"round_trips": 10000, "sync_t_max": 5000, "free_t_max": 5000}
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
    return "\n".join(lines)
