"""Mirror ball: finding, tracking, placing and unwrapping, on synthetic probe frames."""

import numpy as np
import pytest
from _lighting_helpers import ProbeCamera, smooth_env, sun_sky_env, to_srgb8
from hullsplat.lighting.envmap import EnvironmentMap, texel_directions
from hullsplat.lighting.mirrorball import (
    BallCircle,
    BallGeometry,
    BallNotFoundError,
    BallTracker,
    BallUnwrapper,
    UnwrapConfig,
    ball_from_circle,
    find_ball,
    frame_to_linear,
    mirror_ball_directions,
    reflection_points,
    render_mirror_ball,
    unwrap_ball,
)


def _scene(env, eye=(0.2, -0.1, -3.0), size=160, f=400.0, bg=0.3):
    cam = ProbeCamera(eye, size, size, f)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)
    background = np.full((size, size, 3), bg, np.float32)
    img, hit = render_mirror_ball(env, cam, geom.center, geom.radius, background=background)
    return cam, geom, img


def test_reflection_points_invert_mirror_ball_directions():
    cam, geom, _ = _scene(smooth_env(16))
    dirs, hit = mirror_ball_directions(cam, geom.center, geom.radius)
    ys, xs = np.nonzero(hit)
    pix, _, visible = reflection_points(geom, dirs[ys, xs].astype(np.float64))
    inner = np.hypot(xs - pix[:, 0], ys - pix[:, 1])
    # The fixed point reproduces the pixel to float32 direction precision (measured 1e-3 px
    # at the rim, where a pixel spans many degrees).
    assert np.median(inner) < 1e-3 and np.percentile(inner, 99) < 0.05
    assert visible.all()


@pytest.mark.parametrize("eight_bit", [False, True])
def test_find_ball_is_sub_pixel(eight_bit):
    cam, geom, img = _scene(sun_sky_env(32))
    frame = to_srgb8(img) if eight_bit else img
    c = find_ball(frame)
    true = geom.image_circle()
    # Edge blur and the ball's own reflected edges near the rim: measured 0.1-0.3 px.
    assert abs(c.cx - true.cx) < 0.5 and abs(c.cy - true.cy) < 0.5
    assert abs(c.radius - true.radius) < 0.5
    assert c.confidence > 0.7


def test_ball_from_circle_places_the_ball():
    cam, geom, _ = _scene(smooth_env(16), eye=(0.0, 0.0, -3.0))
    g = ball_from_circle(cam, geom.image_circle(), radius=0.4)
    # On the optical axis the cone fit is exact (up to the 64-point circle sampling).
    np.testing.assert_allclose(g.center, geom.center, atol=1e-6)
    off = ProbeCamera((0.5, 0.3, -3.0), 160, 160, 400.0)
    g2 = BallGeometry(off, [0.0, 0.0, 0.0], 0.4)
    placed = ball_from_circle(off, g2.image_circle(), radius=0.4)
    # Off axis the outline is a slight ellipse fitted by a circle: a few mm at 3 m.
    assert np.linalg.norm(placed.center - g2.center) < 0.01


def test_tracker_follows_a_moving_ball_and_keeps_the_radius():
    env = sun_sky_env(32)
    tracker = BallTracker()
    radii = []
    for i in range(6):
        cam, geom, img = _scene(env, eye=(0.2 + 0.003 * i, -0.1, -3.0))
        c = tracker.update(to_srgb8(img), name=f"frame {i}")
        true = geom.image_circle()
        assert abs(c.cx - true.cx) < 0.5 and abs(c.cy - true.cy) < 0.5
        radii.append(c.radius)
    assert np.ptp(radii[3:]) < 0.2  # the steady radius is the median of recent fits


def test_user_given_circle_starts_the_tracker():
    cam, geom, img = _scene(sun_sky_env(32))
    true = geom.image_circle()
    tracker = BallTracker(initial=BallCircle(true.cx + 2, true.cy - 2, true.radius + 1))
    c = tracker.update(img)
    assert abs(c.cx - true.cx) < 0.5 and abs(c.cy - true.cy) < 0.5


def test_no_ball_raises_naming_the_frame():
    rng = np.random.default_rng(0)
    frame = (rng.random((120, 160, 3)) * 40 + 100).astype(np.uint8)
    with pytest.raises(BallNotFoundError, match="probe/000012.png: no mirror ball found"):
        find_ball(frame, name="probe/000012.png")
    flat = np.full((120, 160, 3), 0.5, np.float32)
    with pytest.raises(BallNotFoundError, match="frame 7"):
        BallTracker().update(flat, name="frame 7")


def test_unwrap_round_trip_away_from_the_blind_spot():
    env = smooth_env(32)
    cam, geom, img = _scene(env, eye=(0.0, 0.0, -3.0), size=200, f=500.0)
    un = unwrap_ball(img, geom, UnwrapConfig(height=16, supersample=4))
    truth = env.downsampled(16).data
    v = un.valid
    # Masked: the camera's reflection (10 deg) and the blind spot (25 deg), ~6% of texels.
    assert 0.85 < v.mean() < 0.97
    err = np.sqrt(np.mean((un.env.data[v] - truth[v]) ** 2)) / np.sqrt(np.mean(truth[v] ** 2))
    assert err < 0.02
    # The blind spot is filled smoothly, not left black.
    assert un.env.data[~v].min() > 0.1


def test_unwrap_is_oriented_by_the_probe_pose():
    # The same world seen by a probe camera turned 90 degrees about Y gives the same map.
    env = smooth_env(32)
    rot = np.array([[0, 0, -1.0], [0, -1.0, 0], [-1.0, 0, 0]])  # looking along -X, +Y up

    class Turned(ProbeCamera):
        def __init__(self):
            super().__init__((0.0, 0.0, 0.0), 200, 200, 500.0)
            self.R = rot
            self.t = -rot @ np.array([3.0, 0.0, 0.0])

    cam = Turned()
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)
    img, _ = render_mirror_ball(env, cam, geom.center, geom.radius)
    un = unwrap_ball(img, geom, UnwrapConfig(height=16, supersample=4))
    truth = env.downsampled(16).data
    v = un.valid
    err = np.sqrt(np.mean((un.env.data[v] - truth[v]) ** 2)) / np.sqrt(np.mean(truth[v] ** 2))
    assert err < 0.02


def test_eight_bit_frames_are_linearised_and_clipping_is_flagged():
    frame = np.array([[[0, 128, 255]]], np.uint8)
    lin, clipped = frame_to_linear(frame)
    np.testing.assert_allclose(lin[0, 0], [0.0, 0.2158605, 1.0], rtol=1e-6)  # sRGB curve
    assert clipped[0, 0]


def test_saturated_ball_is_rejected():
    env = EnvironmentMap(np.full((16, 32, 3), 50.0, np.float32))
    cam, geom, img = _scene(env)
    with pytest.raises(ValueError, match="frame 3: the mirror ball is saturated"):
        BallUnwrapper(geom, UnwrapConfig(height=8))(to_srgb8(img), name="frame 3")


def test_hdr_frame_with_nan_is_named():
    cam, geom, img = _scene(smooth_env(16))
    img[80, 80] = np.nan
    with pytest.raises(ValueError, match="probe.exr: expected finite radiance"):
        unwrap_ball(img, geom, UnwrapConfig(height=8), name="probe.exr")


def test_wrong_frame_size_is_named():
    cam, geom, img = _scene(smooth_env(16))
    with pytest.raises(ValueError, match="f1: expected a 160x160 frame"):
        unwrap_ball(img[:100], geom, UnwrapConfig(height=8), name="f1")


def test_camera_inside_the_ball_is_rejected():
    with pytest.raises(ValueError, match="inside the ball"):
        BallGeometry(ProbeCamera((0, 0, -0.1)), [0.0, 0.0, 0.0], 0.4)


def test_texel_directions_behind_the_ball_are_masked():
    cam, geom, img = _scene(smooth_env(16), eye=(0.0, 0.0, -3.0))
    un = BallUnwrapper(geom, UnwrapConfig(height=32, blind_deg=25, occluder_deg=10))
    d = texel_directions(32)
    to_cam = geom.to_camera()
    assert not un.valid[d @ -to_cam > np.cos(np.radians(25))].any()
    assert not un.valid[d @ to_cam > np.cos(np.radians(10))].any()


@pytest.mark.parametrize("stride", [1, 4])
def test_hdr_detection_gray_matches_its_reference(stride):
    from hullsplat.lighting import _kernels
    from hullsplat.lighting._reference import detection_gray_hdr_reference

    rng = np.random.default_rng(7)
    frame = (rng.lognormal(0.0, 1.5, (90, 120, 3)) - 0.2).astype(np.float32)
    frame[3, 4] = (np.nan, 1.0, 1.0)
    frame[5, 6, 1] = np.inf
    y0, x0, h, w = 7, 11, 60, 75  # a window, as the tracker reads
    out = np.empty((h, w), np.float32)
    every = (0.0, 0.0, -1.0, np.inf)
    got = _kernels.detection_gray_hdr(frame, y0, x0, stride, *every, out).copy()
    want = detection_gray_hdr_reference(frame[y0 : y0 + h, x0 : x0 + w], stride)
    # float32 luminance against float64: a few ulps of values in [0, 1)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    whole = np.empty((90, 120), np.float32)
    whole = _kernels.detection_gray_hdr(frame, 0, 0, stride, *every, whole)
    assert whole[3, 4] == 0.0 and whole[5, 6] == 0.0  # NaN and Inf count as black
    assert np.all((whole >= 0) & (whole < 1))
    # a ring (as the tracker converts): the same values in it, 0 well outside it
    cx, cy, r_lo, r_hi = 36.3, 29.8, 14.2, 25.6
    ring = _kernels.detection_gray_hdr(frame, y0, x0, stride, cx, cy, r_lo, r_hi, out)
    yy, xx = np.mgrid[0:h, 0:w]
    dist = np.hypot(xx - cx, yy - cy)
    inside = (dist >= r_lo) & (dist <= r_hi)
    np.testing.assert_array_equal(ring[inside], got[inside])
    far = (dist < r_lo - 3) | (dist > r_hi + 3)
    assert far.any() and not ring[far].any()


@pytest.mark.parametrize("fixed", [False, True])
def test_circle_refinement_kernels_match_their_references(fixed):
    from hullsplat.lighting import _kernels
    from hullsplat.lighting._reference import (
        circle_consensus_msac_reference,
        edge_candidates_reference,
    )
    from hullsplat.lighting.mirrorball import _blur, _detection_gray, edge_floor, ransac_triplets

    cam, geom, img = _scene(sun_sky_env(32))
    true = geom.image_circle()
    gray = _blur(_detection_gray(to_srgb8(img)), 1.5)
    # a rough circle off by a few pixels; the probes near the image border reflect
    cx, cy, r = true.cx + 3.0, true.cy - 2.0, true.radius + 4.0
    n_rays, search = 96, 12.0
    x, y, s = (np.empty((n_rays, 3)) for _ in range(3))
    _kernels.edge_candidates(gray, cx, cy, r, search, n_rays, x, y, s)
    want_x, want_y, want_s = edge_candidates_reference(gray, cx, cy, r, search, n_rays)
    np.testing.assert_allclose(s, want_s, rtol=0, atol=1e-12)
    found = want_s > 0  # a probe's missing candidates have no position to compare
    np.testing.assert_allclose(x[found], want_x[found], rtol=0, atol=1e-9)
    np.testing.assert_allclose(y[found], want_y[found], rtol=0, atol=1e-9)
    assert (found.sum(axis=1) >= 2).any()  # some probes rank several maxima
    good = s > edge_floor(s)
    hx, hy = ransac_triplets(x, y, good, 64, 0)
    fixed_r = true.radius if fixed else 0.0
    got = _kernels.circle_consensus_msac(x, y, good, hx, hy, cx, cy, r, fixed_r, search, 1.5)
    want = circle_consensus_msac_reference(x, y, good, hx, hy, cx, cy, r, fixed_r, search, 1.5)
    assert got[5] and want[5]
    # summation order differs (numpy's BLAS against a loop): 1e-9 px
    np.testing.assert_allclose(got[:5], want[:5], rtol=0, atol=1e-9)
    assert abs(got[0] - true.cx) < 0.5 and abs(got[1] - true.cy) < 0.5
    if fixed:
        assert got[2] == true.radius
