"""Temporal stability over video, and the mirror-ball video pipeline."""

import numpy as np
import pytest
from _lighting_helpers import ProbeCamera, sun_sky_env, to_srgb8, two_source_env
from hullsplat.lighting.lights import Material
from hullsplat.lighting.mirrorball import BallGeometry, BallNotFoundError, render_mirror_ball
from hullsplat.lighting.sampling import brute_force_lights, sample_lights
from hullsplat.lighting.temporal import (
    BallVideoLights,
    TemporalSampler,
    VideoConfig,
    flicker_ratio,
    relit_sphere,
)


@pytest.mark.parametrize("method", ["median_cut", "hybrid"])
def test_temporal_sampler_flickers_less_than_per_frame_sampling(method):
    env0 = two_source_env(32)
    envs = [env0.rotated_y(np.radians(0.7 * t)) for t in range(12)]
    mat = Material(diffuse=0.8, specular=0.0)
    exact = [relit_sphere(brute_force_lights(e), mat, size=32) for e in envs]
    per_frame = [relit_sphere(sample_lights(e, 8, method), mat, size=32) for e in envs]
    ts = TemporalSampler(8, method)
    steady = [relit_sphere(ts(e), mat, size=32) for e in envs]
    f_per, f_steady = flicker_ratio(per_frame, exact), flicker_ratio(steady, exact)
    # The exact image changes smoothly; keeping the partition makes the sampled one change
    # about as much (measured 1.0-1.6 against 1.2-8 for per-frame sampling on such maps).
    assert f_steady < 2.0
    assert f_steady <= f_per + 1e-9


def test_partition_refresh_is_cross_faded():
    env0 = sun_sky_env(16)
    ts = TemporalSampler(8, "median_cut", temporal=None)
    first = ts(env0)
    ts.temporal = type(ts.temporal)(refresh_frames=1, fade_frames=4)
    faded = ts(env0.rotated_y(0.3))
    # During a fade the old and new lights are both present, their weights summing to one.
    assert len(faded) == 2 * len(first)
    np.testing.assert_allclose(
        faded.colors.sum(axis=0),
        sample_lights(env0.rotated_y(0.3), 8, "median_cut").colors.sum(axis=0),
        rtol=0.05,
    )


def _video_frames(n, lose=None):
    env = sun_sky_env(32)
    cam = ProbeCamera((0.0, 0.0, -3.0), 160, 160, 400.0)
    geom = BallGeometry(cam, [0.0, 0.0, 0.0], 0.4)
    bg = np.full((160, 160, 3), 0.3, np.float32)
    frames = []
    for t in range(n):
        img, _ = render_mirror_ball(
            env.rotated_y(0.02 * t), cam, geom.center, geom.radius, background=bg
        )
        if t == lose:
            img = bg.copy()  # the ball is hidden in this frame
        frames.append(to_srgb8(img / 4))
    return cam, frames


def test_video_keeps_the_last_lights_when_configured():
    cam, frames = _video_frames(4, lose=2)
    video = BallVideoLights(cam, 16, "ll", video=VideoConfig(keep_last_on_loss=True))
    out = [
        video(f, name=f"probe/{i:06d}.png") if i != 2 else None for i, f in enumerate(frames[:2])
    ]
    with pytest.warns(UserWarning, match="probe/000002.png: no mirror ball found"):
        kept = video(frames[2], name="probe/000002.png")
    assert kept is out[1]
    assert len(video(frames[3])) == 16


def test_video_raises_on_a_lost_ball_by_default():
    cam, frames = _video_frames(2, lose=1)
    video = BallVideoLights(cam, 16, "ll")
    video(frames[0])
    with pytest.raises(BallNotFoundError, match="probe/000001.png"):
        video(frames[1], name="probe/000001.png")


def test_flicker_ratio_input_is_checked():
    with pytest.raises(ValueError, match="same length"):
        flicker_ratio([np.zeros(3)], [np.zeros(3), np.ones(3)])
