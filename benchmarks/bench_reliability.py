"""Reliability under load and under SIGKILL, over real DDS on this machine.

- ``probes``: mentor_sim free at each of ``rates`` Hz (the last far above what it reaches: its
  top rate) for a few seconds, recorded by the recorder and learned from by em_learner
  (reliable QoS); the highest rate with no step missing from the bag is the one sustained.
- ``load``: that rate for ``seconds``. Every step a watcher here saw must be in the bag (counted
  by step counter); the learner's resident memory is sampled every second, with its count of
  distinct transitions.
- ``kill``: mentor_sim publishes ``steps`` steps, the recorder has them all, then it is killed
  with SIGKILL; ``imitation-ros bag repair`` rebuilds the bag; how many messages (and bytes of
  MCAP records) were lost, for each recorder ``chunk_size``.

The tests (tests/test_reliability_load.py) run the same scenarios at reduced size.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from imitation_ros.ros.system import node_command

QUICK = {"rates": [1000.0], "probe_seconds": 5.0, "seconds": 10.0, "kill_steps": 4000,
         "chunk_sizes": [64 * 1024]}
FULL = {"rates": [1000.0, 2000.0, 3000.0, 1_000_000.0], "probe_seconds": 10.0, "seconds": 60.0,
        "kill_steps": 20000, "chunk_sizes": [16 * 1024, 64 * 1024, 768 * 1024]}
#: A rate mentor_sim cannot reach: it steps as fast as it can.
TOP_RATE = 1_000_000.0
#: Before the kill the recorder must have every message: a rate it keeps up with.
KILL_RATE = 2000.0
WAIT = 60.0
STOP_TIMEOUT = 30.0
#: An MCAP message record is its payload plus opcode, length, channel, sequence and two times.
MESSAGE_RECORD_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8
STREAM_TOPICS = "topics:=[mentor/state, mentor/pose]"


class Processes:
    """Node processes with logs in ``directory``; :meth:`close` kills whatever still runs."""

    def __init__(self, directory: Path):
        self.directory, self.procs = directory, {}

    def start(self, name: str, command: list[str]) -> subprocess.Popen:
        with open(self.directory / f"{name}.log", "w") as log:
            proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=os.environ.copy())
        self.procs[name] = proc
        return proc

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs.values())

    def stop(self, name: str, sig=signal.SIGINT) -> int:
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            return proc.wait(STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(STOP_TIMEOUT)
            raise RuntimeError(f"{name} did not stop within {STOP_TIMEOUT} s") from None

    def log(self, name: str) -> str:
        return (self.directory / f"{name}.log").read_text()

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(STOP_TIMEOUT)


class Watcher:
    """A node here on mentor/state (and the learner's diagnostics), on a context of its own."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from imitation_ros.ros import contract
        from imitation_ros.ros.monitor import RunMonitor

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.monitor = RunMonitor(name="reliability_watcher", context=self.context)
        self.last_step, self.count = -1, 0
        self.monitor.create_subscription(contract.MENTOR_STATE.msg_type,
                                         contract.MENTOR_STATE.name, self._on_state,
                                         contract.MENTOR_STATE.qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.monitor)

    def _on_state(self, msg) -> None:
        self.last_step = max(self.last_step, int(msg.data[0]))
        self.count += 1

    def spin_until(self, done, timeout: float, alive=lambda: True) -> bool:
        from imitation_ros.ros.monitor import spin_until
        return spin_until(self.executor, done, timeout, alive)

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.monitor.destroy_node()
        rclpy.shutdown(context=self.context)


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise ValueError(f"no VmRSS for process {pid}")


def recorded_steps(bag: Path) -> tuple[list[int], list[int], dict[str, int]]:
    """mentor/state step counters and log times in the bag (read with rosbags), and the
    message count of every topic."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    steps, times = [], []
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        state = [c for c in reader.connections if c.topic == "/mentor/state"]
        for connection, log_time, raw in reader.messages(connections=state):
            steps.append(int(typestore.deserialize_cdr(raw, connection.msgtype).data[0]))
            times.append(log_time)
    return steps, times, counts


def load(rate: float, seconds: float, directory: Path, refit_every: int = 5000) -> dict:
    """mentor_sim free at ``rate`` Hz for ``seconds`` with the recorder and em_learner."""
    bag = directory / f"load_{rate:.0f}_{seconds:.0f}"
    procs, watcher = Processes(directory), Watcher()
    try:
        procs.start("recorder", node_command("recorder", "-p", f"bag:={bag}", "-p",
                                             STREAM_TOPICS))
        learner = procs.start("em_learner", node_command(
            "em_learner", "-p", "mode:=free", "-p", f"refit_every:={refit_every}"))
        procs.start("mentor_sim", node_command(
            "mentor_sim", "-p", "mode:=free", "-p", f"rate:={float(rate)}", "-p", "t_max:=0",
            "-p", "min_subscribers:=3"))                   # recorder, learner, watcher
        if not watcher.spin_until(lambda: watcher.count > 0, WAIT, procs.alive):
            raise RuntimeError("mentor_sim did not start")
        started, samples, next_sample = time.monotonic(), [], 0.0
        while (elapsed := time.monotonic() - started) < seconds:
            if elapsed >= next_sample:
                fits = watcher.monitor.fits
                samples.append({"t": round(elapsed, 2), "rss_kib": rss_kib(learner.pid),
                                "n_distinct": fits[-1]["n_distinct"] if fits else 0,
                                "mentor_step": watcher.last_step})
                next_sample += 1.0
            watcher.spin_until(lambda: False, 0.05, procs.alive)
            if not procs.alive():
                raise RuntimeError("a node died under load")
        codes = {"mentor_sim": procs.stop("mentor_sim")}
        watcher.spin_until(lambda: False, 1.0)        # the last steps reach everyone
        codes["em_learner"] = procs.stop("em_learner")
        codes["recorder"] = procs.stop("recorder")
        last_fit = watcher.monitor.fits[-1] if watcher.monitor.fits else {}
        seen = watcher.last_step
    finally:
        procs.close()
        watcher.close()
    steps, times, counts = recorded_steps(bag)
    published = max(seen, max(steps, default=-1)) + 1
    span = (times[-1] - times[0]) / 1e9 if len(times) > 1 else 0.0
    warm = [s for s in samples if s["t"] >= seconds / 5]     # after start-up and the first fits
    return {
        "rate": rate, "seconds": seconds, "published_steps": published,
        "recorded_steps": len(steps),
        "missing_steps": len(set(range(published)) - set(steps)),
        "duplicate_steps": len(steps) - len(set(steps)),
        "steps_per_s": (len(steps) - 1) / span if span else 0.0,
        "messages_per_s": (sum(counts.values()) - 1) / span if span else 0.0,
        "exit_codes": codes,
        "learner": {
            "rss_kib": [s["rss_kib"] for s in samples],
            "rss_warm_min_kib": min(s["rss_kib"] for s in warm),
            "rss_warm_max_kib": max(s["rss_kib"] for s in warm),
            "rss_last_kib": samples[-1]["rss_kib"],
            "n_distinct": [s["n_distinct"] for s in samples],
            "fits": last_fit.get("fit", 0), "n_mentor": last_fit.get("n_mentor", 0),
            "gaps": last_fit.get("mentor_gaps", 0),
            "lost_steps": last_fit.get("mentor_lost_steps", 0),
        },
    }


def killed_recorder(steps: int, chunk_size: int, directory: Path) -> dict:
    """The recorder killed (SIGKILL) after it received ``steps`` + 1 mentor steps; repaired."""
    from imitation_ros.bags.repair import repair

    bag, repaired = directory / f"killed_{chunk_size}", directory / f"repaired_{chunk_size}"
    procs, watcher = Processes(directory), Watcher()
    try:
        procs.start("recorder", node_command("recorder", "-p", f"bag:={bag}", "-p",
                                             STREAM_TOPICS, "-p", f"chunk_size:={chunk_size}"))
        procs.start("mentor_sim", node_command(
            "mentor_sim", "-p", "mode:=free", "-p", f"rate:={KILL_RATE}", "-p",
            f"t_max:={steps}", "-p", "wait_for_learner:=false", "-p", "min_subscribers:=2"))
        if not watcher.spin_until(lambda: watcher.last_step >= steps, WAIT, procs.alive):
            raise RuntimeError("mentor_sim did not publish every step")
        watcher.spin_until(lambda: False, 2.0)        # the recorder takes the last ones too
        killed = procs.stop("recorder", signal.SIGKILL)
        procs.stop("mentor_sim")
    finally:
        procs.close()
        watcher.close()
    repair(bag, repaired)
    kept, _, counts = recorded_steps(repaired)
    from rclpy.serialization import serialize_message

    from imitation_ros.ros import contract
    record = {"/mentor/state": len(serialize_message(contract.encode_mentor_state(
        steps, False, 0))) + MESSAGE_RECORD_OVERHEAD,
              "/mentor/pose": len(serialize_message(contract.encode_pose(
                  (0, 0), 1))) + MESSAGE_RECORD_OVERHEAD}
    published = steps + 1
    lost = {topic: published - counts.get(topic, 0) for topic in record}
    return {
        "chunk_size": chunk_size, "recorder_exit": killed, "published_per_topic": published,
        "kept": {topic: counts.get(topic, 0) for topic in record}, "lost": lost,
        "lost_messages": sum(lost.values()),
        # mentor/pose is best effort: some of it never reaches the recorder; mentor/state is
        # reliable, so what it lost was in the open chunk
        "lost_state_record_bytes": lost["/mentor/state"] * record["/mentor/state"],
        "max_record_bytes": max(record.values()),
        "kept_is_prefix": kept == list(range(len(kept))),
    }


def run(quick: bool) -> dict:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sizes = QUICK if quick else FULL
    with tempfile.TemporaryDirectory(prefix="bench-reliability-") as tmp:
        directory = Path(tmp)
        probes = [load(rate, sizes["probe_seconds"], directory) for rate in sizes["rates"]]
        sustained = [p for p in probes if p["missing_steps"] == 0] or probes[:1]
        rate = max(sustained, key=lambda p: p["steps_per_s"])["rate"]
        result = {"probes": [{k: p[k] for k in ("rate", "steps_per_s", "missing_steps")} |
                             {"learner_lost_steps": p["learner"]["lost_steps"]} for p in probes],
                  "load": load(rate, sizes["seconds"], directory)}
        result["kill"] = [killed_recorder(sizes["kill_steps"], size, directory)
                          for size in sizes["chunk_sizes"]]
    return result


def table(result: dict) -> str:
    load_, learner = result["load"], result["load"]["learner"]
    lines = ["mentor_sim free, recorded and learned from (rate asked -> steps/s reached, steps "
             "missing from the bag, steps the learner lost):"]
    lines += [f"  {p['rate']:>9.0f} Hz -> {p['steps_per_s']:6.0f}/s, {p['missing_steps']:>5} "
              f"missing, learner lost {p['learner_lost_steps']}" for p in result["probes"]]
    lines += [
        f"held for {load_['seconds']:.0f} s at {load_['rate']:.0f} Hz:",
        f"  {load_['steps_per_s']:.0f} steps/s ({load_['messages_per_s']:.0f} messages/s "
        f"recorded), {load_['published_steps']} steps published, "
        f"{load_['missing_steps']} missing from the bag",
        f"  em_learner RSS {learner['rss_warm_min_kib'] / 1024:.1f}-"
        f"{learner['rss_warm_max_kib'] / 1024:.1f} MiB after warm-up, distinct transitions "
        f"{learner['n_distinct'][-1]}, {learner['fits']} fits, {learner['gaps']} gaps "
        f"({learner['lost_steps']} steps) at the learner",
        "recorder killed with SIGKILL, then `bag repair`:",
    ]
    for kill in result["kill"]:
        lost = kill["lost"]
        lines.append(f"  chunk_size {kill['chunk_size'] // 1024:>4} KiB: lost "
                     f"{lost['/mentor/state']} mentor/state ("
                     f"{kill['lost_state_record_bytes'] / 1024:.0f} KiB of records) and "
                     f"{lost['/mentor/pose']} mentor/pose of {kill['published_per_topic']} "
                     f"each; the rest a complete prefix: {kill['kept_is_prefix']}")
    return "\n".join(lines)
