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
from rclpy.serialization import serialize_message

from imitation_ros.bags import BagReader, BagWriter, type_name_of
from imitation_ros.bags.format import METADATA_RECORD
from imitation_ros.bags.refit import dynamics_from_json, session_settings
from imitation_ros.config import ProtocolConfig, RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.session import LearnerSession
from imitation_ros.messages import Experience, MentorState
from imitation_ros.ros import contract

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
               "imitation_ros.bags.info", "imitation_ros.bags.repair", "imitation_ros.bags.refit"):
    importlib.import_module(module)
from imitation_ros.cli.main import main
bag, killed, repaired, estimates = sys.argv[1:]
codes = [main(["bag", "info", bag]), main(["bag", "repair", killed, "--out", repaired]),
         main(["learn", bag, "--out", estimates])]
loaded = sorted(name for name in sys.modules if ROS.fullmatch(name.split(".")[0]))
print(json.dumps({"codes": codes, "ros_modules": loaded}))
"""


def streams(config: ProtocolConfig):
    """The mentor's and the observer's messages of one protocol run (as plain values, with
    the log time order of the bag), from the protocol's own simulators."""
    run = ImitationRun(config, MODEL)
    out = [("mentor", MentorState(0, True, run.mentor_env.state)),
           ("observer", Experience(0, True, run.observer_env.state, -1))]
    for step in range(1, config.t_max + 1):
        state, _ = run.mentor_step()
        out.append(("mentor", MentorState(step, False, state)))
        state, action, _ = run.observer_step()
        out.append(("observer", Experience(step, False, state, action)))
    return out


@pytest.fixture(scope="module")
def live_bag(tmp_path_factory):
    """A bag as the recorder leaves it: the run's config, the learner's input streams (one
    message breaking the contract) and what a learner fed them directly published after each
    fit; and that learner's session."""
    config = ProtocolConfig(t_max=200, step=100, seed=6)
    run_config = RunConfig(config, model=MODEL)
    session = LearnerSession(**session_settings(MODEL, run_config, None, None))
    path = tmp_path_factory.mktemp("live") / "bag"
    topics = {"mentor": "/mentor/state", "observer": "/observer/experience",
              "policy": "/learner/policy", "dynamics": "/learner/dynamics",
              "diagnostics": "/learner/diagnostics"}
    fits = []
    with BagWriter(path, chunk_size=4096) as writer:
        writer.add_metadata(METADATA_RECORD, {"config": run_config.to_json()})
        for topic in topics.values():
            spec = contract.TOPICS[topic.lstrip("/")]
            writer.add_topic(topic, type_name_of(spec.msg_type), [spec.qos])
        clock = iter(range(1, 10 ** 6))

        def publish(kind, msg):
            writer.write(topics[kind], serialize_message(msg), log_time=next(clock))

        for i, (who, value) in enumerate(streams(config)):
            if i == BAD_AT:
                bad = contract.encode_mentor_state(1, False, 0)
                bad.layout.dim[0].label = "state"
                publish("mentor", bad)
                session.reject("mentor", "bad_layout")
            if who == "mentor":
                publish(who, contract.encode_mentor_state(*value))
                session.mentor(value)
            else:
                publish(who, contract.encode_experience(*value))
                session.experience(value)
            while session.fit_due():
                fits.append(session.fit())
                publish("policy", contract.encode_policy(session.learner.pi_hat))
                publish("diagnostics", contract.encode_diagnostics("/em_learner", "fit",
                                                                   fits[-1]))
        publish("dynamics", contract.encode_dynamics(session.dynamics()))
    assert len(fits) == 2 and session.learner.rejected == {"mentor_bad_layout": 1}
    return path, session, fits[-1]


def test_info_repair_and_learn_run_with_ros_blocked(live_bag, tmp_path):
    path, session, last_fit = live_bag
    (mcap,) = path.glob("*.mcap")
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / mcap.name).write_bytes(mcap.read_bytes()[:mcap.stat().st_size * 2 // 3])
    repaired, estimates = tmp_path / "repaired", tmp_path / "estimates.json"
    done = subprocess.run([sys.executable, "-c", COMMANDS, str(path), str(killed),
                           str(repaired), str(estimates)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    *printed, last = done.stdout.splitlines()
    assert json.loads(last) == {"codes": [0, 0, 0], "ros_modules": []}, done.stderr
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
    assert np.array_equal(result["pi_hat"], session.learner.pi_hat)
    assert np.array_equal(dynamics_from_json(result["tau_hat"]).dense(),
                          session.dynamics().dense())
    assert result["counts"]["rejected"] == {"mentor_bad_layout": 1}
    assert all(result["recorded"][same] for same in ("same_fit", "same_policy", "same_dynamics"))
    timing = ("fit_seconds",)
    assert {k: v for k, v in result["fit_report"].items() if k not in timing} == \
        {k: v for k, v in json.loads(json.dumps(last_fit)).items() if k not in timing}
