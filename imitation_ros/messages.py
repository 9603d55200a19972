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
TOPIC_NAMES = (MAP, MENTOR_STATE, MENTOR_POSE, OBSERVER_EXPERIENCE, OBSERVER_POSE, POLICY,
               DYNAMICS, DIAGNOSTICS, MENTOR_DIAGNOSTICS, OBSERVER_DIAGNOSTICS)
#: The learner's services (std_srvs/Trigger), relative names as the topics'.
REFIT_SERVICE = "learner/refit"
SAVE_CHECKPOINT_SERVICE = "learner/save_checkpoint"
PUBLISH_DYNAMICS_SERVICE = "learner/publish_dynamics"
SERVICE_NAMES = (REFIT_SERVICE, SAVE_CHECKPOINT_SERVICE, PUBLISH_DYNAMICS_SERVICE)

MENTOR_STATE_LABEL = "step,episode_start,state"
EXPERIENCE_LABEL = "step,episode_start,state,action"
POLICY_LABELS = ("states", "actions")
#: How far from 1 a distribution in learner/policy or learner/dynamics may sum (rounding only).
NORMALISED_TOL = 1e-6
DYNAMICS_LABELS = ("contexts", "actions", "outcomes")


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


def _decode_float_array(msg, labels, what: str, shape=None) -> np.ndarray:
    sizes = _check_dims(msg, labels, what)
    if shape is not None and tuple(shape) != sizes:
        raise ContractError("bad_layout", f"{what}: shape {sizes}, expected {tuple(shape)}")
    values = np.array(msg.data, dtype=np.float64).reshape(sizes)
    if not np.all(np.isfinite(values)):
        raise ContractError("not_finite", f"{what}: probabilities must be finite")
    if np.any(values < 0):
        raise ContractError("negative", f"{what}: probabilities must be >= 0")
    if values.size and not np.allclose(values.sum(axis=-1), 1.0, rtol=0.0, atol=NORMALISED_TOL):
        raise ContractError("not_normalised", f"{what}: the distributions over the last axis "
                                              "must sum to 1")
    return values


def decode_policy(msg, shape: tuple[int, int] | None = None) -> np.ndarray:
    return _decode_float_array(msg, POLICY_LABELS, POLICY, shape)


def decode_dynamics(msg,
                    shape: tuple[int, int, int] | None = None) -> np.ndarray:
    return _decode_float_array(msg, DYNAMICS_LABELS, DYNAMICS, shape)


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
