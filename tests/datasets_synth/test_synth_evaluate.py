import numpy as np
import pytest
from hullsplat.datasets_synth.evaluate import _display, compare, error_breakdown, psnr, ssim


def test_error_breakdown_splits_the_error_by_mask():
    rng = np.random.default_rng(3)
    ref = np.zeros((20, 30, 3), np.float32)
    true = np.zeros((20, 30), bool)
    true[5:15, 5:20] = True
    ref[true] = rng.uniform(0.1, 0.9, (true.sum(), 3))
    hull = true.copy()
    hull[5:15, 20:24] = True  # the hull reaches past the object
    hull[5:7, 5:20] = False  # and misses a strip of it
    img = ref.copy()
    img[hull] += 0.05
    out = error_breakdown(img, ref, hull, true)
    shares = [out[f"share_{k}"] for k in ("excess", "missing", "object", "background")]
    assert sum(shares) == pytest.approx(1.0)
    assert out["share_missing"] == 0.0 and out["share_background"] == 0.0
    # the same sums by hand, in the display space psnr uses
    se = ((_display(img) - _display(ref)) ** 2).sum(axis=2)
    assert out["share_excess"] == pytest.approx(se[hull & ~true].sum() / se.sum())
    both = hull & true
    assert out["psnr_object"] == pytest.approx(psnr(img[both][None], ref[both][None]))
    # error on the object alone: the whole-image PSNR is diluted by the exact background
    on_object = ref.copy()
    on_object[both] += 0.05
    alone = error_breakdown(on_object, ref, hull, true)
    assert alone["share_object"] == pytest.approx(1.0)
    assert alone["psnr_object"] < psnr(on_object, ref) - 3.0  # the object is < 1/2 the image


def test_error_breakdown_of_identical_images_and_bad_shapes():
    ref = np.full((4, 4, 3), 0.5, np.float32)
    m = np.ones((4, 4), bool)
    out = error_breakdown(ref, ref, m, m)
    assert out["psnr_object"] == float("inf") and out["share_object"] == 0.0
    with pytest.raises(ValueError, match="error_breakdown: expected"):
        error_breakdown(ref, ref, m[:3], m)


def test_compare_equals_psnr_and_ssim():
    rng = np.random.default_rng(5)
    ref = rng.uniform(0.0, 1.2, (32, 40, 3)).astype(np.float32)  # some values clip
    img = ref + rng.normal(0.0, 0.02, ref.shape).astype(np.float32)
    p, s = compare(img, ref)
    assert p == psnr(img, ref) and s == ssim(img, ref)
    assert 20.0 < p < 60.0 and 0.5 < s < 1.0


def test_display_encoding_matches_float64_srgb():
    x = np.linspace(-0.1, 1.1, 2001, dtype=np.float32).reshape(-1, 1, 1).repeat(3, axis=2)
    c = np.clip(x.astype(np.float64), 0.0, 1.0)
    exact = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    # float32 pow and products: a few float32 ulps of values <= 1
    assert np.abs(_display(x) - exact).max() < 1e-6
