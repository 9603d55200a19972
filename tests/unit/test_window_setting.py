"""The windowed forward-backward as a setting (``observation_window``) and across a restart: a
windowed learner's state (to_state/load_state, a checkpoint file) holds the past its last fit
settled, so a resumed learner's next fits are the uninterrupted one's bit for bit (with and
without the warm start); the setting reaches the learner through LearnerSession and the refit's
session settings; bad values and mismatched checkpoints are refused."""

import json
import subprocess
import sys
import zipfile
from dataclasses import asdict, replace

import numpy as np
import pytest

from imitation_ros import messages, settings
from imitation_ros.bags.refit import session_settings
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.domain.sensor import Likelihood, make_sensor, observation_frame
from imitation_ros.errors import UserError
from imitation_ros.learning.checkpoint import restore_checkpoint, save_checkpoint
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.learning.session import LearnerSession, MentorObservation
from imitation_ros.seeding import component_rng

CONFIG = ProtocolConfig()
MDP = CONFIG.mdp()
FACTORING = MDP.factoring()
STEP, WINDOW, T = 100, 150, 500
EM = {"n_iter": 40}


def run_data(sensor, seed: int = 0, t_max: int = T):
    """(t, mentor observation, observer state, observer action) of a run: a mentor on a fixed
    random policy seen through ``sensor``, a random observer."""
    rng = np.random.default_rng(seed)
    policy = rng.integers(MDP.n_actions, size=MDP.n_states)
    mentor = observer = MDP.start_state
    data = [(0, sensor.sample(mentor, rng), observer, -1)]
    for t in range(1, t_max + 1):
        mentor = MDP.sample_next(mentor, int(policy[mentor]), rng.random())
        action = int(rng.integers(MDP.n_actions))
        observer = MDP.sample_next(observer, action, rng.random())
        data.append((t, sensor.sample(mentor, rng), observer, action))
    return data


def learner(sensor, window=WINDOW, **options) -> ImitationLearner:
    return ImitationLearner(MDP.n_states, MDP.n_actions, factoring=FACTORING,
                            rng=component_rng(5, "learner"), sensor=sensor, window=window,
                            **EM, **options)


def feed(learner: ImitationLearner, data) -> list:
    """Feed ``data``, refitting after every STEP steps; each fit's estimate and what it
    smoothed."""
    fits = []
    for t, observation, state, action in data:
        learner.observe_mentor_observation(t, observation, t == 0)
        learner.observe_observer(t, state, action, t == 0)
        if t and t % STEP == 0:
            learner.fit()
            fits.append(fit_summary(learner.model))
    return fits


def fit_summary(model) -> tuple:
    """A fit's estimate, its iterations and what it smoothed and settled, as comparable values
    (the first three: the estimate)."""
    settled = getattr(model, "settled_", None)
    return (model.pi_.tobytes(), model.tau_.dense().tobytes(), model.log_likelihood_,
            model.n_iter_, model.window_start_) + (() if settled is None else (
                settled.n_frames, settled.pair_keys.tobytes(), settled.pair_counts.tobytes(),
                settled.log_likelihood,
                settled.boundary is not None and settled.boundary.weights.tobytes()))


@pytest.fixture(scope="module")
def pose():
    return make_sensor(MDP.grid, "pose", 0.5, 0.1)


@pytest.fixture(scope="module")
def data(pose):
    return run_data(pose)


@pytest.mark.parametrize("route", ["state", "checkpoint"])
@pytest.mark.parametrize("warm_start", [True, False], ids=["warm", "fresh"])
def test_a_resumed_windowed_learner_fits_as_the_uninterrupted_one(pose, data, tmp_path, route,
                                                                  warm_start):
    """Stopped after its third fit (with frames settled) and resumed from its state, a windowed
    learner's next fits are the uninterrupted one's, bit for bit; its first one goes on from
    the settled past (it is not a full fit)."""
    whole = feed(learner(pose, warm_start=warm_start), data)
    first = learner(pose, warm_start=warm_start)
    stop = 3 * STEP + 1
    assert feed(first, data[:stop]) == whole[:3]
    assert first.settled.n_frames == 3 * STEP + 1 - WINDOW
    resumed = learner(pose, warm_start=warm_start)
    if route == "state":
        resumed.load_state(first.to_state())
    else:
        save_checkpoint(first, tmp_path / "learner.npz")
        restore_checkpoint(resumed, tmp_path / "learner.npz")
    settled = resumed.settled
    assert settled.n_frames == first.settled.n_frames and settled.boundary is not None
    assert np.array_equal(settled.boundary.weights, first.settled.boundary.weights)
    later = feed(resumed, data[stop:])
    assert later == whole[3:]
    assert resumed.model.window_start_ == T + 1 - WINDOW


def test_a_full_refit_after_a_restart_is_another_estimate(pose, data):
    """Why the settled past must be kept: the same learner without it (its next fit then
    settles nothing: a full one) fits another estimate."""
    stop = 3 * STEP + 1
    first = learner(pose)
    feed(first, data[:stop])
    expected = feed(learner(pose), data)[3]
    first.settled = None
    (got,) = feed(first, data[stop:stop + STEP])
    assert got[4] == 0 and expected[4] == 4 * STEP + 1 - WINDOW
    assert got[:3] != expected[:3]


def test_fits_queued_behind_another_go_on_from_its_settled_past(pose, data, tmp_path):
    """As the node runs them (free mode: a fit may start before the one before it ran): each
    job takes the settled past its predecessor's fit leaves, whenever it runs, and a fit's
    learner_state (the node's checkpoint after it) holds that fit's settled past."""
    expected = feed(learner(pose), data)
    session = LearnerSession(MDP.n_states, MDP.n_actions, FACTORING, 5, 0, STEP, "free",
                             EM, sensor=pose, window=WINDOW)     # learner()'s seed and stream
    pending = []
    for t, observation, state, action in data[:3 * STEP + 1]:
        session.mentor_observation(MentorObservation(t, observation))
        session.learner.observe_observer(t, state, action, t == 0)
        if session.fit_due():
            pending.append(session.start_fit(keep_state=True))
    assert len(pending) == 3 and session.learner.fits == 0
    for fit in pending:
        session.finish_fit(fit.run())
    assert fit_summary(session.learner.model) == expected[2]
    resumed = learner(pose)
    resumed.load_state(pending[1].learner_state())
    assert resumed.fits == 2
    assert feed(resumed, data[2 * STEP + 1:]) == expected[2:]


def frames(session: LearnerSession, sensor, data) -> list:
    fits = []
    for t, observation, state, action in data:
        session.mentor_frame(observation_frame(sensor, t, observation))
        session.experience(messages.Experience(t, t == 0, state, action))
        while session.fit_due():
            session.fit()
            fits.append(fit_summary(session.learner.model))
    return fits


def test_the_setting_reaches_the_learner_through_the_session(pose, data):
    """A sync session built from a RunConfig with observation_window (the refit's and the
    node's arguments) fits as an ImitationLearner(window=W) fed the same data at the same
    points; without the window it fits otherwise."""
    def session(window):
        run = RunConfig(replace(CONFIG, step=STEP, em=replace(CONFIG.em, n_iter=EM["n_iter"])),
                        model="factored", observation_model="pose", observation_noise=0.5,
                        observation_dropout=0.1, observation_window=window)
        return LearnerSession(**session_settings(run, evaluate=False))

    windowed = session(WINDOW)
    assert windowed.learner.window == WINDOW and windowed.learner.settings["window"] == WINDOW
    direct = ImitationLearner(MDP.n_states, MDP.n_actions, factoring=FACTORING,
                              rng=component_rng(CONFIG.seed, "learner", 0), sensor=pose,
                              window=WINDOW, **asdict(replace(CONFIG.em, n_iter=EM["n_iter"])))
    expected = feed(direct, data)
    assert frames(windowed, pose, data) == expected
    full = session(0)
    assert full.learner.window is None and "window" not in full.learner.settings
    unwindowed = frames(full, pose, data)
    # the same until the window first settles frames (the second fit), then not
    assert unwindowed[0][:3] == expected[0][:3] and unwindowed[-1][:3] != expected[-1][:3]


# -- refused ---------------------------------------------------------------------------------
def test_bad_windows_are_refused(pose):
    with pytest.raises(settings.SettingError, match="observation_window must be >= 0, got -1"):
        settings.get("observation_window").check(-1)
    with pytest.raises(settings.SettingError, match="observation_window"):
        RunConfig(CONFIG, observation_model="cell", observation_noise=0.1,
                  observation_window=-5)
    # a window without a sensor: one line for the user, a ValueError in the core
    with pytest.raises(UserError, match="the exact observation model has no noise, dropout or "
                                        "window"):
        RunConfig(CONFIG, observation_window=100).sensor()
    with pytest.raises(ValueError, match="needs a sensor"):
        ImitationLearner(MDP.n_states, MDP.n_actions, window=100)
    with pytest.raises(ValueError, match="needs a sensor"):
        LearnerSession(MDP.n_states, MDP.n_actions, None, 0, 0, 100, "sync", {}, window=100)
    with pytest.raises(ValueError, match="window must be >= 1"):
        ImitationLearner(MDP.n_states, MDP.n_actions, sensor=pose, window=0)


def test_learn_refuses_a_window_in_one_line(tmp_path):
    """`learn --window` takes the setting's range (a bad value is argparse's one line)."""
    proc = subprocess.run([sys.executable, "-m", "imitation_ros.cli.main", "learn",
                           str(tmp_path / "bag"), "--window", "-2"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "observation_window must be >= 0, got -2" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_checkpoint_resumes_only_with_its_window(pose, data, tmp_path):
    windowed = learner(pose)
    feed(windowed, data[:2 * STEP + 1])
    save_checkpoint(windowed, tmp_path / "windowed.npz")
    full = learner(pose, window=None)
    feed(full, data[:2 * STEP + 1])
    save_checkpoint(full, tmp_path / "full.npz")
    for other, path in ((learner(pose, window=None), "windowed.npz"),
                        (learner(pose, window=WINDOW + 1), "windowed.npz"),
                        (learner(pose), "full.npz")):
        with pytest.raises(UserError, match="other settings .*window"):
            restore_checkpoint(other, tmp_path / path)
        assert other.fits == 0 and other.settled is None


def rewritten(path, out, scalars=None, **entries):
    """The checkpoint ``path`` with some entries replaced (None: removed) and its scalars
    changed by ``scalars``."""
    with zipfile.ZipFile(path) as archive, np.load(path) as loaded:
        arrays = {name: loaded[name] for name in loaded.files}
        assert set(arrays) == {n.removesuffix(".npy") for n in archive.namelist()}
    if scalars is not None:
        arrays["scalars"] = np.array(json.dumps(scalars(json.loads(str(arrays["scalars"])))))
    for name, value in entries.items():
        if value is None:
            arrays.pop(name, None)
        else:
            arrays[name] = value
    np.savez(out, **arrays)
    return out


def test_a_settled_past_that_does_not_fit_is_refused(pose, data, tmp_path):
    """Each a UserError naming the problem, the learner unchanged."""
    windowed = learner(pose)
    feed(windowed, data[:2 * STEP + 1])
    good = tmp_path / "good.npz"
    save_checkpoint(windowed, good)
    boundary = windowed.settled.boundary
    keys = windowed.settled.pair_keys

    def settled(**changes):
        return lambda scalars: {**scalars, "settled": {**scalars["settled"], **changes}}

    def without_settled(scalars):
        return {k: v for k, v in scalars.items() if k != "settled"}

    cases = {
        "needs the past that fit settled": dict(
            scalars=without_settled, settled_pair_keys=None, settled_pair_counts=None,
            settled_boundary_states=None, settled_boundary_weights=None),
        "frames are not among": dict(scalars=settled(n_frames=10 ** 6)),
        "pairs are malformed": dict(settled_pair_keys=keys[::-1].copy()),
        "crossings must be finite": dict(
            settled_pair_counts=np.full(keys.shape, -1.0)),
        "forbids": dict(settled_pair_keys=np.arange(len(keys), dtype=np.int64)),
        "boundary message is not one over": dict(
            settled_boundary_states=np.arange(len(boundary.states), dtype=np.int64)),
        "log-likelihood": dict(scalars=settled(log_likelihood=float("nan"))),
    }
    for message, change in cases.items():
        path = rewritten(good, tmp_path / "bad.npz", **change)
        fresh = learner(pose)
        with pytest.raises(UserError, match=message):
            restore_checkpoint(fresh, path)
        assert fresh.fits == 0 and fresh.settled is None and fresh.observations.n_frames == 0
    # and a state in memory whose settled past another estimate left
    state = windowed.to_state()
    other = replace(state.settled, pi=np.roll(state.settled.pi, 1, axis=1))
    with pytest.raises(ValueError, match="another estimate"):
        learner(pose).load_state(replace(state, settled=other))
    with pytest.raises(ValueError, match="without a window"):
        learner(pose, window=None).load_state(replace(state, settings={
            k: v for k, v in state.settings.items() if k != "window"}))
    assert isinstance(boundary, Likelihood)


def test_a_version_2_checkpoint_still_loads_into_an_unwindowed_learner(pose, data, tmp_path):
    """Checkpoints written before the window (version 2: no settled past) load as before."""
    full = learner(pose, window=None)
    feed(full, data[:2 * STEP + 1])
    save_checkpoint(full, tmp_path / "new.npz")
    old = rewritten(tmp_path / "new.npz", tmp_path / "old.npz", version=np.array(2))
    resumed = learner(pose, window=None)
    restore_checkpoint(resumed, old)
    assert resumed.fits == 2 and resumed.settled is None
    assert np.array_equal(resumed.pi_hat, full.pi_hat)
    with pytest.raises(UserError, match="reads versions 2, 3"):
        restore_checkpoint(resumed, rewritten(old, tmp_path / "future.npz",
                                              version=np.array(4)))
