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
"""

from __future__ import annotations

import numpy as np

KS = (4, 16, 64, 256)


def _probes() -> dict:
    import os
    from pathlib import Path

    from lighting.envmap import load_environment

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
    from lighting.envmap import EnvironmentMap, texel_directions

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
    from lighting.lights import LightSet, Material
    from lighting.shading import shade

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
    from lighting.glossy import glossy_residual
    from lighting.sampling import sh_irradiance_coeffs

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
    from lighting.mirrorball import BallGeometry, render_mirror_ball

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
    from lighting.mirrorball import BallCircle, BallTracker, find_ball
    from lighting.sampling import BallLightSampler, SamplerConfig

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

        from lighting.shadows import ShadowScene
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
    from lighting.lights import Material
    from lighting.sampling import (
        METHODS,
        SamplerConfig,
        brute_force_lights,
        exact_irradiance,
        fibonacci_sphere,
        light_irradiance,
        relative_rms,
        sample_lights,
    )
    from lighting.temporal import relit_sphere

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
    from lighting.lights import Material
    from lighting.sampling import brute_force_lights, sample_lights
    from lighting.temporal import TemporalSampler, flicker_ratio, relit_sphere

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


def run(bench, quick: bool) -> None:
    _bench_shade(bench, quick)
    probes = _probes()
    env = probes.get("uffizi") or _synthetic_env()
    _bench_ball(bench, quick, env)
    _bench_shadows(bench, quick)
    if not probes:
        bench.echo("lighting accuracy on real probes: skipped (../shared/data/real not found)")
    else:
        _accuracy(bench, quick, probes)
    _flicker(bench, quick, probes.get("grace") or _synthetic_env())
