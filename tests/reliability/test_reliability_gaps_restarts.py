"""Lost messages and restarted nodes, over real DDS.

- Gaps: a relay here forwards mentor/state to the learner under another name and drops chosen
  steps; the learner forms no transition across a gap, reports gaps and lost steps, and its fits
  are exactly the core learner's on the relayed stream. A lost last step of a sync phase is sent
  again by the mentor, and the run goes on as if nothing was lost.
- mentor_sim killed and restarted mid-run: the learner goes on from a new episode, with no
  transition between the two runs.
- em_learner stopped by SIGTERM or killed by SIGKILL: restarted on its checkpoint it has the
  same estimate, and goes on exactly as if it had never stopped.
- em_learner sent two SIGINTs 50 ms apart: it stops cleanly every time.
"""

import signal
import time

import numpy as np
import pytest
from rclpy.node import Node

from imitation_ros.learning.checkpoint import restore_checkpoint
from imitation_ros.ros import contract
from imitation_ros.ros.monitor import RunMonitor, spin_until
from support.reliability_support import (
    diagnostics_summary,
    fit_summary,
    mentor_states,
    reference_learner,
    sync_reference_fits,
)
from support.ros_support import node_command

pytestmark = pytest.mark.ros

WAIT = 60.0
REFIT = 100
SEED = 11
RELAYED = "relay/mentor_state"


class Relay:
    """Forwards mentor/state to RELAYED except the steps in ``drop``; keeps what it forwarded."""

    def __init__(self, node: Node, drop: set[int]):
        self.node, self.drop = node, drop
        self.forwarded: list[tuple[int, bool, int]] = []
        self.publisher = node.create_publisher(contract.MENTOR_STATE.msg_type, RELAYED,
                                               contract.MENTOR_STATE.qos)

    def connect(self) -> None:
        self.node.create_subscription(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                                      self._forward, contract.MENTOR_STATE.qos)

    def _forward(self, msg) -> None:
        step, start, state = (int(v) for v in msg.data)
        if step not in self.drop:
            self.publisher.publish(msg)
            self.forwarded.append((step, bool(start), state))


class FirstDeliveryRelay(Relay):
    """Drops only the first delivery of each step in ``drop`` (a message lost once)."""

    def _forward(self, msg) -> None:
        step = int(msg.data[0])
        if step in self.drop:
            self.drop = self.drop - {step}
            return
        super()._forward(msg)


def runs_of(steps: set[int]) -> list[list[int]]:
    """Maximal runs of consecutive steps."""
    runs: list[list[int]] = []
    for step in sorted(steps):
        if runs and step == runs[-1][-1] + 1:
            runs[-1].append(step)
        else:
            runs.append([step])
    return runs


def start_relayed_run(nodes, ros_context, relay: Relay, common, observer_args=(),
                      mentor_args=()):
    """em_learner hears mentor/state only through ``relay``; the observer's stream is recorded
    here. Starts the three nodes, the mentor last; returns (monitor, executor, observed)."""
    context, executor = ros_context
    monitor = RunMonitor(context=context)
    for n in (relay.node, monitor):
        executor.add_node(n)
    observed = []
    relay.node.create_subscription(contract.OBSERVER_EXPERIENCE.msg_type,
                                   contract.OBSERVER_EXPERIENCE.name,
                                   lambda m: observed.append(tuple(int(v) for v in m.data)),
                                   contract.OBSERVER_EXPERIENCE.qos)
    nodes.start("em_learner", node_command("em_learner", *common, "-p", "min_subscribers:=1",
                                           "-r", f"mentor/state:={RELAYED}"))
    nodes.start("observer_agent", node_command("observer_agent", *common,
                                               "-p", "min_subscribers:=2", *observer_args))
    assert spin_until(executor, lambda: relay.publisher.get_subscription_count() >= 1, WAIT,
                      nodes.alive), nodes.describe()
    relay.connect()            # only now may the mentor start: the learner hears every relayed step
    nodes.start("mentor_sim", node_command("mentor_sim", *common, *mentor_args))
    return monitor, executor, observed


def test_no_transition_across_lost_messages(nodes, ros_context):
    # 201 begins a phase. (A lost last step of a phase is sent again: the next test.)
    t_max, drop = 500, {50, 51, 52, 201, 333, 420, 421}
    common = ["-p", "mode:=sync", "-p", f"refit_every:={REFIT}", "-p", f"seed:={SEED}",
              "-p", f"t_max:={t_max}"]
    relay = Relay(Node("gap_relay", context=ros_context[0]), drop)
    monitor, executor, observed = start_relayed_run(nodes, ros_context, relay, common)
    n_fits = t_max // REFIT
    assert spin_until(executor, lambda: monitor.last_T >= t_max, WAIT, nodes.alive), \
        (len(relay.forwarded), len(observed), monitor.fits[-1:], nodes.describe())

    assert [step for step, _, _ in relay.forwarded] == sorted(set(range(t_max + 1)) - drop)
    observer = [(step, bool(start), state, action) for step, start, state, action in observed]
    expected = sync_reference_fits(reference_learner("unfactored", SEED), relay.forwarded,
                                   observer, REFIT, n_fits)
    live = [v for v in monitor.fits if v["fit"] > 0]
    assert [diagnostics_summary(v) for v in live] == expected
    last = live[-1]
    lost_runs = runs_of(drop)
    assert (last["mentor_gaps"], last["mentor_lost_steps"]) == (len(lost_runs), len(drop))
    # each run of L lost steps costs L + 1 transitions; none is formed across it
    assert last["n_mentor"] == t_max - sum(len(run) + 1 for run in lost_runs)
    assert last["observer_gaps"] == 0 and last["rejected"] == 0
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()


def test_a_lost_last_step_of_a_phase_is_sent_again(nodes, ros_context):
    """Sync mode: the learner fits once it has a phase's last step; lost, the mentor sends it
    again after resend_after seconds without the next policy, and the run goes on unchanged."""
    t_max = 300
    common = ["-p", "mode:=sync", "-p", f"refit_every:={REFIT}", "-p", f"seed:={SEED}",
              "-p", f"t_max:={t_max}"]
    relay = FirstDeliveryRelay(Node("phase_end_relay", context=ros_context[0]),
                               {REFIT, 2 * REFIT})
    # the observer, started first, waits for the mentor's phases: its own resends (needless
    # here, nothing of its is lost) would be counted as repeated steps
    monitor, executor, observed = start_relayed_run(
        nodes, ros_context, relay, common, observer_args=("-p", "resend_after:=0.0"),
        mentor_args=("-p", "resend_after:=0.5"))
    assert spin_until(executor, lambda: monitor.last_T >= t_max, WAIT, nodes.alive), \
        (len(relay.forwarded), monitor.fits[-1:], nodes.describe())

    assert relay.drop == set()                         # both phase ends were lost once
    assert [step for step, _, _ in relay.forwarded] == list(range(t_max + 1))
    observer = [(step, bool(start), state, action) for step, start, state, action in observed]
    expected = sync_reference_fits(reference_learner("unfactored", SEED), relay.forwarded,
                                   observer, REFIT, t_max // REFIT)
    live = [v for v in monitor.fits if v["fit"] > 0]
    assert [diagnostics_summary(v) for v in live] == expected
    assert live[-1]["mentor_gaps"] == 0 and live[-1]["rejected"] == 0
    assert "sending it again" in nodes.stderr("mentor_sim")
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()


def free_learner(checkpoint, *extra):
    return node_command("em_learner", "-p", "mode:=free", "-p", f"refit_every:={REFIT}",
                        "-p", f"seed:={SEED}", "-p", f"checkpoint_path:={checkpoint}",
                        "-p", "min_subscribers:=1", *extra)     # (the monitor)


def free_mentor(t_max):
    return node_command("mentor_sim", "-p", "mode:=free", "-p", "rate:=1000.0",
                        "-p", f"seed:={SEED}", "-p", f"t_max:={t_max}")


def feed_free(learner, states):
    """A free-mode learner on one mentor run: refits at every multiple of REFIT."""
    for step, state in enumerate(states):
        learner.observe_mentor(step, state, step == 0)
        if step and step % REFIT == 0:
            learner.fit()


def test_mentor_killed_and_restarted_mid_run(nodes, ros_context, tmp_path):
    context, executor = ros_context
    monitor = RunMonitor(context=context)
    executor.add_node(monitor)
    checkpoint = tmp_path / "learner.npz"
    nodes.start("em_learner", free_learner(checkpoint))
    nodes.start("mentor_sim", free_mentor(0))         # no limit: killed while stepping
    assert spin_until(executor, lambda: monitor.last_T >= 3 * REFIT, WAIT, nodes.alive), \
        nodes.describe()
    nodes.stop("mentor_sim", signal.SIGKILL)
    second = 3 * REFIT
    nodes.start("mentor_sim", free_mentor(second))
    assert spin_until(executor, lambda: monitor.fits[-1].get("mentor_episodes") == 2 and
                      monitor.last_T == second, WAIT, nodes.alive), nodes.describe()
    after = [v for v in monitor.fits if v["mentor_episodes"] == 2]
    assert [v["T"] for v in after] == [100, 200, 300]         # counting again from the start
    assert nodes.stop("em_learner", signal.SIGTERM) == 0, nodes.describe()

    live = reference_learner("unfactored", SEED)
    restore_checkpoint(live, checkpoint)                     # everything the learner knew
    assert live.mentor_stream.episodes == 2 and live.mentor_stream.gaps == 0
    killed_at = live.stats.n_mentor - second                  # steps 0..k of the first run
    assert killed_at >= 3 * REFIT
    expected = reference_learner("unfactored", SEED)
    states = mentor_states(killed_at, SEED)
    feed_free(expected, states)
    feed_free(expected, states[:second + 1])                 # the same seed: the same start
    # a transition from the first run's last state to the second's first would show here
    for name, values in expected.stats.to_arrays().items():
        assert np.array_equal(live.stats.to_arrays()[name], values), name
    assert fit_summary(live) == fit_summary(expected) == diagnostics_summary(monitor.fits[-1])
    assert nodes.stop("mentor_sim") == 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_learner_resumes_from_its_checkpoint(nodes, ros_context, tmp_path, sig):
    context, executor = ros_context
    monitor = RunMonitor(context=context)
    executor.add_node(monitor)
    checkpoint = tmp_path / "learner.npz"
    first, second = 6 * REFIT, 3 * REFIT
    nodes.start("em_learner", free_learner(checkpoint))
    nodes.start("mentor_sim", free_mentor(first))
    assert spin_until(executor, lambda: monitor.last_T >= first, WAIT, nodes.alive), \
        nodes.describe()
    expected = reference_learner("unfactored", SEED)
    states = mentor_states(first, SEED)
    feed_free(expected, states)
    before = monitor.fits[-1]
    assert diagnostics_summary(before) == fit_summary(expected)
    assert spin_until(executor, lambda: np.array_equal(monitor.policy, expected.pi_hat), 10.0)
    code = nodes.stop("em_learner", sig)
    assert code == (0 if sig == signal.SIGTERM else -signal.SIGKILL), nodes.describe()

    monitor.fits.clear()
    monitor.policy = None
    nodes.start("em_learner", free_learner(checkpoint))
    assert spin_until(executor, lambda: monitor.fits, WAIT, nodes.alive), nodes.describe()
    restored = monitor.fits[0]
    assert diagnostics_summary(restored) == diagnostics_summary(before)
    assert spin_until(executor, lambda: np.array_equal(monitor.policy, expected.pi_hat), 10.0)
    assert f"resumed from {checkpoint}" in nodes.stderr("em_learner")

    # the run goes on (a new mentor run) exactly as with a learner that never stopped
    assert nodes.stop("mentor_sim") == 0
    nodes.start("mentor_sim", free_mentor(second))
    assert spin_until(executor, lambda: monitor.fits[-1]["fit"] >= before["fit"] + 3, WAIT,
                      nodes.alive), nodes.describe()
    fits_after = []
    for step, state in enumerate(states[:second + 1]):
        expected.observe_mentor(step, state, step == 0)
        if step and step % REFIT == 0:
            expected.fit()
            fits_after.append(fit_summary(expected))
    assert [diagnostics_summary(v) for v in monitor.fits[1:]] == fits_after
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()


def test_two_sigints_50_ms_apart_stop_the_learner_cleanly(nodes):
    """A terminal's Ctrl-C reaches a launched node and its launcher, which passes it on: two
    SIGINTs close together. Each time the learner exits 0 within nodes.stop's bound (it once
    hung there)."""
    for attempt in range(3):
        name = f"em_learner_{attempt}"
        proc = nodes.start(name, node_command("em_learner", "-p", "mode:=free",
                                              "-p", "min_subscribers:=0"))
        deadline = time.monotonic() + WAIT
        while "free mode" not in nodes.stderr(name) and time.monotonic() < deadline:
            assert proc.poll() is None, nodes.describe()
            time.sleep(0.05)
        time.sleep(0.1 * attempt)        # at a different point of its spin loop each time
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        assert nodes.stop(name, signal.SIGINT) == 0, nodes.describe()
        assert "Traceback" not in nodes.stderr(name)
