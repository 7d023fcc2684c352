"""Finding the mirror ball in hard frames (dark, low contrast, 8-bit, cut by the border), a
circle the user gives, implausible circles refused, and the blind spots from the geometry."""

import numpy as np
import pytest
from _lighting_helpers import ProbeCamera, sun_sky_env, to_srgb8
from hullsplat.lighting import _kernels, _reference
from hullsplat.lighting.envmap import EnvironmentMap, texel_directions
from hullsplat.lighting.mirrorball import (
    BallCircle,
    BallDetectConfig,
    BallGeometry,
    BallNotFoundError,
    BallTracker,
    UnwrapConfig,
    ball_candidates,
    ball_from_circle,
    camera_footprint_deg,
    check_circle,
    detection_gray,
    edge_floor,
    find_ball,
    highlight_direction,
    ransac_triplets,
    render_mirror_ball,
    srgb8_to_linear_lut,
)
from hullsplat.lighting.temporal import BallVideoLights

LAMP = np.array([0.35, 0.45, -0.82]) / np.linalg.norm([0.35, 0.45, -0.82])


def _dark_room(height=64, lamp=LAMP) -> EnvironmentMap:
    """A dim room (0.01-0.03) with one small lamp 10^4 times brighter."""
    d = texel_directions(height)
    room = 0.01 + 0.02 * np.clip(d[..., 1], 0, 1)[..., None] * np.array([1.0, 0.9, 0.8])
    lamp_ = 300.0 * np.exp(3000.0 * (d @ lamp - 1))[..., None]
    return EnvironmentMap((room + lamp_).astype(np.float32))


def _dark_scene(eye=(0.1, -0.05, -3.0), size=(320, 240), f=600.0, seed=0):
    """A dark chrome ball (25 % reflectance) in front of a dark wall (0.003-0.005 linear,
    with sensor noise), 8-bit sRGB: the wall and the ball are codes 2-12, the lamp's
    highlight clips. Returns (camera, geometry, frame)."""
    w, h = size
    cam = ProbeCamera(eye, w, h, f)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.5)
    rng = np.random.default_rng(seed)
    wall = 0.004 + 0.001 * np.linspace(-1, 1, w)[None, :, None] * np.ones((h, 1, 3))
    img, hit = render_mirror_ball(_dark_room(), cam, geom.center, geom.radius, background=wall)
    img[hit] *= 0.25
    img = img * (1 + 0.05 * rng.standard_normal(img.shape))
    return cam, geom, to_srgb8(img.astype(np.float32))


def test_dark_chrome_ball_in_a_dark_8bit_frame_is_found_not_its_highlight():
    cam, geom, frame = _dark_scene()
    true = geom.image_circle()
    assert np.median(frame) < 20 and (frame == 255).any()  # dark, and the highlight clips
    c = find_ball(frame)
    # The outline against a wall about as bright as the ball's rim, with noise and 8-bit
    # steps: measured 0.5-0.85 px over 4 noise seeds and 2 positions; the highlight (a ~7 px
    # blob) is never taken.
    assert abs(c.cx - true.cx) < 1 and abs(c.cy - true.cy) < 1 and abs(c.radius - true.radius) < 1
    assert c.confidence > 0.6
    # The light's direction from the highlight on the ball found: measured 1.0 deg (0.35 on
    # the true circle; 0.7 px off the centre of a 100 px ball turns the normal 0.4 deg).
    d = highlight_direction(frame, ball_from_circle(cam, c, 0.5), c)
    assert np.degrees(np.arccos(np.clip(d @ LAMP, -1, 1))) < 1.5


def test_the_same_frame_decoded_to_linear_finds_the_same_ball():
    _, geom, frame = _dark_scene()
    linear = srgb8_to_linear_lut()[frame]
    a, b = find_ball(frame), find_ball(linear)
    # the same luminance either way (the 8-bit frame is decoded through the same table)
    assert abs(a.cx - b.cx) < 1e-3 and abs(a.cy - b.cy) < 1e-3 and abs(a.radius - b.radius) < 1e-3


def test_a_highlight_alone_is_refused_as_a_ball():
    # A lamp's round highlight with no ball around it: its outline is a circle with edges
    # all around, but what is inside is the frame's brightest level.
    h, w = 160, 200
    ys, xs = np.mgrid[0:h, 0:w]
    dist = np.hypot(xs - 90.3, ys - 70.6)
    img = 0.01 + 50.0 * (dist < 14) + 0.2 * np.exp(-dist / 6.0)
    frame = to_srgb8(np.repeat(img[..., None], 3, axis=2).astype(np.float32))
    with pytest.raises(BallNotFoundError, match="probe/000004.jpg: no mirror ball found"):
        find_ball(frame, name="probe/000004.jpg")


def test_a_frame_with_no_ball_names_the_file():
    rng = np.random.default_rng(3)
    noise = (rng.random((120, 160, 3)) * 30 + 10).astype(np.uint8)
    with pytest.raises(BallNotFoundError, match="probe/000007.png: no mirror ball found"):
        find_ball(noise, name="probe/000007.png")
    with pytest.raises(BallNotFoundError, match="clip_9.mp4: frame 2"):
        BallTracker().update(np.zeros((90, 120, 3), np.float32), name="clip_9.mp4: frame 2")


def test_a_ball_partly_outside_the_image_is_found():
    # The ball's centre 40 px from the left border, its radius 100 px: 30 % of its outline
    # is outside the frame (a long lens: off axis, a wide one's outline is an ellipse).
    cam, geom, frame = _dark_scene(eye=(0.6, -0.05, -10.0), f=2000.0)
    true = geom.image_circle()
    assert true.cx - true.radius < -50
    c = find_ball(frame)
    assert abs(c.cx - true.cx) < 1 and abs(c.cy - true.cy) < 1 and abs(c.radius - true.radius) < 1
    # the confidence counts the probes inside the image only
    assert c.confidence > 0.6
    # and such a circle, given, lights the frame from the part that is seen
    video = BallVideoLights(cam, 16, "ll", initial=true)
    lights = video(frame)
    assert np.isfinite(lights.colors).all() and lights.colors.sum() > 0


def test_a_given_circle_is_used_as_given(monkeypatch):
    cam, geom, frame = _dark_scene()
    true = geom.image_circle()
    given = BallCircle(true.cx + 0.7, true.cy - 0.4, true.radius + 0.3)

    def no_search(*args, **kwargs):
        raise AssertionError("a given circle must not be searched for")

    monkeypatch.setattr("hullsplat.lighting.mirrorball.find_ball", no_search)
    monkeypatch.setattr(BallTracker, "update", no_search)
    video = BallVideoLights(cam, 16, "ll", initial=(given.cx, given.cy, given.radius))
    for _ in range(2):
        video(frame)
        assert video.last_circle == given and video.circle_given
    # even on a frame where no ball could be found
    video(np.zeros_like(frame))
    assert video.last_circle == given


@pytest.mark.parametrize("radius", [0.0, -4.0])
def test_a_given_circle_of_no_radius_is_refused_naming_the_option(radius):
    cam, _, _ = _dark_scene()
    with pytest.raises(ValueError, match=r"initial: expected a radius > 0 pixels"):
        BallVideoLights(cam, 16, "ll", initial=(100.0, 80.0, radius))
    with pytest.raises(ValueError, match=r"--probe-circle: expected a radius > 0 pixels"):
        check_circle((100.0, 80.0, radius), name="--probe-circle")
    from hullsplat.tools.cli import _probe_circle

    with pytest.raises(ValueError, match="--probe-circle"):
        _probe_circle(f"100,80,{radius}")
    with pytest.raises(ValueError, match="--probe-circle: expected X,Y,R"):
        _probe_circle("100,80")


def test_a_given_circle_centred_outside_the_frame_is_refused():
    cam, _, frame = _dark_scene()
    video = BallVideoLights(
        cam, 16, "ll", initial=(-30.0, 80.0, 60.0), initial_name="--probe-circle"
    )
    with pytest.raises(ValueError, match=r"--probe-circle: probe/000000.png: the circle's centre"):
        video(frame, name="probe/000000.png")


def test_a_radius_that_jumps_is_refused_naming_the_frame():
    tracker = BallTracker()
    for i in range(3):
        _, _, frame = _dark_scene(eye=(0.1 + 0.004 * i, -0.05, -3.6), seed=i)
        tracker.update(frame, name=f"frame {i}")
    # the probe camera comes 20 % closer: the ball's image grows by 25 %
    _, geom, near = _dark_scene(eye=(0.1, -0.05, -2.9), seed=4)
    assert geom.image_circle().radius > 1.2 * tracker.steady_radius
    with pytest.raises(BallNotFoundError, match=r"probe/000003.png: the ball's radius jumped"):
        tracker.update(near, name="probe/000003.png")


def test_the_blind_spots_follow_the_camera():
    # A normal lens 3 m from a 0.5 m ball: the ball spans 9.6 deg; the camera's reflection
    # (a camera as wide as the ball) as much, and the cone behind the ball the ball hides.
    normal = BallGeometry(ProbeCamera((0, 0, -3.0), 640, 480, 1000.0), [0, 0, 0], 0.5)
    occ, blind = camera_footprint_deg(normal)
    assert occ == pytest.approx(np.degrees(np.arctan(0.5 / 3.0)), abs=1e-9)
    assert blind == pytest.approx(np.degrees(np.arcsin(0.5 / 3.0)), abs=1e-9)
    assert camera_footprint_deg(normal, camera_radius_ratio=2.0)[0] == pytest.approx(
        np.degrees(np.arctan(1.0 / 3.0)), abs=1e-9
    )
    # A long lens (f = 100 times the width), the PSBox setup: a light 6.3 deg from the view
    # axis must not be masked (the old fixed 10 deg did).
    f = 110000.0
    far = BallGeometry(ProbeCamera((0, 0, -f / 421.0), 1100, 1000, f), [0, 0, 0], 1.0)
    cfg = UnwrapConfig().resolved(far)
    assert cfg.occluder_deg < 0.5 and cfg.blind_deg < 0.5
    # numbers given override what is computed
    cfg = UnwrapConfig(occluder_deg=10.0).resolved(far)
    assert cfg.occluder_deg == 10.0 and cfg.blind_deg < 0.5
    # and a small lamp 6.3 deg off the view axis reaches the long-lens ball's LL lights
    from hullsplat.lighting.sampling import BallLightSampler

    d = np.array([np.sin(np.radians(6.3)), 0.0, -np.cos(np.radians(6.3))])  # toward the camera
    lamp = 50.0 * np.exp(2000.0 * (texel_directions(128) @ d - 1))
    env = EnvironmentMap((1e-3 + lamp)[..., None].repeat(3, 2).astype(np.float32))
    img, _ = render_mirror_ball(env, far.camera, far.center, far.radius)
    power = env.total_power()[0]
    got = BallLightSampler(far, 64, "ll", unwrap=UnwrapConfig())(img).colors.sum(axis=0)[0]
    masked = BallLightSampler(far, 64, "ll", unwrap=UnwrapConfig(occluder_deg=10.0))(img)
    # measured: all of the map's power (0.2 % more, the LL cells' rounding), and 8 % of it
    # with the old fixed 10 deg
    assert abs(got / power - 1) < 0.02 and masked.colors.sum(axis=0)[0] < 0.2 * power


def test_the_pipeline_names_the_probe_file_and_records_the_circle(tmp_path):
    import cv2
    from hullsplat.tools.pipeline import Pipeline, ProbeSource, ball_record

    cam, geom, frame = _dark_scene()
    cv2.imwrite(str(tmp_path / "000000.png"), frame[..., ::-1])
    cv2.imwrite(str(tmp_path / "000001.png"), np.zeros_like(frame))
    source = ProbeSource.from_folder(tmp_path, cam)
    pipe = Pipeline(None, source.camera, "fast")
    with pytest.warns(UserWarning, match="highlights are clipped"):
        pipe._lights(pipe.config, source.frame(0), 0)
    rec = ball_record(source, 0)
    true = geom.image_circle()
    assert rec["circle"]["given"] is False and abs(rec["circle"]["radius"] - true.radius) < 1
    with pytest.raises(BallNotFoundError, match=str(tmp_path / "000001.png")):
        pipe._lights(pipe.config, source.frame(1), 1)


def test_probe_frames_are_decoded_from_srgb_and_tga_is_read(tmp_path):
    from hullsplat.tools.pipeline import ProbeSource, ProbeWarning
    from PIL import Image

    codes = np.arange(256, dtype=np.uint8).reshape(16, 16)
    rgb = np.stack([codes, codes[::-1], codes.T], axis=-1)
    Image.fromarray(rgb).save(tmp_path / "000000.tga")
    Image.fromarray(rgb).save(tmp_path / "000001.png")
    source = ProbeSource.from_folder(tmp_path, ProbeCamera(width=16, height=16))
    with pytest.warns(ProbeWarning, match="000000.tga: an 8-bit image.*highlights are clipped"):
        tga = source.frame(0)
    np.testing.assert_array_equal(tga, srgb8_to_linear_lut()[rgb])
    np.testing.assert_array_equal(source.frame(1), tga)  # one warning for the source


# ------------------------------------------------------------------ kernels vs references
def test_ring_luminance_matches_its_reference():
    rng = np.random.default_rng(5)
    f32 = rng.random((40, 50, 3)).astype(np.float32) * 4
    f32[3, 4] = [np.nan, 1, 1]
    f32[5, 6] = [-1, -1, -1]
    u8 = (rng.random((40, 50, 3)) * 256).astype(np.uint8)
    lut = srgb8_to_linear_lut()
    whole = np.empty((30, 36), np.float32)
    for frame, run in (
        (f32, lambda *a: _kernels.ring_luminance_f32(f32, *a)),
        (u8, lambda *a: _kernels.ring_luminance_u8(u8, lut, *a)),
    ):
        want = _reference.ring_luminance_reference(frame, lut)[4:34, 7:43]
        got = run(4, 7, 0.0, 0.0, -1.0, np.inf, whole).copy()
        # float32 sums in another order: a few ulp
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
        # a ring: its pixels as everywhere, 0 far outside it
        ring = run(4, 7, 18.0, 15.0, 6.0, 11.0, np.full((30, 36), -1, np.float32))
        ys, xs = np.mgrid[0:30, 0:36]
        rad = np.hypot(xs - 18.0, ys - 15.0)
        inside = (rad >= 6.0) & (rad <= 11.0)
        np.testing.assert_allclose(ring[inside], want[inside], rtol=1e-6, atol=1e-7)
        assert (ring[(rad < 4.0) | (rad > 13.0)] == 0).all()


def test_hough_votes_match_their_reference_and_find_a_circle():
    rng = np.random.default_rng(6)
    n = 300
    a = rng.random(n) * 2 * np.pi
    ex, ey = 40.3 + 17.0 * np.cos(a), 33.8 + 17.0 * np.sin(a)
    ux, uy = np.cos(a), np.sin(a)
    acc = _kernels.hough_centre_votes(ex, ey, ux, uy, 5.0, 25.0, np.zeros((64, 80)))
    want = _reference.hough_centre_votes_reference(ex, ey, ux, uy, 5.0, 25.0, (64, 80))
    np.testing.assert_array_equal(acc, want)
    i, j = np.unravel_index(np.argmax(acc), acc.shape)
    assert (i, j) == (34, 40)
    # on an image: a bright disc on a dark ground
    ys, xs = np.mgrid[0:64, 0:80]
    img = (np.hypot(xs - 40.3, ys - 33.8) < 17).astype(np.float32) * 0.5 + 0.2
    cands = ball_candidates(detection_gray(np.repeat(img[..., None], 3, 2)), 5.0, 30.0)
    assert np.abs(cands[0] - [40.3, 33.8, 17.0]).max() <= 1.5


def test_msac_consensus_matches_its_reference():
    from hullsplat.lighting._reference import circle_consensus_msac_reference

    cam = ProbeCamera((0.2, -0.1, -3.0), 160, 160, 400.0)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)
    img, _ = render_mirror_ball(
        sun_sky_env(32), cam, geom.center, geom.radius, background=np.full((160, 160, 3), 0.3)
    )
    cfg = BallDetectConfig()
    gray = detection_gray(img.astype(np.float32), cfg)
    true = geom.image_circle()
    x, y, s = _reference.edge_candidates_reference(
        gray, true.cx + 2, true.cy - 1, true.radius, 6.0, 64
    )
    good = s > edge_floor(s, cfg.min_edge)
    hx, hy = ransac_triplets(x, y, good, 64, 0)
    for fixed in (0.0, true.radius):
        args = (x, y, good, hx, hy, true.cx + 2, true.cy - 1, true.radius, fixed, 6.0, 1.5)
        got = _kernels.circle_consensus_msac(*args)
        want = circle_consensus_msac_reference(*args)
        assert got[5] and want[5]
        # the same hypotheses and inliers; the refits differ by rounding (closed form vs.
        # numpy's lstsq)
        np.testing.assert_allclose(got[:3], want[:3], atol=1e-6)
        assert got[3] == want[3]
        assert abs(got[0] - true.cx) < 0.5 and abs(got[1] - true.cy) < 0.5


def test_the_closed_form_circle_fits_match_numpys_least_squares():
    from hullsplat.lighting._kernels import circle_fit

    rng = np.random.default_rng(7)
    for n, arc in ((5, 0.4), (40, 2 * np.pi), (200, 1.0)):
        t = rng.uniform(0, arc, n)
        x = 310.0 + 170.0 * np.cos(t) + rng.normal(0, 0.3, n)
        y = 240.0 + 170.0 * np.sin(t) + rng.normal(0, 0.3, n)
        a = np.stack([x, y, np.ones(n)], axis=1)
        sol = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
        cx, cy = sol[0] / 2, sol[1] / 2
        want = (cx, cy, np.sqrt(sol[2] + cx * cx + cy * cy))
        # the same least-squares problem solved two ways: rounding apart (the short arc's
        # normal equations are the worst conditioned, about 1e-9 px there)
        np.testing.assert_allclose(circle_fit._kasa_circle(x, y), want, rtol=0, atol=1e-6)
    line = np.arange(6.0)
    assert np.isnan(circle_fit._kasa_circle(line, 2 * line + 1)).all()  # no circle
    for m in ([[2.0, 1.0], [1.0, 3.0]], [[4.0, 2.0], [2.0, 1.0]], [[0.0, 0.0], [0.0, 5.0]]):
        m = np.array(m)
        g = np.array([0.7, -1.3])
        want = np.linalg.lstsq(m, g, rcond=None)[0]  # minimum norm where m is singular
        got = circle_fit._min_norm_2x2(m[0, 0], m[0, 1], m[1, 1], g[0], g[1])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert circle_fit._min_norm_2x2(0.0, 0.0, 0.0, 1.0, 2.0) == (0.0, 0.0)


def test_the_tracker_doubts_a_fit_less_confident_than_the_recent_frames():
    from hullsplat.lighting.mirrorball import BallCircle, BallDetectConfig, BallTracker

    t = BallTracker(BallDetectConfig())
    weak = BallCircle(10.0, 10.0, 5.0, confidence=0.5)
    assert not t._doubtful(weak)  # no recent frames to compare with
    t._confidences = [0.8, 0.7, 0.9]
    assert t._doubtful(weak)  # below 0.75 of their median, 0.8
    assert not t._doubtful(BallCircle(10.0, 10.0, 5.0, confidence=0.65))
    off = BallTracker(BallDetectConfig(recheck=0.0))
    off._confidences = [0.8, 0.7, 0.9]
    assert not off._doubtful(weak)
