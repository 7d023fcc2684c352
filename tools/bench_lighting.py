"""Benchmarks of the lighting stage (``hullsplat bench lighting``).

Timings (medians after warm-up, numba compiled, 2 cores):

- ``lighting/shade_512_64``: eq. 3 for 512x512 points x 64 lights (Phong exponent 32),
  written into a preallocated buffer. ``lighting/shade_512_64_glossy``: the same lights
  with an SH term and a glossy residual (one octahedral lookup per point more).
- ``lighting/glossy_prefilter``: the glossy residual of a 64x128 map for exponent 32
  (averaged down to 36x72, 49x49 octahedral vertices).
- ``lighting/ball_to_64_lights``: a 640x480 8-bit mirror-ball frame -> 64 lights with the
  ball already tracked (the paper's LL; ``..._ca`` for CA): one weighted pass over the ball's
  pixels with the cells precomputed. ``lighting/ball_to_64_lights_{median_cut,hybrid}``:
  the same through an unwrapped 64x128 map; ``..._hybrid_glossy`` with a glossy residual
  for exponent 32.
  ``lighting/ball_to_64_lights_hybrid_fast``: the fast hybrid straight from the ball's
  pixels (:func:`lighting.sampling.hybrid_fast`, its kernels on one core; ``..._glossy``
  with its glossy term for exponent 32, ``..._hdr`` from the float frame).
- ``lighting/ball_track``: tracking the ball in the next frame (it moves by a pixel).
- ``lighting/shadows_512_64``: occlusion rays for 512x512 ground-plane points x 64 lights
  under an 80k-triangle sphere, both cores, Open3D's Embree; metric
  ``lighting/shadow_mrays_per_s`` (and ``..._1core``; ``..._embreex``: the embreex backend
  with its helper process).

Accuracy metrics (real probes from ../shared/data/real/probes; skipped when absent):

- ``lighting/irradiance_rel_rms/<probe>/<method>/<K>``: relative RMS of the irradiance of
  each sampler against the exact irradiance of the full map over 2000 normals, K = 4, 16,
  64, 256; ``lighting/irradiance_rel_rms_16_worst``: the worst probe of the best method at
  16 lights (``..._method`` names it in the printout).
- ``lighting/relit_psnr_64/<probe>/<method>``: a 128x128 sphere (diffuse 0.7 + normalised
  Phong 0.3, exponent 32) lit by 64 sampled lights against every texel of a 64x128 copy of
  the map as a light (brute force), PSNR in dB over the sphere's pixels, peak = the
  reference's maximum. ``<method>`` is every sampler with its defaults, plus
  ``hybrid_glossy``: the hybrid with a glossy residual for the material's exponent
  (``SamplerConfig(glossy_shininess=32)``). ``lighting/relit_psnr_64_worst``: the worst
  probe of the best method (``..._method`` in the printout);
  ``lighting/light_power_share_64/<probe>/<method>``: the share of the map's power (luminance)
  carried by the point lights of the hybrids (the rest is in their SH / glossy terms).
- ``lighting/flicker/<method>/<per_frame|temporal>``: the flicker ratio over 30 frames of
  Grace turning 0.5 deg per frame, 16 lights, diffuse sphere (1 = changes as much as the
  exact result).

Hard environments (:data:`FAMILY_SIZE` seeds of
:func:`datasets_synth.environment.hard_environment`: sun, interior and night maps with most
of their light in small sources, plus the shared probes that are present), every sampler,
the worst map reported (and printed with the median and which map it was):

- ``lighting/irradiance_rel_rms_16_worst_family/<label>``: as ``irradiance_rel_rms`` at 16
  lights, against each map's exact irradiance at its full resolution; ``<label>``: every
  method with its defaults, and ``median_cut_fm`` (``first_moment=True``).
  ``lighting/irradiance_rel_rms_16_worst_family``: that of the best sampler.
- ``lighting/relit_psnr_64_worst_family/<label>``: as ``relit_psnr_64``, but against every
  texel of the map at its full resolution as a light; also ``hybrid_glossy``,
  ``hybrid_fast_glossy`` (glossy terms for exponent 32) and ``fast_preset`` (the fast
  mode's sampler and config, its glossy term if any made for exponent 32).
  ``lighting/relit_psnr_64_fast_worst``: that of ``fast_preset``.
- ``lighting/relit_psnr_64_via_ball_worst/<label>``: the same sphere lit by 64 lights
  sampled by :class:`lighting.sampling.BallLightSampler` from the HDR 640x480 frame of the
  synthetic capture's probe (``ProbeSpec()``: 16 deg lens, 1 m from a 0.1 m ball, each
  pixel integrating its area over 2x2 points, :func:`datasets_synth.environment.render_probe`;
  the true ball geometry, its blind spots
  as ``UnwrapConfig`` resolves them), against the reference from the true map;
  ``lighting/relit_psnr_64_via_ball_worst``: the fast preset's sampler;
  ``..._worst_seen``: over the maps none of whose small sources lies in the masked blind
  spots (light the ball does not show cannot be sampled).
- ``lighting/relit_psnr_64_via_two_balls_worst/<label>``: the same from two frames of the
  ball taken at once, the second camera :data:`SECOND_VIEW_DEG` round (``ProbeSpec`` with
  that azimuth), merged by :class:`lighting.sampling.BallLightSampler` (each view weighted
  by its share of a direction, :func:`lighting.mirrorball.view_shares`): what neither
  view's blind spots hide. ``lighting/relit_psnr_64_via_two_balls_worst``: the fast
  preset's sampler.
- ``lighting/flicker/hybrid_fast/per_frame``: as above (it keeps no state).

Real mirror-ball photographs (PSBox, ../shared/data/real/chromeball/psbox; skipped when
absent): 24 8-bit photographs of a dark chrome sphere under 12 known point lights.

- ``lighting/psbox_direction_err_{mean,max}_deg``: the angle between the brightest light's
  direction found from the ball (the reflected direction at the highlight's core,
  :func:`lighting.mirrorball.highlight_direction`, in the photo-metric-stereo camera frame)
  and ``light_directions.txt``, the ball found by :func:`lighting.mirrorball.find_ball` in
  each photograph on its own (no circle given); ``..._given_circle``: the same on the
  sphere's ``circle_data.txt``; ``..._tracked``: the ball followed from photograph to
  photograph of a capture by :class:`lighting.mirrorball.BallTracker`, as ``hullsplat run
  --probe FOLDER`` reads a folder of ball photographs. ``lighting/psbox_found``: photographs
  whose ball was found. The camera: :func:`psbox_camera`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

KS = (4, 16, 64, 256)
#: Members of :func:`datasets_synth.environment.hard_family` the bench holds the samplers on
#: (``--quick``: fewer).
FAMILY_SIZE = 60
FAMILY_QUICK = 12


def _probes() -> dict:
    import os
    from pathlib import Path

    from hullsplat.lighting.envmap import load_environment

    env = os.environ.get("HULLSPLAT_REAL_DATA")
    base = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared/data/real"
    root = base / "probes"
    if not root.is_dir():
        return {}
    out = {}
    for name in ("ennis", "pisa", "uffizi"):
        path = root / "latlong" / f"{name}_256x128.hdr"
        if path.is_file():
            out[name] = load_environment(path)
    grace = root / "grace_probe_angular_1000.hdr"
    if grace.is_file():
        out["grace"] = load_environment(grace, height=128)
    return out


def _synthetic_env(height: int = 64):
    """A sky gradient with a sun and a window: used when no real probe is present."""
    from hullsplat.lighting.envmap import EnvironmentMap, texel_directions

    d = texel_directions(height)
    sky = 0.3 + 0.7 * np.clip(d[..., 1], 0, 1)[..., None] * np.array([0.6, 0.8, 1.0])
    ground = 0.15 * np.clip(-d[..., 1], 0, 1)[..., None] * np.array([0.5, 0.4, 0.3])
    sun = np.exp(400 * (d @ np.array([0.5, 0.7, -0.51]) - 1))[..., None] * 200
    return EnvironmentMap((sky + ground + sun).astype(np.float32))


def _to_srgb8(img: np.ndarray) -> np.ndarray:
    x = np.clip(img, 0, 1)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(s * 255 + 0.5, 0, 255).astype(np.uint8)


def _bench_shade(bench, quick: bool) -> None:
    from hullsplat.lighting.lights import LightSet, Material
    from hullsplat.lighting.shading import shade

    rng = np.random.default_rng(0)
    n = 512 * 512
    k = 64

    def unit(a):
        return (a / np.linalg.norm(a, axis=1, keepdims=True)).astype(np.float32)

    normals = unit(rng.normal(size=(n, 3)))
    view = unit(rng.normal(size=(n, 3)))
    albedo = rng.random((n, 3), dtype=np.float32)
    lights = LightSet(unit(rng.normal(size=(k, 3))), rng.random((k, 3)))
    mat = Material(ambient=0.1, diffuse=0.7, specular=0.3, shininess=32)
    out = np.empty((n, 3), np.float32)
    bench.measure(
        "lighting/shade_512_64",
        lambda: shade(normals, view, albedo, lights, mat, out=out),
        repeats=50,
        warmup=3,
    )
    from hullsplat.lighting.glossy import glossy_residual
    from hullsplat.lighting.sampling import sh_irradiance_coeffs

    env = _synthetic_env(64)
    bench.measure(
        "lighting/glossy_prefilter",
        lambda: glossy_residual(env, 32.0),
        repeats=5 if quick else 20,
        warmup=1,
    )
    glossy = LightSet(
        lights.directions,
        lights.colors,
        sh=sh_irradiance_coeffs(env),
        glossy=glossy_residual(env, 32.0),
    )
    bench.measure(
        "lighting/shade_512_64_glossy",
        lambda: shade(normals, view, albedo, glossy, mat, out=out),
        repeats=50,
        warmup=3,
    )


def _ball_scene(env):
    from hullsplat.lighting.mirrorball import BallGeometry, render_mirror_ball

    class _Cam:  # a camera-like object (lighting does not import hull)
        def __init__(self, eye, width, height, f):
            self.K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
            self.R = np.eye(3)  # looking along +Z, y down
            self.t = -np.asarray(eye, np.float64)
            self.width, self.height = width, height

    cam = _Cam([0.0, 0.0, -3.0], 640, 480, 1000.0)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.5)
    bg = np.full((480, 640, 3), 0.05, np.float32)
    img, _ = render_mirror_ball(env, cam, geom.center, geom.radius, background=bg)
    return cam, geom, img


def _bench_ball(bench, quick: bool, env) -> None:
    from hullsplat.lighting.mirrorball import BallCircle, BallTracker, find_ball
    from hullsplat.lighting.sampling import BallLightSampler, SamplerConfig

    cam, geom, img = _ball_scene(env.downsampled(min(env.height, 128)))
    # 8-bit frame, exposed so that the brightest 1% of the ball clips.
    scale = 1.0 / max(np.percentile(img[img.max(axis=2) > 0.06], 99), 1e-6)
    frame = _to_srgb8(img * scale)
    for method in ("ll", "ca"):
        sampler = BallLightSampler(geom, 64, method)
        bench.measure(
            "lighting/ball_to_64_lights" + ("" if method == "ll" else "_ca"),
            lambda s=sampler: s(frame),
            repeats=100,
            warmup=5,
        )
    bench.metric("lighting/ball_pixels_sampled", BallLightSampler(geom, 64, "ll").n_pixels, "px")
    # the fast hybrid: serial kernels, one core whatever the thread count
    for cfg, suffix in ((SamplerConfig(), ""), (SamplerConfig(glossy_shininess=32.0), "_glossy")):
        sampler = BallLightSampler(geom, 64, "hybrid_fast", cfg)
        for f, kind in ((frame, ""), (img, "_hdr")):
            bench.measure(
                f"lighting/ball_to_64_lights_hybrid_fast{suffix}{kind}",
                lambda s=sampler, f=f: s(f),
                repeats=100,
                warmup=5,
            )
    for method, cfg, suffix in (
        ("median_cut", None, ""),
        ("hybrid", None, ""),
        ("hybrid", SamplerConfig(glossy_shininess=32.0), "_glossy"),
    ):
        sampler = BallLightSampler(geom, 64, method, cfg)
        bench.measure(
            f"lighting/ball_to_64_lights_{method}{suffix}",
            lambda s=sampler: s(frame),
            repeats=5 if method == "hybrid" else 20,
            warmup=1,
        )
    found = find_ball(frame)
    true = geom.image_circle()
    bench.metric(
        "lighting/ball_find_error_px",
        max(abs(found.cx - true.cx), abs(found.cy - true.cy), abs(found.radius - true.radius)),
        "px",
    )
    shifted = np.roll(frame, 1, axis=1)
    tracker = BallTracker(initial=BallCircle(found.cx, found.cy, found.radius))
    frames = [frame, shifted]
    state = {"i": 0}

    def track():
        state["i"] ^= 1
        return tracker.update(frames[state["i"]])

    bench.measure("lighting/ball_track", track, repeats=100, warmup=5)


def _bench_shadows(bench, quick: bool) -> None:
    try:
        import trimesh
        from hullsplat.lighting.shadows import ShadowScene
    except ImportError as e:
        bench.echo(f"lighting/shadows: skipped ({e})")
        return
    mesh = trimesh.creation.icosphere(subdivisions=6, radius=0.5)
    rng = np.random.default_rng(1)
    side = 128 if quick else 512
    n = side * side
    pts = np.stack([rng.uniform(-2, 2, n), np.full(n, -0.5), rng.uniform(-2, 2, n)], axis=1)
    nrm = np.tile([0.0, 1.0, 0.0], (n, 1))
    ld = rng.normal(size=(64, 3))
    ld[:, 1] = np.abs(ld[:, 1]) + 0.05  # all above the ground: every pair is traced
    ld /= np.linalg.norm(ld, axis=1, keepdims=True)
    name = f"lighting/shadows_{side}_64"
    for backend, workers, suffix in (
        ("open3d", 2, ""),
        ("open3d", 1, "_1core"),
        ("embreex", 2, "_embreex"),
    ):
        try:
            scene = ShadowScene.from_mesh(mesh.vertices, mesh.faces, backend)
        except ImportError as e:
            bench.echo(f"{name}{suffix}: skipped ({e})")
            continue
        entry = bench.measure(
            f"{name}{suffix}",
            lambda s=scene, w=workers: s.light_visibility(pts, nrm, ld, workers=w),
            repeats=3,
            warmup=1,
        )
        bench.metric(
            f"lighting/shadow_mrays_per_s{suffix}", n * 64 / entry["median_ms"] / 1e3, "Mrays/s"
        )


def _accuracy(bench, quick: bool, probes: dict) -> None:
    from hullsplat.lighting.lights import Material
    from hullsplat.lighting.sampling import (
        METHODS,
        SamplerConfig,
        brute_force_lights,
        exact_irradiance,
        fibonacci_sphere,
        light_irradiance,
        relative_rms,
        sample_lights,
    )
    from hullsplat.lighting.temporal import relit_sphere

    normals = fibonacci_sphere(2000)
    ks = (16,) if quick else KS
    table = {}
    for name, env in probes.items():
        exact = exact_irradiance(env, normals)
        for method in METHODS:
            for k in ks:
                if method == "sh" and k != ks[0]:
                    table[name, method, k] = table[name, method, ks[0]]
                else:
                    ls = sample_lights(env, k, method)
                    table[name, method, k] = relative_rms(light_irradiance(ls, normals), exact)
                bench.metric(
                    f"lighting/irradiance_rel_rms/{name}/{method}/{k}", table[name, method, k]
                )
    bench.echo("irradiance relative RMS (%), rows: probe / method, columns: K = " + str(ks))
    for name in probes:
        for method in METHODS:
            row = " ".join(f"{100 * table[name, method, k]:7.2f}" for k in ks)
            bench.echo(f"  {name:8s} {method:11s} {row}")
    worst = {m: max(table[p, m, 16] for p in probes) for m in METHODS}
    best = min(worst, key=worst.get)
    bench.metric("lighting/irradiance_rel_rms_16_worst", worst[best])
    bench.echo(f"  best method at 16 lights: {best} (worst probe {100 * worst[best]:.2f}%)")
    mat = Material(ambient=0.0, diffuse=0.7, specular=0.3, shininess=32)
    variants = {m: (m, SamplerConfig()) for m in METHODS}
    variants["hybrid_glossy"] = ("hybrid", SamplerConfig(glossy_shininess=mat.shininess))
    luma = np.array([0.2126, 0.7152, 0.0722])
    psnrs = {}
    for name, env in probes.items():
        ref = relit_sphere(brute_force_lights(env, 64), mat, size=128)
        peak = float(ref.max())
        power = float(env.total_power() @ luma)
        for label, (method, cfg) in variants.items():
            ls = sample_lights(env, 64, method, cfg)
            img = relit_sphere(ls, mat, size=128)
            psnr = 10 * np.log10(peak**2 / np.mean((img - ref) ** 2))
            psnrs[name, label] = psnr
            bench.metric(f"lighting/relit_psnr_64/{name}/{label}", psnr, "dB")
            if method == "hybrid":
                share = float(ls.colors.astype(np.float64).sum(axis=0) @ luma) / power
                bench.metric(f"lighting/light_power_share_64/{name}/{label}", share)
    bench.echo("relit sphere PSNR (dB) at 64 lights, rows: method, columns: " + " ".join(probes))
    for label in variants:
        row = " ".join(f"{psnrs[p, label]:7.2f}" for p in probes)
        bench.echo(f"  {label:14s} {row}")
    worst = {m: min(psnrs[p, m] for p in probes) for m in variants}
    best = max(worst, key=worst.get)
    bench.metric("lighting/relit_psnr_64_worst", worst[best], "dB")
    bench.echo(f"  best method at 64 lights: {best} (worst probe {worst[best]:.2f} dB)")


def _flicker(bench, quick: bool, env) -> None:
    from hullsplat.lighting.lights import Material
    from hullsplat.lighting.sampling import brute_force_lights, sample_lights
    from hullsplat.lighting.temporal import TemporalSampler, flicker_ratio, relit_sphere

    env = env.downsampled(min(env.height, 64))
    frames = 8 if quick else 30
    envs = [env.rotated_y(np.radians(0.5 * t)) for t in range(frames)]
    mat = Material(diffuse=0.7, specular=0.0)
    ref = [relit_sphere(brute_force_lights(e, 32), mat) for e in envs]
    for method in ("ll", "median_cut", "hybrid"):
        per = [relit_sphere(sample_lights(e, 16, method), mat) for e in envs]
        bench.metric(f"lighting/flicker/{method}/per_frame", flicker_ratio(per, ref))
        ts = TemporalSampler(16, method)
        tmp = [relit_sphere(ts(e), mat) for e in envs]
        bench.metric(f"lighting/flicker/{method}/temporal", flicker_ratio(tmp, ref))


def psbox_camera(width: int, height: int):
    """The PSBox photographs' camera: a nearly orthographic long-lens view.

    The photographs' focal length is not given (the view is "nearly orthographic"): a
    pinhole camera with a focal length of 100 times the image width in pixels (R = I, t = 0,
    principal point at the image centre) sees any ball within a quarter of a degree of
    orthographically. :func:`lighting.mirrorball.ball_from_circle` places the ball where its
    image radius is the circle's (a ball of radius rho metres at ``rho f / r`` metres), so
    no distance need be known. As a ``--probe-camera`` file: ``Camera.to_dict`` of it
    (``K = [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]``, ``f = 100 w``).
    """
    from hullsplat.hull.camera import Camera

    f = 100.0 * width
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(K, np.eye(3), np.zeros(3), int(width), int(height))


def psbox_captures(root) -> list[dict]:
    """The PSBox captures under ``root`` (``LightProbe-*``): per capture ``name``,
    ``images`` (12 paths), ``circle`` (the sphere's :class:`~lighting.mirrorball.BallCircle`
    in this project's pixel convention) and ``directions`` ((12, 3) unit vectors toward the
    lights, x right, y up, z toward the camera).

    ``circle_data.txt`` counts x from the left and y from the bottom of the image, from 1
    (the photo-metric-stereo frame's y up): the centre is ``(x - 1, height - y)`` here
    (which of the possible conventions it is was told by the lights: the others put every
    light 6-12 degrees off).
    """
    import cv2
    from hullsplat.lighting.mirrorball import BallCircle

    out = []
    for cap in sorted(p for p in root.glob("LightProbe-*") if p.is_dir()):
        images = sorted(cap.glob("Image_*.JPG")) or sorted(cap.glob("Image_*.*"))
        x, y, r = np.loadtxt(cap / "circle_data.txt").reshape(3)
        first = cv2.imread(str(images[0]), cv2.IMREAD_UNCHANGED)
        if first is None:
            raise ValueError(f"{images[0]}: not a readable image")
        height = first.shape[0]
        dirs = np.loadtxt(cap / "light_directions.txt").reshape(3, -1).T
        out.append(
            {
                "name": cap.name,
                "images": images,
                "circle": BallCircle(x - 1.0, height - y, r),
                "directions": dirs / np.linalg.norm(dirs, axis=1, keepdims=True),
            }
        )
    return out


def psbox_direction_errors(capture: dict, given: bool, tracked: bool = False) -> tuple[list, list]:
    """Degrees between the brightest light found on each photograph's ball and the true
    light (``given``: on ``circle_data.txt``'s circle, else on the circle found in each
    photograph, or with ``tracked`` followed over them in order as a probe folder is); and
    the circles used (None where no ball was found: no error for that photograph then)."""
    import cv2
    from hullsplat.lighting.mirrorball import (
        BallNotFoundError,
        BallTracker,
        ball_from_circle,
        find_ball,
        highlight_direction,
    )

    tracker = BallTracker()
    errors, circles = [], []
    for path, truth in zip(capture["images"], capture["directions"], strict=False):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        rgb = np.ascontiguousarray(bgr[..., ::-1])
        cam = psbox_camera(rgb.shape[1], rgb.shape[0])
        try:
            if given:
                circle = capture["circle"]
            elif tracked:
                circle = tracker.update(rgb, name=str(path))
            else:
                circle = find_ball(rgb, name=str(path))
        except BallNotFoundError:
            circles.append(None)
            continue
        d = highlight_direction(rgb, ball_from_circle(cam, circle), circle)
        d = np.array([d[0], -d[1], -d[2]])  # OpenCV's camera (y down, z ahead) to x, y up, z back
        errors.append(float(np.degrees(np.arccos(np.clip(d @ truth, -1.0, 1.0)))))
        circles.append(circle)
    return errors, circles


def _psbox(bench, quick: bool) -> None:
    import os
    from pathlib import Path

    env = os.environ.get("HULLSPLAT_REAL_DATA")
    base = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared/data/real"
    root = base / "chromeball" / "psbox"
    if not root.is_dir():
        bench.echo(f"lighting/psbox: skipped ({root} not found)")
        return
    caps = psbox_captures(root)
    total = sum(len(c["images"]) for c in caps)
    for given, tracked, suffix in (
        (False, False, ""),
        (False, True, "_tracked"),
        (True, False, "_given_circle"),
    ):
        every = []
        for cap in caps:
            errors, circles = psbox_direction_errors(cap, given, tracked)
            every += errors
            found = sum(c is not None for c in circles)
            bench.echo(
                f"  psbox {cap['name']}{suffix}: found {found}/{len(circles)}, direction error "
                f"mean {np.mean(errors):.2f} max {np.max(errors):.2f} deg; per image: "
                + " ".join(f"{e:.2f}" for e in errors)
            )
            if not given and not tracked:
                t = cap["circle"]
                off = [np.hypot(c.cx - t.cx, c.cy - t.cy) for c in circles if c is not None]
                bench.echo(
                    f"  psbox {cap['name']}: circle found vs circle_data: centre off by "
                    f"median {np.median(off):.1f} max {np.max(off):.1f} px"
                )
        if not given and not tracked:
            bench.metric("lighting/psbox_found", len(every), f"of {total} images")
        bench.metric(f"lighting/psbox_direction_err_mean_deg{suffix}", np.mean(every), "deg")
        bench.metric(f"lighting/psbox_direction_err_max_deg{suffix}", np.max(every), "deg")


def _fast_sampler(material_shininess: float):
    """The fast preset's sampler: (method, SamplerConfig), its glossy term (if it has one)
    made for ``material_shininess``."""
    from hullsplat.tools.modes import preset

    fast = preset("fast")
    cfg = fast.sampler_cfg
    if cfg.glossy_shininess is not None:
        cfg = replace(cfg, glossy_shininess=float(material_shininess))
    return fast.sampler, cfg


def _family_maps(quick: bool, probes: dict) -> dict:
    """name -> (EnvironmentMap, source directions or None): the hard family and the probes."""
    from hullsplat.datasets_synth.environment import hard_family

    out = {
        f"{h.kind}{h.seed:02d}": (h.env, h.source_directions)
        for h in hard_family(FAMILY_QUICK if quick else FAMILY_SIZE)
    }
    for name, env in probes.items():
        out[name] = (env, None)
    return out


def _worst_table(bench, title: str, values: dict, names, labels, *, higher_better: bool, fmt):
    """Print one row per sampler label: worst, median and the worst map's name."""
    bench.echo(title)
    worst = {}
    for label in labels:
        vals = {n: values[n, label] for n in names}
        w = (min if higher_better else max)(vals, key=vals.get)
        worst[label] = vals[w]
        bench.echo(
            f"  {label:20s} worst {fmt(vals[w])} ({w:10s})  median {fmt(np.median(list(vals.values())))}"
        )
    return worst


def _psnr_table(bench, title: str, values: dict, names, labels, metric: str | None = None):
    """:func:`_worst_table` of PSNRs (dB): each label's worst as ``metric/<label>`` and the
    fast preset's as ``metric`` (where ``metric`` is given); returns the worst per label."""
    worst = _worst_table(
        bench, title, values, names, labels, higher_better=True, fmt=lambda v: f"{v:6.2f}"
    )
    if metric is not None:
        for label, v in worst.items():
            bench.metric(f"{metric}/{label}", v, "dB")
        bench.metric(metric, worst["fast_preset"], "dB")
    return worst


#: ``..._via_two_balls_worst``: the second ball view's camera, this many degrees round the
#: ball from the first (about the vertical).
SECOND_VIEW_DEG = 90.0

#: A source the ball shows within this many pixels of its outline is counted as hidden by
#: ``..._via_ball_worst_seen`` (there one pixel spans 4 degrees or more of directions).
RIM_PX = 2.0


def _ball_hides(geom, unwrap, directions) -> bool:
    """Whether the ball hides any of ``directions`` (S, 3): in the masks of ``unwrap``, or
    reflected within :data:`RIM_PX` of the ball's image outline (or not at all)."""
    from hullsplat.lighting.mirrorball import reflection_points

    d = np.asarray(directions, np.float64).reshape(-1, 3)
    to_cam = geom.to_camera()
    if np.any(d @ -to_cam > np.cos(np.radians(unwrap.blind_deg))):
        return True
    if np.any(d @ to_cam > np.cos(np.radians(unwrap.occluder_deg))):
        return True
    pix, _, visible = reflection_points(geom, d)
    c = geom.image_circle()
    rim = c.radius - np.hypot(pix[:, 0] - c.cx, pix[:, 1] - c.cy)
    return bool(np.any(~visible | (rim < RIM_PX)))


def _family(bench, quick: bool, probes: dict) -> None:
    """Every sampler on the hard family and the shared probes, the worst of them reported
    (see the module doc: ``..._worst_family``, ``..._fast_worst``, ``..._via_ball_worst``)."""
    from hullsplat.datasets_synth.environment import ball_geometry, render_probe
    from hullsplat.datasets_synth.recipe import ProbeSpec
    from hullsplat.lighting.lights import Material
    from hullsplat.lighting.mirrorball import BallGeometry
    from hullsplat.lighting.sampling import (
        METHODS,
        BallLightSampler,
        SamplerConfig,
        brute_force_lights,
        exact_irradiance,
        fibonacci_sphere,
        light_irradiance,
        relative_rms,
        sample_lights,
    )
    from hullsplat.lighting.temporal import relit_sphere

    maps = _family_maps(quick, probes)
    names = list(maps)
    normals = fibonacci_sphere(2000)
    mat = Material(ambient=0.0, diffuse=0.7, specular=0.3, shininess=32)
    size = 64 if quick else 128
    glossy = SamplerConfig(glossy_shininess=mat.shininess)
    irr_variants = {m: (m, SamplerConfig()) for m in METHODS}
    irr_variants["median_cut_fm"] = ("median_cut", SamplerConfig(first_moment=True))
    relit_variants = dict(irr_variants)
    relit_variants["hybrid_glossy"] = ("hybrid", glossy)
    relit_variants["hybrid_fast_glossy"] = ("hybrid_fast", glossy)
    fast_method, fast_cfg = _fast_sampler(mat.shininess)
    relit_variants["fast_preset"] = (fast_method, fast_cfg)
    spec = ProbeSpec()  # the synthetic capture's probe: 640x480, 16 deg, 1 m from a 0.1 m ball
    cam = ball_geometry(spec).camera
    geom = BallGeometry(cam, np.asarray(spec.center, np.float64), spec.radius_m)
    via = {
        "fast_preset": BallLightSampler(geom, 64, fast_method, fast_cfg),
        "ll": BallLightSampler(geom, 64, "ll"),
        "ca": BallLightSampler(geom, 64, "ca"),
        "hybrid_fast_glossy": BallLightSampler(geom, 64, "hybrid_fast", glossy),
    }
    unwrap = via["fast_preset"].unwrap_cfg
    # the same ball filmed from the side too: 90 degrees round, each view fills the other's
    # blind spots (the cone behind the ball, the camera's own reflection)
    side = replace(spec, azimuth_deg=spec.azimuth_deg + SECOND_VIEW_DEG)
    geoms = [geom, BallGeometry(ball_geometry(side).camera, geom.center, geom.radius)]
    via_two = {
        "fast_preset": BallLightSampler(geoms, 64, fast_method, fast_cfg),
        "ll": BallLightSampler(geoms, 64, "ll"),
        "hybrid_fast_glossy": BallLightSampler(geoms, 64, "hybrid_fast", glossy),
    }
    irr, psnr, psnr_ball, psnr_two, hidden = {}, {}, {}, {}, set()
    for name, (env, sources) in maps.items():
        exact = exact_irradiance(env, normals)
        for label, (method, cfg) in irr_variants.items():
            ls = sample_lights(env, 16, method, cfg)
            irr[name, label] = relative_rms(light_irradiance(ls, normals), exact)
        ref = relit_sphere(brute_force_lights(env), mat, size=size)  # every texel a light
        peak2 = float(ref.max()) ** 2

        def db(ls, ref=ref, peak2=peak2):
            return 10 * np.log10(peak2 / np.mean((relit_sphere(ls, mat, size=size) - ref) ** 2))

        for label, (method, cfg) in relit_variants.items():
            psnr[name, label] = db(sample_lights(env, 64, method, cfg))
        frame, _ = render_probe(env, spec)
        for label, sampler in via.items():
            psnr_ball[name, label] = db(sampler(frame, name=name))
        frames = [frame, render_probe(env, side)[0]]
        for label, sampler in via_two.items():
            psnr_two[name, label] = db(sampler(frames, name=name))
        frame, _ = render_probe(env, spec, supersample=4)
        for label in ("fast_preset", "hybrid_fast_glossy"):
            psnr_ball[name, f"{label}_area"] = db(via[label](frame, name=name))
        if sources is not None and _ball_hides(geom, unwrap, sources):
            hidden.add(name)
    n_family = len(names) - len(probes)
    bench.echo(
        f"hard environments: {n_family} of datasets_synth.environment.hard_environment "
        f"(seeds 0-{n_family - 1}) and {len(probes)} shared probes ({', '.join(probes) or 'none'})"
    )
    worst = _worst_table(
        bench,
        "irradiance relative RMS at 16 lights (%), worst map of the family and probes",
        irr,
        names,
        irr_variants,
        higher_better=False,
        fmt=lambda v: f"{100 * v:6.2f}",
    )
    for label, v in worst.items():
        bench.metric(f"lighting/irradiance_rel_rms_16_worst_family/{label}", v)
    best = min(worst, key=worst.get)
    bench.metric("lighting/irradiance_rel_rms_16_worst_family", worst[best])
    bench.echo(f"  best at 16 lights: {best} (worst map {100 * worst[best]:.2f}%)")
    worst = _psnr_table(
        bench,
        f"relit sphere PSNR at 64 lights (dB; diffuse 0.7 + Phong 0.3, n = 32, {size}x{size}, "
        "against every texel as a light), worst map",
        psnr,
        names,
        relit_variants,
    )
    for label, v in worst.items():
        bench.metric(f"lighting/relit_psnr_64_worst_family/{label}", v, "dB")
    bench.metric("lighting/relit_psnr_64_fast_worst", worst["fast_preset"], "dB")
    bench.echo(f"  the fast preset's sampler: {fast_method} {fast_cfg}")
    seen = [n for n in names if n not in hidden]
    labels = [*via, "fast_preset_area", "hybrid_fast_glossy_area"]
    _psnr_table(
        bench,
        f"the same through a 640x480 HDR mirror-ball frame (ProbeSpec(): pixels integrating "
        f"their area, {spec.supersample}x{spec.supersample} points; masked: "
        f"{unwrap.blind_deg:.1f} deg behind the ball, {unwrap.occluder_deg:.1f} deg about the "
        "camera; _area: 4x4 points), worst map",
        psnr_ball,
        names,
        labels,
        "lighting/relit_psnr_64_via_ball_worst",
    )
    worst = _psnr_table(
        bench,
        f"  ... over the {len(seen)} maps none of whose small sources the ball hides (masked, "
        f"or in the outermost {RIM_PX:g} px of its image; {', '.join(sorted(hidden)) or 'none'})",
        psnr_ball,
        seen,
        labels,
    )
    bench.metric("lighting/relit_psnr_64_via_ball_worst_seen", worst["fast_preset"], "dB")
    _psnr_table(
        bench,
        f"the same through two frames of the ball, the second {SECOND_VIEW_DEG:g} deg round "
        "(each shows what the other's blind spots hide), worst map",
        psnr_two,
        names,
        via_two,
        "lighting/relit_psnr_64_via_two_balls_worst",
    )
    # hybrid_fast needs no temporal state: its lights follow the map frame to frame
    env = (probes.get("grace") or maps[names[0]][0]).downsampled(64)
    envs = [env.rotated_y(np.radians(0.5 * t)) for t in range(8 if quick else 30)]
    from hullsplat.lighting.temporal import flicker_ratio

    diffuse = Material(diffuse=0.7, specular=0.0)
    ref = [relit_sphere(brute_force_lights(e, 32), diffuse) for e in envs]
    per = [relit_sphere(sample_lights(e, 16, "hybrid_fast"), diffuse) for e in envs]
    bench.metric("lighting/flicker/hybrid_fast/per_frame", flicker_ratio(per, ref))


def run(bench, quick: bool) -> None:
    _bench_shade(bench, quick)
    probes = _probes()
    env = probes.get("uffizi") or _synthetic_env()
    _bench_ball(bench, quick, env)
    _psbox(bench, quick)
    _bench_shadows(bench, quick)
    if not probes:
        bench.echo("lighting accuracy on real probes: skipped (../shared/data/real not found)")
    else:
        _accuracy(bench, quick, probes)
    _family(bench, quick, probes)
    _flicker(bench, quick, probes.get("grace") or _synthetic_env())
