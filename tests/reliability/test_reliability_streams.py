"""The streams are open to anyone on the domain: forged step counters, floods, and messages that
make the core raise, over real DDS.

- Forged steps beyond the horizon (``max_step_jump``) on both streams, before the streams begin
  and in their middle, as episode starts too, and a forged restart: each is rejected and counted
  (``step_jump``, ``unconfirmed_restart``), none is adopted, and the learner's fits equal a clean
  run's, in sync and in free mode; the status that follows them is a WARN.
- A flood of garbage on mentor/state through a sync run of the three nodes: no real step is
  lost, the run ends with the batch protocol's numbers, and the diagnostics name the flood.
- A state whose counters the checkpoint format cannot hold (int64, with max_step_jump at its top)
  makes the core raise inside a subscription: the learner logs it, counts it (``internal_error``)
  and goes on learning.
"""

import re
import signal

import numpy as np
import pytest
from rclpy.node import Node

from benchmarks.bench_reliability import flooder
from imitation_ros import settings
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.evaluation import metrics_from_values
from imitation_ros.ros import contract
from imitation_ros.ros.monitor import RunMonitor, spin_until
from support.reliability_support import (
    comparable_metrics,
    diagnostics_summary,
    free_reference_fits,
    mentor_states,
    random_observer_stream,
    reference_learner,
    sync_reference_fits,
)
from support.ros_support import node_command, params_file

pytestmark = pytest.mark.ros

WAIT = 60.0
REFIT = 100
T_MAX = 500
SEED = 13
HORIZON = settings.default("max_step_jump")
WARN = 1


def forged(clean, encode):
    """{clean step after which to send (None: before the first): [forged messages]} for a stream
    of (step, start, state[, action]) tuples, and the rejection kinds they must be counted as."""
    def message(step, start, index=1):     # (index 1: an observer message with an action)
        fields = list(clean[index])
        fields[:2] = step, start
        return encode(*fields)

    return {None: [message(10 ** 15, False)],
            150: [message(10 ** 15 + 7, True), message(0, True, 17)],
            333: [message(333 + HORIZON + 1, False, 40)]}, \
        {"step_jump": 3, "unconfirmed_restart": 1}


def with_forged(clean, encode):
    """The messages to publish for ``clean``, forged ones among them, and the counts expected."""
    inserted, kinds = forged(clean, encode)
    out = list(inserted[None])
    for fields in clean:
        out.append(encode(*fields))
        out += inserted.get(fields[0], [])
    return out, kinds


def publishers(node, *topics):
    return [node.create_publisher(t.msg_type, t.name, t.qos) for t in topics]


def start_learner(nodes, ros_context, mode, *extra):
    """em_learner in ``mode``, a monitor and a publishing node here; once the first estimate is
    out, returns (monitor, executor, source node)."""
    context, executor = ros_context
    nodes.start("em_learner", node_command(
        "em_learner", "-p", f"mode:={mode}", "-p", f"refit_every:={REFIT}", "-p",
        f"seed:={SEED}", "-p", "min_subscribers:=1", *extra))      # (the monitor)
    monitor = RunMonitor(context=context)
    source = Node("forger", context=context)
    for node in (monitor, source):
        executor.add_node(node)
    return monitor, executor, source


def rejected_kinds(status, who):
    return {k[len(f"rejected_{who}_"):]: v for k, v in status.items()
            if k.startswith(f"rejected_{who}_") and v}


def test_forged_steps_change_nothing_in_sync_mode(nodes, ros_context):
    monitor, executor, source = start_learner(nodes, ros_context, "sync")
    mentor_pub, observer_pub = publishers(source, contract.MENTOR_STATE,
                                          contract.OBSERVER_EXPERIENCE)
    assert spin_until(executor, lambda: mentor_pub.get_subscription_count() and
                      observer_pub.get_subscription_count() and monitor.fits, WAIT,
                      nodes.alive), nodes.describe()
    mentor = [(t, t == 0, s) for t, s in enumerate(mentor_states(T_MAX, seed=SEED))]
    observer = random_observer_stream(T_MAX, seed=SEED + 1)
    mentor_msgs, kinds = with_forged(mentor, contract.encode_mentor_state)
    observer_msgs, _ = with_forged(observer, contract.encode_experience)
    for msg in mentor_msgs:
        mentor_pub.publish(msg)
    for msg in observer_msgs:
        observer_pub.publish(msg)
    n_fits = T_MAX // REFIT
    assert spin_until(executor, lambda: monitor.fits[-1]["fit"] >= n_fits, WAIT, nodes.alive), \
        (monitor.fits[-1], nodes.describe())

    clean = reference_learner("unfactored", SEED)
    expected = sync_reference_fits(clean, mentor, observer, REFIT, n_fits)
    fits = [v for v in monitor.fits if v["fit"] > 0]
    assert [diagnostics_summary(v) for v in fits] == expected
    assert [v["T"] for v in fits] == [REFIT * k for k in range(1, n_fits + 1)]
    last = fits[-1]
    assert rejected_kinds(last, "mentor") == rejected_kinds(last, "observer") == kinds
    assert last["mentor_gaps"] == last["observer_gaps"] == 0
    assert last["mentor_episodes"] == last["observer_episodes"] == 1
    # a status warns exactly when rejections grew since the one before
    statuses = monitor.fits
    assert [v["level"] for v in statuses[1:]] == \
        [WARN if v["rejected"] > u["rejected"] else 0 for u, v in zip(statuses, statuses[1:])]
    assert WARN in [v["level"] for v in statuses]
    assert spin_until(executor, lambda: np.array_equal(monitor.policy, clean.pi_hat), 10.0)
    assert nodes.stop("em_learner") == 0, nodes.describe()


def test_forged_steps_change_nothing_in_free_mode(nodes, ros_context):
    monitor, executor, source = start_learner(nodes, ros_context, "free")
    (mentor_pub,) = publishers(source, contract.MENTOR_STATE)
    assert spin_until(executor, lambda: mentor_pub.get_subscription_count() and monitor.fits,
                      WAIT, nodes.alive), nodes.describe()
    mentor = [(t, t == 0, s) for t, s in enumerate(mentor_states(T_MAX, seed=SEED))]
    messages, kinds = with_forged(mentor, contract.encode_mentor_state)
    for msg in messages:
        mentor_pub.publish(msg)
    n_fits = T_MAX // REFIT
    assert spin_until(executor, lambda: monitor.fits[-1]["fit"] >= n_fits, WAIT, nodes.alive), \
        (monitor.fits[-1], nodes.describe())

    expected = free_reference_fits(reference_learner("unfactored", SEED), mentor, REFIT)
    fits = [v for v in monitor.fits if v["fit"] > 0]
    assert [diagnostics_summary(v) for v in fits] == expected
    # the launcher printed T = 1000000000000000 here, and rejected every later step
    assert [v["T"] for v in fits] == [REFIT * k for k in range(1, n_fits + 1)]
    last = fits[-1]
    assert rejected_kinds(last, "mentor") == kinds
    assert (last["mentor_gaps"], last["mentor_lost_steps"], last["mentor_episodes"]) == (0, 0, 1)
    assert fits[1]["level"] == WARN       # the forged messages after step 150
    assert nodes.stop("em_learner") == 0, nodes.describe()


def test_a_flood_on_mentor_state_costs_a_sync_run_no_step(nodes, monitor, tmp_path):
    node, executor = monitor
    config = ProtocolConfig(t_max=3 * REFIT, step=REFIT, seed=SEED)
    params = params_file(tmp_path / "params.yaml",
                         RunConfig(config, model="factored", mode="sync").parameters())
    nodes.start("em_learner", node_command("em_learner", "--params-file", str(params),
                                           "-p", "min_subscribers:=1"))   # (the monitor)
    # garbage on the learner's own topic as fast as a publisher can, from before the run starts
    # (bounded: 8 s; each phase takes some 3 s under it, the publishers' retransmission period)
    nodes.start("flooder", flooder(8.0))
    assert spin_until(executor, lambda: node.fits, WAIT, nodes.alive), nodes.describe()
    for exe in ("mentor_sim", "observer_agent"):
        nodes.start(exe, node_command(exe, "--params-file", str(params)))
    run_nodes = ("em_learner", "mentor_sim", "observer_agent")
    finished = spin_until(executor, lambda: node.last_T >= config.t_max, 90.0,
                          lambda: all(nodes.procs[n].poll() is None for n in run_nodes))
    assert finished, (node.fits[-1:], nodes.describe())
    nodes.stop("flooder", signal.SIGKILL)

    expected = [comparable_metrics(m) for m in ImitationRun(config, "factored").run_all()]
    assert [comparable_metrics(metrics_from_values(s)) for s in node.fits] == expected
    last = node.fits[-1]
    assert (last["mentor_gaps"], last["mentor_lost_steps"]) == (0, 0)
    assert (last["observer_gaps"], last["observer_lost_steps"]) == (0, 0)
    # (a phase's end delayed past resend_after by the flood is sent again: a repeat)
    assert rejected_kinds(last, "mentor").keys() <= {"bad_layout", "repeated_step"}
    assert last["rejected_mentor_bad_layout"] > 1000
    flooded = [s for s in node.fits if s.get("flood") == "/mentor/state"]
    assert any(s["fit"] > 0 for s in flooded) and all(s["level"] == WARN for s in flooded)
    # (DDS lists the topic's publishers, not who sent what: the flooder is among them)
    assert any("/flooder" in s["flood_publishers"].split() for s in flooded)
    assert {name: nodes.stop(name) for name in run_nodes} == dict.fromkeys(run_nodes, 0), \
        nodes.describe()
    for exe in run_nodes:
        assert "Traceback" not in nodes.stderr(exe)


def test_an_error_inside_a_callback_is_counted_and_survived(nodes, ros_context, tmp_path):
    # max_step_jump at its top lets a stream's lost steps outgrow the checkpoint's int64: the
    # checkpoint written at the fit that follows raises inside the mentor/state callback
    checkpoint = tmp_path / "learner.npz"
    monitor, executor, source = start_learner(
        nodes, ros_context, "free", "-p", f"max_step_jump:={settings.INT_MAX}",
        "-p", f"checkpoint_path:={checkpoint}")
    (mentor_pub,) = publishers(source, contract.MENTOR_STATE)
    assert spin_until(executor, lambda: mentor_pub.get_subscription_count() and monitor.fits,
                      WAIT, nodes.alive), nodes.describe()
    far = settings.INT_MAX
    overflowing = [(0, True, 1), (far, False, 2),          # a gap of 2^63 - 2 steps: a fit
                   (0, True, 3), (1, False, 4),            # a restart, confirmed
                   (far, False, 5)]                        # lost steps beyond int64: a fit
    for fields in overflowing:
        mentor_pub.publish(contract.encode_mentor_state(*fields))
    assert spin_until(executor, lambda: monitor.fits[-1]["fit"] >= 2, WAIT, nodes.alive), \
        nodes.describe()
    # the learner goes on: a restart and a phase of steps, the next fit, with the error counted
    for step in range(REFIT + 1):
        mentor_pub.publish(contract.encode_mentor_state(step, step == 0, step % 7))
    assert spin_until(executor, lambda: monitor.fits[-1]["fit"] >= 3, WAIT, nodes.alive), \
        nodes.describe()
    third = monitor.fits[-1]
    assert third["internal_error"] >= 1 and third["level"] == WARN
    # (and the transition of the confirmed restart before)
    assert third["T"] == REFIT and third["n_mentor"] == REFIT + 1
    assert nodes.alive()
    assert nodes.stop("em_learner") == 0, nodes.describe()
    stderr = nodes.stderr("em_learner")
    # (the checkpoint is written as a fit finishes: on the next message, or the worker's poll)
    assert re.search("internal error in (the mentor/state callback|the fit worker's poll), "
                     "going on", stderr), stderr
    assert "OverflowError" in stderr and "final checkpoint not written" in stderr
