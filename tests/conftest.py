"""Shared fixtures: where the real captured data lies, and a skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hullsplat.tools.threads import SHARED, prefer

# pytest-xdist runs several test processes on the cores: workqueue first (tools/threads.py)
prefer(SHARED)

ROOT = Path(__file__).resolve().parents[1]


def real_data_dir() -> Path:
    """``$HULLSPLAT_REAL_DATA`` or ``../shared/data/real`` beside the project root."""
    env = os.environ.get("HULLSPLAT_REAL_DATA")
    return Path(env) if env else ROOT.parent / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_data() -> Path:
    path = real_data_dir()
    if not path.is_dir():
        pytest.skip(f"real captured data not found at {path} (set HULLSPLAT_REAL_DATA)")
    return path
