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


class _FileBarrier:
    """A barrier of ``parties`` processes that share a folder (pytest-xdist's workers): the
    ``wait``/``abort`` that :func:`hullsplat.tools.warmup.warm_worker` calls."""

    def __init__(self, folder: Path, name: str, parties: int):
        self.folder, self.name, self.parties = folder, name, parties
        folder.mkdir(exist_ok=True)

    def wait(self, timeout_s: float) -> None:
        import time

        (self.folder / self.name).touch()
        deadline = time.monotonic() + timeout_s  # a late process: the others go on
        while len(list(self.folder.iterdir())) < self.parties and time.monotonic() < deadline:
            time.sleep(0.05)

    def abort(self) -> None:
        (self.folder / self.name).touch()  # this one's share failed: nobody waits for it


def _meeting(run: str) -> Path:
    import tempfile

    return Path(tempfile.gettempdir()) / f"hullsplat-warmup-{run}"


def pytest_sessionfinish(session):
    """The warm-up's meeting folder goes with the run (every process met long before)."""
    import shutil

    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is not None:
        shutil.rmtree(_meeting(run), ignore_errors=True)


def pytest_sessionstart(session):
    """Under pytest-xdist, the test processes share the kernels' compiling as the frame
    workers do (:func:`hullsplat.tools.warmup.warm_worker`): each compiles its share of the
    recorded kernels into the kernel cache, waits for the others, then loads the rest, so
    that no kernel is compiled by two processes at once. Nothing to do without a kernel
    cache or with one process."""
    from hullsplat.tools.warmup import load_signatures, shares, warm_worker

    from hullsplat.jit import cache_root

    worker = os.environ.get("PYTEST_XDIST_WORKER")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if worker is None or count < 2 or run is None or cache_root() is None:
        return
    entries = load_signatures(("fast", "quality"))
    mine = shares(entries, count)[int(worker.removeprefix("gw")) % count]
    meeting = _meeting(run)
    everything = [(name, sig) for name, sig, _ in entries]
    warm_worker(mine, everything, _FileBarrier(meeting, worker, count), timeout_s=300)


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
