"""Light from several photographs of one mirror ball (:class:`BallLightSampler` with a
sequence of geometries, :func:`lighting.mirrorball.view_shares`)."""

import math
import warnings

import numpy as np
import pytest
from _lighting_helpers import ProbeCamera, smooth_env
from hullsplat.datasets_synth.environment import disc_coverage
from hullsplat.lighting.envmap import EnvironmentMap
from hullsplat.lighting.mirrorball import (
    BallGeometry,
    ProbeViewsWarning,
    render_mirror_ball,
    view_shares,
)
from hullsplat.lighting.sampling import (
    BallLightSampler,
    exact_irradiance,
    fibonacci_sphere,
    light_irradiance,
    relative_rms,
    sample_lights,
)

#: The ball's camera looks along -X from +X (the default ProbeCamera looks along +Z from -Z).
_SIDE_R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _view(side: bool, width=200, f=500.0) -> BallGeometry:
    cam = ProbeCamera((0.0, 0.0, -3.0), width, width, f)
    if side:
        cam.R = _SIDE_R
        cam.t = -_SIDE_R @ np.array([3.0, 0.0, 0.0])
    return BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)


def _frame(env, geom):
    img, _ = render_mirror_ball(env, geom.camera, geom.center, geom.radius)
    return img


def _masks(sampler):
    return [(c.occluder_deg, c.blind_deg) for c in sampler.unwrap_cfgs]


def test_view_shares_add_up_to_one_where_a_view_sees_and_favour_the_sharper_view():
    geoms = [_view(False), _view(True)]
    sampler = BallLightSampler(geoms, 16, "hybrid_fast")
    d = fibonacci_sphere(4000)
    usable = np.stack([sampler._usable(v, d) for v in range(2)])
    shares = view_shares(geoms, _masks(sampler), d, usable)
    seen = usable.any(axis=0)
    assert seen.all()  # two views 90 degrees apart leave no direction unseen
    np.testing.assert_allclose(shares.sum(axis=0), 1.0, atol=1e-12)
    assert np.all(shares[~usable] == 0)
    # 30 deg from the front camera's axis, 120 from the side camera's: the front view
    # resolves it better (closer to its ball's centre) and takes most of it
    front = np.array([-math.sin(math.radians(30)), 0.0, -math.cos(math.radians(30))])
    one = view_shares(geoms, _masks(sampler), front[None], np.ones((2, 1), bool))
    assert one[0, 0] > 0.9
    # one view alone: all of what it can use
    alone = view_shares(geoms[:1], _masks(sampler)[:1], d, usable[:1])
    np.testing.assert_array_equal(alone[0], usable[0].astype(float))


def test_the_same_view_twice_gives_the_lights_of_one_view():
    env = smooth_env(32)
    geom = _view(False)
    img = _frame(env, geom)
    for method in ("ll", "hybrid_fast", "hybrid"):
        one = BallLightSampler(geom, 16, method)(img)
        two = BallLightSampler([geom, geom], 16, method)([img, img])
        # each pixel counted twice at half its solid angle: float32 rounding apart
        np.testing.assert_allclose(two.colors, one.colors, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(two.directions, one.directions, atol=1e-5)


def test_a_second_view_shows_the_lamp_behind_the_ball():
    # a small bright lamp straight behind the ball seen from the front camera: that view
    # cannot show it; the side camera sees it at 90 degrees, near its ball's centre
    h = 128
    lamp = np.array([0.0, 0.0, 1.0])
    data = smooth_env(h).data.astype(np.float64) * 0.2
    data += disc_coverage(h, lamp, 3.0)[..., None] * 500.0
    env = EnvironmentMap(data.astype(np.float32))
    n = fibonacci_sphere(500)
    exact = exact_irradiance(env, n)
    geoms = [_view(False, 320, 800.0), _view(True, 320, 800.0)]
    frames = [_frame(env, g) for g in geoms]
    for method in ("ll", "hybrid_fast", "hybrid"):
        ideal = relative_rms(light_irradiance(sample_lights(env, 64, method), n), exact)
        one = relative_rms(
            light_irradiance(BallLightSampler(geoms[0], 64, method)(frames[0]), n), exact
        )
        two = relative_rms(light_irradiance(BallLightSampler(geoms, 64, method)(frames), n), exact)
        # measured: one view 0.59 (the lamp carries most of the light); two views within
        # 0.013 of the same sampler on the map itself (ll 0.104 against 0.092: its 64
        # cells put the lamp at a cell's centre either way; hybrid_fast 0.004, hybrid
        # 0.009)
        assert one > 0.4, method
        assert two < ideal + 0.02, method


def test_views_of_a_ball_in_another_world_are_refused():
    front, side = _view(False), _view(True)
    BallLightSampler([front, side], 16, "hybrid_fast")  # one ball, one world: accepted
    # the side camera calibrated in a world 1 m higher (2.5 ball radii): the rays to the
    # ball pass 1 m apart, each 1.25 radii from the point nearest both
    moved = ProbeCamera((0.0, 0.0, -3.0), 200, 200, 500.0)
    moved.R = _SIDE_R
    moved.t = -_SIDE_R @ np.array([3.0, 1.0, 0.0])
    elsewhere = BallGeometry(moved, [0.0, 1.0, 0.0], 0.4)
    with pytest.raises(
        ValueError,
        match=r"geom: the views do not show one ball in one world: .* pass up to 1\.2 ball radii from the point nearest them all",
    ):
        BallLightSampler([front, elsewhere], 16, "hybrid_fast")
    # the same ball seen as twice as large from the side (another scale): radii disagree
    bigger = BallGeometry(side.camera, [0.0, 0.0, 0.0], 0.8)
    with pytest.raises(ValueError, match="imply radii 0.4, 0.8"):
        BallLightSampler([front, bigger], 16, "ll")


def test_views_of_another_exposure_are_warned_about():
    env = smooth_env(64)
    geoms = [_view(False), _view(True)]
    frames = [_frame(env, g) for g in geoms]
    for method in ("hybrid_fast", "ll", "hybrid"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # one exposure: no warning
            BallLightSampler(geoms, 64, method)(frames)
        # measured: 1.000-1.003 on one exposure, 2.000-2.005 on twice it (40 of LL's 64
        # cells are shown by both views, 1044 of hybrid_fast's 2048, 4768 texels)
        sampler = BallLightSampler(geoms, 64, method)
        with pytest.warns(
            ProbeViewsWarning,
            match=r"p7 \(view 1\): the ball views differ in brightness .* view 1 is 2\.00 times",
        ):
            sampler([frames[0], 2 * frames[1]], name="p7")
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # said once per sampler, not every frame
            sampler([frames[0], 2 * frames[1]], name="p8")


def test_several_views_bad_input_is_named():
    geoms = [_view(False), _view(True)]
    with pytest.raises(ValueError, match="'ca' cells are rings and sectors of one ball image"):
        BallLightSampler(geoms, 16, "ca")
    with pytest.raises(ValueError, match="geom: expected a ball geometry"):
        BallLightSampler([], 16, "ll")
    img = _frame(smooth_env(16), geoms[0])
    sampler = BallLightSampler(geoms, 16, "hybrid_fast")
    with pytest.raises(
        ValueError, match="probe frame 3: expected 2 frames, one per ball view, got 1"
    ):
        sampler([img], name="probe frame 3")
    with pytest.raises(
        ValueError, match=r"expected 2 frames, one per ball view, got shape \(200, 200, 3\)"
    ):
        sampler(img)
    with pytest.raises(ValueError, match=r"f \(view 1\): expected a 200x200 RGB frame"):
        sampler([img, img[:100]], name="f")
