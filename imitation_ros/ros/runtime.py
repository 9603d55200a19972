"""What every imitation_ros node shares: parameters declared from the settings table
(:mod:`imitation_ros.settings`), the run-time changes it allows (:func:`accept_changes`), the
world they describe, the start-up report of what a node waits for (:class:`StartupReport`), and
main().

Nodes shut down cleanly on SIGINT and SIGTERM: the signal only sets a flag, the spin loop sees it
within 0.1 s, the node's ``on_shutdown`` runs (the learner publishes its final estimate) and the
process exits 0 without a traceback; more of these signals after the first change nothing. A
setting the user got wrong, a command line rcl refuses (a broken params file, say) and a message
package the ament index does not have exit 2 with a one-line message; anything else is a real
failure (traceback, exit 1).
"""

from __future__ import annotations

import faulthandler
import re
import signal
import sys
import time
import traceback
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from imitation_ros import settings
from imitation_ros.bags import DefinitionNotFound
from imitation_ros.domain.gridmap import flagworld, load_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.errors import UserError


def descriptor(setting: settings.Setting, kind: str) -> ParameterDescriptor:
    """The ROS descriptor of a setting on a ``kind`` node: its help and whether it may change
    while the node runs (read-only, and why, unless the table makes it writable there), its
    range or choices."""
    out = ParameterDescriptor(description=setting.description(kind),
                              read_only=not setting.writable_on(kind))
    constraint = setting.constraint()
    if constraint:
        out.additional_constraints = constraint
    if setting.low is not None and setting.type is int:
        out.integer_range = [IntegerRange(from_value=int(setting.low),
                                          to_value=int(setting.high), step=1)]
    elif setting.low is not None:
        out.floating_point_range = [FloatingPointRange(
            from_value=float(setting.low), to_value=float(min(setting.high, sys.float_info.max)),
            step=0.0)]
    return out


def declare(node: Node, kind: str) -> SimpleNamespace:
    """Declare the parameters of a ``kind`` node (``em_learner``, ...; its name may be remapped)
    from the settings table, with their descriptors, and return their values. A value of the
    wrong type, out of range or not among the choices is a UserError naming the parameter and
    what it allows."""
    values = {}
    for setting in settings.for_node(kind):
        try:
            node.declare_parameter(setting.name, setting.ros_default, descriptor(setting, kind))
        except InvalidParameterTypeException as exc:
            raise UserError(f"parameter {setting.name!r}: expected "
                            f"{setting.type.__name__}: {exc}") from None
        except (InvalidParameterValueException, ParameterException) as exc:
            # rclpy's message starts "Invalid parameter value (<the value given>) for ..."
            given = re.search(r"parameter value \((.*)\) for parameter", str(exc))
            raise UserError(f"parameter {setting.name!r} must be {setting.constraint()}"
                            f"{', got ' + given.group(1) if given else ''}") from None
        value = node.get_parameter(setting.name).value
        try:
            values[setting.name] = setting.check(value)
        except ValueError:
            raise UserError(f"parameter {setting.name!r} must be {setting.constraint()}, "
                            f"got {value!r}") from None
    return SimpleNamespace(**values)


def accept_changes(node: Node, kind: str, params: SimpleNamespace,
                   check: Callable[[str, object], str | None] = lambda name, value: None,
                   apply: Callable[[dict], None] = lambda changed: None) -> None:
    """Let the writable settings of a ``kind`` node change while it runs, through the parameter
    services (``ros2 param set``). rclpy refuses by itself a read-only one, a value of another
    type or outside a range; this refuses a string not among its choices, a number that is not
    finite, and whatever ``check(name, value)`` gives a reason for (the node's own rules, e.g.
    one that only applies in free mode), with that reason. Once a change is made, the values in
    ``params`` are updated and ``apply({name: value})`` tells the node, which uses them from its
    next phase on. Parameters outside the table (``use_sim_time``) are left to rclpy."""
    table = {s.name: s for s in settings.for_node(kind)}

    def refuse(parameters) -> SetParametersResult:
        for parameter in parameters:
            setting = table.get(parameter.name)
            if setting is None:
                continue
            try:
                setting.check(parameter.value)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            reason = check(parameter.name, parameter.value)
            if reason:
                return SetParametersResult(successful=False,
                                           reason=f"{parameter.name}: {reason}")
        return SetParametersResult(successful=True)

    def take(parameters) -> None:
        changed = {p.name: p.value for p in parameters if p.name in table}
        if changed:
            for name, value in changed.items():
                setattr(params, name, value)
            node.get_logger().info("parameters changed: " + ", ".join(
                f"{name} = {value!r}" for name, value in changed.items()))
            apply(changed)

    # (rclpy calls these callbacks for declarations too: they come after them)
    node.add_on_set_parameters_callback(refuse)
    node.add_post_set_parameters_callback(take)


#: A node still waiting to start says what for after this many seconds...
WAIT_LOG_FIRST = 2.0
#: ... and then at most once per this many seconds.
WAIT_LOG_PERIOD = 10.0


def waiting_for_clock(node: Node) -> list[str]:
    """["/clock ..."] if the node runs on simulated time and no /clock has arrived, else []."""
    if node.get_parameter("use_sim_time").value and node.get_clock().now().nanoseconds == 0:
        return ["/clock (use_sim_time is true and nothing has published the time yet; its "
                "timers wait for it)"]
    return []


class StartupReport:
    """Logs what a node waits for before its first message, WAIT_LOG_FIRST s after it started
    and then every WAIT_LOG_PERIOD s, and once what it waited for has come, that it starts.
    ``waiting_for()`` lists what is missing (empty: the node has started). The check runs on the
    steady clock: on simulated time without /clock the node's own timers never fire."""

    def __init__(self, node: Node, waiting_for: Callable[[], list[str]]):
        self.node, self.waiting_for = node, waiting_for
        self.next_log, self.logged = time.monotonic() + WAIT_LOG_FIRST, False
        self.timer = node.create_timer(WAIT_LOG_FIRST / 4, self._check,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _check(self) -> None:
        missing = self.waiting_for()
        if not missing:
            if self.logged:
                self.node.get_logger().info("starting: what it waited for is there")
            self.timer.cancel()
            return
        now = time.monotonic()
        if now >= self.next_log:
            self.next_log, self.logged = now + WAIT_LOG_PERIOD, True
            self.node.get_logger().info("waiting for " + "; and for ".join(missing))


def world_mdp(params) -> FlagWorldMDP:
    """The true MDP of ``map_file`` (or FlagWorld), ``slip`` and ``gamma``."""
    grid = load_map(Path(params.map_file)) if params.map_file else flagworld()
    try:
        return FlagWorldMDP(grid, slip=params.slip, gamma=params.gamma)
    except ValueError as exc:
        raise UserError(str(exc)) from None


#: How long a node's teardown (executor, node, rclpy) may take before the node gives up on it
#: (see run_node); the watchdog stays armed until the process exits.
TEARDOWN_SECONDS = 15.0
#: An error escaping a subscription callback is logged at most once per this many seconds.
INTERNAL_ERROR_LOG_PERIOD = 5.0


def guarded(node: Node, callback: Callable, count: Callable[[], None]) -> Callable:
    """``callback`` with the last resort of a node's subscription around it: anything it raises
    (but the KeyboardInterrupt and SystemExit of a stop) is logged with its traceback, at most
    once per INTERNAL_ERROR_LOG_PERIOD s, and counted with ``count()`` (the node's
    ``internal_error`` diagnostics), and the node goes on: no message can take it down."""

    def last_resort(message) -> None:
        try:
            callback(message)
        except Exception:
            count()
            node.get_logger().error(
                f"internal error in {getattr(callback, '__name__', 'a callback')}, going on:\n"
                f"{traceback.format_exc()}", throttle_duration_sec=INTERNAL_ERROR_LOG_PERIOD)

    return last_resort


class StopFlag:
    """Set by SIGINT or SIGTERM; the spin loop checks it. The handler only assigns a flag: a lock
    taken there (a threading.Event's) would deadlock were a second signal to interrupt the
    handler while it holds it."""

    def __init__(self):
        self._set_by = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._set)

    def _set(self, signum, frame) -> None:
        self._set_by = signum

    def __bool__(self) -> bool:
        return self._set_by is not None


def run_node(node_class, args=None) -> int:
    """The standard main(): build the node, spin until a stop signal (or until the node sets
    ``finished``, as the replayer does at the end of its bag), shut down."""
    # before rclpy.init: a stop signal once DDS runs must set the flag, not raise
    # KeyboardInterrupt past the shutdown below (a process exiting with DDS threads alive can
    # hang in a futex)
    stop = StopFlag()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        # rcl refuses the command line (a params file that is not YAML, a bad -p rule) or
        # ROS_DOMAIN_ID; its message ends in the C source locations, of no use to the user
        reason = re.sub(r",? at \S+:\d+", "", str(exc)).removeprefix("failed to initialize rcl: ")
        print(f"{node_class.__name__}: error: cannot start: {' '.join(reason.split())}",
              file=sys.stderr)
        return 2
    node = executor = None
    try:
        node = node_class()
        # rclpy's events executor takes a message in ~10 us, the wait-set executors in ~200 us;
        # it cannot pass MessageInfo, so a node that needs it (the recorder) sets executor_class
        executor = getattr(node_class, "executor_class", EventsExecutor)()
        executor.add_node(node)
        while not stop and not getattr(node, "finished", False):
            executor.spin_once(timeout_sec=0.1)
        # a second signal has nothing left to stop (a terminal's Ctrl-C reaches a launched node
        # and its launcher, which passes it on), yet it would kill the process once the
        # interpreter, exiting, has put the default handlers back
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        node.on_shutdown()
        return 0
    except (UserError, DefinitionNotFound) as exc:
        # (DefinitionNotFound: a message package missing from AMENT_PREFIX_PATH, which
        # `source install/setup.bash` sets without the venv)
        name = node.get_name() if node is not None else node_class.__name__
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        # Past this point nothing is left to do, yet a teardown has been seen to hang (once in
        # CI: a simulator past "exiting", until the launcher killed it). Should it hang, the
        # stacks of every thread go to stderr and the process exits 1 after TEARDOWN_SECONDS.
        faulthandler.dump_traceback_later(TEARDOWN_SECONDS, exit=True)
        # the executor first, then the node (ros2/examples' order): destroying a node whose
        # entities an events executor still dispatches races with the messages arriving
        if executor is not None:
            executor.shutdown(timeout_sec=TEARDOWN_SECONDS)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
