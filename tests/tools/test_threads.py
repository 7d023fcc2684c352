"""Numba's threading layer per process (tools/threads.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import pytest
from hullsplat.tools import threads

# A child process that runs one parallel kernel and prints the layer numba loaded for it.
_PROBE = """
import numba, numpy as np
@numba.njit(parallel=True)
def f(a):
    for i in numba.prange(a.shape[0]):
        a[i] += 1.0
f(np.zeros(8))
print(numba.threading_layer(), numba.config.NUMBA_NUM_THREADS)
"""


def _openmp_loads() -> bool:
    try:
        from numba.np.ufunc import omppool  # noqa: F401
    except ImportError:
        return False
    return True


def _layer_in_child(env: dict[str, str]) -> tuple[str, int]:
    base = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING")}
    out = subprocess.run(
        [sys.executable, "-c", _PROBE],
        env={**base, **env},
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    ).stdout.split()
    return out[0], int(out[1])


def test_worker_environment_by_threads(monkeypatch):
    monkeypatch.delenv(threads.LAYER_ENV, raising=False)
    assert threads.worker_environment(1) == {
        "NUMBA_NUM_THREADS": "1",
        threads.PRIORITY_ENV: threads.ALONE,
    }
    assert threads.worker_environment(2)[threads.PRIORITY_ENV] == threads.SHARED
    # a layer the user names is left to apply everywhere
    monkeypatch.setenv(threads.LAYER_ENV, "workqueue")
    assert threads.worker_environment(1) == {"NUMBA_NUM_THREADS": "1"}
    monkeypatch.setenv(threads.LAYER_ENV, "default")
    assert threads.PRIORITY_ENV in threads.worker_environment(1)


@pytest.mark.slow
def test_one_thread_worker_loads_openmp(monkeypatch):
    """The priority reaches numba: a one-thread worker runs on OpenMP where it loads, a
    two-thread one on workqueue."""
    monkeypatch.delenv(threads.LAYER_ENV, raising=False)
    want = "omp" if _openmp_loads() else "workqueue"
    assert _layer_in_child(threads.worker_environment(1)) == (want, 1)
    assert _layer_in_child(threads.worker_environment(2)) == ("workqueue", 2)


def test_one_thread_restores_the_count():
    before = numba.get_num_threads()
    with threads.one_thread():
        assert numba.get_num_threads() == 1
    assert numba.get_num_threads() == before
    with pytest.raises(KeyError), threads.one_thread():
        raise KeyError("inside")
    assert numba.get_num_threads() == before
