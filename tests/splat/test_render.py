"""The splatting renderer: hand-computed tiny frames, kernels against the reference
rasteriser, and relit analytic spheres against their exactly shaded ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.lighting.lights import LightSet
from hullsplat.lighting.shading import shade
from hullsplat.splat import _reference as ref
from hullsplat.splat.normals import NormalMap, estimate_normals
from hullsplat.splat.render import RenderConfig, render_surfels
from hullsplat.splat.surfels import SurfelConfig, Surfels, make_surfels
from splat_scenes import (
    AMBIENT,
    MATERIAL,
    gt_image,
    psnr,
    ray_sphere,
    scene_lights,
    seen_by,
    sphere_scene,
)

# Unless a comment says otherwise, tolerances of 1e-7 to 1e-6 (absolute, on unit vectors and
# values ~1) or rtol 1e-6 to 1e-5 are float32 rounding: the kernels compute in float32 (a few
# operations of 6e-8 relative each), the expectations in float64.

MODES = ("disc", "ewa")
WHITE = LightSet([[0.0, 0.0, -1.0]], [[1.0, 1.0, 1.0]])


def _cam5():
    K = np.array([[4.0, 0, 2], [0, 4.0, 2], [0, 0, 1]])
    return Camera(K, np.eye(3), np.zeros(3), 5, 5)


def _one(z=2.0, radius=0.6, albedo=(0.2, 0.4, 0.6), n=(0.0, 0.0, -1.0), at=(0.0, 0.0)):
    return Surfels([[at[0], at[1], z]], [n], [radius], [albedo])


def _cat(*ss):
    return Surfels(
        np.concatenate([s.positions for s in ss]),
        np.concatenate([s.normals for s in ss]),
        np.concatenate([s.radii for s in ss]),
        np.concatenate([s.albedo for s in ss]),
    )


PLUS = np.zeros((5, 5), bool)
PLUS[2, 1:4] = True
PLUS[1:4, 2] = True


@pytest.mark.parametrize("mode", MODES)
def test_one_disc_5x5_by_hand(mode):
    """f = 4 px, disc 2 m away facing the camera: pixel (i, j)'s ray meets its plane
    0.5 sqrt((i-2)^2 + (j-2)^2) m from the centre, so a 0.6 m disc covers the centre and
    its four neighbours (0.5 m) but not the diagonals (0.71 m)."""
    cfg = RenderConfig(mode=mode, ewa_support=1.0, prefilter_px=0.0)
    r = render_surfels(_one(), _cam5(), WHITE, cfg=cfg)
    np.testing.assert_array_equal(r.mask, PLUS)
    np.testing.assert_allclose(r.depth[PLUS], 2.0, rtol=1e-6)
    assert np.all(np.isnan(r.depth[~PLUS]))
    np.testing.assert_allclose(r.albedo[PLUS], np.tile([0.2, 0.4, 0.6], (5, 1)), rtol=1e-6)
    np.testing.assert_allclose(r.normal[PLUS], np.tile([0, 0, -1.0], (5, 1)), atol=1e-7)
    assert np.all(r.image[~PLUS] == 0) and np.all(r.albedo[~PLUS] == 0)
    # the light straight from the camera: irradiance 1, Lambertian albedo / pi
    np.testing.assert_allclose(r.image[2, 2], np.array([0.2, 0.4, 0.6]) / np.pi, rtol=1e-5)


def test_ewa_prefilter_5x5_by_hand():
    """A disc far below a pixel still covers the pixels within the prefilter radius of its
    projected centre: (2, 2) at distance 0 and its four neighbours at distance 1."""
    tiny = _one(radius=0.01)
    r = render_surfels(tiny, _cam5(), WHITE, cfg=RenderConfig(mode="ewa", prefilter_px=1.0))
    np.testing.assert_array_equal(r.mask, PLUS)
    d = render_surfels(tiny, _cam5(), WHITE, cfg=RenderConfig(mode="disc"))
    assert d.mask.sum() == 1  # only the centre pixel's ray meets the tiny disc


def test_front_disc_wins_and_blending_5x5():
    red = _one(z=2.0, albedo=(1.0, 0.0, 0.0))
    # 4 m away pixels are 1 m apart: a 1.5 m disc covers the 3x3 block
    blue_far = _one(z=4.0, radius=1.5, albedo=(0.0, 0.0, 1.0))
    both = _cat(blue_far, red)
    for mode in MODES:
        cfg = RenderConfig(mode=mode, ewa_support=1.0, prefilter_px=0.0)
        r = render_surfels(both, _cam5(), WHITE, cfg=cfg)
        # the far disc is 2 m behind (> its tolerance of 1 x 1.5 m): hidden where red covers,
        # seen at the diagonals
        np.testing.assert_allclose(r.albedo[PLUS], np.tile([1.0, 0, 0], (5, 1)), atol=1e-6)
        np.testing.assert_allclose(r.albedo[1, 1], [0.0, 0.0, 1.0], atol=1e-6)
    # two coincident-centred discs 5 cm apart (< 0.6 m tolerance): at the centre pixel both
    # weigh exp(0) = 1, so colour and depth are the means
    blue_near = _one(z=2.05, albedo=(0.0, 0.0, 1.0))
    r = render_surfels(
        _cat(red, blue_near), _cam5(), WHITE, cfg=RenderConfig(mode="ewa", prefilter_px=0.0)
    )
    np.testing.assert_allclose(r.albedo[2, 2], [0.5, 0.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(r.depth[2, 2], 2.025, rtol=1e-6)


def test_ewa_weights_by_area_5x5():
    """Two concentric discs at the same depth, of radii 0.6 and 1.2 m: at the centre pixel
    both weigh exp(0) over their areas (1 : 4), so the small one's colour takes 0.8."""
    red = _one(z=2.0, radius=0.6, albedo=(1.0, 0.0, 0.0))
    blue = _one(z=2.0, radius=1.2, albedo=(0.0, 0.0, 1.0))
    r = render_surfels(_cat(blue, red), _cam5(), WHITE, cfg=RenderConfig(prefilter_px=0.0))
    np.testing.assert_allclose(r.albedo[2, 2], [0.8, 0.0, 0.2], atol=1e-6)


def test_ewa_support_does_not_grow_the_silhouette():
    """A fronto-parallel square of surfels seen by its own camera: the support (1.5 surfels)
    blends neighbours but covers only what the surfels (and the prefilter) cover: the mask
    is the square, in both modes."""
    K = np.array([[20.0, 0, 9.5], [0, 20.0, 9.5], [0, 0, 1]])
    cam = Camera(K, np.eye(3), np.zeros(3), 20, 20)
    depth = np.full((20, 20), 2.0, np.float32)
    mask = np.zeros((20, 20), bool)
    mask[5:15, 4:12] = True
    nrm = np.zeros((20, 20, 3), np.float32)
    nrm[..., 2] = -1
    s = make_surfels(depth, mask, NormalMap(nrm, mask, "exact"), None, cam)
    for mode in MODES:
        r = render_surfels(s, cam, WHITE, cfg=RenderConfig(mode=mode))
        np.testing.assert_array_equal(r.mask, mask)


def test_disc_picks_the_nearest_centre_within_the_tolerance():
    """Two overlapping discs of one surface, the right one 5 cm behind: each pixel shows the
    disc whose centre its ray passes nearer (no blending), not simply the nearer plane.
    Centres at x = -0.3 and +0.2 m; the middle row's rays meet the planes at x = 0.5 (j - 2)
    (z = 2) and 0.5125 (j - 2) (z = 2.05): distances 0.7, 0.2, 0.3, 0.8, 1.3 m to the left
    centre, 1.23, 0.71, 0.2, 0.31, 0.83 m to the right one; radii 0.85 m."""
    left = _one(z=2.0, radius=0.85, albedo=(1.0, 0.0, 0.0), at=(-0.3, 0.0))
    right = _one(z=2.05, radius=0.85, albedo=(0.0, 0.0, 1.0), at=(0.2, 0.0))
    r = render_surfels(_cat(left, right), _cam5(), WHITE, cfg=RenderConfig(mode="disc"))
    assert (r.albedo[2, :, 0] > 0.5).tolist() == [True, True, False, False, False]
    assert (r.albedo[2, :, 2] > 0.5).tolist() == [False, False, True, True, True]
    # beyond the tolerance (0.02 radii = 1.7 cm) the nearer plane wins wherever it covers
    r = render_surfels(
        _cat(left, right), _cam5(), WHITE, cfg=RenderConfig(mode="disc", blend_tolerance=0.02)
    )
    assert (r.albedo[2, :, 0] > 0.5).tolist() == [True, True, True, True, False]


def test_backface_culling():
    away = _one(n=(0.0, 0.0, 1.0))
    assert render_surfels(away, _cam5(), WHITE, cfg=RenderConfig(mode="disc")).mask.sum() == 0
    two = render_surfels(away, _cam5(), WHITE, cfg=RenderConfig(mode="disc", cull_backfaces=False))
    np.testing.assert_array_equal(two.mask, PLUS)
    np.testing.assert_allclose(two.normal[2, 2], [0, 0, -1.0])  # flipped toward the camera


def _random_surfels(seed, n=60, ellipses=False):
    rng = np.random.default_rng(seed)
    pos = np.stack(
        [rng.uniform(-1.1, 1.1, n), rng.uniform(-1.1, 1.1, n), rng.uniform(1.5, 2.5, n)], 1
    )
    nrm = rng.normal(size=(n, 3)) * [0.5, 0.5, 1.0]
    nrm[:, 2] = -np.abs(nrm[:, 2])
    nrm[: n // 8, 2] *= -1  # a few face away
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    rad = rng.uniform(0.01, 0.3, n)  # 0.07 to 2 pixels at f = 14 px, z = 2 m
    alb = rng.uniform(0, 1, (n, 3))
    if not ellipses:
        return Surfels(pos, nrm, rad, alb)
    # two tangent semi-axes, neither of unit length nor perpendicular to each other
    t = rng.normal(size=(n, 2, 3))
    t -= np.einsum("nkj,nj->nk", t, nrm)[..., None] * nrm[:, None, :]
    t *= (rad[:, None] / np.linalg.norm(t, axis=2))[..., None] * rng.uniform(0.3, 1.0, (n, 2, 1))
    a, b = t[:, 0], t[:, 1]
    p, q, g = (a * a).sum(1), (b * b).sum(1), (a * b).sum(1)
    major = np.sqrt(0.5 * (p + q) + np.sqrt(0.25 * (p - q) ** 2 + g * g))
    return Surfels(pos, nrm, major * 1.0001, alb, t)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("seed, ellipses", [(0, False), (1, False), (2, True), (3, True)])
def test_kernel_matches_reference_16x16(mode, seed, ellipses):
    """The reference tests every surfel against every pixel: the kernel's bounding boxes must
    lose nothing, its bands must not overlap, its sums must agree."""
    s = _random_surfels(seed, n=200 if ellipses else 60, ellipses=ellipses)
    a = np.radians(10.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    K = np.array([[14.0, 0.3, 7.2], [0, 13.0, 8.1], [0, 0, 1]])  # skew and odd centre
    cam = Camera(K, R, np.array([0.05, -0.02, 0.1]), 16, 16)
    cfg = RenderConfig(mode=mode, band_rows=3)
    r = render_surfels(s, cam, WHITE, cfg=cfg)
    alb, nrm, depth, mask = ref.render_reference(
        s.positions, s.normals, s.radii, s.albedo, K, R, cam.t, 16, 16, mode=mode,
        support=cfg.ewa_support if mode == "ewa" else 1.0, prefilter=cfg.prefilter_px,
        sharpness=cfg.ewa_sharpness, tolerance=cfg.blend_tolerance, axes=s.axes,
    )  # fmt: skip
    assert mask.sum() > 80  # the case tests something (of 256 pixels)
    np.testing.assert_array_equal(r.mask, mask)
    # float32 kernel against float64 reference: ~1e-6 relative
    np.testing.assert_allclose(r.albedo[mask], alb[mask], atol=2e-5)
    np.testing.assert_allclose(r.normal[mask], nrm[mask], atol=2e-5)
    np.testing.assert_allclose(r.depth[mask], depth[mask], rtol=2e-5)


def test_image_is_shaded_in_camera_space_with_world_lights():
    """The image equals lighting.shading.shade of the output normal/albedo images with the
    world lights rotated into the camera (and the view directions toward the camera)."""
    sc = sphere_scene(32)
    s = make_surfels(sc.depth, sc.mask, NormalMap(sc.normals, sc.mask, "gt"), sc.albedo, sc.camera)
    lights = scene_lights()
    r = render_surfels(s, sc.camera, lights, MATERIAL, AMBIENT, RenderConfig(mode="ewa"))
    m = r.mask
    rays = sc.camera.camera_rays()[m]
    v = -rays / np.linalg.norm(rays, axis=1, keepdims=True)
    lc = LightSet(lights.directions @ sc.camera.R.T, lights.colors)
    want = shade(r.normal[m], v.astype(np.float32), r.albedo[m], lc, MATERIAL, AMBIENT)
    np.testing.assert_allclose(r.image[m], want, rtol=1e-5, atol=1e-6)
    # into a buffer of the caller's (every pixel written, the old contents gone)
    buf = np.full((sc.camera.height, sc.camera.width, 3), np.nan, np.float32)
    into = render_surfels(
        s, sc.camera, lights, MATERIAL, AMBIENT, RenderConfig(mode="ewa"), out=buf
    )
    assert into.image is buf
    np.testing.assert_array_equal(buf, r.image)
    with pytest.raises(ValueError, match=r"out: expected a C-contiguous float32 array of shape"):
        render_surfels(s, sc.camera, lights, out=buf[:, :-1])


@pytest.fixture(scope="module")
def sphere():
    sc = sphere_scene(128)
    lights = scene_lights()
    exact = make_surfels(
        sc.depth, sc.mask, NormalMap(sc.normals, sc.mask, "gt"), sc.albedo, sc.camera
    )
    nm = estimate_normals(sc.depth, sc.mask, sc.camera)
    est = make_surfels(sc.depth, sc.mask, nm, sc.albedo, sc.camera)
    return sc, lights, gt_image(sc, lights), exact, est


@pytest.mark.parametrize("mode", MODES)
def test_same_view_relit_psnr(sphere, mode):
    """Surfels from the exact depth rendered from their own view and lit like the ground
    truth (the exact normals and albedo shaded by the same lights through the same shade)."""
    sc, lights, gt, exact, est = sphere
    for surfels in (exact, est):
        r = render_surfels(surfels, sc.camera, lights, MATERIAL, AMBIENT, RenderConfig(mode=mode))
        holes = (sc.mask & ~r.mask).sum()
        assert holes <= 0.001 * sc.mask.sum()  # the goal: < 0.1% (measured: none)
        assert not (r.mask & ~sc.mask).any()  # nor any pixel beyond the silhouette
        # the goal: >= 40 dB over the object's pixels. Measured with the exact normals: disc
        # 130.5 dB (every pixel shows its own surfel: float32 rounding only), ewa 54.3 dB (the
        # blend smooths); with normals estimated from the depth (cross products): disc 50.7,
        # ewa 50.5 dB
        assert psnr(r.image, gt, sc.mask) >= 40.0


@pytest.mark.parametrize("mode", MODES)
def test_view_20_degrees_away(sphere, mode):
    sc, lights, gt, exact, est = sphere
    other = sphere_scene(128, azimuth_deg=20.0)
    gt2 = gt_image(other, lights)
    seen = seen_by(other, sc.camera)
    for surfels in (exact, est):
        r = render_surfels(surfels, other.camera, lights, MATERIAL, AMBIENT, RenderConfig(mode))
        # the goal: holes in what the source saw (up to its silhouette) < 0.1%. Measured 2
        # (disc) and 1 (ewa) of 4962 pixels (61 and 58 without contour surfels; 31 and 10
        # with the former discs capped at |cos| >= 0.2)
        assert (seen & ~r.mask).sum() <= 0.001 * seen.sum()
        # measured: disc 38.4 / 38.0 dB (exact / estimated normals), ewa 45.8 / 45.7 dB
        # (the report's figures; bounds a few dB below)
        bound = 42.0 if mode == "ewa" else 36.0
        assert psnr(r.image, gt2, seen) >= bound
    # the contour surfels stand in for the strip between the last pixel and the limb
    no_contours = make_surfels(
        sc.depth, sc.mask, NormalMap(sc.normals, sc.mask, "gt"), sc.albedo, sc.camera,
        SurfelConfig(contours=False),
    )  # fmt: skip
    holes = {}
    for name, surfels in (("with", exact), ("without", no_contours)):
        r = render_surfels(surfels, other.camera, lights, MATERIAL, AMBIENT, RenderConfig(mode))
        holes[name] = (seen & ~r.mask).sum()
    assert holes["without"] > 10 * max(1, holes["with"])


def test_contour_surfels_are_invisible_from_their_own_camera(sphere):
    """Edge-on to the depth camera, contour surfels change nothing in its view, even drawn
    two-sided."""
    sc, lights, _, exact, _ = sphere
    n = int(sc.mask.sum())
    assert len(exact) > n
    pixels = Surfels(exact.positions[:n], exact.normals[:n], exact.radii[:n],
                     exact.albedo[:n], exact.axes[:n])  # fmt: skip
    for mode in MODES:
        for cull in (True, False):
            cfg = RenderConfig(mode=mode, cull_backfaces=cull)
            a = render_surfels(exact, sc.camera, lights, MATERIAL, AMBIENT, cfg)
            b = render_surfels(pixels, sc.camera, lights, MATERIAL, AMBIENT, cfg)
            np.testing.assert_array_equal(a.mask, b.mask)
            np.testing.assert_array_equal(a.image, b.image)


def _source_cos(scene, source):
    rays = scene.camera.camera_rays()
    p_w = (rays * np.nan_to_num(scene.depth)[..., None] - scene.camera.t) @ scene.camera.R
    n_w = (p_w - scene.center) / scene.radius
    v = source.center - p_w
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return np.einsum("hwk,hwk->hw", n_w, v)


def test_subpixel_surfels_ewa_antialiases(sphere):
    """128x128 surfels with a 2-pixel checker albedo drawn into a 16x16 view: 8x8 checks per
    pixel. The true pixel average is the checker's mean, 0.5; disc mode point-samples it
    (aliasing: +-0.3), EWA's screen-space prefilter averages many splats per pixel."""
    sc = sphere[0]
    ys, xs = np.mgrid[0:128, 0:128]
    chk = ((ys // 2 + xs // 2) % 2).astype(np.float32)
    alb = np.repeat((0.2 + 0.6 * chk)[..., None], 3, axis=2)
    s = make_surfels(sc.depth, sc.mask, NormalMap(sc.normals, sc.mask, "gt"), alb, sc.camera)
    small = sc.camera.scaled(0.125)
    disc = render_surfels(s, small, WHITE, cfg=RenderConfig(mode="disc"))
    ewa = render_surfels(s, small, WHITE, cfg=RenderConfig(mode="ewa"))
    e_disc = np.sqrt(np.mean((disc.albedo[disc.mask, 0] - 0.5) ** 2))
    e_ewa = np.sqrt(np.mean((ewa.albedo[ewa.mask, 0] - 0.5) ** 2))
    # measured 0.30 and 0.10 (0.07 with a 1 px prefilter, which grows the silhouette more)
    assert e_disc > 0.2 and e_ewa < 0.15
    # no holes in either: the discs tile the surface in 3-D, and the prefilter reaches every
    # pixel centre within sqrt(2)/2 px of a splat
    gt_mask = ray_sphere(small)[1]
    assert not (gt_mask & ~ewa.mask).any() and not (gt_mask & ~disc.mask).any()


def test_spherical_harmonics_lights_are_world_space(sphere):
    sc, lights, _, exact, _ = sphere
    rng = np.random.default_rng(3)
    sh = rng.uniform(0.0, 0.3, (9, 3)).astype(np.float32)
    sh[0] = 1.0
    lsh = LightSet(lights.directions, lights.colors, sh=sh)
    r = render_surfels(exact, sc.camera, lsh, MATERIAL, AMBIENT, RenderConfig(mode="ewa"))
    # same comparison as the same-view test, with an SH term: measured 53.5 dB
    assert psnr(r.image, gt_image(sc, lsh), sc.mask) >= 40.0


@pytest.mark.parametrize("mode", MODES)
def test_zero_surfels_give_an_empty_image(mode):
    cfg = RenderConfig(mode=mode, background=(0.1, 0.2, 0.3))
    r = render_surfels(Surfels.empty(), _cam5(), WHITE, cfg=cfg)
    assert not r.mask.any() and np.all(np.isnan(r.depth))
    np.testing.assert_allclose(r.image, np.broadcast_to([0.1, 0.2, 0.3], (5, 5, 3)), rtol=1e-6)
    assert r.image.dtype == np.float32 and r.image.shape == (5, 5, 3)


def test_surfels_behind_the_camera_are_dropped():
    r = render_surfels(_one(z=-2.0, n=(0.0, 0.0, 1.0)), _cam5(), WHITE)
    assert not r.mask.any()


def test_bad_inputs_rejected():
    with pytest.raises(TypeError, match="surfels: expected Surfels"):
        render_surfels(np.zeros((3, 3)), _cam5(), WHITE)
    with pytest.raises(TypeError, match="lights: expected a LightSet"):
        render_surfels(_one(), _cam5(), np.zeros((1, 3)))
    with pytest.raises(TypeError, match="camera: expected a camera"):
        render_surfels(_one(), object(), WHITE)
    with pytest.raises(ValueError, match="RenderConfig.mode"):
        RenderConfig(mode="gaussian")
    with pytest.raises(ValueError, match="background"):
        RenderConfig(background=(0.0, 1.0))
    with pytest.raises(TypeError, match="material: expected a Material"):
        render_surfels(_one(), _cam5(), WHITE, material="phong")


def test_feather_outline_fades_the_outline_and_keeps_the_frame_edge():
    from hullsplat.splat.render import feather_outline

    h, w = 40, 50
    mask = np.zeros((h, w), bool)
    mask[10:30, 0:30] = True  # touches the image's left edge
    bg = (0.1, 0.2, 0.3)
    image = np.where(mask[..., None], np.float32(0.8), np.float32(bg)).astype(np.float32)
    out = feather_outline(image, mask, 2.0, bg)
    np.testing.assert_array_equal(out[~mask], np.broadcast_to(np.float32(bg), out[~mask].shape))
    # alpha = (d - 1/2) / 2 with d the distance to the nearest outside pixel: 1, 2, 3 ...
    for d, alpha in ((1, 0.25), (2, 0.75), (3, 1.0)):
        want = np.float32(bg) + np.float32(alpha) * (np.float32(0.8) - np.float32(bg))
        np.testing.assert_allclose(out[20, 30 - d], want, rtol=1e-6)  # inward from the right
    np.testing.assert_array_equal(out[20, 0], image[20, 0])  # the frame's edge does not fade
    assert feather_outline(image, mask, 0.0, bg) is image
    own = image.copy()
    assert feather_outline(own, mask, 2.0, bg, in_place=True) is own
    np.testing.assert_array_equal(own, out)  # the same fade, in the given array
    with pytest.raises(ValueError, match="mask: expected shape"):
        feather_outline(image, mask[:-1], 2.0, bg)


def test_fade_outline_kernel_matches_reference():
    from hullsplat.splat import _kernels
    from hullsplat.splat import _reference as ref

    rng = np.random.default_rng(3)
    image = rng.random((30, 40, 3), dtype=np.float32)
    inside = rng.random((12, 15)) < 0.7
    alpha = (rng.random((12, 15)) * 2.0 - 0.5).astype(np.float32)  # below 0, 0..1, above 1
    bg = np.array([0.1, 0.2, 0.3], np.float32)
    want = ref.fade_outline_reference(image, inside, alpha, 5, 7, bg)
    got = image.copy()
    _kernels.fade_outline(got, inside, alpha, 5, 7, bg)
    np.testing.assert_array_equal(got, want)
    assert not np.array_equal(got, image)  # some pixels fade
