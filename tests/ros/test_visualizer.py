"""The visualizer as a real node over DDS (localhost): the markers it publishes, decoded here, hold
an arrow per open cell for argmax pi_hat at the mentor's current flag set (or the one asked for),
coloured by the confidence, and trails that are the agents' last poses; RViz's default QoS
(reliable, volatile) receives the markers and the simulators' poses."""

import numpy as np
import pytest
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker

from imitation_ros.control.mentor import Mentor
from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.experiments.policy_view import confidence_colour
from imitation_ros.ros import contract
from imitation_ros.ros.monitor import spin_until
from support.ros_support import node_command

pytestmark = pytest.mark.ros
MDP = FlagWorldMDP(flagworld())
N_ROWS = MDP.grid.shape[0]
WAIT = 30.0
#: What RViz's displays subscribe with unless told otherwise.
RVIZ_DEFAULT_QOS = QoSProfile(depth=5)
#: The direction (sign of dx, sign of dy) in ``map`` of the actions N, E, S, W.
DIRECTIONS = {(0, 1): 0, (1, 0): 1, (0, -1): 2, (-1, 0): 3}


def walks(steps: int, seed: int = 5):
    """A mentor's walk of at least ``steps`` steps that ends holding some flags, as
    (step, episode_start, state), and an observer's random walk as (step, episode_start, state,
    action)."""
    rng = np.random.default_rng(seed)
    mentor, mentor_env = Mentor.solve(MDP), GridEnvironment(MDP, rng)
    observer_env = GridEnvironment(MDP, rng)
    mentor_walk = [(0, True, mentor_env.state)]
    observer_walk = [(0, True, observer_env.state, -1)]
    step = 0
    while step < steps or mentor_walk[-1][2] % MDP.n_masks == 0:
        step += 1
        mentor_walk.append((step, False, mentor_env.step(int(mentor.actions[mentor_env.state]))[0]))
        action = int(rng.integers(MDP.n_actions))
        observer_walk.append((step, False, observer_env.step(action)[0], action))
    return mentor_walk, observer_walk


class Scene:
    """The test's side: publishers of the visualizer's inputs and the markers received."""

    def __init__(self, context, executor):
        self.node = Node("visualizer_test", context=context)
        executor.add_node(self.node)
        self.executor = executor
        self.pubs = {topic.name: self.node.create_publisher(topic.msg_type, topic.name, topic.qos)
                     for topic in (contract.MAP, contract.POLICY, contract.MENTOR_STATE,
                                   contract.OBSERVER_EXPERIENCE)}
        self.received = []
        # transient-local, as the markers are published: a subscription matched after the one
        # publication of a change still gets it (RViz's default QoS is checked on the poses)
        self.node.create_subscription(contract.POLICY_MARKERS.msg_type,
                                      contract.POLICY_MARKERS.name, self.received.append,
                                      contract.POLICY_MARKERS.qos)

    def wait_matched(self, alive) -> None:
        """Until the visualizer listens to every input and its markers' publisher is known here
        (the markers come once per change: one sent before that would be missed)."""
        assert spin_until(self.executor, lambda: all(p.get_subscription_count() >= 1
                                                     for p in self.pubs.values()) and
                          self.node.count_publishers(contract.POLICY_MARKERS.name) >= 1,
                          WAIT, alive)

    def publish(self, name: str, msg) -> None:
        self.pubs[name].publish(msg)

    def acked(self) -> None:
        for publisher in self.pubs.values():
            assert publisher.wait_for_all_acked(Duration(seconds=10))

    def wait_until_shown(self, expected, alive) -> None:
        """Spin until the latest markers show ``expected``, then check them (so a failure says
        what differs)."""
        def shown() -> bool:
            try:
                check(picture(self.received[-1]), expected)
            except (AssertionError, IndexError):
                return False
            return True

        spin_until(self.executor, shown, WAIT, alive)
        assert self.received, "no markers arrived"
        check(picture(self.received[-1]), expected)


def picture(markers) -> dict:
    """What the markers show: the arrows (location -> action, colour, centre) and the trails
    (who -> pieces of (x, y)), read from the message fields."""
    first, *rest = markers.markers
    assert first.action == Marker.DELETEALL
    arrows, trails = {}, {}
    for m in rest:
        assert m.header.frame_id == "map" and m.action == Marker.ADD
        points = [(p.x, p.y) for p in m.points]
        if m.ns == "policy":
            assert m.type == Marker.ARROW and len(points) == 2
            (x0, y0), (x1, y1) = points
            action = DIRECTIONS[int(np.sign(x1 - x0)), int(np.sign(y1 - y0))]
            arrows[m.id] = (action, (m.color.r, m.color.g, m.color.b, m.color.a),
                            (round((x0 + x1) / 2, 9), round((y0 + y1) / 2, 9)))
        else:
            assert m.type == Marker.LINE_STRIP
            trails.setdefault(m.ns.removesuffix("_trail"), []).append((m.id, points))
    return {"arrows": arrows,
            "trails": {who: [p for _, p in sorted(pieces)] for who, pieces in trails.items()}}


def expected_picture(pi_hat, flag_mask, trails) -> dict:
    """The picture from pi_hat and the agents' states, by the contract's own pose encoding."""
    def centre(location):
        pose = contract.encode_pose(MDP.grid.cells[location], N_ROWS).pose.position
        return pose.x, pose.y

    arrows = {}
    for location in range(MDP.n_locations):
        row = pi_hat[location * MDP.n_masks + flag_mask]
        colour = confidence_colour(float(row.max()), MDP.n_actions)
        arrows[location] = (int(np.argmax(row)), tuple(np.float32(colour)), centre(location))
    poses = {who: [centre(state // MDP.n_masks) for state in states]
             for who, states in trails.items() if states}
    return {"arrows": arrows, "poses": poses}


def check(got: dict, expected: dict) -> None:
    assert got["arrows"] == expected["arrows"]
    assert {who: [p for piece in pieces for p in piece] for who, pieces in got["trails"].items()} \
        == expected["poses"]
    for pieces in got["trails"].values():
        for piece in pieces:        # a piece steps to the same or a neighbouring cell only
            assert all(abs(a[0] - b[0]) + abs(a[1] - b[1]) <= 1
                       for a, b in zip(piece, piece[1:]))


@pytest.fixture
def scene(ros_context):
    return Scene(*ros_context)


def random_policy(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).dirichlet(np.ones(MDP.n_actions), size=MDP.n_states)


def publish_run(scene, pi_hat, steps: int):
    """The map, pi_hat, a policy that breaks the contract (left out: the last good one stays)
    and the agents' walks; the walks."""
    scene.publish(contract.MAP.name, contract.encode_map(MDP.grid.walls))
    scene.publish(contract.POLICY.name, contract.encode_policy(pi_hat))
    # (the policy topic keeps one message: the good one must arrive before the bad one)
    scene.acked()
    unnormalised = contract.encode_policy(pi_hat)
    table = np.asarray(unnormalised.data).reshape(-1, pi_hat.shape[1] + 1)
    table[:, 1:] = 0.5          # (the states column kept: only the rows break the contract)
    scene.publish(contract.POLICY.name, Float64MultiArray(layout=unnormalised.layout,
                                                          data=table.ravel().tolist()))
    mentor_walk, observer_walk = walks(steps)
    for (step, start, state), experience in zip(mentor_walk, observer_walk):
        scene.publish(contract.MENTOR_STATE.name, contract.encode_mentor_state(step, start, state))
        scene.publish(contract.OBSERVER_EXPERIENCE.name, contract.encode_experience(*experience))
    scene.acked()
    return mentor_walk, observer_walk


def test_markers_show_argmax_at_the_mentors_flags_and_the_trails(scene, nodes):
    trail = 12
    nodes.start("visualizer", node_command("visualizer", "-p", f"trail_length:={trail}",
                                           "-p", "marker_rate:=50.0"))
    scene.wait_matched(nodes.alive)
    pi_hat = random_policy(1)
    mentor_walk, observer_walk = publish_run(scene, pi_hat, 40)
    flags = mentor_walk[-1][2] % MDP.n_masks
    assert flags != 0
    scene.wait_until_shown(expected_picture(pi_hat, flags, {
        "mentor": [s for _, _, s in mentor_walk[-trail:]],
        "observer": [s for _, _, s, _ in observer_walk[-trail:]]}), nodes.alive)
    assert "ignoring a learner/policy message (not_normalised)" in nodes.stderr("visualizer")
    assert nodes.stop("visualizer") == 0, nodes.describe()


def test_a_chosen_flag_set_and_no_trails(scene, nodes):
    nodes.start("visualizer", node_command("visualizer", "-p", "flag_mask:=3",
                                           "-p", "trail_length:=0", "-p", "marker_rate:=50.0"))
    scene.wait_matched(nodes.alive)
    pi_hat = random_policy(2)
    publish_run(scene, pi_hat, 10)
    scene.wait_until_shown(expected_picture(pi_hat, 3, {}), nodes.alive)
    assert nodes.stop("visualizer") == 0, nodes.describe()


def test_rviz_default_qos_receives_the_poses(ros_context):
    context, executor = ros_context
    node = Node("pose_test", context=context)
    executor.add_node(node)
    publisher = node.create_publisher(contract.MENTOR_POSE.msg_type, contract.MENTOR_POSE.name,
                                      contract.MENTOR_POSE.qos)
    received = []
    node.create_subscription(contract.MENTOR_POSE.msg_type, contract.MENTOR_POSE.name,
                             received.append, RVIZ_DEFAULT_QOS)
    assert spin_until(executor, lambda: publisher.get_subscription_count() >= 1, WAIT)
    publisher.publish(contract.encode_pose((2, 3), N_ROWS))
    assert publisher.wait_for_all_acked(Duration(seconds=10))
    assert spin_until(executor, lambda: received, WAIT)
    assert contract.decode_pose(received[0], N_ROWS) == (2, 3)
