"""The architecture, checked: imports run one way through the layers (docs/architecture.md), and
the ROS-free core and the commands that need no DDS run with rclpy and every ROS message package
blocked from import."""

import ast
import os
import subprocess
import sys

import pytest

from support import REPO

PACKAGE = REPO / "imitation_ros"
#: Layer of each top-level part; a module may import only its own layer and those below.
LAYERS = {
    "errors": 0, "seeding": 0, "settings": 0, "messages": 0, "__init__": 0,
    "domain": 1, "control": 2, "learning": 3, "config": 4,
    "baselines": 5, "bags": 5, "experiments": 6, "ros": 7, "cli": 8,
}
#: What the blocker refuses: rclpy, its C extensions' helpers and the message packages.
BLOCKED = ("rclpy", "rpyutils", "rosidl_runtime_py", "rosidl_parser", "std_msgs",
           "geometry_msgs", "nav_msgs", "diagnostic_msgs", "builtin_interfaces",
           "rcl_interfaces", "visualization_msgs", "sensor_msgs", "std_srvs")


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        yield ".".join(rel.parts), path


def test_every_part_has_a_layer():
    parts = {_part(module) for module, _ in _modules()}
    assert parts <= set(LAYERS), parts - set(LAYERS)


@pytest.mark.parametrize("module,path", list(_modules()), ids=[m for m, _ in _modules()])
def test_imports_run_down_the_layers(module, path):
    """Every import of the package from ``module`` (function-level ones too) stays in its
    layer or goes below it."""
    layer = LAYERS[_part(module)]
    upward = []
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            if name.startswith("imitation_ros.") and _part(name) in LAYERS and \
                    LAYERS[_part(name)] > layer:
                upward.append(name)
                break
    assert not upward, f"{module} imports upward: {upward}"


BLOCKER = f"""
import importlib.abc, sys
BLOCKED = {BLOCKED!r}
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{{name}} is blocked in this test")
        return None
sys.meta_path.insert(0, Blocker())
"""

CORE_IMPORTS = BLOCKER + """
import importlib, pkgutil
import imitation_ros
skipped = ("imitation_ros.ros",)
for info in pkgutil.walk_packages(imitation_ros.__path__, "imitation_ros."):
    if not info.name.startswith(skipped) and not info.name.endswith("__main__"):
        importlib.import_module(info.name)
print("imported")
"""


def _run_blocked(code: str, *args: str, cwd=None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd, env=env)


def test_the_core_imports_without_rclpy_or_message_packages():
    done = _run_blocked(CORE_IMPORTS)
    assert done.returncode == 0 and "imported" in done.stdout, done.stderr


CLI = BLOCKER + """
from imitation_ros.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("words", [["experiment", "fig2a"], ["experiment", "fig2b"],
                                   ["experiment", "tune"],
                                   ["learn"], ["bag", "info"], ["bag", "repair"],
                                   ["bag", "plot"], ["launch"]])
def test_every_commands_help_needs_no_ros(words):
    done = _run_blocked(CLI, *words, "--help")
    assert done.returncode == 0 and "usage: imitation-ros" in done.stdout, done.stderr


def test_the_experiments_run_without_ros(tmp_path):
    done = _run_blocked(CLI, "experiment", "fig2a", "--runs", "1", "--t-max", "200",
                        "--model", "factored", "--workers", "1", "--out", str(tmp_path / "a"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "a/results.json").is_file() and (tmp_path / "a/fig2a.png").is_file()
    done = _run_blocked(CLI, "experiment", "fig2b", "--runs", "1", "--methods", "uniform",
                        "--workers", "1", "--out", str(tmp_path / "b"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "b/results.json").is_file()
