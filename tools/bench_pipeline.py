"""Benchmarks of the whole relighting pipeline (``hullsplat bench pipeline``).

On the demo data set (8 cameras at 512x512, 64 lights in fast mode), generated into a
temporary folder unless ``out/demo/dataset`` already holds it:

- ``pipeline/frame_fast``: one fast-mode frame in this process, every stage, frames
  cycling through the data set after a warm-up frame (compilation); metric
  ``pipeline/fps_fast_one_process`` and the per-stage medians
  ``pipeline/stage_fast_one_process/<stage>_ms``.
- ``pipeline/fps_fast``: fast mode on a frame pool of two worker processes, one per core
  (:mod:`tools.framepool`; the lights sampled in frame order here): 1000 / the median time
  per relit frame (half the gap between frames two apart) over >= 30 frames, with
  ``pipeline/latency_fast_ms`` (one frame's time) and the workers' per-stage medians
  ``pipeline/stage_fast/<stage>_ms``.
- ``pipeline/fps_fast_720p``, ``pipeline/latency_fast_720p_ms``: the same frame pool on
  the demo at 1280x720 (8 cameras and the view; :func:`demo_720p`), with the stage medians
  ``pipeline/stage_fast_720p/<stage>_ms``.
- ``pipeline/frame_quality``: the same in quality mode (Embree shadows); ``pipeline/fps_quality``.
- ``pipeline/psnr_fast_mean``, ``pipeline/ssim_fast_mean``: fast-mode frames against the
  ground-truth relit images. Where their error lies
  (:func:`datasets_synth.evaluate.error_breakdown`): ``pipeline/psnr_fast_object_mean``
  over the pixels both the hull and the object cover, ``pipeline/fast_error_share_excess``
  the share of the squared error in pixels the hull covers and the object does not,
  ``pipeline/psnr_fast_true_outline_mean`` the PSNR with those pixels given the background
  (what an exact outline would leave: the rest is the surface's error), and
  ``pipeline/fast_normal_err_median_deg`` the fast mode's normals against the true ones.
  ``pipeline/psnr_quality_mean`` and ``pipeline/psnr_quality_no_photo_mean``: quality mode
  on every sixth frame, with and without its photo-consistent outline, against references
  that hold the true object's shadows (``shadows=True`` of
  :func:`~datasets_synth.evaluate.reference_relit`); ``..._unshadowed_ref_mean`` against the
  fast mode's references, which have none. The same fast-mode
  figures on a sphere in the demo's rig, whose visual hull is nearly its own shape:
  ``pipeline/psnr_fast_sphere_mean``, ``pipeline/sphere_mask_iou`` and
  ``pipeline/psnr_fast_sphere_true_outline_mean``.
- ``pipeline/peak_rss_mb``: peak resident memory of ``hullsplat run`` on the demo (a child
  process, its default ``--workers`` included); ``pipeline/peak_rss_mb_one_process``:
  the same with ``--workers 1``.
"""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def _demo_dataset(tmp: Path) -> Path:
    from hullsplat.datasets_synth.generate import generate
    from hullsplat.datasets_synth.recipe import load_recipe
    from hullsplat.hull.dataset import MANIFEST, verify_dataset

    cached = Path("out/demo/dataset")
    if (cached / MANIFEST).is_file() and verify_dataset(cached).ok:
        return cached
    root = tmp / "demo"
    generate(load_recipe("demo"), root, progress=False)
    return root


def _stage_medians(bench, mode: str, timings: list[dict]) -> None:
    stages = sorted({k for t in timings for k in t if k != "total"})
    for stage in stages:
        bench.metric(
            f"pipeline/stage_{mode}/{stage}_ms",
            float(np.median([t.get(stage, 0.0) for t in timings])),
            "ms",
        )


def _descendants(pid: int) -> list[int]:
    """``pid`` and every process below it (from ``/proc/<pid>/task/*/children``)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*/children"):
            try:
                todo.extend(int(c) for c in task.read_text().split())
            except OSError:
                pass  # the task ended meanwhile
    return out


def _peak_rss_kb(child: subprocess.Popen) -> int:
    """Peak resident memory in KiB of the child and its worker processes, read until it exits.

    The sum of each process's VmHWM (an upper bound of their peak together: the workers
    hold their frames and kernels for the whole run). Not ``wait4``'s ``ru_maxrss``: Linux
    carries the high-water mark of the memory the child had before ``exec`` (this
    process's own, shared by the fork) into it, so a benchmark process holding a data set
    in memory would be counted too.
    """
    import time

    from .framepool import peak_rss_kb

    peaks: dict[int, int] = {}
    while child.poll() is None:
        for pid in _descendants(child.pid):
            kb = peak_rss_kb(pid)  # None: exited between the listing and the read
            if kb is not None:
                peaks[pid] = max(peaks.get(pid, 0), kb)
        time.sleep(0.02)
    return sum(peaks.values())


def pool_rate(root: Path, quick: bool, **pool_args) -> tuple[np.ndarray, list[dict], int, float]:
    """Relight frames of ``root`` in fast mode on a two-worker frame pool after warm-up.

    Returns the time per frame coming out, ms (half the gap between frames two apart: the
    pool hands each worker its next frame ahead, so results come in pairs), each frame's
    stage timings, the number of frames and the wall time, s. ``pool_args`` go to
    :class:`~tools.framepool.FramePool` (``probe``, ``virtual``).
    """
    import time

    from .framepool import FramePool

    cycle = 8 if quick else 16  # frames held by each worker, relit in turn
    n = 8 if quick else 36
    with FramePool(root, "fast", workers=2, preload=range(cycle), **pool_args) as pool:
        list(pool.run(range(4)))  # warm-up: the workers compile (or load) their kernels
        order = list(itertools.islice(itertools.cycle(range(cycle)), n))
        stamps, timings = [], []
        t0 = time.perf_counter()
        # a stream's consumer takes each image and lets it go: only the timings are kept
        # (holding every image would add fresh pages, ~3 ms of system time a frame here)
        for r in pool.run(order):
            stamps.append(time.perf_counter())
            timings.append(r.timings)
    times = np.concatenate([[t0], stamps])
    return (times[2:] - times[:-2]) * 1e3 / 2, timings, n, float(stamps[-1] - t0)


def _pooled_fast(bench, root: Path, quick: bool) -> None:
    """Fast mode on a :class:`~tools.framepool.FramePool` of two workers (one per core).

    ``pipeline/fps_fast`` is 1000 / the median time per relit frame coming out (half the
    time between frames two apart), over >= 30 frames after warm-up
    (``pipeline/fps_fast_mean``: frames / wall time);
    ``pipeline/latency_fast_ms`` the median time of one frame (the worker's stages plus
    the lights, sampled in frame order in the calling process).
    """
    per_frame, timings, n, wall = pool_rate(root, quick)
    bench.echo(
        f"   frame pool, 2 workers: {n} frames, median time per frame {np.median(per_frame):.1f} ms, "
        f"median latency {np.median([t['total'] for t in timings]):.1f} ms"
    )
    bench.metric("pipeline/fps_fast", 1000.0 / float(np.median(per_frame)), "frames/s")
    bench.metric("pipeline/fps_fast_mean", n / wall, "frames/s")
    bench.metric(
        "pipeline/latency_fast_ms",
        float(np.median([t["total"] for t in timings])),
        "ms",
    )
    _stage_medians(bench, "fast", timings)


def demo_720p(tmp: Path, frames: int = 24) -> Path:
    """The demo at 1280x720: 8 cameras and the virtual view of 1280x720 (the same rig,
    motion and light; the view's field of view as the demo's, so the object covers about
    (720 / 512)^2 = 2 times the pixels)."""
    from hullsplat.datasets_synth.generate import generate
    from hullsplat.datasets_synth.recipe import load_recipe

    recipe = load_recipe(
        "demo",
        {"name": "demo_720p", "num_frames": frames, "rig": {"width": 1280, "height": 720}},
    )
    root = tmp / "demo_720p"
    generate(recipe, root, progress=False)
    return root


def _pooled_fast_720p(bench, tmp: Path, quick: bool) -> None:
    """Fast mode at 720p on the two-worker frame pool: ``pipeline/fps_fast_720p``,
    ``pipeline/latency_fast_720p_ms`` and the stage medians ``pipeline/stage_fast_720p/``."""
    root = demo_720p(tmp, 16 if quick else 24)
    per_frame, timings, n, _ = pool_rate(root, quick)
    bench.echo(
        f"   720p, frame pool, 2 workers: {n} frames, median time per frame "
        f"{np.median(per_frame):.1f} ms, median latency "
        f"{np.median([t['total'] for t in timings]):.1f} ms"
    )
    bench.metric("pipeline/fps_fast_720p", 1000.0 / float(np.median(per_frame)), "frames/s")
    bench.metric(
        "pipeline/latency_fast_720p_ms", float(np.median([t["total"] for t in timings])), "ms"
    )
    _stage_medians(bench, "fast_720p", timings)


def _true_outline_psnr(image, ref, hull, truth) -> float:
    """PSNR of ``image`` against ``ref`` with the pixels the hull covers and the object does
    not given the background (0): what an exact outline would leave."""
    from hullsplat.datasets_synth.evaluate import compare

    return compare(np.where((hull & ~truth)[..., None], 0.0, image), ref)[0]


def _convex_object(bench, tmp: Path, frames: int) -> None:
    """Fast mode on a sphere in the demo's rig: an object whose visual hull is nearly its
    own shape (``pipeline/psnr_fast_sphere_mean``, ``pipeline/sphere_mask_iou``: the hull
    outline's IoU with the true one, ``pipeline/psnr_fast_sphere_true_outline_mean``)."""
    from hullsplat.datasets_synth.evaluate import compare, read_ground_truth, reference_relit
    from hullsplat.datasets_synth.generate import generate
    from hullsplat.datasets_synth.recipe import load_recipe
    from hullsplat.hull.dataset import Dataset

    from .pipeline import Pipeline, ProbeSource, dataset_frames
    from .relight import _exposure

    recipe = load_recipe(
        "demo",
        {
            "name": "demo_sphere",
            "num_frames": frames,
            "scene": {"kind": "sphere", "size_m": 0.9, "position": (0.0, 0.9, 0.0)},
        },
    )
    root = tmp / "demo_sphere"
    generate(recipe, root, progress=False)
    ds = Dataset(root)
    probe = ProbeSource.from_dataset(ds)
    pipe = Pipeline(ds.virtual_camera, probe.camera, "fast")
    psnrs, ious, outlined, exposure = [], [], [], None
    for frame in dataset_frames(ds, probe, range(frames)):
        result = pipe.process(frame)
        exposure = exposure or _exposure(result)
        ref = reference_relit(ds, frame.index, pipe.config.material) * exposure
        gt = read_ground_truth(ds, frame.index)
        hull = np.isfinite(result.depth)
        psnrs.append(compare(result.image * exposure, ref)[0])
        ious.append((hull & gt.mask).sum() / (hull | gt.mask).sum())
        outlined.append(_true_outline_psnr(result.image * exposure, ref, hull, gt.mask))
    bench.metric("pipeline/psnr_fast_sphere_mean", float(np.mean(psnrs)), "dB")
    bench.metric("pipeline/sphere_mask_iou", float(np.mean(ious)))
    bench.metric("pipeline/psnr_fast_sphere_true_outline_mean", float(np.mean(outlined)), "dB")


def run(bench, quick: bool) -> None:
    from hullsplat.datasets_synth.evaluate import (
        angular_error_deg,
        compare,
        error_breakdown,
        read_ground_truth,
        reference_relit,
    )
    from hullsplat.hull.dataset import Dataset

    from .modes import preset
    from .pipeline import Pipeline, ProbeSource, dataset_frames
    from .relight import _exposure

    with tempfile.TemporaryDirectory(prefix="hullsplat-bench-pipeline-") as tmp:
        root = _demo_dataset(Path(tmp))
        ds = Dataset(root)
        probe = ProbeSource.from_dataset(ds)
        n = 8 if quick else ds.num_frames
        frames = list(dataset_frames(ds, probe, range(n)))
        for mode, repeats in (("fast", 8 if quick else 30), ("quality", 3 if quick else 8)):
            pipe = Pipeline(ds.virtual_camera, probe.camera, mode)
            order = itertools.cycle(frames)
            results = []

            def one(pipe=pipe, order=order, results=results):
                results.append(pipe.process(next(order)))

            entry = bench.measure(f"pipeline/frame_{mode}", one, repeats=repeats, warmup=2)
            # fast mode: the one-process figures; fps_fast is the frame pool's (below)
            key = f"{mode}_one_process" if mode == "fast" else mode
            bench.metric(f"pipeline/fps_{key}", 1000.0 / entry["median_ms"], "frames/s")
            _stage_medians(bench, key, [r.timings for r in results[2:]])
        _pooled_fast(bench, root, quick)
        _pooled_fast_720p(bench, Path(tmp), quick)

        pipe = Pipeline(ds.virtual_camera, probe.camera, "fast")
        psnrs, ssims, parts, angles, outlined = [], [], [], [], []
        exposure = None
        for frame in frames[: 6 if quick else n]:
            result = pipe.process(frame)
            exposure = exposure or _exposure(result)
            ref = reference_relit(ds, frame.index, pipe.config.material)
            p, q = compare(result.image * exposure, ref * exposure)
            psnrs.append(p)
            ssims.append(q)
            gt = read_ground_truth(ds, frame.index)
            hull = np.isfinite(result.depth)
            parts.append(error_breakdown(result.image * exposure, ref * exposure, hull, gt.mask))
            outlined.append(
                _true_outline_psnr(result.image * exposure, ref * exposure, hull, gt.mask)
            )
            # both normal maps are camera space
            angles.append(angular_error_deg(result.normals, gt.normal, hull & gt.mask))
        bench.metric("pipeline/psnr_fast_mean", float(np.mean(psnrs)), "dB")
        bench.metric("pipeline/psnr_fast_min", float(np.min(psnrs)), "dB")
        bench.metric("pipeline/ssim_fast_mean", float(np.mean(ssims)))
        bench.metric(
            "pipeline/psnr_fast_object_mean",
            float(np.mean([p["psnr_object"] for p in parts])),
            "dB",
        )
        bench.metric(
            "pipeline/fast_error_share_excess", float(np.mean([p["share_excess"] for p in parts]))
        )
        bench.metric("pipeline/psnr_fast_true_outline_mean", float(np.mean(outlined)), "dB")

        # quality mode, with and without its photo-consistent outline, against references
        # with the true object's shadows (the quality mode renders shadows), and against the
        # fast mode's references without them
        quality_frames = frames[:: 24 if quick else 6]
        material = preset("quality").material  # the photo-less variant keeps it
        shadowed = {
            f.index: reference_relit(ds, f.index, material, shadows=True) for f in quality_frames
        }
        plain = {f.index: reference_relit(ds, f.index, material) for f in quality_frames}
        for key, cfg in (
            ("psnr_quality_mean", preset("quality")),
            ("psnr_quality_no_photo_mean", dataclasses.replace(preset("quality"), photo=None)),
        ):
            pipe = Pipeline(ds.virtual_camera, probe.camera, cfg)
            scores, unshadowed = [], []
            for frame in quality_frames:
                result = pipe.process(frame)
                image = result.image * exposure
                scores.append(compare(image, shadowed[frame.index] * exposure)[0])
                unshadowed.append(compare(image, plain[frame.index] * exposure)[0])
            bench.metric(f"pipeline/{key}", float(np.mean(scores)), "dB")
            bench.metric(
                f"pipeline/{key.replace('_mean', '_unshadowed_ref_mean')}",
                float(np.mean(unshadowed)),
                "dB",
            )
        bench.metric(
            "pipeline/fast_normal_err_median_deg", float(np.median(np.concatenate(angles))), "deg"
        )
        _convex_object(bench, Path(tmp), 4 if quick else 8)

        for key, extra in (("peak_rss_mb", []), ("peak_rss_mb_one_process", ["--workers", "1"])):
            cmd = [
                sys.executable,
                "-m",
                "hullsplat",
                "run",
                str(root),
                "--out",
                str(Path(tmp) / key),
                "--quiet",
                *extra,
            ]
            if quick:
                cmd += ["--frames", "4"]
            child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
            peak_kb = _peak_rss_kb(child)
            if child.returncode != 0:
                raise RuntimeError(f"hullsplat run exited with status {child.returncode}")
            bench.metric(f"pipeline/{key}", peak_kb / 1024.0, "MB")
