"""Several machines: mentor_sim and observer_agent on one host, em_learner on another (two network
namespaces on a veth pair this test creates), talking DDS over the link only (UDPv4, discovery
over the link's subnet). In sync mode the learner's fits equal the batch protocol's exactly, as
on one host (tests/test_ros_sync.py). Skipped where namespaces cannot be created."""

import json
import math
import subprocess
from dataclasses import asdict

import numpy as np
import pytest

from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.evaluation import metrics_from_values
from support.netns import NamespacesUnavailable, VethLink
from support.ros_support import node_command, params_file

pytestmark = pytest.mark.ros
T_MAX = 600
TIMEOUT = 120.0

#: A monitor on the learner's host: every fit and the last policy, as JSON, once T_MAX is reached.
MONITOR = """
import json, sys, numpy as np, rclpy
from rclpy.executors import SingleThreadedExecutor
from imitation_ros.ros.monitor import RunMonitor, spin_until
t_max, timeout, final_policy = int(sys.argv[1]), float(sys.argv[2]), np.load(sys.argv[3])
rclpy.init()
monitor = RunMonitor()
executor = SingleThreadedExecutor()
executor.add_node(monitor)
done = spin_until(executor, lambda: monitor.last_T >= t_max, timeout)
# the last fit's policy and diagnostics travel on two topics: either may arrive first
spin_until(executor, lambda: monitor.policy is not None and
           np.array_equal(monitor.policy, final_policy), 10.0)
policy = None if monitor.policy is None else np.asarray(monitor.policy).tolist()
print(json.dumps({"done": done, "fits": monitor.fits, "policy": policy}))
monitor.destroy_node()
rclpy.try_shutdown()
"""


def comparable(values: dict) -> dict:
    """A fit's metrics without its wall time, NaN as None (so they compare)."""
    metrics = asdict(metrics_from_values(values))
    del metrics["fit_seconds"]
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in metrics.items()}


@pytest.fixture
def link():
    try:
        link = VethLink.create()
    except NamespacesUnavailable as exc:
        pytest.skip(f"cannot create network namespaces here: {exc}")
    try:
        yield link
    finally:
        link.delete()


def test_simulators_and_learner_on_two_hosts_learn_as_on_one(link, tmp_path):
    config = ProtocolConfig(t_max=T_MAX, seed=8)
    params = params_file(tmp_path / "params.yaml",
                         {**RunConfig(config, model="factored", mode="sync").parameters(),
                          "min_subscribers": 1})     # (the learner waits for the monitor)
    logs = {}

    def start(host, executable):
        logs[executable] = tmp_path / f"{executable}.err"
        with open(logs[executable], "w") as err:
            link.spawn(host, node_command(executable, "--params-file", str(params)),
                       stdout=subprocess.DEVNULL, stderr=err)

    batch = ImitationRun(config, "factored")
    expected = [comparable(asdict(m)) for m in batch.run_all()]
    np.save(tmp_path / "final_policy.npy", batch.learner.pi_hat)
    received_before = link.received_packets(link.b)
    start(link.b, "em_learner")
    start(link.a, "mentor_sim")
    start(link.a, "observer_agent")
    monitor = link.python(link.b, MONITOR, T_MAX, TIMEOUT, tmp_path / "final_policy.npy",
                          stdout=subprocess.PIPE, text=True)
    out, _ = monitor.communicate(timeout=TIMEOUT + 30)
    described = "\n".join(f"--- {name}:\n{path.read_text()[-1500:]}" for name, path in
                          logs.items())
    result = json.loads(out)
    assert result["done"], described

    assert [comparable(v) for v in result["fits"]] == expected
    assert np.array_equal(np.array(result["policy"]), batch.learner.pi_hat)
    # the streams crossed the veth pair: at least one packet per step of each simulator
    assert link.received_packets(link.b) - received_before >= 2 * T_MAX
    for name, path in logs.items():
        assert "Traceback" not in path.read_text(), described
