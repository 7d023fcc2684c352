"""Surfels from depth maps: positions, normals, covering ellipses, contour surfels; the
Surfels container."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.splat import _reference as ref
from hullsplat.splat.normals import NormalMap, estimate_normals
from hullsplat.splat.surfels import SurfelConfig, Surfels, make_surfels
from splat_scenes import sphere_scene

# Unless a comment says otherwise, tolerances of 1e-7 to 1e-6 (absolute, on unit vectors and
# values ~1) or rtol 1e-6 to 1e-5 are float32 rounding: the kernels compute in float32 (a few
# operations of 6e-8 relative each), the expectations in float64.


def _front_plane(size=5, f=4.0, z=2.0):
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    cam = Camera(K, np.eye(3), np.zeros(3), size, size)
    depth = np.full((size, size), z, np.float32)
    mask = np.ones((size, size), bool)
    normals = np.zeros((size, size, 3), np.float32)
    normals[..., 2] = -1
    return cam, depth, mask, NormalMap(normals, mask, "exact")


def test_front_plane_5x5_by_hand():
    """A fronto-parallel plane 2 m away, f = 4 px: every pixel's footprint is a 0.5 m
    square, so the chords to the neighbours are 0.5 m and an inner pixel's ellipse is the
    circle through the square's corners, radius 0.3536 m. The pixels on the image's border
    face a boundary along one axis (two at the corners): there the ellipse reaches
    edge_reach = 0.75 tangent-plane steps (0.375 m) outward. The image border is no contour:
    no contour surfels."""
    cam, depth, mask, nm = _front_plane()
    s = make_surfels(depth, mask, nm, None, cam)
    assert len(s) == 25
    r = np.full((5, 5), 0.75 * 0.5)
    r[1:4, 1:4] = 0.5 * np.sqrt(2) / 2
    np.testing.assert_allclose(s.radii, r.ravel(), rtol=1e-6)
    # the centre pixel: semi-axes along x and y (world = camera here), 0.5 / sqrt(2) long
    np.testing.assert_allclose(np.abs(s.axes[12]), [[0.3536, 0, 0], [0, 0.3536, 0]], atol=1e-4)
    ys, xs = np.mgrid[0:5, 0:5]
    want = np.stack([0.5 * (xs - 2), 0.5 * (ys - 2), np.full((5, 5), 2.0)], -1).reshape(-1, 3)
    np.testing.assert_allclose(s.positions, want, atol=1e-6)
    np.testing.assert_allclose(s.normals, np.tile([0, 0, -1.0], (25, 1)), atol=1e-7)
    np.testing.assert_array_equal(s.albedo, 1.0)


def _tilted_plane(size=5, f=4.0, z0=2.0, deg=60.0):
    """A plane through (0, 0, z0) tilted by ``deg`` about the camera's y axis: z = z0 +
    tan(deg) x, so along a row z = z0 / (1 - tan(deg) (j - c) / f)."""
    cam, _, mask, _ = _front_plane(size, f, z0)
    c = (size - 1) / 2
    xn = (np.arange(size) - c) / f
    depth = np.tile(z0 / (1 - np.tan(np.radians(deg)) * xn), (size, 1)).astype(np.float32)
    n = np.array([np.sin(np.radians(deg)), 0.0, -np.cos(np.radians(deg))], np.float32)
    return cam, depth, mask, NormalMap(np.tile(n, (size, size, 1)), mask, "exact")


def test_tilted_footprint_follows_the_chords():
    """The plane tilted by 60 deg, f = 4 px: along the centre row the points are
    z (x_n, 0, 1) with z = 2 / (1 - tan 60 x_n), x_n = (j - 2) / 4: (-0.349, 0, 1.396),
    (0, 0, 2), (0.882, 0, 3.527). The chords to the left and right are 0.698 m and 1.763 m
    (ratio 2.5: one surface): the ellipse's semi-axis along the row is the longer over
    sqrt(2), 1.247 m; along the column the chords are 0.5 m: 0.3536 m."""
    cam, depth, mask, nm = _tilted_plane()
    s = make_surfels(depth, mask, nm, None, cam)
    a, b = s.axes[12]
    right = np.array([0.25 * 3.5273, 0.0, 3.5273 - 2.0])
    np.testing.assert_allclose(np.abs(a), np.abs(right) / np.sqrt(2), rtol=1e-4)
    np.testing.assert_allclose(np.abs(b), [0.0, 0.5 / np.sqrt(2), 0.0], atol=1e-6)
    np.testing.assert_allclose(s.radii[12], np.linalg.norm(right) / np.sqrt(2), rtol=1e-4)
    # both axes in the plane
    np.testing.assert_allclose(s.axes[12] @ nm.normals[2, 2], 0.0, atol=1e-6)


def test_isolated_pixel_clamps_the_tilt():
    """A pixel with no valid neighbour has no chords: its ellipse follows the tangent-plane
    steps, with |cos| between normal and ray clamped at min_cos (0.2). Tilted by 85 deg
    (cos 0.087) on the optical axis, the step along the tilt is z (k00, 0, -n_x k00 / -0.2)
    = (0.5, 0, 2.49) m, and the ellipse reaches edge_reach (0.75) of each step: 1.905 m and
    0.375 m."""
    cam, depth, mask, _ = _front_plane()
    one = np.zeros_like(mask)
    one[2, 2] = True
    n = np.array([np.sin(np.radians(85)), 0.0, -np.cos(np.radians(85))], np.float32)
    s = make_surfels(depth, one, NormalMap(np.tile(n, (5, 5, 1)), one, "x"), None, cam)
    # no contour surfel: empty pixels on both sides of each axis give no outward direction
    assert len(s) == 1
    step = 2.0 * np.array([0.25, 0.0, n[0] * 0.25 / 0.2])
    np.testing.assert_allclose(np.abs(s.axes[0, 0]), 0.75 * step, rtol=1e-5)
    np.testing.assert_allclose(np.abs(s.axes[0, 1]), [0.0, 0.75 * 0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(s.radii[0], 0.75 * np.linalg.norm(step), rtol=1e-5)


@pytest.fixture(scope="module")
def small_sphere():
    sc = sphere_scene(24)
    nm = estimate_normals(sc.depth, sc.mask, sc.camera)
    return sc, nm


def _edge_scene(size=20):
    """A tilted background plane 3 m away with a nearer square (2 m) in front of it (depth
    edges inside the mask), a hole, a one-pixel-wide line and an isolated pixel."""
    f = 16.0
    K = np.array([[f, 0.2, (size - 1) / 2], [0, f * 1.1, (size - 1) / 2 + 0.3], [0, 0, 1.0]])
    cam = Camera(K, np.eye(3), np.zeros(3), size, size)
    ys, xs = np.mgrid[0:size, 0:size]
    depth = (3.0 + 0.02 * xs + 0.01 * ys).astype(np.float32)
    depth[5:12, 4:11] = 2.0 + 0.01 * xs[5:12, 4:11]
    mask = np.ones((size, size), bool)
    mask[14:17, 12:16] = False  # a hole
    mask[:, 17] = False
    mask[3:9, 18] = True  # a line one pixel wide beyond the gap
    mask[:, 19] = False
    mask[12, 19] = True
    rng = np.random.default_rng(4)
    n = rng.normal(size=(size, size, 3)) * 0.2 + [0.0, 0.0, -1.0]
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    alb = rng.uniform(0, 1, (size, size, 3)).astype(np.float32)
    return cam, depth, mask, NormalMap(n.astype(np.float32), mask, "x"), alb


@pytest.mark.parametrize("scene", ["sphere", "edges"])
def test_kernel_matches_reference(small_sphere, scene):
    if scene == "sphere":
        sc, nm = small_sphere
        cam, depth, mask, alb = sc.camera, sc.depth, sc.mask, sc.albedo
    else:
        cam, depth, mask, nm, alb = _edge_scene()
    cfg = SurfelConfig(radius_scale=1.3, min_cos=0.3, edge_reach=0.8)
    s = make_surfels(depth, mask, nm, alb, cam, cfg)
    pos, nrm, rad, alb_r, axes = ref.surfels_reference(
        depth, mask, nm.normals, alb, cam.K, cam.R, cam.t, 1.3, 0.3, 0.8
    )
    n_contour = len(pos) - mask.sum()
    assert len(s) == len(pos) and n_contour > 10  # the case has contour pixels
    # float32 world coordinates of points ~3 m from the origin: ~3e-7 m (measured 2.3e-7)
    np.testing.assert_allclose(s.positions, pos, atol=2e-6)
    np.testing.assert_allclose(s.normals, nrm, atol=1e-6)
    np.testing.assert_allclose(s.radii, rad, rtol=1e-5)
    # semi-axes from float32 chords of ~3 m points: measured 4e-8 m, 2e-7 of the radius
    np.testing.assert_allclose(s.axes, axes, atol=1e-6)
    np.testing.assert_array_equal(s.albedo, alb_r.astype(np.float32))


def test_edge_scene_boundaries():
    """The kinds of boundary in the edge scene: the square's edge pixels occlude the plane
    behind (contour pixels whose neighbour is valid but across a depth edge), the plane's
    pixels beside the square are not contour pixels (their neighbour across the edge is
    nearer), the line and the isolated pixel have no outward side along x."""
    cam, depth, mask, nm, alb = _edge_scene()
    kinv = np.linalg.inv(cam.K)
    outward = {
        (i, j): ref.pixel_ellipse_reference(depth, mask, i, j, nm.normals[i, j], kinv)[3:]
        for i, j in zip(*np.nonzero(mask), strict=True)
    }
    assert outward[(8, 10)] == (1, 0)  # the square's right edge: the plane behind it
    assert outward[(8, 4)] == (-1, 0) and outward[(5, 7)] == (0, -1)
    assert outward[(8, 11)] == (0, 0) and outward[(8, 3)] == (0, 0)  # the plane beside it
    assert outward[(5, 18)][0] == 0 and outward[(12, 19)] == (0, 0)
    assert outward[(13, 13)] == (0, 1)  # above the hole
    assert outward[(0, 5)] == (0, 0)  # the image border is no contour
    s = make_surfels(depth, mask, nm, alb, cam)
    assert len(s) == mask.sum() + sum(o != (0, 0) for o in outward.values())


def test_world_space_round_trip(small_sphere):
    """Pixel surfels' centres project back onto their own pixels at their own depths;
    contour surfels lie on their pixel's ray behind its point, edge-on to the camera."""
    sc, nm = small_sphere
    s = make_surfels(sc.depth, sc.mask, nm, sc.albedo, sc.camera)
    n = int(sc.mask.sum())
    uv, depth, valid = sc.camera.project(s.positions)
    ys, xs = np.nonzero(sc.mask)
    assert valid.all()
    np.testing.assert_allclose(uv[:n], np.stack([xs, ys], 1), atol=1e-4)
    np.testing.assert_allclose(depth[:n], sc.depth[sc.mask], rtol=1e-6)
    # world normals point back toward the camera
    to_cam = sc.camera.center - s.positions
    assert np.all(np.einsum("ij,ij->i", s.normals[:n], to_cam[:n]) > 0)
    # contour surfels: on the ray of a pixel at the mask's edge, behind its point, normal
    # perpendicular to the ray within the 1e-3 tilt, axes in their plane
    assert len(s) > n
    ij = np.rint(uv[n:, ::-1]).astype(int)
    np.testing.assert_allclose(uv[n:], ij[:, ::-1], atol=1e-4)
    assert sc.mask[ij[:, 0], ij[:, 1]].all()
    assert np.all(depth[n:] >= sc.depth[ij[:, 0], ij[:, 1]] - 1e-6)
    ray = -to_cam[n:] / np.linalg.norm(to_cam[n:], axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ij,ij->i", s.normals[n:], ray), 1e-3, atol=1e-5)
    np.testing.assert_allclose(np.einsum("ikj,ij->ik", s.axes[n:], s.normals[n:]), 0, atol=1e-6)


def test_normal_mask_restricts(small_sphere):
    sc, nm = small_sphere
    m2 = nm.mask.copy()
    m2[10, :] = False
    s = make_surfels(
        sc.depth, sc.mask, NormalMap(nm.normals, m2, nm.method), None, sc.camera,
        SurfelConfig(contours=False),
    )  # fmt: skip
    assert len(s) == (sc.mask & m2).sum()


def test_empty_mask_gives_zero_surfels():
    cam, depth, mask, nm = _front_plane()
    none = np.zeros_like(mask)
    s = make_surfels(np.full_like(depth, np.nan), none, NormalMap(nm.normals, none, "x"), None, cam)
    assert len(s) == 0 and s.positions.shape == (0, 3) and s.radii.shape == (0,)
    assert len(Surfels.empty()) == 0


def test_surfel_axes_checked():
    p = np.zeros((2, 3), np.float32)
    n = np.tile(np.float32([0, 0, 1]), (2, 1))
    ok = np.array([[[0.1, 0, 0], [0, 0.05, 0]]] * 2)
    s = Surfels(p, n, [0.1, 0.1], np.ones((2, 3)), ok)
    assert s.axes.shape == (2, 2, 3) and s.axes.dtype == np.float32
    with pytest.raises(ValueError, match=r"axes: expected shape \(2, 2, 3\)"):
        Surfels(p, n, [0.1, 0.1], np.ones((2, 3)), ok[:, :1])
    tilted = ok.copy()
    tilted[1, 0, 2] = 0.01
    with pytest.raises(ValueError, match="perpendicular to the normals.*index 1"):
        Surfels(p, n, [0.1, 0.1], np.ones((2, 3)), tilted)
    flat = ok.copy()
    flat[0, 1] = [0.05, 0, 0]
    with pytest.raises(ValueError, match="two independent vectors.*index 0"):
        Surfels(p, n, [0.1, 0.1], np.ones((2, 3)), flat)
    with pytest.raises(ValueError, match="radii: expected at least the ellipses' major"):
        Surfels(p, n, [0.1, 0.09], np.ones((2, 3)), ok)


def test_zero_length_normals_rejected():
    p = np.zeros((4, 3), np.float32)
    n = np.tile(np.float32([0, 0, 1]), (4, 1))
    n[2] = 0
    with pytest.raises(ValueError, match=r"normals: expected unit vectors.*index 2: length 0"):
        Surfels(p, n, np.ones(4), np.ones((4, 3)))


def test_zero_length_normals_in_the_map_rejected(small_sphere):
    sc, nm = small_sphere
    n = nm.normals.copy()
    i, j = np.argwhere(sc.mask)[7]
    n[i, j] = 0.0
    with pytest.raises(
        ValueError, match=rf"normals: expected unit vectors.*row {i}, column {j}: length 0"
    ):
        make_surfels(sc.depth, sc.mask, NormalMap(n, nm.mask, "x"), None, sc.camera)
    alb = sc.albedo.copy()
    alb[i, j, 1] = np.nan
    with pytest.raises(ValueError, match=rf"albedo: expected finite.*row {i}, column {j}"):
        make_surfels(sc.depth, sc.mask, nm, alb, sc.camera)
    # outside the mask anything goes
    n = nm.normals.copy()
    n[~sc.mask] = np.nan
    assert len(make_surfels(sc.depth, sc.mask, NormalMap(n, nm.mask, "x"), None, sc.camera)) > 0


def test_surfels_bad_values_rejected():
    p = np.zeros((3, 3), np.float32)
    n = np.tile(np.float32([0, 0, 1]), (3, 1))
    with pytest.raises(ValueError, match="radii: expected values > 0"):
        Surfels(p, n, np.array([1.0, 0.0, 1.0]), np.ones((3, 3)))
    with pytest.raises(ValueError, match="NaN or Inf"):
        Surfels(np.full((3, 3), np.nan), n, np.ones(3), np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"radii: expected shape \(3,\)"):
        Surfels(p, n, np.ones(2), np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"albedo: expected shape \(3, 3\)"):
        Surfels(p, n, np.ones(3), np.ones((3, 4)))


def test_bad_grid_inputs_rejected(small_sphere):
    sc, nm = small_sphere
    with pytest.raises(ValueError, match="camera: expected the size of the depth map"):
        make_surfels(sc.depth, sc.mask, nm, None, sc.camera.scaled(2.0))
    with pytest.raises(ValueError, match="albedo: expected shape"):
        make_surfels(sc.depth, sc.mask, nm, sc.albedo[:, :-1], sc.camera)
    with pytest.raises(TypeError, match="normals: expected a NormalMap"):
        make_surfels(sc.depth, sc.mask, nm.normals, None, sc.camera)
    with pytest.raises(ValueError, match="normals: expected shape"):
        make_surfels(sc.depth, sc.mask, NormalMap(nm.normals[1:], nm.mask, "x"), None, sc.camera)
    d = sc.depth.copy()
    d[sc.mask] = 0.0
    with pytest.raises(ValueError, match="<= 0"):
        make_surfels(d, sc.mask, nm, None, sc.camera)
    with pytest.raises(ValueError, match="min_cos"):
        SurfelConfig(min_cos=0.0)
    with pytest.raises(ValueError, match="edge_reach"):
        SurfelConfig(edge_reach=-0.1)
