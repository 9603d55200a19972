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
- ``flood``: a publisher floods mentor/state with garbage (another layout) as fast as it can
  while em_learner learns: in free mode (mentor_sim at ``flood_rates`` Hz for ``flood_seconds``)
  the share of the real steps the learner lost; in sync mode (the three nodes, the whole
  protocol) steps lost and the run's speed against an unflooded one.
- ``soak``: ``load`` at the top rate for ``soak_seconds`` (10 minutes in full): the learner's
  resident memory at the start and after 1, 5 and 10 minutes.
- ``launcher_soak``: ``imitation-ros launch --mode free`` at the top rate, recorded, for
  ``soak_seconds``, then SIGINT: the resident memory of the launcher and of each node it
  started at the same marks, its exit status and the nodes left behind (none).

The tests (tests/reliability/test_reliability_load.py, test_reliability_streams.py) run the same
scenarios at reduced size.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from imitation_ros.ros.system import node_command

QUICK = {"rates": [1000.0], "probe_seconds": 5.0, "seconds": 10.0, "kill_steps": 4000,
         "chunk_sizes": [64 * 1024], "flood_rates": [500.0], "flood_seconds": 5.0,
         "flood_t_max": 1000, "soak_seconds": 20.0}
FULL = {"rates": [1000.0, 2000.0, 3000.0, 1_000_000.0], "probe_seconds": 10.0, "seconds": 60.0,
        "kill_steps": 20000, "chunk_sizes": [16 * 1024, 64 * 1024, 768 * 1024],
        "flood_rates": [500.0, 1000.0], "flood_seconds": 10.0, "flood_t_max": 2000,
        "soak_seconds": 600.0}
#: The soak's memory samples: seconds into the run.
SOAK_MARKS = (0, 60, 300, 600)
#: A rate mentor_sim cannot reach: it steps as fast as it can.
TOP_RATE = 1_000_000.0
#: Before the kill the recorder must have every message: a rate it keeps up with.
KILL_RATE = 2000.0
WAIT = 60.0
STOP_TIMEOUT = 30.0
#: An MCAP message record is its payload plus opcode, length, channel, sequence and two times.
MESSAGE_RECORD_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8
STREAM_TOPICS = "topics:=[mentor/state, mentor/pose]"

#: A flooding publisher, run as its own process (``python -c FLOODER TOPIC KIND SECONDS LIMIT``):
#: messages of KIND ("bad_layout": the label of another layout; "step_jump": the contract's
#: layout, steps far ahead) on mentor/state or observer/experience (TOPIC "mentor" or
#: "observer") as fast as it can, once a subscriber matches, for SECONDS or LIMIT messages,
#: whichever ends first; every second it prints how many it has sent and at what rate.
FLOODER = """
import sys, time, rclpy
from imitation_ros.ros import contract
who, kind, seconds, limit = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
topic = {"mentor": contract.MENTOR_STATE, "observer": contract.OBSERVER_EXPERIENCE}[who]
rclpy.init()
node = rclpy.create_node("flooder")
publisher = node.create_publisher(topic.msg_type, topic.name, topic.qos)
msg = (contract.encode_mentor_state(10 ** 15, False, 0) if who == "mentor" else
       contract.encode_experience(10 ** 15, False, 0, 0))
if kind == "bad_layout":
    msg.layout.dim[0].label = "flood"
deadline = time.monotonic() + 30.0
while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.01)
sent, started, report = 0, time.monotonic(), 1.0
while sent < limit and (elapsed := time.monotonic() - started) < seconds:
    for _ in range(100):
        publisher.publish(msg)
    sent += 100
    if elapsed >= report:
        print(f"{sent} {sent / elapsed:.0f}", flush=True)
        report += 1.0
node.destroy_node()
rclpy.shutdown()
"""
#: The most messages one flood sends.
FLOOD_LIMIT = 5_000_000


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
    """A node here on the learner's diagnostics and (``stream``) mentor/state, on a context of
    its own."""

    def __init__(self, stream: bool = True):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from imitation_ros.ros import contract
        from imitation_ros.ros.monitor import RunMonitor

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.monitor = RunMonitor(name="reliability_watcher", context=self.context)
        self.last_step, self.count = -1, 0
        if stream:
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


def flooder(seconds: float) -> list[str]:
    """The command of a flooder of garbage on mentor/state for ``seconds`` (see FLOODER)."""
    return [sys.executable, "-c", FLOODER, "mentor", "bad_layout", str(seconds),
            str(FLOOD_LIMIT)]


def flooded_free(rate: float, seconds: float, directory: Path) -> dict:
    """mentor_sim free at ``rate`` Hz for ``seconds`` and em_learner (refitting every 100 steps),
    mentor/state flooded with garbage all along: the steps the learner lost (its own count, gaps
    in the step counter with no transition across them) as a share of those it reached. (No
    watcher on mentor/state: this process would compete for the CPU taking the flood too.)"""
    steps = int(rate * seconds)
    procs, watcher = Processes(directory), Watcher(stream=False)
    try:
        procs.start("em_learner", node_command("em_learner", "-p", "mode:=free", "-p",
                                               "refit_every:=100"))
        procs.start("flooder", flooder(seconds + WAIT))
        if not watcher.spin_until(lambda: watcher.monitor.fits, WAIT, procs.alive):
            raise RuntimeError("em_learner did not start")
        procs.start("mentor_sim", node_command(
            "mentor_sim", "-p", "mode:=free", "-p", f"rate:={rate}", "-p", f"t_max:={steps}"))
        # (its last phase may end in lost steps: no fit at T = steps then)
        if not watcher.spin_until(lambda: watcher.monitor.last_T > steps - 100, seconds + WAIT,
                                  procs.alive):
            raise RuntimeError("em_learner did not reach the last phase")
        flood_log = procs.log("flooder")
        for name in ("flooder", "mentor_sim", "em_learner"):
            procs.stop(name, signal.SIGKILL if name == "flooder" else signal.SIGINT)
    finally:
        procs.close()
        watcher.close()
    last, flood = watcher.monitor.fits[-1], flood_log.split()[-2:] or ["0", "0"]
    return {"rate": rate, "seconds": seconds, "steps": last["T"],
            "lost_steps": last["mentor_lost_steps"], "gaps": last["mentor_gaps"],
            "lost_share": last["mentor_lost_steps"] / last["T"],
            "rejected": last.get("rejected_mentor_bad_layout", 0),
            "flood_messages": int(flood[0]), "flood_per_s": float(flood[1])}


def flooded_sync(t_max: int, directory: Path, flood: bool) -> dict:
    """The three nodes through the whole protocol in sync mode to ``t_max``, mentor/state
    flooded with garbage from before the start to the end if ``flood``: the seconds from the
    first estimate to the last fit, and the steps lost."""
    import yaml

    from imitation_ros.config import ProtocolConfig, RunConfig
    from imitation_ros.ros.launcher import node_parameters

    run_config = RunConfig(ProtocolConfig(t_max=t_max))
    params = directory / "sync_params.yaml"
    params.write_text(yaml.safe_dump(node_parameters(run_config, bag=None)))
    # flooded, a phase can wait a retransmission period (3 s) or a resend (5 s)
    timeout = WAIT + 10.0 * t_max / run_config.protocol.step
    procs, watcher = Processes(directory), Watcher(stream=False)
    try:
        procs.start("em_learner", node_command("em_learner", "--params-file", str(params),
                                               "-p", "min_subscribers:=1"))
        if flood:
            procs.start("flooder", flooder(WAIT + timeout))
        if not watcher.spin_until(lambda: watcher.monitor.fits, WAIT, procs.alive):
            raise RuntimeError("em_learner did not start")
        started = time.monotonic()
        for name in ("mentor_sim", "observer_agent"):
            procs.start(name, node_command(name, "--params-file", str(params)))
        if not watcher.spin_until(lambda: watcher.monitor.last_T >= t_max, timeout,
                                  procs.alive):
            raise RuntimeError("the sync run did not finish")
        seconds = time.monotonic() - started
        for name in ("flooder", "mentor_sim", "observer_agent", "em_learner"):
            if name in procs.procs:
                procs.stop(name, signal.SIGKILL if name == "flooder" else signal.SIGINT)
    finally:
        procs.close()
        watcher.close()
    last = watcher.monitor.fits[-1]
    return {"t_max": t_max, "flooded": flood, "seconds": seconds,
            "lost_steps": last["mentor_lost_steps"] + last["observer_lost_steps"],
            "rejected": last["rejected"]}


def soak(seconds: float, directory: Path) -> dict:
    """``load`` at the top rate for ``seconds``: the learner's resident memory at SOAK_MARKS."""
    result = load(TOP_RATE, seconds, directory)
    rss = result["learner"]["rss_kib"]
    return {"seconds": seconds, "steps_per_s": result["steps_per_s"],
            "published_steps": result["published_steps"],
            "rss_kib_at": {mark: rss[min(mark, len(rss) - 1)] for mark in SOAK_MARKS
                           if mark <= seconds},
            "rss_max_kib": max(rss), "n_distinct": result["learner"]["n_distinct"][-1],
            "lost_steps": result["learner"]["lost_steps"], "exit_codes": result["exit_codes"]}


def started_nodes(pid: int) -> dict[str, int]:
    """The nodes a launcher runs (its children ``python -m imitation_ros.ros.nodes.NAME``)."""
    nodes = {}
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        argv = Path(f"/proc/{child}/cmdline").read_bytes().decode().split("\0")
        modules = [a for a in argv if a.startswith("imitation_ros.ros.nodes.")]
        if modules:
            nodes[modules[0].rsplit(".", 1)[1]] = int(child)
    return nodes


def launcher_soak(seconds: float, directory: Path) -> dict:
    """The launcher in free mode at the top rate for ``seconds``: its resident memory and each
    node's at SOAK_MARKS, then SIGINT (exit 130, every node stopped, none left behind)."""
    command = [sys.executable, "-m", "imitation_ros.cli.main", "launch", "--mode", "free",
               "--rate", str(TOP_RATE), "--t-max", "0", "--step", "5000",
               "--bag", str(directory / "launcher_soak"), "--timeout", str(seconds + 600)]
    with open(directory / "launcher_soak.log", "w") as log:
        launcher = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=os.environ.copy())
    try:
        nodes: dict[str, int] = {}
        deadline = time.monotonic() + WAIT
        while len(nodes) < 4 and time.monotonic() < deadline and launcher.poll() is None:
            nodes = started_nodes(launcher.pid)
            time.sleep(0.5)
        if len(nodes) < 4:
            raise RuntimeError(f"the launcher started {sorted(nodes)} only")
        started, samples = time.monotonic(), {}
        for mark in sorted({m for m in SOAK_MARKS if m < seconds} | {seconds}):
            time.sleep(max(0.0, started + mark - time.monotonic()))
            if launcher.poll() is not None:
                raise RuntimeError(f"the launcher ended early ({launcher.returncode})")
            samples[mark] = {"launcher": rss_kib(launcher.pid)} | {
                name: rss_kib(pid) for name, pid in nodes.items()}
        launcher.send_signal(signal.SIGINT)
        code = launcher.wait(STOP_TIMEOUT * 2)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait(STOP_TIMEOUT)
    left = [pid for pid in nodes.values() if Path(f"/proc/{pid}").exists()]
    summary = (directory / "launcher_soak.log").read_text().strip().splitlines()
    return {"seconds": seconds, "rss_kib_at": samples, "exit_code": code,
            "nodes_left": len(left), "summary": summary[-12:]}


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
        result["flood_free"] = [flooded_free(rate, sizes["flood_seconds"], directory)
                                for rate in sizes["flood_rates"]]
        result["flood_sync"] = [flooded_sync(sizes["flood_t_max"], directory, flood)
                                for flood in (False, True)]
        result["soak"] = soak(sizes["soak_seconds"], directory)
        result["launcher_soak"] = launcher_soak(sizes["soak_seconds"], directory)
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
    lines.append("mentor/state flooded with garbage, free mode (steps the learner lost):")
    lines += [f"  mentor_sim {f['rate']:.0f} Hz, {f['flood_per_s']:.0f} garbage/s for "
              f"{f['seconds']:.0f} s: {f['lost_steps']} of {f['steps']} steps lost "
              f"({100 * f['lost_share']:.2f} %) in {f['gaps']} gaps, {f['rejected']} rejected"
              for f in result["flood_free"]]
    clean, flooded = result["flood_sync"]
    lines.append(f"  sync, T = {clean['t_max']}: {flooded['lost_steps']} steps lost, "
                 f"{flooded['seconds']:.1f} s flooded against {clean['seconds']:.1f} s "
                 f"(x {flooded['seconds'] / clean['seconds']:.1f})")
    soak_ = result["soak"]
    marks = ", ".join(f"{mark // 60} min {kib / 1024:.1f}" for mark, kib in
                      soak_["rss_kib_at"].items())
    lines.append(f"soak at the top rate for {soak_['seconds'] / 60:.0f} min "
                 f"({soak_['steps_per_s']:.0f} steps/s): em_learner RSS (MiB) {marks}; "
                 f"max {soak_['rss_max_kib'] / 1024:.1f}, {soak_['n_distinct']} distinct "
                 f"transitions, {soak_['lost_steps']} steps lost")
    launcher = result["launcher_soak"]
    lines.append(f"launcher free at the top rate for {launcher['seconds'] / 60:.0f} min, "
                 f"recorded, then SIGINT: exit {launcher['exit_code']}, "
                 f"{launcher['nodes_left']} nodes left; RSS (MiB) at each mark:")
    for mark, rss in launcher["rss_kib_at"].items():
        lines.append(f"  {mark // 60:>2} min {mark % 60:>2} s: " + ", ".join(
            f"{name} {kib / 1024:.1f}" for name, kib in sorted(rss.items())))
    return "\n".join(lines)
