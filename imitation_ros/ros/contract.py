"""The topic contract on the ROS side: message types, QoS profiles and encoders.

Topic names, layouts, the decoders and the plain values they return are ROS-free and live in
:mod:`imitation_ros.messages`; this module adds what needs the message packages and rclpy, and
re-exports the decoders, so a node reads the whole contract from here. Types come from
common_interfaces only. Importing this module needs no ``rclpy.init``.
"""

from __future__ import annotations

import array
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA, Float64MultiArray, Int64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from imitation_ros import messages
from imitation_ros.experiments.policy_view import TRAIL_COLOURS, PolicyView
from imitation_ros.messages import (
    COMPACT_DYNAMICS_LABELS,
    COMPACT_POLICY_LABELS,
    DYNAMICS_LABELS,
    EXPERIENCE_LABEL,
    FRAME_ID,
    FREE,
    MENTOR_STATE_LABEL,
    OCCUPIED,
    POLICY_LABELS,
    CompactDynamics,
    CompactPolicy,
    ContractError,
    Experience,
    MentorState,
    ObservationFrame,
    decode_diagnostics,
    decode_dynamics,
    decode_experience,
    decode_map,
    decode_mentor_state,
    decode_observation,
    decode_policy,
    decode_pose,
    format_value,
    parse_value,
    strides,
)

__all__ = ["CompactDynamics", "CompactPolicy", "ContractError", "Experience", "MentorState",
           "Topic", "TOPICS", "decode_diagnostics", "decode_dynamics", "decode_experience",
           "decode_map", "decode_mentor_state", "decode_observation", "decode_policy",
           "decode_pose", "encode_observation",
           "encode_dense_dynamics", "encode_dense_policy", "encode_diagnostics",
           "encode_dynamics", "encode_experience", "encode_map", "encode_mentor_state",
           "encode_policy", "encode_policy_markers", "encode_pose", "parse_value"]

#: QoS profiles (explicit, so a recorder can store what the publishers offer).
MAP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The learning streams: reliable, with a depth that loses nothing at the simulators' rates.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: Reliable, as RViz's and Foxglove's pose displays subscribe by default (a best-effort
#: publisher matches no reliable subscriber).
POSE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: The latest estimate: a late subscriber still gets it.
ESTIMATE_QOS = MAP_QOS
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
#: The latest picture, latched like the estimate it shows: RViz's default (reliable, volatile)
#: takes it from the next one on, a transient-local subscriber at once.
MARKERS_QOS = MAP_QOS


@dataclass(frozen=True)
class Topic:
    name: str
    msg_type: type
    qos: QoSProfile


MAP = Topic(messages.MAP, OccupancyGrid, MAP_QOS)
MENTOR_STATE = Topic(messages.MENTOR_STATE, Int64MultiArray, STREAM_QOS)
MENTOR_POSE = Topic(messages.MENTOR_POSE, PoseStamped, POSE_QOS)
#: A stream the learner learns from, as reliable as mentor/state.
MENTOR_OBSERVATION = Topic(messages.MENTOR_OBSERVATION, PoseWithCovarianceStamped, STREAM_QOS)
OBSERVER_EXPERIENCE = Topic(messages.OBSERVER_EXPERIENCE, Int64MultiArray, STREAM_QOS)
OBSERVER_POSE = Topic(messages.OBSERVER_POSE, PoseStamped, POSE_QOS)
POLICY = Topic(messages.POLICY, Float64MultiArray, ESTIMATE_QOS)
DYNAMICS = Topic(messages.DYNAMICS, Float64MultiArray, ESTIMATE_QOS)
DIAGNOSTICS = Topic(messages.DIAGNOSTICS, DiagnosticArray, DIAGNOSTICS_QOS)
MENTOR_DIAGNOSTICS = Topic(messages.MENTOR_DIAGNOSTICS, DiagnosticArray, DIAGNOSTICS_QOS)
OBSERVER_DIAGNOSTICS = Topic(messages.OBSERVER_DIAGNOSTICS, DiagnosticArray, DIAGNOSTICS_QOS)
#: Not in TOPICS: the visualizer derives it from them (`imitation-ros bag plot` draws it again).
POLICY_MARKERS = Topic(messages.POLICY_MARKERS, MarkerArray, MARKERS_QOS)

#: Every topic of a run, by name (what a recorder records).
TOPICS = {t.name: t for t in (MAP, MENTOR_STATE, MENTOR_POSE, MENTOR_OBSERVATION,
                              OBSERVER_EXPERIENCE, OBSERVER_POSE, POLICY, DYNAMICS, DIAGNOSTICS,
                              MENTOR_DIAGNOSTICS, OBSERVER_DIAGNOSTICS)}


def _dims(labels, sizes) -> list[MultiArrayDimension]:
    return [MultiArrayDimension(label=label, size=int(size), stride=stride)
            for label, size, stride in zip(labels, sizes, strides(sizes))]


def encode_mentor_state(step: int, episode_start: bool, state: int) -> Int64MultiArray:
    msg = Int64MultiArray()
    msg.layout.dim = _dims([MENTOR_STATE_LABEL], [3])   # fresh: messages must not share fields
    msg.data = array.array("q", (step, int(episode_start), state))
    return msg


def encode_experience(step: int, episode_start: bool, state: int, action: int) -> Int64MultiArray:
    msg = Int64MultiArray()
    msg.layout.dim = _dims([EXPERIENCE_LABEL], [4])
    msg.data = array.array("q", (step, int(episode_start), state, -1 if episode_start else action))
    return msg


def _encode_float_array(values: np.ndarray, labels) -> Float64MultiArray:
    values = np.ascontiguousarray(values, dtype=np.float64)
    if values.ndim != len(labels):
        raise ValueError(f"expected a {len(labels)}-d array, got shape {values.shape}")
    msg = Float64MultiArray()
    msg.layout.dim = _dims(labels, values.shape)
    data = array.array("d")
    data.frombytes(values.tobytes())
    msg.data = data
    return msg


def encode_policy(pi_hat: np.ndarray | CompactPolicy) -> Float64MultiArray:
    """pi_hat ([S, A], or compact) in the compact layout: the header row (S, the default row),
    then (state, row) for each listed state (``messages.COMPACT_POLICY_LABELS``)."""
    policy = CompactPolicy.of(pi_hat)
    table = np.empty((len(policy.states) + 1, policy.n_actions + 1))
    table[0, 0], table[0, 1:] = policy.n_states, policy.default
    table[1:, 0], table[1:, 1:] = policy.states, policy.rows
    return _encode_float_array(table, COMPACT_POLICY_LABELS)


def encode_dense_policy(pi_hat: np.ndarray) -> Float64MultiArray:
    """pi_hat [S, A] row-major: the layout of earlier bags, which the decoders still take."""
    return _encode_float_array(pi_hat, POLICY_LABELS)


def encode_dynamics(tau_hat) -> Float64MultiArray:
    """tau_hat (the learner's sparse estimate, a CompactDynamics or a dense [contexts, actions,
    outcomes] array; states unfactored, locations factored) in the compact layout
    (``messages.COMPACT_DYNAMICS_LABELS``)."""
    tau = CompactDynamics.of(tau_hat)
    table = np.empty((2 + len(tau.row_ids) + len(tau.keys), 2))
    table[0] = tau.n_contexts, tau.n_actions
    table[1] = len(tau.row_ids), tau.default
    rows = slice(2, 2 + len(tau.row_ids))
    table[rows, 0], table[rows, 1] = tau.row_ids, tau.row_defaults
    table[rows.stop:, 0], table[rows.stop:, 1] = tau.keys, tau.values
    return _encode_float_array(table, COMPACT_DYNAMICS_LABELS)


def encode_dense_dynamics(tau_hat: np.ndarray) -> Float64MultiArray:
    """tau_hat [contexts, actions, outcomes] row-major: the layout of earlier bags."""
    return _encode_float_array(tau_hat, DYNAMICS_LABELS)


def encode_map(walls: np.ndarray, stamp=None) -> OccupancyGrid:
    """The map (bool walls [rows, cols], row 0 the top row) as an OccupancyGrid whose origin is
    the lower-left corner, 1 m per cell."""
    walls = np.asarray(walls, dtype=bool)
    rows, cols = walls.shape
    msg = OccupancyGrid()
    msg.header.frame_id = FRAME_ID
    if stamp is not None:
        msg.header.stamp = stamp
    msg.info.resolution = 1.0
    msg.info.width, msg.info.height = cols, rows
    msg.info.origin.orientation.w = 1.0
    # OccupancyGrid rows run upwards from the origin: flip the ASCII rows
    cells = np.where(walls[::-1], OCCUPIED, FREE).astype(np.int8)
    data = array.array("b")
    data.frombytes(cells.tobytes())
    msg.data = data
    return msg


def encode_pose(cell: tuple[int, int], n_rows: int, stamp=None) -> PoseStamped:
    """The centre of grid cell (row, col) in the ``map`` frame."""
    msg = PoseStamped()
    msg.header.frame_id = FRAME_ID
    if stamp is not None:
        msg.header.stamp = stamp
    msg.pose.position.x, msg.pose.position.y = messages.cell_centre(cell, n_rows)
    msg.pose.orientation.w = 1.0
    return msg


def encode_observation(frame: ObservationFrame, period: float) -> PoseWithCovarianceStamped:
    """A mentor/observation frame as the contract lays it out (``messages.observation_fields``:
    the stamp is the step clock, not the wall clock)."""
    fields = messages.observation_fields(frame, period)
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = FRAME_ID
    msg.header.stamp = Time(sec=fields["stamp_ns"] // 10 ** 9,
                            nanosec=fields["stamp_ns"] % 10 ** 9)
    position = msg.pose.pose.position
    position.x, position.y, position.z = fields["x"], fields["y"], fields["z"]
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance = array.array("d", fields["covariance"])
    return msg


def encode_diagnostics(name: str, message: str, values: dict, level=DiagnosticStatus.OK,
                       stamp=None, hardware_id: str = "") -> DiagnosticArray:
    """One status with ``values`` as key/value pairs (floats written exactly)."""
    msg = DiagnosticArray()
    if stamp is not None:
        msg.header.stamp = stamp
    status = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=key, value=format_value(v)) for key, v in values.items()]
    msg.status = [status]
    return msg


#: Marker sizes (m): an arrow's shaft and head diameters and head length, a trail's width; the
#: heights keep the arrows above the map, the trails above them, each trail at its own.
ARROW_SCALE = (0.08, 0.2, 0.2)
TRAIL_WIDTH = 0.08
ARROW_Z, TRAIL_Z, TRAIL_Z_STEP = 0.05, 0.1, 0.02
#: The namespaces of the policy's arrows (id = location) and of each trail (id = piece).
ARROWS_NS = "policy"


def trail_namespace(who: str) -> str:
    return f"{who}_trail"


def encode_policy_markers(view: PolicyView, stamp=None) -> MarkerArray:
    """A :class:`~imitation_ros.experiments.policy_view.PolicyView` as markers in ``map``: a
    DELETEALL first, so each array replaces the whole picture (trail pieces that are gone go
    too), then one ARROW per open cell (namespace ``policy``, id = location, from tail to head)
    and one LINE_STRIP per piece of each trail (``mentor_trail``, ``observer_trail``)."""
    def marker(ns: str, marker_id: int, kind: int, colour, points, z: float) -> Marker:
        out = Marker(ns=ns, id=marker_id, type=kind, action=Marker.ADD,
                     color=ColorRGBA(r=colour[0], g=colour[1], b=colour[2], a=colour[3]),
                     points=[Point(x=float(x), y=float(y), z=z) for x, y in points])
        out.header.frame_id = FRAME_ID
        if stamp is not None:
            out.header.stamp = stamp
        out.pose.orientation.w = 1.0
        return out

    markers = [Marker(action=Marker.DELETEALL)]
    markers[0].header.frame_id = FRAME_ID
    for arrow in view.arrows:
        markers.append(marker(ARROWS_NS, arrow.location, Marker.ARROW, arrow.colour,
                              (arrow.tail, arrow.head), ARROW_Z))
        markers[-1].scale.x, markers[-1].scale.y, markers[-1].scale.z = ARROW_SCALE
    for level, (who, pieces) in enumerate(view.trails.items()):
        for i, piece in enumerate(pieces):
            markers.append(marker(trail_namespace(who), i, Marker.LINE_STRIP,
                                  TRAIL_COLOURS[who], piece, TRAIL_Z + level * TRAIL_Z_STEP))
            markers[-1].scale.x = TRAIL_WIDTH
    return MarkerArray(markers=markers)
