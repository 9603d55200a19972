"""The window benchmark runs and records what the docs read (never speed)."""

import pytest

from support import quick_benchmark


@pytest.mark.heavy
def test_quick_window_benchmark_runs(tmp_path):
    result = quick_benchmark("window", tmp_path)
    fits = result["fits"]
    assert [row["T"] for row in fits if row["window"] is None] == [400, 800, 1200]
    first = [row for row in fits if row["T"] == 400 and row["window"] == 300][0]
    # nothing settled before the first fit: it is the full one
    assert first["pi"] == 0.0 and first["tau"] == 0.0
    assert all(row["frames_smoothed"] <= 301 for row in fits
               if row["window"] == 300 and row["T"] > 400)
    assert result["init_spread"]["pi"] >= 0.0
