"""Helpers the tests share (imported as ``support.*``; fixtures are in tests/conftest.py)."""

from pathlib import Path

#: The repository's root directory.
REPO = Path(__file__).resolve().parents[2]
