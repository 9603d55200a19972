"""`imitation-ros launch` end to end: the nodes and the recorder over DDS (in a namespace), a bag
with the run's settings, the learning curve and the summary; bad arguments exit 2 with one line;
the launch file's way of stopping at t_max, over DDS."""

import subprocess
import sys

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message

from imitation_ros.bags import BagReader
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.ros import contract, system
from imitation_ros.ros.launcher import RUN_FILE
from imitation_ros.settings import SIMULATORS
from support.ros_support import start_as_launched
from support.side_by_side import Command, side_by_side

pytestmark = pytest.mark.ros
CLI = [sys.executable, "-m", "imitation_ros.cli.main", "launch"]


def test_launch_sync_leaves_bag_config_and_figure(tmp_path):
    bag = tmp_path / "bags" / "run1"
    proc = subprocess.run([*CLI, "--t-max", "400", "--model", "factored", "--seed", "2",
                           "--bag", str(bag), "--namespace", "run1"], capture_output=True,
                          text=True, timeout=240, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert "ignored by the monitor" not in proc.stdout      # the learner's statuses all pass
    run = RunConfig.from_json((bag / RUN_FILE).read_text())
    assert (run.model, run.mode, run.protocol.seed, run.protocol.t_max) == \
        ("factored", "sync", 2, 400)
    assert (bag / "learning_curve.png").stat().st_size > 10_000
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in metadata["topics_with_message_count"]}
    # every node and topic in the namespace
    assert counts["/run1/mentor/state"] == 401 and counts["/run1/observer/experience"] == 401
    assert counts["/run1/learner/dynamics"] >= 1
    # the summary's final numbers are the batch protocol's (same seed, same model)
    final = ImitationRun(run.protocol, "factored").run_all()[-1]
    assert f"pi error {final.pi_error:.3f}" in proc.stdout
    assert f"tau error {final.tau_error:.3f}" in proc.stdout


def test_launch_with_a_sensor_records_its_frames_and_learn_equals_the_live_learner(tmp_path):
    """`imitation-ros launch --observation pose --noise S --dropout D`: mentor_tracker between
    the mentor and the learner; the bag holds every frame (missed ones as not detected) and the
    run's sensor settings, `learn` on it refits to the live learner's estimates exactly, and the
    final numbers are the sensed batch protocol's."""
    from imitation_ros.experiments.noise import SensedRun

    bag = tmp_path / "bags" / "noisy"
    proc = subprocess.run([*CLI, "--t-max", "400", "--model", "factored", "--seed", "5",
                           "--observation", "pose", "--noise", "0.5", "--dropout", "0.2",
                           "--bag", str(bag)], capture_output=True, text=True, timeout=240,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run = RunConfig.from_json((bag / RUN_FILE).read_text())
    assert (run.observation_model, run.observation_noise, run.observation_dropout) == \
        ("pose", 0.5, 0.2)
    reader = BagReader(bag)
    assert reader.topics["/mentor/observation"].message_count == 401
    assert reader.topics["/mentor/observation"].msgtype == \
        "geometry_msgs/msg/PoseWithCovarianceStamped"
    learn = subprocess.run([sys.executable, "-m", "imitation_ros.cli.main", "learn", str(bag),
                            "--model", "factored"], capture_output=True, text=True, timeout=120)
    assert learn.returncode == 0, learn.stderr
    assert "equals the live learner's final fit" in learn.stdout, learn.stdout
    final = SensedRun(run.protocol, "factored", 0, run.sensor(), "aware").run_all()[-1]
    assert f"pi error {final.pi_error:.3f}" in proc.stdout
    assert f"tau error {final.tau_error:.3f}" in proc.stdout


def launch_with(case, args, message):
    return Command([*CLI, *args], cwd=case.directory)


@side_by_side(launch_with)       # (they exit before any node starts: side by side)
@pytest.mark.parametrize("args,message", [
    (["--map", "/nonexistent.map"], "cannot read the map file"),
    (["--t-max", "300"], "must be a multiple of step"),
    (["--mode", "free", "--rate", "0"], "--rate: rate must be in [0.01, 1e+06], got 0.0"),
    (["--namespace", "1run"], "namespace '1run': expected names of letters"),
    (["--observation", "cell", "--noise", "2"], "rho must be in [0, 1], got 2.0"),
    (["--dropout", "0.2"], "the exact observation model has no noise, dropout or window"),
    (["--window", "100"], "the exact observation model has no noise, dropout or window"),
    (["--observation", "cell", "--window", "-1"], "observation_window must be >= 0, got -1"),
])
def test_launch_bad_arguments(outcome, args, message):
    proc = outcome.proc
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("mode", ["sync", "free"])
def test_the_launch_files_stop_at_t_max_over_dds(tmp_path, nodes, mode):
    """The nodes with the launch file's parameters, stopped as its exit handlers stop them: the
    simulators exit by themselves at t_max, END_OF_RUN's exit stops the learner, the learner's
    the rest. The bag has the learner's fit at t_max, its policy and its final tau."""
    t_max, bag = 400, tmp_path / "bag"
    run = RunConfig(ProtocolConfig(t_max=t_max, step=200, seed=1), mode=mode, rate=500.0)
    start_as_launched(nodes, tmp_path, run, bag)
    for simulator in SIMULATORS:       # by themselves
        assert nodes.procs[simulator].wait(120) == 0, nodes.describe()
    assert nodes.stop("em_learner") == 0, nodes.describe()
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()
    assert "t_max = 400 reached: exiting" in nodes.stderr(system.END_OF_RUN)

    reader = BagReader(bag)
    statuses = [contract.decode_diagnostics(deserialize_message(m.data, DiagnosticArray))[0]
                for m in reader.messages(["/learner/diagnostics"])]
    assert statuses[-1]["T"] == t_max and statuses[-1]["fit"] == t_max // 200
    policies = list(reader.messages(["/learner/policy"]))
    assert len(policies) == len(statuses) and len(list(reader.messages(["/learner/dynamics"])))
