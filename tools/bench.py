"""Benchmark harness: warm-up, repeated timing, medians, and the shared JSON schema.

Every stage's benchmarks live in ``tools/bench_<stage>.py`` with a function
``run(bench: Bench, quick: bool) -> None`` that calls :meth:`Bench.measure` and
:meth:`Bench.metric`. The JSON written is::

    {"machine": {...}, "versions": {...},
     "results": {ID: {"median_ms": .., "p90_ms": .., "n": ..}},
     "metrics": {ID: value}}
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

STAGES = ("generate", "hull", "lighting", "splat", "pipeline", "regenerate")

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
    return info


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
            "results": self.results,
            "metrics": self.metrics,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the JSON, merging into an existing file's results and metrics (other stages kept)."""
        from hull.dataset import atomic_write_bytes

        path = Path(path)
        body = self.to_dict()
        if path.is_file():
            try:
                old = json.loads(path.read_text())
                body["results"] = {**old.get("results", {}), **body["results"]}
                body["metrics"] = {**old.get("metrics", {}), **body["metrics"]}
            except (json.JSONDecodeError, AttributeError):
                pass
        return atomic_write_bytes(
            path, (json.dumps(body, indent=2, sort_keys=True) + "\n").encode()
        )
