"""Shared fixtures: paths to the project's data and the shared real data; Rerun strict mode."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"

# Bad Rerun data must raise in tests, not warn and vanish.
os.environ.setdefault("RERUN_STRICT", "1")


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return ROOT / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data: the real recordings and the published jaw model."""
    path = SHARED / "data"
    if not path.is_dir():
        pytest.fail(f"shared data not found at {path}: it must sit beside the project (../shared)")
    return path
