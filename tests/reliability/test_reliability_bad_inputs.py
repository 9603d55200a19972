"""Bad files and settings: a clear one-line error naming the problem, a non-zero exit, no
traceback, nothing overwritten. Every node and command is run as the user runs it (a process);
the one-command cases of the module run side by side (support/side_by_side.py), each in a
directory of its own, before the first of them checks its outcome.

Files: truncated, corrupted and wrong-topic bags (for `imitation-ros learn` and the replayer),
bad maps (broken, not UTF-8, too large), corrupt or foreign learner checkpoints, an existing bag
directory, outputs that exist already or cannot be written, a params file that is not YAML, an
output pipe nobody reads. Settings: values out of range and values of the wrong type for each
node and command.
"""

import hashlib
import os
import subprocess
import sys

import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from imitation_ros.bags import BagWriter
from imitation_ros.learning.checkpoint import save_checkpoint
from imitation_ros.ros import contract
from support.bag_support import DEFAULT_FLAGS
from support.reliability_support import MDP, reference_learner
from support.ros_support import node_command
from support.side_by_side import side_by_side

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


CLI = [sys.executable, "-m", "imitation_ros.cli.main"]
LEARN = [*CLI, "learn", *DEFAULT_FLAGS]      # (its bags hold no run settings)


def learn_over_earlier_results(case, name, words):
    out = case.directory / "estimates.json"
    out.write_text("earlier results\n")
    return [*LEARN, str(case.fixture("bags")[name]), "--out", str(out), "--force"]


@side_by_side(learn_over_earlier_results)
@pytest.mark.parametrize("name,words", [
    ("half", ["not a readable MCAP file"]), ("zeroed", ["damaged", "crc validation failed"]),
    ("wrong_topics", ["no mentor/state", "/chatter"]),
    ("not_a_bag", ["not_a_bag.mcap", "not a readable MCAP file"]),
])
def test_learn_refuses_a_bad_bag_and_writes_nothing(outcome, name, words):
    assert_user_error(outcome.proc, *words)
    assert (outcome.directory / "estimates.json").read_text() == "earlier results\n"


def learn_on_a_bad_map(case):
    bad_map = case.directory / "bad.map"
    bad_map.write_text("S.X\n..G\n")
    return [*LEARN, str(case.fixture("bags")["good"]), "--map", str(bad_map)]


@side_by_side(learn_on_a_bad_map)
def test_learn_refuses_a_bad_map(outcome):
    assert_user_error(outcome.proc, "bad.map")


def test_learn_writes_over_an_existing_output_only_with_force(bags, tmp_path):
    out = tmp_path / "estimates.json"
    out.write_text("earlier results\n")
    assert_user_error(run([*LEARN, str(bags["good"]), "--out", str(out)]), "exists already",
                      "--force")
    assert out.read_text() == "earlier results\n"
    done = run([*LEARN, str(bags["good"]), "--out", str(out), "--force"])
    assert done.returncode == 0, done.stderr
    assert '"models"' in out.read_text()


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    """Map files no command or node may choke on."""
    root = tmp_path_factory.mktemp("bad_maps")
    files = {"latin1": "S.G\n.\xe9.\n".encode("latin-1"),
             "twenty_flags": ("S" + "F" * 20 + "G\n").encode(),
             "huge": ("S" + "." * 1999 + "\n" + ("." * 2000 + "\n") * 1998 + "." * 1999 +
                      "G\n").encode()}
    for name, content in files.items():
        (root / f"{name}.map").write_bytes(content)
    return {name: root / f"{name}.map" for name in files}


MAP_ERRORS = {"latin1": ["latin1.map", "not UTF-8 text (byte 0xe9 at offset 5)"],
              "twenty_flags": ["twenty_flags.map", "too large", "22 open cells and 20 flags",
                               "23,068,672 states", "limit of 2,000,000"],
              "huge": ["huge.map", "too large", "4,000,000 open cells and 0 flags",
                       "limit of 2,000,000"]}
MAP_COMMANDS = {"launch": ["launch", "--no-bag"],
                "fig2a": ["experiment", "fig2a", "--runs", "1", "--t-max", "200"],
                "fig2b": ["experiment", "fig2b", "--runs", "1", "--methods", "uniform"]}


def command_on_a_bad_map(case, command, name):
    out = ["--out", str(case.directory / "out")] if command != "launch" else []
    return [*CLI, *MAP_COMMANDS[command], "--map", str(case.fixture("maps")[name]), *out]


@side_by_side(command_on_a_bad_map)
@pytest.mark.parametrize("command", MAP_COMMANDS)
@pytest.mark.parametrize("name", MAP_ERRORS)
def test_commands_refuse_a_bad_map_up_front(outcome, command, name):
    assert_user_error(outcome.proc, *MAP_ERRORS[name])
    assert not (outcome.directory / "out").exists()


def node_on_a_bad_map(case, executable, name):
    return node_command(executable, "-p", f"map_file:={case.fixture('maps')[name]}")


@side_by_side(node_on_a_bad_map)
@pytest.mark.parametrize("executable", ["em_learner", "mentor_sim", "observer_agent"])
@pytest.mark.parametrize("name", MAP_ERRORS)
def test_nodes_refuse_a_bad_map(outcome, executable, name):
    assert_user_error(outcome.proc, *MAP_ERRORS[name])


def fig2a_on_a_flagless_map(case):
    flagless = case.directory / "flagless.map"
    flagless.write_text("S.G\n")
    return [*CLI, "experiment", "fig2a", "--runs", "1", "--t-max", "200", "--workers", "1",
            "--map", str(flagless), "--out", str(case.directory / "out")]


@side_by_side(fig2a_on_a_flagless_map)
def test_a_map_without_flags_runs_to_the_end(outcome):
    """No reward anywhere: the mentor's value is 0, the summary's V/V* is undefined, not a
    division by zero."""
    done = outcome.proc
    assert done.returncode == 0, done.stderr
    assert "mentor V(start) = 0.000" in done.stdout and "nan" in done.stdout
    assert (outcome.directory / "out" / "results.json").is_file()


# -- outputs -----------------------------------------------------------------------------------
@pytest.mark.parametrize("experiment", ["fig2a", "fig2b"])
def test_experiments_write_over_earlier_results_only_with_force(tmp_path, experiment):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text("earlier results\n")
    command = [*CLI, "experiment", experiment, "--runs", "1", "--workers", "1", "--out", str(out),
               *(["--t-max", "200", "--model", "factored"] if experiment == "fig2a" else
                 ["--methods", "uniform"])]
    before = digest(out)
    assert_user_error(run(command), str(out), "results.json already", "--force")
    assert digest(out) == before
    done = run([*command, "--force"])
    assert done.returncode == 0, done.stderr
    assert '"config"' in (out / "results.json").read_text()


def output_into_a_file_or_missing_directory(case, command, words):
    a_file = case.directory / "a_file"
    a_file.write_text("not a directory\n")
    fill = {"bag": case.fixture("bags")["good"], "tmp": case.directory, "file": a_file}
    case.notes["before"] = digest(case.directory)
    return [*CLI, *(arg.format(**fill) for arg in command)]


@side_by_side(output_into_a_file_or_missing_directory)
@pytest.mark.parametrize("command,words", [
    (["learn", "{bag}", "--out", "{tmp}"], ["is a directory"]),
    (["learn", "{bag}", "--out", "{file}/estimates.json"], ["a_file is not a directory"]),
    (["experiment", "fig2a", "--runs", "1", "--out", "{file}"], ["a_file is not a directory"]),
    (["experiment", "fig2b", "--runs", "1", "--out", "{file}"], ["a_file is not a directory"]),
    (["experiment", "fig2a", "--runs", "1", "--out", "{file}/sub"], ["a_file is not a directory"]),
    (["bag", "repair", "{bag}", "--out", "{tmp}/missing/dir/repaired"],
     ["no directory", "missing/dir"]),
], ids=["learn-dir", "learn-under-file", "fig2a-file", "fig2b-file", "fig2a-under-file",
        "repair-missing-dir"])
def test_an_output_that_cannot_be_written_is_refused_up_front(outcome, command, words):
    assert_user_error(outcome.proc, *words)
    assert digest(outcome.directory) == outcome.notes["before"]


def test_output_into_a_closed_pipe_ends_quietly(bags):
    """`imitation-ros bag info BAG | head -1`, with the reader gone before the first write."""
    reader, writer = os.pipe()
    os.close(reader)
    try:
        proc = subprocess.run([*CLI, "bag", "info", str(bags["good"])], stdout=writer,
                              stderr=subprocess.PIPE, text=True, timeout=TIMEOUT,
                              stdin=subprocess.DEVNULL)
    finally:
        os.close(writer)
    assert proc.returncode == 141, proc.stderr      # 128 + SIGPIPE, as if the pipe had killed it
    assert proc.stderr == ""


def node_on_a_broken_params_file(case):
    broken = case.directory / "broken.yaml"
    broken.write_text("/**:\n  ros__parameters: [slip: 0.2\n")
    return node_command("mentor_sim", "--params-file", str(broken))


@side_by_side(node_on_a_broken_params_file)
def test_node_refuses_a_params_file_that_is_not_yaml(outcome):
    assert_user_error(outcome.proc, "cannot start", "params file", "broken.yaml")


# (the module's bags are read by several commands at once: none may write them)
def replayer_of_a_bad_bag(case, name, words):
    bag = case.fixture("bags")[name]
    case.notes["before"] = digest(bag)
    return node_command("replayer", "-p", f"bag:={bag}")


@side_by_side(replayer_of_a_bad_bag)
@pytest.mark.parametrize("name,words", [
    ("half", ["not a readable MCAP file"]), ("zeroed", ["damaged", "crc validation failed"]),
    ("not_a_bag", ["not_a_bag.mcap", "not a readable MCAP file"]),
])
def test_replayer_refuses_a_bad_bag(outcome, bags, name, words):
    assert_user_error(outcome.proc, *words)
    assert digest(bags[name]) == outcome.notes["before"]


def replayer_of_other_topics(case):
    return node_command("replayer", "-p", f"bag:={case.fixture('bags')['wrong_topics']}",
                        "-p", "topics:=[/mentor/state]")


@side_by_side(replayer_of_other_topics)
def test_replayer_refuses_topics_not_in_the_bag(outcome):
    assert_user_error(outcome.proc, "not in the bag", "/mentor/state", "/chatter")


def recorder_into_an_existing_bag(case):
    case.notes["before"] = digest(case.fixture("bags")["good"])
    return node_command("recorder", "-p", f"bag:={case.fixture('bags')['good']}")


@side_by_side(recorder_into_an_existing_bag)
def test_recorder_leaves_an_existing_bag_alone(outcome, bags):
    assert_user_error(outcome.proc, "exists")
    assert digest(bags["good"]) == outcome.notes["before"]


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
    ("em_learner", ["value_tol:=0"], ["value_tol", "expected float"]),
    ("mentor_sim", ["value_tol:=0.0"], ["value_tol", "in [1e-15, 1]", "got 0.0"]),
    ("mentor_sim", ["mode:=free", "rate:=.nan"], ["rate", "in [0.01, 1e+06]", "got nan"]),
    ("observer_agent", ["rate:=1e-300"], ["rate", "in [0.01, 1e+06]", "got 1e-300"]),
    ("recorder", ["discovery_period:=-1"], ["discovery_period", "expected float"]),
    ("recorder", ["discovery_period:=-1.0"], ["discovery_period", "in [0.01, 3600]"]),
    ("em_learner", ["tau_prior:=.nan"], ["tau_prior", "in [0, 1e+06]", "got nan"]),
]


def node_with_a_bad_parameter(case, executable, args, words):
    ros_args = []
    for arg in args:
        ros_args += ["-p", arg.format(bad_map=case.fixture("bad_map"))]
    if executable == "recorder":
        ros_args += ["-p", f"bag:={case.directory / 'bag'}"]
    return node_command(executable, *ros_args)


@side_by_side(node_with_a_bad_parameter)
@pytest.mark.parametrize("executable,args,words", SETTINGS,
                         ids=[f"{e}-{' '.join(a)}" for e, a, _ in SETTINGS])
def test_bad_parameter_is_named_in_one_line(outcome, executable, args, words):
    assert_user_error(outcome.proc, *words)
    assert not (outcome.directory / "bag").exists()


def command_with_a_negative_seed(case, command):
    out = [] if command[0] in ("launch", "learn") else ["--out", str(case.directory / "o")]
    return [*CLI, *(arg.format(bag=case.fixture("bags")["good"]) for arg in command),
            "--seed", "-1", *out]


@side_by_side(command_with_a_negative_seed)
@pytest.mark.parametrize("command", [["launch"], ["learn", "{bag}"],
                                     ["experiment", "fig2a", "--runs", "1"],
                                     ["experiment", "fig2b", "--runs", "1"]],
                         ids=["launch", "learn", "fig2a", "fig2b"])
def test_a_negative_seed_is_refused(outcome, command):
    assert_user_error(outcome.proc, "--seed", "seed must be >= 0, got -1")
    assert not (outcome.directory / "o").exists()
