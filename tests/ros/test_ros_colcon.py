"""The `ros2 run` contract: colcon builds the package, and its executables resolve the way
ros2run resolves them (ament index -> <prefix>/lib/imitation_ros/<exe>) and run over DDS."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rclpy.serialization import serialize_message

from imitation_ros.ros.monitor import spin_until
from support import REPO

pytestmark = pytest.mark.ros

EXECUTABLES = ("mentor_sim", "observer_agent", "em_learner")


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    base = tmp_path_factory.mktemp("colcon")
    venv_bin = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": f"{venv_bin}{os.pathsep}{os.environ['PATH']}",
           "VIRTUAL_ENV": str(Path(venv_bin).parent)}
    proc = subprocess.run(
        ["colcon", "--log-base", str(base / "log"), "build", "--base-paths", str(REPO),
         "--build-base", str(base / "build"), "--install-base", str(base / "install")],
        cwd=base, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return base / "install"


def ros2run_path(install: Path, executable: str) -> Path:
    """What `ros2 run imitation_ros <executable>` runs, found as ros2cli finds it."""
    script = ("import os, sys\n"
              "from ament_index_python.packages import get_package_prefix\n"
              "prefix = get_package_prefix('imitation_ros')\n"
              "path = os.path.join(prefix, 'lib', 'imitation_ros', sys.argv[1])\n"
              "assert os.path.isfile(path) and os.access(path, os.X_OK), path\n"
              "print(path)\n")
    env = {**os.environ, "AMENT_PREFIX_PATH": str(install / "imitation_ros")}
    out = subprocess.run([sys.executable, "-c", script, executable], env=env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return Path(out.stdout.strip())


def test_colcon_install_layout(install):
    prefix = install / "imitation_ros"
    assert (prefix / "share/ament_index/resource_index/packages/imitation_ros").is_file()
    assert (prefix / "share/imitation_ros/package.xml").is_file()
    assert (prefix / "share/imitation_ros/config/imitation.yaml").is_file()
    assert (prefix / "share/imitation_ros/launch/imitation.launch.py").is_file()
    for exe in EXECUTABLES:
        assert ros2run_path(install, exe) == prefix / "lib/imitation_ros" / exe


def test_ros2run_executables_talk_over_dds(install, nodes, monitor):
    """The installed em_learner, mentor_sim and observer_agent, run as ros2 run would (with the
    install's Python path, as `source install/setup.bash` sets it), learn a short sync run."""
    node, executor = monitor
    site = next((install / "imitation_ros/lib").glob("python*/site-packages"))
    env = {"PYTHONPATH": os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))}
    params = install / "imitation_ros/share/imitation_ros/config/imitation.yaml"
    for exe in EXECUTABLES:
        # (the learner waits for the monitor here: a sync run of 400 steps is over in a second)
        waits = ["-p", "min_subscribers:=1"] if exe == "em_learner" else []
        nodes.start(exe, [str(ros2run_path(install, exe)), "--ros-args", "--params-file",
                          str(params), "-p", "t_max:=400", *waits], env=env)
    assert spin_until(executor, lambda: node.last_T >= 400, timeout=60, alive=nodes.alive), \
        nodes.describe()
    assert node.fits[-1]["n_mentor"] == 400 and node.fits[-1]["n_observer"] == 400
    assert set(nodes.stop_all().values()) == {0}, nodes.describe()


def sourced_env(install: Path, *extra: str) -> dict:
    """The environment `source install/setup.bash` gives without a ROS underlay: the install
    (and ``extra``) on AMENT_PREFIX_PATH, the venv not."""
    site = next((install / "imitation_ros/lib").glob("python*/site-packages"))
    return {"AMENT_PREFIX_PATH": os.pathsep.join([str(install / "imitation_ros"), *extra]),
            "PYTHONPATH": os.pathsep.join(filter(None, [str(site),
                                                        os.environ.get("PYTHONPATH")]))}


def test_a_message_package_missing_from_the_ament_index_is_one_line(install, nodes, tmp_path):
    """The recorder and the replayer need the message definitions from the ament index: without
    the venv on AMENT_PREFIX_PATH they say so in one line (exit 2, no traceback, no bag left);
    with it (the recipe of docs/ros.md) the recorder records."""
    bag = tmp_path / "bag"
    recorder = nodes.start("recorder", [str(ros2run_path(install, "recorder")), "--ros-args",
                                        "-p", f"bag:={bag}"], env=sourced_env(install))
    source = write_bag(tmp_path / "source")
    replayer = nodes.start("replayer", [str(ros2run_path(install, "replayer")), "--ros-args",
                                        "-p", f"bag:={source}"], env=sourced_env(install))
    for name, proc in (("recorder", recorder), ("replayer", replayer)):
        assert proc.wait(60) == 2, nodes.describe()
        error = nodes.stderr(name).strip()
        assert len(error.splitlines()) == 1 and "Traceback" not in error, error
        assert "is not installed" in error and "source the ROS underlay" in error
        venv = os.path.realpath(sys.prefix)      # (the executables name the venv resolved)
        assert f'AMENT_PREFIX_PATH="$AMENT_PREFIX_PATH:{venv}"' in error, error
    assert not bag.exists()
    del nodes.procs["recorder"], nodes.procs["replayer"]
    nodes.start("recorder", [str(ros2run_path(install, "recorder")), "--ros-args", "-p",
                             f"bag:={bag}"], env=sourced_env(install, sys.prefix))
    assert spin_wait(lambda: (bag / "bag_0.mcap").is_file(), nodes.alive), nodes.describe()
    assert nodes.stop("recorder") == 0, nodes.describe()
    assert (bag / "metadata.yaml").is_file()


def write_bag(path: Path) -> Path:
    from std_msgs.msg import String

    from imitation_ros.bags import BagWriter
    from imitation_ros.ros.contract import STREAM_QOS
    with BagWriter(path) as writer:
        writer.add_topic("/chatter", "std_msgs/msg/String", [STREAM_QOS])
        writer.write("/chatter", serialize_message(String(data="hello")), log_time=1)
    return path


def spin_wait(done, alive, timeout: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline or not alive():
            return False
        time.sleep(0.1)
    return True
