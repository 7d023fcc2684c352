"""What the rig says before any silhouette (hull/rig.py), and the hull's fallbacks that use
it: bounds from the rig where every silhouette leaves its image, and no carving by cameras
that saw only one of two objects."""

from __future__ import annotations

import warnings

import hullsplat.hull.visual_hull as vh
import numpy as np
import pytest
from hullsplat.hull import _reference as ref
from hullsplat.hull.camera import Camera
from hullsplat.hull.rig import DEFAULT_FAR_FACTOR, image_down, look_at_point, rig_bounds, rig_scale
from hullsplat.hull.visual_hull import HullConfig, HullWarning, hull_depth, prepare_frame

from tests.hull.test_visual_hull import SPHERE_C, SPHERE_R, ring, sphere_masks


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def _touches_border(mask: np.ndarray) -> bool:
    m = mask > 0
    return bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())


def _seen_points(cameras, n, min_views=2, far_factor=DEFAULT_FAR_FACTOR, seed=0):
    """Monte-Carlo reference of rig_bounds' region, through Camera.project: uniform points in
    the cube rig_bounds samples, kept where ``min_views`` cameras see them inside their image
    and nearer (in depth) than ``far_factor`` times their distance to the look-at point.
    Returns the kept (M, 3) points and rig_bounds' grid step (64 samples a side)."""
    p = look_at_point(cameras)
    far = far_factor * np.linalg.norm(np.array([c.center for c in cameras]) - p, axis=1)
    r = float(far.max())
    X = p + np.random.default_rng(seed).uniform(-r, r, (n, 3))
    count = np.zeros(n, np.int32)
    for cam, f in zip(cameras, far, strict=True):
        uv, z, valid = cam.project(X)
        with np.errstate(invalid="ignore"):
            inside = (uv[:, 0] > -0.5) & (uv[:, 0] < cam.width - 0.5)
            inside &= (uv[:, 1] > -0.5) & (uv[:, 1] < cam.height - 0.5)
        count += valid & (z < f) & inside
    return X[count >= min_views], 2 * r / 63


# ------------------------------------------------------------------- a ring around the origin
def test_ring_looks_at_the_origin_and_its_size_is_the_camera_distance():
    cams = ring(8)  # radius 2.5 m, alternately 0.5 m above and below, all aimed at the origin
    p = look_at_point(cams)
    # every axis passes exactly through the origin: only float rounding (measured 1e-16 m)
    np.testing.assert_allclose(p, 0.0, atol=1e-9)
    # every camera stands sqrt(2.5^2 + 0.5^2) from it; the ring's tilts cancel in the mean
    # image-down axis (measured 4e-18 off -Y)
    assert rig_scale(cams) == pytest.approx(np.hypot(2.5, 0.5), rel=1e-12)
    np.testing.assert_allclose(image_down(cams), [0.0, -1.0, 0.0], atol=1e-12)


def test_a_ring_aimed_off_the_origin_looks_at_its_target():
    target = np.array([0.3, -0.2, 0.7])
    cams = ring(6, target=tuple(target))
    np.testing.assert_allclose(look_at_point(cams), target, atol=1e-9)  # float rounding


def test_ring_bounds_hold_what_two_cameras_see_within_the_far_reach():
    cams = ring(8)
    box = rig_bounds(cams)
    assert box is not None and box.shape == (6,) and np.all(np.isfinite(box))
    lo, hi = box[0::2], box[1::2]
    assert np.all(lo < 0) and np.all(hi > 0)  # holds the origin the rig looks at
    # within the far reach: 1.5 x the camera distance around the look-at point, plus the
    # one grid step the box is widened by
    reach = DEFAULT_FAR_FACTOR * np.hypot(2.5, 0.5)
    step = 2 * reach / 63
    assert np.all(np.abs(box) <= reach + step + 1e-12)
    # and well inside it: 40-degree views from 2.5 m see a region ~3.8 m across, not the
    # 7.6 m cube sampled (measured half-widths 1.88, 1.64, 1.88)
    assert np.all(hi - lo < 0.6 * 2 * reach)

    seen, step = _seen_points(cams, 300_000)
    assert len(seen) > 1000
    # every point two cameras see lies in the box, to one grid step: the region's thin tips
    # can end between the grid's samples, past the box's one-step widening (measured up to
    # 0.56 step out with 1e6 points on this rig; rig_bounds' docstring says none is)
    assert np.all(seen >= lo - step) and np.all(seen <= hi + step)
    # and the box is tight: at most the widening step beyond the seen points, plus what the
    # reference's sampling misses at thin tips (measured at most 0.8 step in all, 1.26 on a
    # 20-degree ring)
    assert np.all(seen.min(axis=0) - lo <= 1.5 * step)
    assert np.all(hi - seen.max(axis=0) <= 1.5 * step)


def test_rig_bounds_of_a_far_factor_reach_no_farther():
    cams = ring(8)
    wide = rig_bounds(cams, far_factor=1.5)
    near = rig_bounds(cams, far_factor=1.0)
    # at 1.0 x the distance each camera sees up to the origin's depth: the box shrinks
    assert np.all(near[1::2] - near[0::2] < wide[1::2] - wide[0::2])
    reach = 1.0 * np.hypot(2.5, 0.5)
    assert np.all(np.abs(near) <= reach + 2 * reach / 63 + 1e-12)


def test_rig_bounds_none_when_too_few_cameras_see_anything():
    cams = ring(8)
    assert rig_bounds(cams, min_views=9) is None  # only 8 cameras
    # four cameras back to back, looking away from each other: no point seen by two
    away = [
        Camera.look_at([0, 0, 0], d, width=32, height=32, fov_y_deg=30)
        for d in ([1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1])
    ]
    assert rig_bounds(away) is None


def test_rig_bounds_are_cached_and_read_only():
    cams = ring(8)
    a = rig_bounds(cams)
    assert rig_bounds(list(cams)) is a  # the same rig by value: the cached box
    assert not a.flags.writeable
    with pytest.raises(ValueError):
        a[0] = 0.0
    # a different rig (one camera moved) is not served the cached box
    moved = ring(8, radius=3.0)
    assert not np.array_equal(rig_bounds(moved), a)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_rig_bounds_rejects_a_bad_far_factor(bad):
    with pytest.raises(ValueError, match="far_factor: expected a positive number"):
        rig_bounds(ring(4), far_factor=bad)


# ------------------------------------------------------------------------ parallel cameras
def _parallel(spacing=1.0):
    """Four cameras on a square in the z = 0 plane, all looking along +z."""
    return [
        Camera.look_at([x, y, 0.0], [x, y, 1.0], width=64, height=48, fov_y_deg=50)
        for x in (-spacing, spacing)
        for y in (-spacing, spacing)
    ]


@pytest.mark.parametrize("spacing", [0.1, 1.0, 3.0])
def test_parallel_cameras_look_at_a_point_in_front_of_them(spacing):
    cams = _parallel(spacing)
    p = look_at_point(cams)
    assert np.all(np.isfinite(p))
    # on the rig's centre line (float rounding), in front of every camera by at least 1 m
    # (the fallback moves at least 1 unit along the mean axis)
    np.testing.assert_allclose(p[:2], 0.0, atol=1e-12)
    for c in cams:
        assert c.world_to_camera(p[None])[0, 2] >= 1.0 - 1e-12
    box = rig_bounds(cams)
    assert box is not None and np.all(np.isfinite(box))
    assert box[4] > -2 * (box[5] - box[4]) / 63  # nothing behind the rig (z < 0) but a step
    assert box[0] < 0 < box[1] and box[2] < 0 < box[3]


def test_one_camera_looks_at_a_point_in_front_of_it():
    cam = Camera.look_at([1.0, 2.0, 3.0], [0, 0, 0], width=32, height=32, fov_y_deg=40)
    p = look_at_point([cam])
    depth = cam.world_to_camera(p[None])[0]
    np.testing.assert_allclose(depth[:2], 0.0, atol=1e-12)  # on its axis
    assert depth[2] > 0


def test_cameras_whose_axes_meet_behind_them_look_at_a_point_in_front():
    # two cameras 2 m apart, turned 11 degrees outward: their axes cross 5 m behind them,
    # where the least-squares point lies; a point there would bound nothing they see
    cams = [
        Camera.look_at([x, 0.0, 0.0], [x + 0.2 * x, 0.0, 1.0], width=32, height=32, fov_y_deg=40)
        for x in (-1.0, 1.0)
    ]
    p = look_at_point(cams)
    for c in cams:
        assert c.world_to_camera(p[None])[0, 2] > 0
    np.testing.assert_allclose(p[:2], 0.0, atol=1e-12)  # on the symmetry axis


# ------------------------------------------------- every silhouette leaves its image (b)
#: A 20-degree view of the 0.5 m sphere from 2.55 m: the sphere spans 22.6 degrees, so
#: every silhouette is cut by all four borders and no camera sees the whole object.
NARROW_FOV = 20.0


def _narrow_scene():
    cams = ring(8, fov=NARROW_FOV)
    masks = sphere_masks(cams)
    return cams, masks


def test_narrow_views_fall_back_to_the_rig_bounds():
    cams, masks = _narrow_scene()
    assert all(_touches_border(m) for m in masks)
    with warnings.catch_warnings():
        warnings.simplefilter("error", HullWarning)  # no "no bounds" warning now
        frame = prepare_frame(cams, masks, HullConfig())
    assert not frame.fully_seen.any()  # the silhouettes' cones cannot close
    assert frame.box is not None and np.all(np.isfinite(frame.box))
    # the box is the rig's (cut by the silhouettes' cones), and it holds the sphere
    rig = rig_bounds(cams)
    assert np.all(frame.box[0::2] >= rig[0::2] - 1e-9)
    assert np.all(frame.box[1::2] <= rig[1::2] + 1e-9)
    assert np.all(frame.box[0::2] < SPHERE_C - SPHERE_R)
    assert np.all(frame.box[1::2] > SPHERE_C + SPHERE_R)


def test_narrow_views_had_no_box_without_the_rig(monkeypatch):
    # the behaviour before the fallback: the same scene gives no box and says so
    cams, masks = _narrow_scene()
    monkeypatch.setattr(vh, "rig_bounds", lambda *a, **k: None)
    with pytest.warns(HullWarning, match="the hull has no bounds"):
        frame = prepare_frame(cams, masks, HullConfig())
    assert frame.box is None and frame.polyhedron is None


def _narrow_held_out(frame):
    """The hull and the sphere seen from 8.4 m (40 degrees, 128 px): the whole hull fits."""
    virtual = Camera.look_at([4.5, 3.0, 6.0], [0, 0, 0], width=128, height=128, fov_y_deg=40)
    true_depth = ref.ellipsoid_hits(virtual, [SPHERE_C], [[SPHERE_R] * 3])
    return hull_depth(frame, virtual), true_depth


def test_narrow_views_hull_holds_the_sphere_in_a_held_out_view(monkeypatch):
    cams, masks = _narrow_scene()
    hd, true_depth = _narrow_held_out(prepare_frame(cams, masks, HullConfig()))
    true = np.isfinite(true_depth)
    assert true.sum() > 300
    # every pixel that sees the sphere sees the hull (measured: all of them)
    assert hd.mask[true].mean() >= 0.999
    # ... and the hull first: it holds the sphere. 0.1 m: binary masks lose up to half a
    # pixel (1.4 cm at 2.55 m in 20-degree, 96-pixel views), stretched along the rays where
    # the cones' faces run nearly along them (measured: at most 5.6 cm behind)
    assert np.all(hd.depth[true] <= true_depth[true] + 0.1)
    # bounded: the whole hull lies inside this view
    assert not _touches_border(hd.mask)
    # IoU measured 0.164: with outside="unknown" a point outside a view's image is not
    # carved by it, so the hull keeps spikes along each camera's axis, seen only by it and
    # the camera opposite, out to the rig's box. Without that box (below) they reach on:
    # 0.127; a hull over the whole view would give 0.023. 0.15 tells them apart.
    iou = _iou(hd.mask, true)
    assert iou > 0.15

    monkeypatch.setattr(vh, "rig_bounds", lambda *a, **k: None)
    with pytest.warns(HullWarning, match="no bounds"):
        unbounded = prepare_frame(cams, masks, HullConfig())
    hd0, _ = _narrow_held_out(unbounded)
    assert hd0.mask[true].all()
    assert _iou(hd0.mask, true) < 0.15 < iou
    assert hd0.mask.sum() > hd.mask.sum()


# ----------------------------------------------- two objects, two cameras see only one (c)
A_C, B_C, AB_R = np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0]), 0.4


def _two_sphere_masks(cams, centres=(A_C, B_C)):
    radii = [[AB_R] * 3] * len(centres)
    return [
        np.isfinite(ref.ellipsoid_hits(c, list(centres), radii)).astype(np.float32) for c in cams
    ]


def _two_sphere_scene(size=96):
    """Eight cameras 5 m around the midpoint of two spheres 2 m apart (alternately 30 and
    40 degrees: the 30-degree ones crop the pair seen side by side), and two cameras 2 m
    from sphere A, on the side away from B, that see A whole and B not at all."""
    mid = 0.5 * (A_C + B_C)
    cams = []
    for k in range(8):
        a = 2 * np.pi * (k + 0.5) / 8
        eye = mid + [5 * np.sin(a), 0.8 * (1 if k % 2 else -1), 5 * np.cos(a)]
        fov = 40.0 if k % 2 else 30.0
        cams.append(Camera.look_at(eye, mid, width=size, height=size, fov_y_deg=fov))
    for eye in ([0.0, 0.3, 2.0], [0.0, -0.3, -2.0]):
        cams.append(Camera.look_at(eye, A_C, width=size, height=size, fov_y_deg=30))
    held_out = Camera.look_at(mid + [1.0, 4.0, 3.0], mid, width=128, height=128, fov_y_deg=40)
    return cams, _two_sphere_masks(cams), held_out


def test_two_sphere_scene_is_what_it_claims():
    cams, masks, held_out = _two_sphere_scene()
    only_a = _two_sphere_masks(cams[8:], (A_C,))
    for m, a in zip(masks[8:], only_a, strict=True):
        np.testing.assert_array_equal(m, a)  # B is nowhere in these two views
        assert m.any() and not _touches_border(m)  # ... and A is wholly inside
    b_alone = _two_sphere_masks(cams[:8], (B_C,))
    assert all(b.any() for b in b_alone)  # the ring sees B
    assert any(_touches_border(m) for m in masks[:8])  # some of its views crop
    assert not _touches_border(_two_sphere_masks([held_out])[0])


def _held_out_masks():
    cams, masks, held_out = _two_sphere_scene()
    hd = hull_depth(prepare_frame(cams, masks, HullConfig()), held_out)
    true = _two_sphere_masks([held_out])[0] > 0
    true_b = _two_sphere_masks([held_out], (B_C,))[0] > 0
    return hd, true, true_b


def test_cameras_that_saw_only_one_object_do_not_carve_the_other():
    hd, true, true_b = _held_out_masks()
    assert true_b.sum() > 300
    # sphere B is kept: measured every one of its pixels
    assert hd.mask[true_b].mean() >= 0.99
    assert hd.mask[true].mean() >= 0.99
    # IoU measured 0.615: no camera carves outside its image then, so phantoms remain where
    # only the cropping ring views see (top left of the view); 0.55 allows a pixel's
    # rounding. Without the guard it is 0.455 (B carved away) and this fails.
    assert _iou(hd.mask, true) >= 0.55


def test_without_the_guard_sphere_b_is_carved_away(monkeypatch):
    # the scene exercises _cuts_a_silhouette: with it disabled, the two close cameras'
    # cones bound the hull around A alone and B vanishes (measured: 0 of its pixels)
    monkeypatch.setattr(vh, "_cuts_a_silhouette", lambda *a, **k: False)
    hd, true, true_b = _held_out_masks()
    assert hd.mask[true_b].mean() < 0.05


def test_cameras_that_each_saw_a_different_object_whole_keep_both():
    """Two close cameras see only A whole, one more sees only B whole: their cones have
    nothing in common, which is no empty hull but a sign that none saw everything (the
    Panoptic capture's frames 22-26 came out empty this way)."""
    cams, _, held_out = _two_sphere_scene()
    cams = [*cams, Camera.look_at([2.0, 0.3, 2.0], B_C, width=96, height=96, fov_y_deg=30)]
    masks = _two_sphere_masks(cams)
    only_b = _two_sphere_masks(cams[-1:], (B_C,))[0]
    np.testing.assert_array_equal(masks[-1], only_b)  # A is nowhere in the last view
    assert not _touches_border(masks[-1])
    with warnings.catch_warnings():
        warnings.simplefilter("error", HullWarning)  # no "cones have no common region"
        frame = prepare_frame(cams, masks, HullConfig())
    assert not frame.empty and not frame.carve_outside.any()
    hd = hull_depth(frame, held_out)
    true = _two_sphere_masks([held_out])[0] > 0
    # both spheres kept whole (measured all of their pixels); the IoU is the two-sphere
    # scene's with no camera carving outside its image (0.6 there)
    assert hd.mask[true].mean() >= 0.99 and _iou(hd.mask, true) >= 0.55


# ------------------------------------------------------------------------- bad config (d)
@pytest.mark.parametrize("bad", [0, 0.0, -1.5, float("nan"), float("inf")])
def test_hull_config_rejects_a_bad_rig_far_factor(bad):
    with pytest.raises(ValueError, match=r"^rig_far_factor: expected a positive number"):
        HullConfig(rig_far_factor=bad)


def test_hull_config_rig_far_factor_is_used(monkeypatch):
    seen = []
    real = vh.rig_bounds

    def spy(cameras, min_views, far_factor):
        seen.append((min_views, far_factor))
        return real(cameras, min_views, far_factor)

    monkeypatch.setattr(vh, "rig_bounds", spy)
    cams, masks = _narrow_scene()
    frame = prepare_frame(cams, masks, HullConfig(rig_far_factor=1.2, min_views=3))
    assert seen and all(s == (3, 1.2) for s in seen)
    assert frame.box is not None


def test_the_rig_fallback_takes_any_object_with_a_camera_s_fields():
    from types import SimpleNamespace

    cams, masks = _narrow_scene()
    duck = [SimpleNamespace(K=c.K, R=c.R, t=c.t, width=c.width, height=c.height) for c in cams]
    frame = prepare_frame(duck, masks, HullConfig())
    np.testing.assert_array_equal(frame.box, prepare_frame(cams, masks, HullConfig()).box)


def test_silhouette_cut_kernel_matches_its_reference():
    """hull._kernels.polyhedra.silhouette_cut against the numpy twin, on random convex polyhedra
    (some reaching behind the cameras) and random contours, cut and not."""
    from hullsplat.hull import _kernels as K
    from hullsplat.hull import _reference as R
    from hullsplat.hull.visual_hull import _centred_projection

    rng = np.random.default_rng(3)
    cams = ring(6)
    P = np.array([_centred_projection(c) for c in cams])
    answers = []
    for trial in range(40):
        centre = rng.normal(0, 0.3 if trial % 2 else 2.0, 3)  # odd trials near the middle
        poly = centre + rng.normal(0, rng.uniform(0.05, 1.5), (rng.integers(4, 30), 3))
        slots = [rng.normal(0, rng.uniform(5, 60), (rng.integers(0, 400), 2)) for _ in cams]
        slots[trial % 6][::7] = np.nan  # gaps between loops are skipped by both
        nonempty = rng.random(6) > 0.2
        counts = np.array([len(s) for s in slots])
        off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        flat = np.ascontiguousarray(np.concatenate(slots).reshape(-1, 2))
        for max_points in (256, 16):
            args = (1e-6, 3.0, 0.005, max_points)
            got = K.silhouette_cut(poly, P, flat, off, nonempty, *args)
            want = R.silhouette_cut_reference(poly, P, slots, nonempty, *args)
            assert got == want, (trial, max_points)
            answers.append(got)
    assert any(answers) and not all(answers)  # both outcomes were exercised
