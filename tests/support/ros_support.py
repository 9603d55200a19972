"""Helpers for the ROS integration tests: node processes that never outlive their test, and an
in-process monitor on a context of its own. Every wait is bounded."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest
import yaml

from imitation_ros.ros import system
from imitation_ros.ros.system import node_command  # noqa: F401  (the tests' way to start a node)

STOP_TIMEOUT = 15.0


def params_file(path: Path, params: dict, node: str = "/**") -> Path:
    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}))
    return path


def start_as_launched(nodes: "NodeProcesses", tmp_path: Path, run, bag: Path,
                      monitor: bool = False) -> None:
    """Start the nodes ``run`` takes (a RunConfig) with the parameters the launch file gives
    them: the run's for every node, each node's own (a recorder into ``bag``, and a monitor if
    ``monitor``), through one parameter file."""
    blocks = {"/**": {"ros__parameters": run.parameters()}}
    for name in system.NODES:
        params = system.node_parameters(name, recorder=True, monitor=monitor)
        if name == "recorder":
            params["bag"] = str(bag)
        blocks[system.full_name(name)] = {"ros__parameters": params}
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(blocks))
    for name in system.NODES:
        if system.runs(name, run.observation_model):
            nodes.start(name, node_command(name, "--params-file", str(path)))


class NodeProcesses:
    """Started processes, with logs in ``directory``; :meth:`stop_all` ends them."""

    def __init__(self, directory: Path):
        self.directory = directory
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, command: list[str], env: dict | None = None,
              cwd: Path | None = None) -> subprocess.Popen:
        out = open(self.directory / f"{name}.out", "w")
        err = open(self.directory / f"{name}.err", "w")
        proc = subprocess.Popen(command, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                env={**os.environ, **(env or {})}, cwd=cwd)
        out.close()
        err.close()
        self.procs[name] = proc
        return proc

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs.values())

    def stderr(self, name: str) -> str:
        return (self.directory / f"{name}.err").read_text()

    def stop(self, name: str, sig=signal.SIGINT) -> int:
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            return proc.wait(STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(STOP_TIMEOUT)
            pytest.fail(f"{name} did not stop within {STOP_TIMEOUT} s of {sig!r}")

    def stop_all(self, sig=signal.SIGINT) -> dict[str, int]:
        return {name: self.stop(name, sig) for name in list(self.procs)}

    def kill_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(STOP_TIMEOUT)

    def describe(self) -> str:
        return "\n".join(f"--- {name} (exit {p.poll()}):\n{self.stderr(name)[-2000:]}"
                         for name, p in self.procs.items())
