"""`imitation-ros bag plot` on a recorded run (the batch protocol's messages, serialized into a bag
with BagWriter): the PNG is written, and the arrows it draws are argmax pi_hat of the policy
recorded last before each time, at the flags the mentor held then, with the confidence colours;
the trails are the agents' last states. And the view's geometry on its own: trails break at
jumps, flag sets and policies that do not fit the map are refused."""

import matplotlib.image
import numpy as np
import pytest
from rclpy.serialization import serialize_message

from imitation_ros.bags import BagReader, BagWriter
from imitation_ros.bags.format import METADATA_RECORD
from imitation_ros.cli.main import main
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.experiments.policy_view import (
    ViewError,
    bag_views,
    confidence_colour,
    figure,
    policy_view,
    trail,
)
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.messages import cell_centre
from imitation_ros.ros import contract

CONFIG = ProtocolConfig(t_max=300, step=100, seed=3)
#: Nanoseconds between two messages of the recording.
TICK = 1_000_000


def record(path):
    """Run the protocol (factored), writing what its nodes would publish into a bag, one message
    per TICK: the map, the learner's first estimate, then per step the mentor's state and the
    observer's experience, and each fit's policy. Returns the log: (seconds from the bag's
    start, topic, plain value)."""
    run = ImitationRun(CONFIG, "factored")
    mdp, learner = run.mdp, run.learner
    log = [("/map", contract.encode_map(mdp.grid.walls), mdp.grid.walls),
           ("/learner/policy", contract.encode_policy(learner.pi_hat), learner.pi_hat.copy()),
           ("/mentor/state", contract.encode_mentor_state(0, True, run.mentor_env.state),
            (run.mentor_env.state, True)),
           ("/observer/experience", contract.encode_experience(0, True, run.observer_env.state,
                                                               -1),
            (run.observer_env.state, True))]
    observe_mentor, observe_observer, fit = (learner.observe_mentor, learner.observe_observer,
                                             learner.fit)

    def mentor(step, state, episode_start=False):
        log.append(("/mentor/state", contract.encode_mentor_state(step, episode_start, state),
                    (state, episode_start)))
        return observe_mentor(step, state, episode_start)

    def observer(step, state, action, episode_start=False):
        log.append(("/observer/experience",
                    contract.encode_experience(step, episode_start, state, action),
                    (state, episode_start)))
        return observe_observer(step, state, action, episode_start)

    def fitted():
        report = fit()
        log.append(("/learner/policy", contract.encode_policy(learner.pi_hat),
                    learner.pi_hat.copy()))
        return report

    learner.observe_mentor, learner.observe_observer, learner.fit = mentor, observer, fitted
    run.run_all()
    types = {"/map": "nav_msgs/msg/OccupancyGrid", "/learner/policy":
             "std_msgs/msg/Float64MultiArray", "/mentor/state": "std_msgs/msg/Int64MultiArray",
             "/observer/experience": "std_msgs/msg/Int64MultiArray"}
    with BagWriter(path) as writer:
        writer.add_metadata(METADATA_RECORD, {"config": RunConfig(CONFIG, model="factored")
                                              .to_json()})
        for topic, msgtype in types.items():
            writer.add_topic(topic, msgtype, [contract.TOPICS[topic[1:]].qos])
        for i, (topic, msg, _) in enumerate(log):
            writer.write(topic, serialize_message(msg), log_time=(i + 1) * TICK)
    return mdp, [(i * TICK / 1e9, topic, value) for i, (topic, _, value) in enumerate(log)]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("plot") / "bag"
    mdp, log = record(path)
    return path, mdp, log


def expected_at(mdp, log, time, trail_length):
    """From the log alone: the argmax actions and confidences of the last policy at the
    mentor's flags, and the cells of the agents' last states, at ``time``."""
    upto = [(topic, value) for t, topic, value in log if t <= time]
    pi_hat = [v for topic, v in upto if topic == "/learner/policy"][-1]
    mentor = [v for topic, v in upto if topic == "/mentor/state"]
    observer = [v for topic, v in upto if topic == "/observer/experience"]
    flags = mentor[-1][0] % mdp.n_masks
    rows = pi_hat[np.arange(mdp.n_locations) * mdp.n_masks + flags]
    cells = {who: [mdp.cell_of_state(state) for state, _ in states[-trail_length:]]
             for who, states in (("mentor", mentor), ("observer", observer))}
    return flags, rows.argmax(axis=1), rows.max(axis=1), cells


def test_the_plot_draws_argmax_of_the_recorded_policy(recorded, tmp_path, capsys):
    path, mdp, log = recorded
    duration = log[-1][0]
    times = [duration * 0.4, duration]
    out = tmp_path / "view.png"
    assert main(["bag", "plot", str(path), "--times", ",".join(map(str, times)), "--out",
                 str(out), "--trail", "30"]) == 0
    assert "wrote" in capsys.readouterr().out
    image = matplotlib.image.imread(out)
    assert image.shape[0] > 300 and image.shape[1] > 600       # two panels side by side

    snapshots, rejected = bag_views(BagReader(path), times, 30)
    assert not rejected
    fig = figure(snapshots)
    for snapshot, ax in zip(snapshots, fig.axes):
        flags, actions, confidence, cells = expected_at(mdp, log, snapshot.time, 30)
        view = snapshot.view
        assert view.flag_mask == flags
        assert [a.action for a in view.arrows] == actions.tolist()
        assert [a.confidence for a in view.arrows] == confidence.tolist()
        assert [a.colour for a in view.arrows] == [confidence_colour(c, mdp.n_actions)
                                                   for c in confidence]
        # what the panel's quiver draws: from each cell's centre's side, along its action
        (quiver,) = [c for c in ax.collections if hasattr(c, "U")]
        n_rows = mdp.grid.shape[0]
        centres = np.array([cell_centre(cell, n_rows) for cell in mdp.grid.cells])
        directions = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)])[actions]
        np.testing.assert_allclose(quiver.X + quiver.U / 2, centres[:, 0])
        np.testing.assert_allclose(quiver.Y + quiver.V / 2, centres[:, 1])
        np.testing.assert_allclose(np.sign(np.c_[quiver.U, quiver.V]), directions)
        for who, expected_cells in cells.items():
            points = [p for piece in view.trails[who] for p in piece]
            assert points == [cell_centre(cell, n_rows) for cell in expected_cells]
    # the first panel is mid-run: an earlier policy than the last
    assert snapshots[0].step < CONFIG.t_max == snapshots[1].step


def test_a_chosen_flag_set(recorded):
    path, mdp, log = recorded
    (snapshot,), _ = bag_views(BagReader(path), None, 0, flag_mask=5)
    pi_hat = log[-1][2]
    assert snapshot.view.flag_mask == 5 and snapshot.view.trails == {"observer": [],
                                                                     "mentor": []}
    rows = pi_hat[np.arange(mdp.n_locations) * mdp.n_masks + 5]
    assert [a.action for a in snapshot.view.arrows] == rows.argmax(axis=1).tolist()


@pytest.mark.parametrize("args,message", [
    (["--times", "99"], "is outside the bag"),
    (["--flags", "8"], "flag set 8 is out of range: the map has 3 flags"),
    (["--times", "x"], "expected seconds"),
])
def test_bad_requests_are_one_line(recorded, tmp_path, capsys, args, message):
    path, _, _ = recorded
    try:
        code = main(["bag", "plot", str(path), "--out", str(tmp_path / "x.png"), *args])
    except SystemExit as exit_:         # (argparse's own errors)
        code = exit_.code
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "x.png").exists()


def test_a_bag_without_a_policy_is_refused(tmp_path, capsys):
    path = tmp_path / "bag"
    with BagWriter(path) as writer:
        writer.add_topic("/map", "nav_msgs/msg/OccupancyGrid", [contract.MAP.qos])
        writer.write("/map", serialize_message(contract.encode_map(np.eye(2, dtype=bool))), 1)
    assert main(["bag", "plot", str(path)]) == 2
    assert "no learner/policy topic" in capsys.readouterr().err


def test_trails_break_at_episode_starts_and_jumps():
    walls = np.zeros((2, 3), dtype=bool)            # locations 0 1 2 / 3 4 5, one flag set
    steps = [(0, True), (1, False), (1, False), (4, False), (0, False), (3, False), (5, True)]
    assert trail(walls, 1, steps) == [[(0.5, 1.5), (1.5, 1.5), (1.5, 1.5), (1.5, 0.5)],
                                      [(0.5, 1.5), (0.5, 0.5)], [(2.5, 0.5)]]


def test_a_policy_that_does_not_fit_the_map_is_refused():
    walls = np.zeros((2, 3), dtype=bool)
    with pytest.raises(ViewError, match="18 states: not the 6 open cells"):
        policy_view(walls, np.full((18, 4), 0.25), {})
    with pytest.raises(ViewError, match="state 12 is out of range"):
        policy_view(walls, np.full((12, 4), 0.25), {"mentor": [(12, True)]})
    view = policy_view(walls, np.full((12, 4), 0.25), {}, mentor_state=7)
    assert view.flag_mask == 1                      # 7 = location 3 with flag 0 held
