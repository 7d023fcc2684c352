"""Benchmarks of ``hullsplat regenerate`` (``hullsplat bench regenerate``).

The demo recipe (48 frames: 8 cameras at 512x512, ground truth, environment map, 640x480
mirror ball) is regenerated through :func:`tools.regenerate.run_plan` on an embedded
cluster of 1 and then 2 single-threaded worker processes; ``--quick`` takes 6 frames at
256x256. Each timed run writes a fresh output root, so every frame is computed (plan
checks, per-frame records and the manifest included: the whole tool, not the generator
alone).

Reported apart from the frame rate: the cluster's start-up and the workers' warm-up (one
frame per worker, which builds the per-process renderer and scene), both paid once per
run of the tool.

Metrics: ``regenerate/frames_per_s_1_worker`` and ``regenerate/frames_per_s_2_workers``
(each worker with one software-render thread: one core's worth),
``regenerate/efficiency_2_workers`` (the 2-worker rate over twice the 1-worker rate; goal
>= 0.8 on 2 cores), ``regenerate/frames_per_s_1_worker_all_cores`` (one worker whose
renderer uses every core: what ``--workers 1`` does), and per run
``regenerate/cluster_start_s_*`` and ``regenerate/worker_warmup_s_*``.
"""

from __future__ import annotations

import itertools
import tempfile
import time
from pathlib import Path


def _warm_task(recipe, scratch: str) -> int:
    """One frame into a scratch folder: builds the worker's renderer and scene."""
    import os

    from hullsplat.datasets_synth.generate import generate_frame

    generate_frame(recipe, 0, scratch)
    return os.getpid()


def _measure(bench, plan, n: int, label: str, render_threads=None) -> tuple[dict, float, float]:
    """Timed runs of ``plan`` on an embedded n-worker cluster: (entry, start-up s, warm-up s)."""
    from distributed import Client
    from hullsplat.tools.regenerate import local_cluster, run_plan

    frames = plan.num_tasks
    t0 = time.perf_counter()
    cluster = local_cluster(n, render_threads)
    client = Client(cluster, set_as_default=False)
    started = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="hullsplat-bench-warm-") as scratch:
            futures = [
                client.submit(
                    _warm_task,
                    plan.datasets[0].recipe,
                    scratch,
                    workers=[a],
                    allow_other_workers=False,
                    pure=False,
                )
                for a in client.scheduler_info(n_workers=-1)["workers"]
            ]
            pids = client.gather(futures)
        warmed = time.perf_counter() - t0
        if len(set(pids)) != n:
            raise RuntimeError(f"expected {n} warm worker processes, got {len(set(pids))}")
        with tempfile.TemporaryDirectory(prefix="hullsplat-bench-regenerate-") as base:
            runs = itertools.count()

            def once():
                out = Path(base) / f"run{next(runs)}"  # a fresh root: every frame is computed
                result = run_plan(plan, out, client=client, progress=False)
                if result.computed != frames or result.exit_status != 0:
                    raise RuntimeError(f"bench run incomplete: {result.summary()}")

            entry = bench.measure(
                f"regenerate/demo_{frames}_frames_{label}",
                once,
                repeats=1 if bench.quick else 2,
                warmup=0,
            )
    finally:
        client.close()
        cluster.close()
    return entry, started, warmed


def run(bench, quick: bool) -> None:
    from hullsplat.tools.regenerate import plan_from_dict

    overrides = {"num_frames": 6, "rig.width": 256, "rig.height": 256} if quick else {}
    plan = plan_from_dict(
        {"retries": 0, "dataset": [{"recipe": "demo", "overrides": overrides}]},
        source="bench regenerate",
    )
    rates = {}
    # (label, workers, render threads per worker): the scaling pair gives every worker one
    # core's worth; the last is what `--workers 1` does (the renderer uses every core).
    runs = [("1_worker", 1, 1), ("2_workers", 2, 1), ("1_worker_all_cores", 1, None)]
    for label, n, threads in runs:
        entry, started, warmed = _measure(bench, plan, n, label, threads)
        rates[label] = plan.num_tasks / (entry["median_ms"] / 1e3)
        bench.metric(f"regenerate/frames_per_s_{label}", rates[label], "frames/s")
        bench.metric(f"regenerate/cluster_start_s_{label}", started, "s")
        bench.metric(f"regenerate/worker_warmup_s_{label}", warmed, "s")
        if label == "2_workers":
            efficiency = rates["2_workers"] / (2 * rates["1_worker"])
            bench.metric("regenerate/efficiency_2_workers", efficiency)
