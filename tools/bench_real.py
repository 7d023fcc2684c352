"""Real captures, through the front door: ``hullsplat bench real``.

The shipped Panoptic capture (``multiview_video/panoptic_basketball`` of the real data,
Dynamic-3D-Gaussians layout, 27 cameras with masks, 640x360) is imported as a user would
(:func:`hull.importers.import_dataset`, default settings: units and up found), then:

- ``real/panoptic_units_scale`` (metres per source unit found; 1 for this capture) and the
  up axis found, printed;
- ``real/panoptic_loo_iou_mean`` and ``_worst``: leave-one-out silhouettes, the hull of 26
  cameras (default :class:`~hull.visual_hull.HullConfig`) rendered into the 27th at full
  resolution and compared with its mask by intersection over union, for each camera, at
  frames 0, 20 and 39 (``real/panoptic_loo_iou_frame{F}`` per frame);
- ``real/panoptic_fps_fast``: fast mode on the frame pool (two workers), the default
  virtual camera (:func:`tools.viewpoint.default_view`, 512x512), lit by a shared real
  light probe, as ``pipeline/fps_fast`` measures it (half the gap between frames two
  apart, after warm-up).

Skips, saying why, when the real data is absent.
"""

from __future__ import annotations

import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

LOO_FRAMES = (0, 20, 39)


def _real_root() -> Path:
    import os

    env = os.environ.get("HULLSPLAT_REAL_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared/data/real"


def loo_iou(ds, frame: int, cfg=None) -> np.ndarray:
    """(N,) float — per camera, the IoU of its mask with the hull of the other N - 1
    cameras rendered into it (``cfg``: the hull's settings, default HullConfig())."""
    from hull.visual_hull import HullConfig, HullWarning, hull_depth, prepare_frame

    cfg = cfg or HullConfig()
    masks = ds.masks(frame)
    out = np.empty(ds.num_cameras)
    for k in range(ds.num_cameras):
        rest = [i for i in range(ds.num_cameras) if i != k]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HullWarning)  # a held-out view inside the hull
            hull = prepare_frame([ds.cameras[i] for i in rest], masks[rest], cfg)
            got = hull_depth(hull, ds.cameras[k]).mask
        union = np.count_nonzero(got | masks[k])
        out[k] = np.count_nonzero(got & masks[k]) / union if union else 1.0
    return out


def _pool_fps(bench, root: Path, probe_file: Path, quick: bool) -> None:
    from hull.dataset import Dataset

    from .bench_pipeline import pool_rate
    from .pipeline import open_probe
    from .viewpoint import default_view

    virtual, _ = default_view(Dataset(root))
    per_frame, timings, _, _ = pool_rate(root, quick, probe=open_probe(probe_file), virtual=virtual)
    stages = {k: float(np.median([t[k] for t in timings])) for k in timings[0]}
    bench.echo(
        "   stage medians (ms): "
        + ", ".join(f"{k} {v:.1f}" for k, v in sorted(stages.items(), key=lambda kv: -kv[1]))
    )
    bench.metric("real/panoptic_fps_fast", 1000.0 / float(np.median(per_frame)), "frames/s")
    bench.metric("real/panoptic_latency_fast_ms", stages.get("total", float("nan")), "ms")


def run(bench, quick: bool) -> None:
    from hull.dataset import Dataset
    from hull.importers import import_dataset

    root = _real_root()
    src = root / "multiview_video" / "panoptic_basketball"
    if not (src / "train_meta.json").is_file():
        bench.echo(f"   skipped: the real Panoptic capture is not at {src} (HULLSPLAT_REAL_DATA)")
        return
    with tempfile.TemporaryDirectory(prefix="hullsplat-bench-real-") as tmp:
        out = Path(tmp) / "panoptic"
        notes = []
        t0 = time.perf_counter()
        import_dataset(src, "d3dgs", out, report=notes.append)
        bench.metric("real/panoptic_import_s", time.perf_counter() - t0, "s")
        for line in notes:
            bench.echo(f"   {line}")
        ds = Dataset(out)
        world = ds.manifest["world"]
        bench.echo(f"   world found: units {world['units']}, up {world['up']}")
        bench.metric("real/panoptic_units_scale", world["scale"])
        frames = LOO_FRAMES[:1] if quick else LOO_FRAMES
        ious = []
        for f in frames:
            iou = loo_iou(ds, f)
            ious.append(iou)
            bench.metric(f"real/panoptic_loo_iou_frame{f}", float(iou.mean()))
            bench.echo(f"   frame {f}: worst camera {int(iou.argmin())} at {iou.min():.3f}")
        ious = np.concatenate(ious)
        bench.metric("real/panoptic_loo_iou_mean", float(ious.mean()))
        bench.metric("real/panoptic_loo_iou_worst", float(ious.min()))
        probe = root / "probes" / "latlong" / "pisa_256x128.hdr"
        if probe.is_file():
            _pool_fps(bench, out, probe, quick)
        else:
            bench.echo(f"   fps skipped: no light probe at {probe}")
