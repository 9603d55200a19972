"""Independent commands run side by side, a few at a time.

A command that only has to refuse its input or print what it declared spends nearly all its
time starting up (Python, rclpy, the core's imports), so a family of such cases, run one after
the other, costs its length times that start-up. Here the commands run ``WORKERS`` at once, each
with its own output files and its own bounded time; what one does cannot change another's
outcome (each reads its own input or input no command writes).

A test decorated with ``@side_by_side(prepare)`` gets, in its ``outcome`` fixture
(tests/conftest.py), the outcome of ``prepare``'s command, run together with the commands of
every other selected test of its module (:func:`outcomes_of`) before the first of them checks
anything.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Hashable, Mapping, Sequence

#: How many commands run at once: start-up is CPU-bound, with waits for files and DDS between.
WORKERS = (os.cpu_count() or 1) + 1
POLL = 0.02


@dataclass(frozen=True)
class Command:
    argv: Sequence[str]
    env: Mapping[str, str] = field(default_factory=dict)     # on top of this process's
    cwd: Path | None = None
    preexec_fn: Callable[[], None] | None = None


def run_side_by_side(commands: Mapping[Hashable, Sequence[str] | Command], timeout: float,
                     workers: int = WORKERS
                     ) -> dict[Hashable, subprocess.CompletedProcess | subprocess.TimeoutExpired]:
    """Each command's completed process (stdout and stderr as text), by key. A command still
    running ``timeout`` s after it started is killed and its key's value is the
    TimeoutExpired. (No threads: a preexec_fn is safe.)"""
    todo = [(number, key, c if isinstance(c, Command) else Command(c))
            for number, (key, c) in enumerate(commands.items())]
    running: dict[Hashable, tuple] = {}
    done: dict[Hashable, subprocess.CompletedProcess | subprocess.TimeoutExpired] = {}
    with tempfile.TemporaryDirectory(prefix="side_by_side_") as directory:
        try:
            while todo or running:
                while todo and len(running) < workers:
                    number, key, command = todo.pop(0)
                    out, err = (open(Path(directory) / f"{number}.{stream}", "w+",
                                     errors="replace") for stream in ("out", "err"))
                    proc = subprocess.Popen(command.argv, stdout=out, stderr=err,
                                            stdin=subprocess.DEVNULL,
                                            env={**os.environ, **command.env}, cwd=command.cwd,
                                            preexec_fn=command.preexec_fn)
                    running[key] = (command, proc, out, err, time.monotonic() + timeout)
                for key, (command, proc, out, err, deadline) in list(running.items()):
                    if proc.poll() is None and time.monotonic() < deadline:
                        continue
                    del running[key]
                    timed_out = proc.returncode is None
                    if timed_out:
                        proc.kill()
                        proc.wait()
                    out.seek(0)
                    err.seek(0)
                    stdout, stderr = out.read(), err.read()
                    out.close()
                    err.close()
                    argv = list(command.argv)
                    done[key] = subprocess.TimeoutExpired(argv, timeout, stdout, stderr) \
                        if timed_out else subprocess.CompletedProcess(argv, proc.returncode,
                                                                      stdout, stderr)
                time.sleep(POLL)
        finally:
            for _, proc, out, err, _ in running.values():      # (an exception: end the rest)
                proc.kill()
                proc.wait()
                out.close()
                err.close()
    return {key: done[key] for key in commands}


@dataclass(frozen=True)
class Case:
    """What a ``prepare`` function gets: a directory of the case's own, the module's fixtures
    (``case.fixture("bags")``) and notes for its test (what was there before the command)."""
    directory: Path
    fixture: Callable[[str], object]
    notes: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Outcome:
    """A case's directory, its prepare's notes and its command's completed process (``procs`` by
    name when ``prepare`` gave several commands)."""
    directory: Path
    notes: dict
    procs: dict

    @property
    def proc(self) -> subprocess.CompletedProcess:
        proc, = self.procs.values()
        return proc


def side_by_side(prepare: Callable[..., Sequence[str] | Command | Mapping]):
    """Marks a test as checking what the command ``prepare(case, **its parameters)`` returns
    did (several, by name, if it returns a mapping of them)."""
    def mark(test):
        test.prepare = prepare
        return test
    return mark


def outcomes_of(items, case_directory: Callable[[str], Path], fixture: Callable[[str], object],
                timeout: float) -> dict[str, Outcome | BaseException]:
    """Every item's (a test marked by :func:`side_by_side`) outcome by node id; a case whose
    ``prepare`` raised, or one of whose commands timed out, by its exception."""
    commands, cases, failed = {}, {}, {}
    for item in items:
        case = Case(case_directory(item.name), fixture)
        params = item.callspec.params if hasattr(item, "callspec") else {}
        try:
            prepared = item.function.prepare(case, **params)
        except Exception as error:      # (that case's test reports it; the others run)
            failed[item.nodeid] = error
            continue
        named = prepared if isinstance(prepared, Mapping) else {"": prepared}
        cases[item.nodeid] = case
        commands.update({(item.nodeid, name): command for name, command in named.items()})
    done = run_side_by_side(commands, timeout)
    out: dict[str, Outcome | BaseException] = dict(failed)
    for nodeid, case in cases.items():
        procs = {name: value for (node, name), value in done.items() if node == nodeid}
        timed_out = [value for value in procs.values() if isinstance(value, BaseException)]
        out[nodeid] = timed_out[0] if timed_out else Outcome(case.directory, case.notes, procs)
    return out
