"""Shared fixtures: where the real captured data lies, and a skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# One numba thread per test process (pytest-xdist runs one per core; the command lines the
# tests start inherit it): every kernel is compiled as the frame workers compile it
# (hullsplat.jit's serial variants), once for the whole suite, instead of once per thread
# count. tests/tools/test_parallel_variants.py compares the multi-thread compilation with it.
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from hullsplat.tools.threads import SHARED, prefer  # noqa: E402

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
