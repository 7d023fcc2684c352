"""Silhouettes: boolean object masks, given or made from images, and their clean-up.

A silhouette is an ``(H, W)`` bool array, True where the object is. It comes either from a
given mask, or from the colour image by one of three rules:

- ``"threshold"``: the object is brighter (or, with ``invert``, darker) than a fixed level,
  for objects on a black (or white) backdrop;
- ``"background"``: the object is where the image differs from a plate of the empty scene,
  other than as a shadow does (darker, same colour) or sensor noise does;
- ``"chroma"``: the object is where the colour is not the screen's (green or blue screen).

Then :func:`clean_mask` applies, in this order: an opening (removes specks), a closing
(bridges narrow gaps, such as dark shadows at the outline), hole filling, keeping the
largest connected components, and an optional safety margin (a dilation, so that a small
calibration error does not carve the object away in the visual hull).

Images are ``(H, W, 3)``: float32 linear RGB (the project's convention in memory), or uint8,
read as 8-bit sRGB and decoded to linear first. Every level below is therefore in linear
units: a threshold of 0.0307 in linear is 0.19 in sRGB, or 48.5 of 255.

A made silhouette that covers more than 60 % or less than 0.05 % of its image is almost
always a wrong setting (a key colour that is not the screen's, a plate from another camera),
not an object: :func:`mask_coverage_check` warns (:class:`SilhouetteWarning`) or, strict,
raises, and :func:`make_silhouette` applies it to every mask it makes from an image.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np

METHODS = ("mask", "threshold", "background", "chroma")

#: A made mask covering more of its image than this fraction is suspect (:func:`mask_coverage_check`).
MAX_COVERAGE = 0.60
#: ... and less than this fraction (0.05 %).
MIN_COVERAGE = 0.0005


class SilhouetteWarning(UserWarning):
    """A silhouette that is most likely wrong (covers almost all or almost none of its image)."""


#: sRGB 0.19 (the Middlebury authors' threshold for their black-backdrop sets) in linear units.
SRGB_019_LINEAR = 0.030713


@dataclass(frozen=True)
class SilhouetteConfig:
    """How silhouettes are made and cleaned.

    The defaults take given masks as they are (no clean-up); :func:`dark_backdrop_config`
    is a preset for objects on a black backdrop.

    Attributes
    ----------
    method : str, default "mask"
        ``"mask"`` (masks given), ``"threshold"``, ``"background"`` or ``"chroma"``.
    invert : bool, default False
        ``"mask"``: the object is where the mask is dark (0), as in the TUM data sets.
        ``"threshold"``: the object is darker than ``threshold`` (a white backdrop).
    threshold : float, default 0.0307
        ``"threshold"``: level on the brightest channel of the linear RGB image; the object
        is above it. The default is sRGB 0.19 (48.5 of 255).
    background_threshold : float, default 0.04
        ``"background"``: Euclidean distance in linear RGB between the image and the plate
        up to which a pixel is background whatever its colour. With ``shadow_ratio=None``
        it is the only test: every pixel farther than this from the plate is object, cast
        shadows included.
    shadow_ratio : (float, float) or None, default (0.45, 1.25)
        ``"background"``: the band of brightness ratios (image over plate, along the plate's
        colour: ``alpha = I.P / P.P`` in linear RGB) of a pixel that is still background if
        its colour is the plate's: a soft cast shadow (down to 0.45, i.e. 55 % darker) or
        a brighter exposure (up to 1.25). None turns the shadow test off (plain difference).
        Needs ``0 <= low <= 1 <= high``.
    chroma_tol : float, default 0.1
        ``"background"``: the largest colour change a shadow may make, as the part of the
        pixel's colour not along the plate's (``|I - alpha P|``) over the shadowed plate's
        brightness (``alpha |P|``): the tangent of the angle between the two RGB vectors,
        0.1 is 5.7 degrees. Shadows keep their chromaticity (lit by a dimmer, similar light).
    noise_floor : float, default 0.02
        ``"background"``: sensor noise allowance in linear units added to both shadow tests
        (the brightness band and the colour change), so that dark pixels, whose colour is
        mostly noise, are not taken for object. 0.02 is about the linear noise of a
        near-white pixel with 8-bit sRGB noise of 3/255 (~0.01 at mid grey); the relative
        ``chroma_tol`` covers the noise that grows with brightness.
    key_color : (3,) float, default (0.05, 0.5, 0.1)
        ``"chroma"``: the screen's colour in linear RGB (a typical green screen). Only its
        chromaticity (colour divided by its channel sum) matters.
    chroma_threshold : float, default 0.15
        ``"chroma"``: a pixel whose chromaticity lies closer than this (Euclidean, in
        chromaticity coordinates, which sum to 1) to the key's is screen.
    min_brightness : float, default 0.01
        ``"chroma"``: pixels whose brightest linear channel is below this have no reliable
        colour and are counted as object (a keyer must not punch holes in dark clothes).
    open_radius : int, default 0
        Radius in pixels of the opening (disk); 0 skips it.
    close_radius : int, default 0
        Radius in pixels of the closing (disk); 0 skips it.
    fill_holes : bool, default False
        Fill background regions that do not touch the image border.
    keep_largest : int, default 0
        Keep this many largest 8-connected components; 0 keeps every one.
    min_area : int, default 0
        Drop components smaller than this many pixels.
    margin : int, default 0
        Safety margin: dilate the final mask by this many pixels (disk).
    """

    method: str = "mask"
    invert: bool = False
    threshold: float = SRGB_019_LINEAR
    background_threshold: float = 0.04
    shadow_ratio: tuple[float, float] | None = (0.45, 1.25)
    chroma_tol: float = 0.1
    noise_floor: float = 0.02
    key_color: tuple[float, float, float] = (0.05, 0.5, 0.1)
    chroma_threshold: float = 0.15
    min_brightness: float = 0.01
    open_radius: int = 0
    close_radius: int = 0
    fill_holes: bool = False
    keep_largest: int = 0
    min_area: int = 0
    margin: int = 0

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(
                f"SilhouetteConfig.method: expected one of {', '.join(METHODS)}, got {self.method!r}"
            )
        for name in (
            "threshold",
            "background_threshold",
            "chroma_tol",
            "noise_floor",
            "chroma_threshold",
            "min_brightness",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value >= 0):
                raise ValueError(
                    f"SilhouetteConfig.{name}: expected a finite number >= 0, got {value!r}"
                )
        for name in ("open_radius", "close_radius", "keep_largest", "min_area", "margin"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(
                    f"SilhouetteConfig.{name}: expected an integer >= 0, got {value!r}"
                )
        key = np.asarray(self.key_color, dtype=np.float64)
        if key.shape != (3,) or not np.all(np.isfinite(key)) or key.min() < 0 or key.sum() <= 0:
            raise ValueError(
                f"SilhouetteConfig.key_color: expected 3 non-negative numbers, not all 0, "
                f"got {self.key_color!r}"
            )
        object.__setattr__(self, "key_color", tuple(float(k) for k in key))
        if self.shadow_ratio is not None:
            object.__setattr__(
                self,
                "shadow_ratio",
                _check_shadow_ratio(self.shadow_ratio, "SilhouetteConfig.shadow_ratio"),
            )

    def to_dict(self) -> dict:
        """A JSON-ready dict of every field (for a data set's manifest)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def _check_shadow_ratio(value, name: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name}: expected two numbers (low, high) or None, got {value!r}"
        ) from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= 1 <= hi):
        raise ValueError(
            f"{name}: expected 0 <= low <= 1 <= high (the plate itself is background), "
            f"got {value!r}"
        )
    return (lo, hi)


def dark_backdrop_config(**changes) -> SilhouetteConfig:
    """Threshold preset for a light object on a black backdrop with dark self-shadows.

    Threshold sRGB 0.19; opening 1 px (specks of lit cloth), closing 7 px (shadows at the
    outline), holes filled (shadows inside), the largest component kept, a 3 px margin. It
    follows the Middlebury authors' recipe (threshold 0.19, dilate 10, erode 7: a closing
    plus 3 px) and adds the hole filling and the component filter. ``changes`` override
    fields.
    """
    base = {
        "method": "threshold",
        "threshold": SRGB_019_LINEAR,
        "open_radius": 1,
        "close_radius": 7,
        "fill_holes": True,
        "keep_largest": 1,
        "margin": 3,
    }
    return SilhouetteConfig(**{**base, **changes})


# ------------------------------------------------------------------ inputs
def _linear_image(image, name: str) -> np.ndarray:
    """(H, W, 3) float32 linear RGB from float32 linear or uint8 sRGB input."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"{name}: expected an (H, W, 3) image, got shape {img.shape}")
    if img.dtype == np.uint8:
        from .dataset import srgb_to_linear

        return srgb_to_linear(img)
    if not np.issubdtype(img.dtype, np.floating):
        raise ValueError(
            f"{name}: expected float32 linear RGB or uint8 sRGB, got dtype {img.dtype}"
        )
    img = img.astype(np.float32, copy=False)
    if not np.all(np.isfinite(img)):
        raise ValueError(f"{name}: expected finite values, got NaN or Inf")
    return img


def as_mask(mask, *, invert: bool = False, name: str = "mask") -> np.ndarray:
    """A given mask as ``(H, W)`` bool, True = object.

    Parameters
    ----------
    mask : (H, W) bool, uint8 or float
        bool as is; uint8 object above 127; float object above 0.5.
    invert : bool
        The object is the dark side (for example the TUM silhouettes, 0 = object).
    """
    m = np.asarray(mask)
    if m.ndim == 3 and m.shape[2] == 1:
        m = m[..., 0]
    if m.ndim != 2 or m.size == 0:
        raise ValueError(f"{name}: expected an (H, W) mask, got shape {m.shape}")
    if m.dtype == np.bool_:
        out = m.copy()
    elif m.dtype == np.uint8:
        out = m > 127
    elif np.issubdtype(m.dtype, np.floating) or np.issubdtype(m.dtype, np.integer):
        out = m > (0.5 if np.issubdtype(m.dtype, np.floating) else 127)
    else:
        raise ValueError(f"{name}: expected bool, uint8 or float, got dtype {m.dtype}")
    return ~out if invert else out


# ------------------------------------------------------------------ rules
def threshold_mask(image, threshold: float, *, invert: bool = False) -> np.ndarray:
    """Object where the brightest linear channel is above ``threshold`` (below, if ``invert``).

    Parameters
    ----------
    image : (H, W, 3) float32 linear RGB or uint8 sRGB
    threshold : float
        Linear level (sRGB 0.19 is 0.0307).

    Returns
    -------
    (H, W) bool
    """
    value = _linear_image(image, "image").max(axis=2)
    return value < threshold if invert else value > threshold


def background_mask(
    image,
    background,
    threshold: float = 0.04,
    *,
    shadow_ratio: tuple[float, float] | None = (0.45, 1.25),
    chroma_tol: float = 0.1,
    noise_floor: float = 0.02,
) -> np.ndarray:
    """Object where the image differs from the background plate, other than as a shadow does.

    With ``I`` the pixel's and ``P`` the plate's linear RGB, ``alpha = I.P / P.P`` (the
    brightness ratio along the plate's colour) and ``c = |I - alpha P|`` (the colour change,
    in linear units), a pixel is **background** when

    - ``|I - P| <= threshold`` (noise), or
    - ``low |P| - noise_floor <= alpha |P| <= high |P| + noise_floor`` (a shadow or a
      brighter exposure: the brightness is in the band) **and**
      ``c <= chroma_tol alpha |P| + noise_floor`` (with the plate's colour),

    and object otherwise. Cast shadows darken the backdrop but keep its chromaticity, so
    they pass; an object of another colour does not, however dark or bright. An object that
    is a darker copy of the plate's colour passes too: that is the price of shadows.

    Parameters
    ----------
    image, background : (H, W, 3) float32 linear RGB or uint8 sRGB
        The frame and a picture of the empty scene from the same camera.
    threshold : float, default 0.04
        Euclidean distance in linear RGB up to which a pixel is background in any case.
    shadow_ratio : (float, float) or None, default (0.45, 1.25)
        (low, high) brightness band of shadows, ``0 <= low <= 1 <= high``; None: no shadow
        test, the plain difference against ``threshold`` alone.
    chroma_tol : float, default 0.1
        Largest colour change of a shadow relative to its brightness (tangent of the
        angle between the RGB vectors).
    noise_floor : float, default 0.02
        Noise allowance in linear units added to both shadow tests (matters for dark
        pixels, whose colour is noise).

    Returns
    -------
    (H, W) bool
        True = object.
    """
    img = _linear_image(image, "image")
    plate = _linear_image(background, "background")
    if plate.shape != img.shape:
        raise ValueError(
            f"background: expected the image's size {img.shape[1]}x{img.shape[0]}, "
            f"got {plate.shape[1]}x{plate.shape[0]}"
        )
    for name, value in (
        ("threshold", threshold),
        ("chroma_tol", chroma_tol),
        ("noise_floor", noise_floor),
    ):
        if not (isinstance(value, int | float) and np.isfinite(value) and value >= 0):
            raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
    diff = img - plate
    obj = np.einsum("hwc,hwc->hw", diff, diff) > np.float32(threshold) ** 2
    if shadow_ratio is None:
        return obj
    lo, hi = _check_shadow_ratio(shadow_ratio, "shadow_ratio")
    pp = np.einsum("hwc,hwc->hw", plate, plate)
    p_len = np.sqrt(pp)
    alpha = np.einsum("hwc,hwc->hw", img, plate) / np.maximum(pp, np.float32(1e-12))
    bright = alpha * p_len  # the pixel's brightness along the plate's colour, linear
    floor = np.float32(noise_floor)
    in_band = (bright >= np.float32(lo) * p_len - floor) & (
        bright <= np.float32(hi) * p_len + floor
    )
    change = img - alpha[..., None] * plate
    change = np.sqrt(np.einsum("hwc,hwc->hw", change, change))
    same_colour = change <= np.float32(chroma_tol) * np.maximum(bright, 0) + floor
    return obj & ~(in_band & same_colour)


def chroma_key_mask(
    image, key_color, threshold: float, *, min_brightness: float = 0.01
) -> np.ndarray:
    """Object where the colour is not the screen's.

    Parameters
    ----------
    image : (H, W, 3) float32 linear RGB or uint8 sRGB
    key_color : (3,) float
        The screen's linear RGB colour; only its chromaticity is used.
    threshold : float
        Chromaticity distance below which a pixel is screen.
    min_brightness : float
        Pixels darker than this (brightest linear channel) are object: their chromaticity
        is noise.

    Returns
    -------
    (H, W) bool
    """
    img = _linear_image(image, "image")
    key = np.asarray(key_color, dtype=np.float32)
    if key.shape != (3,) or key.min() < 0 or key.sum() <= 0:
        raise ValueError(f"key_color: expected 3 non-negative numbers, not all 0, got {key_color}")
    key = key / key.sum()
    total = img.sum(axis=2, keepdims=True)
    chroma = img / np.maximum(total, np.float32(1e-12))
    d = chroma - key
    screen = np.einsum("hwc,hwc->hw", d, d) < np.float32(threshold) ** 2
    screen &= img.max(axis=2) >= min_brightness
    return ~screen


# ---------------------------------------------------------------- coverage
def mask_coverage_check(
    mask,
    name: str = "mask",
    *,
    strict: bool = False,
    low: float = MIN_COVERAGE,
    high: float = MAX_COVERAGE,
    hint: str = "",
) -> float:
    """Warn (or raise) when a silhouette covers implausibly much or little of its image.

    An object filmed by a rig fills part of each view; a mask over more than 60 % of the
    image (a key colour that is not the screen's, a plate of another camera or exposure, a
    threshold on the wrong side) or under 0.05 % (the object missed, a threshold too high)
    is almost always a wrong setting.

    Parameters
    ----------
    mask : (H, W) bool
        The silhouette, True = object.
    name : str
        What the mask is of, for the message (a camera, a file, a frame).
    strict : bool, default False
        Raise ValueError instead of warning.
    low, high : float, default 0.0005 and 0.60
        Coverage fractions (object pixels over all pixels) below or above which the mask is
        suspect.
    hint : str
        Appended to the message (what to check).

    Returns
    -------
    float
        The coverage fraction in [0, 1].

    Warns
    -----
    SilhouetteWarning
        Coverage below ``low`` or above ``high`` (when not ``strict``).
    """
    m = np.asarray(mask)
    if m.ndim != 2 or m.dtype != np.bool_ or m.size == 0:
        raise ValueError(f"mask: expected an (H, W) bool array, got {m.dtype} {m.shape}")
    coverage = float(np.count_nonzero(m)) / m.size
    if low <= coverage <= high:
        return coverage
    side = "more" if coverage > high else "less"
    limit = high if coverage > high else low
    msg = (
        f"{name}: the silhouette covers {100 * coverage:.3g} % of the image, {side} than "
        f"{100 * limit:g} %: most likely a wrong silhouette setting, not the object"
        + (f" ({hint})" if hint else "")
    )
    if strict:
        raise ValueError(msg)
    warnings.warn(msg, SilhouetteWarning, stacklevel=2)
    return coverage


def _coverage_hint(cfg: SilhouetteConfig, image) -> str:
    """What to check when a mask made by ``cfg.method`` from ``image`` covers too much or little."""
    if cfg.method == "chroma":
        img = _linear_image(image, "image")
        med = np.median(img.reshape(-1, 3), axis=0)
        total = float(med.sum())
        if total <= 0:
            return f"key_color {cfg.key_color}: the image is black"
        chroma = ", ".join(f"{c:.3g}" for c in med / total)
        key = np.asarray(cfg.key_color) / sum(cfg.key_color)
        return (
            f"is key_color the screen's colour? chromaticity {', '.join(f'{k:.3g}' for k in key)}, "
            f"the image's median is {chroma}; chroma_threshold {cfg.chroma_threshold}, "
            f"min_brightness {cfg.min_brightness}"
        )
    if cfg.method == "background":
        return "is the plate from this camera, at this exposure? background_threshold, shadow_ratio"
    if cfg.method == "threshold":
        return f"threshold {cfg.threshold} (linear), invert={cfg.invert}: is the backdrop on that side?"
    return ""


# ---------------------------------------------------------------- clean-up
def _disk(radius: int) -> np.ndarray:
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def clean_mask(mask, cfg: SilhouetteConfig) -> np.ndarray:
    """Morphological clean-up and safety margin, in the order the module docstring gives.

    The opening and closing treat the outside of the image as "same as the nearest edge
    pixel", so a silhouette cut by the image border is not eroded there.

    Parameters
    ----------
    mask : (H, W) bool
    cfg : SilhouetteConfig
        ``open_radius``, ``close_radius``, ``fill_holes``, ``keep_largest``, ``min_area``
        and ``margin`` are used.

    Returns
    -------
    (H, W) bool
        A new array.
    """
    import cv2

    m = np.asarray(mask)
    if m.ndim != 2 or m.dtype != np.bool_:
        raise ValueError(f"mask: expected an (H, W) bool array, got {m.dtype} {m.shape}")
    work = m.astype(np.uint8)
    if cfg.open_radius:
        work = cv2.morphologyEx(
            work, cv2.MORPH_OPEN, _disk(cfg.open_radius), borderType=cv2.BORDER_REPLICATE
        )
    if cfg.close_radius:
        work = cv2.morphologyEx(
            work, cv2.MORPH_CLOSE, _disk(cfg.close_radius), borderType=cv2.BORDER_REPLICATE
        )
    if cfg.fill_holes:
        from scipy import ndimage

        work = ndimage.binary_fill_holes(work).astype(np.uint8)
    if cfg.keep_largest or cfg.min_area:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(work, connectivity=8)
        areas = stats[1:, cv2.CC_STAT_AREA]
        order = np.argsort(-areas, kind="stable")
        if cfg.keep_largest:
            order = order[: cfg.keep_largest]
        keep = order[areas[order] >= cfg.min_area] + 1
        lut = np.zeros(n, np.uint8)
        lut[keep] = 1
        work = lut[labels]
    if cfg.margin:
        work = cv2.dilate(work, _disk(cfg.margin))
    return work.astype(bool)


# ------------------------------------------------------------------ entry
def make_silhouette(
    cfg: SilhouetteConfig,
    *,
    image=None,
    mask=None,
    background=None,
    name: str = "image",
    strict: bool = False,
) -> np.ndarray:
    """One silhouette by ``cfg.method``, then :func:`clean_mask`, then a coverage check.

    A silhouette made from the image (every method but ``"mask"``: given masks are taken
    as the truth) goes through :func:`mask_coverage_check` after the clean-up: one that
    covers more than 60 % or less than 0.05 % of the image warns
    (:class:`SilhouetteWarning`, naming ``name`` and what to check), or raises with
    ``strict``.

    Parameters
    ----------
    cfg : SilhouetteConfig
    image : (H, W, 3) float32 linear RGB or uint8 sRGB, optional
        Needed by every method but ``"mask"``; with ``"mask"``, its size is checked
        against the mask's when given.
    mask : (H, W) bool, uint8 or float, optional
        Needed by ``"mask"``.
    background : (H, W, 3), optional
        Needed by ``"background"``.
    name : str, default "image"
        What the image is (a camera, a file), for the coverage warning.
    strict : bool, default False
        Raise ValueError instead of warning about the coverage.

    Returns
    -------
    (H, W) bool
        True = object.
    """
    if not isinstance(cfg, SilhouetteConfig):
        raise TypeError(f"cfg: expected a SilhouetteConfig, got {type(cfg).__name__}")
    if cfg.method == "mask":
        if mask is None:
            raise ValueError("mask: method 'mask' needs a mask, got none")
        raw = as_mask(mask, invert=cfg.invert)
        if image is not None:
            shape = np.shape(image)[:2]
            if shape != raw.shape:
                raise ValueError(
                    f"mask: expected the image's size {shape[1]}x{shape[0]}, "
                    f"got {raw.shape[1]}x{raw.shape[0]}"
                )
    else:
        if image is None:
            raise ValueError(f"image: method {cfg.method!r} needs the colour image, got none")
        if cfg.method == "threshold":
            raw = threshold_mask(image, cfg.threshold, invert=cfg.invert)
        elif cfg.method == "background":
            if background is None:
                raise ValueError("background: method 'background' needs a background plate")
            raw = background_mask(
                image,
                background,
                cfg.background_threshold,
                shadow_ratio=cfg.shadow_ratio,
                chroma_tol=cfg.chroma_tol,
                noise_floor=cfg.noise_floor,
            )
        else:
            raw = chroma_key_mask(
                image, cfg.key_color, cfg.chroma_threshold, min_brightness=cfg.min_brightness
            )
    out = clean_mask(raw, cfg)
    if cfg.method != "mask":
        coverage = np.count_nonzero(out) / out.size
        if not MIN_COVERAGE <= coverage <= MAX_COVERAGE:
            mask_coverage_check(out, name, strict=strict, hint=_coverage_hint(cfg, image))
    return out


def make_silhouettes(
    cfg: SilhouetteConfig,
    *,
    images=None,
    masks=None,
    backgrounds=None,
    names=None,
    strict: bool = False,
) -> np.ndarray:
    """Silhouettes of a whole rig: :func:`make_silhouette` per camera.

    Parameters
    ----------
    cfg : SilhouetteConfig
    images : (N, H, W, 3) array or sequence of N images, optional
    masks : (N, H, W) array or sequence of N masks, optional
    backgrounds : (N, H, W, 3) array or sequence of N plates, optional
    names : sequence of N str, optional
        The cameras' names for coverage warnings (default ``camera 0``, ``camera 1``, ...).
    strict : bool, default False
        Raise instead of warning about a camera's coverage (:func:`mask_coverage_check`).

    Returns
    -------
    (N, H, W) bool
    """
    given = {k: v for k, v in (("images", images), ("masks", masks), ("backgrounds", backgrounds))}
    counts = {k: len(v) for k, v in given.items() if v is not None}
    if not counts:
        raise ValueError("make_silhouettes: give images, masks or both")
    n = next(iter(counts.values()))
    first = next(iter(counts))
    for k, c in counts.items():
        if c != n:
            raise ValueError(f"{k}: expected {n} to match the {n} {first}, got {c}")
    if names is not None and len(names) != n:
        raise ValueError(f"names: expected {n} to match the {n} {first}, got {len(names)}")
    out = [
        make_silhouette(
            cfg,
            image=None if images is None else images[i],
            mask=None if masks is None else masks[i],
            background=None if backgrounds is None else backgrounds[i],
            name=f"camera {i}" if names is None else str(names[i]),
            strict=strict,
        )
        for i in range(n)
    ]
    shapes = {o.shape for o in out}
    if len(shapes) > 1:
        raise ValueError(f"silhouettes: expected one image size for the rig, got {sorted(shapes)}")
    return np.stack(out)
