"""Benchmarks of the splat stage (``hullsplat bench splat``).

The input is analytic, so no data set is needed: a sphere of radius 0.5 m ray-cast into a
512x512 camera 3 m away (27 deg field of view: ~100k pixels), with a smooth albedo pattern,
lit by 64 world-space lights. Timings (medians after warm-up, numba compiled):

- ``splat/lowpass_512_<method>``: bilateral, symmetric, guided, median (masked, edge-preserving).
- ``splat/normals_512_<method>``: height, angle (the paper's), cross, fals, pca; their
  errors on the sphere (``normals_err_*``) and on the synthetic humanoid, three frames of
  the demo recipe (``humanoid_normals_err_*``), clean and noisy after the low-pass.
- ``splat/lowpass_normals_512``: the default low-pass (symmetric) + cross, the fast mode's pair.
- ``splat/surfels_512``: one surfel per pixel, world space.
- ``splat/simplify_512_30pct`` (quadtree) and ``splat/simplify_512_30pct_quadric``.
- ``splat/render_{disc,ewa}_512_64``: all surfels, 512x512, 64 lights, shading included;
  ``..._512_0``: the same without lights (rasterisation only);
  ``..._512_64_simplified``: the 30% quadtree surfels.
- ``splat/fast_frame_512_64``: the fast mode's chain from the noisy depth to the shaded
  image: the default low-pass, cross normals, quadtree simplification to 30%, disc splats.
- ``splat/baseline_pyvista_{points,points_gaussian}``: the same surfels, pre-lit per surfel
  by the same shade, drawn by VTK off screen and read back.

Metrics: the normals' angular error (mean and 90th percentile, degrees) for every method on
the clean and the noisy depth (Gaussian noise of a quarter pixel footprint, then the
default low-pass); relit PSNR against the exactly shaded ground truth from the same view
and from a view 20 deg away, holes in the ground-truth mask, and the simplification's cost
in PSNR. From 20 deg away the ground truth is restricted to what the depth camera saw
(``_seen``: the sphere facing it, up to its silhouette; ``_well_seen``: at ``|cos| >= 0.2``).

Images: ``out/bench/splat_20deg_{disc,ewa}.png`` (under the working directory): the view
20 deg away, rows for the surfels with exact and with estimated normals, columns ground
truth | render | 4 x |difference| | holes (red) over the seen part (grey), sRGB at one
exposure.
"""

from __future__ import annotations

import os

import numpy as np

SIZE = 512
FOV_DEG = 27.0
CENTER = np.array([0.1, 1.0, -0.2])
RADIUS = 0.5
NOISE_FOOTPRINTS = 0.25


def _camera(azimuth_deg: float = 0.0):
    from hullsplat.hull.camera import Camera

    a = np.radians(25.0 + azimuth_deg)
    d = np.array([np.sin(a), 0.35, np.cos(a)])
    eye = CENTER + 3.0 * d / np.linalg.norm(d)
    return Camera.look_at(eye, CENTER, width=SIZE, height=SIZE, fov_y_deg=FOV_DEG)


def _sphere(cam):
    """Exact depth, mask, camera-space normals and albedo of the sphere seen by ``cam``."""
    rays = cam.camera_rays()
    c = cam.R @ CENTER + cam.t
    a = np.einsum("hwk,hwk->hw", rays, rays)
    b = -2.0 * rays @ c
    disc = b * b - 4 * a * (c @ c - RADIUS**2)
    mask = disc > 0
    t = (-b - np.sqrt(np.where(mask, disc, 0.0))) / (2 * a)
    p = rays * t[..., None]
    n = np.where(mask[..., None], (p - c) / RADIUS, 0.0)
    dirs = n @ cam.R  # world directions from the centre
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    alb = np.stack(
        [
            0.55 + 0.25 * np.sin(4.0 * x + 1.0) * np.cos(3.0 * y),
            0.45 + 0.2 * np.cos(5.0 * z - 0.5),
            0.5 + 0.2 * np.sin(3.0 * y + 2.0 * z),
        ],
        -1,
    )
    alb = np.where(mask[..., None], alb, 0.0)
    depth = np.where(mask, t, np.nan)
    return depth.astype(np.float32), mask, n.astype(np.float32), alb.astype(np.float32)


def _lights(k: int = 64):
    from hullsplat.lighting.lights import LightSet

    rng = np.random.default_rng(7)
    d = rng.normal(size=(k, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = rng.uniform(0.02, 0.1, (k, 3))
    return LightSet(d, c)


def _gt(cam, mask, normals, albedo, lights, material, ambient):
    from hullsplat.lighting.shading import shade

    rays = cam.camera_rays()[mask]
    v = (-rays / np.linalg.norm(rays, axis=1, keepdims=True)) @ cam.R
    img = np.zeros(mask.shape + (3,), np.float32)
    img[mask] = shade(
        (normals[mask] @ cam.R).astype(np.float32),
        v.astype(np.float32),
        albedo[mask],
        lights,
        material,
        ambient,
    )
    return img


def _psnr(img, ref, region):
    mse = float(((img[region] - ref[region]) ** 2).mean())
    peak = float(ref[region].max())
    return float("inf") if mse == 0 else 10 * np.log10(peak * peak / mse)


def _measure(bench, bench_id, fn, repeats, warmup=3):
    """``bench.measure`` plus the median process CPU time per call (all threads together) as
    the metric ``<id>_cpu_ms``: on a shared machine the wall-clock median depends on the
    other processes, the CPU time much less (a quiet 2-core machine approaches CPU / 2 for the
    parallel kernels)."""
    import time

    entry = bench.measure(bench_id, fn, repeats=repeats, warmup=warmup)
    cpu = []
    for _ in range(max(3, min(repeats, 10))):
        t0 = time.process_time()
        fn()
        cpu.append((time.process_time() - t0) * 1e3)
    bench.metric(f"{bench_id}_cpu_ms", float(np.median(cpu)), "ms CPU")
    return entry


def _pct(part, whole) -> float:
    return 100.0 * float(part.sum()) / max(1, int(whole.sum()))


def _cos_to(cam, depth, mask, normals, source):
    """(H, W) cosine between each sphere point's normal and the direction to ``source``."""
    p_w = (cam.camera_rays() * np.nan_to_num(depth)[..., None] - cam.t) @ cam.R
    n_w = normals @ cam.R
    v = source.center - p_w
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(mask, np.einsum("hwk,hwk->hw", n_w, v), -1.0)


def run(bench, quick: bool) -> None:
    from hullsplat.datasets_synth.evaluate import angular_error_deg
    from hullsplat.lighting.lights import LightSet, Material
    from hullsplat.splat.lowpass import LowpassConfig, lowpass_depth
    from hullsplat.splat.normals import NormalConfig, NormalMap, estimate_normals
    from hullsplat.splat.render import RenderConfig, render_surfels
    from hullsplat.splat.simplify import SimplifyConfig, simplify_surfels
    from hullsplat.splat.surfels import make_surfels

    reps = 5 if quick else 50
    bench.metric(
        "splat/loadavg_1min_start", os.getloadavg()[0], "(other processes share the cores)"
    )
    cam = _camera()
    depth, mask, gt_n, alb = _sphere(cam)
    bench.metric("splat/bench_pixels", float(mask.sum()), "valid pixels")
    rng = np.random.default_rng(1)
    foot = float(np.nanmean(depth)) / cam.fx
    noisy = (depth + rng.normal(0, NOISE_FOOTPRINTS * foot, depth.shape)).astype(np.float32)

    # -------------------------------------------------------------------- low-pass
    for method in ("bilateral", "symmetric", "guided", "median"):
        cfg = LowpassConfig(method=method)
        if method == "median":  # at radius 2, the largest cv2's float32 median takes
            cfg = LowpassConfig(method=method, radius=2)
        _measure(
            bench, f"splat/lowpass_512_{method}", lambda c=cfg: lowpass_depth(noisy, mask, c), reps
        )
    smooth = lowpass_depth(noisy, mask, LowpassConfig())

    # -------------------------------------------------------------------- normals
    for method in ("height", "angle", "cross", "fals", "pca"):
        cfg = NormalConfig(method=method)
        slow = method == "pca"
        _measure(
            bench,
            f"splat/normals_512_{method}",
            lambda c=cfg: estimate_normals(smooth, mask, cam, c),
            3 if (slow or quick) else reps,
            warmup=1 if slow else 3,
        )
        for case, d in (("clean", depth), ("noisy", smooth)):
            err = angular_error_deg(estimate_normals(d, mask, cam, cfg).normals, gt_n, mask)
            bench.metric(f"splat/normals_err_mean_deg_{method}_{case}", err.mean(), "deg")
            bench.metric(
                f"splat/normals_err_p90_deg_{method}_{case}", np.percentile(err, 90), "deg"
            )
    _humanoid_normals(bench, quick)
    _normals_table(bench)
    paper = NormalConfig(method="height", combine="paper")
    err = angular_error_deg(estimate_normals(depth, mask, cam, paper).normals, gt_n, mask)
    bench.metric("splat/normals_err_mean_deg_height_paper_combine_clean", err.mean(), "deg")
    ortho = NormalConfig(method="height", perspective=False)
    err = angular_error_deg(estimate_normals(depth, mask, cam, ortho).normals, gt_n, mask)
    bench.metric("splat/normals_err_mean_deg_height_no_perspective_clean", err.mean(), "deg")
    lp = LowpassConfig()
    _measure(
        bench,
        "splat/lowpass_normals_512",
        lambda: estimate_normals(lowpass_depth(noisy, mask, lp), mask, cam),
        reps,
    )

    # -------------------------------------------------------------------- surfels
    nm = estimate_normals(depth, mask, cam)  # from the exact depth
    _measure(bench, "splat/surfels_512", lambda: make_surfels(depth, mask, nm, alb, cam), reps)
    surfels = make_surfels(depth, mask, nm, alb, cam)
    scfg = SimplifyConfig()
    _measure(
        bench,
        "splat/simplify_512_30pct",
        lambda: simplify_surfels(depth, mask, nm, alb, cam, scfg),
        reps,
    )
    simple = simplify_surfels(depth, mask, nm, alb, cam, scfg)
    bench.metric("splat/simplify_512_30pct_fraction", simple.fraction)
    qcfg = SimplifyConfig(method="quadric")
    bench.measure(
        "splat/simplify_512_30pct_quadric",
        lambda: simplify_surfels(depth, mask, nm, alb, cam, qcfg),
        repeats=3,
        warmup=1,
    )
    quadric = simplify_surfels(depth, mask, nm, alb, cam, qcfg)
    bench.metric("splat/simplify_512_30pct_quadric_fraction", quadric.fraction)

    # -------------------------------------------------------------------- render
    lights = _lights(64)
    mat = Material(ambient=0.1, diffuse=1.0, specular=0.2, shininess=20.0)
    amb = np.array([0.2, 0.2, 0.25], np.float32)
    dark = LightSet(np.zeros((0, 3)), np.zeros((0, 3)))  # rasterisation (and ambient) only
    bench.metric("splat/render_surfels", float(len(surfels)), "surfels")
    for mode in ("disc", "ewa"):
        rc = RenderConfig(mode=mode)
        _measure(
            bench,
            f"splat/render_{mode}_512_64",
            lambda c=rc: render_surfels(surfels, cam, lights, mat, amb, c),
            reps,
        )
        _measure(
            bench,
            f"splat/render_{mode}_512_0",
            lambda c=rc: render_surfels(surfels, cam, dark, mat, amb, c),
            reps,
        )
        _measure(
            bench,
            f"splat/render_{mode}_512_64_simplified",
            lambda c=rc: render_surfels(simple.surfels, cam, lights, mat, amb, c),
            reps,
        )

    # the fast mode's chain on the noisy depth: default low-pass, cross, quadtree 30%, disc, 64 lights
    def fast_frame():
        smooth = lowpass_depth(noisy, mask, lp)
        nrm = estimate_normals(smooth, mask, cam)
        s = simplify_surfels(smooth, mask, nrm, alb, cam, scfg).surfels
        return render_surfels(s, cam, lights, mat, amb, RenderConfig(mode="disc"))

    _measure(bench, "splat/fast_frame_512_64", fast_frame, reps)

    # -------------------------------------------------------------------- accuracy
    exact = make_surfels(depth, mask, NormalMap(gt_n, mask, "exact"), alb, cam)
    gt = _gt(cam, mask, gt_n, alb, lights, mat, amb)
    cam20 = _camera(20.0)
    d20, m20, n20, a20 = _sphere(cam20)
    gt20 = _gt(cam20, m20, n20, a20, lights, mat, amb)
    cos_src = _cos_to(cam20, d20, m20, n20, cam)
    seen = m20 & (cos_src > 0)  # the part of the sphere the depth camera saw
    well = m20 & (cos_src >= 0.2)  # ... not at grazing angles
    bench.metric("splat/view20_seen_pct", 100.0 * seen.sum() / m20.sum(), "%")
    panels = {}
    cases = (
        ("exact_normals", exact),
        ("est_normals", surfels),
        ("simplified", simple.surfels),
        ("quadric", quadric.surfels),
    )
    for mode in ("disc", "ewa"):
        rc = RenderConfig(mode=mode)
        for label, s in cases:
            r = render_surfels(s, cam, lights, mat, amb, rc)
            key = f"{mode}_{label}"
            bench.metric(f"splat/relit_psnr_db_{key}_same_view", _psnr(r.image, gt, mask), "dB")
            bench.metric(f"splat/holes_pct_{key}_same_view", _pct(mask & ~r.mask, mask), "%")
            bench.metric(f"splat/extra_pct_{key}_same_view", _pct(r.mask & ~mask, mask), "%")
            r = render_surfels(s, cam20, lights, mat, amb, rc)
            bench.metric(f"splat/relit_psnr_db_{key}_20deg_seen", _psnr(r.image, gt20, seen), "dB")
            bench.metric(
                f"splat/relit_psnr_db_{key}_20deg_well_seen", _psnr(r.image, gt20, well), "dB"
            )
            bench.metric(f"splat/holes_pct_{key}_20deg_seen", _pct(seen & ~r.mask, seen), "%")
            bench.metric(f"splat/holes_pct_{key}_20deg_well_seen", _pct(well & ~r.mask, well), "%")
            if label in ("exact_normals", "est_normals"):
                panels.setdefault(mode, []).append(_panel_row(r, gt20, seen))
    for mode, rows in panels.items():
        bench.echo(f"splat/images: {_save_png(f'splat_20deg_{mode}.png', np.concatenate(rows))}")

    # -------------------------------------------------------------------- baseline
    _baseline_pyvista(bench, surfels, cam, mask, lights, mat, amb, quick)
    bench.metric("splat/loadavg_1min_end", os.getloadavg()[0])


HUMANOID_FRAMES = (0, 16, 32)


def _humanoid_normals(bench, quick: bool) -> None:
    """The normals table on the synthetic humanoid: frames ``HUMANOID_FRAMES`` of the demo
    recipe, their exact depth and normals in the virtual view, clean and with the same
    noise as the sphere's after the default low-pass. The errors of the frames' pixels
    together (``splat/humanoid_normals_err_{mean,p90}_deg_<method>_<case>``), and per
    frame for the fast mode's method (``..._cross_noisy_frame<f>``)."""
    from hullsplat.datasets_synth.evaluate import angular_error_deg
    from hullsplat.datasets_synth.generate import virtual_ground_truth
    from hullsplat.datasets_synth.recipe import load_recipe
    from hullsplat.splat.lowpass import LowpassConfig, lowpass_depth
    from hullsplat.splat.normals import NormalConfig, estimate_normals

    recipe = load_recipe("demo")
    rng = np.random.default_rng(2)
    frames = []
    for f in HUMANOID_FRAMES:
        cam, gt = virtual_ground_truth(recipe, f)
        mask = gt.mask & np.isfinite(gt.depth)
        depth = np.where(mask, gt.depth, np.nan).astype(np.float32)
        foot = float(np.nanmedian(depth)) / cam.fx
        noisy = (depth + rng.normal(0, NOISE_FOOTPRINTS * foot, depth.shape)).astype(np.float32)
        smooth = lowpass_depth(noisy, mask, LowpassConfig())
        frames.append((f, cam, mask, depth, smooth, np.asarray(gt.normal, np.float32)))
    bench.metric("splat/humanoid_pixels", float(sum(fr[2].sum() for fr in frames)), "valid pixels")
    for method in ("height", "angle", "cross", "fals") + (() if quick else ("pca",)):
        cfg = NormalConfig(method=method)
        for case in ("clean", "noisy"):
            errs = []
            for f, cam, mask, depth, smooth, normals in frames:
                d = depth if case == "clean" else smooth
                errs.append(
                    angular_error_deg(estimate_normals(d, mask, cam, cfg).normals, normals, mask)
                )
                if method == "cross" and case == "noisy":
                    bench.metric(
                        f"splat/humanoid_normals_err_mean_deg_cross_noisy_frame{f}",
                        errs[-1].mean(),
                        "deg",
                    )
            err = np.concatenate(errs)
            key = f"splat/humanoid_normals_err_{{}}_deg_{method}_{case}"
            bench.metric(key.format("mean"), err.mean(), "deg")
            bench.metric(key.format("p90"), np.percentile(err, 90), "deg")


def _normals_table(bench) -> None:
    """Print the normals' time and errors, a method a row (from the recorded figures)."""
    r, m = bench.results, bench.metrics
    bench.echo(
        "normals, mean / p90 angular error (deg); noisy: after the default low-pass\n"
        "  method   ms 512 | sphere clean  noisy | humanoid clean       noisy"
    )
    for method in ("height", "angle", "cross", "fals", "pca"):
        key = f"splat/humanoid_normals_err_{{}}_deg_{method}_{{}}"
        if key.format("mean", "clean") not in m:
            continue  # (pca is left out of a quick run)
        hum = [
            f"{m[key.format('mean', c)]:5.2f} /{m[key.format('p90', c)]:5.2f}"
            for c in ("clean", "noisy")
        ]
        sph = [m[f"splat/normals_err_mean_deg_{method}_{c}"] for c in ("clean", "noisy")]
        ms = r[f"splat/normals_512_{method}"]["median_ms"]
        bench.echo(
            f"  {method:6s} {ms:8.2f} |       {sph[0]:5.2f}  {sph[1]:5.2f} |   {hum[0]}  {hum[1]}"
        )


def _panel_row(result, gt, seen):
    """(H, 4 W, 3) linear RGB: ground truth | render | 4 x |difference| | holes over ``seen``."""
    diff = np.where(seen[..., None], 4.0 * np.abs(result.image - gt), 0.0)
    holes = np.where(seen[..., None], 0.25, 0.0) * np.ones(3, np.float32)
    holes[seen & ~result.mask] = (1.0, 0.0, 0.0)
    return np.concatenate([gt, result.image, diff, holes], axis=1)


def _save_png(name: str, image) -> str:
    """Write ``out/bench/<name>`` (sRGB, exposed so that the 99th percentile is 0.9)."""
    from pathlib import Path

    from hullsplat.hull.dataset import atomic_write_bytes, encode_png, linear_to_srgb8

    scale = 0.9 / max(float(np.percentile(image, 99)), 1e-6)
    path = Path("out") / "bench" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, encode_png(linear_to_srgb8(image * scale)))
    return str(path)


def _baseline_pyvista(bench, surfels, cam, mask, lights, mat, amb, quick):
    """The same surfels as VTK points, coloured by the same shade per surfel (VTK cannot
    shade 64 of our lights per pixel), rendered off screen and read back."""
    try:
        import pyvista as pv
    except ImportError as e:  # optional baseline
        bench.echo(f"splat/baseline_pyvista skipped: {e}")
        return
    from hullsplat.lighting.shading import shade

    v = cam.center - surfels.positions
    v = (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)
    colors = np.clip(shade(surfels.normals, v, surfels.albedo, lights, mat, amb), 0, 1)
    fov = float(np.degrees(2 * np.arctan(0.5 * cam.height / cam.fy)))
    for style in ("points", "points_gaussian"):
        try:
            pl = pv.Plotter(off_screen=True, window_size=(cam.width, cam.height))
            pl.background_color = "black"
            cloud = pv.PolyData(surfels.positions.astype(np.float64))
            cloud["rgb"] = (colors * 255).astype(np.uint8)
            # screen-aligned points of a fixed 2 px: 1 px suffices in the source view only
            pl.add_mesh(cloud, scalars="rgb", rgb=True, style=style, point_size=2.0, lighting=False)
            pl.camera.position = tuple(cam.center)
            pl.camera.focal_point = tuple(cam.center + cam.R[2])
            pl.camera.up = tuple(-cam.R[1])
            pl.camera.view_angle = fov

            def frame(pl=pl, cloud=cloud):
                cloud.points = surfels.positions  # a moving object: new points every frame
                pl.render()
                return pl.screenshot(return_img=True)

            bench.measure(
                f"splat/baseline_pyvista_{style}", frame, repeats=3 if quick else 10, warmup=2
            )
            covered = frame().sum(axis=-1) > 0
            bench.metric(
                f"splat/baseline_pyvista_{style}_holes_pct", _pct(mask & ~covered, mask), "%"
            )
            pl.close()
        except Exception as e:  # a broken GL stack must not stop the other benchmarks
            bench.echo(f"splat/baseline_pyvista_{style} failed: {type(e).__name__}: {e}")
