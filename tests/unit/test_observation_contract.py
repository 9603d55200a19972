"""mentor/observation: the frame layout (messages.py), a sensor's observations as frames and back
(domain/sensor.py), the learner's intake of them, and checkpoints of a learner with a sensor."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from imitation_ros import messages
from imitation_ros.config import ProtocolConfig
from imitation_ros.domain.sensor import (
    OBSERVATIONS,
    Pose,
    frame_observation,
    make_sensor,
    observation_frame,
)
from imitation_ros.learning.checkpoint import restore_checkpoint, save_checkpoint
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.learning.session import LearnerSession
from imitation_ros.messages import ObservationFrame

MDP = ProtocolConfig().mdp()
NOISE = {"exact": 0.0, "cell": 0.2, "location": 0.2, "pose": 0.6}


def as_message(fields: dict, frame_id: str = messages.FRAME_ID):
    """A PoseWithCovarianceStamped-shaped object holding ``observation_fields``' values (as the
    ROS encoder fills the real one)."""
    stamp = SimpleNamespace(sec=fields["stamp_ns"] // 10 ** 9,
                            nanosec=fields["stamp_ns"] % 10 ** 9)
    position = SimpleNamespace(x=fields["x"], y=fields["y"], z=fields["z"])
    return SimpleNamespace(header=SimpleNamespace(frame_id=frame_id, stamp=stamp),
                           pose=SimpleNamespace(pose=SimpleNamespace(position=position),
                                                covariance=fields["covariance"]))


finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(step=st.integers(0, 2 ** 31), detected=st.booleans(), x=finite, y=finite,
       z=st.integers(0, 2 ** 20).map(float), variance=st.floats(1e-6, 1e6),
       period=st.sampled_from([1.0, 0.1, 1 / 30, 0.002]))
def test_a_frame_survives_its_message(step, detected, x, y, z, variance, period):
    if step * period >= 2 ** 31:        # the stamp's seconds are an int32
        step = int(2 ** 30 / period)
    frame = ObservationFrame(step, (x, y), (variance, 0.0, 0.0, variance), z) if detected \
        else ObservationFrame(step, None)
    fields = messages.observation_fields(frame, period)
    assert messages.decode_observation(as_message(fields), period) == frame
    if not detected:        # not detected: no information (infinite variances), no position
        assert math.isnan(fields["x"]) and fields["covariance"][0] == math.inf


def test_a_foreign_pose_is_read_by_its_position_covariance_and_stamp():
    """Any tracker's PoseWithCovarianceStamped in map: nothing but frame, stamp, x/y and the x/y
    covariance is read; another frame or a non-finite pose is refused."""
    covariance = [0.0] * 36
    covariance[0], covariance[1], covariance[6], covariance[7] = 0.3, 0.1, 0.1, 0.2
    covariance[14] = covariance[35] = 99.0          # z and yaw: not read
    fields = {"stamp_ns": 12 * 10 ** 8, "x": 3.2, "y": 1.7, "z": 0.0, "covariance": covariance}
    frame = messages.decode_observation(as_message(fields), 0.1)
    assert frame == ObservationFrame(12, (3.2, 1.7), (0.3, 0.1, 0.1, 0.2), 0.0)
    with pytest.raises(messages.ContractError) as error:
        messages.decode_observation(as_message(fields, "odom"), 0.1)
    assert error.value.kind == "bad_layout"
    with pytest.raises(messages.ContractError) as error:
        messages.decode_observation(as_message({**fields, "x": math.nan}), 0.1)
    assert error.value.kind == "bad_value"


@pytest.mark.parametrize("observation", OBSERVATIONS)
@given(seed=st.integers(0, 2 ** 32 - 1), state=st.integers(0, MDP.n_states - 1))
def test_a_sensors_observation_is_read_back_from_its_frame(observation, seed, state):
    sensor = make_sensor(MDP.grid, observation, NOISE[observation], 0.3)
    sampled = sensor.sample(state, np.random.default_rng(seed))
    fields = messages.observation_fields(observation_frame(sensor, 5, sampled), 1.0)
    frame = messages.decode_observation(as_message(fields), 1.0)
    read = frame_observation(sensor, frame)
    assert frame.step == 5
    if sampled is None or observation != "pose":
        assert read == sampled
    else:   # the sensor's own covariance travels with the pose: the same likelihood, bit for bit
        assert (read.x, read.y) == (sampled.x, sampled.y)
        assert np.array_equal(read.covariance, sensor.inner.covariance)
        for got, want in zip(sensor.likelihood(read), sensor.likelihood(sampled)):
            assert np.array_equal(got, want)


def test_frames_that_do_not_fit_the_sensor_are_refused():
    cell = make_sensor(MDP.grid, "cell", 0.1)
    wall = np.argwhere(MDP.grid.walls)[0]
    x, y = messages.cell_centre(tuple(wall), MDP.grid.shape[0])
    with pytest.raises(ValueError, match="open cell"):
        frame_observation(cell, ObservationFrame(0, (x, y), (1, 0, 0, 1)))
    with pytest.raises(ValueError, match="open cell"):
        frame_observation(cell, ObservationFrame(0, (-3.0, 1.0), (1, 0, 0, 1)))
    open_x, open_y = cell.position(0)
    with pytest.raises(ValueError, match="flag set"):
        frame_observation(cell, ObservationFrame(0, (open_x, open_y), (1, 0, 0, 1), 2.5))
    # a location-only sensor does not read z: a tracker's height is no flag set
    location = make_sensor(MDP.grid, "location", 0.1)
    assert frame_observation(location, ObservationFrame(0, (open_x, open_y), (1, 0, 0, 1),
                                                        0.8)) == 0
    pose = make_sensor(MDP.grid, "pose", 0.5)
    with pytest.raises(ValueError, match="positive definite"):
        frame_observation(pose, ObservationFrame(0, (open_x, open_y), (1, 2, 2, 1)))


def test_the_learner_rejects_and_counts_what_a_sensor_cannot_have_sent():
    learner = ImitationLearner(MDP.n_states, MDP.n_actions, max_step_jump=50,
                               sensor=make_sensor(MDP.grid, "cell", 0.1))
    assert learner.observe_mentor_observation(0, 5, episode_start=True).accepted
    assert learner.observe_mentor_observation(1, 10 ** 6).reason == "bad_observation"
    assert learner.observe_mentor_observation(3, None).accepted      # steps 1, 2: missing
    assert learner.observe_mentor_observation(2, 5).reason == "backwards_step"
    assert learner.observe_mentor_observation(3, 5).reason == "repeated_step"
    assert learner.observe_mentor_observation(100, 5).reason == "step_jump"
    assert learner.observe_mentor_observation(-1, 5).reason == "negative_step"
    assert learner.observations.segments == [[5, None, None, None]]
    assert learner.mentor_last_step == 3
    assert dict(learner.rejected) == {f"mentor_{r}": 1 for r in (
        "bad_observation", "backwards_step", "repeated_step", "step_jump", "negative_step")}


def plain(observations) -> list:
    """The observations' segments, a pose as (x, y, covariance entries) so they compare."""
    return [[(o.x, o.y, None if o.covariance is None else tuple(np.ravel(o.covariance)))
             if isinstance(o, Pose) else o for o in segment]
            for segment in observations.segments]


def feed(session: LearnerSession, sensor, states, rng, start: int = 0) -> None:
    for t, state in enumerate(states, start):
        observation = sensor.sample(int(state), rng)
        session.mentor_frame(observation_frame(sensor, t, observation))
        session.experience(messages.Experience(t, t == 0, int(state), -1 if t == 0 else 1))
        while session.fit_due():
            session.fit()


@pytest.mark.parametrize("observation,model", [("pose", "factored"), ("cell", "unfactored"),
                                               ("location", "factored")])
def test_a_checkpoint_of_a_learner_with_a_sensor_resumes_exactly(tmp_path, observation, model):
    """Stopped after 150 steps and restored into a new session, a learner with mentor
    observations goes on to the estimates of one that never stopped."""
    sensor = make_sensor(MDP.grid, observation, NOISE[observation], 0.2)
    factoring = MDP.factoring() if model == "factored" else None

    def session():
        return LearnerSession(MDP.n_states, MDP.n_actions, factoring, 3, 0, 100, "free",
                              {"n_iter": 50}, sensor=sensor)

    states = np.random.default_rng(1).integers(MDP.n_states, size=300)
    whole, first = session(), session()
    feed(whole, sensor, states, np.random.default_rng(2))
    rng = np.random.default_rng(2)
    feed(first, sensor, states[:150], rng)
    save_checkpoint(first.learner, tmp_path / "learner.npz")
    resumed = session()
    resumed.restore(tmp_path / "learner.npz")
    assert plain(resumed.learner.observations) == plain(first.learner.observations)
    feed(resumed, sensor, states[150:], rng, start=150)
    assert resumed.learner.fits == whole.learner.fits == 2
    assert np.array_equal(resumed.learner.pi_hat, whole.learner.pi_hat)
    assert resumed.learner.model.log_likelihood_ == whole.learner.model.log_likelihood_
    assert resumed.values(300)["n_mentor_frames"] == 300


def test_a_checkpoint_is_refused_by_a_learner_with_another_sensor(tmp_path):
    from imitation_ros.errors import UserError
    noisy = ImitationLearner(MDP.n_states, MDP.n_actions,
                             sensor=make_sensor(MDP.grid, "pose", 0.5))
    noisy.observe_mentor_observation(0, Pose(1.5, 1.5), episode_start=True)
    save_checkpoint(noisy, tmp_path / "learner.npz")
    for other in (make_sensor(MDP.grid, "pose", 0.7), make_sensor(MDP.grid, "cell", 0.1), None):
        learner = ImitationLearner(MDP.n_states, MDP.n_actions, sensor=other)
        with pytest.raises(UserError, match="other settings"):
            restore_checkpoint(learner, tmp_path / "learner.npz")
        assert learner.fits == 0 and learner.observations.n_frames == 0
