"""The hard family of environments and the samplers that must hold on it: the family's
stated properties, the fast hybrid's kernels against their twins, every sampler's
irradiance on a few members, the fast hybrid from a ball frame, and bad arguments.

The sweep over 60 members and the real probes is ``hullsplat bench lighting`` (the
``..._worst_family`` metrics); these tests take a few members each.
"""

import math

import numpy as np
import pytest
from _lighting_helpers import ProbeCamera, smooth_env, to_srgb8
from hullsplat.datasets_synth.environment import (
    HARD_KINDS,
    HARD_MAX_DYNAMIC_RANGE,
    disc_coverage,
    hard_environment,
    hard_family,
    render_probe,
)
from hullsplat.datasets_synth.recipe import ProbeSpec
from hullsplat.lighting import _kernels
from hullsplat.lighting._reference import (
    accumulate_moments_reference,
    moment_cut_regions_reference,
    split_region_sums_reference,
)
from hullsplat.lighting.envmap import EnvironmentMap, texel_directions, texel_solid_angles
from hullsplat.lighting.lights import Material
from hullsplat.lighting.mirrorball import BallGeometry, render_mirror_ball, srgb8_to_linear_lut
from hullsplat.lighting.sampling import (
    METHODS,
    PIXEL_METHODS,
    STATELESS_METHODS,
    BallLightSampler,
    SamplerConfig,
    brute_force_lights,
    exact_irradiance,
    fibonacci_sphere,
    hybrid_fast,
    light_irradiance,
    relative_rms,
    sample_lights,
)
from hullsplat.lighting.temporal import relit_sphere

LUMA = np.array([0.2126, 0.7152, 0.0722])


def _angle_deg(a, b) -> float:
    return math.degrees(math.acos(np.clip(np.dot(a, b), -1.0, 1.0)))


# ------------------------------------------------------------------------ the family
def test_the_family_is_deterministic_by_seed_and_mixes_its_kinds():
    a, b = hard_environment(7), hard_environment(7)
    np.testing.assert_array_equal(a.env.data, b.env.data)
    np.testing.assert_array_equal(a.source_directions, b.source_directions)
    assert not np.array_equal(a.env.data, hard_environment(10).env.data)  # same kind
    fam = hard_family(60, height=32)  # small maps: only the seeds and kinds are looked at
    assert [h.seed for h in fam] == list(range(60))
    assert [h.kind for h in fam] == [HARD_KINDS[s % 3] for s in range(60)]
    assert len({h.env.data.tobytes() for h in fam}) == 60  # at least 50 distinct members
    assert hard_environment(4, kind="night").kind == "night"


@pytest.mark.parametrize("seed", [0, 3, 6])
def test_a_sun_member_has_a_half_degree_sun_with_most_of_the_power(seed):
    h = hard_environment(seed)
    assert h.kind == "sun" and h.source_diameters_deg.tolist() == [0.5]
    sun = h.source_directions[0]
    assert 2 <= math.degrees(math.asin(sun[1])) <= 88
    # "most of the energy": measured 55-80 % over 20 sun members (the dynamic-range
    # limit caps the share at 83 % for a 0.5 deg sun in 1.4 deg texels)
    assert 0.5 < h.source_share() < 0.85
    dr = h.dynamic_range()
    assert 1e3 < dr <= HARD_MAX_DYNAMIC_RANGE * (1 + 1e-4)
    # the sun's power sits within its disc (area-integrated into a few texels): the map's
    # power within 1.5 deg of it is the sun's plus a little sky
    d = h.env.directions()
    near = d @ sun > math.cos(math.radians(1.5))
    lum_power = (h.env.data.astype(np.float64) @ LUMA) * h.env.solid_angles()
    sun_power = float(h.source_power[0] @ LUMA)
    assert sun_power <= lum_power[near].sum() < 1.02 * sun_power
    # its energy centroid is the sun's direction, to the texel centres' grain (measured
    # 0.36-0.51 deg on these members; a texel is 1.4 deg)
    centroid = (lum_power[near][:, None] * d[near]).sum(axis=0)
    assert _angle_deg(centroid / np.linalg.norm(centroid), sun) < 0.7


@pytest.mark.parametrize("seed", [1, 2, 4, 5])
def test_interior_and_night_members_have_a_few_small_bright_sources(seed):
    h = hard_environment(seed)
    n = len(h.source_diameters_deg)
    if h.kind == "interior":
        assert 2 <= n <= 5 and np.all((h.source_diameters_deg >= 1) & (h.source_diameters_deg <= 6))
    else:
        assert 3 <= n <= 9 and np.all(h.source_diameters_deg <= 2)
    assert 0.5 < h.source_share() < 0.96
    assert h.dynamic_range() <= HARD_MAX_DYNAMIC_RANGE * (1 + 1e-4)
    # the sources' power adds up: map = sources + the rest (>= 0 everywhere)
    assert float(h.source_power.sum(axis=0) @ LUMA) < float(h.env.total_power() @ LUMA)


def test_disc_coverage_keeps_a_small_discs_solid_angle_and_centre():
    c = np.array([0.3, 0.8, -0.52])
    c /= np.linalg.norm(c)
    for height, diam in ((128, 0.5), (32, 0.5), (64, 4.0)):
        cov = disc_coverage(height, c, diam)
        solid = 2 * math.pi * (1 - math.cos(math.radians(diam) / 2))
        omega = texel_solid_angles(height)
        assert (cov * omega).sum() == pytest.approx(solid, rel=1e-9)
        m = ((cov * omega)[..., None] * texel_directions(height)).reshape(-1, 3).sum(axis=0)
        # the coverage's centroid (at texel centres): within half a texel of the disc's
        assert _angle_deg(m / np.linalg.norm(m), c) < 0.5 * 180 / height


def test_bad_family_arguments_are_named():
    with pytest.raises(ValueError, match="seed: expected an integer >= 0"):
        hard_environment(-1)
    with pytest.raises(ValueError, match="seed: expected an integer >= 0"):
        hard_environment(1.5)
    with pytest.raises(ValueError, match="height: expected an integer >= 16"):
        hard_environment(0, height=8)
    with pytest.raises(ValueError, match="kind: expected one of sun, interior, night"):
        hard_environment(0, kind="desert")
    with pytest.raises(ValueError, match="n: expected an integer >= 1"):
        hard_family(0)
    with pytest.raises(ValueError, match=r"diameter_deg: expected a value in \(0, 180\)"):
        disc_coverage(32, (0, 1, 0), 0.0)
    with pytest.raises(ValueError, match="supersample: expected an integer >= 1"):
        render_probe(smooth_env(16), ProbeSpec(width=40, height=30), supersample=0)


# ------------------------------------------------------------- kernels vs references
def _sparse_map(rng, h=8):
    """A positive map with a few bright texels: energy, moments along slightly jittered
    texel directions (as sub-texel centroids are)."""
    e = rng.uniform(0.1, 1.0, (h, 2 * h))
    idx = rng.choice(e.size, 4, replace=False)
    e.reshape(-1)[idx] *= rng.uniform(50, 500, 4)
    d = texel_directions(h) + rng.normal(0, 0.02, (h, 2 * h, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return e, e[..., None] * d


@pytest.mark.parametrize("k", [1, 2, 7, 40])
def test_moment_cut_kernel_matches_reference(k):
    rng = np.random.default_rng(k)
    e, m = _sparse_map(rng)
    got = _kernels.moment_cut_regions(e, np.ascontiguousarray(m), k)
    np.testing.assert_array_equal(got, moment_cut_regions_reference(e, m, k))
    assert 1 <= len(got) <= k
    # the regions partition the grid
    cover = np.zeros(e.shape, int)
    for r0, r1, c0, c1 in got:
        cover[r0:r1, c0:c1] += 1
    assert np.all(cover == 1)


def test_moment_cut_gives_each_point_source_its_own_region_and_stops():
    # three single-texel sources of very different power, nothing else: three regions,
    # however many are allowed (each holds one direction: no spread left to cut)
    h = 16
    e = np.zeros((h, 2 * h))
    for (i, j), p in zip(((2, 3), (9, 20), (13, 5)), (1.0, 30.0, 1000.0), strict=True):
        e[i, j] = p
    m = e[..., None] * texel_directions(h)
    for k in (3, 64):
        regions = _kernels.moment_cut_regions(e, m, k)
        assert len(regions) == 3
        for r0, r1, c0, c1 in regions:
            assert np.count_nonzero(e[r0:r1, c0:c1]) == 1
    np.testing.assert_array_equal(regions, moment_cut_regions_reference(e, m, 64))


@pytest.mark.parametrize("dtype", ["f32", "u8"])
def test_moment_accumulation_kernels_match_reference(dtype):
    rng = np.random.default_rng(3)
    hh, ww, n_cells = 24, 32, 10
    pix = np.sort(rng.choice(hh * ww, 300, replace=False)).astype(np.int64)
    cell = rng.integers(0, n_cells, len(pix)).astype(np.int32)
    weight = rng.uniform(1e-4, 1e-3, len(pix)).astype(np.float32)
    dirs = rng.normal(size=(len(pix), 3))
    dirs = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(np.float32)
    if dtype == "f32":
        frame = rng.uniform(0, 50, (hh, ww, 3)).astype(np.float32)
        got, n_bad = _kernels.accumulate_moments_f32(frame, pix, cell, weight, dirs, n_cells)
        lin = frame.reshape(-1, 3)[pix]
        assert n_bad == 0
    else:
        frame = rng.integers(0, 256, (hh, ww, 3)).astype(np.uint8)
        lut = srgb8_to_linear_lut()
        got, n_clip = _kernels.accumulate_moments_u8(
            frame, pix, cell, weight, dirs, n_cells, lut, 250
        )
        lin = lut[frame.reshape(-1, 3)[pix]]
        assert n_clip == np.count_nonzero((frame.reshape(-1, 3)[pix] >= 250).any(axis=1))
    want = accumulate_moments_reference(lin, cell, weight, dirs, n_cells)
    # float32 products summed in float64 against float64 throughout: ~1e-7 relative
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-12)
    if dtype == "f32":
        frame[np.unravel_index(pix[5], (hh, ww))] = (np.nan, 0, 0)
        _, n_bad = _kernels.accumulate_moments_f32(frame, pix, cell, weight, dirs, n_cells)
        assert n_bad == 1


def test_split_kernel_matches_reference():
    rng = np.random.default_rng(11)
    h = 8
    e, m = _sparse_map(rng, h)
    omega = texel_solid_angles(h)
    rgb = rng.uniform(0.5, 1.5, (h, 2 * h, 3))
    power = e[..., None] * rgb / (rgb @ LUMA)[..., None]  # luminance = e
    tau = 2.0 * e.sum() / (4 * np.pi)
    got = _kernels.split_region_sums(power, np.ascontiguousarray(m), omega, tau, 6)
    want = split_region_sums_reference(power, m, omega, tau, 6)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-15)
    colors, _, residual = got
    # nothing is lost: lights + residual = the map's power; the residual is clipped at tau
    np.testing.assert_allclose(colors.sum(axis=0) + residual.sum(axis=(0, 1)), power.sum((0, 1)))
    assert np.all(residual @ LUMA <= tau * omega * (1 + 1e-12))


# ------------------------------------------------------------- every sampler on members
# Measured at 16 lights over 800 normals on seeds 0 (sun), 1 (interior), 2 (night): LL
# 23-29 %, CA 17-59 %, median cut 1.3-2.1 % (first_moment=True 1.9-3.0 %), SH 6.5-8.0 %,
# hybrid 0.04-0.07 %, hybrid_fast 0.04-0.19 %. The bounds keep the goal (1 % for
# the best sampler) and the order between samplers, with room for small changes.
BOUNDS = {
    "ll": 0.40,
    "ca": 0.75,
    "median_cut": 0.03,
    "sh": 0.10,
    "hybrid": 0.005,
    "hybrid_fast": 0.005,
}


@pytest.fixture(scope="module")
def members():
    normals = fibonacci_sphere(800)
    out = []
    for seed in (0, 1, 2):
        env = hard_environment(seed).env
        out.append((env, exact_irradiance(env, normals)))
    return normals, out


def test_every_sampler_irradiance_on_three_members(members):
    normals, maps = members
    assert set(BOUNDS) == set(METHODS)
    for env, exact in maps:
        for method, bound in BOUNDS.items():
            err = relative_rms(light_irradiance(sample_lights(env, 16, method), normals), exact)
            assert err < bound, (method, err)


def test_median_cut_default_is_the_plain_sum(members):
    # Debevec's plain sums beat first-moment colours on these members (and on 58 of the
    # bench's 64 maps): the default is False
    normals, maps = members
    assert SamplerConfig().first_moment is False
    for env, exact in maps:
        plain = sample_lights(env, 16, "median_cut")
        moment = sample_lights(env, 16, "median_cut", SamplerConfig(first_moment=True))
        e_plain = relative_rms(light_irradiance(plain, normals), exact)
        assert e_plain < relative_rms(light_irradiance(moment, normals), exact)


def test_hybrid_fast_relights_a_glossy_sphere_like_every_texel():
    env = hard_environment(1).env  # an interior: lamps of 1-6 deg and a room
    mat = Material(ambient=0.0, diffuse=0.7, specular=0.3, shininess=32)
    ref = relit_sphere(brute_force_lights(env), mat, size=48)
    ls = sample_lights(env, 64, "hybrid_fast", SamplerConfig(glossy_shininess=32.0))
    assert len(ls) <= 64 and ls.sh is not None and ls.glossy.shininess == 32.0
    psnr = 10 * np.log10(ref.max() ** 2 / np.mean((relit_sphere(ls, mat, size=48) - ref) ** 2))
    # the goal is 38 dB at 64 lights (measured 65 dB here, 47-78 dB on the bench's
    # 64 maps); without the glossy term the room's specular part is lost (about 22 dB)
    assert psnr >= 38


def test_hybrid_fast_puts_a_compact_source_at_its_centroid_with_its_power():
    sun = np.array([-0.4, 0.5, 0.77])
    sun /= np.linalg.norm(sun)
    h = 128
    data = np.full((h, 2 * h, 3), 0.2)
    data += disc_coverage(h, sun, 1.0)[..., None] * 5e4
    env = EnvironmentMap(data.astype(np.float32))
    ls = hybrid_fast(env, 16)
    # one light (one direction: no spread left to cut), at the disc's energy centroid
    # in the map (its texels' centres weighted by their coverage); the excess carries the
    # disc's power less the threshold's share of its texels
    assert len(ls) == 1
    w = (disc_coverage(h, sun, 1.0) * texel_solid_angles(h))[..., None] * texel_directions(h)
    centroid = w.reshape(-1, 3).sum(axis=0)
    assert _angle_deg(ls.directions[0], centroid / np.linalg.norm(centroid)) < 0.01
    disc_power = 5e4 * 2 * math.pi * (1 - math.cos(math.radians(0.5)))
    assert ls.colors[0, 1] == pytest.approx(disc_power, rel=0.01)
    # lights + SH's constant term = the map's power
    res = ls.sh[0].astype(np.float64) / (np.pi * 0.282095)
    np.testing.assert_allclose(ls.colors.sum(axis=0) + res, env.total_power(), rtol=1e-4)


@pytest.mark.parametrize("height", [16, 48, 256])
def test_hybrid_fast_takes_any_map_height(height):
    env = smooth_env(height)
    n = fibonacci_sphere(400)
    ls = sample_lights(env, 16, "hybrid_fast")
    # measured 0.1-0.4 %: the smooth map is SH's, the lights carry its blob
    assert relative_rms(light_irradiance(ls, n), exact_irradiance(env, n)) < 0.01


# ----------------------------------------------------------- the fast hybrid on a ball
def _ball(env, width=200, f=500.0):
    cam = ProbeCamera((0.0, 0.0, -3.0), width, width, f)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)
    img, _ = render_mirror_ball(env, cam, geom.center, geom.radius)
    return geom, img


def test_hybrid_fast_from_ball_pixels_agrees_with_the_map():
    assert "hybrid_fast" in PIXEL_METHODS and "hybrid_fast" in STATELESS_METHODS
    n = fibonacci_sphere(500)
    for env, bound in ((smooth_env(32), 0.02), (hard_environment(1).env, 0.05)):
        geom, img = _ball(env)
        sampler = BallLightSampler(geom, 16, "hybrid_fast")
        exact = exact_irradiance(env, n)
        got = light_irradiance(sampler(img), n)
        # measured 0.9 % (smooth) and 2.6 % (interior) on this 80-px ball: its pixels
        # point-sample the map, the camera's reflection and the cone behind are filled
        # from around them; the map itself gives 0.1-0.2 %
        assert relative_rms(got, exact) < bound
        assert sampler.n_pixels > 0.9 * math.pi * geom.image_circle().radius ** 2
    # 8-bit, half exposure: the same light within the quantisation (measured 1.6 %)
    geom, img = _ball(smooth_env(32))
    sampler = BallLightSampler(geom, 16, "hybrid_fast")
    got8 = 2 * light_irradiance(sampler(to_srgb8(img / 2)), n)
    assert relative_rms(got8, light_irradiance(sampler(img), n)) < 0.03


def test_a_source_behind_a_blind_spots_edge_keeps_its_power():
    # a source seen in the part of a cell outside the camera's reflection: counted once,
    # not spread over the masked part of its cell (which the old mean-times-area did)
    to_cam = np.array([0.0, 0.0, -1.0])
    src = np.array([0.0, math.sin(math.radians(9.0)), -math.cos(math.radians(9.0))])
    h = 128
    data = np.full((h, 2 * h, 3), 0.5)
    data += disc_coverage(h, src, 2.0)[..., None] * 2e3
    env = EnvironmentMap(data.astype(np.float32))
    geom, img = _ball(env, 320, 800.0)
    sampler = BallLightSampler(geom, 16, "hybrid_fast")
    assert sampler.unwrap_cfg.occluder_deg < 9.0 - 1.0  # the source is outside the mask
    ls = sampler(img)
    near = ls.directions.astype(np.float64) @ src > math.cos(math.radians(2.0))
    got = float(ls.colors[near].sum(axis=0) @ LUMA)
    # what the frame's usable pixels hold of the source, counted once (measured 1.4 %
    # apart: the few dim texels of the cells around it go to the SH)
    ((pix, _, weight, d),) = sampler._views  # the one view's pixels, their solid angles
    on = d.astype(np.float64) @ src > math.cos(math.radians(3.0))
    seen = float((img.reshape(-1, 3)[pix[on]] @ LUMA) @ weight[on])
    assert got == pytest.approx(seen, rel=0.03)
    # and so close to the source's power: its pixels point-sample a 2-deg disc at about
    # 1 deg a pixel (measured 14 % low)
    power = 2e3 * 2 * math.pi * (1 - math.cos(math.radians(1.0)))
    assert got == pytest.approx(power, rel=0.2)
    assert _angle_deg(src, to_cam) == pytest.approx(9.0)


# ------------------------------------------------------------------- bad arguments
def test_bad_fast_settings_and_inputs_are_named():
    with pytest.raises(ValueError, match="SamplerConfig.fast_height: expected an even integer"):
        SamplerConfig(fast_height=31)
    with pytest.raises(ValueError, match="SamplerConfig.fast_glossy_height: expected a divisor"):
        SamplerConfig(fast_glossy_height=12)
    with pytest.raises(ValueError, match="SamplerConfig.fast_glossy_size: expected an integer"):
        SamplerConfig(fast_glossy_size=0)
    with pytest.raises(ValueError, match="SamplerConfig.fast_threshold: expected a number > 0"):
        SamplerConfig(fast_threshold=-1.0)
    env = smooth_env(32)
    with pytest.raises(ValueError, match="k: expected at most 2048 lights"):
        sample_lights(env, 2049, "hybrid_fast")
    with pytest.raises(ValueError, match="k: expected a positive number of lights"):
        sample_lights(env, 0, "hybrid_fast")
    with pytest.raises(TypeError, match="source: expected an EnvironmentMap"):
        hybrid_fast(np.ones((32, 64, 3)), 4)
    geom, img = _ball(EnvironmentMap(np.full((16, 32, 3), 50.0, np.float32)), 120, 300.0)
    sampler = BallLightSampler(geom, 8, "hybrid_fast")
    with pytest.raises(ValueError, match="probe/000004.png: the mirror ball is saturated"):
        sampler(to_srgb8(img), name="probe/000004.png")
    with pytest.raises(ValueError, match="f: expected a 120x120 RGB frame"):
        sampler(img[:100], name="f")
    with pytest.raises(TypeError, match="f: expected uint8 .* or float"):
        sampler(img.astype(np.int32), name="f")
    bad = img.copy()
    bad[60, 90] = np.nan  # on the ball, away from the camera's reflection at its centre
    with pytest.raises(ValueError, match="f"):
        sampler(bad, name="f")
