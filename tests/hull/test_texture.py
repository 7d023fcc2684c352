"""View-dependent texture of the visual hull: kernel vs loop reference, analytic colours."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.hull import _reference as ref
from hullsplat.hull.camera import Camera
from hullsplat.hull.texture import TextureConfig, point_reference_depths, reference_depths, texture
from hullsplat.hull.viewmaps import ViewMaps, compute_view_maps
from hullsplat.hull.visual_hull import HullConfig, hull_depth, prepare_frame

C = np.zeros(3)
R = 0.5


def ring(n, size=64, radius=2.5):
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        eye = [radius * np.sin(a), 0.5 * (1 if k % 2 else -1), radius * np.cos(a)]
        cams.append(Camera.look_at(eye, [0, 0, 0], width=size, height=size, fov_y_deg=40))
    return cams


def surface_colour(points):
    """A smooth colour field on the sphere (linear RGB in 0..1)."""
    p = np.asarray(points)
    return np.stack(
        [
            0.5 + 0.5 * np.sin(4 * p[..., 0]),
            0.5 + 0.5 * np.sin(4 * p[..., 1]),
            0.5 + 0.5 * np.cos(4 * p[..., 2]),
        ],
        axis=-1,
    )


def render(cam):
    """Exact mask and image of the coloured sphere (colour at each pixel centre's hit)."""
    depth = ref.ellipsoid_hits(cam, [C], [[R] * 3])
    o, d = cam.pixel_rays()
    pts = o + d * (depth / (d @ cam.R[2]))[..., None]
    hit = np.isfinite(depth)
    img = np.where(hit[..., None], surface_colour(np.nan_to_num(pts)), 0.0).astype(np.float32)
    return hit.astype(np.float32), img, pts


def scene(n=8, size=64):
    cams = ring(n, size)
    masks, images = zip(*[render(c)[:2] for c in cams], strict=True)
    return cams, list(masks), list(images)


def test_texture_matches_loop_reference():
    cams, masks, images = scene(6, 48)
    frame = prepare_frame(cams, masks)
    virtual = Camera.look_at([1.5, 1.0, 2.0], [0, 0, 0], width=40, height=40, fov_y_deg=40)
    cfg = TextureConfig(blend_cameras=2, visibility_scale=0.5)
    hd = hull_depth(frame, virtual)
    tex = texture(frame, images, hd, cfg)
    vis = [(r.depth, r.camera) for r in reference_depths(frame, 0.5)]
    color, seen = ref.texture_loop(hd.depth, virtual, cams, images, vis, 2, 0.02)
    np.testing.assert_array_equal(tex.seen_by, seen)
    # float32 images and float64 loop arithmetic: 1e-5 is float32 rounding of values <= 1
    np.testing.assert_allclose(tex.color, color, atol=1e-5)
    assert (tex.seen_by[hd.mask] > 0).mean() > 0.9
    # the colour alone: the cameras nearest in angle until three see the point, same colour
    alone = texture(frame, images, hd, cfg, seen=False)
    assert alone.seen_by is None
    np.testing.assert_array_equal(alone.color, tex.color)


def test_texture_of_a_coloured_sphere():
    cams, masks, images = scene(8, 96)
    virtual = Camera.look_at([1.5, 1.0, 2.0], [0, 0, 0], width=96, height=96, fov_y_deg=40)
    vm = compute_view_maps(cams, masks, images, virtual)
    assert isinstance(vm, ViewMaps)
    assert vm.color.dtype == np.float32 and vm.color.shape == (96, 96, 3)
    _, _, pts = render(virtual)
    truth = surface_colour(pts)
    ok = vm.mask & np.isfinite(pts[..., 0])
    err = np.abs(vm.color[ok] - truth[ok]).mean(axis=1)
    # measured mean 0.013 at 128 px: the hull stands a little off the sphere, so colours
    # are fetched a little off the true point; 0.03 leaves room at 96 px
    assert err.mean() < 0.03
    assert np.all(vm.color[~vm.mask] == 0)
    # each surface point is seen by the cameras in front of it: two to four of eight
    n = vm.n_seen[vm.mask]
    assert 2.0 <= n.mean() <= 4.5
    assert vm.seen_by_camera(0).sum() > 0


def test_virtual_camera_at_a_reference_camera_reproduces_its_image():
    cams, masks, images = scene(8, 64)
    vm = compute_view_maps(cams, masks, images, cams[3])
    sil = masks[3] >= 0.5
    inner = (
        sil & np.roll(sil, 1, 0) & np.roll(sil, -1, 0) & np.roll(sil, 1, 1) & np.roll(sil, -1, 1)
    )
    assert vm.seen_by_camera(3)[inner].all()
    # the camera with zero angle takes all the weight: its own pixels, to float32 rounding
    np.testing.assert_allclose(vm.color[inner], images[3][inner], atol=1e-5)


def test_occluded_points_fall_back_to_the_nearest_camera():
    cams, masks, images = scene(4, 48)
    frame = prepare_frame(cams, masks)
    virtual = Camera.look_at([0.0, 3.0, 0.01], [0, 0, 0], width=32, height=32, fov_y_deg=40)
    hd = hull_depth(frame, virtual)
    # seen from above, the hull's top lies a little behind what the four side cameras' own
    # hull depths hold; with no tolerance the test rejects it, so many points are seen by
    # nobody (measured: 95 of 196) and must still get a colour
    tex = texture(frame, images, hd, TextureConfig(visibility_tolerance=0.0, blend_cameras=1))
    nobody = hd.mask & (tex.seen_by == 0)
    assert nobody.sum() > 20
    assert np.all(tex.color[hd.mask].max(axis=1) > 0)  # every hull pixel got a colour
    vis = [(r.depth, r.camera) for r in reference_depths(frame, 0.5)]
    color, _ = ref.texture_loop(hd.depth, virtual, cams, images, vis, 1, 0.0)
    np.testing.assert_allclose(tex.color[nobody], color[nobody], atol=1e-5)


def test_texture_bad_input():
    cams, masks, images = scene(4, 32)
    frame = prepare_frame(cams, masks)
    hd = hull_depth(frame, cams[0])
    with pytest.raises(ValueError, match="images: expected 4 images to match 4 cameras, got 3"):
        texture(frame, images[:3], hd)
    bad = list(images)
    bad[1] = np.zeros((32, 31, 3), np.float32)
    with pytest.raises(ValueError, match=r"images\[1\]: expected shape \(32, 32, 3\)"):
        texture(frame, bad, hd)
    with pytest.raises(ValueError, match="visibility_scale"):
        TextureConfig(visibility_scale=0.0)
    with pytest.raises(TypeError, match="hull"):
        texture(frame, images, hd.depth)


def test_reference_depths_are_cached_per_frame():
    cams, masks, _ = scene(4, 32)
    frame = prepare_frame(cams, masks, HullConfig())
    a = reference_depths(frame, 0.5)
    b = reference_depths(frame, 0.5)
    assert a is b and len(a) == 4
    assert a[0].depth.shape == (16, 16)
    # each camera's own hull mask lies within its silhouette (at half resolution)
    assert a[0].mask.sum() > 0


def test_point_zbuffer_matches_reference():
    from hullsplat.hull import _kernels

    rng = np.random.default_rng(7)
    cam = Camera.look_at([0.3, 0.2, 3.0], [0, 0, 0], width=37, height=29, fov_y_deg=45)
    pts = rng.normal(size=(4000, 3)) * 0.6
    pts[:50] = cam.center + [0, 0, 0.5]  # some behind or at the camera: skipped
    nrm = rng.normal(size=pts.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)  # about half face away: skipped
    zb = np.full((29, 37), np.nan, np.float32)
    _kernels.zbuffer_points(pts, nrm, cam.center, cam.P, zb)
    expected = ref.zbuffer_points_reference(pts, nrm, cam.center, cam.P, (29, 37))
    assert np.isfinite(expected).sum() > 100
    np.testing.assert_array_equal(np.isnan(zb), np.isnan(expected))
    # both keep the same float64 depth, rounded to float32 once
    np.testing.assert_array_equal(zb[np.isfinite(zb)], expected[np.isfinite(expected)])


def test_point_visibility_agrees_with_hull_visibility_on_a_sphere():
    cams, masks, images = scene(8, 64)
    frame = prepare_frame(cams, masks)
    virtual = Camera.look_at([1.5, 1.0, 2.0], [0, 0, 0], width=64, height=64, fov_y_deg=40)
    hd = hull_depth(frame, virtual)
    # exact sphere normals in the virtual camera's space (what estimate_normals would give)
    p_cam = virtual.camera_rays() * np.nan_to_num(hd.depth)[..., None]
    c_cam = virtual.world_to_camera(np.array([C], float))[0]
    normals = (p_cam - c_cam) / np.linalg.norm(p_cam - c_cam, axis=-1, keepdims=True)
    exact = texture(frame, images, hd, TextureConfig(visibility_scale=0.5))
    cfg = TextureConfig(visibility="points", visibility_scale=0.5)
    fast = texture(frame, images, hd, cfg, normals=normals)
    m = hd.mask
    err = np.abs(fast.color - exact.color).max(axis=-1)[m]
    # On a convex object the point z-buffers miss no occluder, so the two agree but at the
    # rim, where a 32x32 z-buffer of 890 points is ragged: measured 91% of the pixels within
    # 0.02 of the exact texture (median 0); 85% leaves room for the rim, not for a wrong test.
    assert (err < 0.02).mean() >= 0.85 and np.median(err) < 1e-3
    with pytest.raises(ValueError, match="visibility: expected"):
        TextureConfig(visibility="rays")
    with pytest.raises(ValueError, match="normals: visibility='points' needs"):
        texture(frame, images, hd, cfg)


def test_pooled_visibility_maps_match_the_reference():
    from hullsplat.hull import _kernels as K

    rng = np.random.default_rng(3)
    maps = [rng.uniform(1.0, 3.0, (h, w)).astype(np.float32) for h, w in ((5, 7), (1, 4), (6, 1))]
    for m in maps:
        m[rng.random(m.shape) < 0.4] = np.nan  # holes: the pooled map must skip NaN taps
    # sparse maps (a z-buffer of few points) are pooled only around their finite entries
    sparse = np.full((9, 8), np.nan, np.float32)
    sparse[3, 2], sparse[5, 6] = 1.5, 2.5
    corner = np.full((4, 5), np.nan, np.float32)
    corner[3, 4] = 1.0
    maps += [sparse, corner, np.full((3, 3), np.nan, np.float32)]
    hw = np.array([m.shape for m in maps], np.int64)
    off = np.concatenate([[0], np.cumsum(hw[:, 0] * hw[:, 1])[:-1]]).astype(np.int64)
    sizes = (hw[:, 0] + 1) * (hw[:, 1] + 1)
    out_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    out = np.empty(int(sizes.sum()), np.float32)
    K.pool_visibility(np.concatenate([m.ravel() for m in maps]), off, hw, out, out_off)
    for m, o, (h, w) in zip(maps, out_off, hw, strict=True):
        got = out[o : o + (h + 1) * (w + 1)].reshape(h + 1, w + 1)
        np.testing.assert_array_equal(got, ref.pool_visibility_reference(m))


def test_point_reference_depths_match_the_point_zbuffer_reference():
    cams, masks, images = scene(8, 64)
    frame = prepare_frame(cams, masks)
    virtual = Camera.look_at([1.5, 1.0, 2.0], [0, 0, 0], width=64, height=64, fov_y_deg=40)
    hd = hull_depth(frame, virtual)
    rng = np.random.default_rng(5)
    normals = rng.normal(size=(64, 64, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    maps = point_reference_depths(frame, hd, normals, scale=0.5)
    # the same points and world normals, back-projected in numpy
    v, u = np.nonzero(hd.mask)
    p_cam = virtual.camera_rays()[v, u] * hd.depth[v, u, None].astype(np.float64)
    points = (p_cam - np.asarray(virtual.t).reshape(3)) @ np.asarray(virtual.R)
    n_world = normals[v, u].astype(np.float64) @ np.asarray(virtual.R)
    agree = []
    for m in maps:
        c = m.camera
        expected = ref.zbuffer_points_reference(points, n_world, c.center, c.P, m.depth.shape)
        both = np.isfinite(expected) & np.isfinite(m.depth)
        # the kernel back-projects in its own order of float64 operations: a point right on
        # a pixel boundary may round to the neighbour, so a few pixels may differ; where both
        # hold a depth it is the same to float32 precision
        agree.append((np.isfinite(expected) == np.isfinite(m.depth)).mean())
        np.testing.assert_allclose(m.depth[both], expected[both], rtol=1e-5)
    assert np.isfinite(maps[0].depth).sum() > 50
    assert min(agree) > 0.99
