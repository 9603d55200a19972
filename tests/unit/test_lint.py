"""Lint: ruff (configured in pyproject.toml) finds nothing in the package, tests, benchmarks or
launch file, so `make test` fails on lint as on any other defect."""

import subprocess
import sys
from pathlib import Path

from support import REPO


def test_ruff_is_clean():
    ruff = Path(sys.executable).with_name("ruff")
    done = subprocess.run([str(ruff), "check", "--no-cache", "--output-format", "concise",
                           "imitation_ros", "tests", "benchmarks", "launch"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
