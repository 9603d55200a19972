"""Test hosts in network namespaces: two namespaces joined by a veth pair (needs root).

The veth ends are created directly inside the namespaces and deleting the namespaces removes
them, so the machine's own interfaces never change. Processes started here run inside a
namespace with DDS discovery over that namespace's subnet (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET)
by default: the subnet is the private /30 of the veth pair, so discovery cannot leave the two
namespaces. UDPv4 is the only DDS transport, so data crosses the link, not shared memory.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass

IP_TIMEOUT = 10.0
_links = itertools.count()

#: A TCP echo across the link: the server answers one connection, the client retries until it
#: is up. Plain Python, because ping is not installed on a fresh machine.
_ECHO_SERVER = """
import socket, sys
server = socket.create_server((sys.argv[1], int(sys.argv[2])))
server.settimeout(float(sys.argv[3]))
connection, _ = server.accept()
connection.sendall(connection.recv(64))
"""
_ECHO_CLIENT = """
import socket, sys, time
deadline = time.monotonic() + float(sys.argv[3])
while True:
    try:
        with socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=1.0) as s:
            s.sendall(b"ping")
            sys.exit(0 if s.recv(64) == b"ping" else 1)
    except OSError:
        if time.monotonic() > deadline:
            sys.exit(1)
        time.sleep(0.1)
"""
ECHO_PORT = 47000


class NamespacesUnavailable(Exception):
    """Network namespaces cannot be created here; the message says why (a skip reason)."""


@dataclass(frozen=True)
class Host:
    namespace: str
    interface: str
    address: str


def _ip(*args: str) -> str:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT)
    if done.returncode != 0:
        raise subprocess.CalledProcessError(done.returncode, ["ip", *args], done.stdout,
                                            done.stderr)
    return done.stdout


def root_interfaces() -> list[str]:
    """Names of the interfaces of the namespace this process runs in (the machine's own)."""
    return sorted(link["ifname"] for link in json.loads(_ip("-j", "link", "show")))


class VethLink:
    """Two namespaces, ``a`` and ``b``, with ``10.201.N.1/30`` and ``.2/30`` on a veth pair."""

    def __init__(self):
        n = next(_links)
        tag = f"imros-{os.getpid()}-{n}"
        subnet = f"10.201.{(os.getpid() + n) % 250}"
        self.a = Host(f"{tag}-a", "veth-a", f"{subnet}.1")
        self.b = Host(f"{tag}-b", "veth-b", f"{subnet}.2")
        self.processes: list[subprocess.Popen] = []

    @property
    def hosts(self) -> tuple[Host, Host]:
        return self.a, self.b

    @classmethod
    def create(cls) -> "VethLink":
        """Make the namespaces and the link; :class:`NamespacesUnavailable` if impossible."""
        if os.geteuid() != 0:
            raise NamespacesUnavailable("network namespaces need root")
        if shutil.which("ip") is None:
            raise NamespacesUnavailable("iproute2 ('ip') is not installed")
        link = cls()
        try:
            _ip("netns", "add", link.a.namespace)
        except subprocess.CalledProcessError as exc:
            raise NamespacesUnavailable(f"ip netns add failed: {exc.stderr.strip()}") from None
        try:
            _ip("netns", "add", link.b.namespace)
            _ip("link", "add", link.a.interface, "netns", link.a.namespace, "type", "veth",
                "peer", "name", link.b.interface, "netns", link.b.namespace)
            for host in link.hosts:
                _ip("-n", host.namespace, "addr", "add", f"{host.address}/30", "dev",
                    host.interface)
                _ip("-n", host.namespace, "link", "set", "lo", "up")
                _ip("-n", host.namespace, "link", "set", host.interface, "up")
        except BaseException:
            link.delete()
            raise
        return link

    def delete(self) -> None:
        """Stop every process started here, then remove both namespaces (and so the link)."""
        for process in self.processes:
            stop(process)
        for host in self.hosts:
            if host.namespace in namespaces():
                _ip("netns", "delete", host.namespace)

    # -- processes inside a namespace ----------------------------------------------------------
    def spawn(self, host: Host, argv: list[str], discovery: str = "SUBNET",
              **popen_options) -> subprocess.Popen:
        """Start ``argv`` inside ``host``'s namespace with DDS set up for the link: UDPv4 only,
        this run's domain and the given discovery range (SUBNET reaches the other host)."""
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE=discovery,
                   FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
        process = subprocess.Popen(["ip", "netns", "exec", host.namespace, *argv], env=env,
                                   **popen_options)
        self.processes.append(process)
        return process

    def python(self, host: Host, code: str, *args, **spawn_options) -> subprocess.Popen:
        return self.spawn(host, [sys.executable, "-c", code, *map(str, args)], **spawn_options)

    def reachable(self, source: Host, target: Host, timeout: float = 10.0) -> bool:
        """Whether a TCP connection from ``source`` to ``target`` carries data both ways."""
        server = self.python(target, _ECHO_SERVER, target.address, ECHO_PORT, timeout)
        client = self.python(source, _ECHO_CLIENT, target.address, ECHO_PORT, timeout)
        try:
            ok = client.wait(timeout + 5) == 0
            return server.wait(timeout + 5) == 0 and ok
        except subprocess.TimeoutExpired:
            return False
        finally:
            stop(client)
            stop(server)

    def received_packets(self, host: Host) -> int:
        """Packets the host's veth end has received so far."""
        stats = json.loads(_ip("-n", host.namespace, "-j", "-s", "link", "show", "dev",
                               host.interface))
        return int(stats[0]["stats64"]["rx"]["packets"])


def namespaces() -> list[str]:
    return [entry["name"] for entry in json.loads(_ip("-j", "netns", "list") or "[]")]


def stop(process: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGINT (a clean ROS shutdown), then SIGKILL if it does not exit in time."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout)
