"""`imitation-ros launch` end to end: the nodes and the recorder over DDS, a bag with the run's
settings, the learning curve and the summary; bad arguments exit 2 with one line."""

import subprocess
import sys

import pytest
import yaml

from imitation_ros.config import RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.ros.launcher import RUN_FILE

pytestmark = pytest.mark.ros
CLI = [sys.executable, "-m", "imitation_ros.cli.main", "launch"]


def test_launch_sync_leaves_bag_config_and_figure(tmp_path):
    bag = tmp_path / "bags" / "run1"
    proc = subprocess.run([*CLI, "--t-max", "400", "--model", "factored", "--seed", "2",
                           "--bag", str(bag)], capture_output=True, text=True, timeout=240,
                          cwd=tmp_path)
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
    assert counts["/mentor/state"] == 401 and counts["/observer/experience"] == 401
    assert counts["/learner/dynamics"] >= 1
    # the summary's final numbers are the batch protocol's (same seed, same model)
    final = ImitationRun(run.protocol, "factored").run_all()[-1]
    assert f"pi error {final.pi_error:.3f}" in proc.stdout
    assert f"tau error {final.tau_error:.3f}" in proc.stdout


@pytest.mark.parametrize("args,message", [
    (["--map", "/nonexistent.map"], "cannot read the map file"),
    (["--t-max", "300"], "must be a multiple of step"),
    (["--mode", "free", "--rate", "0"], "--rate: rate must be in [0.01, 1e+06], got 0.0"),
])
def test_launch_bad_arguments(tmp_path, args, message):
    proc = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
