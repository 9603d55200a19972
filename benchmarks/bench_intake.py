"""The learner's intake: does em_learner keep up with mentor_sim at its top rate?

- ``callback``: the learner's callback path without DDS, on ``profile_steps`` recorded mentor
  messages (FlagWorld): microseconds per message to read one (``RawStream.read``: the layout
  check and decode), to admit and count it (``LearnerSession.mentor``) and to ask whether a fit
  is due; and one fit, which the worker thread runs while the executor takes messages.
- ``live``: mentor_sim free at its top rate (a rate it cannot reach: it steps as fast as it
  can) for about ``seconds``, with ``t_max`` the steps it makes in that time rounded to a
  multiple of ``refit_every`` (measured by a short probe first), so the learner's last fit is
  at its last step. Beside em_learner (free mode), a raw rclpy subscriber in its own process
  takes the same stream with the learner's QoS and does nothing but note the step: the
  baseline. Each one's sustained intake rate is the steps between its first and last multiple
  of ``refit_every`` over the time between them, and its CPU seconds per message (user +
  system, from /proc) says how much of a core it needs; the learner's lost steps and gaps are
  its own count at its last fit, when it has taken the last step; its resident memory is sampled
  every second.

The test (tests/reliability/test_reliability_load.py) runs ``live`` at reduced size, at a fixed
rate below the top.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from benchmarks.bench_reliability import TOP_RATE, WAIT, Processes, Watcher, rss_kib
from imitation_ros.ros.system import node_command

QUICK = {"seconds": 10.0, "probe_seconds": 3.0, "refit_every": 1000, "profile_steps": 5000}
FULL = {"seconds": 60.0, "probe_seconds": 5.0, "refit_every": 5000, "profile_steps": 50000}

#: The baseline (``python -c RAW_COUNTER EVERY LAST``): a raw subscription to mentor/state with
#: em_learner's QoS that reads each message's step (the first of its three int64 values, the last
#: 24 bytes) and notes the time and its CPU seconds at every multiple of EVERY; once it has taken
#: step LAST (or after a stop signal) it prints JSON: messages taken, the marks, the CPU seconds
#: between the first and last mark and the steps between them.
RAW_COUNTER = """
import json, os, signal, struct, sys, time, rclpy
from rclpy.experimental import EventsExecutor
from imitation_ros.ros import contract
from imitation_ros.ros.nodes.em_learner import stream_qos
every, last = int(sys.argv[1]), int(sys.argv[2])
stop = []
signal.signal(signal.SIGINT, lambda *_: stop.append(1))
rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
node = rclpy.create_node("raw_counter")
taken, marks, top, cpu = [0], [], [-1], []
def on_raw(raw):
    taken[0] += 1
    step = struct.unpack_from("<q", raw, len(raw) - 24)[0]
    top[0] = max(top[0], step)
    if step % every == 0:
        marks.append((step, time.monotonic()))
        cpu.append(sum(os.times()[:2]))
node.create_subscription(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name, on_raw,
                         stream_qos(contract.MENTOR_STATE), raw=True)
executor = EventsExecutor()
executor.add_node(node)
while not stop and top[0] < last:
    executor.spin_once(timeout_sec=0.1)
print(json.dumps({"taken": taken[0], "marks": marks, "cpu_seconds": cpu[-1] - cpu[0],
                  "cpu_steps": marks[-1][0] - marks[0][0]}), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a running process."""
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sustained_rate(marks: list[tuple[int, float]]) -> float:
    """Steps per second between the first and the last (step, time) mark."""
    if len(marks) < 2 or marks[-1][1] <= marks[0][1]:
        return 0.0
    return (marks[-1][0] - marks[0][0]) / (marks[-1][1] - marks[0][1])


def callback_profile(n_steps: int) -> dict:
    """Microseconds per message of each part of em_learner's callback path, and one fit."""
    from rclpy.serialization import serialize_message

    from imitation_ros.config import EMSettings
    from imitation_ros.learning.session import LearnerSession
    from imitation_ros.ros import contract
    from imitation_ros.ros.nodes.em_learner import TEMPLATE_VALUES, RawStream
    from tests.support.reliability_support import MDP, mentor_states

    raws = [serialize_message(contract.encode_mentor_state(t, t == 0, s))
            for t, s in enumerate(mentor_states(n_steps, seed=3))]
    stream = RawStream(contract.MENTOR_STATE,
                       contract.encode_mentor_state(*TEMPLATE_VALUES[:3]),
                       contract.decode_mentor_state)
    session = LearnerSession(MDP.n_states, MDP.n_actions, MDP.factoring(), 3, 0, 10 ** 9,
                             "free", asdict(EMSettings()))

    def per_message(work) -> float:
        started = time.perf_counter()
        for item in work:
            pass
        return (time.perf_counter() - started) / len(raws) * 1e6

    decoded = []
    read_us = per_message(decoded.append(stream.read(raw)) for raw in raws)
    admit_us = per_message(session.mentor(msg) for msg in decoded)
    due_us = per_message(session.fit_due() for _ in decoded)
    started = time.perf_counter()
    session.fit()
    return {"steps": n_steps, "read_us": read_us, "admit_count_us": admit_us,
            "fit_due_us": due_us, "fit_ms": (time.perf_counter() - started) * 1e3,
            "n_distinct": session.learner.stats.n_distinct}


def top_rate(seconds: float, directory: Path) -> float:
    """mentor_sim's steps per second at its top rate, taken by a watcher here."""
    procs, watcher = Processes(directory), Watcher()
    try:
        procs.start("probe", node_command(
            "mentor_sim", "-p", "mode:=free", "-p", f"rate:={TOP_RATE}", "-p", "t_max:=0",
            "-p", "wait_for_learner:=false", "-p", "min_subscribers:=1"))
        if not watcher.spin_until(lambda: watcher.count > 0, WAIT, procs.alive):
            raise RuntimeError("mentor_sim did not start")
        first, started = watcher.last_step, time.monotonic()
        watcher.spin_until(lambda: False, seconds, procs.alive)
        rate = (watcher.last_step - first) / (time.monotonic() - started)
        procs.stop("probe")
    finally:
        procs.close()
        watcher.close()
    return rate


def live(rate: float, steps: int, refit_every: int, directory: Path) -> dict:
    """mentor_sim free at ``rate`` Hz for ``steps`` steps (a multiple of ``refit_every``), taken
    by em_learner and by the raw baseline; what each took, how fast, at what CPU cost."""
    if steps % refit_every:
        raise ValueError("steps must be a multiple of refit_every")
    procs, watcher = Processes(directory), Watcher(stream=False)
    marks: list[tuple[int, float]] = []
    try:
        learner = procs.start("em_learner", node_command(
            "em_learner", "-p", "mode:=free", "-p", f"refit_every:={refit_every}"))
        raw = procs.start("raw_counter", [sys.executable, "-c", RAW_COUNTER, str(refit_every),
                                          str(steps)])
        if not watcher.spin_until(lambda: watcher.monitor.fits, WAIT, procs.alive):
            raise RuntimeError("em_learner did not start")
        cpu_before = cpu_seconds(learner.pid)
        procs.start("mentor_sim", node_command(
            "mentor_sim", "-p", "mode:=free", "-p", f"rate:={float(rate)}", "-p",
            f"t_max:={steps}", "-p", "min_subscribers:=2"))     # the learner, the baseline
        samples, seen, next_sample = [], 0, 0.0
        deadline = time.monotonic() + WAIT + 10 * steps / min(rate, 1e4)
        while watcher.monitor.last_T < steps:
            now = time.monotonic()
            if now > deadline or not procs.alive():
                raise RuntimeError(f"the learner's fit at T = {steps} did not come: "
                                   f"{watcher.monitor.last_T}")
            if now >= next_sample:
                samples.append(rss_kib(learner.pid))
                next_sample = now + 1.0
            watcher.spin_until(lambda: False, 0.05, procs.alive)
            marks += [(fit["T"], time.monotonic()) for fit in watcher.monitor.fits[seen:]
                      if fit["T"] > 0]
            seen = len(watcher.monitor.fits)
        learner_cpu = cpu_seconds(learner.pid) - cpu_before
        samples.append(rss_kib(learner.pid))
        last = watcher.monitor.fits[-1]
        if raw.wait(WAIT) != 0:
            raise RuntimeError(f"the raw baseline failed: {procs.log('raw_counter')}")
        baseline = json.loads(procs.log("raw_counter").strip().splitlines()[-1])
        for name in ("mentor_sim", "em_learner"):
            procs.stop(name)
    finally:
        procs.close()
        watcher.close()
    warm = samples[len(samples) // 5:] or samples
    return {
        "rate": rate, "steps": steps, "refit_every": refit_every,
        "learner": {"n_mentor": last["n_mentor"], "lost_steps": last["mentor_lost_steps"],
                    "gaps": last["mentor_gaps"], "fits": last["fit"],
                    "rate": sustained_rate(marks), "cpu_us_per_message": 1e6 * learner_cpu / steps,
                    "rss_kib": samples, "rss_warm_growth_kib": max(warm) - min(warm)},
        "raw": {"taken": baseline["taken"], "lost_steps": steps + 1 - baseline["taken"],
                "rate": sustained_rate([tuple(m) for m in baseline["marks"]]),
                "cpu_us_per_message": 1e6 * baseline["cpu_seconds"] /
                max(baseline["cpu_steps"], 1)},
    }


def run(quick: bool) -> dict:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sizes = QUICK if quick else FULL
    refit = sizes["refit_every"]
    result = {"callback": callback_profile(sizes["profile_steps"])}
    with tempfile.TemporaryDirectory(prefix="bench-intake-") as tmp:
        directory = Path(tmp)
        rate = top_rate(sizes["probe_seconds"], directory)
        steps = max(2, round(rate * sizes["seconds"] / refit)) * refit
        result["top_rate"] = rate
        result["live"] = live(TOP_RATE, steps, refit, directory)
    learner, raw = result["live"]["learner"], result["live"]["raw"]
    result["rate_ratio"] = learner["rate"] / raw["rate"] if raw["rate"] else 0.0
    result["cpu_ratio"] = learner["cpu_us_per_message"] / raw["cpu_us_per_message"] \
        if raw["cpu_us_per_message"] else 0.0
    return result


def table(result: dict) -> str:
    cb, run_ = result["callback"], result["live"]
    learner, raw = run_["learner"], run_["raw"]
    return "\n".join([
        f"callback path without DDS ({cb['steps']} mentor messages, FlagWorld): read "
        f"{cb['read_us']:.1f} us, admit and count {cb['admit_count_us']:.1f} us, fit due? "
        f"{cb['fit_due_us']:.2f} us a message; one fit {cb['fit_ms']:.1f} ms (in the worker)",
        f"mentor_sim's top rate {result['top_rate']:.0f} steps/s; held for {run_['steps']} steps "
        f"(refit every {run_['refit_every']}):",
        f"  em_learner   {learner['rate']:7.0f} steps/s sustained, "
        f"{learner['cpu_us_per_message']:5.1f} us CPU a message, lost {learner['lost_steps']} "
        f"in {learner['gaps']} gaps, took {learner['n_mentor']} transitions, {learner['fits']} "
        f"fits; RSS {min(learner['rss_kib']) / 1024:.1f}-{max(learner['rss_kib']) / 1024:.1f} "
        f"MiB (+{learner['rss_warm_growth_kib']} KiB after warm-up)",
        f"  raw rclpy    {raw['rate']:7.0f} steps/s sustained, {raw['cpu_us_per_message']:5.1f} us "
        f"CPU a message, lost {raw['lost_steps']}",
        f"  learner / raw: rate x {result['rate_ratio']:.2f}, CPU a message "
        f"x {result['cpu_ratio']:.2f}",
    ])
