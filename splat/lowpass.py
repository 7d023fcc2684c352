"""Edge-preserving low-pass filtering of a depth map, and the depth/mask checks of every stage.

The visual hull's depth is noisy at the scale of a pixel; the normals (the paper's §2.2)
need it smoothed first, but a filter must never mix the object with the empty pixels around
it (NaN by convention) nor one surface with another behind it. Every method here is
*masked*: a pixel's output uses only pixels inside the mask, and only inside pixels get an
output (NaN elsewhere).

- ``bilateral``: ``cv2.bilateralFilter``. Outside pixels (and a border of ``radius``) are
  filled with a depth 40 ``sigma_depth`` beyond the farthest valid one, whose range weight
  ``exp(-40^2 / 2)`` underflows to exactly zero, so they take no part.
- ``symmetric``: a bilateral mean over *pairs* of opposite neighbours, a pair counting
  only where both of its pixels are inside (numba). Along the silhouette a window holds
  the inside half only, and a plain mean of it pulls the rim toward the interior: on a
  surface turning away from the camera, by most of a pixel footprint, which tilts the rim's
  normals toward the camera. Point-symmetric pairs keep any plane as it is, cut window or
  not; steps of more than ``sigma_depth`` still take no part.
- ``guided``: a self-guided filter (He et al.) written with masked box sums
  (``cv2.boxFilter``): every window mean runs over the window's valid pixels only. (The
  unmasked ``cv2.ximgproc.guidedFilter`` has no mask and would blend the fill value into
  the silhouette's pixels.) ``eps = sigma_depth^2``: variations well above ``sigma_depth``
  (edges, discontinuities) are kept, those below smoothed.
- ``median``: ``cv2.medianBlur`` (float32: 3x3 or 5x5) for pixels whose window lies inside
  the mask, and a masked median (numba) for the band along the silhouette; larger windows
  by the masked median everywhere.
- ``none``: a copy (NaN outside).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import _kernels

LOWPASS_METHODS = ("bilateral", "symmetric", "guided", "median", "none")


def check_depth_mask(depth, mask, camera=None) -> tuple[np.ndarray, np.ndarray]:
    """Check a depth map and its mask; return them as C-contiguous float32 and bool arrays.

    Parameters
    ----------
    depth : (H, W) float
        Metres along the camera's +z. Inside ``mask``: finite and > 0. Outside: anything
        (NaN by convention; Inf and finite values are ignored).
    mask : (H, W) bool (or integer 0/1)
        True where the depth holds a surface.
    camera : camera-like, optional
        With ``width`` and ``height``; they must match the maps' size.

    Returns
    -------
    depth : (H, W) float32, mask : (H, W) bool

    Raises
    ------
    TypeError
        Non-numeric depth, floating-point mask.
    ValueError
        Shapes that differ or are not 2-D, a camera of another size, non-finite or
        non-positive depth inside the mask.
    """
    return _checked(depth, mask, camera)[:2]


def _checked(depth, mask, camera=None):
    """:func:`check_depth_mask`, also returning ``(n_valid, zmin, zmax)`` of the valid depths."""
    d = np.asarray(depth)
    m = np.asarray(mask)
    if not np.issubdtype(d.dtype, np.floating):
        raise TypeError(f"depth: expected a floating-point array (metres), got dtype {d.dtype}")
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"depth: expected a non-empty (H, W) array, got shape {d.shape}")
    if m.shape != d.shape:
        raise ValueError(f"mask: expected shape {d.shape} to match depth, got {m.shape}")
    if m.dtype != np.bool_:
        if not np.issubdtype(m.dtype, np.integer):
            raise TypeError(f"mask: expected a bool (or integer 0/1) array, got dtype {m.dtype}")
        m = m != 0
    d = np.ascontiguousarray(d, dtype=np.float32)
    m = np.ascontiguousarray(m)
    if camera is not None:
        check_camera_size(camera, d.shape, "depth")
    n_nf, n_np, n_ok, zmin, zmax = _kernels.depth_stats(d, m)
    if n_nf or n_np:
        bad = m & ~(np.isfinite(d) & (d > 0))
        i, j = np.argwhere(bad)[0]
        raise ValueError(
            f"depth: expected finite values > 0 inside the mask, got {n_nf} non-finite and "
            f"{n_np} <= 0 (first at row {i}, column {j}: {d[i, j]})"
        )
    return d, m, (n_ok, zmin, zmax)


def check_camera_size(camera, shape: tuple[int, int], what: str) -> None:
    """Raise ValueError unless ``camera`` is ``shape[1]`` x ``shape[0]`` pixels."""
    try:
        w, h = int(camera.width), int(camera.height)
    except AttributeError:
        raise TypeError(
            f"camera: expected a camera with width and height, got {type(camera).__name__}"
        ) from None
    if (h, w) != tuple(shape):
        raise ValueError(
            f"camera: expected the size of the {what} map, {shape[1]}x{shape[0]}, got {w}x{h}"
        )


@dataclass(frozen=True)
class LowpassConfig:
    """How the depth map is smoothed before the normals.

    Attributes
    ----------
    method : str
        ``"symmetric"`` (default: the bilateral's weights over point-symmetric pairs, true
        to the surface along the silhouette), ``"bilateral"``, ``"guided"``, ``"median"``
        or ``"none"``.
    radius : int
        Window half-size in pixels (window ``2 radius + 1``); default 3. The median runs
        through ``cv2.medianBlur`` at radius 1 and 2 only (its float32 limit), larger
        windows through the slower masked median at every pixel.
    sigma_space : float
        Bilateral and symmetric: spatial Gaussian sigma, pixels; default 2.5.
    sigma_depth : float
        Metres. Bilateral and symmetric range sigma; guided ``eps = sigma_depth^2``. Depth
        steps well above it are kept (silhouettes, one limb in front of another). Default
        0.01: seven times the depth noise the benchmarks give a 512x512 view at 3 m (a
        quarter of its 5.7 mm footprint), while a pair with one pixel across a 3 cm step
        weighs exp(-4.5) = 1 % of a pair on the surface. (At 0.03 it kept 61 %, and along
        every limb before the body the two surfaces were averaged: on the synthetic
        humanoid's noisy depth, 4.0 deg of mean normal error against 3.0.)
    """

    method: str = "symmetric"
    radius: int = 3
    sigma_space: float = 2.5
    sigma_depth: float = 0.01

    def __post_init__(self):
        if self.method not in LOWPASS_METHODS:
            raise ValueError(
                f"LowpassConfig.method: expected one of {LOWPASS_METHODS}, got {self.method!r}"
            )
        if int(self.radius) != self.radius or self.radius < 0:
            raise ValueError(f"LowpassConfig.radius: expected an integer >= 0, got {self.radius}")
        for name in ("sigma_space", "sigma_depth"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"LowpassConfig.{name}: expected a finite value > 0, got {v}")


def lowpass_depth(depth, mask, cfg: LowpassConfig | None = None) -> np.ndarray:
    """Edge-preserving, masked low-pass filter of a depth map.

    Parameters
    ----------
    depth : (H, W) float
        Metres along +z; finite and > 0 inside ``mask`` (anything outside).
    mask : (H, W) bool
    cfg : LowpassConfig, optional

    Returns
    -------
    (H, W) float32
        Smoothed depth inside ``mask`` (computed from inside pixels only), NaN outside.
    """
    cfg = LowpassConfig() if cfg is None else cfg
    if not isinstance(cfg, LowpassConfig):
        raise TypeError(f"cfg: expected a LowpassConfig, got {type(cfg).__name__}")
    d, m, (n_ok, zmin, zmax) = _checked(depth, mask)
    if n_ok == 0 or cfg.method == "none" or cfg.radius == 0:
        return np.where(m, d, np.float32(np.nan)).astype(np.float32)
    r = int(cfg.radius)
    if cfg.method == "bilateral":
        out = _bilateral(d, m, r, cfg, zmax)
    elif cfg.method == "symmetric":
        out = np.empty_like(d)
        _kernels.symmetric_bilateral(d, m, r, float(cfg.sigma_space), float(cfg.sigma_depth), out)
    elif cfg.method == "guided":
        out = _guided(d, m, r, cfg, 0.5 * (zmin + zmax))
    else:
        out = _median(d, m, r, zmax)
    out[~m] = np.nan
    return out


def _bilateral(d, m, r, cfg, zmax):
    fill = np.float32(zmax + 40.0 * cfg.sigma_depth)
    padded = np.full((d.shape[0] + 2 * r, d.shape[1] + 2 * r), fill, np.float32)
    padded[r:-r, r:-r] = np.where(m, d, fill)
    out = cv2.bilateralFilter(padded, 2 * r + 1, float(cfg.sigma_depth), float(cfg.sigma_space))
    return np.ascontiguousarray(out[r:-r, r:-r])


def _guided(d, m, r, cfg, zref):
    k = (2 * r + 1, 2 * r + 1)

    def box(a):
        return cv2.boxFilter(a, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)

    mf = m.astype(np.float32)
    x = np.where(m, d - np.float32(zref), np.float32(0.0))  # offset keeps float32 exact enough
    n = box(mf)
    inv_n = np.float32(1.0) / np.maximum(n, np.float32(1.0))
    mu = box(x) * inv_n
    var = np.maximum(box(x * x) * inv_n - mu * mu, np.float32(0.0))
    a = var / (var + np.float32(cfg.sigma_depth**2))
    b = (np.float32(1.0) - a) * mu
    q = (box(a * mf) * x + box(b * mf)) * inv_n
    return q + np.float32(zref)


def _median(d, m, r, zmax):
    if r > 2:  # beyond cv2's float32 median
        out = np.empty_like(d)
        _kernels.masked_median_at(d, m, m, r, out)
        return out
    filled = np.where(m, d, np.float32(zmax)).astype(np.float32)
    out = cv2.medianBlur(filled, 2 * r + 1)
    k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    inner = cv2.erode(m.view(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    band = m & ~inner
    _kernels.masked_median_at(d, m, np.ascontiguousarray(band), r, out)
    return out
