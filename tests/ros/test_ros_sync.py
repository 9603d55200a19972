"""Sync mode over real DDS equals the batch protocol exactly (same seed, same numbers)."""

import math
from dataclasses import asdict

import numpy as np
import pytest

from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.experiments.noise import SensedRun
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.checkpoint import restore_checkpoint
from imitation_ros.learning.evaluation import metrics_from_values
from imitation_ros.learning.learner import ImitationLearner
from imitation_ros.ros.monitor import spin_until
from support.ros_support import node_command, params_file

pytestmark = pytest.mark.ros
T_MAX = 1000


def comparable(metrics, unknown=()) -> dict:
    """All metrics but the fit's wall time (and ``unknown``), NaN (no visited state yet) as None
    so it compares."""
    values = asdict(metrics)
    for name in ("fit_seconds", *unknown):
        del values[name]
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in values.items()}


def start_run(nodes, tmp_path, run: RunConfig, **extra):
    # (min_subscribers 1: the learner's first status waits for the monitor)
    params = params_file(tmp_path / "params.yaml", {**run.parameters(), "min_subscribers": 1,
                                                    **extra})
    tracker = ("mentor_tracker",) if run.observation_model != "exact" else ()
    for exe in ("em_learner", *tracker, "mentor_sim", "observer_agent"):
        nodes.start(exe, node_command(exe, "--params-file", str(params)))


#: ParamImit+R: the em_learner publishes its plan, the observer acts around it
PLAN = {"observer_policy": "plan", "epsilon_end": 0.0, "epsilon_half_life": 500.0}


@pytest.mark.parametrize("model,seed,plan", [("unfactored", 3, {}), ("factored", 4, {}),
                                             ("factored", 5, PLAN)],
                         ids=["unfactored", "factored", "factored-paramimit-r"])
def test_sync_run_equals_batch_protocol(nodes, monitor, tmp_path, model, seed, plan):
    node, executor = monitor
    config = ProtocolConfig(t_max=T_MAX, seed=seed).with_settings(plan)
    start_run(nodes, tmp_path, RunConfig(config, model=model, mode="sync"))
    finished = spin_until(executor, lambda: node.last_T >= T_MAX, timeout=90, alive=nodes.alive)
    assert finished, f"the run did not reach T={T_MAX}:\n{nodes.describe()}"

    batch = ImitationRun(config, model)
    expected = [comparable(m) for m in batch.run_all()]
    got = [comparable(metrics_from_values(v)) for v in node.fits]
    assert got == expected
    assert spin_until(executor, lambda: node.policy is not None and
                      np.array_equal(node.policy, batch.behaviour()), timeout=10)
    assert np.array_equal(node.policy, batch.behaviour())

    codes = nodes.stop_all()
    assert codes == {"em_learner": 0, "mentor_sim": 0, "observer_agent": 0}, nodes.describe()
    for name in codes:
        assert "Traceback" not in nodes.stderr(name)
    # the learner's final tau, published at shutdown, is the batch learner's
    assert spin_until(executor, lambda: node.dynamics is not None and np.array_equal(
        node.dynamics, batch.learner.model.tau_.dense()), timeout=10)


#: The mentor seen through a sensor: (observation model, noise, dropout, model, seed, window).
SENSED = [("pose", 0.5, 0.2, "factored", 6, 0), ("cell", 0.1, 0.2, "unfactored", 7, 0),
          ("pose", 0.5, 0.1, "factored", 8, 250)]


@pytest.mark.parametrize("observation,noise,dropout,model,seed,window", SENSED,
                         ids=[f"{o}-{m}" + (f"-window{w}" if w else "")
                              for o, _, _, m, _, w in SENSED])
def test_sync_run_with_a_sensor_equals_the_sensed_batch_protocol(nodes, monitor, tmp_path,
                                                                 observation, noise, dropout,
                                                                 model, seed, window):
    """mentor_tracker draws the sensor's stream as the batch protocol's sensed run does, its
    frames (missed ones as not detected) reach the learner as the batch learner's observations,
    and the fits are the batch fits exactly, with a window (observation_window) too. (The
    mentor's reward is not known to a learner that sees it through a sensor: not compared.)
    The learner's checkpoint, written at shutdown, holds the batch learner's observations and
    estimate, and with a window the past its last fit settled."""
    node, executor = monitor
    t_max = 600
    config = ProtocolConfig(t_max=t_max, seed=seed)
    run = RunConfig(config, model=model, mode="sync", observation_model=observation,
                    observation_noise=noise, observation_dropout=dropout,
                    observation_window=window)
    checkpoint = tmp_path / "learner.npz"
    start_run(nodes, tmp_path, run, checkpoint_path=str(checkpoint))
    finished = spin_until(executor, lambda: node.last_T >= t_max, timeout=90, alive=nodes.alive)
    assert finished, f"the run did not reach T={t_max}:\n{nodes.describe()}"

    batch = SensedRun(config, model, 0, run.sensor(), "aware", window=window)
    expected = [comparable(m, ["mentor_reward"]) for m in batch.run_all()]
    if window:      # the fits after the first went on from a settled past
        assert batch.learner.settled.n_frames == t_max + 1 - window
    got = [comparable(metrics_from_values(v), ["mentor_reward"]) for v in node.fits]
    assert got == expected
    assert node.fits[-1]["n_mentor_frames"] == t_max + 1
    assert spin_until(executor, lambda: node.policy is not None and
                      np.array_equal(node.policy, batch.behaviour()), timeout=10)
    codes = nodes.stop_all()
    assert set(codes.values()) == {0}, nodes.describe()
    for name in codes:
        assert "Traceback" not in nodes.stderr(name)
    restored = ImitationLearner(batch.mdp.n_states, batch.mdp.n_actions,
                                factoring=batch.learner.factoring, rng=np.random.default_rng(),
                                sensor=run.sensor(), window=window or None,
                                **asdict(config.em))
    restore_checkpoint(restored, checkpoint)
    assert restored.fits == batch.learner.fits == t_max // config.step
    assert restored.observations.n_frames == t_max + 1
    assert np.array_equal(restored.pi_hat, batch.learner.pi_hat)
    assert restored.rng.bit_generator.state == batch.learner.rng.bit_generator.state
    if window:
        assert restored.settled.n_frames == batch.learner.settled.n_frames
        assert np.array_equal(restored.settled.pair_counts, batch.learner.settled.pair_counts)
