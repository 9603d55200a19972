"""Bad files and settings: a clear one-line error naming the problem, a non-zero exit, no
traceback, nothing overwritten. Every node and command is run as the user runs it (a process).

Files: truncated, corrupted and wrong-topic bags (for `imitation-ros learn` and the replayer),
bad maps, corrupt or foreign learner checkpoints, an existing bag directory. Settings: values out
of range and values of the wrong type for each node.
"""

import hashlib
import subprocess
import sys

import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from imitation_ros.bags import BagWriter
from imitation_ros.learning.checkpoint import save_checkpoint
from imitation_ros.ros import contract
from support.reliability_support import MDP, reference_learner
from support.ros_support import node_command

pytestmark = pytest.mark.ros
TIMEOUT = 60


def run(command):
    return subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT,
                          stdin=subprocess.DEVNULL)


def assert_user_error(proc, *words):
    """Exit 2 and one line of error naming the problem (rclpy's INFO logs aside)."""
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert len(errors) == 1, proc.stderr
    for word in words:
        assert word in errors[0], (word, proc.stderr)


def digest(path):
    """A digest of a file or of every file under a directory (to see nothing changed)."""
    files = sorted(path.rglob("*")) if path.is_dir() else [path]
    return hashlib.sha256(b"".join(f.name.encode() + f.read_bytes()
                                   for f in files if f.is_file())).hexdigest()


# -- files -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """A good stream bag and broken variants of it."""
    root = tmp_path_factory.mktemp("bad_bags")
    good = root / "good"
    with BagWriter(good, chunk_size=4096) as writer:
        writer.add_topic("/mentor/state", "std_msgs/msg/Int64MultiArray",
                         [contract.MENTOR_STATE.qos])
        for step in range(2000):
            writer.write("/mentor/state", serialize_message(
                contract.encode_mentor_state(step, step == 0, step % MDP.n_states)), step + 1)
    mcap, = good.glob("*.mcap")
    data = mcap.read_bytes()
    variants = {"good": good}
    # (neutral directory names: the errors must say what is wrong, not echo the path)
    for name, content in (("half", data[:len(data) // 2]),
                          ("zeroed", data[:len(data) // 3] + bytes(512) +
                           data[len(data) // 3 + 512:])):
        bag = root / name
        bag.mkdir()
        (bag / mcap.name).write_bytes(content)
        (bag / "metadata.yaml").write_bytes((good / "metadata.yaml").read_bytes())
        variants[name] = bag
    wrong = root / "wrong_topics"
    with BagWriter(wrong) as writer:
        writer.add_topic("/chatter", "std_msgs/msg/String", [contract.MENTOR_STATE.qos])
        writer.write("/chatter", serialize_message(String(data="hello")), 1)
    variants["wrong_topics"] = wrong
    variants["not_a_bag"] = root / "not_a_bag.mcap"
    variants["not_a_bag"].write_text("this is not an MCAP file\n")
    return variants


LEARN = [sys.executable, "-m", "imitation_ros.cli.main", "learn"]


@pytest.mark.parametrize("name,words", [
    ("half", ["not a readable MCAP file"]), ("zeroed", ["damaged", "crc validation failed"]),
    ("wrong_topics", ["no mentor/state", "/chatter"]),
    ("not_a_bag", ["not_a_bag.mcap", "not a readable MCAP file"]),
])
def test_learn_refuses_a_bad_bag_and_writes_nothing(bags, tmp_path, name, words):
    out = tmp_path / "estimates.json"
    out.write_text("earlier results\n")
    proc = run([*LEARN, str(bags[name]), "--out", str(out)])
    assert_user_error(proc, *words)
    assert out.read_text() == "earlier results\n"


def test_learn_refuses_a_bad_map(bags, tmp_path):
    bad_map = tmp_path / "bad.map"
    bad_map.write_text("S.X\n..G\n")
    assert_user_error(run([*LEARN, str(bags["good"]), "--map", str(bad_map)]), "bad.map")


@pytest.mark.parametrize("name,words", [
    ("half", ["not a readable MCAP file"]), ("zeroed", ["damaged", "crc validation failed"]),
    ("not_a_bag", ["not_a_bag.mcap", "not a readable MCAP file"]),
])
def test_replayer_refuses_a_bad_bag(bags, name, words):
    before = digest(bags[name])
    assert_user_error(run(node_command("replayer", "-p", f"bag:={bags[name]}")), *words)
    assert digest(bags[name]) == before


def test_replayer_refuses_topics_not_in_the_bag(bags):
    proc = run(node_command("replayer", "-p", f"bag:={bags['wrong_topics']}",
                            "-p", "topics:=[/mentor/state]"))
    assert_user_error(proc, "not in the bag", "/mentor/state", "/chatter")


def test_recorder_leaves_an_existing_bag_alone(bags):
    before = digest(bags["good"])
    assert_user_error(run(node_command("recorder", "-p", f"bag:={bags['good']}")), "exists")
    assert digest(bags["good"]) == before


def test_learner_refuses_a_corrupt_or_foreign_checkpoint_and_keeps_it(tmp_path):
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip archive")
    foreign = tmp_path / "foreign.npz"
    save_checkpoint(reference_learner("factored", 0), foreign)
    for path, words in ((corrupt, ["corrupt.npz", "corrupted or truncated"]),
                        (foreign, ["foreign.npz", "other settings", "factored"])):
        before = path.read_bytes()
        assert_user_error(run(node_command("em_learner", "-p", f"checkpoint_path:={path}")),
                          *words)
        assert path.read_bytes() == before


# -- settings ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bad_map(tmp_path_factory):
    path = tmp_path_factory.mktemp("maps") / "no_goal.map"
    path.write_text("S..\n.#.\n...\n")
    return path


SETTINGS = [
    ("em_learner", ["refit_every:=-5"], ["refit_every", ">= 1"]),
    ("em_learner", ["refit_every:=often"], ["refit_every", "expected int"]),
    ("em_learner", ["model:=deep"], ["model", "deep"]),
    ("em_learner", ["em_n_iter:=0"], ["em_n_iter", "in [1, 1000000]", "got 0"]),
    ("em_learner", ["n_states:=-3"], ["n_states", ">= 0"]),
    ("em_learner", ["tau_prior:=-1.0"], ["tau_prior"]),
    ("em_learner", ["em_init:=zeros"], ["init", "zeros"]),
    ("em_learner", ["evaluate:=true", "slip:=2.0"], ["slip", "2.0"]),
    ("em_learner", ["map_file:=/nonexistent/world.map"], ["/nonexistent/world.map"]),
    ("em_learner", ["checkpoint_path:=/nonexistent/learner.npz"], ["checkpoint_path"]),
    ("mentor_sim", ["slip:=2.0"], ["slip", "2.0"]),
    ("mentor_sim", ["gamma:=1.5"], ["gamma"]),
    ("mentor_sim", ["refit_every:=0"], ["refit_every", ">= 1"]),
    ("mentor_sim", ["t_max:=-1"], ["t_max", ">= 0"]),
    ("mentor_sim", ["mode:=free", "rate:=0.0"], ["rate", "in [0.01, 1e+06]"]),
    ("mentor_sim", ["seed:=lucky"], ["seed", "expected int"]),
    ("mentor_sim", ["map_file:=/nonexistent/world.map"], ["/nonexistent/world.map"]),
    ("mentor_sim", ["map_file:={bad_map}"], ["no_goal.map"]),
    ("observer_agent", ["epsilon_start:=2.0"], ["epsilon"]),
    ("observer_agent", ["min_subscribers:=-1"], ["min_subscribers", "in [0, 1000]"]),
    ("observer_agent", ["rate:=fast"], ["rate", "expected float"]),
    ("recorder", ["chunk_size:=0"], ["chunk_size"]),
    ("recorder", ["compression:=lz9"], ["compression", "lz9"]),
    ("replayer", ["bag:={bad_map}", "rate:=-1.0"], ["rate", "in [0, 1e+06]"]),
]


@pytest.mark.parametrize("executable,args,words", SETTINGS,
                         ids=[f"{e}-{' '.join(a)}" for e, a, _ in SETTINGS])
def test_bad_parameter_is_named_in_one_line(executable, args, words, bad_map, tmp_path):
    ros_args = []
    for arg in args:
        ros_args += ["-p", arg.format(bad_map=bad_map)]
    if executable == "recorder":
        ros_args += ["-p", f"bag:={tmp_path / 'bag'}"]
    proc = run(node_command(executable, *ros_args))
    assert_user_error(proc, *words)
    assert not (tmp_path / "bag").exists()

