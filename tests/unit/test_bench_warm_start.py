"""The warm-start benchmark runs and records what the docs read (never speed)."""

import json
import subprocess
import sys

from support import REPO as ROOT


def test_quick_warm_start_benchmark_runs(tmp_path):
    output = tmp_path / "results.json"
    done = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--only", "warm_start",
                           "--output", str(output)], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    rows = {(r["model"], r["warm_start"]): r for r in json.loads(output.read_text())[
        "warm_start"]["rows"]}
    assert set(rows) == {(m, w) for m in ("factored", "unfactored") for w in (False, True)}
    for model in ("factored", "unfactored"):
        off, on = rows[(model, False)], rows[(model, True)]
        # the second start runs EM once more per refit but the first: more iterations
        assert on["iterations"] > off["iterations"]
        assert off["kept_previous_share"] == 0 and 0 <= on["kept_previous_share"] <= 1
        assert len(on["value_start_ratio_runs"]) == on["runs"] == 2
