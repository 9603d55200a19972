"""Helpers the tests share (imported as ``support.*``; fixtures are in tests/conftest.py)."""

from pathlib import Path

#: The repository's root directory.
REPO = Path(__file__).resolve().parents[2]


def quick_benchmark(area: str, directory: Path, timeout: float = 600) -> dict:
    """``python -m benchmarks --quick --only AREA``, written into ``directory``: its result (an
    AssertionError with the runner's stderr if it failed)."""
    import json
    import subprocess
    import sys

    output = directory / "results.json"
    done = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--only", area,
                           "--output", str(output)], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)
    assert done.returncode == 0, done.stderr
    return json.loads(output.read_text())[area]
