"""Silhouettes from masks, thresholds, background plates and chroma keys, and their clean-up.

Synthetic 128x128 images with known answers: a disk (or two) of known radius.
"""

import dataclasses
import warnings

import cv2
import numpy as np
import pytest
from hullsplat.hull.dataset import linear_to_srgb8, srgb_to_linear
from hullsplat.hull.silhouettes import (
    SilhouetteConfig,
    SilhouetteWarning,
    as_mask,
    background_mask,
    chroma_key_mask,
    clean_mask,
    dark_backdrop_config,
    make_silhouette,
    make_silhouettes,
    mask_coverage_check,
    threshold_mask,
)

H = W = 128


def disk(cx=64.0, cy=64.0, r=30.0, shape=(H, W)) -> np.ndarray:
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def grey_image(mask, fg=0.5, bg=0.005, noise=0.002, seed=0) -> np.ndarray:
    """(H, W, 3) float32 linear: ``fg`` on the mask, ``bg`` elsewhere, Gaussian noise."""
    rng = np.random.default_rng(seed)
    img = np.where(mask[..., None], fg, bg) + rng.normal(0, noise, (*mask.shape, 3))
    return np.clip(img, 0, None).astype(np.float32)


# ------------------------------------------------------------------ threshold
def test_threshold_recovers_a_disk_exactly():
    truth = disk()
    # Noise 0.002 (15 sigma below the 0.03 gap to either level): no pixel can cross.
    got = threshold_mask(grey_image(truth), 0.0307)
    assert got.dtype == np.bool_ and got.shape == (H, W)
    assert np.array_equal(got, truth)


def test_threshold_invert_finds_a_dark_object_on_white():
    truth = disk()
    img = grey_image(truth, fg=0.005, bg=0.8)
    assert np.array_equal(threshold_mask(img, 0.1, invert=True), truth)
    assert np.array_equal(threshold_mask(img, 0.1), ~truth)


def test_uint8_input_is_read_as_srgb():
    truth = disk()
    srgb = linear_to_srgb8(grey_image(truth, fg=0.04, bg=0.02, noise=0.0))
    # 0.04 and 0.02 linear lie either side of 0.0307 (sRGB 0.19): the uint8 image must be
    # decoded from sRGB first, or both levels (56 and 39 of 255, i.e. 0.22, 0.15) would pass.
    assert np.array_equal(threshold_mask(srgb, 0.0307), truth)
    assert np.array_equal(
        threshold_mask(srgb, 0.0307), threshold_mask(srgb_to_linear(srgb), 0.0307)
    )


def test_dark_shadows_at_the_outline_and_inside_are_repaired():
    truth = disk(r=40)
    img = grey_image(truth)
    ys, xs = np.mgrid[0:H, 0:W]
    shadow = truth & (np.abs(ys - 64) <= 2) & (xs < 90)  # a dark band reaching the outline
    shadow |= disk(70, 50, 6)  # a dark blob inside
    img[shadow] = 0.01
    raw = make_silhouette(SilhouetteConfig(method="threshold"), image=img)
    cleaned = make_silhouette(dark_backdrop_config(margin=0), image=img)
    # Raw loses the band and blob (~3% of the disk); the closing (7 px) bridges the 5 px
    # band at the outline and hole filling takes the blob. What remains are the closing's
    # own corners where the band meets the outline: a handful of pixels of 5000.
    assert iou(raw, truth) < 0.98
    assert iou(cleaned, truth) > 0.998


def test_specks_are_removed_by_opening_and_largest_component():
    truth = disk()
    img = grey_image(truth)
    rng = np.random.default_rng(3)
    ys, xs = rng.integers(0, H, 40), rng.integers(0, W, 40)
    speck = ~truth[ys, xs]
    img[ys[speck], xs[speck]] = 0.6  # isolated bright background pixels
    img[5:8, 5:9] = 0.6  # a 3x4 blob a 1 px opening keeps, the component filter does not
    raw = threshold_mask(img, 0.0307)
    assert (raw & ~truth).sum() > 20
    cfg = SilhouetteConfig(method="threshold", open_radius=1, keep_largest=1)
    got = make_silhouette(cfg, image=img)
    # A 1 px opening of a radius-30 disk changes nothing but a few outline pixels.
    assert (got & ~truth).sum() == 0
    assert iou(got, truth) > 0.995


def test_keep_largest_and_min_area_select_components():
    a, b, c = disk(30, 30, 20), disk(95, 95, 15), disk(100, 20, 4)
    mask = a | b | c
    two = clean_mask(mask, SilhouetteConfig(keep_largest=2))
    assert np.array_equal(two, a | b)
    big = clean_mask(mask, SilhouetteConfig(min_area=100))  # c has ~50 pixels
    assert np.array_equal(big, a | b)
    one = clean_mask(mask, SilhouetteConfig(keep_largest=1))
    assert np.array_equal(one, a)


def test_fill_holes_fills_only_enclosed_background():
    ring = disk(r=30) & ~disk(r=10)
    notch = disk(cx=0, cy=64, r=40) & ~disk(cx=0, cy=64, r=20)  # a hole open to the border
    got = clean_mask(ring, SilhouetteConfig(fill_holes=True))
    assert np.array_equal(got, disk(r=30))
    assert np.array_equal(clean_mask(notch, SilhouetteConfig(fill_holes=True)), notch)


def test_margin_dilates_by_the_given_radius():
    truth = disk(r=20)
    got = clean_mask(truth, SilhouetteConfig(margin=4))
    assert (got >= truth).all()
    # The 9x9 elliptical structuring element is a digital disk of radius 4: the result is
    # a digital disk of radius ~24 (area within 3% of pi * 24^2, the digitisation error).
    assert got.sum() == pytest.approx(np.pi * 24**2, rel=0.03)
    assert not got[64, 64 + 26] and got[64, 64 + 24]


def test_opening_does_not_eat_an_object_cut_by_the_image_border():
    band = np.zeros((H, W), bool)
    band[:, :10] = True  # the object runs off the left, top and bottom edges
    got = clean_mask(band, SilhouetteConfig(open_radius=3, close_radius=3))
    assert np.array_equal(got, band)


def test_given_masks_polarity_and_types():
    truth = disk()
    u8 = np.where(truth, 255, 0).astype(np.uint8)
    assert np.array_equal(as_mask(u8), truth)
    assert np.array_equal(as_mask(255 - u8, invert=True), truth)  # TUM: 0 = object
    assert np.array_equal(as_mask(truth.astype(np.float32)), truth)
    assert np.array_equal(as_mask(truth), truth)
    cfg = SilhouetteConfig()  # default: masks as given, no clean-up
    assert np.array_equal(make_silhouette(cfg, mask=u8), truth)


# ----------------------------------------------------------------- background
def test_background_subtraction_on_a_textured_plate():
    rng = np.random.default_rng(5)
    plate = rng.uniform(0, 1, (H, W, 3)).astype(np.float32)
    truth = disk(60, 70, 25)
    img = plate.copy()
    img[truth] = rng.uniform(0, 1, (truth.sum(), 3))  # an object textured like the plate
    img += rng.normal(0, 0.005, img.shape).astype(np.float32)  # sensor noise
    raw = background_mask(img, plate, 0.04, shadow_ratio=None)  # the plain difference
    # Background: noise of 0.005 per channel gives distances ~0.009, never 0.04. Object:
    # a random colour lies within 0.04 of the plate's with probability ~2.7e-4 (a ball of
    # radius 0.04 in the unit cube): a pixel or so of ~2000.
    assert (raw & ~truth).sum() == 0
    assert (truth & ~raw).sum() <= 5
    plain = SilhouetteConfig(method="background", fill_holes=True, shadow_ratio=None)
    assert np.array_equal(make_silhouette(plain, image=img, background=plate), truth)
    # With the shadow test (the default), an object pixel whose random colour happens to be
    # a darker or brighter copy of the plate's (within 5.7 degrees, ratio 0.45..1.25) is
    # taken for a shadow: 43 of the 1961 here (2 %, measured), none outside the object.
    # Hole filling takes those inside; a few remain where they touch the outline.
    shadowed = background_mask(img, plate)
    assert (shadowed & ~truth).sum() == 0
    assert (truth & ~shadowed).sum() <= 0.03 * truth.sum()
    filled = make_silhouette(
        SilhouetteConfig(method="background", fill_holes=True), image=img, background=plate
    )
    assert not (filled & ~truth).any() and (truth & ~filled).sum() <= 6


def shadow_scene(seed: int = 0, sigma: float = 3 / 255):
    """A textured plate, an object of other colours, a soft shadow beside it, sensor noise.

    Returns the plate and the frame, (96, 128, 3) uint8 sRGB, each with its own Gaussian
    noise of ``sigma`` (in sRGB units, then rounded to 8 bits, as a camera's), the true
    (96, 128) bool object mask and the (96, 128) bool region the shadow darkens.
    """
    h, w = 96, 128
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:h, 0:w]
    # Texture: smooth random colours over sRGB 0.1..0.95 per channel, times a checker of
    # 8 px squares at 70 %: dark, bright, greyish and coloured patches all occur.
    base = cv2.resize(rng.uniform(0, 1, (h // 4, w // 4, 3)).astype(np.float32), (w, h))
    plate_srgb = 0.1 + 0.85 * np.clip(base, 0, 1)
    plate_srgb *= np.where(((xs // 8 + ys // 8) % 2 == 0)[..., None], 1.0, 0.7)
    plate = srgb_to_linear(np.round(plate_srgb * 255).astype(np.uint8))
    truth = ((xs - 50) / 22.0) ** 2 + ((ys - 48) / 30.0) ** 2 <= 1
    # The shadow: a blob beside the object (touching it), darkening the light by 40 %
    # (linear factor 0.6), its edge a soft penumbra (Gaussian blur, sigma 3 px).
    blob = (((xs - 82) / 22.0) ** 2 + ((ys - 58) / 24.0) ** 2 <= 1).astype(np.float32)
    blob = cv2.GaussianBlur(blob, (0, 0), 3)
    frame = plate * (1 - 0.4 * blob)[..., None]
    # The object: stripes of red, blue, green and near-black cloth.
    colours = np.array(
        [[0.7, 0.05, 0.05], [0.05, 0.15, 0.6], [0.1, 0.5, 0.1], [0.02, 0.02, 0.02]], np.float32
    )
    frame[truth] = colours[((xs // 5 + ys // 7) % len(colours))[truth]]

    def camera(linear, noise_seed):
        srgb = linear_to_srgb8(linear).astype(np.float32) / 255
        srgb += np.random.default_rng(noise_seed).normal(0, sigma, srgb.shape)
        return np.clip(np.round(srgb * 255), 0, 255).astype(np.uint8)

    return camera(plate, seed + 100), camera(frame, seed + 200), truth, blob > 0.05


def test_background_subtraction_survives_a_soft_shadow_and_sensor_noise():
    plate, frame, truth, shadow = shadow_scene()
    assert (shadow & ~truth).sum() > 0.5 * truth.sum()  # the shadow is no small matter
    clean = {"open_radius": 1, "close_radius": 2, "fill_holes": True, "keep_largest": 1}
    made = make_silhouette(
        SilhouetteConfig(method="background", **clean), image=frame, background=plate
    )
    old = make_silhouette(
        SilhouetteConfig(method="background", shadow_ratio=None, **clean),
        image=frame,
        background=plate,
    )
    raw = background_mask(frame, plate)
    # Measured over seeds 0..7 of this scene: with the shadow test, cleaned IoU
    # 0.995..0.9995 (0.999 for seed 0) and raw IoU 0.981..0.997 (the misses: near-black
    # cloth before the darkest plate squares, nearer the plate than the noise allowance;
    # 0..6 noise specks outside the object, at most 1 in the shadow). The plain difference
    # (threshold 0.04 alone) takes most of the shadow (74..80 % of its pixels beyond the
    # object; the rest, the faint penumbra and the darkest squares, differ by < 0.04) for
    # object: cleaned IoU 0.57..0.59. 0.98 and 0.95 leave room for other noise draws.
    assert iou(made, truth) >= 0.98
    assert iou(raw, truth) >= 0.95
    assert (raw & shadow & ~truth).sum() <= 5
    assert iou(old, truth) < 0.7
    assert (old & shadow & ~truth).sum() > 0.6 * (shadow & ~truth).sum()
    # No plain threshold does it: the best (0.2, seed 0) reaches 0.914, trading the
    # shadow's bright half for the object's pixels nearest the plate's colours.
    for t in (0.1, 0.2, 0.3):
        plain = SilhouetteConfig(
            method="background", shadow_ratio=None, background_threshold=t, **clean
        )
        assert iou(make_silhouette(plain, image=frame, background=plate), truth) < 0.95, t


def test_background_shadow_band_and_colour_limits():
    plate = np.full((8, 8, 3), 0.5, np.float32) * np.array([1.0, 0.8, 0.6], np.float32)
    for factor, expected in ((0.5, False), (0.3, True), (1.2, False), (1.5, True)):
        got = background_mask(plate * factor, plate)
        assert got.all() == expected and got.any() == expected, factor
    # A shadow turned blue: 0.6 x the plate, blue x 1.6 more. Its colour change is 0.098
    # (linear) at a brightness of 0.47 (tangent 0.21, 11.7 degrees): beyond the default
    # allowance, 0.1 x 0.47 + 0.02 = 0.067, within 0.2 x 0.47 + 0.02 = 0.114.
    tinted = plate * np.array([0.6, 0.6, 0.6 * 1.6], np.float32)
    assert background_mask(tinted, plate).all()
    assert not background_mask(tinted, plate, chroma_tol=0.2).any()
    # Dark pixels: a colour change of 0.01 (noise) is within the floor, whatever the angle.
    dark = np.full((8, 8, 3), 0.01, np.float32)
    assert not background_mask(dark + np.float32([0.01, 0, 0]), dark, 0.0).any()
    assert background_mask(dark + np.float32([0.01, 0, 0]), dark, 0.0, noise_floor=0.0).all()
    with pytest.raises(ValueError, match=r"shadow_ratio: expected 0 <= low <= 1 <= high"):
        background_mask(plate, plate, shadow_ratio=(0.5, 0.9))
    with pytest.raises(ValueError, match=r"chroma_tol: expected a finite number >= 0"):
        background_mask(plate, plate, chroma_tol=-1)


# ------------------------------------------------------------------- coverage
def test_coverage_check_warns_names_the_camera_and_raises_when_strict():
    full = np.ones((H, W), bool)
    empty = np.zeros((H, W), bool)
    with pytest.warns(
        SilhouetteWarning, match=r"cam_03: the silhouette covers 100 % .*more than 60 %"
    ):
        assert mask_coverage_check(full, "cam_03") == 1.0
    with pytest.warns(
        SilhouetteWarning, match=r"cam_04: the silhouette covers 0 % .*less than 0.05 %"
    ):
        assert mask_coverage_check(empty, "cam_04") == 0.0
    with pytest.raises(ValueError, match=r"cam_03: the silhouette covers 100 %"):
        mask_coverage_check(full, "cam_03", strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert mask_coverage_check(disk(), "cam_05") == pytest.approx(disk().mean())
        tiny = np.zeros((H, W), bool)
        tiny[3, 3:12] = True  # 9 of 16384 pixels, 0.055 %: small but plausible
        mask_coverage_check(tiny, "cam_06")
    with pytest.raises(ValueError, match=r"mask: expected an \(H, W\) bool array"):
        mask_coverage_check(full.astype(np.uint8), "cam_03")


def test_chroma_key_with_the_wrong_key_is_not_silent():
    # A blue screen keyed as green: no pixel is screen, the mask covers the whole image.
    rng = np.random.default_rng(2)
    blue = np.array([0.05, 0.1, 0.5], np.float32)
    img = (blue * rng.uniform(0.9, 1.1, (H, W, 3))).astype(np.float32)
    img[disk()] = (0.6, 0.3, 0.2)
    cfg = SilhouetteConfig(method="chroma")  # key (0.05, 0.5, 0.1): green
    with pytest.warns(SilhouetteWarning, match=r"cam_01: the silhouette covers 100 %.*key_color"):
        got = make_silhouette(cfg, image=img, name="cam_01")
    assert got.all()
    with pytest.raises(ValueError, match=r"cam_01: the silhouette covers 100 %"):
        make_silhouette(cfg, image=img, name="cam_01", strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the right key: the disk alone, no warning
        right = make_silhouette(dataclasses.replace(cfg, key_color=tuple(blue)), image=img)
    assert np.array_equal(right, disk())


def test_made_masks_are_checked_given_masks_are_not():
    black = np.zeros((H, W, 3), np.float32)
    with pytest.warns(SilhouetteWarning, match=r"camera 1: the silhouette covers 0 %.*threshold"):
        make_silhouettes(SilhouetteConfig(method="threshold"), images=[grey_image(disk()), black])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_silhouette(SilhouetteConfig(), mask=np.ones((H, W), bool))  # the user's truth
    plate = grey_image(disk(), fg=0.3, bg=0.3)
    with pytest.warns(SilhouetteWarning, match=r"left: the silhouette covers 100 %.*plate"):
        # a plate from another camera: everything differs
        make_silhouettes(
            SilhouetteConfig(method="background"),
            images=[np.full((H, W, 3), 0.9, np.float32)],
            backgrounds=[plate * np.float32([1, 0.2, 0.2])],
            names=["left"],
        )


def test_chroma_key_ignores_screen_brightness_and_keeps_dark_clothes():
    rng = np.random.default_rng(7)
    key = np.array([0.05, 0.5, 0.1], np.float32)
    shade = np.linspace(0.3, 1.6, W, dtype=np.float32)[None, :, None]  # uneven lighting
    img = np.broadcast_to(key * shade, (H, W, 3)).copy()
    img *= rng.uniform(0.97, 1.03, img.shape).astype(np.float32)  # 3% colour noise
    truth = disk(64, 64, 30)
    colours = np.array([[0.6, 0.2, 0.1], [0.4, 0.4, 0.4], [0.1, 0.1, 0.6], [0.004, 0.006, 0.003]])
    img[truth] = colours[rng.integers(0, len(colours), truth.sum())]  # the last: near black
    got = chroma_key_mask(img, key, 0.15, min_brightness=0.01)
    # Screen chromaticity stays within ~0.03 of the key's under 3% noise (threshold 0.15);
    # the object's colours are >= 0.3 away or below min_brightness: exact answer.
    assert np.array_equal(got, truth)
    cfg = SilhouetteConfig(method="chroma", key_color=tuple(key))
    assert np.array_equal(make_silhouette(cfg, image=img), truth)


def test_make_silhouettes_stacks_and_checks_counts():
    truth = disk()
    imgs = np.stack([grey_image(truth, seed=s) for s in range(3)])
    got = make_silhouettes(SilhouetteConfig(method="threshold"), images=imgs)
    assert got.shape == (3, H, W) and all(np.array_equal(g, truth) for g in got)
    with pytest.raises(ValueError, match=r"masks: expected 3 to match the 3 images, got 2"):
        make_silhouettes(SilhouetteConfig(), images=imgs, masks=[truth, truth])


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"method": "magic"}, "method"),
        ({"open_radius": -1}, "open_radius"),
        ({"margin": 1.5}, "margin"),
        ({"threshold": float("nan")}, "threshold"),
        ({"key_color": (0, 0, 0)}, "key_color"),
        ({"key_color": (1, 0)}, "key_color"),
        ({"shadow_ratio": (1.1, 1.3)}, "shadow_ratio"),
        ({"shadow_ratio": (0.5,)}, "shadow_ratio"),
        ({"chroma_tol": -0.1}, "chroma_tol"),
        ({"noise_floor": float("inf")}, "noise_floor"),
    ],
)
def test_config_rejects_bad_fields(changes, field):
    with pytest.raises(ValueError, match=rf"SilhouetteConfig\.{field}: expected"):
        dataclasses.replace(SilhouetteConfig(), **changes)


def test_bad_inputs_name_the_argument():
    img = grey_image(disk())
    with pytest.raises(
        ValueError, match=r"image: expected an \(H, W, 3\) image, got shape \(128, 128\)"
    ):
        threshold_mask(img[..., 0], 0.1)
    with pytest.raises(ValueError, match="image: expected float32 linear RGB or uint8"):
        threshold_mask(img.astype(np.int32), 0.1)
    with pytest.raises(ValueError, match="image: expected finite values"):
        bad = img.copy()
        bad[3, 4, 1] = np.nan
        threshold_mask(bad, 0.1)
    with pytest.raises(
        ValueError, match="background: expected the image's size 128x128, got 64x128"
    ):
        background_mask(img, img[:, :64], 0.04)
    with pytest.raises(ValueError, match="mask: method 'mask' needs a mask"):
        make_silhouette(SilhouetteConfig(), image=img)
    with pytest.raises(ValueError, match="mask: expected the image's size 128x128, got 64x128"):
        make_silhouette(SilhouetteConfig(), image=img, mask=disk()[:, :64])
    with pytest.raises(ValueError, match="background: method 'background' needs a background"):
        make_silhouette(SilhouetteConfig(method="background"), image=img)
    with pytest.raises(ValueError, match="image: method 'threshold' needs the colour image"):
        make_silhouette(SilhouetteConfig(method="threshold"), mask=disk())
    with pytest.raises(ValueError, match=r"mask: expected an \(H, W\) bool array"):
        clean_mask(disk().astype(np.uint8), SilhouetteConfig())
    with pytest.raises(TypeError, match="cfg: expected a SilhouetteConfig"):
        make_silhouette({"method": "mask"}, mask=disk())
