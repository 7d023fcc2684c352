"""Normals from depth maps: every method against analytic scenes and the kernels against
their reference twins."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.splat import _reference as ref
from hullsplat.splat.lowpass import LowpassConfig, lowpass_depth
from hullsplat.splat.normals import NormalConfig, estimate_normals
from splat_scenes import angular_error_deg, bump_scene, sphere_scene

GRID_METHODS = ("height", "angle", "cross")
ALL_METHODS = ("height", "angle", "cross", "fals", "pca")
# Nearest-entry tables of 4097: an atan lookup errs by at most half a step in u (1/4096)
# times datan/du <= 2, i.e. 0.028 deg; a sin/cos lookup by half a step in psi, pi/8192 rad =
# 0.022 deg. Both axes off by 0.05 deg tilt the normal by at most 0.071 deg.
TABLE_DEG = 0.075


def _plane(size=5, f=4.0, n=(0.3, -0.2, -1.0), z0=2.0):
    """Depth of the plane through (0, 0, z0) with normal n, seen by a camera at the origin
    (R = I) with focal length f pixels and the principal point at the centre."""
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    cam = Camera(K, np.eye(3), np.zeros(3), size, size)
    n = np.asarray(n, np.float64) / np.linalg.norm(n)
    rays = cam.camera_rays()
    depth = (n @ np.array([0, 0, z0])) / (rays @ n)
    return cam, depth.astype(np.float32), np.ones((size, size), bool), n


@pytest.fixture(scope="module")
def sphere():
    return sphere_scene(128)


@pytest.fixture(scope="module")
def noisy_sphere(sphere):
    """The sphere's depth plus Gaussian noise of a quarter of the pixel footprint (the
    sub-pixel jitter of a visual hull whose silhouettes are accurate to ~1/4 pixel),
    then the default low-pass."""
    rng = np.random.default_rng(11)
    foot = np.nanmean(sphere.depth) / sphere.camera.fx
    noisy = sphere.depth + rng.normal(0, 0.25 * foot, sphere.depth.shape).astype(np.float32)
    return lowpass_depth(noisy, sphere.mask, LowpassConfig())


def test_plane_5x5_cross_is_exact():
    """Hand-computable: a plane's back-projected neighbour differences lie in the plane, so
    the cross product gives its normal at every pixel, borders (one-sided) included."""
    cam, depth, mask, n = _plane()
    out = estimate_normals(depth, mask, cam, NormalConfig(method="cross")).normals
    # float32 depth of ~2 m (1e-7 relative) over 0.5 m footprints: ~1e-6
    np.testing.assert_allclose(out.reshape(-1, 3), np.tile(n, (25, 1)), atol=2e-5)


@pytest.mark.parametrize("method", ["height", "angle"])
def test_plane_5x5_paper_methods(method):
    """Centre pixel on the optical axis: the perspective term vanishes, and the central
    difference of a plane's depth along a row or column equals its slope up to second order
    (f = 4 pixels: strong perspective). Fronto-parallel planes: exact everywhere."""
    cam, depth, mask, _ = _plane(n=(0.0, 0.0, -1.0))
    out = estimate_normals(depth, mask, cam, NormalConfig(method=method)).normals
    np.testing.assert_allclose(out.reshape(-1, 3), np.tile([0, 0, -1.0], (25, 1)), atol=1e-6)
    cam, depth, mask, n = _plane()
    out = estimate_normals(depth, mask, cam, NormalConfig(method=method)).normals
    err = angular_error_deg(out, np.tile(n, (5, 5, 1)), mask)
    assert err[12] < 1.0  # the centre pixel (row 2, column 2); measured 0.3 deg


@pytest.mark.parametrize(
    "method, combine, perspective",
    [(m, c, p) for m in ("height", "angle") for c in ("exact", "paper") for p in (True, False)]
    + [("cross", "exact", True)],  # combine and perspective apply to the paper's methods only
)
@pytest.mark.parametrize("edge_order", [1, 2])
def test_kernel_matches_reference_16x16(method, combine, perspective, edge_order):
    sc = bump_scene(16)
    mask = sc.mask.copy()
    mask[:3, :5] = False  # a silhouette: one-sided differences
    mask[9, 9] = False
    depth = sc.depth.copy()
    depth[:, 12:] += 0.3  # a depth edge: the discontinuity choice
    cfg = NormalConfig(
        method=method,
        combine=combine,
        perspective=perspective,
        edge_order=edge_order,
        smooth=False,  # the grid kernel alone (the smoothing has its own twin)
    )
    out = estimate_normals(depth, mask, sc.camera, cfg).normals
    kinv = np.linalg.inv(sc.camera.K)
    want = ref.normals_reference(
        depth, mask, kinv, method, combine == "paper", perspective, 4.0, edge_order
    )
    err = angular_error_deg(out, want, mask)
    bound = TABLE_DEG if method != "cross" else 1e-3  # cross: float32 rounding only
    assert err.max() <= bound
    assert np.all(out[~mask] == 0)


@pytest.mark.parametrize("step", [0.01, 0.1])
def test_normal_smoothing_matches_reference(step):
    """The symmetric-pair mean of the normals against its twin, on a bump cut by a
    silhouette, with a hole and a depth edge (pairs across it are left out)."""
    sc = bump_scene(16)
    mask = sc.mask.copy()
    mask[:3, :5] = False
    mask[9, 9] = False
    depth = sc.depth.copy()
    depth[:, 12:] += 0.3
    raw = estimate_normals(depth, mask, sc.camera, NormalConfig(smooth=False)).normals
    got = estimate_normals(depth, mask, sc.camera, NormalConfig(smooth_step=step)).normals
    want = ref.symmetric_normal_mean_reference(raw, depth, mask, step)
    err = angular_error_deg(got, want, mask)
    assert err.max() < 1e-3  # float32 sums only
    assert angular_error_deg(got, raw, mask).max() > 1.0  # it did smooth
    assert np.all(got[~mask] == 0)


def test_normal_smoothing_takes_off_noise_and_keeps_planes():
    """A tilted plane cut by a disc-shaped silhouette stays exact (every pair of a plane has
    the centre's normal); the noisy sphere's normals come closer to the truth."""
    from scipy import ndimage

    cam, depth, _, n = _plane(size=33, f=30.0)
    yy, xx = np.mgrid[:33, :33]
    disc = (yy - 16) ** 2 + (xx - 16) ** 2 <= 14**2
    # (opened, so that no pixel lacks both neighbours of an axis: such a tip has no
    # tangent along it and its normal is off before any smoothing)
    disc = ndimage.binary_opening(disc, np.ones((3, 3), bool))
    nm = estimate_normals(depth, disc, cam, NormalConfig(smooth=True))
    err = angular_error_deg(nm.normals, np.tile(n, (33, 33, 1)), disc)
    assert err.max() < 1e-3  # float32 rounding (measured 3e-4 deg, as without smoothing)

    sc = sphere_scene(128)
    foot = np.nanmean(sc.depth) / sc.camera.fx
    rng = np.random.default_rng(5)
    noisy = sc.depth + rng.normal(0, 0.25 * foot, sc.depth.shape).astype(np.float32)
    smooth = lowpass_depth(noisy, sc.mask, LowpassConfig())
    e = {
        on: angular_error_deg(
            estimate_normals(smooth, sc.mask, sc.camera, NormalConfig(smooth=on)).normals,
            sc.normals,
            sc.mask,
        ).mean()
        for on in (False, True)
    }
    assert e[True] < 0.95 * e[False]  # measured 1.67 -> 1.01 deg (cross)


def test_plane_off_axis_needs_the_perspective_term():
    """A tilted plane seen off-axis: with the perspective term the paper's methods are exact
    up to the tables; the orthographic height field is off by degrees."""
    cam, depth, mask, n = _plane(size=33, f=30.0, n=(0.4, 0.3, -1.0))
    ref_n = np.tile(n, (33, 33, 1))
    for method in ("height", "angle"):
        good = estimate_normals(depth, mask, cam, NormalConfig(method=method))
        bad = estimate_normals(depth, mask, cam, NormalConfig(method=method, perspective=False))
        e_good = angular_error_deg(good.normals, ref_n, mask).reshape(33, 33)
        e_bad = angular_error_deg(bad.normals, ref_n, mask)
        # the plane's depth 1/(a + b u) is not linear in the pixel: central differences leave
        # 0.006 deg inside (plus the tables), one-sided ones at the border 0.34 deg (measured
        # with exact trigonometry, f = 30 px)
        assert e_good[1:-1, 1:-1].max() < TABLE_DEG + 0.01
        assert e_good.max() < 0.45
        # rays up to 28 deg off-axis with slopes 0.4 / 0.3: 11.5 deg without the term
        assert e_bad.max() > 8.0


@pytest.mark.parametrize("method", ALL_METHODS)
def test_sphere_clean(sphere, method):
    nm = estimate_normals(sphere.depth, sphere.mask, sphere.camera, NormalConfig(method=method))
    err = angular_error_deg(nm.normals, sphere.normals, sphere.mask)
    # measured means at 128x128: height 0.30, angle 0.23, cross 0.29, pca 0.25 deg (the
    # silhouette ring, where the depth is steep, dominates); FALS 0.48 deg
    assert err.mean() <= 0.6
    assert np.all(nm.normals[~sphere.mask] == 0)


@pytest.mark.parametrize("method", GRID_METHODS)
def test_second_order_differences_at_the_silhouette(method):
    """The outermost ring of a sphere 64 px across, where the depth turns steeply: the
    chord to the inner neighbour is the slope half a pixel in, the second-order difference
    is close to the slope at the pixel."""
    from scipy import ndimage

    sc = sphere_scene(64)
    ring = (ndimage.distance_transform_edt(sc.mask) <= 1.0)[sc.mask]
    err = {}
    for order in (1, 2):
        cfg = NormalConfig(method=method, edge_order=order)
        nm = estimate_normals(sc.depth, sc.mask, sc.camera, cfg)
        err[order] = angular_error_deg(nm.normals, sc.normals, sc.mask)[ring].mean()
    # measured over the ring's 112 pixels: 6.0-6.4 deg with chords, 3.4-3.8 with order 2
    assert err[2] < 0.7 * err[1]
    assert err[2] < 4.5


@pytest.mark.parametrize("method", ALL_METHODS)
def test_sphere_noisy_after_lowpass(sphere, noisy_sphere, method):
    nm = estimate_normals(noisy_sphere, sphere.mask, sphere.camera, NormalConfig(method=method))
    err = angular_error_deg(nm.normals, sphere.normals, sphere.mask)
    # the goal: <= 3 deg mean on the noisy case for the fast mode's method (cross; measured
    # 1.05 deg, height and angle alike); FALS and PCA fit larger windows (measured 0.90, 0.79)
    assert err.mean() <= 3.0


def test_paper_combination_is_worse(sphere):
    """The printed N = (cos t, cos p, sin t sin p) misses the cos factors of the slopes."""
    exact = estimate_normals(sphere.depth, sphere.mask, sphere.camera, NormalConfig("height"))
    paper = estimate_normals(
        sphere.depth, sphere.mask, sphere.camera, NormalConfig("height", combine="paper")
    )
    e_exact = angular_error_deg(exact.normals, sphere.normals, sphere.mask).mean()
    e_paper = angular_error_deg(paper.normals, sphere.normals, sphere.mask).mean()
    assert e_paper > 3.0 > 1.0 > e_exact  # measured 4.8 and 0.4 deg


@pytest.mark.parametrize("method", ALL_METHODS)
def test_unit_and_facing_the_camera(sphere, method):
    nm = estimate_normals(sphere.depth, sphere.mask, sphere.camera, NormalConfig(method=method))
    n = nm.normals[sphere.mask]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    p = sphere.camera.camera_rays()[sphere.mask] * sphere.depth[sphere.mask][:, None]
    assert np.all(np.einsum("ij,ij->i", n, p) < 0)
    assert nm.method == method and nm.mask.shape == sphere.mask.shape


@pytest.mark.parametrize("method", GRID_METHODS)
def test_depth_edge_uses_the_near_side(method):
    """Two planes 0.4 m apart in depth: pixels beside the edge keep their own plane's normal."""
    cam, front, mask, n = _plane(size=24, f=40.0, n=(0.2, 0.1, -1.0))
    _, back, _, _ = _plane(size=24, f=40.0, n=(0.2, 0.1, -1.0), z0=2.4)
    depth = np.where(np.arange(24) < 12, front, back)
    nm = estimate_normals(depth, mask, cam, NormalConfig(method=method))
    err = angular_error_deg(nm.normals, np.tile(n, (24, 24, 1)), mask)
    # without the choice the two pixels beside the edge would tilt by ~80 deg
    assert err.max() < 0.5


def test_fals_leaves_windows_across_the_outline_and_depth_edges_to_the_cross_product():
    """OpenCV's FALS fits one plane to the whole window, empty pixels and depth edges
    included; those windows take the cross product's normal (exact on a plane)."""
    cam, front, _, n = _plane(size=48, f=40.0, n=(0.2, 0.1, -1.0))
    _, back, _, _ = _plane(size=48, f=40.0, n=(0.2, 0.1, -1.0), z0=2.4)
    depth = np.where(np.arange(48) < 24, front, back)
    mask = np.zeros((48, 48), bool)
    mask[6:42, 4:44] = True  # an outline inside the view
    nm = estimate_normals(depth, mask, cam, NormalConfig(method="fals"))
    err = angular_error_deg(nm.normals, np.tile(n, (48, 48, 1)), mask)
    # whole windows on a plane: FALS's own float32 error (0.005 deg at most here, 0.8 deg
    # on a 300 x 300 plane at f = 1000); without the test, 73 deg beside the cut
    assert err.max() < 1.0


def test_camera_of_another_size_rejected(sphere):
    small = sphere.camera.scaled(0.5)
    with pytest.raises(
        ValueError, match="camera: expected the size of the depth map, 128x128, got 64x64"
    ):
        estimate_normals(sphere.depth, sphere.mask, small)


def test_bad_inputs_rejected(sphere):
    d = sphere.depth.copy()
    i, j = np.argwhere(sphere.mask)[100]
    d[i, j] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        estimate_normals(d, sphere.mask, sphere.camera)
    d[i, j] = -0.5
    with pytest.raises(ValueError, match="<= 0"):
        estimate_normals(d, sphere.mask, sphere.camera)
    with pytest.raises(ValueError, match="mask: expected shape"):
        estimate_normals(sphere.depth, sphere.mask[1:], sphere.camera)
    with pytest.raises(ValueError, match="NormalConfig.method"):
        NormalConfig(method="sobel")
    with pytest.raises(ValueError, match="window"):
        NormalConfig(method="fals", window=4)
    with pytest.raises(TypeError, match="NormalConfig"):
        estimate_normals(sphere.depth, sphere.mask, sphere.camera, "cross")


def test_nan_outside_mask_is_fine(sphere):
    d = sphere.depth.copy()
    d[~sphere.mask] = np.inf
    a = estimate_normals(d, sphere.mask, sphere.camera).normals
    b = estimate_normals(sphere.depth, sphere.mask, sphere.camera).normals
    np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_humanoid_noisy_normals_within_the_goal():
    """The issue's goal on the synthetic humanoid: <= 3 deg mean for the fast mode's
    normals (the default low-pass, then cross) on the demo's first frame, from its exact
    depth with Gaussian noise of a quarter footprint (the bench's noise model)."""
    from hullsplat.datasets_synth.generate import virtual_ground_truth
    from hullsplat.datasets_synth.recipe import load_recipe

    cam, gt = virtual_ground_truth(load_recipe("demo"), 0)
    mask = gt.mask & np.isfinite(gt.depth)
    depth = np.where(mask, gt.depth, np.nan).astype(np.float32)
    foot = float(np.nanmedian(depth)) / cam.fx
    rng = np.random.default_rng(2)
    noisy = (depth + rng.normal(0, 0.25 * foot, depth.shape)).astype(np.float32)
    nm = estimate_normals(lowpass_depth(noisy, mask, LowpassConfig()), mask, cam)
    err = angular_error_deg(nm.normals, gt.normal, mask)
    # measured 2.84 deg (the worst of the bench's three frames; 4.3 deg with the earlier
    # 5x5 low-pass of 3 cm range and first-order differences at the outline)
    assert err.mean() <= 3.0
