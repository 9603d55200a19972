"""Bad messages on every subscribed topic, over real DDS: each is rejected, counted by kind in the
node's diagnostics and logged (throttled); the node keeps running and its results are exactly
those of a clean run (the core fed the clean stream).

em_learner subscribes to mentor/state and observer/experience; mentor_sim and observer_agent to
learner/policy. No node subscribes to a topic with a frame (poses, map), so frames do not apply.
"""

import array
import signal
import time

import numpy as np
import pytest
from std_msgs.msg import MultiArrayDimension

from imitation_ros.ros import contract
from imitation_ros.ros.monitor import RunMonitor, spin_until
from support.reliability_support import (
    MDP,
    diagnostics_summary,
    mentor_states,
    observer_sync_stream,
    random_observer_stream,
    reference_learner,
    sync_reference_fits,
)
from support.ros_support import node_command

pytestmark = pytest.mark.ros

REFIT = 100
T_MAX = 500
SEED = 7
WAIT = 60.0
WARNING = "stream messages rejected so far"


def warning_lines(stderr: str, text: str) -> int:
    return sum(text in line for line in stderr.splitlines())


# -- em_learner ----------------------------------------------------------------------------------
def wrong_length(msg):
    msg.data = array.array("q", list(msg.data)[:-1])
    return msg


def wrong_label(msg):
    # a new dimension: the encoders share theirs between messages
    dim = msg.layout.dim[0]
    msg.layout.dim = [MultiArrayDimension(label="state,step", size=dim.size, stride=dim.stride)]
    return msg


def bad_mentor_messages(states):
    """{clean step after which to send: [(bad message, its rejection kind)]}."""
    s = states
    impossible = s[81] ^ 1      # the right location with a flag flipped: not the successor
    return {
        5: [(contract.encode_mentor_state(10 ** 6, False, MDP.n_states), "state_out_of_range")],
        10: [(wrong_length(contract.encode_mentor_state(11, False, s[11])), "bad_layout")],
        20: [(wrong_label(contract.encode_mentor_state(21, False, s[21])), "bad_layout")],
        30: [(contract.encode_mentor_state(31, 2, s[31]), "bad_value")],
        40: [(contract.encode_mentor_state(41, False, MDP.n_states), "state_out_of_range"),
             (contract.encode_mentor_state(41, False, -1), "state_out_of_range")],
        50: [(contract.encode_mentor_state(-5, False, s[0]), "negative_step")],
        60: [(contract.encode_mentor_state(60, False, s[60]), "repeated_step")],
        70: [(contract.encode_mentor_state(65, False, s[65]), "backwards_step")],
        80: [(contract.encode_mentor_state(81, False, impossible), "impossible_transition")],
        150: [(contract.encode_mentor_state(150, False, s[150]), "repeated_step"),
              (contract.encode_mentor_state(151, False, s[151] ^ 1), "impossible_transition")],
    }


def bad_observer_messages(stream):
    def exp(t, state=None, action=None, start=False):
        _, _, s, a = stream[t]
        return contract.encode_experience(t, start, s if state is None else state,
                                          a if action is None else action)

    msg_start2 = exp(31)
    msg_start2.data[1] = 2
    return {
        10: [(wrong_length(exp(11)), "bad_layout")],
        20: [(wrong_label(exp(21)), "bad_layout")],
        30: [(msg_start2, "bad_value")],
        40: [(exp(41, action=MDP.n_actions), "action_out_of_range"),
             (exp(41, action=-1), "action_out_of_range"),
             (exp(41, state=MDP.n_states), "state_out_of_range")],
        50: [(contract.encode_experience(-2, False, stream[0][2], 0), "negative_step")],
        60: [(exp(60), "repeated_step")],
        70: [(exp(64), "backwards_step")],
        80: [(exp(81, state=stream[81][2] ^ 1), "impossible_transition")],
        250: [(exp(250), "repeated_step")],
    }


def with_bad(clean, bad):
    """The clean messages with the bad ones after their steps; the expected counts by kind."""
    out, kinds = [], {}
    for step, msg in enumerate(clean):
        out.append(msg)
        for bad_msg, kind in bad.get(step, []):
            out.append(bad_msg)
            kinds[kind] = kinds.get(kind, 0) + 1
    return out, kinds


def test_learner_rejects_bad_stream_messages_and_learns_exactly_as_without_them(
        nodes, ros_context, tmp_path):
    context, executor = ros_context
    started = time.monotonic()
    nodes.start("em_learner", node_command(
        "em_learner", "-p", "mode:=sync", "-p", "model:=factored", "-p", f"refit_every:={REFIT}",
        "-p", f"seed:={SEED}", "-p", "min_subscribers:=1"))       # (the monitor)
    monitor = RunMonitor(context=context)
    source = context_node(context, "bad_source")
    executor.add_node(monitor)
    executor.add_node(source)
    mentor_pub = source.create_publisher(contract.MENTOR_STATE.msg_type,
                                         contract.MENTOR_STATE.name, contract.MENTOR_STATE.qos)
    observer_pub = source.create_publisher(contract.OBSERVER_EXPERIENCE.msg_type,
                                           contract.OBSERVER_EXPERIENCE.name,
                                           contract.OBSERVER_EXPERIENCE.qos)
    assert spin_until(executor, lambda: mentor_pub.get_subscription_count() and
                      observer_pub.get_subscription_count() and monitor.fits, WAIT,
                      nodes.alive), nodes.describe()

    states = mentor_states(T_MAX, seed=3)
    mentor = [(t, t == 0, s) for t, s in enumerate(states)]
    observer = random_observer_stream(T_MAX, seed=4)
    mentor_msgs, mentor_kinds = with_bad([contract.encode_mentor_state(*m) for m in mentor],
                                         bad_mentor_messages(states))
    observer_msgs, observer_kinds = with_bad([contract.encode_experience(*m) for m in observer],
                                             bad_observer_messages(observer))
    for msg in mentor_msgs:
        mentor_pub.publish(msg)
    for msg in observer_msgs:
        observer_pub.publish(msg)
    n_fits = T_MAX // REFIT
    assert spin_until(executor, lambda: monitor.fits[-1]["fit"] >= n_fits, WAIT, nodes.alive), \
        nodes.describe()

    expected = sync_reference_fits(reference_learner("factored", SEED), mentor, observer, REFIT,
                                   n_fits)
    live = [diagnostics_summary(v) for v in monitor.fits if v["fit"] > 0]
    assert live == expected
    learner = reference_learner("factored", SEED)
    sync_reference_fits(learner, mentor, observer, REFIT, n_fits)
    assert spin_until(executor, lambda: monitor.policy is not None and
                      np.array_equal(monitor.policy, learner.pi_hat), 10.0)

    last = monitor.fits[-1]
    counted = {k[len("rejected_"):]: v for k, v in last.items()
               if k.startswith("rejected_") and v}
    assert counted == {**{f"mentor_{k}": n for k, n in mentor_kinds.items()},
                       **{f"observer_{k}": n for k, n in observer_kinds.items()}}
    assert last["rejected"] == sum(mentor_kinds.values()) + sum(observer_kinds.values())
    assert last["mentor_gaps"] == last["observer_gaps"] == 0

    assert nodes.alive()
    assert nodes.stop("em_learner", signal.SIGINT) == 0, nodes.describe()
    stderr = nodes.stderr("em_learner")
    warnings = warning_lines(stderr, WARNING)
    elapsed = time.monotonic() - started
    # throttled: one warning per 5 s at most, though 20+ messages were rejected
    assert 1 <= warnings <= 1 + elapsed / 5.0 < last["rejected"], stderr
    assert "Traceback" not in stderr


def context_node(context, name):
    from rclpy.node import Node
    return Node(name, context=context)


# -- mentor_sim, observer_agent ------------------------------------------------------------------
SIM_REFIT = 50


def policy_message(pi_hat):
    return contract.encode_policy(pi_hat)


def bad_policies():
    """(message, kind) of policies the simulators must reject."""
    S, A = MDP.n_states, MDP.n_actions
    uniform = np.full((S, A), 1.0 / A)
    nan = uniform.copy()
    nan[3, 1] = np.nan
    negative = uniform.copy()
    negative[5] = [1.5, -0.5, 0.0, 0.0]
    unnormalised = uniform * 2
    half = uniform.copy()
    half[7] = [0.5, 0.0, 0.0, 0.0]
    short = contract.encode_policy(uniform)
    short.data = array.array("d", list(short.data)[:-4])
    relabelled = contract.encode_policy(uniform)
    relabelled.layout.dim[1].label = "outcomes"
    return [(policy_message(nan), "not_finite"), (policy_message(negative), "negative"),
            (policy_message(unnormalised), "not_normalised"),
            (policy_message(half), "not_normalised"),
            (policy_message(uniform[:-1]), "bad_layout"), (short, "bad_layout"),
            (relabelled, "bad_layout")]


def test_simulators_reject_bad_policies_and_step_exactly_as_without_them(
        nodes, ros_context):
    context, executor = ros_context
    started = time.monotonic()
    params = ["-p", "mode:=sync", "-p", f"refit_every:={SIM_REFIT}", "-p", "seed:=5",
              "-p", f"t_max:={3 * SIM_REFIT}"]
    for exe in ("mentor_sim", "observer_agent"):
        nodes.start(exe, node_command(exe, *params))
    node = context_node(context, "policy_source")
    executor.add_node(node)
    policy_pub = node.create_publisher(contract.POLICY.msg_type, contract.POLICY.name,
                                       contract.POLICY.qos)
    got = {"mentor": [], "observer": []}
    node.create_subscription(contract.MENTOR_STATE.msg_type, contract.MENTOR_STATE.name,
                             lambda m: got["mentor"].append(tuple(m.data)),
                             contract.MENTOR_STATE.qos)
    node.create_subscription(contract.OBSERVER_EXPERIENCE.msg_type,
                             contract.OBSERVER_EXPERIENCE.name,
                             lambda m: got["observer"].append(tuple(m.data)),
                             contract.OBSERVER_EXPERIENCE.qos)
    status = {"mentor": [], "observer": []}
    for who, topic in (("mentor", contract.MENTOR_DIAGNOSTICS),
                       ("observer", contract.OBSERVER_DIAGNOSTICS)):
        node.create_subscription(topic.msg_type, topic.name,
                                 lambda m, who=who: status[who].extend(
                                     contract.decode_diagnostics(m)), topic.qos)
    assert spin_until(executor, lambda: policy_pub.get_subscription_count() >= 2, WAIT,
                      nodes.alive), nodes.describe()

    rng = np.random.default_rng(0)
    good = [rng.dirichlet(np.ones(MDP.n_actions), size=MDP.n_states) for _ in range(3)]
    bad = bad_policies()
    schedule = [("good", good[0]), *[("bad", b) for b in bad[:5]], ("good", good[1]),
                *[("bad", b) for b in bad[5:]], ("good", good[2])]
    n_good = n_bad = 0
    for kind, item in schedule:
        # one at a time: learner/policy keeps only the latest, so each must be taken first
        if kind == "good":
            policy_pub.publish(policy_message(item))
            n_good += 1
            wanted = n_good * SIM_REFIT + 1
            done = lambda: all(len(v) >= wanted for v in got.values())  # noqa: E731
        else:
            policy_pub.publish(item[0])
            n_bad += 1
            done = lambda: all(s and s[-1]["rejected"] >= n_bad for s in status.values())  # noqa: E731,E501
        assert spin_until(executor, done, WAIT, nodes.alive), nodes.describe()
    spin_until(executor, lambda: False, 0.5)    # anything more would arrive now

    n = 3 * SIM_REFIT
    assert got["observer"] == observer_sync_stream(good, SIM_REFIT, seed=5)
    assert got["mentor"] == [(t, int(t == 0), s) for t, s in enumerate(mentor_states(n, 5))]
    expected = {}
    for _, kind in bad:
        expected[f"rejected_policy_{kind}"] = expected.get(f"rejected_policy_{kind}", 0) + 1
    elapsed = time.monotonic() - started
    for who, exe in (("mentor", "mentor_sim"), ("observer", "observer_agent")):
        last = status[who][-1]
        assert {k: v for k, v in last.items() if k.startswith("rejected_policy_")} == expected
        assert last["rejected"] == len(bad) and last["policies"] == 2   # the last came after 2
        assert last["name"] == f"/{exe}"
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()
    for exe in ("mentor_sim", "observer_agent"):
        stderr = nodes.stderr(exe)
        assert 1 <= warning_lines(stderr, "ignoring a learner/policy message") <= \
            1 + elapsed / 5.0 < len(bad), stderr
        assert "Traceback" not in stderr
