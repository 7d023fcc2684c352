import cv2
import numpy as np
import pytest
from hullsplat.hull.camera import Camera


def random_camera(rng, width=640, height=480, skew=True) -> Camera:
    eye = rng.normal(size=3)
    eye = eye / np.linalg.norm(eye) * rng.uniform(2, 6)
    K = np.array(
        [
            [rng.uniform(300, 900), rng.uniform(-2, 2) if skew else 0.0, rng.uniform(200, 400)],
            [0, rng.uniform(300, 900), rng.uniform(150, 300)],
            [0, 0, 1],
        ]
    )
    up = rng.normal(size=3)
    return Camera.look_at(eye, rng.normal(size=3) * 0.1, up, width=width, height=height, K=K)


def test_look_at_points_the_optical_axis_at_the_target():
    cam = Camera.look_at([0, 0, 5], [0, 0, 0], width=100, height=80, fov_y_deg=60)
    uv, depth, valid = cam.project(np.array([[0.0, 0, 0], [0, 1, 0]]))
    assert valid.all()
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy], atol=1e-12)
    assert depth[0] == pytest.approx(5)
    assert uv[1, 1] < cam.cy  # +Y (world up) is image up (smaller row)
    assert np.linalg.det(cam.R) == pytest.approx(1)


def test_projection_matches_cv2_project_points():
    rng = np.random.default_rng(1)
    for _ in range(20):
        cam = random_camera(rng, skew=False)  # cv2.projectPoints has no skew term
        pts = rng.normal(size=(50, 3)) * 0.5
        uv, _, valid = cam.project(pts)
        rvec, _ = cv2.Rodrigues(cam.R)
        ref, _ = cv2.projectPoints(pts[valid], rvec, cam.t, cam.K, None)
        np.testing.assert_allclose(uv[valid], ref[:, 0], atol=1e-9)


def test_points_behind_the_camera_are_invalid():
    cam = Camera.look_at([0, 0, 5], [0, 0, 0], width=64, height=64, fov_y_deg=40)
    uv, depth, valid = cam.project(np.array([[0, 0, 6.0], [0, 0, 4.0]]))
    assert valid.tolist() == [False, True]
    assert np.isnan(uv[0]).all() and depth[0] < 0


def test_decomposing_projection_matrices_recovers_k_r_t():
    rng = np.random.default_rng(2)
    for _ in range(100):
        cam = random_camera(rng)
        scale = rng.uniform(-10, 10)  # P is defined up to scale, sign included
        dec = Camera.from_projection(cam.P * scale, cam.width, cam.height)
        np.testing.assert_allclose(dec.K, cam.K, atol=1e-9 * np.abs(cam.K).max())
        np.testing.assert_allclose(dec.R, cam.R, atol=1e-9)
        np.testing.assert_allclose(dec.t, cam.t, atol=1e-9)


def test_rank_deficient_projection_is_refused():
    P = np.zeros((3, 4))
    P[0, 0] = P[1, 1] = 1
    with pytest.raises(ValueError, match="rank 3"):
        Camera.from_projection(P, 10, 10)


def test_nan_in_a_camera_matrix_is_refused():
    K = np.eye(3)
    K[0, 2] = np.nan
    with pytest.raises(ValueError, match="K: expected finite"):
        Camera(K, np.eye(3), np.zeros(3), 10, 10)


def test_opengl_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(20):
        cam = random_camera(rng)
        back = Camera.from_opengl_c2w(cam.to_opengl_c2w(), cam.K, cam.width, cam.height)
        np.testing.assert_allclose(back.R, cam.R, atol=1e-9)
        np.testing.assert_allclose(back.t, cam.t, atol=1e-9)
    # OpenGL looks down -z: the c2w's third column points backward, away from the target.
    cam = Camera.look_at([0, 0, 5], [0, 0, 0], width=64, height=64, fov_y_deg=40)
    np.testing.assert_allclose(cam.to_opengl_c2w()[:3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(cam.to_opengl_c2w()[:3, 1], [0, 1, 0], atol=1e-12)


def test_pixel_rays_pass_through_projected_points():
    rng = np.random.default_rng(4)
    cam = random_camera(rng)
    pts = rng.normal(size=(30, 3)) * 0.3
    uv, depth, _ = cam.project(pts)
    origin, dirs = cam.pixel_rays(uv)
    expected = (pts - origin) / np.linalg.norm(pts - origin, axis=1, keepdims=True)
    np.testing.assert_allclose(dirs, expected, atol=1e-9)
    _, grid = cam.pixel_rays()
    assert grid.shape == (cam.height, cam.width, 3)
    # camera_rays * depth gives camera-space points of the same pixels
    rays = cam.camera_rays()
    u, v = 17, 23
    p_cam = rays[v, u] * 2.0
    uv2, d2, _ = cam.project(((p_cam - cam.t) @ cam.R)[None])
    np.testing.assert_allclose(uv2[0], [u, v], atol=1e-9)
    assert d2[0] == pytest.approx(2.0)


def test_scale_and_crop_keep_projections_consistent():
    rng = np.random.default_rng(5)
    cam = random_camera(rng, 640, 480)
    pts = rng.normal(size=(20, 3)) * 0.3
    uv, _, _ = cam.project(pts)
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    uv_half, _, _ = half.project(pts)
    np.testing.assert_allclose(uv_half, (uv + 0.5) * 0.5 - 0.5, atol=1e-9)
    crop = cam.cropped(100, 50, 200, 100)
    uv_crop, _, _ = crop.project(pts)
    np.testing.assert_allclose(uv_crop, uv - [100, 50], atol=1e-9)


def test_derived_values_are_kept_and_equal_checked_ones():
    cam = random_camera(np.random.default_rng(8), 640, 480)
    half = cam.scaled(0.5)
    assert cam.scaled(0.5) is half  # made once per factor
    # the unchecked construction gives the camera the checked one would
    assert half == Camera(half.K, half.R, half.t, half.width, half.height)
    np.testing.assert_array_equal(cam.P, cam.K @ np.hstack([cam.R, cam.t[:, None]]))
    np.testing.assert_array_equal(cam.center, -cam.R.T @ cam.t)
    for arr in (half.K, half.R, half.t, cam.P, cam.center):
        assert not arr.flags.writeable
    with pytest.raises(ValueError, match="leaves no pixel"):
        cam.scaled(1e-4)


def test_dict_round_trip_and_missing_fields():
    cam = random_camera(np.random.default_rng(6))
    assert Camera.from_dict(cam.to_dict()) == cam
    d = cam.to_dict()
    del d["R"]
    with pytest.raises(ValueError, match="cams/3: missing field"):
        Camera.from_dict(d, "cams/3")


def test_a_camera_holds_its_matrices_in_c_order_read_only():
    """One memory layout whatever the caller gave (a kernel compiles once per layout)."""
    rot = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]])
    cam = Camera(np.asfortranarray(K), rot.T, np.zeros(3), 64, 48)  # rot.T: Fortran order
    for name in ("K", "R", "t"):
        arr = getattr(cam, name)
        assert arr.flags.c_contiguous and not arr.flags.writeable, name
    np.testing.assert_array_equal(cam.R, rot.T)
    half = cam.scaled(0.5)
    assert half.R.flags.c_contiguous and half.K.flags.c_contiguous
