"""The topic contract of imitation_ros without ROS: topic names, message layouts, the plain
values the learner takes, and the decoders.

A decoder takes any object shaped like the ROS message (an rclpy message, or one decoded from a
bag's own schema by ``mcap_ros2``), checks its layout and returns plain values, or raises
:class:`ContractError` whose ``kind`` says what was wrong (``bad_layout``: the layout, labels or
length do not follow the contract; ``bad_value``: a field holds a value the contract does not
allow; for the estimates ``not_finite``, ``negative`` or ``not_normalised``: not probability
distributions over the last axis). The message types, QoS profiles and encoders are in
:mod:`imitation_ros.ros.contract`. Nothing here imports rclpy or a message package.

State encoding: ``state = location * 2**n_flags + flag_mask`` (location = open-cell index,
row-major; bit i = flag i picked, flags numbered row-major); actions 0..3 = N, E, S, W.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

FRAME_ID = "map"
#: OccupancyGrid cell values.
OCCUPIED, FREE = 100, 0
#: DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3

#: Topic names (relative, so namespaces and remapping apply).
MAP = "map"
MENTOR_STATE = "mentor/state"
MENTOR_POSE = "mentor/pose"
#: What a sensor reports of the mentor (mentor_tracker, or any tracker remapped in).
MENTOR_OBSERVATION = "mentor/observation"
OBSERVER_EXPERIENCE = "observer/experience"
OBSERVER_POSE = "observer/pose"
POLICY = "learner/policy"
DYNAMICS = "learner/dynamics"
DIAGNOSTICS = "learner/diagnostics"
#: The simulators' own status: what they rejected on learner/policy.
MENTOR_DIAGNOSTICS = "mentor/diagnostics"
OBSERVER_DIAGNOSTICS = "observer/diagnostics"
#: The visualizer's picture of the run (derived from the run's topics, so not recorded).
POLICY_MARKERS = "learner/policy_markers"
#: Every topic of a run (what a recorder records).
TOPIC_NAMES = (MAP, MENTOR_STATE, MENTOR_POSE, MENTOR_OBSERVATION, OBSERVER_EXPERIENCE,
               OBSERVER_POSE, POLICY, DYNAMICS, DIAGNOSTICS, MENTOR_DIAGNOSTICS,
               OBSERVER_DIAGNOSTICS)
#: The learner's services (std_srvs/Trigger), relative names as the topics'.
REFIT_SERVICE = "learner/refit"
SAVE_CHECKPOINT_SERVICE = "learner/save_checkpoint"
PUBLISH_DYNAMICS_SERVICE = "learner/publish_dynamics"
SERVICE_NAMES = (REFIT_SERVICE, SAVE_CHECKPOINT_SERVICE, PUBLISH_DYNAMICS_SERVICE)

MENTOR_STATE_LABEL = "step,episode_start,state"
EXPERIENCE_LABEL = "step,episode_start,state,action"
#: learner/policy, dense (what earlier bags hold; still decoded): pi_hat [S, A] row-major.
POLICY_LABELS = ("states", "actions")
#: learner/policy, compact (what the learner publishes): a (K + 1) x (A + 1) matrix. Row 0 is
#: (S, the distribution of every state not listed), row i >= 1 (a state, pi_hat at it), the
#: states strictly increasing: 8 (K + 1)(A + 1) bytes, K the states whose row differs from the
#: default (docs/scale.md).
COMPACT_POLICY_LABELS = ("rows", "state,actions")
#: How far from 1 a distribution in learner/policy or learner/dynamics may sum (rounding only).
NORMALISED_TOL = 1e-6
#: learner/dynamics, dense (earlier bags; still decoded): tau [C, A, O] row-major.
DYNAMICS_LABELS = ("contexts", "actions", "outcomes")
#: learner/dynamics, compact (what the learner publishes): an N x 2 matrix of (index,
#: probability) pairs. Row 0 is (C, A) (O = C outcomes); row 1 (R, the probability of each
#: outcome of a (context, action) row not listed below); then R rows (c * A + a, the probability
#: of each outcome of row (c, a) not listed below), then (key = (c * A + a) * O + o, tau(o | c,
#: a)) for each listed outcome; row indices and keys strictly increasing (docs/scale.md).
COMPACT_DYNAMICS_LABELS = ("entries", "index,probability")


class ContractError(ValueError):
    """A message that does not follow the contract; ``kind`` names the problem's class."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


class MentorState(NamedTuple):
    """One mentor/state message: the mentor's state at ``step``."""

    step: int
    episode_start: bool
    state: int


class Experience(NamedTuple):
    """One observer/experience message: the state reached at ``step`` and the action, taken at
    the previous step, that led to it (-1 on an episode start)."""

    step: int
    episode_start: bool
    state: int
    action: int


# -- multi-array layouts ------------------------------------------------------------------------
def strides(sizes) -> list[int]:
    """Row-major strides in the MultiArrayLayout sense: dim i's stride = prod(sizes[i:])."""
    strides, total = [], 1
    for size in reversed(sizes):
        total *= int(size)
        strides.append(total)
    return strides[::-1]


def _check_dims(msg, labels, what: str) -> tuple[int, ...]:
    """The sizes of a multi-array whose layout must be ``labels`` with row-major strides."""
    dims = msg.layout.dim
    if [d.label for d in dims] != list(labels):
        raise ContractError("bad_layout", f"{what}: dim labels {[d.label for d in dims]}, "
                                          f"expected {list(labels)}")
    sizes = tuple(int(d.size) for d in dims)
    expected = strides(sizes)
    if [d.stride for d in dims] != expected or msg.layout.data_offset != 0:
        raise ContractError("bad_layout", f"{what}: strides/offset are not row-major "
                                          f"{expected} with offset 0")
    if len(msg.data) != math.prod(sizes):
        raise ContractError("bad_layout", f"{what}: {len(msg.data)} values, the layout says "
                                          f"{math.prod(sizes)}")
    return sizes


def _flag(value: int, what: str) -> bool:
    if value not in (0, 1):
        raise ContractError("bad_value", f"{what}: episode_start must be 0 or 1, got {value}")
    return bool(value)


def _check_values(msg, label: str, n_values: int, what: str) -> None:
    """A stream message's one labelled dimension, holding exactly ``n_values`` values: checked
    before the values are unpacked, so a self-consistent message of another size is a layout
    error, not a crash."""
    (size,) = _check_dims(msg, [label], what)
    if size != n_values:
        raise ContractError("bad_layout", f"{what}: {size} values, the contract says "
                                          f"{n_values} ({label})")


def decode_mentor_state(msg) -> MentorState:
    _check_values(msg, MENTOR_STATE_LABEL, 3, MENTOR_STATE)
    step, start, state = msg.data
    return MentorState(int(step), _flag(start, MENTOR_STATE), int(state))


def decode_experience(msg) -> Experience:
    _check_values(msg, EXPERIENCE_LABEL, 4, OBSERVER_EXPERIENCE)
    step, start, state, action = msg.data
    return Experience(int(step), _flag(start, OBSERVER_EXPERIENCE), int(state), int(action))


def _check_shape(what: str, found: tuple, expected) -> None:
    """A decoded array must have the shape the caller expects, if it gave one."""
    if expected is not None and tuple(found) != tuple(expected):
        raise ContractError("bad_layout", f"{what}: shape {tuple(found)}, expected "
                                          f"{tuple(expected)}")


def _decode_float_array(msg, labels, what: str, shape=None) -> np.ndarray:
    sizes = _check_dims(msg, labels, what)
    _check_shape(what, sizes, shape)
    values = np.array(msg.data, dtype=np.float64).reshape(sizes)
    _check_distributions(values, what)
    return values


@dataclass(frozen=True, eq=False)
class CompactPolicy:
    """An [S, A] policy as its listed rows and one row for every other state: ``states``
    (sorted int64 [K]), ``rows`` ([K, A]: the policy at them) and ``default`` ([A]). What
    learner/policy carries and its decoder returns; :meth:`dense` is the full array. Two are
    equal when their parts are, bit for bit."""

    n_states: int
    default: np.ndarray
    states: np.ndarray
    rows: np.ndarray

    def __eq__(self, other) -> bool:
        return isinstance(other, CompactPolicy) and self.n_states == other.n_states and all(
            np.array_equal(getattr(self, name), getattr(other, name), equal_nan=True)
            for name in ("default", "states", "rows"))

    __hash__ = None

    @property
    def n_actions(self) -> int:
        return len(self.default)

    @property
    def shape(self) -> tuple[int, int]:
        return self.n_states, self.n_actions

    @classmethod
    def uniform(cls, n_states: int, n_actions: int) -> "CompactPolicy":
        return cls(n_states, np.full(n_actions, 1.0 / n_actions), np.zeros(0, dtype=np.int64),
                   np.zeros((0, n_actions)))

    @classmethod
    def of(cls, policy) -> "CompactPolicy":
        """``policy`` itself if compact, else the dense [S, A] array with every row that is
        not uniform (1/A, bit for bit) listed: the same policy exactly, in O(S x A)."""
        if isinstance(policy, CompactPolicy):
            return policy
        policy = np.asarray(policy, dtype=np.float64)
        n_states, n_actions = policy.shape
        default = np.full(n_actions, 1.0 / n_actions)
        states = np.flatnonzero((policy != default).any(axis=1))
        return cls(n_states, default, states, policy[states])

    def rows_at(self, states) -> np.ndarray:
        """The policy's rows [len(states), A] at ``states``."""
        states = np.asarray(states, dtype=np.int64)
        out = np.repeat(self.default[None], len(states), axis=0)
        if len(self.states):
            at = np.minimum(np.searchsorted(self.states, states), len(self.states) - 1)
            listed = self.states[at] == states
            out[listed] = self.rows[at[listed]]
        return out

    def dense(self) -> np.ndarray:
        out = np.repeat(self.default[None], self.n_states, axis=0)
        out[self.states] = self.rows
        return out

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        """numpy's view of it is the dense array (``np.asarray``, ``np.array_equal``)."""
        return self.dense() if dtype is None else self.dense().astype(dtype)


def _check_distributions(values: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(values)):
        raise ContractError("not_finite", f"{what}: probabilities must be finite")
    if np.any(values < 0):
        raise ContractError("negative", f"{what}: probabilities must be >= 0")
    if values.size and not np.allclose(values.sum(axis=-1), 1.0, rtol=0.0, atol=NORMALISED_TOL):
        raise ContractError("not_normalised", f"{what}: the distributions over the last axis "
                                              "must sum to 1")


def _decode_compact_policy(msg) -> CompactPolicy:
    n_rows, width = _check_dims(msg, COMPACT_POLICY_LABELS, POLICY)
    if n_rows < 1 or width < 2:
        raise ContractError("bad_layout", f"{POLICY}: {n_rows} x {width}: no header row or no "
                                          "action")
    values = np.array(msg.data, dtype=np.float64).reshape(n_rows, width)
    header, states = values[0, 0], values[1:, 0]
    if not (np.isfinite(header) and header == int(header) and n_rows - 1 <= header <= 2 ** 53):
        raise ContractError("bad_value", f"{POLICY}: the number of states must be an integer "
                                         f">= the {n_rows - 1} listed, got {header}")
    n_states = int(header)
    if not (np.all(np.isfinite(states)) and np.all(states == np.floor(states)) and
            np.all(states >= 0) and np.all(states < n_states) and np.all(np.diff(states) > 0)):
        raise ContractError("bad_value", f"{POLICY}: the listed states must be integers in "
                                         f"[0, {n_states}), strictly increasing")
    _check_distributions(values[:, 1:], POLICY)
    return CompactPolicy(n_states, values[0, 1:], states.astype(np.int64), values[1:, 1:])


def decode_policy(msg, shape: tuple[int, int] | None = None) -> CompactPolicy:
    """learner/policy in either layout (compact, or the dense one of earlier bags), of
    ``shape`` (S, A) if given."""
    if [d.label for d in msg.layout.dim] == list(POLICY_LABELS):
        policy = CompactPolicy.of(_decode_float_array(msg, POLICY_LABELS, POLICY))
    else:
        policy = _decode_compact_policy(msg)
    _check_shape(POLICY, policy.shape, shape)
    return policy


@dataclass(frozen=True, eq=False)
class CompactDynamics:
    """tau [C, A, O] (O = C) as what differs from one default: ``default`` for every outcome
    of a row not in ``row_ids``, ``row_defaults`` for the unlisted outcomes of those rows,
    ``values`` at ``keys``. What learner/dynamics carries and its decoder returns."""

    n_contexts: int
    n_actions: int
    default: float
    row_ids: np.ndarray
    row_defaults: np.ndarray
    keys: np.ndarray
    values: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.n_contexts, self.n_actions, self.n_contexts

    @classmethod
    def of(cls, tau) -> "CompactDynamics":
        """``tau`` itself if compact; else from anything with ``n_contexts``, ``n_actions``,
        ``keys``, ``values`` and a per-row ``default`` [C, A] (the learner's estimate), or a
        dense [C, A, C] array: the same dynamics exactly."""
        if isinstance(tau, CompactDynamics):
            return tau
        if isinstance(tau, np.ndarray) or not hasattr(tau, "keys"):
            dense = np.asarray(tau, dtype=np.float64)
            C, A, O = dense.shape
            if O != C:
                raise ValueError(f"{C} contexts but {O} outcomes")
            flat = dense.reshape(C * A, O)
            row_default = flat[:, 0].copy()
            keys = np.flatnonzero((flat != row_default[:, None]).ravel())
            return cls._from_rows(C, A, row_default, keys, dense.ravel()[keys])
        return cls._from_rows(tau.n_contexts, tau.n_actions, np.asarray(tau.default).ravel(),
                              np.asarray(tau.keys, dtype=np.int64),
                              np.asarray(tau.values, dtype=np.float64))

    @classmethod
    def _from_rows(cls, n_contexts, n_actions, row_default, keys, values) -> "CompactDynamics":
        n_outcomes = n_contexts
        with_keys = np.zeros(len(row_default), dtype=bool)
        with_keys[keys // n_outcomes] = True
        # the rows without listed outcomes share one default (the prior's); take it from one
        plain = np.flatnonzero(~with_keys)
        default = float(row_default[plain[0]] if len(plain) else row_default[0])
        row_ids = np.flatnonzero(row_default != default)
        return cls(n_contexts, n_actions, default, row_ids, row_default[row_ids], keys, values)

    def dense(self) -> np.ndarray:
        C, A = self.n_contexts, self.n_actions
        out = np.full((C * A, C), self.default)
        out[self.row_ids] = self.row_defaults[:, None]
        out.reshape(-1)[self.keys] = self.values
        return out.reshape(C, A, C)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return self.dense() if dtype is None else self.dense().astype(dtype)

    def __eq__(self, other) -> bool:
        return isinstance(other, CompactDynamics) and self.shape == other.shape and \
            self.default == other.default and all(
                np.array_equal(getattr(self, name), getattr(other, name))
                for name in ("row_ids", "row_defaults", "keys", "values"))

    __hash__ = None


def _decode_compact_dynamics(msg) -> CompactDynamics:
    n_rows, width = _check_dims(msg, COMPACT_DYNAMICS_LABELS, DYNAMICS)
    if n_rows < 2 or width != 2:
        raise ContractError("bad_layout", f"{DYNAMICS}: {n_rows} x {width}, expected at least "
                                          "2 x 2")
    table = np.array(msg.data, dtype=np.float64).reshape(n_rows, 2)
    (C, A), (R, default) = table[0], table[1]
    if not all(np.isfinite(x) and x == int(x) and 1 <= x <= 2 ** 31 for x in (C, A)) or \
            not (np.isfinite(R) and R == int(R) and 0 <= R <= n_rows - 2):
        raise ContractError("bad_value", f"{DYNAMICS}: the header must be C, A >= 1 and a row "
                                         "count that fits")
    C, A, R = int(C), int(A), int(R)
    rows, keys = table[2:2 + R], table[2 + R:]

    def indices(column, limit, what) -> np.ndarray:
        if not (np.all(np.isfinite(column)) and np.all(column == np.floor(column)) and
                np.all(column >= 0) and np.all(column < limit) and np.all(np.diff(column) > 0)):
            raise ContractError("bad_value", f"{DYNAMICS}: the {what} must be integers in "
                                             f"[0, {limit}), strictly increasing")
        return column.astype(np.int64)

    row_ids = indices(rows[:, 0], C * A, "row indices")
    key_ids = indices(keys[:, 0], C * A * C, "keys")
    probabilities = np.concatenate([[default], rows[:, 1], keys[:, 1]])
    if not np.all(np.isfinite(probabilities)):
        raise ContractError("not_finite", f"{DYNAMICS}: probabilities must be finite")
    if np.any(probabilities < 0):
        raise ContractError("negative", f"{DYNAMICS}: probabilities must be >= 0")
    dynamics = CompactDynamics(C, A, float(default), row_ids, rows[:, 1], key_ids, keys[:, 1])
    row_default = np.full(C * A, dynamics.default)
    row_default[row_ids] = dynamics.row_defaults
    of_row = key_ids // C
    listed = np.bincount(of_row, minlength=C * A)
    totals = np.bincount(of_row, weights=dynamics.values, minlength=C * A) + \
        (C - listed) * row_default
    if not np.allclose(totals, 1.0, rtol=0.0, atol=NORMALISED_TOL):
        raise ContractError("not_normalised", f"{DYNAMICS}: the distributions over the "
                                              "outcomes must sum to 1")
    return dynamics


def decode_dynamics(msg, shape: tuple[int, int, int] | None = None) -> CompactDynamics:
    """learner/dynamics in either layout (compact, or the dense one of earlier bags), of
    ``shape`` (C, A, O) if given."""
    if [d.label for d in msg.layout.dim] == list(DYNAMICS_LABELS):
        dense = _decode_float_array(msg, DYNAMICS_LABELS, DYNAMICS)
        if dense.shape[0] != dense.shape[2]:
            raise ContractError("bad_layout", f"{DYNAMICS}: {dense.shape[0]} contexts but "
                                              f"{dense.shape[2]} outcomes")
        dynamics = CompactDynamics.of(dense)
    else:
        dynamics = _decode_compact_dynamics(msg)
    _check_shape(DYNAMICS, dynamics.shape, shape)
    return dynamics


def decode_map(msg) -> np.ndarray:
    """bool walls [rows, cols] with row 0 the top row."""
    rows, cols = int(msg.info.height), int(msg.info.width)
    if len(msg.data) != rows * cols or rows == 0 or cols == 0:
        raise ContractError("bad_layout", f"{MAP}: {len(msg.data)} cells for a "
                                          f"{rows} x {cols} grid")
    cells = np.asarray(msg.data, dtype=np.int64).reshape(rows, cols)[::-1]
    if not np.all((cells == OCCUPIED) | (cells == FREE)):
        raise ContractError("bad_value", f"{MAP}: cells must be {OCCUPIED} (wall) or "
                                         f"{FREE} (free)")
    return cells == OCCUPIED


def cell_centre(cell: tuple[int, int], n_rows: int) -> tuple[float, float]:
    """The centre (x, y) of grid cell (row, col) in the ``map`` frame: 1 m cells, the origin at
    the lower-left corner, row 0 the top row (where the pose topics put an agent)."""
    return cell[1] + 0.5, n_rows - 1 - cell[0] + 0.5


def decode_pose(msg, n_rows: int) -> tuple[int, int]:
    """The grid cell (row, col) of a pose."""
    if msg.header.frame_id != FRAME_ID:
        raise ContractError("bad_layout", f"pose: frame {msg.header.frame_id!r}, expected "
                                          f"{FRAME_ID!r}")
    return n_rows - 1 - math.floor(msg.pose.position.y), math.floor(msg.pose.position.x)


# -- mentor/observation: geometry_msgs/PoseWithCovarianceStamped ---------------------------------
#: The contract of one frame (what :func:`observation_fields` writes and
#: :func:`decode_observation` reads; the learner reads nothing else of the message):
#:
#: - ``header.frame_id``: ``map``; ``header.stamp``: the frame's step on the step clock,
#:   ``step x observation_period`` (a frame's step is its stamp / observation_period, rounded);
#: - ``pose.pose.position.x``, ``.y``: where the mentor was seen, in ``map`` coordinates (1 m
#:   cells, origin at the map's lower-left corner: :func:`cell_centre`); a cell sensor reports
#:   the centre of the cell it saw; ``orientation`` the identity (not read);
#: - ``pose.covariance`` (6 x 6, row-major over x, y, z, roll, pitch, yaw): entries 0, 1, 6, 7
#:   are the x/y covariance: a pose sensor's sigma^2 I, a cell sensor's the spread of a position
#:   within the cell (CELL_VARIANCE on the diagonal); the others 0;
#: - ``pose.pose.position.z``: the flag set seen (bit i = flag i held) by a sensor that sees the
#:   flags (``exact``, ``cell``); 0 from one that does not (read only by a learner whose
#:   observation model sees flags);
#: - a frame the sensor missed is still published, as **not detected**: x and y variances
#:   +inf (no information, a flat likelihood) and the position NaN. It keeps the step in the
#:   chain (and completes a phase in sync mode); a step with no frame at all is missing too.
CELL_VARIANCE = 1.0 / 12.0
#: Covariance indices of x/y in the 6 x 6 matrix: xx, xy, yx, yy.
XY_COVARIANCE = (0, 1, 6, 7)


class ObservationFrame(NamedTuple):
    """One mentor/observation frame as plain values: its step, the position (None: not
    detected), its x/y covariance (xx, xy, yx, yy; None when not detected) and ``z`` (the flag
    set of a sensor that sees flags)."""

    step: int
    position: tuple[float, float] | None
    covariance: tuple[float, float, float, float] | None = None
    z: float = 0.0


def _period_ns(period: float) -> int:
    period_ns = round(period * 1e9)
    if period_ns < 1:
        raise ValueError(f"observation_period must be at least 1 ns, got {period!r}")
    return period_ns


def observation_fields(frame: ObservationFrame, period: float) -> dict:
    """The message fields of ``frame``: ``stamp_ns``, ``x``, ``y``, ``z`` and ``covariance``
    (the 36 values); the ROS encoder (``ros/contract.py``) copies them into the message."""
    covariance = [0.0] * 36
    if frame.position is None:
        x = y = math.nan
        covariance[XY_COVARIANCE[0]] = covariance[XY_COVARIANCE[3]] = math.inf
    else:
        x, y = frame.position
        for index, value in zip(XY_COVARIANCE, frame.covariance or (0.0,) * 4):
            covariance[index] = float(value)
    return {"stamp_ns": int(frame.step) * _period_ns(period), "x": float(x), "y": float(y),
            "z": float(frame.z), "covariance": covariance}


def decode_observation(msg, period: float) -> ObservationFrame:
    """A mentor/observation message (any PoseWithCovarianceStamped in ``map``) as a frame."""
    if msg.header.frame_id != FRAME_ID:
        raise ContractError("bad_layout", f"{MENTOR_OBSERVATION}: frame "
                                          f"{msg.header.frame_id!r}, expected {FRAME_ID!r}")
    values = list(msg.pose.covariance)
    if len(values) != 36:
        raise ContractError("bad_layout", f"{MENTOR_OBSERVATION}: {len(values)} covariance "
                                          "values, expected 36")
    stamp_ns = int(msg.header.stamp.sec) * 10 ** 9 + int(msg.header.stamp.nanosec)
    period_ns = _period_ns(period)
    step = (stamp_ns + period_ns // 2) // period_ns
    xx, xy, yx, yy = (float(values[i]) for i in XY_COVARIANCE)
    if xx == math.inf and yy == math.inf:
        return ObservationFrame(step, None)
    position = msg.pose.pose.position
    x, y, z = float(position.x), float(position.y), float(position.z)
    if not all(math.isfinite(v) for v in (x, y, z, xx, xy, yx, yy)):
        raise ContractError("bad_value", f"{MENTOR_OBSERVATION}: the position and the x/y "
                                         "covariance must be finite (or the variances +inf: "
                                         "not detected)")
    return ObservationFrame(step, (x, y), (xx, xy, yx, yy), z)


def format_value(value) -> str:
    """A diagnostic value as text; repr keeps every bit of a float, so a reader gets the
    exact number back."""
    # (bool before int: a bool is an int) of a float, so a reader gets the exact number back
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def parse_value(text: str):
    """A diagnostic value back as bool, int, float or (otherwise) str."""
    if text in ("true", "false"):
        return text == "true"
    for parse in (int, float):
        try:
            return parse(text)
        except ValueError:
            pass
    return text


def decode_diagnostics(msg) -> list[dict]:
    """One dict per status: ``name``, ``message``, ``level`` and its parsed values."""
    out = []
    for status in msg.status:
        entry = {key.key: parse_value(key.value) for key in status.values}
        entry.update(name=status.name, message=status.message, level=int.from_bytes(
            status.level, "little") if isinstance(status.level, bytes) else int(status.level))
        out.append(entry)
    return out
