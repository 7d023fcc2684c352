"""The shading kernel against its numpy twin, analytic cases and bad input."""

import numpy as np
import pytest
from hullsplat.lighting._reference import sh_basis_reference, shade_reference
from hullsplat.lighting.lights import LightSet, Material
from hullsplat.lighting.shading import shade, shade_into


def _unit(a):
    return (a / np.linalg.norm(a, axis=-1, keepdims=True)).astype(np.float32)


def _random_case(rng, n=700, k=37, with_sh=True):
    normals = _unit(rng.normal(size=(n, 3)))
    view = _unit(rng.normal(size=(n, 3)))
    albedo = rng.random((n, 3)).astype(np.float32)
    lights = LightSet(
        _unit(rng.normal(size=(k, 3))),
        rng.random((k, 3)) * 2,
        sh=rng.normal(size=(9, 3)) if with_sh else None,
    )
    return normals, view, albedo, lights


@pytest.mark.parametrize("with_sh", [False, True])
@pytest.mark.parametrize("shininess", [0.0, 1.0, 7.0, 32.0, 200.0, 2.5, 300.0])
def test_kernel_matches_reference(with_sh, shininess):
    rng = np.random.default_rng(int(shininess * 10) + with_sh)
    # k = 37 exercises the blocks of four lights and the remainder loop.
    normals, view, albedo, lights = _random_case(rng, with_sh=with_sh)
    mat = Material(ambient=0.3, diffuse=0.8, specular=0.6, shininess=shininess)
    amb = np.array([0.2, 0.1, 0.4], np.float32)
    got = shade(normals, view, albedo, lights, mat, ambient=amb)
    want = shade_reference(
        normals, view, albedo, lights.directions, lights.colors, lights.sh, amb, mat
    )
    assert got.dtype == np.float32 and got.shape == want.shape
    # float32 accumulation of ~40 terms and r.v rounded to 2^-24: the power x^n magnifies the
    # relative error by n (x^n with x = 1 - eps), so allow 4 n 2^-24 of the largest value
    # (plus 1e-5 for the sums and the polynomial exp2/log2 used for non-integer n).
    scale = np.abs(want).max()
    tol = (1e-5 + 4 * max(shininess, 1) * 2.0**-24) * scale
    assert np.abs(got - want).max() <= tol


def test_in_place_variant_writes_the_given_buffer():
    rng = np.random.default_rng(3)
    normals, view, albedo, lights = _random_case(rng, n=300, k=8, with_sh=False)
    mat = Material(specular=0.5)
    out = np.full((300, 3), np.nan, np.float32)
    res = shade_into(out, normals, view, albedo, lights, mat)
    assert res is out
    np.testing.assert_array_equal(out, shade(normals, view, albedo, lights, mat))


def test_white_lambertian_under_uniform_light_returns_its_radiance():
    # A uniform environment of radiance L as a dense light set (every texel of a map):
    # irradiance pi L, so a white Lambertian surface returns L (the 1/pi normalisation).
    from hullsplat.lighting.envmap import texel_directions, texel_solid_angles

    h = 64
    dirs = texel_directions(h).reshape(-1, 3)
    omega = texel_solid_angles(h).reshape(-1)
    radiance = np.array([0.5, 1.0, 2.0])
    lights = LightSet(dirs, omega[:, None] * radiance)
    normals = _unit(np.random.default_rng(0).normal(size=(50, 3)))
    out = shade(normals, normals, np.ones_like(normals), lights, Material())
    # The texel sum of the clamped cosine at 64 x 128 is within 0.1% of pi (measured 3e-4).
    np.testing.assert_allclose(out, np.broadcast_to(radiance, out.shape), rtol=2e-3)


def test_single_light_analytic_values():
    # One light at 60 degrees from the normal, viewer on the mirror direction: diffuse
    # k_d a/pi cos60 L, specular k_s (n+2)/(2pi) L (r.v = 1).
    n = np.array([[0.0, 1.0, 0.0]], np.float32)
    l_dir = np.array([np.sin(np.pi / 3), np.cos(np.pi / 3), 0.0])
    v = np.array([[-np.sin(np.pi / 3), np.cos(np.pi / 3), 0.0]], np.float32)
    lights = LightSet(l_dir[None], [[1.0, 2.0, 3.0]])
    mat = Material(ambient=0.0, diffuse=0.7, specular=0.2, shininess=10)
    out = shade(n, v, np.array([[0.5, 0.5, 0.5]], np.float32), lights, mat)
    want = 0.7 * 0.5 / np.pi * 0.5 * np.array([1, 2, 3]) + 0.2 * 12 / (2 * np.pi) * np.array(
        [1, 2, 3]
    )
    np.testing.assert_allclose(out[0], want, rtol=1e-5)  # float32 rounding only


def test_lights_below_the_surface_contribute_nothing():
    n = np.array([[0.0, 0.0, 1.0]], np.float32)
    lights = LightSet([[0.0, 0.0, -1.0], [0.6, 0.0, -0.8]], [[5.0, 5, 5], [1.0, 1, 1]])
    out = shade(n, n, np.ones_like(n), lights, Material(specular=1.0, shininess=1))
    assert np.all(out == 0)


def test_sh_term_is_clamped_and_added():
    rng = np.random.default_rng(5)
    normals = _unit(rng.normal(size=(200, 3)))
    sh = rng.normal(size=(9, 3)).astype(np.float32)
    lights = LightSet(np.zeros((0, 3)), np.zeros((0, 3)), sh=sh)
    out = shade(normals, normals, np.ones_like(normals), lights, Material())
    want = np.maximum(sh_basis_reference(normals.astype(np.float64)) @ sh, 0) / np.pi
    np.testing.assert_allclose(out, want, rtol=1e-5, atol=1e-6)  # float32 rounding


def test_no_points_and_no_lights():
    empty = np.zeros((0, 3), np.float32)
    lights = LightSet(empty, empty)
    assert shade(empty, empty, empty, lights, Material()).shape == (0, 3)
    n = np.array([[0.0, 0, 1]], np.float32)
    out = shade(n, n, n, lights, Material(ambient=1.0), ambient=[1, 2, 3])
    np.testing.assert_allclose(out, [[0, 0, 3]])


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("normals", np.zeros((5, 2)), "normals: expected shape"),
        ("view_dirs", np.zeros((4, 3)), r"view_dirs: expected shape \(5, 3\)"),
        ("albedo", np.zeros((5,)), "albedo: expected shape"),
        ("ambient", [1.0, 2.0], "ambient: expected 3 values"),
        ("out", np.zeros((5, 3), np.float64), "out: expected a writeable"),
    ],
)
def test_bad_input_is_named(field, value, match):
    rng = np.random.default_rng(1)
    normals, view, albedo, lights = _random_case(rng, n=5, k=3)
    kwargs = dict(normals=normals, view_dirs=view, albedo=albedo, lights=lights)
    kwargs["material"] = Material()
    kwargs[field] = value
    with pytest.raises(ValueError, match=match):
        shade(**kwargs)


def test_wrong_types_are_rejected():
    n = np.zeros((1, 3), np.float32)
    with pytest.raises(TypeError, match="lights: expected a LightSet"):
        shade(n, n, n, [[0, 0, 1]], Material())
    with pytest.raises(TypeError, match="material: expected a Material"):
        shade(n, n, n, LightSet(n + [[0, 0, 1]], n), 32.0)
