"""Surfel simplification: quadtree merging of flat blocks, and quadric decimation."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.splat import _reference as ref
from hullsplat.splat.normals import NormalMap, estimate_normals
from hullsplat.splat.render import RenderConfig, render_surfels
from hullsplat.splat.simplify import SimplifyConfig, simplify_surfels
from splat_scenes import AMBIENT, MATERIAL, bump_scene, gt_image, psnr, scene_lights, sphere_scene

# Unless a comment says otherwise, tolerances of 1e-7 to 1e-6 (absolute, on unit vectors and
# values ~1) or rtol 1e-6 to 1e-5 are float32 rounding: the kernels compute in float32 (a few
# operations of 6e-8 relative each), the expectations in float64.


def _front_plane(size=64, f=50.0, z=2.0):
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    cam = Camera(K, np.eye(3), np.zeros(3), size, size)
    depth = np.full((size, size), z, np.float32)
    mask = np.ones((size, size), bool)
    n = np.zeros((size, size, 3), np.float32)
    n[..., 2] = -1
    return cam, depth, mask, NormalMap(n, mask, "exact")


def test_flat_plane_merges_into_8x8_blocks():
    """A fronto-parallel plane: every 8x8 block merges; each surfel sits at its block's
    centre with radius half the block's diagonal (8 footprints of z / f = 0.04 m)."""
    cam, depth, mask, nm = _front_plane()
    res = simplify_surfels(depth, mask, nm, None, cam, SimplifyConfig(target_fraction=None))
    assert len(res.surfels) == 64 and np.all(res.level == 3)
    foot = 2.0 / 50.0
    np.testing.assert_allclose(res.surfels.radii, 8 * foot * np.sqrt(2) / 2, rtol=1e-5)
    xs = np.sort(np.unique(np.round(res.surfels.positions[:, 0], 6)))
    np.testing.assert_allclose(xs, (np.arange(8) * 8 + 3.5 - 31.5) * foot, atol=1e-6)
    np.testing.assert_allclose(res.surfels.normals, np.tile([0, 0, -1.0], (64, 1)), atol=1e-6)


def test_silhouette_blocks_stay_fine():
    cam, depth, mask, nm = _front_plane()
    mask = mask.copy()
    mask[:, 37:] = False  # a silhouette through the middle of a block column
    nm = NormalMap(nm.normals, mask, "exact")
    res = simplify_surfels(depth, mask, nm, None, cam, SimplifyConfig(target_fraction=None))
    # columns 0..31: 8 x 4 blocks of 8x8; columns 32..35: 16 blocks of 4x4; column 36
    # (its 2x2 and 4x4 blocks reach the empty column 37): 64 single pixels, each also a
    # contour pixel (level -1: its contour surfel)
    assert np.bincount(res.level[res.level >= 0], minlength=4).tolist() == [64, 0, 16, 32]
    assert (res.level == -1).sum() == 64 and np.all(res.level[-64:] == -1)


@pytest.fixture(scope="module")
def sphere():
    sc = sphere_scene(128)
    nm = estimate_normals(sc.depth, sc.mask, sc.camera)
    return sc, nm


@pytest.mark.parametrize("fraction", [0.3, 0.5])
def test_target_fraction_is_met(sphere, fraction):
    sc, nm = sphere
    res = simplify_surfels(
        sc.depth, sc.mask, nm, sc.albedo, sc.camera, SimplifyConfig(target_fraction=fraction)
    )
    assert res.n_pixels == sc.mask.sum()
    # each merge saves 3 surfels and the threshold is the k-th smallest error: met within 3
    assert fraction * res.n_pixels - 3 <= len(res.surfels) <= fraction * res.n_pixels
    assert res.surfels.normals.shape == (len(res.surfels), 3)


def test_too_few_mergeable_blocks_keeps_more(sphere):
    sc, nm = sphere
    res = simplify_surfels(
        sc.depth, sc.mask, nm, sc.albedo, sc.camera, SimplifyConfig(target_fraction=0.05)
    )
    # the silhouette ring and the albedo gate limit merging: measured 15%
    assert 0.05 < res.fraction < 0.25


def test_more_surfels_at_detail():
    """A plane with a bump: the bump keeps finer surfels than the flat surround."""
    sc = bump_scene(64)
    nm = NormalMap(sc.normals, sc.mask, "exact")
    res = simplify_surfels(sc.depth, sc.mask, nm, sc.albedo, sc.camera, SimplifyConfig())
    uv, _, _ = sc.camera.project(res.surfels.positions)
    r = np.hypot(uv[:, 0] - 31.5, uv[:, 1] - 31.5)
    # mean block area (pixels per surfel) near the bump (within 10 px) vs far (> 20 px)
    area = 4.0**res.level
    assert area[r < 10].mean() * 3 < area[r > 20].mean()


@pytest.mark.parametrize("levels, max_angle", [(2, 1.0), (3, 2.0)])
def test_kernel_matches_reference(levels, max_angle):
    sc = bump_scene(20)  # 20 = 2 * 8 + 4: partial top blocks at the borders
    mask = sc.mask.copy()
    mask[13:, :3] = False
    nm = NormalMap(sc.normals, mask, "exact")
    alb = sc.albedo.copy()
    alb[:6, 10:] = 0.9  # an albedo edge
    # an error bound, not a target: a target's threshold is one block's float32 error, a tie
    # the float64 reference may break the other way
    cfg = SimplifyConfig(target_fraction=None, max_angle_deg=max_angle, levels=levels)
    res = simplify_surfels(sc.depth, mask, nm, alb, sc.camera, cfg)
    want = ref.simplify_reference(
        sc.depth,
        mask,
        sc.normals,
        alb,
        sc.camera.K,
        levels,
        max_angle,
        cfg.max_plane_px,
        cfg.max_albedo,
    )
    m = len(want)
    assert res.level[:m].tolist() == [w[0] for w in want]
    assert (res.level > 0).sum() >= 4  # the case merges something
    kinv = np.linalg.inv(sc.camera.K)
    for k, (lv, bi, bj, st) in enumerate(want):
        if lv == 0:
            p = sc.depth[bi, bj] * (kinv @ [bj, bi, 1.0])
            n = sc.normals[bi, bj]
            # a pixel's ellipse is the one make_surfels gives it; float32 chords: 1e-6 m
            a, b = ref.pixel_ellipse_reference(sc.depth, mask, bi, bj, n, kinv)[:2]
            np.testing.assert_allclose(res.surfels.axes[k], [a, b], atol=1e-6)
        else:
            p, n = st["p"], st["n"]
        # camera R = I, t = 0: world = camera; float32 sums of ~2 m: 1e-6 m
        np.testing.assert_allclose(res.surfels.positions[k], p, atol=2e-6)
        np.testing.assert_allclose(res.surfels.normals[k], n, atol=2e-6)
    # then the contour surfels, row-major, as make_surfels makes them
    whole = ref.surfels_reference(sc.depth, mask, sc.normals, alb, sc.camera.K, np.eye(3), 0.0)
    n_pix = int(mask.sum())
    assert np.all(res.level[m:] == -1) and len(res.level) - m == len(whole[0]) - n_pix > 0
    np.testing.assert_allclose(res.surfels.positions[m:], whole[0][n_pix:], atol=2e-6)
    np.testing.assert_allclose(res.surfels.axes[m:], whole[4][n_pix:], atol=1e-6)


@pytest.mark.parametrize("method", ["quadtree", "quadric"])
def test_simplified_render_quality(sphere, method):
    sc, nm = sphere
    lights = scene_lights()
    gt = gt_image(sc, lights)
    res = simplify_surfels(
        sc.depth, sc.mask, nm, sc.albedo, sc.camera, SimplifyConfig(method=method)
    )
    assert 0.25 <= res.fraction <= 0.35
    for mode in ("disc", "ewa"):
        r = render_surfels(
            res.surfels, sc.camera, lights, MATERIAL, AMBIENT, RenderConfig(mode=mode)
        )
        # measured: none (quadric: 5 pixels in disc mode before the pixels in no triangle
        # kept their own surfels)
        assert (sc.mask & ~r.mask).sum() <= 0.0015 * sc.mask.sum()
        # measured: quadtree disc 34.2, ewa 45.6 dB (all surfels: 50.7, 50.5); quadric disc
        # 30.8, ewa 34.5 dB (irregular triangles' circumradii make big overlapping discs).
        # Merged discs are flat: one normal over up to 8x8 pixels, which EWA's blend smooths
        bound = {("quadtree", "disc"): 33.0, ("quadtree", "ewa"): 42.0}.get((method, mode), 28.0)
        assert psnr(r.image, gt, sc.mask) >= bound
    # all but the contour surfels (edge-on to the camera) face it
    to_cam = sc.camera.center - res.surfels.positions
    facing = np.einsum("ij,ij->i", res.surfels.normals, to_cam) > 0
    assert np.all(facing == (res.level >= 0))


def test_empty_mask_gives_zero_surfels():
    cam, depth, mask, nm = _front_plane(16)
    none = np.zeros_like(mask)
    res = simplify_surfels(depth, none, NormalMap(nm.normals, none, "x"), None, cam)
    assert len(res.surfels) == 0 and res.n_pixels == 0 and res.fraction == 1.0


def test_bad_config_rejected():
    with pytest.raises(ValueError, match="levels"):
        SimplifyConfig(levels=4)
    with pytest.raises(ValueError, match="target_fraction"):
        SimplifyConfig(target_fraction=0.0)
    with pytest.raises(ValueError, match="quadric method needs a target"):
        SimplifyConfig(method="quadric", target_fraction=None)
    with pytest.raises(ValueError, match="method"):
        SimplifyConfig(method="voxel")
    cam, depth, mask, nm = _front_plane(16)
    with pytest.raises(ValueError, match="camera: expected the size"):
        simplify_surfels(depth, mask, nm, None, cam.scaled(0.5))
    with pytest.raises(TypeError, match="SimplifyConfig"):
        simplify_surfels(depth, mask, nm, None, cam, cfg=0.3)
