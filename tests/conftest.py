"""Shared test fixtures: paths to the reference parity fixtures."""
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _find_reference() -> Path:
    for base in (REPO.parent / "shared", REPO / "shared"):
        ref = base / "fixtures" / "reference"
        if ref.is_dir():
            return ref
    raise FileNotFoundError(
        "reference fixtures not found: expected ../shared/fixtures/reference beside the repository"
    )


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    return _find_reference()
