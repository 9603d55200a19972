"""`imitation-ros launch`: the ROS 2 system of one run, each node its own process.

Starts the recorder, em_learner, mentor_sim and observer_agent with one parameter file, shows the
learner's progress (a monitor node in this process reads learner/diagnostics), stops the nodes
with SIGINT in order (simulators, learner, recorder: the bag gets the learner's final estimate),
checks their exit codes, and leaves in the bag directory, beside metadata.yaml and the .mcap:
run.json (the run's settings), params.yaml (the nodes' parameters) and learning_curve.png.

Signals: SIGINT, SIGTERM and SIGHUP end the run early. The launcher then stops every node still
running in the same order (a terminal's Ctrl-C reaches the whole process group, so the nodes may
be stopping already: a node that exits 0 stopped cleanly), waits for each (SIGKILL after
STOP_TIMEOUT; further signals meanwhile are ignored, the stop being bounded), keeps what the run
made (the closed bag with run.json, params.yaml and the curve so far), prints the summary so far
and exits 128 + the signal's number (130, 143, 129): a run that stopped short of t_max is never
reported as a success. Any other way out of the run also stops the nodes in order.

Nothing read from the topics is trusted (anyone on the domain may publish there): the monitor
leaves out, and the summary counts, statuses that are not the learner's, lack a number the
summary reads, have T beyond t_max or do not follow the last one kept, and estimates that break
the topic contract. (A status forged with every value plausible cannot be told apart: DDS names
no publisher without SROS 2.)

DDS stays on this machine unless ROS_AUTOMATIC_DISCOVERY_RANGE is set otherwise; ROS_DOMAIN_ID
is passed on. rclpy is imported only when the command runs.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import yaml
from tqdm import tqdm

from imitation_ros import settings
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.domain.gridmap import load_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.errors import UserError
from imitation_ros.learning.evaluation import METRIC_FIELDS
from imitation_ros.ros import system

STOP_TIMEOUT = 20.0
CURVE_FILE = "learning_curve.png"
#: The run's settings, beside the bag.
RUN_FILE = "run.json"
#: The signals that end a run early.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: The name of the learner's statuses (its node's full name: a run has no namespace).
LEARNER = "/em_learner"
#: The values of a status the learning curve and the summary read, besides fit and T.
STATUS_NUMBERS = (*METRIC_FIELDS, "value_start_mentor", "rejected", "mentor_lost_steps",
                  "observer_lost_steps")


@dataclass
class Outcome:
    """What a run of the nodes gave: the statuses kept, the seconds of start-up (until the first
    status), of the run and of the shutdown, what the monitor left out (in words), the signal
    that ended the run early (None if it reached t_max) and the nodes' exit codes."""

    fits: list[dict]
    timing: dict[str, float]
    ignored: str
    signal: int | None
    codes: dict[str, int]


def launch(args) -> int:
    """Run the system with the settings of ``imitation-ros launch``'s flags; the exit code is 0
    for a run that reached t_max, 128 + the signal's number for one a signal ended early."""
    config = _protocol_config(args)
    mdp = config.mdp()
    map_file = str(args.map_file.resolve()) if args.map_file else ""
    run_config = RunConfig(config, model=args.model, mode=args.mode, rate=args.rate,
                           map_file=map_file, **{name: getattr(args, name) for name in
                                                 settings.OBSERVATION_SETTINGS
                                                 if hasattr(args, name)})
    run_config.sensor()      # a noise the observation model does not take fails here
    ns = system.namespace(args.namespace)
    name = f"{args.mode}_{args.model}_seed{args.seed}_{datetime.now():%Y%m%d-%H%M%S}"
    # absolute: the recorder's working directory is not asked
    bag = None if args.no_bag else (args.bag.absolute() if args.bag else system.default_bag(name))
    if bag is not None and bag.exists():
        raise UserError(f"the bag directory {bag} exists already")
    # (t_max 0 runs until a signal: no timeout unless one is asked for)
    timeout = args.timeout or (math.inf if config.t_max == 0 else 120.0 + (
        config.t_max / args.rate * 2 if args.mode == "free" else config.t_max / 100))
    env = os.environ.copy()
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    with StopSignals() as signals, tempfile.TemporaryDirectory(prefix="imitation-launch-") as tmp:
        params = node_parameters(run_config, bag, ns)
        params_path = Path(tmp) / "params.yaml"
        params_path.write_text(yaml.safe_dump(params, sort_keys=False))
        outcome = run_nodes(run_config, mdp, params_path, bag, Path(tmp), timeout, env, signals,
                            ns)
        # (the recorder makes the bag directory: a run stopped before it started has none)
        bag = bag if bag is not None and bag.is_dir() else None
        if bag is not None:
            (bag / RUN_FILE).write_text(run_config.to_json())
            (bag / "params.yaml").write_text(yaml.safe_dump(replay_parameters(params),
                                                            sort_keys=False))
    code = 0 if outcome.signal is None else 128 + outcome.signal
    if not outcome.fits:
        print(interruption(run_config, outcome) + (f"\nbag: {bag}" if bag else ""))
        return code
    results = curve_results(run_config, mdp, outcome.fits)
    if bag is not None:
        from imitation_ros.experiments.plots import plot_fig2a
        plot_fig2a(results, bag / CURVE_FILE, title=f"ROS run {bag.name}: {args.mode} mode, "
                                                    f"{args.model}, seed {args.seed}")
    print(summary(run_config, results, outcome, bag))
    return code


class StopSignals:
    """Within the ``with`` block, :data:`STOP_SIGNALS` only set ``received`` (to the first
    one's number), for the run loop to see; the handlers before are restored after it."""

    def __enter__(self) -> "StopSignals":
        self.received: int | None = None
        self._before = {sig: signal.signal(sig, self._handle) for sig in STOP_SIGNALS}
        return self

    def _handle(self, signum, frame) -> None:
        if self.received is None:
            self.received = signum

    def __exit__(self, *exc_info) -> None:
        for sig, handler in self._before.items():
            signal.signal(sig, handler)


def _protocol_config(args) -> ProtocolConfig:
    kwargs = {"map_text": load_map(args.map_file).text} if args.map_file else {}
    return ProtocolConfig(t_max=args.t_max, step=args.refit_every, seed=args.seed,
                          slip=args.slip, **kwargs).with_settings(
        {"observer_policy": args.observer_policy})


def node_parameters(run_config: RunConfig, bag: Path | None, ns: str = "") -> dict:
    """The parameter file of the run: shared settings for all nodes, then per-node ones
    (:func:`imitation_ros.ros.system.node_parameters`; this process runs a monitor)."""
    recording = bag is not None
    blocks = {"/**": {"ros__parameters": run_config.parameters()}}
    for node in system.NODES:
        if node == "recorder" and not recording:
            continue
        params = system.node_parameters(node, recorder=recording, monitor=True)
        if node == "recorder":
            params.update(bag=str(bag), run_config=run_config.to_json())
        blocks[system.full_name(node, ns)] = {"ros__parameters": params}
    return blocks


def replay_parameters(blocks: dict) -> dict:
    """The run's parameter file as kept with its bag, to run nodes on the bag again: without the
    start-up waits (``min_subscribers``), which counted who listened to the run (its recorder,
    this monitor), not who will listen to a replay."""
    return {node: {"ros__parameters": {name: value for name, value in
                                       block["ros__parameters"].items()
                                       if name != "min_subscribers"}}
            for node, block in blocks.items()}


def status_check(t_max: int, learner: str = LEARNER):
    """The launcher's :data:`~imitation_ros.ros.monitor.Acceptance`: a status is kept if it is
    the learner's, has every number the summary reads, T at most t_max, and comes after the last
    one kept ((T, fit) grows: a replay or a stale status is left out, and a forged fit number
    cannot hold back the learner's next statuses)."""

    def accept(status: dict, last: dict | None) -> str | None:
        if status["name"] != learner:
            return f"not from {learner}"
        for key in STATUS_NUMBERS:
            if not isinstance(status.get(key), (int, float)):
                return f"{key} missing or not a number"
        if t_max and status["T"] > t_max:
            return "T beyond t_max"
        if last is not None and (status["T"], status["fit"]) <= (last["T"], last["fit"]):
            return "not after the last status"
        return None

    return accept


def run_nodes(run_config: RunConfig, mdp: FlagWorldMDP, params_path: Path, bag: Path | None,
              logs: Path, timeout: float, env: dict, signals: StopSignals,
              ns: str = "") -> Outcome:
    """Run the nodes (in namespace ``ns``) to T = t_max (0: no limit), or until one of
    ``signals`` arrives, then stop them. At t_max the simulators exit by themselves
    (:data:`~imitation_ros.ros.system.LAUNCHED`); once the learner's last status is in and
    :data:`~imitation_ros.ros.system.END_OF_RUN` has exited, the rest is stopped in order, as the
    launch file's exit handlers do."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from imitation_ros.ros.monitor import RunMonitor, spin_until

    t_max = run_config.protocol.t_max
    context = rclpy.Context()
    # (rclpy's own handlers would take SIGINT from StopSignals)
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    monitor = RunMonitor(namespace=ns, context=context,
                         accept=status_check(t_max, system.full_name("em_learner", ns)),
                         policy_shape=(mdp.n_states, mdp.n_actions))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(monitor)
    procs: dict[str, subprocess.Popen] = {}
    clock = {"launched": time.perf_counter()}
    try:
        for name in system.NODES:
            if (name == "recorder" and bag is None) or signals.received is not None or \
                    not system.runs(name, run_config.observation_model):
                continue
            with open(logs / f"{name}.log", "w") as log:
                remap = ("-r", f"__ns:={ns}") if ns else ()
                procs[name] = subprocess.Popen(system.node_command(name, *remap, "--params-file",
                                                                   str(params_path)), env=env,
                                               stdin=subprocess.DEVNULL, stdout=log, stderr=log)

        def running() -> bool:
            # (a simulator exits 0 at t_max)
            return signals.received is None and all(
                p.poll() is None or (name in settings.SIMULATORS and p.poll() == 0)
                for name, p in procs.items())

        with tqdm(total=t_max or None, desc=f"{run_config.mode} run", unit="step") as bar:
            def progressed() -> bool:
                if monitor.fits and "first" not in clock:
                    clock["first"] = time.perf_counter()
                bar.update(max(monitor.last_T, 0) - bar.n)
                if 0 < t_max <= monitor.last_T:
                    clock.setdefault("finished", time.perf_counter())
                return 0 < t_max <= monitor.last_T and \
                    procs[system.END_OF_RUN].poll() is not None
            finished = spin_until(executor, progressed, timeout, running)
        clock.setdefault("finished", time.perf_counter())
        codes = _stop(procs, monitor)
        if not finished and signals.received is None:
            failed = [n for n, code in codes.items() if code != 0]
            why = f"{', '.join(failed)} failed" if failed else f"no result within {timeout:.0f} s"
            raise UserError(f"the run stopped early: {why}\n{_logs(logs, procs)}")
        bad = {name: code for name, code in codes.items() if code != 0}
        if finished and bad:
            raise UserError(f"nodes exited with errors {bad}\n{_logs(logs, procs)}")
        first = clock.get("first", clock["finished"])
        timing = {"startup": first - clock["launched"], "run": clock["finished"] - first,
                  "shutdown": time.perf_counter() - clock["finished"]}
        return Outcome(monitor.fits, timing, monitor.describe_ignored(),
                       None if finished else signals.received, codes)
    finally:
        _stop(procs, monitor)  # (after an error above: in order all the same, so the bag closes)
        executor.shutdown()
        monitor.destroy_node()
        rclpy.shutdown(context=context)


def _stop(procs: dict[str, subprocess.Popen], graph) -> dict[str, int]:
    """SIGINT in reverse start order to the nodes still running, each group waited for before
    the next (SIGKILL after STOP_TIMEOUT); every node's exit code. ``graph`` is a node of ours
    that sees the ROS graph: a node is signalled once it has joined it (see _joined)."""
    codes = {}
    for group in system.STOP_GROUPS:
        group = [name for name in group if name in procs]
        for name in group:
            if procs[name].poll() is None:
                _joined(graph, name, procs[name])
                procs[name].send_signal(signal.SIGINT)
        for name in group:
            try:
                codes[name] = procs[name].wait(STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                procs[name].kill()
                codes[name] = procs[name].wait()
    return codes


def _joined(graph, name: str, proc: subprocess.Popen) -> None:
    """Wait (up to STOP_TIMEOUT) until node ``name`` is in the ROS graph or its process has
    ended. A node takes SIGINT as a request to stop only once it runs rclpy (ros/runtime.py
    installs its handler first); before, still importing, Python raises KeyboardInterrupt and
    the node dies with a traceback, so a Ctrl-C right after the launch would read as a
    failure."""
    deadline = time.monotonic() + STOP_TIMEOUT
    while (proc.poll() is None and name not in graph.get_node_names()
           and time.monotonic() < deadline):
        time.sleep(0.05)


def _logs(logs: Path, procs) -> str:
    return "\n".join(f"--- {name}:\n"
                     f"{(logs / f'{name}.log').read_text(errors='replace')[-1500:]}"
                     for name in procs)


def curve_results(run_config: RunConfig, mdp: FlagWorldMDP, fits: list[dict]) -> dict:
    """The run's learning curve in the results.json form of `experiment fig2a` (one run)."""
    from imitation_ros.control.mentor import Mentor
    from imitation_ros.experiments.fig2a import collect_results
    from imitation_ros.learning.evaluation import metrics_from_values

    config = run_config.protocol
    curve = [metrics_from_values(values) for values in fits]
    return collect_results(config, mdp, Mentor.solve(mdp, config.value_tol),
                           {run_config.model: [curve]})


def interruption(run_config: RunConfig, outcome: Outcome) -> str:
    """The line saying which signal ended the run where, and how the nodes stopped."""
    t_max = run_config.protocol.t_max
    reached = (f"at T={outcome.fits[-1]['T']} of {t_max or 'no limit'}" if outcome.fits
               else "before the learner's first estimate")
    unclean = [f"{name} ({_exit(code)})" for name, code in outcome.codes.items() if code != 0]
    stopped = ("not every node stopped cleanly: " + ", ".join(unclean) if unclean
               else "every node stopped cleanly" if outcome.codes else "no node had started")
    return f"interrupted by {signal.Signals(outcome.signal).name} {reached}; {stopped}"


def _exit(code: int) -> str:
    return f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit {code}"


def summary(run_config: RunConfig, results: dict, outcome: Outcome, bag: Path | None) -> str:
    """The curve at a few T, then the final errors, reward and V(start) against the mentor's,
    the timing, what the monitor ignored and, for a run a signal ended, where it ended."""
    from imitation_ros.experiments.fig2a import summary_table

    last, timing = outcome.fits[-1], outcome.timing
    pace = f"{last['T'] / timing['run']:.0f} steps/s; " if timing["run"] > 0 else ""
    lines = [summary_table(results),
             f"final (T={last['T']}, {last['fit']} fits): pi error {last['pi_error']:.3f} "
             f"(mentor-visited {last['pi_error_visited']:.3f}), tau error "
             f"{last['tau_error']:.3f} (visited {last['tau_error_visited']:.3f})",
             f"reward in the last phase: observer {last['reward']:.0f}, mentor "
             f"{last['mentor_reward']:.0f}; V(start): observer {last['value_start']:.3f}, "
             f"greedy {last['value_start_greedy']:.3f}, mentor {last['value_start_mentor']:.3f}",
             f"{last['T']} steps in {timing['run']:.1f} s ({pace}start-up "
             f"{timing['startup']:.1f} s, shutdown {timing['shutdown']:.1f} s), "
             f"{last['rejected']} messages rejected, "
             f"{last['mentor_lost_steps'] + last['observer_lost_steps']} lost"]
    if outcome.ignored:
        lines.append(f"ignored by the monitor: {outcome.ignored}")
    if outcome.signal is not None:
        lines.append(interruption(run_config, outcome))
    if bag is not None:
        lines.append(f"bag: {bag}  (settings {bag / RUN_FILE}, learning curve {bag / CURVE_FILE})")
    return "\n".join(lines)
