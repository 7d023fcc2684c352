"""Environments (procedural sky, real probes) and the synthetic mirror-ball video."""

import math

import numpy as np
import pytest
from hullsplat.datasets_synth.environment import (
    ball_geometry,
    environment_at,
    light_colors,
    render_probe,
    sky,
    tone_map,
)
from hullsplat.datasets_synth.recipe import EnvironmentSpec, ProbeSpec, RecipeError, load_recipe
from hullsplat.lighting.envmap import EnvironmentMap, direction_to_latlong, latlong_to_direction
from hullsplat.lighting.mirrorball import render_mirror_ball

BLACK = (0.0, 0.0, 0.0)


def _reflection_point(eye, centre, radius, d, iterations=100):
    """Independent solve of the mirror geometry: the ball point whose reflection of the ray
    from ``eye`` leaves in direction ``d``. With v the unit view ray and N the normal,
    d = v - 2 (v.N) N, so N is parallel to d - v; iterate N <- unit(d - v(N))."""
    n = d - (centre - eye) / np.linalg.norm(centre - eye)
    n /= np.linalg.norm(n)
    for _ in range(iterations):
        e = centre + radius * n
        v = (e - eye) / np.linalg.norm(e - eye)
        n = d - v
        n /= np.linalg.norm(n)
    return centre + radius * n


def test_one_bright_texel_lights_the_ball_exactly_where_the_geometry_says():
    spec = ProbeSpec(
        width=160,
        height=120,
        occluder_deg=0.0,
        background_top=BLACK,
        background_bottom=BLACK,
        center=(0.2, 1.0, -0.3),
        azimuth_deg=35.0,
        elevation_deg=10.0,
    )
    g = ball_geometry(spec)
    cam = g.camera
    centre = np.asarray(spec.center)
    to_cam = (cam.center - centre) / np.linalg.norm(cam.center - centre)
    h, w = 256, 512  # a texel is 0.7 deg: far smaller than a ball pixel (2.7 deg or more)
    ys, xs = np.nonzero(g.hit)
    rng = np.random.default_rng(5)
    tested = 0
    for k in rng.permutation(len(ys)):
        d_pix = g.directions[k].astype(np.float64)
        angle = math.degrees(math.acos(np.clip(d_pix @ to_cam, -1, 1)))
        if not 20 < angle < 110:  # away from the camera's reflection and the squeezed rim
            continue
        u, v = direction_to_latlong(d_pix, w, h)
        i, j = int(v), int(u)
        data = np.zeros((h, w, 3), np.float32)
        data[i, j] = 1000.0
        image, hit = render_probe(EnvironmentMap(data), spec, supersample=1)  # centres
        texel_dir = latlong_to_direction(j + 0.5, i + 0.5, w, h)
        e = _reflection_point(cam.center, centre, spec.radius_m, texel_dir)
        uv, _, _ = cam.project(e[None])
        bright = np.argwhere(image.max(axis=2) > 0)[:, ::-1]  # (x, y)
        assert len(bright) > 0
        # Within one pixel of the predicted point (Chebyshev distance) and nowhere else.
        assert np.abs(bright - uv[0]).max() <= 1.0, (bright, uv)
        brightest = np.unravel_index(np.argmax(image.max(axis=2)), hit.shape)[::-1]
        assert np.abs(np.asarray(brightest) - uv[0]).max() <= 1.0
        tested += 1
        if tested == 6:
            break
    assert tested == 6


def test_render_probe_equals_lightings_mirror_ball():
    r = load_recipe("tiny")
    env = environment_at(r.environment, r.seed, 0.4)
    image, hit = render_probe(env, r.probe, supersample=1)  # each pixel's centre
    g = ball_geometry(r.probe)
    ref, ref_hit = render_mirror_ball(
        env,
        g.camera,
        r.probe.center,
        r.probe.radius_m,
        background=g.background,
        occluder_deg=r.probe.occluder_deg,
        occluder_color=r.probe.occluder_color,
    )
    assert np.array_equal(hit, ref_hit)
    assert np.array_equal(image, ref)


def _render_probe_area_reference(env, spec, ss):
    """Each pixel the mean of ss x ss point samples, one environment lookup at a time."""
    from hullsplat.lighting.mirrorball import reflected_directions_at

    g = ball_geometry(spec)
    cam = g.camera
    centre = np.asarray(spec.center, np.float64)
    to_cam = cam.center - centre
    to_cam /= np.linalg.norm(to_cam)
    ys, xs = np.mgrid[0 : spec.height, 0 : spec.width].astype(np.float64)
    acc = np.zeros((spec.height, spec.width, 3))
    off = (np.arange(ss) + 0.5) / ss - 0.5
    for oy in off:
        for ox in off:
            d, hit = reflected_directions_at(cam, centre, spec.radius_m, xs + ox, ys + oy)
            val = g.background.astype(np.float64).copy()
            val[hit] = env.lookup(d[hit])
            val[hit & (d @ to_cam > math.cos(math.radians(spec.occluder_deg)))] = (
                spec.occluder_color
            )
            acc += val
    return acc / ss**2


def test_render_probe_integrates_each_pixels_area():
    r = load_recipe("tiny")
    env = environment_at(r.environment, r.seed, 0.4)
    assert r.probe.supersample == 2  # the data sets' frames
    for ss in (2, 3):
        got, hit = render_probe(env, r.probe, supersample=ss)
        np.testing.assert_array_equal(hit, ball_geometry(r.probe).hit)
        # float32 weights and sums against float64 ones
        np.testing.assert_allclose(
            got, _render_probe_area_reference(env, r.probe, ss), rtol=1e-5, atol=1e-6
        )
    np.testing.assert_array_equal(
        render_probe(env, r.probe)[0], render_probe(env, r.probe, supersample=2)[0]
    )


def test_probe_background_and_camera_reflection():
    spec = ProbeSpec(width=160, height=120, occluder_deg=6.0, occluder_color=(0.5, 0.0, 0.0))
    env = EnvironmentMap(np.full((16, 32, 3), 2.0, np.float32))
    image, hit = render_probe(env, spec, supersample=1)  # no rim pixels half background
    # Around the ball: the vertical gradient from background_top to background_bottom.
    np.testing.assert_allclose(image[0, 0], spec.background_top, rtol=1e-6)
    np.testing.assert_allclose(image[-1, 0], spec.background_bottom, rtol=1e-6)
    assert not hit[0].any() and not hit[-1].any()
    # The camera sees itself at the ball's centre, as in a photograph; elsewhere the ball
    # shows the (uniform) environment.
    uv, _, _ = ball_geometry(spec).camera.project(np.asarray(spec.center)[None])
    cx, cy = np.round(uv[0]).astype(int)
    np.testing.assert_array_equal(image[cy, cx], np.float32([0.5, 0.0, 0.0]))
    assert np.allclose(image[hit & (image[..., 1] > 0)], 2.0)
    blocked = hit & (image[..., 1] == 0)
    # A 6 deg cone of reflected directions covers a disc of about r sin(3 deg) on the ball.
    ball_px = hit.sum()
    expected = ball_px * math.sin(math.radians(3.0)) ** 2
    assert 0.5 * expected < blocked.sum() < 2.0 * expected


def test_preview_is_8bit_and_keeps_the_hue_of_bright_lights():
    hdr = np.zeros((4, 4, 3), np.float32)
    hdr[0, 0] = (60.0, 6.0, 6.0)  # a bright red light
    hdr[1, 1] = (0.18, 0.18, 0.18)
    out = tone_map(hdr, 1.0)
    assert out.dtype == np.uint8 and out.shape == (4, 4, 3)
    assert out[0, 0, 0] == 255 and out[0, 0, 1] < 170  # still red (per-channel: white)
    assert out[2, 2].tolist() == [0, 0, 0]
    assert 0 < out[1, 1, 0] == out[1, 1, 1] < 255


def test_sky_is_deterministic_and_its_lights_move():
    spec = EnvironmentSpec(height=32)
    a, b = sky(spec, 3, 0.0), sky(spec, 3, 0.0)
    assert np.array_equal(a.data, b.data)
    assert a.data.shape == (32, 64, 3)
    later = sky(spec, 3, 2.0)
    assert np.abs(later.data - a.data).max() > 1.0
    assert light_colors(spec, 3) != light_colors(spec, 4)
    assert not np.array_equal(sky(spec, 4, 0.0).data, a.data)


def test_sky_has_its_sun_where_the_spec_says():
    spec = EnvironmentSpec(height=128, num_lights=0)
    t = 3.0
    env = sky(spec, 0, t)
    az = math.radians(spec.sun_azimuth_deg + spec.sun_speed_deg_per_s * t)
    el = math.radians(spec.sun_elevation_deg)
    sun = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    # At the centre of the sun disc the radiance is the sun's (plus sky and glow, < 10 %).
    seen = env.lookup(sun[None])[0]
    assert 0.9 * spec.sun_intensity < seen[0] < 1.15 * spec.sun_intensity
    assert env.data.max() == pytest.approx(seen.max(), rel=0.1)
    ground = env.lookup(np.array([[0.0, -1.0, 0.0]]))[0]
    assert ground.max() < 0.5


def test_real_probe_turns_about_y(real_data, monkeypatch):
    monkeypatch.setenv("HULLSPLAT_REAL_DATA", str(real_data))
    from hullsplat.lighting.hdr_io import read_hdr

    spec = EnvironmentSpec(
        kind="probe", probe_file="latlong/uffizi_256x128.hdr", height=128, rotation_deg_per_s=20.0
    )
    raw = read_hdr(real_data / "probes" / "latlong" / "uffizi_256x128.hdr")
    first = environment_at(spec, 0, 0.0)
    np.testing.assert_array_equal(first.data, raw)
    later = environment_at(spec, 0, 1.5)
    np.testing.assert_array_equal(
        later.data, EnvironmentMap(raw).rotated_y(math.radians(30.0)).data
    )


def test_missing_real_probe_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("HULLSPLAT_REAL_DATA", str(tmp_path))
    spec = EnvironmentSpec(kind="probe", probe_file="latlong/ennis_256x128.hdr")
    with pytest.raises(RecipeError, match="environment.probe_file: light probe not found") as e:
        environment_at(spec, 0, 0.0)
    assert str(tmp_path) in str(e.value)
