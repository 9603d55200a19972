"""Sync mode over real DDS equals the batch protocol exactly (same seed, same numbers)."""

import math
from dataclasses import asdict

import numpy as np
import pytest

from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.evaluation import metrics_from_values
from imitation_ros.ros.monitor import spin_until
from support.ros_support import node_command, params_file

pytestmark = pytest.mark.ros
T_MAX = 1000


def comparable(metrics) -> dict:
    """All metrics but the fit's wall time, NaN (no visited state yet) as None so it compares."""
    values = asdict(metrics)
    del values["fit_seconds"]
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in values.items()}


def start_run(nodes, tmp_path, run: RunConfig):
    # (min_subscribers 1: the learner's first status waits for the monitor)
    params = params_file(tmp_path / "params.yaml", {**run.parameters(), "min_subscribers": 1})
    for exe in ("em_learner", "mentor_sim", "observer_agent"):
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
