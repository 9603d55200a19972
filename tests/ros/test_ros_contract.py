"""The topic contract's encode/decode: exact round trips, and layout errors with their kind."""

import array
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Int64MultiArray, MultiArrayDimension

from imitation_ros import messages
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.domain.gridmap import flagworld
from imitation_ros.learning.em import ImitationEM
from imitation_ros.learning.statistics import TransitionCounts
from imitation_ros.ros import contract

steps = st.integers(0, 2 ** 40)
states = st.integers(0, 10 ** 6)


@given(steps, st.booleans(), states)
def test_mentor_state_round_trip(step, start, state):
    msg = contract.encode_mentor_state(step, start, state)
    assert contract.decode_mentor_state(msg) == (step, start, state)
    assert msg.layout.dim[0].label == "step,episode_start,state"
    assert (msg.layout.dim[0].size, msg.layout.dim[0].stride) == (3, 3)


@given(steps, st.booleans(), states, st.integers(0, 3))
def test_experience_round_trip(step, start, state, action):
    got = contract.decode_experience(contract.encode_experience(step, start, state, action))
    assert got == (step, start, state, -1 if start else action)


finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(st.integers(0, 2 ** 30), st.booleans(), finite, finite, st.integers(0, 2 ** 10),
       st.floats(1e-6, 1e6), st.sampled_from([1.0, 0.1, 1 / 30]))
def test_observation_round_trip_through_cdr(step, detected, x, y, flags, variance, period):
    """mentor/observation as the tracker sends it: a PoseWithCovarianceStamped, serialized and
    back, decodes to the frame it was made from (not detected: +inf variances, NaN position)."""
    step = min(step, int(2 ** 30 / period))
    frame = messages.ObservationFrame(step, (x, y), (variance, 0.0, 0.0, variance),
                                      float(flags)) if detected \
        else messages.ObservationFrame(step, None)
    msg = contract.encode_observation(frame, period)
    back = deserialize_message(serialize_message(msg), contract.MENTOR_OBSERVATION.msg_type)
    assert contract.decode_observation(back, period) == frame
    assert back.header.frame_id == "map" and back.pose.pose.orientation.w == 1.0


@given(arrays(np.float64, st.tuples(st.integers(1, 30), st.integers(1, 5)),
              elements=st.floats(0.01, 1)))
def test_policy_round_trip_is_exact(weights):
    pi = weights / weights.sum(axis=1, keepdims=True)
    S, A = pi.shape
    pi[::2] = 1.0 / A       # rows at the default: not listed
    msg = contract.encode_policy(pi)
    listed = np.flatnonzero((pi != 1.0 / A).any(axis=1))
    K = len(listed)
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == \
        [("rows", K + 1, (K + 1) * (A + 1)), ("state,actions", A + 1, A + 1)]
    table = np.asarray(msg.data).reshape(K + 1, A + 1)
    assert table[0, 0] == S and np.array_equal(table[1:, 0], listed)
    decoded = contract.decode_policy(msg, pi.shape)
    assert np.array_equal(decoded.dense(), pi) and np.array_equal(decoded.states, listed)
    # the dense layout of earlier bags decodes to the same policy
    dense = contract.decode_policy(contract.encode_dense_policy(pi), pi.shape)
    assert np.array_equal(dense.dense(), pi) and np.array_equal(dense.states, listed)
    states = np.arange(S)[::-1]
    assert np.array_equal(decoded.rows_at(states), pi[states])


def test_policy_message_size_follows_the_listed_rows_not_the_states():
    """10^6 states, 5,000 of them fitted: some 200 KB, not the 32 MB of the dense array."""
    S, A, K = 10 ** 6, 4, 5000
    policy = contract.CompactPolicy(S, np.full(A, 0.25), np.arange(K, dtype=np.int64) * 199,
                                    np.tile([0.7, 0.1, 0.1, 0.1], (K, 1)))
    raw = serialize_message(contract.encode_policy(policy))
    assert len(raw) <= 8 * (K + 1) * (A + 1) + 100
    decoded = contract.decode_policy(deserialize_message(raw, contract.POLICY.msg_type), (S, A))
    assert np.array_equal(decoded.states, policy.states) and \
        np.array_equal(decoded.rows, policy.rows)


@pytest.mark.parametrize("header, states, kind", [
    (4.5, [1.0], "bad_value"), (float("nan"), [1.0], "bad_value"), (0.0, [0.0], "bad_value"),
    (4.0, [4.0], "bad_value"), (4.0, [2.0, 1.0], "bad_value"), (4.0, [1.5], "bad_value"),
    (4.0, [-1.0], "bad_value")])
def test_compact_policy_with_bad_states_is_rejected(header, states, kind):
    table = np.full((len(states) + 1, 3), 0.5)
    table[0, 0], table[1:, 0] = header, states
    msg = contract.encode_dense_policy(table)
    for dim, label in zip(msg.layout.dim, messages.COMPACT_POLICY_LABELS):
        dim.label = label
    assert _kind(contract.decode_policy, msg) == kind


def test_dynamics_round_trip_is_exact_and_follows_the_counts():
    stats = TransitionCounts(6, 4)
    for s, a, s_next in ((0, 1, 2), (0, 1, 3), (4, 0, 4), (2, 3, 1)):
        stats.add_observer(s, a, s_next, count=s_next + 1)
    tau = ImitationEM(6, 4, random_state=0).fit(stats).tau_
    msg = contract.encode_dynamics(tau)
    n = 2 + 3 + len(tau.keys)          # header, the 3 rows with counts, their listed outcomes
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == \
        [("entries", n, 2 * n), ("index,probability", 2, 2)]
    decoded = contract.decode_dynamics(msg, (6, 4, 6))
    assert np.array_equal(decoded.dense(), tau.dense())
    assert decoded == contract.CompactDynamics.of(tau)
    dense = contract.decode_dynamics(contract.encode_dense_dynamics(tau.dense()))
    assert np.array_equal(dense.dense(), tau.dense())
    assert np.array_equal(contract.decode_dynamics(contract.encode_dynamics(dense)).dense(),
                          tau.dense())
    broken = contract.encode_dynamics(tau)
    broken.data[3] = 0.9          # the default of every row without counts
    assert _kind(contract.decode_dynamics, broken) == "not_normalised"
    broken = contract.encode_dynamics(tau)
    broken.data[-2] = 6 * 4 * 6   # a key out of range
    assert _kind(contract.decode_dynamics, broken) == "bad_value"


def test_an_estimate_of_another_shape_is_refused_in_every_layout():
    pi = np.full((5, 4), 0.25)
    pi[2] = [0.7, 0.1, 0.1, 0.1]
    tau = contract.CompactDynamics.of(np.full((5, 4, 5), 0.2))
    cases = [(contract.decode_policy, contract.encode_policy(pi), (6, 4)),
             (contract.decode_policy, contract.encode_dense_policy(pi), (5, 3)),
             (contract.decode_dynamics, contract.encode_dynamics(tau), (5, 4, 6)),
             (contract.decode_dynamics, contract.encode_dense_dynamics(tau.dense()), (4, 4, 4))]
    for decode, msg, shape in cases:
        with pytest.raises(contract.ContractError, match=re.escape(f"expected {shape}")) as info:
            decode(msg, shape)
        assert info.value.kind == "bad_layout"
        found = decode(msg).shape
        assert found != shape and decode(msg, found).shape == found


def _kind(decode, msg):
    with pytest.raises(contract.ContractError) as info:
        decode(msg)
    return info.value.kind


def test_decode_errors_carry_their_kind():
    msg = contract.encode_mentor_state(1, False, 2)
    msg.data = array.array("q", [1, 0])
    assert _kind(contract.decode_mentor_state, msg) == "bad_layout"
    msg = contract.encode_mentor_state(1, False, 2)
    msg.layout.dim[0].label = "state"
    assert _kind(contract.decode_mentor_state, msg) == "bad_layout"
    msg = contract.encode_experience(1, False, 2, 3)
    msg.data = array.array("q", [1, 2, 2, 3])
    assert _kind(contract.decode_experience, msg) == "bad_value"
    msg = contract.encode_experience(1, False, 2, 3)
    assert _kind(contract.decode_mentor_state, msg) == "bad_layout"
    pi = contract.encode_policy(np.full((4, 4), 0.25))
    assert _kind(lambda m: contract.decode_policy(m, (5, 4)), pi) == "bad_layout"
    pi.data = array.array("d", [4.0] + [float("nan")] * 4)      # the header row
    assert _kind(contract.decode_policy, pi) == "not_finite"
    grid = contract.encode_map(flagworld().walls)
    grid.data = array.array("b", [50] * len(grid.data))
    assert _kind(contract.decode_map, grid) == "bad_value"


def test_map_and_pose_follow_the_grid_convention():
    grid = flagworld()
    msg = contract.encode_map(grid.walls)
    rows, cols = grid.shape
    assert (msg.info.width, msg.info.height, msg.info.resolution) == (cols, rows, 1.0)
    # OccupancyGrid row 0 is the bottom row of the ASCII map
    assert list(msg.data[:cols]) == [100 if w else 0 for w in grid.walls[-1]]
    assert np.array_equal(contract.decode_map(msg), grid.walls)
    for cell in grid.cells:
        pose = contract.encode_pose(cell, rows)
        assert pose.header.frame_id == "map"
        assert pose.pose.position.x == cell[1] + 0.5
        assert pose.pose.position.y == rows - 1 - cell[0] + 0.5
        assert contract.decode_pose(pose, rows) == cell


def test_diagnostics_values_come_back_exactly():
    values = {"T": 200, "converged": False, "pi_error": 0.1 + 0.2, "v": float("nan")}
    [status] = contract.decode_diagnostics(contract.encode_diagnostics("/em", "fit", values))
    assert status["T"] == 200 and status["converged"] is False
    assert status["pi_error"] == 0.1 + 0.2 and np.isnan(status["v"])
    assert (status["name"], status["message"], status["level"]) == ("/em", "fit", 0)


def test_every_topic_is_relative_with_explicit_qos():
    for name, topic in contract.TOPICS.items():
        assert not name.startswith("/") and topic.name == name
        assert topic.qos.depth >= 1


def test_run_config_json_round_trip():
    run = RunConfig(ProtocolConfig(t_max=400, seed=7), model="factored", mode="free", rate=50.0)
    assert RunConfig.from_json(run.to_json()) == run
    assert run.parameters()["refit_every"] == 200 and run.parameters()["seed"] == 7


def test_encoded_messages_share_no_fields():
    first = contract.encode_mentor_state(0, True, 1)
    second = contract.encode_mentor_state(1, False, 2)
    first.layout.dim[0].label = "changed"
    assert second.layout.dim[0].label == contract.MENTOR_STATE_LABEL
    a, b = contract.encode_experience(0, True, 1, -1), contract.encode_experience(1, False, 2, 3)
    a.layout.dim[0].size = 9
    assert b.layout.dim[0].size == 4


@pytest.mark.parametrize("decode,label,size", [
    (contract.decode_mentor_state, contract.MENTOR_STATE_LABEL, 4),
    (contract.decode_mentor_state, contract.MENTOR_STATE_LABEL, 0),
    (contract.decode_experience, contract.EXPERIENCE_LABEL, 5),
    (contract.decode_experience, contract.EXPERIENCE_LABEL, 3),
])
def test_a_stream_message_of_another_size_is_a_layout_error(decode, label, size):
    """Right label, a self-consistent layout, the wrong number of values: refused by its size
    before anything is unpacked."""
    msg = Int64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=size)]
    msg.data = array.array("q", range(size))
    with pytest.raises(contract.ContractError) as error:
        decode(msg)
    assert error.value.kind == "bad_layout" and f"{size} values" in str(error.value)
