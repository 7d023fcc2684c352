"""The photo-consistent outline: kernel vs loop reference, and what it carves on a capture."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.hull import _reference as ref
from hullsplat.hull.photo import PhotoConfig, _carved, outline_band, photo_outline
from hullsplat.hull.texture import _as_images, reference_depths
from hullsplat.hull.visual_hull import hull_depth, prepare_frame


@pytest.fixture(scope="module")
def capture(ring_capture):
    return ring_capture  # tests/hull/conftest.py


def test_kernel_matches_loop_reference(capture):
    ds = capture
    frame = prepare_frame(ds.cameras, ds.masks(1))
    hd = hull_depth(frame, ds.virtual_camera)
    cfg = PhotoConfig()
    # 150 pixels of the outline band (the loop reference is slow)
    ys, xs = np.nonzero(outline_band(hd.mask, cfg.band_px))
    pick = np.random.default_rng(0).choice(len(ys), 150, replace=False)
    band = np.zeros_like(hd.mask)
    band[ys[pick], xs[pick]] = True
    images = ds.images(1)
    img, img_hw = _as_images(images, frame.cameras)
    got = _carved(frame, img, img_hw, hd, cfg, band)
    want = ref.photo_carve_reference(
        hd.depth,
        band,
        ds.virtual_camera,
        ds.cameras,
        images,
        np.asarray(frame.masks),
        frame.cfg.threshold,
        reference_depths(frame, cfg.visibility_scale),
        cfg.visibility_tolerance,
        cfg.cameras,
        cfg.min_cameras,
        cfg.threshold,
        cfg.step_m,
        int(np.floor(cfg.depth_m / cfg.step_m)) + 1,
    )
    assert not got[~band].any()
    # both carve and keep some of the sample, so the comparison means something
    assert 0 < want.sum() < 150
    np.testing.assert_array_equal(got, want)


def test_outline_moves_toward_the_true_silhouette(capture):
    from hullsplat.datasets_synth.evaluate import read_ground_truth

    ds = capture
    for f in range(ds.num_frames):
        frame = prepare_frame(ds.cameras, ds.masks(f))
        hd = hull_depth(frame, ds.virtual_camera)
        out = photo_outline(frame, ds.images(f), hd)
        truth = read_ground_truth(ds, f).mask
        carved = hd.mask & ~out.mask
        assert not (out.mask & ~hd.mask).any()  # it only removes pixels
        assert np.isnan(out.depth[carved]).all()
        np.testing.assert_array_equal(out.depth[out.mask], hd.depth[out.mask])
        excess = hd.mask & ~truth

        def iou(m, truth=truth):
            return (m & truth).sum() / (m | truth).sum()

        # Measured on these two frames: IoU 0.895 -> 0.931 and 0.780 -> 0.856; 59 % and
        # 47 % of the excess carved; 2.4 % and 1.5 % of the object's pixels carved (its
        # own rim, where the captures blend into the background). The bounds leave room
        # for renderer differences, not for a carving that stops working.
        assert iou(out.mask) >= iou(hd.mask) + 0.02
        assert (carved & excess).sum() >= 0.35 * excess.sum()
        assert (carved & truth).sum() <= 0.04 * (hd.mask & truth).sum()


def test_a_uniformly_coloured_object_keeps_its_outline(capture):
    # one colour in every image: every point is consistent, nothing can be carved
    ds = capture
    frame = prepare_frame(ds.cameras, ds.masks(0))
    hd = hull_depth(frame, ds.virtual_camera)
    grey = np.full((len(ds.cameras), 512, 512, 3), 0.4, np.float32)
    out = photo_outline(frame, grey, hd)
    np.testing.assert_array_equal(out.mask, hd.mask)


def test_a_dense_rig_narrows_the_band_and_then_skips_it(capture):
    cfg = PhotoConfig()
    # the hull's excess falls as 1 / n^2: 8 px for 8 cameras, 2 for 16, under 1 for 27
    assert cfg.band_width(4) == cfg.band_width(8) == 8.0
    assert cfg.band_width(16) == pytest.approx(2.0)
    assert cfg.band_width(27) < 1.0
    ds = capture
    # each camera twice: 16 views of the object, a 2-pixel band, carving only there
    cams, masks = list(ds.cameras) * 2, np.concatenate([ds.masks(1)] * 2)
    images = np.concatenate([ds.images(1)] * 2)
    frame = prepare_frame(cams, masks)
    hd = hull_depth(frame, ds.virtual_camera)
    out = photo_outline(frame, images, hd)
    carved = hd.mask & ~out.mask
    assert carved.any() and not (carved & ~outline_band(hd.mask, 2.0)).any()
    # four times: 32 views, the band under a pixel, nothing carved
    frame = prepare_frame(list(ds.cameras) * 4, np.concatenate([ds.masks(1)] * 4))
    hd = hull_depth(frame, ds.virtual_camera)
    out = photo_outline(frame, np.concatenate([ds.images(1)] * 4), hd)
    np.testing.assert_array_equal(out.mask, hd.mask)


def test_bad_settings_and_inputs():
    with pytest.raises(ValueError, match="cameras: expected an integer >= 1"):
        PhotoConfig(cameras=0)
    with pytest.raises(ValueError, match="threshold: expected a positive number"):
        PhotoConfig(threshold=-1.0)
    with pytest.raises(ValueError, match="visibility_scale"):
        PhotoConfig(visibility_scale=2.0)
    with pytest.raises(TypeError, match="frame: expected a HullFrame"):
        photo_outline(None, [], None)


def test_outline_band():
    m = np.zeros((9, 9), bool)
    m[1:8, 1:8] = True
    band = outline_band(m, 1.0)
    assert band[1, 4] and band[7, 4] and not band[2, 4] and not band[0, 4]
    # beyond the image counts as outside: the centre of a full 3x3 is 2 pixels from it
    assert outline_band(np.ones((3, 3), bool), 2.0).all()
    assert not outline_band(np.ones((3, 3), bool), 1.0)[1, 1]
