"""The run dispatcher: local processes and Ray give the same results for the same seeds; a local
Ray instance listens on the loopback interface only and is shut down at the end."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from imitation_ros.config import ProtocolConfig
from imitation_ros.errors import UserError
from imitation_ros.experiments import fig2a, fig2b
from imitation_ros.experiments.dispatch import Backend, ray_installed, start_local_ray
from support import REPO

SHORT = dict(phase1_steps=1000, phase2_steps=1000, imitation_steps=400, runs=2)
LOOPBACK = {"127.0.0.1", "::1", "::ffff:127.0.0.1"}
#: What the command line of one of Ray's own processes holds.
RAY_PROCESS_MARKS = (b"ray::", b"gcs_server", b"raylet", b"/site-packages/ray/")


def _fig2b_runs(backend: Backend) -> dict:
    config = fig2b.Fig2bConfig(**SHORT, methods=("boltzmann", "bco", "paramimit_factored"),
                               method_settings={"boltzmann": {"temperature": 0.1}})
    results = fig2b.run_experiment(config, backend, progress=False)
    return {m: e["runs"] for m, e in results["methods"].items()}


def _fig2a_curves(backend: Backend) -> dict:
    results = fig2a.run_experiment(ProtocolConfig(t_max=400), ("factored",), 2, backend,
                                   progress=False)
    entry = results["models"]["factored"]
    return {k: v for k, v in entry.items() if k != "fit_seconds"}     # (timings differ)


def test_the_pool_gives_the_results_of_one_process_in_task_order():
    tasks = list(range(7))
    assert Backend("local", 3).map(abs, [-t for t in tasks], "t", progress=False) == tasks
    assert _fig2a_curves(Backend("local", 1)) == _fig2a_curves(Backend("local", 2))


def test_bad_backends_are_one_line_user_errors():
    with pytest.raises(UserError, match="needs --backend ray"):
        Backend("local", 2, address="127.0.0.1:6379")
    with pytest.raises(UserError, match="backend must be one of"):
        Backend("dask")
    with pytest.raises(UserError, match="workers"):
        Backend("local", 0)


BLOCK_RAY = """
import importlib.abc, sys
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "ray":
            raise ImportError("ray is blocked in this test")
sys.meta_path.insert(0, Blocker())
from imitation_ros.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def test_without_ray_the_ray_backend_is_one_clear_line(tmp_path):
    done = subprocess.run([sys.executable, "-c", BLOCK_RAY, "experiment", "fig2b", "--runs", "1",
                           "--methods", "uniform", "--backend", "ray", "--tuned", "none",
                           "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "pip install '.[ray]'" in done.stderr
    assert not (tmp_path / "results.json").exists()


def _address(hex_address: str) -> str:
    """The IP of a /proc/net/tcp{,6} local address (hex, in the kernel's byte order)."""
    raw = bytes.fromhex(hex_address.split(":")[0])
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1])
    return socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1]
                                                      for i in range(0, 16, 4)))


def _listening_addresses_of(pids: set[int]) -> list[str]:
    """The local address of every listening TCP socket that a process of ``pids`` holds."""
    listening = {}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A":                               # LISTEN
                listening[f"socket:[{fields[9]}]"] = _address(fields[1])
    found = []
    for pid in pids:
        try:
            links = [os.readlink(f) for f in Path(f"/proc/{pid}/fd").iterdir()]
        except OSError:                                         # gone, or not ours to read
            continue
        found += [listening[link] for link in links if link in listening]
    return found


def _ray_processes() -> set[int]:
    pids = {os.getpid()}                                        # the driver's own servers
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmdline = (proc / "cmdline").read_bytes()
            except OSError:
                continue
            if any(mark in cmdline for mark in RAY_PROCESS_MARKS):
                pids.add(int(proc.name))
    return pids


@pytest.mark.heavy
@pytest.mark.skipif(not ray_installed(), reason="Ray is an optional extra (make test installs it)")
def test_a_local_ray_instance_gives_the_local_results_and_listens_on_loopback_only():
    local_2b, local_2a = _fig2b_runs(Backend("local", 2)), _fig2a_curves(Backend("local", 2))
    # a sweep that finds no Ray running starts its own and shuts it down
    assert _fig2b_runs(Backend("ray", 2)) == local_2b
    import ray
    assert not ray.is_initialized()
    ray = start_local_ray(2)                   # num_cpus=2, no dashboard, on 127.0.0.1
    try:
        addresses = _listening_addresses_of(_ray_processes())
        assert addresses, "found none of Ray's listening sockets"
        assert set(addresses) <= LOOPBACK, addresses
        assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
        # a sweep that finds Ray running uses it and leaves it running
        assert _fig2a_curves(Backend("ray", 2)) == local_2a
        assert ray.is_initialized()
    finally:
        ray.shutdown()
    assert not ray.is_initialized()
