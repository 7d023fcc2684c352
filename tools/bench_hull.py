"""Benchmarks of the visual hull stage: ``hullsplat bench hull``.

Speed (medians after warm-up, on whatever cores numba is given):

- ``hull/depth_{S}_{N}cams``: a whole frame, depth + mask of an S x S virtual view from N
  cameras of 512 x 512: :func:`~hull.visual_hull.prepare_frame` (contours, bounding
  polyhedron) and :func:`~hull.visual_hull.hull_depth`.
- ``hull/depth_view_{S}_{N}cams``: the per-view part alone (frame prepared).
- ``hull/depth_512_8cams_fast``: the same frame with the fast mode's hull settings
  (``HullConfig.ray_step=2``); ``hull/fast_mask_mismatch_px`` and
  ``hull/fast_depth_dev_p99_px`` (99th percentile, in pixel footprints) against every ray
  traced.
- ``hull/texture_{S}_{N}cams``: :func:`~hull.texture.texture` on top (visibility maps cached).
- ``hull/refdepth_{S}_{N}cams``: building the per-frame visibility maps (each camera's own
  hull depth at the texture's ``visibility_scale``).
- ``hull/carving_baseline``: voxel carving at the output's pixel footprint plus a DDA render
  of the voxels into the same view; metric ``hull/speedup_vs_carving``. The carving samples
  the silhouettes interpolated, as the hull's sub-pixel contours do (nearer its accuracy:
  ``hull/carving_depth_err_median_mm`` beside ``hull/humanoid_depth_err_median_mm``);
  ``hull/carving_binary`` / ``hull/speedup_vs_carving_binary`` with nearest-pixel lookups
  (faster, coarser).

Accuracy: the humanoid's depth error against its exact ray-cast depth, the TUM bunny's
leave-one-out mask IoU (``hull/tum_bunny_loo_iou_mean``, full resolution; quarter resolution
with ``--quick``), and the same on Middlebury dinoSparseRing with silhouettes thresholded by
:mod:`hull.silhouettes` (``hull/dino_loo_iou_mean``), when the real data is present.

The scene is a humanoid-ish union of ellipsoids whose silhouettes are rendered exactly from
their projected outlines (2 x 2 samples per pixel), so the benchmark needs no data set.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from hullsplat.hull import _reference as ref
from hullsplat.hull.camera import Camera
from hullsplat.hull.texture import TextureConfig, reference_depths, texture
from hullsplat.hull.visual_hull import (
    HullConfig,
    carve_voxels,
    hull_depth,
    prepare_frame,
    render_voxels,
)

REF_SIZE = 512


def _rig(n: int, size: int = REF_SIZE) -> list[Camera]:
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        h = 1.0 + 0.6 * (k % 2)
        eye = [3.0 * np.sin(a), h, 3.0 * np.cos(a)]
        cams.append(Camera.look_at(eye, [0, 0.9, 0], width=size, height=size, fov_y_deg=40))
    return cams


def _virtual(size: int) -> Camera:
    a = np.radians(20.0)
    eye = [3.2 * np.sin(a), 1.3, 3.2 * np.cos(a)]
    return Camera.look_at(eye, [0, 0.9, 0], width=size, height=size, fov_y_deg=40)


def _scene(n: int):
    parts = ref.humanoid_ellipsoids()
    cams = _rig(n)
    masks = [ref.ellipsoid_outline_masks(c, *parts, factor=2) for c in cams]
    # texture content does not change the cost; a smooth colour pattern per camera
    ys, xs = np.mgrid[0:REF_SIZE, 0:REF_SIZE].astype(np.float32) / REF_SIZE
    images = np.stack(
        [
            np.stack([xs, ys, np.full_like(xs, (k + 1) / (n + 1))], axis=-1) * m[..., None]
            for k, m in enumerate(masks)
        ]
    ).astype(np.float32)  # (N, H, W, 3): the texture reads it in place
    return cams, masks, images, parts


def _real_root() -> Path:
    import os

    env = os.environ.get("HULLSPLAT_REAL_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared/data/real"


def _bunny_loo(scale: float):
    import cv2

    root = _real_root() / "multiview" / "tum_bunny"
    if not (root / "calib").is_dir():
        return None
    cams, masks = [], []
    for k in range(36):
        lines = (root / "calib" / f"{k:04d}.txt").read_text().split("\n")
        P = np.array([[float(v) for v in line.split()] for line in lines[1:4]])
        sil = cv2.imread(str(root / "silhouettes" / f"{k:04d}.png"), cv2.IMREAD_GRAYSCALE)
        H, W = sil.shape
        cam = Camera.from_projection(P, W, H)
        m = (sil == 0).astype(np.float32)  # 0 is the object
        if scale != 1.0:
            cam = cam.scaled(scale)
            m = cv2.resize(m, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        cams.append(cam)
        masks.append(m)
    ious = []
    for k in range(36):
        others = [i for i in range(36) if i != k]
        frame = prepare_frame([cams[i] for i in others], [masks[i] for i in others])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            hd = hull_depth(frame, cams[k])
        sil = masks[k] >= 0.5
        ious.append((hd.mask & sil).sum() / (hd.mask | sil).sum())
    return np.array(ious)


def _dino_loo():
    """Leave-one-out IoU on Middlebury dinoSparseRing with thresholded silhouettes (the
    data set has none): the hull of 15 views rendered into the 16th, against that view's
    own thresholded silhouette."""
    root = _real_root() / "multiview" / "middlebury_dinoSparseRing"
    if not root.is_dir():
        return None
    from hullsplat.hull.importers import read_image, read_middlebury
    from hullsplat.hull.silhouettes import dark_backdrop_config, make_silhouettes

    cap = read_middlebury(root)
    sils = make_silhouettes(dark_backdrop_config(), images=[read_image(p) for p in cap.images])
    cams = list(cap.cameras)
    ious = []
    for k in range(len(cams)):
        others = [i for i in range(len(cams)) if i != k]
        frame = prepare_frame([cams[i] for i in others], [sils[i] for i in others])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            hd = hull_depth(frame, cams[k])
        ious.append((hd.mask & sils[k]).sum() / (hd.mask | sils[k]).sum())
    return np.array(ious)


def run(bench, quick: bool) -> None:
    reps = 5 if quick else 30
    scenes = {n: _scene(n) for n in (4, 8, 16)}
    cfg = HullConfig()
    # ---- speed: depth + mask, whole frame and per view
    for size, n in ((512, 8), (512, 4), (512, 16), (256, 8), (1024, 8)):
        cams, masks, _, _ = scenes[n]
        virtual = _virtual(size)

        def frame_and_view(cams=cams, masks=masks, virtual=virtual):
            return hull_depth(prepare_frame(cams, masks, cfg), virtual)

        bench.measure(f"hull/depth_{size}_{n}cams", frame_and_view, repeats=reps)
        frame = prepare_frame(cams, masks, cfg)
        bench.measure(
            f"hull/depth_view_{size}_{n}cams",
            lambda frame=frame, virtual=virtual: hull_depth(frame, virtual),
            repeats=reps,
        )
    # ---- the fast mode's hull: every other row and column traced, the rest filled
    from .modes import preset

    fast = preset("fast").hull
    cams, masks, _, _ = scenes[8]
    virtual = _virtual(512)
    bench.measure(
        "hull/depth_512_8cams_fast",
        lambda: hull_depth(prepare_frame(cams, masks, fast), virtual),
        repeats=reps,
    )
    exact = hull_depth(prepare_frame(cams, masks, cfg), virtual)
    filled = hull_depth(prepare_frame(cams, masks, fast), virtual)
    bench.metric("hull/fast_mask_mismatch_px", int((filled.mask != exact.mask).sum()), "px")
    both = filled.mask & exact.mask
    rel = np.abs(filled.depth[both] - exact.depth[both]) * virtual.fx / exact.depth[both]
    bench.metric("hull/fast_depth_dev_p99_px", float(np.percentile(rel, 99)), "footprints")
    # ---- texture on top, and the per-frame visibility maps
    tcfg = TextureConfig()
    cams, masks, images, parts = scenes[8]
    virtual = _virtual(512)
    frame = prepare_frame(cams, masks, cfg)
    hd = hull_depth(frame, virtual)
    reference_depths(frame, tcfg.visibility_scale)
    bench.measure("hull/texture_512_8cams", lambda: texture(frame, images, hd, tcfg), repeats=reps)

    def refdepth():
        fr = prepare_frame(cams, masks, cfg)
        return reference_depths(fr, tcfg.visibility_scale)

    bench.measure("hull/refdepth_512_8cams", refdepth, repeats=max(3, reps // 3))
    # ---- accuracy on the humanoid
    truth = ref.ellipsoid_hits(virtual, *parts)
    both = hd.mask & np.isfinite(truth)
    err = np.abs(hd.depth[both] - truth[both])
    bench.metric("hull/humanoid_depth_err_median_mm", float(np.median(err)) * 1e3, "mm")
    bench.metric("hull/humanoid_depth_err_p90_mm", float(np.percentile(err, 90)) * 1e3, "mm")
    bench.metric("hull/humanoid_within_1cm", float(np.mean(err <= 0.01)))
    sees = np.isfinite(truth)
    bench.metric("hull/humanoid_mask_iou", float((hd.mask & sees).sum() / (hd.mask | sees).sum()))
    # ---- the carving baseline: voxels as fine as the output's pixel footprint
    footprint = float(np.nanmedian(hd.depth)) / virtual.fx
    bench.echo(f"   carving voxel size {footprint * 1e3:.2f} mm (the 512 view's pixel footprint)")
    ours = bench.results["hull/depth_512_8cams"]["median_ms"]
    ours_err = float(np.median(err)) * 1e3
    for key, smooth in (("carving_baseline", True), ("carving_binary", False)):

        def carving(smooth=smooth):
            fr = prepare_frame(cams, masks, cfg)
            return render_voxels(carve_voxels(fr, footprint, smooth=smooth), virtual)

        base = bench.measure(f"hull/{key}", carving, repeats=3, warmup=1)
        vox = carving()
        both = hd.mask & np.isfinite(vox) & np.isfinite(truth)
        vox_err = float(np.median(np.abs(vox[both] - truth[both]))) * 1e3
        suffix = "" if smooth else "_binary"
        bench.metric(f"hull/speedup_vs_carving{suffix}", base["median_ms"] / ours, "x")
        bench.metric(f"hull/carving{suffix}_depth_err_median_mm", vox_err, "mm")
        bench.echo(
            f"   {'interpolated' if smooth else 'nearest-pixel'} carving: median depth error "
            f"{vox_err:.2f} mm against the hull's {ours_err:.2f} mm"
        )
    # ---- real data
    ious = _bunny_loo(0.25 if quick else 1.0)
    if ious is None:
        bench.echo("   TUM bunny not found: leave-one-out IoU skipped")
    else:
        bench.metric("hull/tum_bunny_loo_iou_mean", float(ious.mean()))
        bench.metric("hull/tum_bunny_loo_iou_worst", float(ious.min()))
    dino = _dino_loo()
    if dino is None:
        bench.echo("   dinoSparseRing not found: leave-one-out IoU skipped")
    else:
        bench.metric("hull/dino_loo_iou_mean", float(dino.mean()))
        bench.metric("hull/dino_loo_iou_worst", float(dino.min()))
