"""The property tests pass under more seeds than the one a run happens to draw.

Every seed makes Hypothesis draw other examples, so a reference that is right only for most
parameters fails here, not as a rare surprise in some unrelated change. The files run in a pytest
of their own, under the ``seeds`` profile of ``tests/conftest.py`` (never derandomised, so the
seed counts even where ``CI`` is set).
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parents[1]
#: Three seeds, so that every `make test` is three draws besides its own (each costs ~15 s). 28
#: and 34 drew narrow Student t's whose expected gains the old quadrature reference missed.
SEEDS = (5, 28, 34)


def property_test_files() -> list[str]:
    """The test files that import Hypothesis."""
    imports = re.compile(r"^(from|import) hypothesis\b", re.MULTILINE)
    return sorted(str(path.relative_to(TESTS.parent)) for path in TESTS.rglob("test_*.py")
                  if imports.search(path.read_text()))


@pytest.mark.heavy
@pytest.mark.parametrize("seed", SEEDS)
def test_property_tests_pass_under_an_explicit_seed(seed):
    files = property_test_files()
    assert len(files) >= 5, files
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-m", "hypothesis", "--hypothesis-profile=seeds",
                           f"--hypothesis-seed={seed}", *files],
                          cwd=TESTS.parent, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, f"seed {seed}:\n{done.stdout[-6000:]}{done.stderr[-2000:]}"
