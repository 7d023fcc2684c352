"""Embree shadow rays (both backends) and shadowed shading."""

import sys

import numpy as np
import pytest
from hullsplat.lighting._kernels import shadow_rays
from hullsplat.lighting._reference import (
    disc_triangles_reference,
    shade_visible_reference,
    shadow_rays_reference,
)
from hullsplat.lighting.lights import LightSet, Material
from hullsplat.lighting.shading import shade
from hullsplat.lighting.shadows import BACKENDS, ShadowScene, disc_triangles, shutdown_workers


def _skip_without(backend):
    pytest.importorskip("embreex" if backend == "embreex" else "open3d")


@pytest.fixture(params=BACKENDS)
def backend(request):
    _skip_without(request.param)
    return request.param


def _octahedron(r=0.5):
    v = np.array([[r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0], [0, 0, r], [0, 0, -r]], float)
    f = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    return v, f


def _ground(n, rng):
    p = np.stack([rng.uniform(-2, 2, n), np.full(n, -0.6), rng.uniform(-2, 2, n)], axis=1)
    return p, np.tile([0.0, 1.0, 0.0], (n, 1))


def _expected(points, light_dirs, r_in):
    """Rays that pass within the octahedron's inscribed sphere are certainly blocked,
    those that miss its circumscribed sphere certainly free."""
    c = np.zeros(3)
    t = np.einsum("nd,kd->nk", c - points, light_dirs)
    closest = points[:, None, :] + np.maximum(t, 0)[..., None] * light_dirs[None]
    dist = np.linalg.norm(closest - c, axis=-1)
    return dist < r_in, dist > 0.5


def test_mesh_occlusion_against_bounding_spheres(backend):
    v, f = _octahedron()
    scene = ShadowScene.from_mesh(v, f, backend)
    rng = np.random.default_rng(0)
    pts, nrm = _ground(500, rng)
    ld = rng.normal(size=(16, 3))
    ld[:, 1] = np.abs(ld[:, 1]) + 0.2
    ld /= np.linalg.norm(ld, axis=1, keepdims=True)
    vis = scene.light_visibility(pts, nrm, ld, workers=1)
    blocked, free = _expected(pts, ld, 0.5 / np.sqrt(3))
    assert blocked.any() and free.any()
    assert not vis[blocked].any()
    assert vis[free].all()


def test_lights_below_the_surface_are_not_visible(backend):
    v, f = _octahedron()
    scene = ShadowScene.from_mesh(v, f, backend)
    vis = scene.light_visibility(
        [[3.0, 0, 0]], [[1.0, 0, 0]], [[-1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 0]]
    )
    np.testing.assert_array_equal(vis, [[False, False, True]])


def test_two_workers_give_the_same_answer(backend):
    v, f = _octahedron()
    scene = ShadowScene.from_mesh(v, f, backend)
    rng = np.random.default_rng(1)
    pts, nrm = _ground(6000, rng)
    ld = rng.normal(size=(8, 3))
    ld[:, 1] = np.abs(ld[:, 1])
    ld /= np.linalg.norm(ld, axis=1, keepdims=True)
    try:
        one = scene.light_visibility(pts, nrm, ld, workers=1)
        two = scene.light_visibility(pts, nrm, ld, workers=2)
        again = scene.light_visibility(pts, nrm, ld, workers=2)  # the helper keeps the scene
    finally:
        shutdown_workers()
    np.testing.assert_array_equal(one, two)
    np.testing.assert_array_equal(one, again)


def test_discs_cast_shadows_and_keep_their_area(backend):
    for segments in (3, 4, 6):
        tri = disc_triangles([[0.0, 0, 0]], [[0.0, 1, 0]], 0.3, segments=segments)
        assert tri.shape == (segments - 2, 3, 3)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        # float32 corners: the area to 1e-5
        assert area.sum() == pytest.approx(np.pi * 0.09, rel=1e-5)
        # every corner on the polygon's circle, in the disc's plane
        assert np.allclose(tri[..., 1], 0.0)
        rp = 0.3 * np.sqrt(2 * np.pi / (segments * np.sin(2 * np.pi / segments)))
        assert np.allclose(np.linalg.norm(tri, axis=-1), rp, rtol=1e-6)
    scene = ShadowScene.from_discs([[0.0, 0, 0]], [[0.0, 1, 0]], 0.3, backend=backend)
    vis = scene.light_visibility([[0.0, -1, 0], [1.0, -1, 0]], [[0.0, 1, 0]] * 2, [[0.0, 1, 0]])
    np.testing.assert_array_equal(vis[:, 0], [False, True])


def test_occluders_before_the_start_are_not_seen(backend):
    # a disc 0.5 m above a point, blocking the light straight up
    scene = ShadowScene.from_discs([[0.0, 0.5, 0]], [[0.0, 1, 0]], 0.2, backend=backend)
    p, n, ld = [[0.0, 0, 0]], [[0.0, 1, 0]], [[0.0, 1, 0]]
    assert not scene.light_visibility(p, n, ld, start=0.4, workers=1)[0, 0]
    assert scene.light_visibility(p, n, ld, start=0.6, workers=1)[0, 0]
    with pytest.raises(ValueError, match="start: expected a distance >= 0"):
        scene.light_visibility(p, n, ld, start=-1.0)


def test_surfels_do_not_shadow_themselves(backend):
    rng = np.random.default_rng(2)
    c = np.stack([rng.uniform(-1, 1, 200), np.zeros(200), rng.uniform(-1, 1, 200)], axis=1)
    n = np.tile([0.0, 1.0, 0.0], (200, 1))
    scene = ShadowScene.from_discs(c, n, 0.08, backend=backend)
    ld = np.array([[0.3, 0.9, 0.1], [0.0, 1.0, 0.0]])
    ld /= np.linalg.norm(ld, axis=1, keepdims=True)
    assert scene.light_visibility(c, n, ld, workers=1).all()


def test_shadowed_shading_kernel_matches_reference():
    rng = np.random.default_rng(3)
    n = 300
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    view = rng.normal(size=(n, 3))
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    alb = rng.random((n, 3))
    ls = LightSet(nrm[:11] * [1, -1, 1], rng.random((11, 3)), sh=rng.normal(size=(9, 3)))
    vis = rng.random((n, 11)) > 0.3
    for shininess in (16.0, 3.5):
        mat = Material(0.2, 0.8, 0.4, shininess)
        got = shade(nrm, view, alb, ls, mat, ambient=[0.1, 0.2, 0.3], visibility=vis)
        want = shade_visible_reference(
            nrm, view, alb, ls.directions, ls.colors, vis, ls.sh, np.array([0.1, 0.2, 0.3]), mat
        )
        # float32 kernel, polynomial exp2/log2 for the non-integer exponent: 1e-5 of the max.
        assert np.abs(got - want).max() <= 1e-5 * np.abs(want).max()
    # All visible is the unshadowed result.
    np.testing.assert_allclose(
        shade(nrm, view, alb, ls, mat, visibility=np.ones((n, 11), bool)),
        shade(nrm, view, alb, ls, mat),
        rtol=1e-5,
        atol=1e-6,
    )


def test_bad_shadow_input():
    _skip_without("open3d")
    v, f = _octahedron()
    with pytest.raises(ValueError, match="faces: indices must be in"):
        ShadowScene.from_mesh(v, f + 10)
    with pytest.raises(ValueError, match="triangles: expected shape"):
        ShadowScene(np.zeros((4, 3)))
    scene = ShadowScene.from_mesh(v, f)
    with pytest.raises(ValueError, match=r"normals: expected shape \(1, 3\)"):
        scene.light_visibility([[0.0, 0, 0]], [[0.0, 1, 0]] * 2, [[0.0, 1, 0]])
    with pytest.raises(ValueError, match="workers: expected an integer >= 1, got 0"):
        scene.light_visibility([[0.0, 0, 0]], [[0.0, 1, 0]], [[0.0, 1, 0]], workers=0)
    with pytest.raises(ValueError, match="backend: expected one of open3d, embreex, got 'optix'"):
        ShadowScene.from_mesh(v, f, "optix")
    n = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError, match=r"visibility: expected shape \(2, 1\)"):
        shade(
            n, n, n, LightSet([[0.0, 1, 0]], [[1.0, 1, 1]]), Material(), visibility=np.ones((1, 2))
        )


def test_missing_embreex_fails_clearly(monkeypatch):
    import hullsplat.lighting.shadows as shadows

    monkeypatch.setitem(sys.modules, "embreex", None)
    monkeypatch.delitem(sys.modules, "embreex.rtcore_scene", raising=False)
    monkeypatch.delitem(sys.modules, "embreex.mesh_construction", raising=False)
    v, f = _octahedron()
    with pytest.raises(ImportError, match="shadow rays need the optional package 'embreex'"):
        shadows.ShadowScene.from_mesh(v, f, "embreex")


def test_both_backends_block_the_same_rays():
    """Embree behind either binding: the same rays blocked on a disc scene of 3000 surfels
    around a sphere, traced from a ground plane and from the surfels themselves."""
    _skip_without("embreex")
    _skip_without("open3d")
    rng = np.random.default_rng(4)
    c = rng.normal(size=(3000, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    scenes = [ShadowScene.from_discs(c * 0.5, c, 0.03, segments=4, backend=b) for b in BACKENDS]
    pts, nrm = _ground(2000, rng)
    pts, nrm = np.concatenate([pts, c * 0.5]), np.concatenate([nrm, c])
    ld = rng.normal(size=(24, 3))
    ld /= np.linalg.norm(ld, axis=1, keepdims=True)
    vis = [s.light_visibility(pts, nrm, ld, bias=0.02, workers=1) for s in scenes]
    assert 0.1 < vis[0].mean() < 0.9  # both blocked and free pairs
    np.testing.assert_array_equal(vis[0], vis[1])


def test_shadow_rays_kernel_matches_reference():
    rng = np.random.default_rng(5)
    o = rng.normal(size=(400, 3)).astype(np.float32)
    n = rng.normal(size=(400, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    ld = rng.normal(size=(13, 3)).astype(np.float32)
    ld /= np.linalg.norm(ld, axis=1, keepdims=True)
    n[0] = [1, 0, 0]
    ld[0] = [0, 1, 0]  # n . l == 0 exactly: not above the surface
    for start in (0.0, 0.25):
        rays, pairs = shadow_rays(o, n, ld, np.float32(start))
        want_rays, want_pairs = shadow_rays_reference(o, n, ld, start)
        np.testing.assert_array_equal(pairs, want_pairs)
        # the same float32 products and sums, unless the compiler fuses one into an FMA
        np.testing.assert_allclose(rays, want_rays, rtol=1e-6, atol=1e-7)
        assert 0 not in pairs
    empty_rays, empty_pairs = shadow_rays(o[:0], n[:0], ld, np.float32(0.0))
    assert empty_rays.shape == (0, 6) and empty_pairs.shape == (0,)


def test_disc_kernel_matches_reference():
    rng = np.random.default_rng(6)
    c = rng.normal(size=(500, 3))
    n = rng.normal(size=(500, 3))
    n[:50, 0] = 5.0  # |n_x| >= 0.9 after normalising: the other helper axis
    r = rng.uniform(0.001, 0.05, 500)
    for segments in (3, 4, 6):
        got = disc_triangles(c, n, r, segments)
        want = disc_triangles_reference(c, n, r, segments)
        # float64 in both, the same formulas; float32 out: within one float32 rounding
        np.testing.assert_allclose(got, want, rtol=0, atol=4e-7 * np.abs(c).max())
