"""Environment maps: conversions, rotation, solid-angle-weighted downsampling, files."""

import numpy as np
import pytest
from _lighting_helpers import smooth_env
from hullsplat.lighting.envmap import (
    EnvironmentMap,
    angular_directions,
    angular_to_latlong,
    direction_to_angular,
    latlong_to_angular,
    load_environment,
    mirrorball_to_latlong,
    resample_latlong,
    texel_directions,
    texel_solid_angles,
)
from hullsplat.lighting.hdr_io import write_hdr


def _rel_rms(a, b):
    return np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2))


def test_solid_angles_sum_to_four_pi():
    assert texel_solid_angles(16).sum() == pytest.approx(4 * np.pi, rel=1e-12)


@pytest.mark.parametrize("h_out", [8, 16, 24, 40])
def test_downsampling_keeps_the_integral_of_radiance(h_out):
    rng = np.random.default_rng(0)
    env = EnvironmentMap(rng.random((32, 64, 3)).astype(np.float32) ** 4)
    down = env.downsampled(h_out)
    assert down.data.shape == (h_out, 2 * h_out, 3)
    # float32 storage of the result: 1e-6 relative.
    np.testing.assert_allclose(down.total_power(), env.total_power(), rtol=1e-5)


def test_downsampling_by_two_is_the_solid_angle_weighted_mean():
    rng = np.random.default_rng(1)
    data = rng.random((8, 16, 3))
    out = resample_latlong(data, 4)
    w = texel_solid_angles(8)
    blk = (data[2:4, 6:8] * w[2:4, 6:8, None]).sum(axis=(0, 1)) / w[2:4, 6:8].sum()
    np.testing.assert_allclose(out[1, 3], blk, rtol=1e-6)  # float32 result


def test_angular_map_round_trip():
    env = smooth_env(32)
    ang = latlong_to_angular(env, 256)
    back = angular_to_latlong(ang, 32)
    # Bilinear resampling twice of a smooth map; the direction straight behind (the disc's
    # rim) is resampled from a thin ring, so the rows within 20 deg of -Z are left out.
    d = texel_directions(32)
    keep = d[..., 2] > -np.cos(np.radians(20))
    assert _rel_rms(back.data[keep], env.data[keep]) < 0.01


def test_angular_convention_centre_is_plus_z_and_right_is_plus_x():
    d, inside = angular_directions(101)
    np.testing.assert_allclose(d[50, 50], [0, 0, 1], atol=1e-12)
    assert d[50, 75, 0] > 0.9 and abs(d[50, 75, 1]) < 1e-9  # halfway right: +X
    assert d[25, 50, 1] > 0.9  # halfway up: +Y
    assert not inside[0, 0]
    x, y = direction_to_angular(np.array([0.0, 0.0, 1.0]), 100)
    assert (x, y) == pytest.approx((50, 50))


def test_mirrorball_orthographic_conversion_matches_the_angular_one():
    env = smooth_env(32)
    size = 256
    c = (np.arange(size) + 0.5) / size * 2 - 1
    u, v = np.meshgrid(c, -c)
    r2 = u * u + v * v
    n = np.stack([u, v, np.sqrt(np.maximum(1 - r2, 0))], axis=-1)
    d = 2 * n[..., 2:3] * n - np.array([0, 0, 1.0])  # reflect the view ray (0, 0, -1)
    ball = np.zeros((size, size, 3), np.float32)
    ball[r2 < 1] = env.lookup(d[r2 < 1])
    back = mirrorball_to_latlong(ball, 32)
    keep = texel_directions(32)[..., 2] > -np.cos(np.radians(30))  # rim compression
    assert _rel_rms(back.data[keep], env.data[keep]) < 0.01


def test_rotation_moves_a_light_right_handed_about_y():
    env = smooth_env(32)
    rot90 = np.array([[0, 0, 1.0], [0, 1, 0], [-1.0, 0, 0]])  # R_y(90 deg): +X -> -Z
    turned = env.rotated(rot90)
    d = np.array([[1.0, 0.0, 0.0]])
    np.testing.assert_allclose(turned.lookup(d @ rot90.T), env.lookup(d), rtol=0.02)
    same = env.rotated_y(np.pi / 2)
    np.testing.assert_allclose(same.data, turned.data, rtol=1e-5, atol=1e-6)


def test_rotation_rejects_a_non_rotation():
    with pytest.raises(ValueError, match="rotation: expected an orthonormal"):
        smooth_env(8).rotated(np.diag([1.0, 1.0, -1.0]))


def test_real_probes_load(real_data):
    grace = load_environment(real_data / "probes" / "grace_probe_angular_1000.hdr", height=64)
    assert grace.data.shape == (64, 128, 3)
    # Grace is a true HDR map: small windows hundreds of times brighter than the mean.
    assert grace.data.max() > 100 * grace.data.mean()
    pisa = load_environment(real_data / "probes" / "latlong" / "pisa_256x128.hdr")
    assert pisa.data.shape == (128, 256, 3)


@pytest.mark.parametrize(
    "value,match", [(np.nan, "NaN"), (np.inf, "Inf"), (-1.0, "negative values")]
)
def test_bad_values_in_an_hdr_file_are_named(tmp_path, value, match):
    data = np.ones((8, 16, 3), np.float32)
    data[3, 4, 1] = value
    path = tmp_path / "bad.exr"
    write_hdr(path, data)
    with pytest.raises(ValueError, match=match) as info:
        load_environment(path)
    assert "bad.exr" in str(info.value)


def test_wrong_map_shapes_are_rejected(tmp_path):
    path = tmp_path / "odd.exr"
    write_hdr(path, np.ones((10, 30, 3), np.float32))
    with pytest.raises(ValueError, match="odd.exr: expected a 2:1 lat-long or a square"):
        load_environment(path)
    with pytest.raises(ValueError, match="expected a lat-long map of shape"):
        load_environment(path, format="latlong")
    with pytest.raises(ValueError, match=r"expected a lat-long map of shape \(H, 2H, 3\)"):
        EnvironmentMap(np.ones((8, 8, 3)))
    with pytest.raises(ValueError, match="image: expected a square image"):
        angular_to_latlong(np.ones((8, 10, 3), np.float32), 4)
