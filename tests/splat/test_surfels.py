"""Surfels from depth maps: positions, normals, covering radii; the Surfels container."""

from __future__ import annotations

import numpy as np
import pytest
from splat_scenes import sphere_scene

from hull.camera import Camera
from splat import _reference as ref
from splat.normals import NormalMap, estimate_normals
from splat.surfels import SurfelConfig, Surfels, make_surfels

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
    square, the covering disc's radius half its diagonal, 0.3536 m; positions z * ray."""
    cam, depth, mask, nm = _front_plane()
    s = make_surfels(depth, mask, nm, None, cam)
    assert len(s) == 25
    np.testing.assert_allclose(s.radii, 0.5 * np.sqrt(2) / 2, rtol=1e-6)
    ys, xs = np.mgrid[0:5, 0:5]
    want = np.stack([0.5 * (xs - 2), 0.5 * (ys - 2), np.full((5, 5), 2.0)], -1).reshape(-1, 3)
    np.testing.assert_allclose(s.positions, want, atol=1e-6)
    np.testing.assert_allclose(s.normals, np.tile([0, 0, -1.0], (25, 1)), atol=1e-7)
    np.testing.assert_array_equal(s.albedo, 1.0)


def test_tilted_footprint_grows_along_the_tilt():
    """A plane tilted by 60 deg about the camera's y axis, seen on the axis: the footprint
    is 0.5 m by 0.5 / cos 60 = 1 m, so the disc's radius is sqrt(0.25^2 + 0.5^2)."""
    cam, depth, mask, nm = _front_plane()
    n = np.array([np.sin(np.radians(60)), 0.0, -np.cos(np.radians(60))], np.float32)
    normals = np.tile(n, (5, 5, 1))
    s = make_surfels(depth, mask, NormalMap(normals, mask, "exact"), None, cam)
    np.testing.assert_allclose(s.radii[12], np.hypot(0.25, 0.5), rtol=1e-5)
    # beyond min_cos (cos 85 deg = 0.087 < 0.2) n . ray is clamped to -0.2: the footprint's
    # edge along the tilt becomes z (k00, 0, -n_x k00 / -0.2), 2.54 m instead of 5.7 m
    n = np.array([np.sin(np.radians(85)), 0.0, -np.cos(np.radians(85))], np.float32)
    s = make_surfels(depth, mask, NormalMap(np.tile(n, (5, 5, 1)), mask, "x"), None, cam)
    edge = 2.0 * np.hypot(0.25, n[0] * 0.25 / 0.2)
    np.testing.assert_allclose(s.radii[12], 0.5 * np.hypot(edge, 0.5), rtol=1e-5)


@pytest.fixture(scope="module")
def small_sphere():
    sc = sphere_scene(24)
    nm = estimate_normals(sc.depth, sc.mask, sc.camera)
    return sc, nm


def test_kernel_matches_reference(small_sphere):
    sc, nm = small_sphere
    cfg = SurfelConfig(radius_scale=1.3, min_cos=0.3)
    s = make_surfels(sc.depth, sc.mask, nm, sc.albedo, sc.camera, cfg)
    pos, nrm, rad, alb = ref.surfels_reference(
        sc.depth, sc.mask, nm.normals, sc.albedo, sc.camera.K, sc.camera.R, sc.camera.t, 1.3, 0.3
    )
    assert len(s) == sc.mask.sum() == len(pos)
    # float32 world coordinates of points ~3 m from the origin: ~3e-7 m
    np.testing.assert_allclose(s.positions, pos, atol=2e-6)
    np.testing.assert_allclose(s.normals, nrm, atol=1e-6)
    np.testing.assert_allclose(s.radii, rad, rtol=1e-5)
    np.testing.assert_array_equal(s.albedo, alb.astype(np.float32))


def test_world_space_round_trip(small_sphere):
    """Surfel centres project back onto their own pixels at their own depths."""
    sc, nm = small_sphere
    s = make_surfels(sc.depth, sc.mask, nm, sc.albedo, sc.camera)
    uv, depth, valid = sc.camera.project(s.positions)
    ys, xs = np.nonzero(sc.mask)
    assert valid.all()
    np.testing.assert_allclose(uv, np.stack([xs, ys], 1), atol=1e-4)
    np.testing.assert_allclose(depth, sc.depth[sc.mask], rtol=1e-6)
    # world normals point back toward the camera
    to_cam = sc.camera.center - s.positions
    assert np.all(np.einsum("ij,ij->i", s.normals, to_cam) > 0)


def test_normal_mask_restricts(small_sphere):
    sc, nm = small_sphere
    m2 = nm.mask.copy()
    m2[10, :] = False
    s = make_surfels(sc.depth, sc.mask, NormalMap(nm.normals, m2, nm.method), None, sc.camera)
    assert len(s) == (sc.mask & m2).sum()


def test_empty_mask_gives_zero_surfels():
    cam, depth, mask, nm = _front_plane()
    none = np.zeros_like(mask)
    s = make_surfels(np.full_like(depth, np.nan), none, NormalMap(nm.normals, none, "x"), None, cam)
    assert len(s) == 0 and s.positions.shape == (0, 3) and s.radii.shape == (0,)
    assert len(Surfels.empty()) == 0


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
