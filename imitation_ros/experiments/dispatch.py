"""Where the independent runs of an experiment go: processes on this machine (the default) or a
Ray cluster (``--backend ray [--address ADDR]``).

Every run is a pure function of its task (all randomness comes from the run's seeded streams,
:func:`imitation_ros.seeding.component_rng`), so the backend changes only where and when a run
happens, never its result: :meth:`Backend.map` returns the results in the order of the tasks.

Ray is an optional extra (``pip install .[ray]``), imported only when a sweep runs on it. Without
``--address`` the sweep starts a Ray instance of its own for ``workers`` CPUs and shuts it down at
the end; that instance listens on the loopback interface only (a sweep on one machine has no
reason to open ports to the network) and sends no usage statistics. With ``--address`` it joins
a running cluster (``ray start --head`` on the head node, the package installed on every node)
and leaves it running.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from tqdm import tqdm

from imitation_ros.errors import UserError

BACKENDS = ("local", "ray")
NO_RAY = ("--backend ray needs Ray, an optional extra: pip install '.[ray]' "
          "(or pip install -r requirements-ray.txt)")
#: The address a Ray instance started by a sweep listens on.
LOOPBACK = "127.0.0.1"
#: Set before Ray is imported, for an instance the sweep starts itself. On Linux Ray replaces a
#: loopback node address by the machine's routable one (and then its servers listen on every
#: interface) unless it is told that this is not a multi-node cluster; usage statistics off.
LOCAL_RAY_ENVIRONMENT = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
                         "RAY_USAGE_STATS_ENABLED": "0"}


@dataclass(frozen=True)
class Backend:
    """How to run a sweep's tasks: ``local`` on ``workers`` processes (1 = in this process) or
    ``ray`` (a local instance of ``workers`` CPUs, or the cluster at ``address``)."""

    kind: str = "local"
    workers: int = 1
    address: str | None = None

    def __post_init__(self):
        if self.kind not in BACKENDS:
            raise UserError(f"backend must be one of {', '.join(BACKENDS)}, got {self.kind!r}")
        if self.workers < 1:
            raise UserError(f"need workers >= 1, got {self.workers}")
        if self.address is not None and self.kind != "ray":
            raise UserError("--address names a Ray cluster: it needs --backend ray")
        if self.kind == "ray" and not ray_installed():
            raise UserError(NO_RAY)

    @classmethod
    def from_args(cls, args) -> "Backend":
        """The backend of the command line's --backend, --workers and --address."""
        return cls(args.backend, args.workers, args.address)

    def describe(self) -> dict:
        """What results.json records about where the runs ran."""
        return {"backend": self.kind, "workers": self.workers,
                **({"address": self.address} if self.address else {})}

    def map(self, function: Callable, tasks: Sequence, desc: str, progress: bool = True) -> list:
        """``[function(task) for task in tasks]``, run on this backend, with a progress bar.
        ``function`` must be importable by name (a module-level function)."""
        tasks = list(tasks)
        results: list = [None] * len(tasks)
        with tqdm(total=len(tasks), desc=desc, unit="run", disable=not progress) as bar:
            if self.kind == "ray":
                self._map_on_ray(function, tasks, results, bar)
            elif self.workers > 1 and len(tasks) > 1:
                with ProcessPoolExecutor(max_workers=min(self.workers, len(tasks))) as pool:
                    futures = {pool.submit(function, task): i for i, task in enumerate(tasks)}
                    for future in as_completed(futures):
                        results[futures[future]] = future.result()
                        bar.update()
            else:
                for i, task in enumerate(tasks):
                    results[i] = function(task)
                    bar.update()
        return results

    # -- Ray ---------------------------------------------------------------------------------
    def _map_on_ray(self, function, tasks, results, bar) -> None:
        ray = import_ray(local=self.address is None)
        started_here = not ray.is_initialized()
        if started_here and self.address is None:
            start_local_ray(self.workers)
        elif started_here:
            ray.init(address=self.address, log_to_driver=False)
        try:
            remote = ray.remote(function)
            refs = [remote.remote(task) for task in tasks]
            index = {ref: i for i, ref in enumerate(refs)}
            pending = refs
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    results[index[ref]] = ray.get(ref)
                    bar.update()
        finally:
            if started_here:
                ray.shutdown()


def ray_installed() -> bool:
    """Whether Ray can be imported (without importing it)."""
    try:
        return importlib.util.find_spec("ray") is not None
    except (ImportError, ValueError):
        return False


def import_ray(local: bool = True):
    """The ray module (for an instance of our own, ``local``, with
    :data:`LOCAL_RAY_ENVIRONMENT` set first), or a one-line error saying how to install it."""
    if local:
        for name, value in LOCAL_RAY_ENVIRONMENT.items():
            os.environ.setdefault(name, value)
    try:
        import ray
    except ImportError:
        raise UserError(NO_RAY) from None
    return ray


def start_local_ray(cpus: int):
    """Start a Ray instance of ``cpus`` CPUs on this machine, listening on the loopback interface
    only, without the dashboard; returns the ray module (``ray.shutdown()`` ends the instance)."""
    ray = import_ray(local=True)
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False,
             _node_ip_address=LOOPBACK)
    if ray.util.get_node_ip_address() != LOOPBACK:
        # (Ray was imported before LOCAL_RAY_ENVIRONMENT could take effect)
        ray.shutdown()
        raise UserError("the local Ray instance would listen beyond the loopback interface; "
                        "start Ray yourself (ray start --head) and pass --address")
    return ray


__all__ = ["BACKENDS", "Backend", "import_ray", "start_local_ray"]
