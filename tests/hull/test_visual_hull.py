"""The image-based visual hull against a dense-sampling reference, analytic shapes, real data."""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from hullsplat.hull import _kernels as K
from hullsplat.hull import _reference as ref
from hullsplat.hull.camera import Camera
from hullsplat.hull.visual_hull import HullConfig, HullWarning, hull_depth, prepare_frame

SIZE = 96
SPHERE_C = np.zeros(3)
SPHERE_R = 0.5


def ring(n, radius=2.5, size=SIZE, fov=40.0, height=0.5, target=(0.0, 0.0, 0.0), arc=360.0):
    """n cameras around the origin (alternately above and below), looking at ``target``."""
    cams = []
    for k in range(n):
        a = np.radians(arc) * k / n
        eye = [radius * np.sin(a), height * (1 if k % 2 else -1), radius * np.cos(a)]
        cams.append(Camera.look_at(eye, target, width=size, height=size, fov_y_deg=fov))
    return cams


def sphere_masks(cams, centre=SPHERE_C, radius=SPHERE_R):
    return [
        np.isfinite(ref.ellipsoid_hits(c, [centre], [[radius] * 3])).astype(np.float32)
        for c in cams
    ]


def box_corners(half=(0.35, 0.25, 0.3)):
    h = np.asarray(half)
    return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h


def box_masks(cams, corners):
    """Exact binary masks of a box: pixel centres inside its projected convex outline."""
    out = []
    for c in cams:
        uv, _, valid = c.project(corners)
        assert valid.all()
        poly = K.convex_hull_2d(np.ascontiguousarray(uv, dtype=np.float64))
        ys, xs = np.mgrid[0 : c.height, 0 : c.width].astype(np.float64)
        inside = np.ones(xs.shape, bool)
        for k in range(len(poly)):
            p0, p1 = poly[k], poly[(k + 1) % len(poly)]
            # counter-clockwise in (x, y) with y down: inside is cross >= 0
            inside &= (p1[0] - p0[0]) * (ys - p0[1]) - (p1[1] - p0[1]) * (xs - p0[0]) >= 0
        out.append(inside.astype(np.float32))
    return out


def virtual_cam(size=SIZE):
    return Camera.look_at([1.5, 1.0, 2.0], [0, 0, 0], width=size, height=size, fov_y_deg=40)


def _compare_with_reference(cams, masks, virtual, cfg, n_pixels=500, seed=0):
    """Kernel depth vs the dense reference on random pixels; returns per-pixel diffs."""
    frame = prepare_frame(cams, masks, cfg)
    hd = hull_depth(frame, virtual)
    rng = np.random.default_rng(seed)
    # most pixels from the hull's bounding rectangle (grown by 3 px), the rest anywhere
    hy, hx = np.nonzero(hd.mask)
    near_box = np.zeros(hd.mask.shape, bool)
    near_box[max(hy.min() - 3, 0) : hy.max() + 4, max(hx.min() - 3, 0) : hx.max() + 4] = True
    ys_in, xs_in = np.nonzero(near_box)
    ys_all, xs_all = np.nonzero(~near_box)
    a = rng.choice(len(ys_in), min(len(ys_in), 4 * n_pixels // 5), replace=False)
    b = rng.choice(len(ys_all), min(len(ys_all), n_pixels // 5), replace=False)
    ys = np.concatenate([ys_in[a], ys_all[b]])
    xs = np.concatenate([xs_in[a], xs_all[b]])
    pix = np.stack([xs, ys], axis=1).astype(np.float64)
    policies = ["empty" if c else "unknown" for c in frame.carve_outside]
    model = "linear" if cfg.subpixel else "pixel"
    near, far, n = 1.0, 5.0, 4000
    kw = dict(model=model, outside=policies, min_views=cfg.min_views, box=frame.box)
    d_ref = ref.hull_depth_dense(cams, masks, virtual, pix, near, far, n_samples=n, **kw)
    d_k = hd.depth[ys, xs].astype(np.float64)
    return pix, d_k, d_ref, (far - near) / (n - 1), kw, virtual


def _check_against_reference(cams, masks, cfg):
    virtual = virtual_cam()
    pix, d_k, d_ref, step, kw, _ = _compare_with_reference(cams, masks, virtual, cfg)
    hit_k, hit_r = np.isfinite(d_k), np.isfinite(d_ref)
    assert hit_k.sum() > 100  # the comparison covers the object
    # the reference samples every 1 mm, so it can only miss slivers thinner than that: any
    # pixel where the two disagree must be such a sliver, which a local 100x finer
    # sampling around the kernel's depth finds
    footprint = d_k / virtual.fx  # metres per pixel at the surface
    both = hit_k & hit_r
    # sampling finds the first inside sample at or after the exact entry; 1e-5 m is the
    # float32 rounding of the kernel's depth
    assert np.all(d_k[both] <= d_ref[both] + 1e-5)
    far_off = both & (d_ref - d_k > 0.5 * footprint)
    suspicious = np.flatnonzero(far_off | (hit_k & ~hit_r))
    assert not np.any(hit_r & ~hit_k), "the kernel misses hull points the reference finds"
    assert len(suspicious) <= 0.05 * hit_k.sum()
    for k in suspicious:
        fine = ref.hull_depth_dense(
            cams, masks, virtual, pix[k : k + 1], d_k[k] - 2e-4, d_k[k] + 2e-4, n_samples=4001, **kw
        )
        # 1e-5 m: float32 rounding of the kernel depth, plus the fine step (1e-7 m)
        assert np.isfinite(fine[0]) and abs(fine[0] - d_k[k]) <= 1e-5


@pytest.mark.parametrize("subpixel", [True, False])
def test_sphere_depth_matches_dense_reference(subpixel):
    cams = ring(8)
    _check_against_reference(cams, sphere_masks(cams), HullConfig(subpixel=subpixel))


def test_box_depth_matches_dense_reference():
    cams = ring(6)
    _check_against_reference(cams, box_masks(cams, box_corners()), HullConfig())


def test_soft_masks_match_dense_reference():
    cams = ring(8)
    masks = [ref.supersampled_mask(c, [SPHERE_C], [[SPHERE_R] * 3], factor=3) for c in cams]
    assert any(((m > 0) & (m < 1)).any() for m in masks)
    _check_against_reference(cams, masks, HullConfig(subpixel=True))


def two_rings(n, elevation=35.0, radius=2.5, size=128):
    """n cameras around the origin, alternately ``elevation`` degrees above and below."""
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        e = np.radians(elevation * (1 if k % 2 else -1))
        eye = [radius * np.cos(e) * np.sin(a), radius * np.sin(e), radius * np.cos(e) * np.cos(a)]
        cams.append(Camera.look_at(eye, [0, 0, 0], width=size, height=size, fov_y_deg=40))
    return cams


def _relative_depth_error(cams):
    virtual = virtual_cam(128)
    hd = hull_depth(prepare_frame(cams, sphere_masks(cams), HullConfig()), virtual)
    true = ref.ellipsoid_hits(virtual, [SPHERE_C], [[SPHERE_R] * 3])
    sees = np.isfinite(true)
    assert hd.mask[sees].all()  # every pixel that sees the sphere sees the hull
    rel = np.abs(hd.depth - true) / true
    # how squarely the pixel sees the sphere: cos of the angle between ray and normal
    o, d = virtual.pixel_rays()
    pts = o + d * (true / (d @ virtual.R[2]))[..., None]
    cos_incidence = -np.einsum("ijk,ijk->ij", (pts - SPHERE_C) / SPHERE_R, d)
    return rel[sees], rel[sees & (cos_incidence > 0.5)]


def test_convex_object_seen_by_eight_cameras_within_one_percent():
    rel, _ = _relative_depth_error(ring(8, size=128))
    # measured median 0.23 %, 90th percentile 0.94 %; the worst pixels are at grazing rims,
    # where the hull's corners between the eight cones stand off the sphere along the ray
    assert np.median(rel) < 0.005
    assert np.percentile(rel, 90) < 0.01


def test_convex_object_seen_by_ten_spread_cameras_within_one_percent_everywhere_it_faces():
    _, rel_facing = _relative_depth_error(two_rings(10))
    # pixels whose ray meets the sphere within 60 degrees of its normal: measured max 0.81 %
    assert rel_facing.max() < 0.01


def test_contours_are_oriented_with_the_inside_on_the_left():
    rng = np.random.default_rng(3)
    mask = (rng.random((20, 24)) < 0.5).astype(np.float32)
    mask[5:15, 6:18] = 1.0
    for fn, model in ((K.contour_linear, "linear"), (K.contour_pixel, "pixel")):
        verts, edges, _ = fn(mask, 0.5)
        a = verts[edges[:, 0]]
        b = verts[edges[:, 1]]
        mid = 0.5 * (a + b)
        t = b - a
        left = np.stack([-t[:, 1], t[:, 0]], axis=1)  # cross(t, left) > 0 in image coordinates
        left /= np.linalg.norm(left, axis=1, keepdims=True)
        # 1e-3 px off the edge: well inside the neighbouring cells for this mask
        ins = ref.inside_silhouette(mask, *(mid + 1e-3 * left).T, model, 0.5)
        out = ref.inside_silhouette(mask, *(mid - 1e-3 * left).T, model, 0.5)
        assert ins.all() and not out.any()
        slots, is_edge = K.chain_loops(verts, edges)
        assert is_edge.sum() == len(edges)
        # each loop closes on its first vertex
        ends = np.flatnonzero(~is_edge)
        starts = np.concatenate([[0], ends[:-1] + 1])
        np.testing.assert_array_equal(slots[starts], slots[ends])


@pytest.mark.parametrize("model", ["linear", "pixel"])
def test_straight_runs_merge_into_single_edges_as_the_reference_does(model):
    rng = np.random.default_rng(3)
    mask = np.zeros((60, 72), np.float32)
    mask[8:30, 10:50] = 1.0  # straight rows and columns
    yy, xx = np.mgrid[:60, :72]
    mask[((yy - 40) / 14.0) ** 2 + ((xx - 36) / 22.0) ** 2 <= 1.0] = 1.0  # other slopes
    mask[np.abs((yy - 20) - (xx - 55)) <= 3] = 1.0  # a 45-degree band
    mask[50:53, 60:63] = 1.0  # a second loop
    mask[44, 30] = 0.0  # a hole
    fn = K.contour_linear if model == "linear" else K.contour_pixel
    verts, edges, _ = fn(mask, 0.5)
    slots, is_edge = K.chain_loops(verts, edges)
    got_s, got_e = K.merge_collinear(slots, is_edge)
    want_s, want_e = ref.merge_collinear_reference(slots, is_edge)
    np.testing.assert_array_equal(got_e, want_e)
    np.testing.assert_array_equal(got_s, want_s)
    assert (~got_e).sum() == (~is_edge).sum()  # as many loops
    # most vertices sat in straight runs (measured: a third of the edges left of the
    # isoline, whose diagonals are straight too; 200 of 338 of the pixel squares' outline)
    assert got_e.sum() < (0.5 if model == "linear" else 0.7) * is_edge.sum()
    # the same outline: every vertex dropped lies on an edge of the merged loops
    a, b = got_s[:-1][got_e[:-1]], got_s[1:][got_e[:-1]]
    dropped = {tuple(p) for p in slots} - {tuple(p) for p in got_s}
    for p in rng.permutation(np.array(sorted(dropped)))[:200]:
        t = b - a
        cross = t[:, 0] * (p[1] - a[:, 1]) - t[:, 1] * (p[0] - a[:, 0])
        along = ((p - a) * t).sum(axis=1) / (t * t).sum(axis=1)
        assert np.any((np.abs(cross) < 1e-12) & (along > 0) & (along < 1))
    # a soft mask's isoline is rarely straight: the kernel keeps what is not exactly so
    soft = np.clip(mask + rng.uniform(-0.2, 0.2, mask.shape).astype(np.float32), 0, 1)
    verts, edges, _ = K.contour_linear(soft, 0.5)
    slots, is_edge = K.chain_loops(verts, edges)
    got_s, got_e = K.merge_collinear(slots, is_edge)
    want_s, want_e = ref.merge_collinear_reference(slots, is_edge)
    np.testing.assert_array_equal(got_s, want_s)
    np.testing.assert_array_equal(got_e, want_e)


def test_merged_contours_give_the_hull_of_the_unmerged_ones(monkeypatch):
    import hullsplat.hull.visual_hull as vh

    parts = ref.humanoid_ellipsoids()
    cams = [
        Camera.look_at(
            [3.0 * np.sin(a), 1.0 + 0.6 * (k % 2), 3.0 * np.cos(a)],
            [0, 0.9, 0],
            width=160,
            height=160,
            fov_y_deg=40,
        )
        for k, a in enumerate(np.linspace(0, 2 * np.pi, 8, endpoint=False))
    ]
    masks = [ref.ellipsoid_outline_masks(c, *parts, factor=1) > 0.5 for c in cams]
    virtual = Camera.look_at([1.1, 1.3, 3.0], [0, 0.9, 0], width=192, height=192, fov_y_deg=40)
    merged = prepare_frame(cams, masks)
    got = hull_depth(merged, virtual)

    monkeypatch.setattr(vh, "_MERGE", False)
    whole = prepare_frame(cams, masks)
    want = hull_depth(whole, virtual)
    assert sum(len(s) for s in merged.slots) < 0.5 * sum(len(s) for s in whole.slots)
    np.testing.assert_array_equal(got.mask, want.mask)
    # the crossings of one line computed from other points on it: float32 rounding (the
    # demo frame's largest difference was 1.4e-7 of the depth)
    np.testing.assert_allclose(got.depth[got.mask], want.depth[want.mask], rtol=1e-6)


def test_bounding_polyhedron_of_a_cube_cut_by_a_plane():
    box = np.array([0.0, 1.0, 0.0, 1.0, 0.0, 1.0])
    verts = K.clip_polyhedron(box, np.array([[-1.0, -1.0, -1.0, 1.5]]))  # x + y + z <= 1.5
    assert len(verts) == 10  # the 4 corners below the plane and 6 points on cut edges
    assert np.all(verts.sum(axis=1) <= 1.5 + 1e-12)
    assert K.clip_polyhedron(box, np.array([[1.0, 0.0, 0.0, -2.0]])).shape == (0, 3)


def test_argsort_lex_is_numpys_stable_lexsort():
    from hullsplat.hull._kernels.polyhedra import argsort_lex

    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 3, 7, 16, 33, 100):
        for ties in (False, True):
            # integer keys: many ties, where a sort that is not stable would show
            major = rng.integers(0, 4, n).astype(float) if ties else rng.normal(size=n)
            minor = rng.integers(0, 3, n).astype(float) if ties else rng.normal(size=n)
            np.testing.assert_array_equal(argsort_lex(major, minor), np.lexsort((minor, major)))


@pytest.mark.parametrize("grid", [True, False])
def test_convex_hull_kernel_matches_the_reference(grid):
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = int(rng.integers(1, 40))
        # integer grids give repeats and collinear points, the cases a hull gets wrong
        pts = rng.integers(0, 6, (n, 2)).astype(float) if grid else rng.normal(size=(n, 2))
        np.testing.assert_array_equal(K.convex_hull_2d(pts), ref.convex_hull_2d_reference(pts))


# --------------------------------------------------------------------- outside the image
def test_a_camera_that_sees_part_of_the_object_does_not_carve_the_rest():
    cams = ring(8)
    close = Camera.look_at([0.0, 1.2, 0.9], [0.0, 0.3, 0.0], width=SIZE, height=SIZE, fov_y_deg=25)
    masks = sphere_masks(cams + [close])
    crop = masks[-1]
    assert crop[0].any() or crop[-1].any() or crop[:, 0].any() or crop[:, -1].any()
    virtual = virtual_cam()
    base = hull_depth(prepare_frame(cams, masks[:-1], HullConfig()), virtual)
    unk = hull_depth(prepare_frame(cams + [close], masks, HullConfig()), virtual)
    emp = hull_depth(prepare_frame(cams + [close], masks, HullConfig(outside="empty")), virtual)
    iou_unknown = (unk.mask & base.mask).sum() / (unk.mask | base.mask).sum()
    iou_empty = (emp.mask & base.mask).sum() / (emp.mask | base.mask).sum()
    # measured: 1.0 and about 0.3; 0.98 allows the close camera's own small carving
    assert iou_unknown >= 0.98
    assert iou_empty < 0.8


# --------------------------------------------------------------------------- bad input
def test_masks_and_cameras_of_different_counts():
    cams = ring(4)
    with pytest.raises(ValueError, match="masks: expected 4 masks to match 4 cameras, got 3"):
        prepare_frame(cams, sphere_masks(cams)[:3])


def test_mask_of_the_wrong_size():
    cams = ring(4)
    masks = sphere_masks(cams)
    masks[2] = np.zeros((SIZE, SIZE + 1), np.float32)
    with pytest.raises(ValueError, match=r"masks\[2\]: expected shape \(96, 96\)"):
        prepare_frame(cams, masks)


@pytest.mark.parametrize("dtype", [np.bool_, np.uint8, np.uint16, np.int32, np.float32, np.float64])
def test_unit_mask_matches_reference(dtype):
    rng = np.random.default_rng(7)
    top = {np.bool_: 2, np.uint8: 256, np.uint16: 65536, np.int32: 2}.get(dtype)
    if top is None:
        src = rng.random((40, 56)).astype(dtype)
    else:
        src = rng.integers(0, top, (40, 56)).astype(dtype)
    src[:3] = 0  # rows and columns outside the box
    src[:, -5:] = 0
    scale = {np.uint8: 1 / 255, np.uint16: 1 / 65535}.get(dtype, 1.0)
    for thr in (0.5, 0.3):
        out = np.empty(src.shape, np.float32)
        *box, n_bad = K.unit_mask(src, scale, thr, out)
        want, want_box, want_bad = ref.unit_mask_reference(src, scale, thr)
        np.testing.assert_array_equal(out, want)
        assert tuple(box) == want_box and n_bad == want_bad == 0
        assert tuple(box) == tuple(K.mask_bbox(out, thr))
    if np.issubdtype(dtype, np.floating):
        src[5, 7], src[9, 2] = np.nan, np.inf
        out = np.empty(src.shape, np.float32)
        *box, n_bad = K.unit_mask(src, scale, 0.5, out)
        want, want_box, want_bad = ref.unit_mask_reference(src, scale, 0.5)
        assert n_bad == want_bad == 2 and tuple(box) == want_box
    empty = np.zeros((6, 9), dtype)
    assert K.unit_mask(empty, scale, 0.5, np.empty((6, 9), np.float32)) == (6, -1, 9, -1, 0)


@pytest.mark.parametrize("shape", [(40, 56), (9, 8)])
def test_bool_unit_mask_matches_reference(shape):
    rng = np.random.default_rng(11)
    src = rng.random(shape) < 0.2
    src[:2] = False  # rows and columns outside the box
    src[:, -3:] = False
    one = np.zeros(shape, bool)
    one[4, 5] = True
    for mask in (src, one, np.zeros(shape, bool), np.ones(shape, bool)):
        out = np.full(shape, np.nan, np.float32)  # every value written
        box = K.unit_mask_bool(mask.view(np.uint8), out)
        want, want_box, _ = ref.unit_mask_reference(mask, 1.0, 0.5)
        np.testing.assert_array_equal(out, want)
        assert tuple(box) == want_box


def test_mask_with_nan_names_the_mask():
    cams = ring(4)
    masks = sphere_masks(cams)
    masks[3] = masks[3].copy()
    masks[3][5, 7] = np.nan
    with pytest.raises(ValueError, match=r"masks\[3\]: expected finite mask values"):
        prepare_frame(cams, masks)


def test_empty_mask_in_every_view_gives_an_empty_hull_and_a_warning():
    cams = ring(4)
    masks = [np.zeros((SIZE, SIZE), np.float32) for _ in cams]
    with pytest.warns(HullWarning, match="every silhouette is empty"):
        frame = prepare_frame(cams, masks)
    with pytest.warns(HullWarning, match="empty"):
        hd = hull_depth(frame, virtual_cam())
    assert not hd.mask.any() and np.isnan(hd.depth).all()


def test_all_cameras_on_one_side_of_the_object():
    cams = ring(4, arc=40.0)  # four cameras within 30 degrees
    masks = sphere_masks(cams)
    virtual = Camera.look_at([-2.0, 0.5, -1.5], [0, 0, 0], width=SIZE, height=SIZE, fov_y_deg=40)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hd = hull_depth(prepare_frame(cams, masks), virtual)
    true = ref.ellipsoid_hits(virtual, [SPHERE_C], [[SPHERE_R] * 3])
    sees = np.isfinite(true)
    # the hull holds the object: every ray that meets the sphere meets the hull, and first,
    # up to the silhouettes' discretisation: binary masks lose up to half a pixel (1.2 cm at
    # 2.5 m), and seen from the far side the cones' faces run nearly along the rays, which
    # stretches that to a few centimetres of depth (measured: at most 3.6 cm)
    assert hd.mask[sees].all()
    assert np.all(hd.depth[sees] <= true[sees] + 0.05)
    assert np.median(true[sees] - hd.depth[sees]) > 0.1  # the hull reaches far toward us
    assert np.all(np.isfinite(hd.depth[hd.mask]))


def test_object_behind_a_camera_does_not_change_the_hull():
    cams = ring(8)
    masks = sphere_masks(cams)
    away = Camera.look_at([0.0, 0.0, 2.0], [0.0, 0.0, 5.0], width=SIZE, height=SIZE, fov_y_deg=40)
    empty = np.zeros((SIZE, SIZE), np.float32)
    virtual = virtual_cam()
    base = hull_depth(prepare_frame(cams, masks), virtual)
    more = hull_depth(prepare_frame(cams + [away], masks + [empty]), virtual)
    np.testing.assert_array_equal(base.mask, more.mask)
    np.testing.assert_allclose(base.depth[base.mask], more.depth[more.mask], rtol=1e-6)


def test_nan_in_a_camera_matrix():
    K_nan = np.array([[100.0, 0, 48], [0, 100, 48], [0, 0, 1]])
    K_nan[0, 2] = np.nan
    with pytest.raises(ValueError, match="K"):
        Camera(K_nan, np.eye(3), [0, 0, 3], 96, 96)
    cams = ring(4)
    bad = cams[1]
    duck = SimpleNamespace(K=bad.K, R=bad.R, t=np.array([0.0, np.nan, 2.5]), width=96, height=96)
    with pytest.raises(ValueError, match=r"cameras\[1\]: expected finite t"):
        prepare_frame([cams[0], duck, cams[2], cams[3]], sphere_masks(cams))


def test_virtual_camera_inside_the_hull():
    cams = ring(8)
    frame = prepare_frame(cams, sphere_masks(cams))
    inside = Camera.look_at([0.0, 0.05, 0.1], [0, 0, -1], width=32, height=32, fov_y_deg=60)
    with pytest.warns(HullWarning, match="inside the visual hull"):
        hd = hull_depth(frame, inside)
    assert hd.starts_inside.all()  # every ray starts in the sphere's hull
    assert np.all(hd.depth[hd.mask] < 1e-6)  # ... at the near depth


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="outside"):
        HullConfig(outside="maybe")
    with pytest.raises(ValueError, match="near, far"):
        HullConfig(near=2.0, far=1.0)
    with pytest.raises(ValueError, match="min_views"):
        HullConfig(min_views=0)
    with pytest.raises(ValueError, match="ray_step"):
        HullConfig(ray_step=3)
    with pytest.raises(ValueError, match="ray_step_tolerance_px"):
        HullConfig(ray_step_tolerance_px=float("nan"))


# ------------------------------------------------------------ every other ray (ray_step=2)
@pytest.mark.parametrize("shape", [(7, 9), (8, 8), (33, 20)])
def test_fill_between_rays_matches_reference(shape):
    rng = np.random.default_rng(sum(shape))
    depth = (2.0 + 0.02 * rng.standard_normal(shape)).astype(np.float32)
    depth[rng.random(shape) < 0.15] = np.nan
    starts = rng.random(shape) < 0.1
    grid = np.zeros(shape, bool)
    grid[::2, ::2] = True
    depth[~grid] = np.nan  # as the tracer leaves the rays it skips
    starts[~grid] = False
    d, s, exact = depth.copy(), starts.copy(), np.empty(shape, bool)
    n = K.fill_between_rays(d, s, 0.01, exact)
    want_d, want_s, want_exact = ref.fill_between_rays_reference(depth, starts, 0.01)
    np.testing.assert_array_equal(exact, want_exact)
    assert n == want_exact.sum()
    np.testing.assert_array_equal(d, want_d)  # NaN where both have NaN
    np.testing.assert_array_equal(s, want_s)
    np.testing.assert_array_equal(d[grid], depth[grid])  # traced pixels untouched
    # the noise (1 % of the depth, against a 1 % tolerance) exercises every outcome
    off = ~grid
    assert (off & np.isfinite(d)).any() and exact.any() and (off & ~exact & np.isnan(d)).any()


def test_every_other_ray_matches_every_ray_on_the_humanoid():
    parts = ref.humanoid_ellipsoids()
    cams = [
        Camera.look_at(
            [3.0 * np.sin(a), 1.0 + 0.6 * (k % 2), 3.0 * np.cos(a)],
            [0, 0.9, 0],
            width=192,
            height=192,
            fov_y_deg=40,
        )
        for k, a in enumerate(np.linspace(0, 2 * np.pi, 8, endpoint=False))
    ]
    masks = [ref.ellipsoid_outline_masks(c, *parts, factor=2) for c in cams]
    virtual = Camera.look_at([1.1, 1.3, 3.0], [0, 0.9, 0], width=256, height=256, fov_y_deg=40)
    exact = hull_depth(prepare_frame(cams, masks), virtual)
    cfg = HullConfig(ray_step=2)
    got = hull_depth(prepare_frame(cams, masks, cfg), virtual)
    # the traced grid is the exact hull's
    np.testing.assert_array_equal(got.depth[::2, ::2], exact.depth[::2, ::2])
    # Measured (tolerance 8 footprints): 7 of 7314 hull pixels differ in the mask (slivers
    # between traced rays); depth errors 0 at the median (half the pixels are traced), 1.36
    # footprints at the 99th percentile, 6.4 at most. The bounds leave about 1.5x room.
    n_hull = exact.mask.sum()
    assert (got.mask != exact.mask).sum() <= 0.0015 * n_hull
    both = got.mask & exact.mask
    footprint = exact.depth[both] / virtual.fx
    err = np.abs(got.depth[both] - exact.depth[both]) / footprint
    assert np.median(err) <= 0.05
    assert np.percentile(err, 99) <= 2.0
    assert np.max(err) <= cfg.ray_step_tolerance_px


# ---------------------------------------------------------------------------- real data
def _read_tum_bunny(root, scale):
    import cv2

    cams, masks = [], []
    for k in range(36):
        lines = (root / "calib" / f"{k:04d}.txt").read_text().split("\n")
        P = np.array([[float(v) for v in line.split()] for line in lines[1:4]])
        sil = cv2.imread(str(root / "silhouettes" / f"{k:04d}.png"), cv2.IMREAD_GRAYSCALE)
        H, W = sil.shape
        cam = Camera.from_projection(P, W, H).scaled(scale)
        m = (sil == 0).astype(np.float32)  # 0 (black) is the object
        cams.append(cam)
        masks.append(cv2.resize(m, (cam.width, cam.height), interpolation=cv2.INTER_AREA))
    return cams, masks


@pytest.mark.slow
def test_tum_bunny_leave_one_out_iou(real_data):
    root = real_data / "multiview" / "tum_bunny"
    cams, masks = _read_tum_bunny(root, 0.25)  # 256 x 192: the full figure is in the bench
    ious = []
    for k in range(0, 36, 5):
        others = [i for i in range(36) if i != k]
        frame = prepare_frame([cams[i] for i in others], [masks[i] for i in others])
        hd = hull_depth(frame, cams[k])
        sil = masks[k] >= 0.5
        ious.append((hd.mask & sil).sum() / (hd.mask | sil).sum())
    # the acceptance bound on the mean; measured 0.963 mean, 0.939 worst over all 36
    # at this resolution
    assert np.mean(ious) >= 0.95
    assert np.min(ious) >= 0.92


def test_mask_preparation_is_the_same_on_every_path():
    """Masks of one dtype are prepared together (one size: as (N, H, W) arrays; several:
    as lists), a mixed set one camera at a time: the same frame."""
    cams = ring(6)
    cams.append(Camera.look_at([0.3, 0.4, 2.6], [0, 0, 0], width=88, height=72, fov_y_deg=40))
    masks = [m > 0.5 for m in sphere_masks(cams)]
    virtual = virtual_cam()
    for cs, ms in ((cams[:6], masks[:6]), (cams, masks)):
        together = prepare_frame(cs, ms)
        apart = prepare_frame(cs, [ms[0].astype(np.float32)] + ms[1:])
        for a, b in zip(together.slots, apart.slots, strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(
            hull_depth(together, virtual).depth, hull_depth(apart, virtual).depth
        )


# ----------------------------------------------------------------- lazy point tests
def test_inside_cells_match_reference():
    rng = np.random.default_rng(5)
    # 0.3 has no float32 of its own: the kernel compares against the float32 below it
    for thr in (0.5, 0.25, 0.3, 1.0):
        m = (rng.random((23, 31)) < 0.8).astype(np.float32) * rng.choice([0.6, 1.0], (23, 31))
        m[rng.random(m.shape) < 0.1] = np.float32(0.3)  # values at the threshold are not above
        m[:3] = 0.0  # a box that does not reach the top rows
        out = np.full(m.shape, 7, np.uint8)
        K.inside_cells(m, thr, np.array(K.mask_bbox(m, thr), np.int64), out)
        np.testing.assert_array_equal(out, ref.inside_cells_reference(m, thr))
    empty = np.zeros((5, 6), np.float32)
    out = np.ones((5, 6), np.uint8)
    K.inside_cells(empty, 0.5, np.array(K.mask_bbox(empty, 0.5), np.int64), out)
    assert not out.any()


def _humanoid(n, size):
    parts = ref.humanoid_ellipsoids()
    cams = [
        Camera.look_at(
            [3.0 * np.sin(2 * np.pi * k / n), 1.0 + 0.6 * (k % 2), 3.0 * np.cos(2 * np.pi * k / n)],
            [0, 0.9, 0],
            width=size,
            height=size,
            fov_y_deg=40,
        )
        for k in range(n)
    ]
    masks = [ref.ellipsoid_outline_masks(c, *parts, factor=2) for c in cams]
    virtual = Camera.look_at([1.1, 1.3, 3.0], [0, 0.9, 0], width=size, height=size, fov_y_deg=40)
    return cams, masks, virtual


@pytest.mark.parametrize("scene", ["sphere", "box", "humanoid8", "humanoid16", "from_camera"])
def test_lazy_point_tests_give_the_depths_of_cutting_every_ray(monkeypatch, scene):
    """Where every camera sees the whole box, a camera cuts a ray only where the ray's
    candidate point is not in a cell wholly inside its silhouette: the same hull."""
    import hullsplat.hull.visual_hull as vh

    if scene == "sphere":
        cams, virtual = ring(8), virtual_cam()
        masks = sphere_masks(cams)
    elif scene == "box":
        cams, virtual = ring(8), virtual_cam()
        masks = box_masks(cams, box_corners())
    elif scene == "from_camera":  # a reference camera's own view: it holds rays whole
        cams, masks, _ = _humanoid(8, 192)
        virtual = cams[3]
    else:
        cams, masks, virtual = _humanoid(int(scene[8:]), 192)
    frame = prepare_frame(cams, masks)
    lazy = hull_depth(frame, virtual).depth
    monkeypatch.setattr(vh, "_LAZY", False)
    full = hull_depth(frame, virtual).depth
    # the supersampled masks hold exactly the threshold (0.5) on whole plateaus: a point on
    # such a boundary may be kept by one order and not the other (1 pixel of 36864 from a
    # reference camera's own view, measured; none in the other scenes)
    assert (np.isnan(lazy) != np.isnan(full)).sum() <= 1
    assert np.isfinite(full).sum() > 500
    both = np.isfinite(full) & np.isfinite(lazy)
    differ = (lazy[both] != full[both]).sum()
    # bit for bit but for rays grazing a silhouette's cone, whose crossings cutting them in
    # another order finds a little apart: 1 pixel of 29k at 512 x 512 from 16 cameras,
    # 0.06 % of its depth (measured); none here
    assert differ <= max(1, both.sum() // 2000)
    np.testing.assert_allclose(lazy[both], full[both], rtol=1e-3)


# ------------------------------------------------------------------- voxels and meshes
def test_voxel_carving_matches_point_reference():
    from hullsplat.hull.visual_hull import carve_voxels

    cams = ring(6, size=48)
    masks = sphere_masks(cams)
    frame = prepare_frame(cams, masks, HullConfig(subpixel=False))
    grid = carve_voxels(frame, 0.05)
    nx, ny, nz = grid.values.shape
    idx = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1)
    pts = grid.lo + idx.reshape(-1, 3) * grid.step
    policies = ["empty" if c else "unknown" for c in frame.carve_outside]
    want = ref.point_in_hull(pts, cams, masks, model="pixel", outside=policies, min_views=2)
    np.testing.assert_array_equal(grid.values.reshape(-1) > 0, want)
    assert want.sum() > 100


def test_voxel_render_enters_the_cell_centred_on_each_grid_point():
    from hullsplat.hull.visual_hull import VoxelGrid, render_voxels

    rng = np.random.default_rng(3)
    values = (rng.random((6, 5, 4)) < 0.15).astype(np.float32)
    grid = VoxelGrid(
        values=values, lo=np.array([-0.3, -0.25, -0.2]), step=np.array([0.1, 0.1, 0.1])
    )
    cam = Camera.look_at([0.4, 0.7, 2.0], [0.0, 0.0, 0.0], width=40, height=32, fov_y_deg=30)
    depth = render_voxels(grid, cam)
    # reference: each occupied point's box [p - step/2, p + step/2] met by slab tests, the
    # nearest entry in front of the camera
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    dirs = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(cam.K).T @ np.asarray(cam.R)
    eye = -np.asarray(cam.R).T @ np.asarray(cam.t)
    want = np.full(xs.shape, np.inf)
    for idx in np.argwhere(values > 0):
        centre = grid.lo + idx * grid.step
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (centre - grid.step / 2 - eye) / dirs
            tb = (centre + grid.step / 2 - eye) / dirs
        t0 = np.minimum(ta, tb).max(-1)
        t1 = np.maximum(ta, tb).min(-1)
        hit = (t0 < t1) & (t1 > 0)
        want[hit] = np.minimum(want[hit], np.maximum(t0[hit], 0.0))
    want[np.isinf(want)] = np.nan
    assert np.isfinite(want).sum() > 50
    np.testing.assert_array_equal(np.isnan(depth), np.isnan(want))
    # float32 output of float64 steps: 1e-6 relative
    np.testing.assert_allclose(depth, want, rtol=1e-6, equal_nan=True)


def test_hull_mesh_is_closed_and_on_the_sphere():
    import trimesh
    from hullsplat.hull.visual_hull import hull_mesh

    cams = ring(8, size=96)
    mesh = hull_mesh(prepare_frame(cams, sphere_masks(cams)), 0.04)
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    assert tm.is_watertight
    assert tm.volume > 0  # faces wound counter-clockwise seen from outside
    r = np.linalg.norm(mesh.vertices - SPHERE_C, axis=1)
    # the hull holds the sphere and bulges between the 8 cones by up to ~8 % of the radius;
    # marching cubes on a 4 cm grid places the surface within a fraction of a cell
    assert r.min() > SPHERE_R - 0.02 and r.max() < SPHERE_R * 1.12


@pytest.mark.parametrize("dtype", [np.bool_, np.uint8, np.float32])
@pytest.mark.parametrize("sizes", [((48, 64),) * 3, ((48, 64), (40, 56), (48, 72))])
def test_masks_prepared_together_match_one_camera_at_a_time(monkeypatch, dtype, sizes):
    """prepare_masks (the cameras on numba's threads, typed lists) and the per-camera path
    (one-thread processes, mixed dtypes) give the same masks, cells and contours."""
    from hullsplat.hull import visual_hull as vh

    rng = np.random.default_rng(3)
    arrs = []
    for h, w in sizes:
        yy, xx = np.mgrid[:h, :w]
        soft = 1.0 - np.hypot(yy - h / 2 + rng.uniform(-3, 3), xx - w / 2) / (0.35 * min(h, w))
        soft = np.clip(soft, 0.0, 1.0)
        if dtype == np.bool_:
            arrs.append(soft > 0.4)
        elif dtype == np.uint8:
            arrs.append(np.round(255 * soft).astype(np.uint8))
        else:
            arrs.append(soft.astype(np.float32))
    cfg = vh.HullConfig()

    def prepared(threads):
        monkeypatch.setattr(vh.numba, "get_num_threads", lambda: threads)
        hw = np.array([a.shape for a in arrs], np.int64)
        off = np.concatenate([[0], np.cumsum(hw[:, 0] * hw[:, 1])[:-1]]).astype(np.int64)
        flat = np.full(int((hw[:, 0] * hw[:, 1]).sum()), -1.0, np.float32)
        cells = np.full(flat.size, 7, np.uint8)
        views = [flat[o : o + h * w].reshape(h, w) for o, (h, w) in zip(off, hw, strict=True)]
        out = vh._prepared_masks(arrs, views, (flat, off, hw), cells, 0.5, cfg)
        return flat, cells, out

    flat_a, cells_a, together = prepared(2)
    flat_b, cells_b, one_by_one = prepared(1)
    np.testing.assert_array_equal(flat_a, flat_b)
    np.testing.assert_array_equal(cells_a, cells_b)
    assert len(together) == len(one_by_one) == len(arrs)
    for a, b in zip(together, one_by_one, strict=True):
        assert a[3] == b[3] and a[5] == b[5]  # bounding box, shape
        assert len(a[0]) > 0  # each mask has a contour
        for x, y in zip(a[:3] + (a[4],), b[:3] + (b[4],), strict=True):
            np.testing.assert_array_equal(x, y)
