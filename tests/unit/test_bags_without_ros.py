"""The bag side needs no ROS: `bag info`, `bag repair` and `learn` run in a process where rclpy,
rpyutils, rosidl, ament_index_python and every message package are blocked from import, on a bag
written here (with rclpy) as a live run leaves it. `learn` decodes the streams from the bag's own
schemas and must equal a LearnerSession fed the same values directly, and the live learner's
recorded fits."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from imitation_ros.bags import BagReader
from imitation_ros.bags.refit import dynamics_from_json, policy_from_json
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.messages import CompactPolicy
from support.bag_support import rosbags_convert, settings_flags, write_live_bag

MODEL = "unfactored"
#: Where a bad mentor/state message (a wrong layout label) goes into the stream.
BAD_AT = 57

#: Installed before anything else in the child: every ROS module's import fails there.
BLOCKER = r"""
import importlib.abc, re, sys
ROS = re.compile(r"rclpy|rpyutils|rosidl_\w+|ament_index_python|\w+_msgs|\w+_interfaces")
class NoROS(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if ROS.fullmatch(name.split(".")[0]):
            raise ImportError(f"{name} is blocked in this test")
sys.meta_path.insert(0, NoROS())
"""

COMMANDS = BLOCKER + """
import importlib, json
for module in ("imitation_ros.bags", "imitation_ros.bags.reader", "imitation_ros.bags.format",
               "imitation_ros.bags.info", "imitation_ros.bags.repair", "imitation_ros.bags.refit",
               "imitation_ros.bags.foreign"):
    importlib.import_module(module)
from imitation_ros.cli.main import main
bag, killed, repaired, estimates, sqlite, sqlite_estimates, *flags = sys.argv[1:]
codes = [main(["bag", "info", bag]), main(["bag", "repair", killed, "--out", repaired]),
         main(["learn", bag, "--out", estimates]),
         main(["learn", sqlite, *flags, "--out", sqlite_estimates])]
loaded = sorted(name for name in sys.modules if ROS.fullmatch(name.split(".")[0]))
print(json.dumps({"codes": codes, "ros_modules": loaded}))
"""


@pytest.fixture(scope="module")
def live_bag(tmp_path_factory):
    """A bag as the recorder leaves it (one message breaking the contract), and the session of
    the learner fed its streams directly."""
    config = RunConfig(ProtocolConfig(t_max=200, step=100, seed=6), model=MODEL)
    path = tmp_path_factory.mktemp("live") / "bag"
    session, fits = write_live_bag(path, config, bad_at=BAD_AT)
    assert len(fits) == 2 and session.learner.rejected == {"mentor_bad_layout": 1}
    return path, config, session, fits[-1]


def test_info_repair_and_learn_run_with_ros_blocked(live_bag, tmp_path):
    path, config, session, last_fit = live_bag
    (mcap,) = path.glob("*.mcap")
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / mcap.name).write_bytes(mcap.read_bytes()[:mcap.stat().st_size * 2 // 3])
    repaired, estimates = tmp_path / "repaired", tmp_path / "estimates.json"
    sqlite, sqlite_estimates = tmp_path / "sqlite", tmp_path / "sqlite_estimates.json"
    rosbags_convert(path, sqlite)       # (rosbags' storage: sqlite3, no run settings)
    done = subprocess.run([sys.executable, "-c", COMMANDS, str(path), str(killed),
                           str(repaired), str(estimates), str(sqlite), str(sqlite_estimates),
                           *settings_flags(config)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    *printed, last = done.stdout.splitlines()
    assert json.loads(last) == {"codes": [0, 0, 0, 0], "ros_modules": []}, done.stderr
    printed = "\n".join(printed)

    # bag info: every topic with its count and the QoS offered
    reader = BagReader(path)
    for topic, info in reader.topics.items():
        line = rf"\n  {re.escape(topic)} +{info.msgtype}  {info.message_count} msgs  \[reliable, "
        assert re.search(line, printed), (line, printed)
    assert "metadata: imitation_ros/run" in printed

    # bag repair: a prefix of the recording, every message intact
    kept = BagReader(repaired)
    assert f"{kept.message_count} messages kept" in printed
    original = list(reader.messages())
    assert 0 < kept.message_count < len(original)
    assert list(kept.messages()) == original[:kept.message_count]

    # learn: the estimates of the learner fed directly, and the recorded fits matched
    assert "equals the live learner's final fit" in printed
    result = json.loads(estimates.read_text())["models"][MODEL]
    assert result["fits"] == session.learner.fits == 2
    # (compact: the rows that are not uniform, as learner/policy carries them)
    assert policy_from_json(result["pi_hat"]) == CompactPolicy.of(session.learner.pi_hat)
    assert np.array_equal(policy_from_json(result["pi_hat"]).dense(), session.learner.pi_hat)
    # (the dense [S, A] list an earlier learn wrote reads as the same policy)
    assert policy_from_json(session.learner.pi_hat.tolist()) == policy_from_json(result["pi_hat"])
    assert np.array_equal(dynamics_from_json(result["tau_hat"]).dense(),
                          session.dynamics().dense())
    assert result["counts"]["rejected"] == {"mentor_bad_layout": 1}
    assert all(result["recorded"][same] for same in ("same_fit", "same_policy", "same_dynamics"))
    timing = ("fit_seconds",)
    assert {k: v for k, v in result["fit_report"].items() if k not in timing} == \
        {k: v for k, v in json.loads(json.dumps(last_fit)).items() if k not in timing}
    # and from the sqlite3 storage, through rosbags, with the settings given
    from_sqlite = json.loads(sqlite_estimates.read_text())["models"][MODEL]
    assert from_sqlite["recorded"] == result["recorded"]
    assert {k: from_sqlite[k] for k in ("fits", "pi_hat", "tau_hat", "counts")} == \
        {k: result[k] for k in ("fits", "pi_hat", "tau_hat", "counts")}
