"""Silhouettes: boolean object masks, given or made from images, and their clean-up.

A silhouette is an ``(H, W)`` bool array, True where the object is. It comes either from a
given mask, or from the colour image by one of three rules:

- ``"threshold"``: the object is brighter (or, with ``invert``, darker) than a fixed level,
  for objects on a black (or white) backdrop;
- ``"background"``: the object is where the image differs from a plate of the empty scene;
- ``"chroma"``: the object is where the colour is not the screen's (green or blue screen).

Then :func:`clean_mask` applies, in this order: an opening (removes specks), a closing
(bridges narrow gaps, such as dark shadows at the outline), hole filling, keeping the
largest connected components, and an optional safety margin (a dilation, so that a small
calibration error does not carve the object away in the visual hull).

Images are ``(H, W, 3)``: float32 linear RGB (the project's convention in memory), or uint8,
read as 8-bit sRGB and decoded to linear first. Every level below is therefore in linear
units: a threshold of 0.0307 in linear is 0.19 in sRGB, or 48.5 of 255.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

METHODS = ("mask", "threshold", "background", "chroma")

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
        above which a pixel is object. Cast shadows that darken the backdrop by more than
        this count as object.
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
        for name in ("threshold", "background_threshold", "chroma_threshold", "min_brightness"):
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

    def to_dict(self) -> dict:
        """A JSON-ready dict of every field (for a data set's manifest)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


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


def background_mask(image, background, threshold: float) -> np.ndarray:
    """Object where the image differs from the background plate.

    Parameters
    ----------
    image, background : (H, W, 3) float32 linear RGB or uint8 sRGB
        The frame and a picture of the empty scene from the same camera.
    threshold : float
        Euclidean distance in linear RGB above which a pixel is object.

    Returns
    -------
    (H, W) bool
    """
    img = _linear_image(image, "image")
    plate = _linear_image(background, "background")
    if plate.shape != img.shape:
        raise ValueError(
            f"background: expected the image's size {img.shape[1]}x{img.shape[0]}, "
            f"got {plate.shape[1]}x{plate.shape[0]}"
        )
    diff = img - plate
    return np.einsum("hwc,hwc->hw", diff, diff) > np.float32(threshold) ** 2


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
def make_silhouette(cfg: SilhouetteConfig, *, image=None, mask=None, background=None) -> np.ndarray:
    """One silhouette by ``cfg.method``, then :func:`clean_mask`.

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
            raw = background_mask(image, background, cfg.background_threshold)
        else:
            raw = chroma_key_mask(
                image, cfg.key_color, cfg.chroma_threshold, min_brightness=cfg.min_brightness
            )
    return clean_mask(raw, cfg)


def make_silhouettes(
    cfg: SilhouetteConfig, *, images=None, masks=None, backgrounds=None
) -> np.ndarray:
    """Silhouettes of a whole rig: :func:`make_silhouette` per camera.

    Parameters
    ----------
    cfg : SilhouetteConfig
    images : (N, H, W, 3) array or sequence of N images, optional
    masks : (N, H, W) array or sequence of N masks, optional
    backgrounds : (N, H, W, 3) array or sequence of N plates, optional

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
    out = [
        make_silhouette(
            cfg,
            image=None if images is None else images[i],
            mask=None if masks is None else masks[i],
            background=None if backgrounds is None else backgrounds[i],
        )
        for i in range(n)
    ]
    shapes = {o.shape for o in out}
    if len(shapes) > 1:
        raise ValueError(f"silhouettes: expected one image size for the rig, got {sorted(shapes)}")
    return np.stack(out)
