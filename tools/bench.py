"""Benchmark harness: warm-up, repeated timing, medians, and the shared JSON schema.

Every stage's benchmarks live in ``tools/bench_<stage>.py`` with a function
``run(bench: Bench, quick: bool) -> None`` that calls :meth:`Bench.measure` and
:meth:`Bench.metric`. The JSON written is::

    {"machine": {...}, "versions": {...},
     "machine_speed": {STAGE: {...}},
     "results": {ID: {"median_ms": .., "p90_ms": .., "n": ..}},
     "metrics": {ID: value}}

``machine_speed`` holds a small probe of how fast this machine was when each stage's
first benchmark ran (:func:`machine_speed`; the stage is the id's first part): a shared
virtual machine's speed changes from day to day, so figures from two runs compare only
where their probes agree.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import numpy as np

STAGES = ("generate", "hull", "lighting", "splat", "pipeline", "regenerate", "real", "view")

_PACKAGES = (
    "hullsplat",
    "numpy",
    "scipy",
    "numba",
    "opencv-contrib-python-headless",
    "open3d",
    "embreex",
    "pyvista",
    "fast-simplification",
    "pyrender",
    "OpenEXR",
    "av",
    "dask",
    "distributed",
)


def machine_info() -> dict:
    """Machine metadata for the bench JSON."""
    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
    }
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:  # the threading layer the kernels ran on (tools.threads), once one has run
        import numba

        info["numba_threading_layer"] = numba.threading_layer()
        info["numba_threads"] = numba.get_num_threads()
    except (ImportError, ValueError):
        pass
    return info


def machine_speed() -> dict:
    """A quick probe of this machine's speed (best of three tries each, ~0.3 s in all).

    Returns
    -------
    dict
        ``python_loop_ns``: nanoseconds per iteration of a plain Python loop (one core);
        ``sgemm_gflops``: numpy's 512x512 float32 matrix product (BLAS, all cores);
        ``copy_gb_per_s``: a 32 MB array copy (read + write bytes per second);
        ``time``: when it ran (ISO 8601, UTC).
    """
    from datetime import UTC, datetime

    def best(fn, tries=3):
        times = []
        for _ in range(tries):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return min(times)

    def loop(n=200_000):
        x = 0
        for i in range(n):
            x += i
        return x

    a = np.random.default_rng(0).random((512, 512), dtype=np.float32)
    a @ a  # warm up BLAS threads
    src = np.ones(8 << 20, np.float32)  # 32 MB, pages touched
    dst = np.zeros_like(src)
    return {
        "python_loop_ns": best(loop) / 200_000 * 1e9,
        "sgemm_gflops": 10 * 2 * 512**3 / best(lambda: [a @ a for _ in range(10)]) / 1e9,
        "copy_gb_per_s": 5
        * 2
        * src.nbytes
        / best(lambda: [np.copyto(dst, src) for _ in range(5)])
        / 1e9,
        "time": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def versions() -> dict:
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


class Bench:
    """Collects timings and metrics, prints each as it comes, saves the JSON.

    Parameters
    ----------
    quick : bool
        Fewer repeats (for smoke tests of the benchmarks themselves).
    echo : callable
        Where progress lines go (default ``print``).
    """

    def __init__(self, quick: bool = False, echo: Callable[[str], None] = print):
        self.quick = quick
        self.echo = echo
        self.results: dict[str, dict] = {}
        self.metrics: dict[str, float] = {}
        self.speed: dict[str, dict] = {}

    def probe_speed(self, label: str) -> dict:
        """Record :func:`machine_speed` under ``label`` (a stage) and print it."""
        s = machine_speed()
        self.speed[label] = s
        self.echo(
            f"machine speed ({label}): python loop {s['python_loop_ns']:.0f} ns/iter, "
            f"sgemm {s['sgemm_gflops']:.0f} GFLOP/s, copy {s['copy_gb_per_s']:.1f} GB/s"
        )
        return s

    def measure(
        self,
        bench_id: str,
        fn: Callable[[], object],
        *,
        repeats: int = 30,
        warmup: int = 3,
        min_seconds: float = 0.0,
    ) -> dict:
        """Time ``fn()`` after ``warmup`` untimed calls; record median and 90th percentile.

        At least ``repeats`` timed calls (3 when quick), more until ``min_seconds`` have passed.
        """
        if self.quick:
            repeats, warmup, min_seconds = min(repeats, 3), min(warmup, 1), 0.0
        stage = bench_id.split("/", 1)[0]
        if stage not in self.speed and not self.quick:
            self.probe_speed(stage)
        for _ in range(warmup):
            fn()
        times = []
        start = time.perf_counter()
        while len(times) < repeats or time.perf_counter() - start < min_seconds:
            t0 = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t0) * 1e3)
        arr = np.asarray(times)
        entry = {
            "median_ms": float(np.median(arr)),
            "p90_ms": float(np.percentile(arr, 90)),
            "min_ms": float(arr.min()),
            "n": len(arr),
        }
        self.results[bench_id] = entry
        self.echo(
            f"{bench_id:<40s} median {entry['median_ms']:9.3f} ms   p90 {entry['p90_ms']:9.3f} ms   n={entry['n']}"
        )
        return entry

    def metric(self, metric_id: str, value: float, unit: str = "") -> None:
        self.metrics[metric_id] = float(value)
        self.echo(f"{metric_id:<40s} {value:.6g} {unit}".rstrip())

    def to_dict(self) -> dict:
        return {
            "machine": machine_info(),
            "versions": versions(),
            "machine_speed": self.speed,
            "results": self.results,
            "metrics": self.metrics,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the JSON, merging into an existing file's results and metrics (other stages kept)."""
        from hullsplat.hull.dataset import atomic_write_bytes

        path = Path(path)
        body = self.to_dict()
        if path.is_file():
            try:
                old = json.loads(path.read_text())
                body["results"] = {**old.get("results", {}), **body["results"]}
                body["metrics"] = {**old.get("metrics", {}), **body["metrics"]}
                body["machine_speed"] = {**old.get("machine_speed", {}), **self.speed}
            except (json.JSONDecodeError, AttributeError):
                pass
        return atomic_write_bytes(
            path, (json.dumps(body, indent=2, sort_keys=True) + "\n").encode()
        )
