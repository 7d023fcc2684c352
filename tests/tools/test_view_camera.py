"""tools/view.py without a browser: viser's camera <-> hullsplat's Camera, the --size
option, and the pictures the GUI shows (maps of the view, the sampled lights)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.lighting.lights import LightSet
from hullsplat.tools.view import (
    camera_from_viser,
    display_image,
    lights_image,
    parse_size,
    viser_from_camera,
)


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def _camera(rng, width=512, height=384, fx=600.0, fy=600.0) -> Camera:
    K = np.array([[fx, 0, (width - 1) / 2], [0, fy, (height - 1) / 2], [0, 0, 1]])
    return Camera(K, _rotation(rng), rng.normal(size=3), width, height)


@pytest.mark.parametrize("fx", [600.0, 450.0])  # square pixels, and a canvas of another aspect
def test_round_trip_through_viser(fx):
    rng = np.random.default_rng(21)
    for _ in range(20):
        cam = _camera(rng, fx=fx)
        back = camera_from_viser(*viser_from_camera(cam), (cam.width, cam.height))
        # 1e-9: float64 rounding through a quaternion and a tangent (measured ~1e-13)
        np.testing.assert_allclose(back.R, cam.R, atol=1e-9)
        np.testing.assert_allclose(back.t, cam.t, atol=1e-9)
        np.testing.assert_allclose(back.K, cam.K, atol=1e-9)
        assert (back.width, back.height) == (cam.width, cam.height)


def test_the_quaternion_is_visers_camera_to_world_rotation():
    """An independent check of the convention: viser's own SO3 of the wxyz we give it is
    the camera-to-world rotation, and its axes are OpenCV's (+z forward, +y down)."""
    tf = pytest.importorskip("viser.transforms")
    rng = np.random.default_rng(3)
    for _ in range(10):
        cam = _camera(rng)
        position, wxyz, _, _ = viser_from_camera(cam)
        # 1e-12: one quaternion <-> matrix conversion in float64
        np.testing.assert_allclose(tf.SO3(wxyz).as_matrix(), cam.R.T, atol=1e-12)
        np.testing.assert_allclose(position, cam.center, atol=1e-12)


def test_analytic_camera_at_the_origin():
    # the identity rotation: looking down +z with +y down, a vertical field of view of 90
    # degrees over 100 rows puts the edge of the frustum (y = z) at the top edge, v = -0.5
    cam = camera_from_viser((0, 0, 0), (1, 0, 0, 0), math.pi / 2, 1.0, (100, 100))
    np.testing.assert_allclose(cam.K[1, 1], 50.0)
    uv, _, _ = cam.project(np.array([[0.0, 0.0, 2.0], [0.0, -1.0, 1.0], [1.0, 0.0, 1.0]]))
    # 1e-9: exact arithmetic in float64
    np.testing.assert_allclose(uv, [[49.5, 49.5], [49.5, -0.5], [99.5, 49.5]], atol=1e-9)


def test_a_wide_canvas_squeezes_the_pixels():
    # a 2:1 canvas over a 512x512 image: each image pixel covers two canvas pixels across,
    # so fx is half of fy and the horizontal half-angle is atan(2 tan(fov / 2))
    cam = camera_from_viser((0, 0, 0), (1, 0, 0, 0), math.radians(60), 2.0, (512, 512))
    np.testing.assert_allclose(cam.fx, cam.fy / 2)
    np.testing.assert_allclose(cam.K[:2, 2], [255.5, 255.5])


def test_a_quaternion_of_any_length_is_normalised():
    a = camera_from_viser((1, 2, 3), (0.3, 0.1, -0.5, 0.2), 1.0, 1.0, (64, 64))
    b = camera_from_viser((1, 2, 3), (3.0, 1.0, -5.0, 2.0), 1.0, 1.0, (64, 64))
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)  # the same rotation, rounded alike


@pytest.mark.parametrize(
    "args, name",
    [
        (((0, 0), (1, 0, 0, 0), 1.0, 1.0, (64, 64)), "position"),
        (((0, 0, np.nan), (1, 0, 0, 0), 1.0, 1.0, (64, 64)), "position"),
        (((0, 0, 0), (0, 0, 0, 0), 1.0, 1.0, (64, 64)), "wxyz"),
        (((0, 0, 0), (1, 0, 0, 0), 0.0, 1.0, (64, 64)), "fov"),
        (((0, 0, 0), (1, 0, 0, 0), math.pi, 1.0, (64, 64)), "fov"),
        (((0, 0, 0), (1, 0, 0, 0), 1.0, 0.0, (64, 64)), "aspect"),
        (((0, 0, 0), (1, 0, 0, 0), 1.0, 1.0, (0, 64)), "size"),
    ],
)
def test_bad_viser_cameras_are_refused_by_name(args, name):
    with pytest.raises(ValueError, match=rf"^{name}: expected"):
        camera_from_viser(*args)


def test_parse_size():
    assert parse_size("512x512") == (512, 512)
    assert parse_size("640X360") == (640, 360)
    for bad in ("512", "512x", "axb", "8x8", "100000x10"):
        with pytest.raises(ValueError, match="^--size: expected"):
            parse_size(bad)


class _Result:
    """The fields of a FrameResult that display_image reads."""

    def __init__(self):
        self.image = np.full((4, 4, 3), 0.5, np.float32)
        self.color = np.zeros((4, 4, 3), np.float32)
        self.depth = np.full((4, 4), np.nan, np.float32)
        self.depth[1, 1], self.depth[2, 2] = 1.0, 3.0
        self.normals = np.zeros((4, 4, 3), np.float32)
        self.normals[1, 1] = (0, 0, -1)


def test_display_image_maps():
    r = _Result()
    relit = display_image(r, "relit")
    assert relit.dtype == np.uint8 and relit.shape == (4, 4, 3)
    assert relit[0, 0, 0] == 188  # sRGB code of linear 0.5 (IEC 61966-2-1: 0.7354 * 255)
    depth = display_image(r, "depth")
    assert depth[1, 1, 0] == 255 and depth[2, 2, 0] == 40 and depth[0, 0, 0] == 0  # near, far, none
    normals = display_image(r, "normals")
    assert tuple(normals[1, 1]) == (127, 127, 0) and tuple(normals[0, 0]) == (0, 0, 0)
    with pytest.raises(ValueError, match="^show: expected"):
        display_image(r, "albedo")


def test_lights_image_draws_a_light_where_it_is():
    # a light toward -Z: phi = atan2(0, 1) = 0 -> column W / 2; theta = 90 deg -> row H / 2
    lights = LightSet(np.array([[0.0, 0.0, -1.0]]), np.array([[1.0, 1.0, 1.0]]))
    pic = lights_image(None, lights, height=64)
    assert pic.shape == (64, 128, 3)
    ring = pic[28:37, 60:69].astype(int)
    assert (ring[..., 0] - ring[..., 2]).max() > 100  # red drawn there
    assert np.all(pic[5:20, 5:40] == 30)  # the rest is the dark map
