"""`imitation-ros launch`: the ROS 2 system of one run, each node its own process.

Starts the recorder, em_learner, mentor_sim and observer_agent with one parameter file, shows the
learner's progress (a monitor node in this process reads learner/diagnostics), stops the nodes
with SIGINT in order (simulators, learner, recorder: the bag gets the learner's final estimate),
checks their exit codes, and leaves in the bag directory, beside metadata.yaml and the .mcap:
run.json (the run's settings), params.yaml (the nodes' parameters) and learning_curve.png.

DDS stays on this machine unless ROS_AUTOMATIC_DISCOVERY_RANGE is set otherwise; ROS_DOMAIN_ID
is passed on. rclpy is imported only when the command runs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from datetime import datetime
from pathlib import Path

import yaml
from tqdm import tqdm

from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.domain.gridmap import load_map
from imitation_ros.errors import UserError
from imitation_ros.ros import system

STOP_TIMEOUT = 20.0
CURVE_FILE = "learning_curve.png"
#: The run's settings, beside the bag.
RUN_FILE = "run.json"


def launch(args) -> int:
    """Run the system with the settings of ``imitation-ros launch``'s flags."""
    config = _protocol_config(args)
    map_file = str(args.map_file.resolve()) if args.map_file else ""
    run_config = RunConfig(config, model=args.model, mode=args.mode, rate=args.rate,
                           map_file=map_file)
    name = f"{args.mode}_{args.model}_seed{args.seed}_{datetime.now():%Y%m%d-%H%M%S}"
    bag = None if args.no_bag else (args.bag or Path("bags") / name)
    if bag is not None and bag.exists():
        raise UserError(f"the bag directory {bag} exists already")
    timeout = args.timeout or (120.0 + (config.t_max / args.rate * 2 if args.mode == "free"
                                        else config.t_max / 100))
    env = os.environ.copy()
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    with tempfile.TemporaryDirectory(prefix="imitation-launch-") as tmp:
        params = node_parameters(run_config, bag)
        params_path = Path(tmp) / "params.yaml"
        params_path.write_text(yaml.safe_dump(params, sort_keys=False))
        fits, timing = run_nodes(run_config, params_path, bag, Path(tmp), timeout, env)
        if bag is not None:
            (bag / RUN_FILE).write_text(run_config.to_json())
            (bag / "params.yaml").write_text(params_path.read_text())
    results = curve_results(run_config, fits)
    if bag is not None:
        from imitation_ros.experiments.plots import plot_fig2a
        plot_fig2a(results, bag / CURVE_FILE, title=f"ROS run {bag.name}: {args.mode} mode, "
                                                    f"{args.model}, seed {args.seed}")
    print(summary(run_config, results, fits[-1], timing, bag))
    return 0


def _protocol_config(args) -> ProtocolConfig:
    kwargs = {"map_text": load_map(args.map_file).text} if args.map_file else {}
    return ProtocolConfig(t_max=args.t_max, step=args.refit_every, seed=args.seed,
                          slip=args.slip, **kwargs)


def node_parameters(run_config: RunConfig, bag: Path | None) -> dict:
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
        blocks[f"/{node}"] = {"ros__parameters": params}
    return blocks


def run_nodes(run_config: RunConfig, params_path: Path, bag: Path | None, logs: Path,
               timeout: float, env: dict) -> tuple[list[dict], dict[str, float]]:
    """Run the nodes to T = t_max; the learner's fits and the seconds of start-up (until the
    first estimate), the run itself and the shutdown."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from imitation_ros.ros.monitor import RunMonitor, spin_until

    context = rclpy.Context()
    rclpy.init(context=context)
    monitor = RunMonitor(context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(monitor)
    procs: dict[str, subprocess.Popen] = {}
    clock = {"launched": time.perf_counter()}
    try:
        for name in system.NODES:
            if name == "recorder" and bag is None:
                continue
            with open(logs / f"{name}.log", "w") as log:
                procs[name] = subprocess.Popen(system.node_command(name, "--params-file",
                                                                   str(params_path)), env=env,
                                               stdin=subprocess.DEVNULL, stdout=log, stderr=log)
        t_max = run_config.protocol.t_max
        alive = lambda: all(p.poll() is None for p in procs.values())  # noqa: E731
        with tqdm(total=t_max, desc=f"{run_config.mode} run", unit="step") as bar:
            def progressed() -> bool:
                if monitor.fits and "first" not in clock:
                    clock["first"] = time.perf_counter()
                bar.update(max(monitor.last_T, 0) - bar.n)
                return monitor.last_T >= t_max
            finished = spin_until(executor, progressed, timeout, alive)
        if not finished:
            _stop(procs)
            failed = [n for n, p in procs.items() if p.poll() not in (0, None)]
            why = f"{', '.join(failed)} failed" if failed else f"no result within {timeout:.0f} s"
            raise UserError(f"the run stopped early: {why}\n{_logs(logs, procs)}")
        clock["finished"] = time.perf_counter()
        codes = _stop(procs)
        bad = {name: code for name, code in codes.items() if code != 0}
        if bad:
            raise UserError(f"nodes exited with errors {bad}\n{_logs(logs, procs)}")
        timing = {"startup": clock["first"] - clock["launched"],
                  "run": clock["finished"] - clock["first"],
                  "shutdown": time.perf_counter() - clock["finished"]}
        return monitor.fits, timing
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        executor.shutdown()
        monitor.destroy_node()
        rclpy.shutdown(context=context)


def _stop(procs: dict[str, subprocess.Popen]) -> dict[str, int]:
    """SIGINT in reverse start order, each group waited for before the next."""
    codes = {}
    for group in system.STOP_GROUPS:
        group = [name for name in group if name in procs]
        for name in group:
            if procs[name].poll() is None:
                procs[name].send_signal(signal.SIGINT)
        for name in group:
            try:
                codes[name] = procs[name].wait(STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                procs[name].kill()
                codes[name] = procs[name].wait()
    return codes


def _logs(logs: Path, procs) -> str:
    return "\n".join(f"--- {name}:\n{(logs / f'{name}.log').read_text()[-1500:]}"
                     for name in procs)


def curve_results(run_config: RunConfig, fits: list[dict]) -> dict:
    """The run's learning curve in the results.json form of `experiment fig2a` (one run)."""
    from imitation_ros.control.mentor import Mentor
    from imitation_ros.experiments.fig2a import collect_results
    from imitation_ros.learning.evaluation import metrics_from_values

    config = run_config.protocol
    mdp = config.mdp()
    curve = [metrics_from_values(values) for values in fits]
    return collect_results(config, mdp, Mentor.solve(mdp, config.value_tol),
                           {run_config.model: [curve]})


def summary(run_config: RunConfig, results: dict, last: dict, timing: dict[str, float],
            bag: Path | None) -> str:
    """The curve at a few T, then the final errors, reward and V(start) against the mentor's."""
    from imitation_ros.experiments.fig2a import summary_table

    t_max = run_config.protocol.t_max
    lines = [summary_table(results),
             f"final (T={last['T']}, {last['fit']} fits): pi error {last['pi_error']:.3f} "
             f"(mentor-visited {last['pi_error_visited']:.3f}), tau error "
             f"{last['tau_error']:.3f} (visited {last['tau_error_visited']:.3f})",
             f"reward in the last phase: observer {last['reward']:.0f}, mentor "
             f"{last['mentor_reward']:.0f}; V(start): observer {last['value_start']:.3f}, "
             f"greedy {last['value_start_greedy']:.3f}, mentor {last['value_start_mentor']:.3f}",
             f"{t_max} steps in {timing['run']:.1f} s ({t_max / timing['run']:.0f} steps/s; "
             f"start-up {timing['startup']:.1f} s, shutdown {timing['shutdown']:.1f} s), "
             f"{last['rejected']} messages rejected, "
             f"{last['mentor_lost_steps'] + last['observer_lost_steps']} lost"]
    if bag is not None:
        lines.append(f"bag: {bag}  (settings {bag / RUN_FILE}, learning curve {bag / CURVE_FILE})")
    return "\n".join(lines)
