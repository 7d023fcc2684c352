"""Which of numba's threading layers each hullsplat process runs its kernels on.

Numba picks its layer when the first parallel kernel runs, from ``NUMBA_THREADING_LAYER``
(a layer the user names is used everywhere; hullsplat never overrides it) or, when that is
unset, from the first layer of ``NUMBA_THREADING_LAYER_PRIORITY`` that loads. hullsplat
sets only the priority, by how a process shares the machine's cores:

- **OpenMP first** (:data:`ALONE`) where a process's parallel kernels have the cores to
  themselves: the command line, benchmarks, and the one-thread frame workers of
  :class:`tools.framepool.FramePool` (whose caller runs its own kernels on one thread while
  the workers run, :func:`one_thread`). OpenMP starts a kernel in about 5 us and runs a
  one-thread kernel on the calling thread; workqueue hands every call to a pool thread and
  waits, about 50 us. A fast demo frame on one thread took 100-110 ms on OpenMP's layer and
  125-145 ms on workqueue's; ``bench splat``'s stages ran 10-50 % faster.
- **workqueue first** (:data:`SHARED`) where several processes run multi-thread kernels on
  the same cores (pytest-xdist's test processes; frame or Dask workers of more than one
  thread each): OpenMP's idle threads spin before they sleep, and with another busy
  process on the cores a small kernel on two threads took 5 ms instead of 1 to 2.

Where OpenMP's library (libgomp) is missing, either order falls through to workqueue.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

LAYER_ENV = "NUMBA_THREADING_LAYER"
PRIORITY_ENV = "NUMBA_THREADING_LAYER_PRIORITY"
ALONE = "omp workqueue tbb"
SHARED = "workqueue omp tbb"


def layer_chosen() -> bool:
    """Whether the environment names a threading layer (rather than leaving it to the
    priority)."""
    return os.environ.get(LAYER_ENV, "default").strip().lower() not in ("", "default")


def prefer(priority: str) -> None:
    """This process (and those it starts) try the layers in ``priority`` (:data:`ALONE`
    or :data:`SHARED`) order, unless a priority is already set. Call it before the first
    parallel kernel runs."""
    os.environ.setdefault(PRIORITY_ENV, priority)


def worker_environment(threads: int) -> dict[str, str]:
    """Environment variables for one of several worker processes, with ``threads`` numba
    threads each.

    Parameters
    ----------
    threads : int
        Numba threads of the worker (>= 1).

    Returns
    -------
    dict of str to str
        ``NUMBA_NUM_THREADS``, and, unless the environment names a layer, the priority:
        OpenMP first for one thread (nothing to spin), workqueue first for more (the other
        workers' threads share the cores).
    """
    env = {"NUMBA_NUM_THREADS": str(int(threads))}
    if not layer_chosen():
        env[PRIORITY_ENV] = ALONE if threads == 1 else SHARED
    return env


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Within the block the calling thread's numba kernels run on one thread (while worker
    processes hold the cores); the previous count is restored after it."""
    import numba

    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(previous)
