"""The photo-consistent depth: kernel vs loop reference, the depth picking, and what it
does to a capture's texture in a view between its cameras."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.hull import _reference as ref
from hullsplat.hull.refine import RefineConfig, _near_masks, pick_depth, refine_depth, sweep
from hullsplat.hull.texture import TextureConfig, _as_images, reference_depths, texture
from hullsplat.hull.visual_hull import hull_depth, prepare_frame


@pytest.fixture(scope="module")
def capture(ring_capture):
    return ring_capture  # tests/hull/conftest.py


def test_kernel_matches_loop_reference(capture):
    ds = capture
    frame = prepare_frame(ds.cameras, ds.masks(1))
    hd = hull_depth(frame, ds.virtual_camera)
    cfg = RefineConfig(depth_m=0.05)
    # 80 pixels of the hull (the loop reference is slow), the rest off it
    ys, xs = np.nonzero(hd.mask)
    pick = np.random.default_rng(0).choice(len(ys), 80, replace=False)
    depth = np.full_like(hd.depth, np.nan)
    depth[ys[pick], xs[pick]] = hd.depth[ys[pick], xs[pick]]
    sparse = type(hd)(
        depth=depth, mask=np.isfinite(depth), camera=hd.camera, starts_inside=hd.starts_inside
    )
    images = ds.images(1)
    img, img_hw = _as_images(images, frame.cameras)
    cost, valid = sweep(frame, img, img_hw, sparse, cfg)
    want_cost, want_valid = ref.sweep_costs_reference(
        depth,
        ds.virtual_camera,
        ds.cameras,
        images,
        np.asarray(frame.masks),
        frame.cfg.threshold,
        reference_depths(frame, cfg.visibility_scale),
        cfg.visibility_tolerance,
        cfg.cameras,
        cfg.step_m,
        cfg.steps,
    )
    np.testing.assert_array_equal(valid, want_valid)
    # some walks leave the hull before their last step, so the validity means something
    n_valid = valid[ys[pick], xs[pick]].sum(axis=1)
    assert (n_valid < cfg.steps).any() and (n_valid > 1).any()
    # float32 costs from float64 sums: variances of values near 0.5 to ~1e-7
    np.testing.assert_allclose(cost[valid], want_cost[valid], rtol=1e-4, atol=1e-7)
    assert not cost[~valid].any()


def test_near_masks_are_the_silhouettes_grown_by_a_pixel(capture):
    frame = prepare_frame(capture.cameras, capture.masks(0))
    near, off, hw = _near_masks(frame)
    for i, m in enumerate(frame.masks):
        h, w = hw[i]
        got = near[off[i] : off[i] + h * w].reshape(h, w)
        padded = np.pad(np.asarray(m), 1, constant_values=-1.0)
        want = np.max([padded[a : a + h, b : b + w] for a in range(3) for b in range(3)], axis=0)
        np.testing.assert_array_equal(got, want)


def test_texture_moves_toward_the_true_colours(capture):
    from hullsplat.datasets_synth.evaluate import read_ground_truth
    from hullsplat.hull.dataset import linear_to_srgb8

    ds = capture
    for f in range(ds.num_frames):
        frame = prepare_frame(ds.cameras, ds.masks(f))
        hd = hull_depth(frame, ds.virtual_camera)
        out = refine_depth(frame, ds.images(f), hd)
        np.testing.assert_array_equal(out.mask, hd.mask)
        shift = out.depth[hd.mask] - hd.depth[hd.mask]
        assert shift.min() >= 0.0 and shift.max() <= RefineConfig().depth_m + 1e-6
        truth = read_ground_truth(ds, f)
        both = truth.mask & hd.mask
        want = linear_to_srgb8(truth.albedo[both]).astype(float)

        def psnr(h, want=want, both=both, frame=frame, f=f):
            # the capture's images are its unlit albedo: the texture should be the same
            color = texture(frame, ds.images(f), h, TextureConfig()).color
            err = linear_to_srgb8(color[both]) - want
            return 10 * np.log10(255.0**2 / np.mean(err * err))

        # Measured on these two frames: 19.72 -> 20.47 and 21.54 -> 22.48 dB. The bound
        # leaves room for renderer differences, not for a search that stops working.
        assert psnr(out) >= psnr(hd) + 0.5


def test_a_uniformly_coloured_object_keeps_the_hull_depth(capture):
    # one colour in every image: every cost is 0, the prior keeps each pixel on the hull
    ds = capture
    frame = prepare_frame(ds.cameras, ds.masks(0))
    hd = hull_depth(frame, ds.virtual_camera)
    grey = np.full((len(ds.cameras), 512, 512, 3), 0.4, np.float32)
    out = refine_depth(frame, grey, hd)
    np.testing.assert_array_equal(out.depth, hd.depth)


def test_pick_depth_by_window_prior_and_parabola():
    cfg = RefineConfig(step_m=0.01, depth_m=0.04, window_px=1, prior=0.0)
    H, W, S = 1, 4, cfg.steps
    steps = np.arange(S, dtype=np.float32)
    cost = np.zeros((H, W, S), np.float32)
    valid = np.ones((H, W, S), bool)
    cost[0, 0] = (steps - 1.25) ** 2  # a parabola: its minimum between steps 1 and 2
    cost[0, 1] = (steps - 3.0) ** 2
    valid[0, 1, 3:] = False  # ... but the walk left the hull after step 2
    cost[0, 2] = 1.0  # flat: the first step wins
    valid[0, 3] = False  # no valid step: the hull's depth stays
    got = pick_depth(cost, valid, cfg)
    np.testing.assert_allclose(got[0], [0.0125, 0.02, 0.0, 0.0], atol=1e-7)
    # a prior of 0.5 per metre (0.005 a step) outweighs a cost lower by 0.001 two steps in
    flat = np.full((1, 1, S), 0.01, np.float32)
    flat[0, 0, 2] = 0.009
    np.testing.assert_array_equal(
        pick_depth(
            flat,
            np.ones_like(flat, bool),
            RefineConfig(step_m=0.01, depth_m=0.04, window_px=1, prior=0.5),
        ),
        [[0.0]],
    )
    # a window averages the neighbours' costs where they are valid
    cost = np.zeros((1, 3, S), np.float32)
    cost[0, 0] = cost[0, 2] = (steps - 2.0) ** 2
    cost[0, 1] = (steps - 4.0) ** 2 * 0.1  # alone it would say 4
    got = pick_depth(
        cost,
        np.ones_like(cost, bool),
        RefineConfig(step_m=0.01, depth_m=0.04, window_px=3, prior=0.0),
    )
    assert abs(got[0, 1] - 0.02) < 0.005


def test_bad_settings_and_inputs():
    with pytest.raises(ValueError, match="cameras: expected an integer >= 2"):
        RefineConfig(cameras=1)
    with pytest.raises(ValueError, match="window_px: expected an odd integer"):
        RefineConfig(window_px=4)
    with pytest.raises(ValueError, match="step_m: expected a positive number of metres"):
        RefineConfig(step_m=0.0)
    with pytest.raises(ValueError, match="prior: expected a number >= 0"):
        RefineConfig(prior=float("nan"))
    with pytest.raises(ValueError, match="at most 511 steps along a ray, got 0.08 / 0.0001"):
        RefineConfig(step_m=0.0001)
    with pytest.raises(TypeError, match="frame: expected a HullFrame"):
        refine_depth(None, [], None)
