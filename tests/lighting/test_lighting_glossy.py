"""The glossy residual: kernels against their twins, analytic cases, accuracy, bad input."""

import numpy as np
import pytest
from _lighting_helpers import smooth_env, sun_sky_env, two_source_env
from hullsplat.lighting import _kernels
from hullsplat.lighting._reference import (
    glossy_lookup_reference,
    glossy_prefilter_reference,
    octahedral_point_reference,
    shade_reference,
    shade_visible_reference,
)
from hullsplat.lighting.envmap import (
    EnvironmentMap,
    load_environment,
    texel_directions,
    texel_solid_angles,
)
from hullsplat.lighting.glossy import (
    default_size,
    glossy_residual,
    horizon_bend_table,
    horizon_fraction_table,
    octahedral_vertex_directions,
    prefilter_lobe,
)
from hullsplat.lighting.lights import GlossyResidual, LightSet, Material
from hullsplat.lighting.sampling import (
    GlossyScore,
    SamplerConfig,
    brute_force_lights,
    exact_irradiance,
    fibonacci_sphere,
    fit_sh_to,
    light_irradiance,
    relative_rms,
    sample_lights,
    sh_irradiance_coeffs,
)
from hullsplat.lighting.shading import shade
from hullsplat.lighting.temporal import TemporalSampler, flicker_ratio, relit_sphere

_NO_LIGHTS = (np.zeros((0, 3)), np.zeros((0, 3)))


def _unit(a):
    return (a / np.linalg.norm(a, axis=-1, keepdims=True)).astype(np.float32)


def _front_facing_pairs(rng, n):
    """Unit normals and view directions with n . v >= 0 (what a renderer shades)."""
    normals = _unit(rng.normal(size=(n, 3)))
    view = _unit(rng.normal(size=(n, 3)))
    flip = np.sum(normals * view, axis=1) < 0
    view[flip] *= -1
    return normals, view


def _psnr(img, ref):
    return 10 * np.log10(ref.max() ** 2 / np.mean((img - ref) ** 2))


# -- kernels against their twins ---------------------------------------------------------------


@pytest.mark.parametrize("shininess", [1.0, 2.5, 7.0, 32.0, 200.0])
def test_prefilter_kernels_match_reference(shininess):
    rng = np.random.default_rng(int(shininess * 10))
    env = smooth_env(16)
    dirs = _unit(rng.normal(size=(150, 3)))
    tex = np.ascontiguousarray(
        np.concatenate(
            [
                env.directions().reshape(-1, 3),
                env.data.reshape(-1, 3) * env.solid_angles().reshape(-1, 1),
            ],
            axis=1,
        ).T,
        np.float32,
    )
    want = glossy_prefilter_reference(dirs, tex[:3].T, tex[3:].T, shininess)
    for kernel in (_kernels.glossy_prefilter, _kernels.glossy_prefilter_serial):
        got = np.zeros((len(dirs), 3), np.float32)
        kernel(dirs, tex, shininess, got)
        # float32 sums of 512 terms and x^n with x rounded to 2^-24 (relative error n 2^-24,
        # as in the shading test): measured 1.4e-7 (n = 1) to 1.3e-5 (n = 200) of the largest.
        tol = (1e-5 + 4 * shininess * 2.0**-24) * np.abs(want).max()
        assert np.abs(got - want).max() <= tol


@pytest.mark.parametrize("visible", [False, True])
@pytest.mark.parametrize("shininess", [1.0, 2.5, 7.0, 32.0, 200.0])
def test_shading_with_glossy_matches_reference(shininess, visible):
    rng = np.random.default_rng(int(shininess) + 7 * visible)
    n, k = 600, 13
    normals = _unit(rng.normal(size=(n, 3)))
    view = _unit(rng.normal(size=(n, 3)))  # back-facing points too: c < 0 in the tables
    albedo = rng.random((n, 3)).astype(np.float32)
    glossy = glossy_residual(smooth_env(16), shininess, size=12)
    lights = LightSet(
        _unit(rng.normal(size=(k, 3))),
        rng.random((k, 3)),
        sh=rng.normal(size=(9, 3)),
        glossy=glossy,
    )
    mat = Material(ambient=0.2, diffuse=0.7, specular=0.5, shininess=shininess)
    amb = np.array([0.3, 0.2, 0.1], np.float32)
    args = (normals, view, albedo, lights.directions, lights.colors)
    if visible:
        vis = rng.random((n, k)) > 0.4
        got = shade(normals, view, albedo, lights, mat, amb, visibility=vis)
        want = shade_visible_reference(*args, vis, lights.sh, amb, mat, lights.glossy)
    else:
        got = shade(normals, view, albedo, lights, mat, amb)
        want = shade_reference(*args, lights.sh, amb, mat, lights.glossy)
    # As the plain kernel's test: x^n of a float32 x magnifies its rounding by n; the
    # bilinear lookups add float32 rounding only (measured 2e-6 of the largest at n = 32).
    tol = (1e-5 + 4 * shininess * 2.0**-24) * np.abs(want).max()
    assert np.abs(got - want).max() <= tol


def test_a_zero_glossy_term_changes_nothing():
    # LightSets without the new data shade as before: the glossy branch adds exactly zero.
    rng = np.random.default_rng(2)
    normals, view = _front_facing_pairs(rng, 500)
    albedo = rng.random((500, 3)).astype(np.float32)
    d, c = _unit(rng.normal(size=(9, 3))), rng.random((9, 3))
    mat = Material(ambient=0.1, diffuse=0.7, specular=0.3, shininess=32)
    zero = GlossyResidual(32.0, np.zeros((9, 9, 3)))
    plain = shade(normals, view, albedo, LightSet(d, c), mat)
    with_zero = shade(normals, view, albedo, LightSet(d, c, glossy=zero), mat)
    np.testing.assert_array_equal(plain, with_zero)


# -- the octahedral map ------------------------------------------------------------------------


def test_octahedral_vertices_are_unit_and_invert():
    size = 8
    verts = octahedral_vertex_directions(size)
    assert verts.shape == (size + 1, size + 1, 3)
    np.testing.assert_allclose(np.linalg.norm(verts, axis=-1), 1.0, rtol=1e-12)
    grid = np.linspace(-1, 1, size + 1)
    # Away from the square's outer edges every vertex maps back to its own grid point
    # (float64 rounding only).
    for j in range(1, size):
        for i in range(1, size):
            x, y = octahedral_point_reference(verts[j, i])
            assert abs(x - grid[i]) < 1e-12 and abs(y - grid[j]) < 1e-12
    # The outer edges fold onto themselves: mirrored edge vertices are one direction, which
    # is what makes the bilinear interpolant continuous over the sphere.
    np.testing.assert_allclose(verts[:, 0], verts[::-1, 0], atol=1e-12)
    np.testing.assert_allclose(verts[0, :], verts[0, ::-1], atol=1e-12)
    np.testing.assert_allclose(verts[:, -1], verts[::-1, -1], atol=1e-12)


def test_lookup_interpolates_a_smooth_function_everywhere():
    # G = f at the vertices; with H = 1 and no bend, a point shaded with v = n reads G at n.
    a = np.array([0.3, -0.5, 0.8])

    def f(d):
        return 2 + d @ a + 0.5 * d[..., 0] * d[..., 1]

    rng = np.random.default_rng(4)
    d = rng.normal(size=(3000, 3))
    poles_and_folds = [[0, 0, -1], [0, 0, 1], [1, 0, 0], [0, -1, 0], [1e-7, 1e-7, -1], [1, 1, 0]]
    d = _unit(np.concatenate([d, poles_and_folds]))
    errs = {}
    for size in (16, 48):
        verts = octahedral_vertex_directions(size)
        g = GlossyResidual(
            32.0, np.repeat(f(verts)[..., None], 3, axis=-1), np.ones(2), np.zeros(2)
        )
        lights = LightSet(*_NO_LIGHTS, glossy=g)
        out = shade(d, d, np.zeros_like(d), lights, Material(diffuse=0, specular=1, shininess=32))
        errs[size] = np.abs(out[:, 0] - f(d.astype(np.float64))).max()
        twin = [glossy_lookup_reference(g, x, x)[0] for x in d[-300:].astype(np.float64)]
        np.testing.assert_allclose(out[-300:, 0], twin, rtol=2e-6)  # float32 (measured 4e-7)
    # f ranges over about [0.6, 3.4]; measured 0.027 at S = 16 and 0.0073 at S = 48 (second
    # order in the spacing, first order across the fold lines of the octahedron).
    assert errs[48] < 0.02
    assert errs[48] < errs[16] / 2.5


# -- the horizon tables -----------------------------------------------------------------------


@pytest.mark.parametrize("shininess", [1.0, 4.0, 32.0, 200.0])
def test_horizon_tables_match_a_brute_force_lobe(shininess):
    dirs = texel_directions(256).reshape(-1, 3)
    omega = texel_solid_angles(256).reshape(-1)
    share, bend = horizon_fraction_table(shininess), horizon_bend_table(shininess)
    grid = np.linspace(-1, 1, len(share))
    assert share[0] == 0 and share[-1] == 1 and abs(share[len(share) // 2] - 0.5) < 1e-6
    # The normal is +Y, so that the horizon is the equator: a boundary between texel rows,
    # which no texel straddles (a plane through texels would make the sums O(texel) off).
    n = np.array([0.0, 1.0, 0.0])
    above = dirs @ n > 0
    for c in np.concatenate([grid[8:121:16], np.linspace(-0.9, 0.9, 7)]):
        r = np.array([np.sqrt(1 - c * c), c, 0.0])
        lobe = np.maximum(dirs @ r, 0) ** shininess * omega
        # Texel sums over a 256 x 512 map against the quadrature, at and between table
        # entries: measured within 1.8e-4 (n = 200 between entries: linear interpolation).
        assert abs(np.interp(c, grid, share) - lobe[above].sum() / lobe.sum()) < 5e-4
        mean = lobe[above] @ dirs[above]
        bent = r + np.interp(c, grid, bend) * n
        cos = mean @ bent / np.linalg.norm(mean) / np.linalg.norm(bent)
        # The clipped lobe's mean direction: measured within 0.05 deg of the texel sum at
        # n = 32 and 0.22 deg at n = 200 (a 4-degree lobe on 0.7-degree texels).
        assert np.degrees(np.arccos(min(cos, 1.0))) < 0.5


def test_uniform_environment_gives_the_analytic_glossy_value():
    # A uniform radiance L under the normalised lobe: G = L (n + 2) / (n + 1) everywhere,
    # and the shader gives k_s H(n . v) G (exact for uniform radiance, the bend is moot).
    radiance = np.array([0.5, 1.0, 2.0])
    env = EnvironmentMap(np.broadcast_to(radiance, (64, 128, 3)).astype(np.float32))
    g = glossy_residual(env, 32.0)
    assert g.size == default_size(32.0) == 48
    want = radiance * 34 / 33
    # The texel sum of a 14-degree lobe on a 64 x 128 map: measured 0.32% off the integral.
    np.testing.assert_allclose(g.radiance, np.broadcast_to(want, g.radiance.shape), rtol=5e-3)
    rng = np.random.default_rng(5)
    normals, view = _front_facing_pairs(rng, 300)
    out = shade(
        normals, view, np.ones_like(normals), LightSet(*_NO_LIGHTS, glossy=g), Material(0, 0, 0.4)
    )
    c = np.sum(normals * view, axis=1)
    h = np.interp(c, np.linspace(-1, 1, len(g.horizon)), g.horizon)
    np.testing.assert_allclose(out, 0.4 * h[:, None] * want, rtol=6e-3)  # as above


def test_glossy_alone_approximates_every_texel_as_a_light():
    # The specular term of a smooth map without any point light, against the brute force
    # (each texel a light, clipped at the horizon point by point).
    env = smooth_env(32)
    mat = Material(ambient=0, diffuse=0, specular=1, shininess=32)
    rng = np.random.default_rng(6)
    normals, view = _front_facing_pairs(rng, 800)
    ones = np.ones_like(normals)
    got = shade(normals, view, ones, LightSet(*_NO_LIGHTS, glossy=glossy_residual(env, 32.0)), mat)
    want = shade(normals, view, ones, brute_force_lights(env), mat)
    # Measured 1.0% relative RMS (the horizon model, exact only for uniform radiance near
    # grazing, is most of it; the map's interpolation 0.1%).
    assert relative_rms(got, want) < 0.02


# -- sampling -----------------------------------------------------------------------------------


def test_hybrid_with_glossy_carries_the_residual_specular():
    env = two_source_env(64)
    mat = Material(diffuse=0.7, specular=0.3, shininess=32)
    ref = relit_sphere(brute_force_lights(env, 64), mat, size=48)
    psnr = {}
    for label, method, cfg in (
        ("median_cut", "median_cut", SamplerConfig()),
        ("hybrid", "hybrid", SamplerConfig()),
        ("glossy", "hybrid", SamplerConfig(glossy_shininess=32.0)),
    ):
        ls = sample_lights(env, 64, method, cfg)
        assert len(ls) <= 64
        assert (ls.glossy is not None) == (label == "glossy")
        psnr[label] = _psnr(relit_sphere(ls, mat, size=48), ref)
    # Measured 65.7 dB with the glossy residual, 42.7 median cut, 38.6 plain hybrid.
    assert psnr["glossy"] >= 50
    assert psnr["glossy"] > psnr["median_cut"] + 10
    # Other methods ignore the setting.
    assert sample_lights(env, 16, "median_cut", SamplerConfig(glossy_shininess=32.0)).glossy is None


@pytest.mark.slow
def test_relit_sphere_psnr_on_real_probes(real_data):
    # The line: relit sphere, diffuse 0.7 + Phong 0.3 (n = 32), 64 lights, against
    # every texel of a 64 x 128 copy of the map: >= 40 dB for the best sampler on each probe.
    root = real_data / "probes"
    probes = [
        load_environment(root / "latlong" / f"{n}_256x128.hdr") for n in ("ennis", "pisa", "uffizi")
    ]
    probes.append(load_environment(root / "grace_probe_angular_1000.hdr", height=128))
    mat = Material(ambient=0.0, diffuse=0.7, specular=0.3, shininess=32)
    cfg = SamplerConfig(glossy_shininess=32.0)
    for env in probes:
        ref = relit_sphere(brute_force_lights(env, 64), mat, size=128)
        ls = sample_lights(env, 64, "hybrid", cfg)
        assert len(ls) <= 64
        # Measured 44.9 (ennis), 47.6 (pisa), 51.7 (uffizi), 50.5 dB (grace); median cut
        # without a residual: 41.2, 30.4, 42.7, 37.0 dB.
        assert _psnr(relit_sphere(ls, mat, size=128), ref) >= 40


def test_glossy_score_is_zero_for_lights_that_are_the_excess():
    env = sun_sky_env(16)
    score = GlossyScore(env, 32.0, fibonacci_sphere(200))
    excess = EnvironmentMap(np.where(env.data > 5, env.data, 0))
    exact = brute_force_lights(excess)  # every texel of the excess as a light
    assert score.error(exact, score.excess_sum(excess)) < 1e-5  # float32 sums
    # No lights at all: the error is the excess's share of the map's specular.
    none = LightSet(*_NO_LIGHTS)
    err = score.error(none, score.excess_sum(excess))
    share = np.sqrt(np.mean(score.excess_sum(excess).astype(np.float64) ** 2))
    share /= np.sqrt(np.mean(score.full.astype(np.float64) ** 2))
    assert abs(err - share) < 1e-6


def test_fit_sh_to_is_the_least_squares_sh():
    env = smooth_env(16)
    normals = texel_directions(12).reshape(-1, 3)
    target = exact_irradiance(env, normals)
    projected = LightSet(*_NO_LIGHTS, sh=sh_irradiance_coeffs(env))
    fitted = fit_sh_to(projected, normals, target)
    e_fit = relative_rms(light_irradiance(fitted, normals), target)
    e_proj = relative_rms(light_irradiance(projected, normals), target)
    # Least squares on these normals cannot do worse than the projection there (the SH
    # are clamped at 0 in both, never active on this positive map).
    assert e_fit <= e_proj + 1e-7
    assert e_fit < 0.01  # a map with nothing finer than ~20 deg: SH9 fits it (measured 0.3%)


# -- temporal stability -------------------------------------------------------------------------


def test_temporal_hybrid_with_glossy_is_steady():
    env0 = two_source_env(32)
    envs = [env0.rotated_y(np.radians(0.7 * t)) for t in range(10)]
    mat = Material(diffuse=0.7, specular=0.3, shininess=32)
    cfg = SamplerConfig(glossy_shininess=32.0)
    exact = [relit_sphere(brute_force_lights(e), mat, size=32) for e in envs]
    ts = TemporalSampler(8, "hybrid", cfg)
    lights = [ts(e) for e in envs]
    assert all(ls.glossy is not None and ls.glossy.shininess == 32 for ls in lights)
    steady = [relit_sphere(ls, mat, size=32) for ls in lights]
    # Measured 1.01 here (1.01-1.07 on Grace turning, at 16 and 64 lights, where per-frame
    # plain hybrids flicker 4.9-7.0 times as much as the truth with this material).
    assert flicker_ratio(steady, exact) < 2.0
    # Measured 59-61 dB per frame.
    assert min(_psnr(a, b) for a, b in zip(steady, exact, strict=True)) > 45


def test_cross_fade_adds_the_glossy_terms():
    env0 = sun_sky_env(16)
    cfg = SamplerConfig(glossy_shininess=32.0)
    ts = TemporalSampler(8, "hybrid", cfg)
    ts(env0)
    ts.temporal = type(ts.temporal)(refresh_frames=1, fade_frames=4)
    faded = ts(env0.rotated_y(0.3))
    assert faded.glossy is not None
    # Old and new partitions over the same map: their glossy residuals are the same map's,
    # weighted by w and 1 - w, so the sum is that map's residual.
    fresh = TemporalSampler(8, "hybrid", cfg)
    fresh._quantile = ts._quantile
    alone = fresh._lights(env0.rotated_y(0.3), ts._regions)
    np.testing.assert_allclose(faded.glossy.radiance, alone.glossy.radiance, rtol=1e-5, atol=1e-7)


def test_glossy_terms_scale_and_add():
    g = GlossyResidual(8.0, np.full((5, 5, 3), 2.0))
    np.testing.assert_array_equal(g.scaled(0.25).radiance, 0.5)
    np.testing.assert_array_equal(g.plus(g.scaled(0.5)).radiance, 3.0)
    np.testing.assert_array_equal(g.scaled(3).horizon, g.horizon)
    with pytest.raises(ValueError, match="other: expected a glossy term of shininess 8.0"):
        g.plus(GlossyResidual(16.0, np.zeros((5, 5, 3))))


# -- bad input ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs,error,match",
    [
        (dict(shininess=0.0), ValueError, "shininess: expected a finite exponent > 0"),
        (dict(shininess=np.inf), ValueError, "shininess: expected a finite exponent > 0"),
        (dict(shininess=True), TypeError, "shininess: expected a number"),
        (dict(radiance=np.zeros((4, 5, 3))), ValueError, r"radiance: expected shape \(S \+ 1"),
        (dict(radiance=np.zeros((1, 1, 3))), ValueError, "radiance: expected shape"),
        (dict(radiance=np.full((3, 3, 3), np.nan)), ValueError, "radiance: expected finite"),
        (dict(horizon=np.zeros((2, 2))), ValueError, r"horizon: expected shape \(M,\)"),
        (dict(bend=np.zeros(7)), ValueError, r"bend: expected shape \(129,\) to match horizon"),
        (dict(bend=[0.0, np.nan]), ValueError, "bend: expected finite values"),
    ],
)
def test_bad_glossy_residuals_are_named(kwargs, error, match):
    args = dict(shininess=32.0, radiance=np.zeros((3, 3, 3)))
    args.update(kwargs)
    with pytest.raises(error, match=match):
        GlossyResidual(**args)


def test_bad_glossy_use_is_named():
    n = np.array([[0.0, 0.0, 1.0]], np.float32)
    g = GlossyResidual(32.0, np.ones((3, 3, 3)))
    with pytest.raises(TypeError, match="glossy: expected a GlossyResidual or None, got ndarray"):
        LightSet(*_NO_LIGHTS, glossy=np.ones((3, 3, 3)))
    with pytest.raises(ValueError, match="lights.glossy: prefiltered for shininess 32.0"):
        shade(n, n, n, LightSet(*_NO_LIGHTS, glossy=g), Material(specular=1, shininess=16))
    with pytest.raises(ValueError, match="SamplerConfig.glossy_shininess: expected None or"):
        SamplerConfig(glossy_shininess=-1.0)
    with pytest.raises(ValueError, match="SamplerConfig.glossy_size: expected >= 0"):
        SamplerConfig(glossy_size=-1)
    with pytest.raises(TypeError, match="env: expected an EnvironmentMap, got ndarray"):
        glossy_residual(np.ones((4, 8, 3)), 32.0)
    with pytest.raises(ValueError, match="shininess: expected a finite exponent > 0, got 0"):
        glossy_residual(smooth_env(4), 0)
    with pytest.raises(ValueError, match="size: expected a positive integer"):
        octahedral_vertex_directions(0)
    with pytest.raises(ValueError, match=r"texel_colors: expected shape \(2, 3\)"):
        prefilter_lobe(np.eye(3), np.eye(3)[:2], np.ones((3, 3)), 8.0)
    with pytest.raises(ValueError, match="entries: expected an integer >= 2"):
        horizon_fraction_table(8.0, entries=1)
