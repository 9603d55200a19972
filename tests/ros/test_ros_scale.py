"""The ROS system on a map of 99,968 states (781 open cells, 7 flags; docs/scale.md): `imitation-ros
launch --map` in sync and in free mode, recorded; every topic's messages stay small (the policy
and the dynamics compact); `learn` refits the sync bag to the live learner's final fit, and the
replayer feeds the sync bag as fast as it is taken to a live em_learner, which fits the same.
Reduced size: T = 1000, a refit every 200 steps."""

import subprocess
import sys
import time

import pytest

from benchmarks.bench_scale import random_map
from imitation_ros.bags import BagReader
from imitation_ros.bags.refit import policy_from_json, refit
from imitation_ros.config import RunConfig
from imitation_ros.domain.gridmap import load_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.ros.launcher import RUN_FILE
from imitation_ros.ros.monitor import spin_until
from imitation_ros.ros.system import node_command
from support.ros_support import params_file

pytestmark = [pytest.mark.ros, pytest.mark.heavy]
CLI = [sys.executable, "-m", "imitation_ros.cli.main"]
N_CELLS, N_FLAGS, N_STATES, N_ACTIONS = 781, 7, 99_968, 4
T_MAX, STEP = 1000, 200
#: The most bytes of one message of each topic at this size (serialized CDR; the policy lists
#: at most one row per mentor step, the dynamics two numbers per count and per fitted row).
SIZE_LIMITS = {"/mentor/state": 128, "/observer/experience": 128, "/mentor/pose": 256,
               "/observer/pose": 256, "/map": 8 * 1024, "/learner/diagnostics": 8 * 1024,
               "/learner/policy": 8 * (T_MAX + 2) * (N_ACTIONS + 1) + 256,
               "/learner/dynamics": 16 * (2 + 4 * 2 * T_MAX * N_ACTIONS) + 256}


@pytest.fixture(scope="module")
def big_map(tmp_path_factory):
    path = tmp_path_factory.mktemp("scale") / "big.map"
    path.write_text(random_map(N_CELLS, N_FLAGS, seed=1))
    assert FlagWorldMDP(load_map(path)).n_states == N_STATES
    return path


@pytest.fixture(scope="module")
def launched(tmp_path_factory, big_map):
    """mode -> (bag, seconds, the launcher's output) of one run in that mode (run once)."""
    runs = {}

    def get(mode: str):
        if mode not in runs:
            runs[mode] = launch(tmp_path_factory.mktemp(mode), big_map, mode)
        return runs[mode]

    return get


def launch(tmp_path, big_map, mode: str):
    bag = tmp_path / f"bag_{mode}"
    started = time.monotonic()
    proc = subprocess.run([*CLI, "launch", "--map", str(big_map), "--mode", mode, "--t-max",
                           str(T_MAX), "--step", str(STEP), "--model", "factored", "--seed", "1",
                           "--bag", str(bag)], capture_output=True, text=True, timeout=900,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    return bag, time.monotonic() - started, proc.stdout


def largest_messages(bag) -> dict[str, int]:
    reader = BagReader(bag)
    largest: dict[str, int] = {}
    for message in reader.messages(set(reader.topics)):
        largest[message.topic] = max(largest.get(message.topic, 0), len(message.data))
    return largest


@pytest.mark.parametrize("mode", ["sync", "free"])
def test_launch_on_a_1e5_state_map_records_small_messages(tmp_path, launched, mode):
    bag, seconds, stdout = launched(mode)
    if mode == "sync":
        assert f"final (T={T_MAX}, {T_MAX // STEP} fits)" in stdout, stdout
    largest = largest_messages(bag)
    print(f"{mode}: {seconds:.1f} s; largest message per topic (bytes): {largest}")
    for topic, limit in SIZE_LIMITS.items():
        assert largest.get(topic, 0) <= limit, (topic, largest)
    assert BagReader(bag).topics["/mentor/state"].message_count == T_MAX + 1
    if mode == "sync":
        done = subprocess.run([*CLI, "learn", str(bag)], capture_output=True, text=True,
                              timeout=600, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        assert "equals the live learner's final fit" in done.stdout, done.stdout


def test_replaying_the_sync_bag_into_a_live_learner_equals_learn(tmp_path, launched, nodes,
                                                                 monitor):
    """The whole stream at once (rate 0): one stream may reach the learner hundreds of steps
    ahead of the other (seen: 800), which sync mode holds back until the phase is complete."""
    bag, _, _ = launched("sync")
    node, executor = monitor
    run = RunConfig.from_json((bag / RUN_FILE).read_text())
    # (the estimates do not depend on the evaluation: the refit skips it)
    expected = refit(BagReader(bag), run, evaluate=False)
    assert expected["recorded"]["same_fit"] and expected["fits"] == T_MAX // STEP
    params = params_file(tmp_path / "params.yaml", run.parameters())
    nodes.start("em_learner", node_command("em_learner", "--params-file", str(params),
                                           "-p", "min_subscribers:=1"))
    # its first estimate (before any data) says it is up: the mentor solved, the streams open
    assert spin_until(executor, lambda: node.fits, 300, nodes.alive), nodes.describe()
    nodes.start("replayer", node_command("replayer", "-p", f"bag:={bag}", "-p", "rate:=0.0",
                                         "-p", "min_subscribers:=1", "-p",
                                         "topics:=[/mentor/state, /observer/experience]"))
    assert spin_until(executor, lambda: node.last_T >= T_MAX, 300,
                      lambda: nodes.procs["em_learner"].poll() is None), nodes.describe()
    live, report = node.fits[-1], expected["fit_report"]
    keys = ("fit", "n_mentor", "n_observer", "log_likelihood", "em_iterations", "mentor_gaps",
            "observer_gaps", "rejected")
    assert {k: live[k] for k in keys} == {k: report[k] for k in keys}
    pi_hat = policy_from_json(expected["pi_hat"])
    # the last fit's policy travels on its own topic: wait for it
    assert spin_until(executor, lambda: node.policy == pi_hat, 30), nodes.describe()
    assert nodes.procs["replayer"].wait(60) == 0, nodes.describe()
    assert nodes.stop("em_learner") == 0, nodes.describe()
