"""Light samplers: kernels against their twins, accuracy on synthetic and real probes."""

import numpy as np
import pytest
from _lighting_helpers import ProbeCamera, smooth_env, sun_sky_env, to_srgb8, two_source_env
from hullsplat.lighting import _kernels
from hullsplat.lighting._reference import (
    accumulate_cells_reference,
    median_cut_regions_reference,
    sh_basis_reference,
)
from hullsplat.lighting.envmap import EnvironmentMap, load_environment, texel_directions
from hullsplat.lighting.lights import LightSet, Material
from hullsplat.lighting.mirrorball import (
    BallGeometry,
    BallUnwrapper,
    UnwrapConfig,
    ball_from_circle,
    find_ball,
    render_mirror_ball,
    srgb8_to_linear_lut,
)
from hullsplat.lighting.sampling import (
    METHODS,
    BallLightSampler,
    SamplerConfig,
    brute_force_lights,
    exact_irradiance,
    fibonacci_sphere,
    irradiance_error,
    light_irradiance,
    ll_grid,
    median_cut,
    relative_rms,
    sample_lights,
    sh_basis,
    sh_irradiance_coeffs,
)
from hullsplat.lighting.temporal import relit_sphere


@pytest.mark.parametrize("by_extent", [False, True])
def test_median_cut_kernel_matches_reference(by_extent):
    rng = np.random.default_rng(int(by_extent))
    energy = rng.random((16, 32)) ** 6
    row_sin = np.sin((np.arange(16) + 0.5) * np.pi / 16)
    for k in (1, 5, 16, 37):
        got = _kernels.median_cut_regions(energy, k, row_sin, by_extent)
        want = median_cut_regions_reference(energy, k, row_sin, by_extent)
        np.testing.assert_array_equal(got, want)


def test_median_cut_regions_partition_the_map():
    env = sun_sky_env(16)
    from hullsplat.lighting.sampling import median_cut_regions

    regions = median_cut_regions(env, 23)
    cover = np.zeros((16, 32), int)
    for r0, r1, c0, c1 in regions:
        cover[r0:r1, c0:c1] += 1
    assert len(regions) == 23 and np.all(cover == 1)


def test_cell_accumulation_kernels_match_reference():
    rng = np.random.default_rng(2)
    frame = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    pix = np.sort(rng.choice(600, 400, replace=False)).astype(np.int64)  # image order
    cell = rng.integers(0, 7, 400).astype(np.int32)
    cell[cell == 3] = 4  # a cell without pixels sums to 0
    w = rng.random(400).astype(np.float32)
    # the same pixels grouped by cell (image order within a cell)
    order = np.argsort(cell, kind="stable")
    by_cell = (pix[order], np.searchsorted(cell[order], np.arange(8)).astype(np.int64), w[order])
    lut = np.ascontiguousarray(srgb8_to_linear_lut())
    lin = lut[frame.reshape(-1, 3)[pix]]
    want = accumulate_cells_reference(lin, cell, w, 7)
    n_clipped = int((frame.reshape(-1, 3)[pix] >= 250).any(axis=1).sum())
    grouped, n_clip = _kernels.accumulate_cells_u8(frame, *by_cell, lut, 250)
    # The kernels multiply weight and radiance in float32 (2^-24 relative), sum in float64.
    np.testing.assert_allclose(grouped, want, rtol=1e-6)
    assert n_clip == n_clipped and not grouped[3].any()
    in_order, n_clip = _kernels.accumulate_pixels_u8(frame, pix, cell, w, 7, lut, 250)
    np.testing.assert_array_equal(in_order, grouped)  # each cell summed in the same order
    assert n_clip == n_clipped
    f32 = rng.random((20, 30, 3)).astype(np.float32)
    want = accumulate_cells_reference(f32.reshape(-1, 3)[pix], cell, w, 7)
    grouped, n_bad = _kernels.accumulate_cells_f32(f32, *by_cell)
    np.testing.assert_allclose(grouped, want, rtol=1e-6)
    assert n_bad == 0
    in_order, n_bad = _kernels.accumulate_pixels_f32(f32, pix, cell, w, 7)
    np.testing.assert_array_equal(in_order, grouped)
    assert n_bad == 0
    f32.reshape(-1, 3)[pix[:3]] = [[np.nan, 0, 0], [0, -1, 0], [0, 0, np.inf]]
    assert _kernels.accumulate_cells_f32(f32, *by_cell)[1] == 3
    assert _kernels.accumulate_pixels_f32(f32, pix, cell, w, 7)[1] == 3


def test_sh_basis_matches_reference():
    n = fibonacci_sphere(50)
    np.testing.assert_allclose(sh_basis(n), sh_basis_reference(n), rtol=1e-12)


def test_sh_of_a_uniform_map_gives_pi_l():
    env = EnvironmentMap(np.full((32, 64, 3), [1.0, 2.0, 3.0], np.float32))
    ls = sample_lights(env, 1, "sh")
    e = light_irradiance(ls, fibonacci_sphere(100))
    # Texel-centre quadrature of Y_20 on a 32x64 map leaves 5e-4 of pi L (measured).
    np.testing.assert_allclose(e, np.broadcast_to(np.pi * np.array([1, 2, 3]), e.shape), rtol=1e-3)
    coeffs = sh_irradiance_coeffs(env)
    assert np.abs(coeffs[[1, 2, 3, 4, 5, 7]]).max() < 1e-5  # odd and mixed terms vanish


def test_brute_force_is_exact_irradiance():
    env = sun_sky_env(16)
    n = fibonacci_sphere(30)
    np.testing.assert_allclose(
        light_irradiance(brute_force_lights(env), n), exact_irradiance(env, n), rtol=1e-5
    )  # float32 light colours


def test_exact_irradiance_in_chunks_is_the_same_sum():
    env = sun_sky_env(16)
    n = fibonacci_sphere(30)
    whole = exact_irradiance(env, n)
    # 16 x 32 texels: 600 elements a chunk takes the normals one at a time, 16 x 32 x 7 in
    # chunks of seven (the last one short)
    for elements in (600, 7 * 16 * 32):
        np.testing.assert_allclose(
            exact_irradiance(env, n, chunk_elements=elements), whole, rtol=1e-12
        )
    lights = sample_lights(env, 16, "ll")
    n2000 = fibonacci_sphere(2000)
    assert irradiance_error(env, lights, exact=exact_irradiance(env, n2000)) == pytest.approx(
        irradiance_error(env, lights), rel=1e-12
    )
    with pytest.raises(ValueError, match=r"exact: expected shape \(2000, 3\)"):
        irradiance_error(env, lights, exact=whole)


def test_ll_grid_shapes():
    assert ll_grid(64) in ((4, 16), (8, 8))
    assert ll_grid(32) == (4, 8)
    assert ll_grid(7) == (1, 7)


@pytest.mark.parametrize("method", ["ll", "ca", "median_cut", "hybrid"])
def test_every_sampler_keeps_the_total_power_roughly(method):
    env = smooth_env(16)
    ls = sample_lights(env, 16, method)
    assert len(ls) <= 16
    if method in ("ll", "ca"):
        # Cells partition the sphere: the colours sum to the map's power exactly.
        np.testing.assert_allclose(ls.colors.sum(axis=0), env.total_power(), rtol=1e-5)


def test_irradiance_error_on_a_synthetic_map():
    env = sun_sky_env(64)
    errs = {m: irradiance_error(env, sample_lights(env, 16, m), 800) for m in METHODS}
    # Measured: ll 8.9%, ca 12.8%, median cut 8.5%, sh 3.0%, hybrid 0.12%. The bounds
    # leave room for small changes but fail if an ordering breaks.
    assert errs["hybrid"] < 0.01
    assert errs["sh"] < 0.05
    assert errs["median_cut"] < 0.12
    assert irradiance_error(env, sample_lights(env, 256, "median_cut"), 800) < 0.01


@pytest.mark.slow
def test_irradiance_error_on_real_probes(real_data):
    root = real_data / "probes"
    probes = [
        load_environment(root / "latlong" / f"{n}_256x128.hdr") for n in ("ennis", "pisa", "uffizi")
    ]
    probes.append(load_environment(root / "grace_probe_angular_1000.hdr", height=128))
    normals = fibonacci_sphere(1000)
    for env in probes:
        exact = exact_irradiance(env, normals)
        hyb = relative_rms(light_irradiance(sample_lights(env, 16, "hybrid"), normals), exact)
        mc = relative_rms(light_irradiance(sample_lights(env, 16, "median_cut"), normals), exact)
        ll = relative_rms(light_irradiance(sample_lights(env, 16, "ll"), normals), exact)
        # The goal: <= 1% on every probe with 16 lights (measured 0.45-0.74%).
        assert hyb < 0.01
        # Median cut 2.6-8.8%, LL 16-44% at 16 lights (the issue saw 3-6% and 5-23% on
        # other probes); the order is what must hold.
        assert hyb < mc < ll


def test_relit_sphere_psnr_of_the_best_sampler():
    env = two_source_env(64)
    mat = Material(diffuse=0.7, specular=0.3, shininess=32)
    ref = relit_sphere(brute_force_lights(env, 64), mat, size=48)
    psnr = {}
    for m in ("median_cut", "hybrid", "ll"):
        img = relit_sphere(sample_lights(env, 64, m), mat, size=48)
        psnr[m] = 10 * np.log10(ref.max() ** 2 / np.mean((img - ref) ** 2))
    # The goal is 40 dB for the best sampler at 64 lights; measured 42.7 dB for
    # median cut at 64x64 (diffuse + Phong 32), 38.7 dB hybrid, 22.6 dB LL.
    assert max(psnr.values()) >= 40
    assert psnr["median_cut"] > psnr["ll"] + 10


def test_small_bright_source_direction_from_a_synthetic_ball():
    d0 = np.array([0.45, 0.62, -0.64])
    d0 /= np.linalg.norm(d0)
    d = texel_directions(256)
    # A source of 1 deg angular radius on a black background: it lights ~6 ball pixels.
    data = (np.degrees(np.arccos(np.clip(d @ d0, -1, 1))) < 1.0)[..., None] * np.ones(3)
    env = EnvironmentMap((1000 * data).astype(np.float32))
    cam = ProbeCamera((0.0, 0.0, -3.0), 320, 320, 800.0)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)
    bg = np.full((320, 320, 3), 0.5, np.float32)
    img, _ = render_mirror_ball(env, cam, geom.center, geom.radius, background=bg)
    placed = ball_from_circle(cam, find_ball(img), 0.4)  # the detected ball, not the truth
    un = BallUnwrapper(placed, UnwrapConfig(height=128, supersample=2))(img)
    light = median_cut(un.env, 1)  # the energy centroid
    err = np.degrees(np.arccos(np.clip(light.directions[0] @ d0, -1, 1)))
    assert err < 0.5  # the bound; measured 0.06 deg


def test_ball_sampler_ll_ca_agree_with_the_map():
    env = smooth_env(32)
    cam = ProbeCamera((0.0, 0.0, -3.0), 200, 200, 500.0)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)
    img, _ = render_mirror_ball(env, cam, geom.center, geom.radius)
    cfg = UnwrapConfig(occluder_deg=0.0, blind_deg=10.0)
    n = fibonacci_sphere(500)
    for method in ("ll", "ca"):
        ball = BallLightSampler(geom, 16, method, unwrap=cfg)
        # CA on a map needs the direction toward the probe camera (-Z here).
        ref_cfg = SamplerConfig(ca_axis=tuple(geom.to_camera()))
        on_map = light_irradiance(sample_lights(env, 16, method, ref_cfg), n)
        got = light_irradiance(ball(img), n)
        got8 = 2 * light_irradiance(ball(to_srgb8(img / 2)), n)
        # The same cells sampled from the ball's pixels instead of the map: measured
        # 0.5-1.5% apart (pixel vs texel quadrature, masked blind spot); the 8-bit frame
        # (half exposure, sRGB-decoded) adds quantisation.
        assert relative_rms(got, on_map) < 0.03
        assert relative_rms(got8, on_map) < 0.04
        # a frame's lights skip LightSet's checks: they are what a checked one holds
        lights = ball(img)
        checked = LightSet(ball.directions, lights.colors)
        np.testing.assert_array_equal(lights.directions, checked.directions)
        assert lights.colors.dtype == np.float32 and lights.sh is None
        assert not lights.colors.flags.writeable and not lights.directions.flags.writeable


@pytest.mark.parametrize("k", [0, -3, 16 * 32 + 1])
def test_bad_k_is_rejected(k):
    env = smooth_env(16)
    with pytest.raises(ValueError, match="k: expected"):
        sample_lights(env, k, "median_cut")


def test_bad_arguments_are_named():
    env = smooth_env(16)
    with pytest.raises(TypeError, match="k: expected an integer"):
        sample_lights(env, 4.0, "ll")
    with pytest.raises(ValueError, match="method: expected one of"):
        sample_lights(env, 4, "random")
    with pytest.raises(TypeError, match="source: expected an EnvironmentMap"):
        sample_lights(np.ones((16, 32, 3)), 4, "ll")


def test_ball_sampler_rejects_a_saturated_ball_and_bad_frames():
    env = EnvironmentMap(np.full((16, 32, 3), 50.0, np.float32))
    cam = ProbeCamera((0.0, 0.0, -3.0), 120, 120, 300.0)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)
    img, _ = render_mirror_ball(env, cam, geom.center, geom.radius)
    sampler = BallLightSampler(geom, 8, "ll")
    with pytest.raises(ValueError, match="cam0/000004.png: the mirror ball is saturated"):
        sampler(to_srgb8(img), name="cam0/000004.png")
    with pytest.raises(ValueError, match="expected a 120x120 RGB frame"):
        sampler(img[:50])
    bad = img.copy()
    bad[60, 85] = -1  # on the ball, off the camera's reflection
    with pytest.raises(ValueError, match="negative"):
        sampler(bad)
