"""The window benchmark runs and records what the docs read (never speed)."""

import json
import subprocess
import sys

import pytest

from support import REPO as ROOT


@pytest.mark.heavy
def test_quick_window_benchmark_runs(tmp_path):
    output = tmp_path / "results.json"
    done = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--only", "window",
                           "--output", str(output)], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    result = json.loads(output.read_text())["window"]
    fits = result["fits"]
    assert [row["T"] for row in fits if row["window"] is None] == [400, 800, 1200]
    first = [row for row in fits if row["T"] == 400 and row["window"] == 300][0]
    # nothing settled before the first fit: it is the full one
    assert first["pi"] == 0.0 and first["tau"] == 0.0
    assert all(row["frames_smoothed"] <= 301 for row in fits
               if row["window"] == 300 and row["T"] > 400)
    assert result["init_spread"]["pi"] >= 0.0
