"""Real captures, through the front door: ``hullsplat bench real``.

The shipped Panoptic capture (``multiview_video/panoptic_basketball`` of the real data,
Dynamic-3D-Gaussians layout, 27 cameras with masks, 640x360) is imported as a user would
(:func:`hull.importers.import_dataset`, default settings: units and up found), then:

- ``real/panoptic_units_scale`` (metres per source unit found; 1 for this capture) and the
  up axis found, printed;
- ``real/panoptic_empty_hull_frames``: frames whose hull of all 27 cameras is empty (0);
- ``real/panoptic_loo_iou_mean`` and ``_worst``: leave-one-out silhouettes, the hull of 26
  cameras (default :class:`~hull.visual_hull.HullConfig`) rendered into the 27th at full
  resolution and compared with its mask by intersection over union, for each camera, at
  frames 0, 20 and 39 (``real/panoptic_loo_iou_frame{F}`` per frame);
- ``real/panoptic_loo_psnr_fg``, ``_fast`` and ``_nearest``: six spread cameras held out
  one at a time, rendered unlit from the other 26 by the quality preset (``_fast``: the
  fast preset) and compared with their own images (8-bit sRGB PSNR inside the union of
  the real and the rendered masks; :func:`loo_psnr_fg`);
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
    from hullsplat.hull.visual_hull import HullConfig, HullWarning, hull_depth, prepare_frame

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


def loo_psnr_fg(bench, ds, frames) -> None:
    """Novel views of the capture: ``real/panoptic_loo_psnr_fg`` and ``_nearest``.

    Each of the capture cameras with cam_id 1, 5, 9, 14, 20 and 27 (named ``cam_XX``:
    :func:`tools.viewpoint.camera_names`) is held out in turn: the hull and the texture
    of the other 26 (:meth:`tools.pipeline.FrameInput.restricted`) are rendered unlit
    (``shading="unlit"``: the capture's own colours) into it, with its own K, R, t and
    640x360, by the quality preset (the photo-consistent depth; its photo-consistent
    outline stands aside on a rig this dense, :meth:`hull.photo.PhotoConfig.band_width`)
    with ``feather_px=0`` (the fade would darken the outline toward a black background
    the capture does not have). The PSNR is of 8-bit sRGB codes (peak 255, as the
    capture's images are stored), over the three channels of the pixels in the union of
    the camera's real mask and the splats' coverage: missed object and overhanging hull
    both count. The mean is over cameras and ``frames``; a table per camera is printed.
    ``_fast``: the same by the fast preset (the hull's own depth). ``_nearest``: the
    quality preset with each pixel coloured by the one camera nearest in angle that sees
    it (``texture.blend_cameras=1``) instead of a blend of 3.
    """
    from hullsplat.hull.dataset import linear_to_srgb8
    from hullsplat.hull.visual_hull import HullWarning

    from .modes import apply_overrides, preset
    from .pipeline import FrameInput, Pipeline
    from .viewpoint import camera_names

    def psnr_in_union(image8, real8, real_mask, rendered_mask) -> float:
        union = real_mask | rendered_mask
        if not union.any():
            raise ValueError("masks: the real and the rendered masks are both empty")
        d = image8[union].astype(np.float64) - real8[union]
        mse = float(np.mean(d * d))
        return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)

    names = camera_names(ds)
    held = [names.index(f"cam_{c:02d}") for c in (1, 5, 9, 14, 20, 27)]
    unlit = ["shading=unlit", "feather_px=0"]
    base = apply_overrides(preset("quality"), unlit)
    variants = {
        "blend": base,
        "fast": apply_overrides(preset("fast"), unlit),
        "nearest": apply_overrides(base, ["texture.blend_cameras=1"]),
    }
    psnr = {v: np.empty((len(held), len(frames))) for v in variants}
    for j, f in enumerate(frames):
        full = FrameInput(f, ds.cameras, ds.masks(f), ds.images(f), None)  # unlit: no probe
        for i, k in enumerate(held):
            frame = full.restricted([c for c in range(ds.num_cameras) if c != k])
            real8 = linear_to_srgb8(full.images[k])  # the PNG's own codes again
            for v, cfg in variants.items():
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", HullWarning)  # held-out view inside the hull
                    r = Pipeline(ds.cameras[k], None, cfg).process(frame)
                psnr[v][i, j] = psnr_in_union(
                    linear_to_srgb8(r.image), real8, full.masks[k], r.coverage
                )
    bench.echo("   held-out novel views, PSNR (dB, 8-bit sRGB, in the union of the masks):")
    bench.echo(
        "   camera  " + "  ".join(f"frame {f:>2d}" for f in frames) + "   mean    fast  nearest"
    )
    for i, k in enumerate(held):
        row = "  ".join(f"{x:8.2f}" for x in psnr["blend"][i])
        bench.echo(
            f"   {names[k]:<7s} {row}  {psnr['blend'][i].mean():6.2f}  "
            f"{psnr['fast'][i].mean():6.2f}  {psnr['nearest'][i].mean():7.2f}"
        )
    bench.metric("real/panoptic_loo_psnr_fg", float(psnr["blend"].mean()), "dB")
    bench.metric("real/panoptic_loo_psnr_fg_fast", float(psnr["fast"].mean()), "dB")
    bench.metric("real/panoptic_loo_psnr_fg_nearest", float(psnr["nearest"].mean()), "dB")


def _empty_frames(ds) -> int:
    """Frames whose hull of every camera (default settings) is empty: should be none."""
    from hullsplat.hull.visual_hull import HullConfig, HullWarning, prepare_frame

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HullWarning)
        return sum(
            prepare_frame(ds.cameras, ds.masks(f), HullConfig()).empty for f in range(ds.num_frames)
        )


def _pool_fps(bench, root: Path, probe_file: Path, quick: bool) -> None:
    from hullsplat.hull.dataset import Dataset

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
    from hullsplat.hull.dataset import Dataset
    from hullsplat.hull.importers import import_dataset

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
        bench.metric("real/panoptic_empty_hull_frames", _empty_frames(ds), "frames")
        bench.metric("real/panoptic_loo_iou_mean", float(ious.mean()))
        bench.metric("real/panoptic_loo_iou_worst", float(ious.min()))
        loo_psnr_fg(bench, ds, frames)
        probe = root / "probes" / "latlong" / "pisa_256x128.hdr"
        if probe.is_file():
            _pool_fps(bench, out, probe, quick)
        else:
            bench.echo(f"   fps skipped: no light probe at {probe}")
