"""Masked, edge-preserving low-pass filtering of depth maps."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.splat import _reference as ref
from hullsplat.splat.lowpass import LowpassConfig, check_depth_mask, lowpass_depth

METHODS = ("bilateral", "symmetric", "guided", "median")


def _small_scene(seed: int = 0, size: int = 16):
    """A 16x16 slanted plane with noise, a 0.5 m step inside the mask, and a notch of
    empty pixels cut into it."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:size, 0:size]
    depth = 2.0 + 0.004 * xs + 0.002 * ys + rng.normal(0, 0.003, (size, size))
    depth[:, size // 2 + 3 :] += 0.5  # a limb in front of the body: a step of 0.5 m
    mask = np.ones((size, size), bool)
    mask[:5, :4] = False
    mask[10:, 12:14] = False
    depth = np.where(mask, depth, np.nan).astype(np.float32)
    return depth, mask


@pytest.mark.parametrize("radius", [1, 2, 3])  # cv2 with a band; 3: the masked median alone
def test_median_matches_reference(radius):
    depth, mask = _small_scene()
    out = lowpass_depth(depth, mask, LowpassConfig(method="median", radius=radius))
    want = ref.masked_median_reference(depth, mask, radius)
    # float32 median of float32 values: exact, up to the float32 mean of two middle values
    np.testing.assert_allclose(out[mask], want[mask], rtol=0, atol=1e-6)
    assert np.all(np.isnan(out[~mask]))


def test_bilateral_matches_reference():
    depth, mask = _small_scene(1)
    cfg = LowpassConfig(method="bilateral", radius=2, sigma_space=1.5, sigma_depth=0.01)
    out = lowpass_depth(depth, mask, cfg)
    want = ref.masked_bilateral_reference(depth, mask, 2, 1.5, 0.01)
    # cv2 interpolates its range weights in a 4096-bin table spanning the depth range plus the
    # fill (~0.9 m here: 0.2 mm bins, 0.02 sigma); measured error 7e-7 m, bound 1e-5 m
    np.testing.assert_allclose(out[mask], want[mask], rtol=0, atol=1e-5)
    assert np.all(np.isnan(out[~mask]))


def test_symmetric_matches_reference():
    depth, mask = _small_scene(1)
    cfg = LowpassConfig(method="symmetric", radius=2, sigma_space=1.5, sigma_depth=0.01)
    out = lowpass_depth(depth, mask, cfg)
    want = ref.symmetric_bilateral_reference(depth, mask, 2, 1.5, 0.01)
    # float64 sums rounded to float32 at ~2 m: half an ulp is 1.2e-7 m
    np.testing.assert_allclose(out[mask], want[mask], rtol=0, atol=3e-7)
    assert np.all(np.isnan(out[~mask]))


def test_symmetric_keeps_a_plane_where_the_silhouette_cuts_the_window():
    """A slanted plane seen through a disc: the symmetric pairs give it back at the rim,
    where the plain bilateral's half windows pull it toward the inside."""
    size = 40
    ys, xs = np.mgrid[0:size, 0:size]
    depth = (2.0 + 0.006 * xs + 0.004 * ys).astype(np.float32)  # 6 mm a pixel: a steep slant
    mask = (xs - 19.5) ** 2 + (ys - 19.5) ** 2 < 15.0**2
    out = lowpass_depth(depth, mask, LowpassConfig(method="symmetric"))
    # exact up to float32 rounding of ~2 m depths (2.4e-7 m an ulp)
    assert np.abs(out - depth)[mask].max() < 1e-6
    rim = lowpass_depth(depth, mask, LowpassConfig(method="bilateral")) - depth
    # the bilateral's error at the rim, for contrast: a good part of a millimetre
    assert np.abs(rim[mask]).max() > 1e-3


def test_guided_matches_reference():
    depth, mask = _small_scene(2)
    cfg = LowpassConfig(method="guided", radius=2, sigma_depth=0.01)
    out = lowpass_depth(depth, mask, cfg)
    want = ref.masked_guided_reference(depth, mask, 2, 0.01**2)
    # float32 box sums of offset depths (|x| < 0.6 m): measured 2e-7 m, bound 5e-6 m
    np.testing.assert_allclose(out[mask], want[mask], rtol=0, atol=5e-6)


@pytest.mark.parametrize("method", METHODS)
def test_outside_pixels_take_no_part(method):
    depth, mask = _small_scene(3)
    cfg = LowpassConfig(method=method)
    base = lowpass_depth(depth, mask, cfg)
    for junk in (np.inf, -np.inf, 0.0, 1e6, -5.0):
        d = depth.copy()
        d[~mask] = junk
        out = lowpass_depth(d, mask, cfg)
        np.testing.assert_array_equal(out[mask], base[mask])
        assert np.all(np.isnan(out[~mask]))


@pytest.mark.parametrize("method", METHODS)
def test_step_inside_mask_is_kept(method):
    """A 0.5 m depth step (one surface in front of another) is not blurred."""
    size = 24
    ys, xs = np.mgrid[0:size, 0:size]
    depth = np.where(xs < 12, 2.0, 2.5).astype(np.float32)
    mask = np.ones((size, size), bool)
    out = lowpass_depth(depth, mask, LowpassConfig(method=method))
    err = np.abs(out - depth).max()
    # bilateral: range weight exp(-(0.5/0.03)^2/2) = 1e-60; median: the majority side wins;
    # guided: a window across the step keeps a = var/(var+eps) = 0.986, i.e. 1.4% of the
    # half step leaks (3.5 mm predicted, 3.7 mm measured)
    bound = 0.02 * 0.5 if method == "guided" else 1e-6
    assert err <= bound


@pytest.mark.parametrize("method", METHODS)
def test_noise_is_reduced(method):
    rng = np.random.default_rng(4)
    size = 48
    ys, xs = np.mgrid[0:size, 0:size]
    truth = (2.0 + 0.003 * xs - 0.002 * ys).astype(np.float32)
    noisy = (truth + rng.normal(0, 0.002, truth.shape)).astype(np.float32)
    mask = np.ones(truth.shape, bool)
    out = lowpass_depth(noisy, mask, LowpassConfig(method=method))
    inner = (slice(3, -3), slice(3, -3))
    before = np.std((noisy - truth)[inner])
    after = np.std((out - truth)[inner])
    # 5x5 windows average ~13-25 samples: noise falls by ~3-5x (median: ~2.5x); require 2x
    assert after < 0.5 * before


def test_none_copies_with_nan_outside():
    depth, mask = _small_scene(5)
    d = depth.copy()
    d[~mask] = 7.0
    out = lowpass_depth(d, mask, LowpassConfig(method="none"))
    np.testing.assert_array_equal(out[mask], depth[mask])
    assert np.all(np.isnan(out[~mask]))


def test_empty_mask_gives_all_nan():
    depth = np.full((8, 8), np.nan, np.float32)
    out = lowpass_depth(depth, np.zeros((8, 8), bool))
    assert out.shape == (8, 8) and np.all(np.isnan(out))


def test_nan_or_inf_inside_mask_rejected():
    depth, mask = _small_scene(6)
    for bad in (np.nan, np.inf):
        d = depth.copy()
        d[7, 9] = bad
        with pytest.raises(ValueError, match=r"depth: expected finite values > 0.*row 7, column 9"):
            lowpass_depth(d, mask)


def test_nonpositive_depth_rejected():
    depth, mask = _small_scene(7)
    for bad in (0.0, -1.0):
        d = depth.copy()
        d[8, 8] = bad
        with pytest.raises(ValueError, match="<= 0"):
            lowpass_depth(d, mask)


def test_shape_mismatch_rejected():
    depth, mask = _small_scene(8)
    with pytest.raises(ValueError, match=r"mask: expected shape \(16, 16\)"):
        lowpass_depth(depth, mask[:, :-1])
    with pytest.raises(ValueError, match="depth: expected a non-empty"):
        check_depth_mask(depth[None], mask[None])


def test_mask_and_depth_types():
    depth, mask = _small_scene(9)
    with pytest.raises(TypeError, match="mask: expected a bool"):
        lowpass_depth(depth, mask.astype(np.float32))
    with pytest.raises(TypeError, match="depth: expected a floating-point"):
        lowpass_depth(np.ones((4, 4), np.int32), np.ones((4, 4), bool))
    out = lowpass_depth(depth, mask.astype(np.uint8))  # 0/1 integer masks are accepted
    assert np.isfinite(out[mask]).all()


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="method"):
        LowpassConfig(method="gaussian")
    with pytest.raises(ValueError, match="radius"):
        LowpassConfig(radius=-1)
    with pytest.raises(ValueError, match="sigma_depth"):
        LowpassConfig(sigma_depth=0.0)
    with pytest.raises(TypeError, match="LowpassConfig"):
        lowpass_depth(np.ones((4, 4), np.float32), np.ones((4, 4), bool), cfg="bilateral")
