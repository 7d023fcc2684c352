"""Embree shadow rays and shadowed shading."""

import sys

import numpy as np
import pytest

from lighting._reference import shade_visible_reference
from lighting.lights import LightSet, Material
from lighting.shading import shade

embreex = pytest.importorskip("embreex")
from lighting.shadows import ShadowScene, disc_triangles, shutdown_workers  # noqa: E402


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


def test_mesh_occlusion_against_bounding_spheres():
    v, f = _octahedron()
    scene = ShadowScene.from_mesh(v, f)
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


def test_lights_below_the_surface_are_not_visible():
    v, f = _octahedron()
    scene = ShadowScene.from_mesh(v, f)
    vis = scene.light_visibility(
        [[3.0, 0, 0]], [[1.0, 0, 0]], [[-1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 0]]
    )
    np.testing.assert_array_equal(vis, [[False, False, True]])


def test_two_workers_give_the_same_answer():
    v, f = _octahedron()
    scene = ShadowScene.from_mesh(v, f)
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


def test_discs_cast_shadows_and_keep_their_area():
    tri = disc_triangles([[0.0, 0, 0]], [[0.0, 1, 0]], 0.3, segments=6)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert area.sum() == pytest.approx(np.pi * 0.09, rel=1e-5)
    scene = ShadowScene.from_discs([[0.0, 0, 0]], [[0.0, 1, 0]], 0.3)
    vis = scene.light_visibility([[0.0, -1, 0], [1.0, -1, 0]], [[0.0, 1, 0]] * 2, [[0.0, 1, 0]])
    np.testing.assert_array_equal(vis[:, 0], [False, True])


def test_surfels_do_not_shadow_themselves():
    rng = np.random.default_rng(2)
    c = np.stack([rng.uniform(-1, 1, 200), np.zeros(200), rng.uniform(-1, 1, 200)], axis=1)
    n = np.tile([0.0, 1.0, 0.0], (200, 1))
    scene = ShadowScene.from_discs(c, n, 0.08)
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
    v, f = _octahedron()
    with pytest.raises(ValueError, match="faces: indices must be in"):
        ShadowScene.from_mesh(v, f + 10)
    with pytest.raises(ValueError, match="triangles: expected shape"):
        ShadowScene(np.zeros((4, 3)))
    scene = ShadowScene.from_mesh(v, f)
    with pytest.raises(ValueError, match=r"normals: expected shape \(1, 3\)"):
        scene.light_visibility([[0.0, 0, 0]], [[0.0, 1, 0]] * 2, [[0.0, 1, 0]])
    n = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError, match=r"visibility: expected shape \(2, 1\)"):
        shade(
            n, n, n, LightSet([[0.0, 1, 0]], [[1.0, 1, 1]]), Material(), visibility=np.ones((1, 2))
        )


def test_missing_embreex_fails_clearly(monkeypatch):
    import lighting.shadows as shadows

    monkeypatch.setitem(sys.modules, "embreex", None)
    monkeypatch.delitem(sys.modules, "embreex.rtcore_scene", raising=False)
    monkeypatch.delitem(sys.modules, "embreex.mesh_construction", raising=False)
    v, f = _octahedron()
    with pytest.raises(ImportError, match="shadow rays need the optional package 'embreex'"):
        shadows.ShadowScene.from_mesh(v, f)
