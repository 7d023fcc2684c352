"""Mirror-ball geometry (the paper's section 2.1), with the probe camera's true perspective.

A probe camera (any object with OpenCV ``K``, ``R``, ``t``, ``width``, ``height``, such as
``hull.Camera``) films a mirror ball of radius ``r`` centred at ``c`` (world, metres). For a
pixel whose ray ``V`` from the camera centre hits the ball at ``E``, the ball normal is
``N = (E - c) / r`` and the pixel sees the environment in the reflected direction
``R = V - 2 (V . N) N`` (all unit vectors).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np


def mirror_ball_directions(camera, center, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The world direction every probe pixel sees by reflection on the ball.

    Parameters
    ----------
    camera : camera-like
        ``K`` (3, 3), ``R`` (3, 3), ``t`` (3,), ``width``, ``height`` (OpenCV convention).
    center : (3,) float
        Ball centre, world coordinates, metres.
    radius : float
        Ball radius, metres.

    Returns
    -------
    directions : (H, W, 3) float32
        Unit reflected directions (toward the environment); zero where the pixel misses.
    hit : (H, W) bool
        True where the pixel's ray hits the ball.
    """
    center = np.asarray(center, dtype=np.float64)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ValueError(f"center: expected 3 finite numbers, got {center!r}")
    if not radius > 0:
        raise ValueError(f"radius: expected a positive number, got {radius}")
    h, w = int(camera.height), int(camera.width)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    refl, hit = reflected_directions_at(camera, center, radius, xs, ys)
    return refl.astype(np.float32), hit


def reflected_directions_at(camera, center, radius: float, xs, ys):
    """:func:`mirror_ball_directions` at arbitrary pixel coordinates (float64 out).

    Parameters
    ----------
    xs, ys : (...) float
        Pixel coordinates (pixel centres at integers).

    Returns
    -------
    directions : (..., 3) float64
        Unit reflected directions; zero where the ray misses.
    hit : (...) bool
    """
    center = np.asarray(center, dtype=np.float64)
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (camera.K, camera.R, camera.t))
    eye = -R.T @ t
    pix = np.stack([xs, ys, np.ones_like(xs)], axis=-1)
    v = pix @ np.linalg.inv(K).T @ R  # camera rays rotated to world
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    oc = eye - center
    b = v @ oc
    disc = b * b - (oc @ oc - radius * radius)
    hit = disc >= 0
    s = -b - np.sqrt(np.where(hit, disc, 0.0))
    hit &= s > 0
    e = eye + s[..., None] * v
    n = (e - center) / radius
    refl = v - 2 * np.sum(v * n, axis=-1, keepdims=True) * n
    refl /= np.linalg.norm(refl, axis=-1, keepdims=True)
    refl[~hit] = 0
    return refl, hit


def render_mirror_ball(
    env,
    camera,
    center,
    radius: float,
    *,
    background: np.ndarray | None = None,
    occluder_deg: float = 0.0,
    occluder_color=(0.02, 0.02, 0.02),
) -> tuple[np.ndarray, np.ndarray]:
    """The image a probe camera takes of a mirror ball reflecting ``env`` (exact, per pixel).

    Parameters
    ----------
    env : EnvironmentMap
        What the ball reflects (lat-long, world directions).
    camera : camera-like
        The probe camera (see :func:`mirror_ball_directions`).
    center : (3,) float
        Ball centre, world, metres.
    radius : float
        Ball radius, metres.
    background : (H, W, 3) float32, optional
        Linear RGB seen around the ball (default black).
    occluder_deg : float
        Angular radius, seen from the ball centre, of the probe camera's own body: reflected
        directions within this angle of the direction toward the camera show
        ``occluder_color`` instead of the environment, as in a real photograph.
    occluder_color : (3,) float
        Linear RGB of the camera body.

    Returns
    -------
    image : (H, W, 3) float32
        Linear RGB (HDR).
    hit : (H, W) bool
        Pixels on the ball.
    """
    dirs, hit = mirror_ball_directions(camera, center, radius)
    h, w = hit.shape
    if background is None:
        image = np.zeros((h, w, 3), np.float32)
    else:
        image = np.array(background, dtype=np.float32, copy=True)
        if image.shape != (h, w, 3):
            raise ValueError(f"background: expected shape {(h, w, 3)}, got {image.shape}")
    image[hit] = env.lookup(dirs[hit])
    if occluder_deg > 0:
        eye = -np.asarray(camera.R, np.float64).T @ np.asarray(camera.t, np.float64)
        to_cam = eye - np.asarray(center, np.float64)
        to_cam /= np.linalg.norm(to_cam)
        blocked = hit & (dirs @ to_cam > np.cos(np.radians(occluder_deg)))
        image[blocked] = np.asarray(occluder_color, np.float32)
    return image, hit


# =============================================================================================
# Frames: 8-bit (sRGB) and HDR.

_SRGB_LUT = None


def srgb8_to_linear_lut() -> np.ndarray:
    """(256,) float32: linear value of every 8-bit sRGB code (IEC 61966-2-1)."""
    global _SRGB_LUT
    if _SRGB_LUT is None:
        c = np.arange(256) / 255.0
        lut = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)
        lut.setflags(write=False)
        _SRGB_LUT = lut
    return _SRGB_LUT


def frame_to_linear(frame, *, clip_level: int = 250, name: str = "frame"):
    """A probe frame as linear float32 RGB, with the clipped pixels flagged.

    Parameters
    ----------
    frame : (H, W, 3) uint8 (sRGB) or float (linear HDR)
        RGB, not BGR.
    clip_level : int
        8-bit code at or above which a channel counts as clipped (the sensor's highlights).
    name : str
        What to call the frame in error messages.

    Returns
    -------
    linear : (H, W, 3) float32
    clipped : (H, W) bool
        Any channel at or above ``clip_level`` (8-bit); all False for HDR frames.
    """
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"{name}: expected an RGB image (H, W, 3), got shape {arr.shape}")
    if arr.dtype == np.uint8:
        clipped = (arr >= clip_level).any(axis=2)
        return srgb8_to_linear_lut()[arr], clipped
    if not np.issubdtype(arr.dtype, np.floating):
        raise TypeError(f"{name}: expected uint8 (sRGB) or float (linear HDR), got {arr.dtype}")
    from .envmap import check_radiance

    return check_radiance(arr, name), np.zeros(arr.shape[:2], bool)


def _detection_gray(frame, box=None, ring=None) -> np.ndarray:
    """Float32 gray image in [0, 1] for edge finding, of the whole frame or of the window
    ``box = (x0, y0, x1, y1)``: 8-bit as is, HDR tone-mapped by ``x / (1 + x)`` of the
    luminance over its median (taken over every 4th row and column of a window above 64k
    pixels: the scale needs no more). An HDR frame's ``ring = (cx, cy, r_lo, r_hi)``
    (window coordinates) converts only the ring's pixels (0 elsewhere)."""
    import cv2

    arr = np.asarray(frame)
    x0, y0, x1, y1 = (0, 0, arr.shape[1], arr.shape[0]) if box is None else box
    if arr.dtype == np.uint8:
        g = cv2.cvtColor(np.ascontiguousarray(arr[y0:y1, x0:x1]), cv2.COLOR_RGB2GRAY)
        return g.astype(np.float32) * np.float32(1 / 255)
    from . import _kernels

    out = np.empty((y1 - y0, x1 - x0), np.float32)
    stride = 4 if out.size > 65536 else 1
    full = np.ascontiguousarray(arr, np.float32)
    cx, cy, r_lo, r_hi = (0.0, 0.0, -1.0, np.inf) if ring is None else ring
    return _kernels.detection_gray_hdr(full, y0, x0, stride, cx, cy, r_lo, r_hi, out)


def _blur_radius(sigma: float) -> int:
    """Half the size of OpenCV's Gaussian kernel for a float image and ``sigma``
    (``GaussianBlur`` with ``ksize=(0, 0)``)."""
    return (int(round(sigma * 8 + 1)) | 1) // 2 if sigma > 0 else 0


# =============================================================================================
# Finding and tracking the ball.
#
# The edges are found on the logarithm of the linear luminance: a step of the same ratio is
# the same edge whether the ball is dark on a dark wall or bright on a bright one, so a dark
# chrome ball in an almost black 8-bit photograph stands out from its background as well as
# a bright one. The whole-frame search averages the luminance down in linear light before
# the logarithm (the noise of near-black pixels averages out); the sub-pixel fits blur the
# logarithm (a blurred step's logarithm has its steepest point moved toward the dark side,
# by a pixel for a 1.5-pixel blur of a tenfold step). ``find_ball`` votes for centres
# along the edges' gradients on a copy of about ``search_size`` pixels (a Hough transform
# of its own: every edge point votes both ways, the ball may be darker or brighter than its
# background), takes the radii the edges around each centre agree on, scores every circle
# by the support of its outline all around (edge probes and a RANSAC consensus, as the
# tracker does), refines the best few at full resolution, and keeps the one with the most
# supported outline (confidence x radius: an outline's length of edge). A small bright
# highlight or lamp has an outline of its own, but a short one; a circle whose inside is
# mostly the frame's brightest level is a light, not a ball, and is refused.


class BallNotFoundError(ValueError):
    """No mirror ball could be found in a frame (the message names the frame), or the circle
    found is implausible (too little of its outline supported; its radius jumped)."""


@dataclass(frozen=True)
class BallCircle:
    """The ball's outline in an image.

    Attributes
    ----------
    cx, cy : float
        Centre, pixels (pixel centres at integers).
    radius : float
        Radius, pixels.
    confidence : float
        In [0, 1]: the fraction of the edge probes around the circle (those inside the
        image) that found a clear edge within ``inlier_px`` of it (1 for a circle the user
        gave).
    residual_px : float
        RMS distance of the inlier edge points to the circle, pixels.
    """

    cx: float
    cy: float
    radius: float
    confidence: float = 1.0
    residual_px: float = 0.0

    def __post_init__(self):
        for name in ("cx", "cy", "radius"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"BallCircle.{name}: expected a finite number")
        if not self.radius > 0:
            raise ValueError(f"BallCircle.radius: expected > 0, got {self.radius}")

    def to_dict(self, given: bool = False) -> dict:
        """``cx``, ``cy``, ``radius``, ``confidence`` and ``given`` (for JSON records)."""
        return {
            "cx": float(self.cx),
            "cy": float(self.cy),
            "radius": float(self.radius),
            "confidence": float(self.confidence),
            "given": bool(given),
        }


def check_circle(circle, shape=None, *, name: str = "circle", frame: str = "frame") -> BallCircle:
    """A circle given by the user, checked: a :class:`BallCircle` or ``(cx, cy, radius)``
    in pixels with a positive radius and, with the frame's ``shape`` ((H, W, ...)), its
    centre inside the frame (a ball cut by the border is fine; one whose centre is outside
    shows less than half of itself, and its centre, the camera's own reflection, not at all).

    Raises ValueError naming ``name`` (the option, e.g. ``--probe-circle``) and ``frame``.
    """
    if isinstance(circle, BallCircle):
        c = circle
    else:
        try:
            cx, cy, r = (float(v) for v in circle)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a circle X,Y,R (pixels), got {circle!r}") from None
        if not all(np.isfinite(v) for v in (cx, cy, r)):
            raise ValueError(f"{name}: expected finite numbers X,Y,R, got {circle!r}")
        if not r > 0:
            raise ValueError(f"{name}: expected a radius > 0 pixels, got {r:g}")
        c = BallCircle(cx, cy, r)
    if shape is not None:
        h, w = int(shape[0]), int(shape[1])
        if not (-0.5 <= c.cx <= w - 0.5 and -0.5 <= c.cy <= h - 0.5):
            raise ValueError(
                f"{name}: {frame}: the circle's centre ({c.cx:g}, {c.cy:g}) is outside the "
                f"{w}x{h} frame"
            )
    return c


@dataclass(frozen=True)
class BallDetectConfig:
    """How :func:`find_ball` and :class:`BallTracker` look for the ball.

    Attributes
    ----------
    min_radius_px, max_radius_px : float
        Radius range searched; ``max_radius_px = 0`` means half the image's short side.
    blur_sigma : float
        Gaussian blur (pixels) of :func:`detection_gray` before the edge probes.
    log_stops : float
        The edges are found on ``log2`` of the luminance over this many stops below the
        frame's white (its 99.5th percentile); darker is black. 12 stops span an 8-bit
        sRGB image.
    search_size : int
        The whole-frame search works on a copy whose longer side is about this many pixels.
    finalists : int
        Circles of the search refined at full resolution.
    n_rays : int
        Edge probes around the circle for the sub-pixel fit.
    search_px : float
        How far in and out of the rough circle each probe looks for the edge (pixels; also
        the largest motion between two frames the tracker follows without a new search).
    inlier_px : float
        Distance to the fitted circle within which an edge point counts as an inlier.
    min_edge : float
        The least rise of :func:`detection_gray` per half pixel along a probe that counts as
        an edge (beside a tenth of the typical strongest): 1 / 255, a tenth of a stop per
        pixel at 12 stops (a ball 1.3 times brighter or darker than its background, after
        the blur).
    min_confidence : float
        Below this (the fraction of the outline with an edge on it) the ball counts as not
        found. A ball seen against a background as dark as its rim shows part of its outline
        only (about half in a dark room).
    max_radius_change : float
        The tracker refuses a frame whose ball radius differs from the steady radius by more
        than this fraction of it (and 2 pixels): a camera that does not zoom sees the ball
        change size only as fast as it moves in depth.
    steady_radius : bool
        The tracker keeps the radius at the median of the recent fits (the ball does not
        change size while the probe camera stands still) and fits only the centre.
    radius_window : int
        Number of recent radii the steady radius is the median of.
    recheck : float
        A tracked frame whose local fit's confidence falls below this fraction of the
        recent frames' median is searched whole as well (:func:`find_ball`), that circle
        fitted again at the steady radius, and the more confident of the two kept: a local
        fit can slide along a rim that is dark on a dark background (0 turns it off).
    """

    min_radius_px: float = 10.0
    max_radius_px: float = 0.0
    blur_sigma: float = 1.5
    log_stops: float = 12.0
    search_size: int = 384
    finalists: int = 4
    n_rays: int = 96
    search_px: float = 12.0
    inlier_px: float = 1.5
    min_edge: float = 1.0 / 255
    min_confidence: float = 0.3
    max_radius_change: float = 0.1
    steady_radius: bool = True
    radius_window: int = 15
    recheck: float = 0.75

    def __post_init__(self):
        if not (self.min_radius_px > 0 and self.max_radius_px >= 0):
            raise ValueError("BallDetectConfig: radii must be positive (max 0 = automatic)")
        if self.max_radius_px and self.max_radius_px < self.min_radius_px:
            raise ValueError(
                f"BallDetectConfig: max_radius_px {self.max_radius_px} < min_radius_px {self.min_radius_px}"
            )
        if self.n_rays < 8:
            raise ValueError(f"BallDetectConfig.n_rays: expected >= 8, got {self.n_rays}")
        if not 0 <= self.recheck <= 1:
            raise ValueError(
                f"BallDetectConfig.recheck: expected a value in [0, 1], got {self.recheck}"
            )
        if not 0 <= self.min_confidence <= 1:
            raise ValueError("BallDetectConfig.min_confidence: expected a value in [0, 1]")
        if not self.log_stops > 0:
            raise ValueError(f"BallDetectConfig.log_stops: expected > 0, got {self.log_stops}")
        if self.search_size < 64 or self.finalists < 1:
            raise ValueError("BallDetectConfig: search_size >= 64 and finalists >= 1 expected")
        if not self.max_radius_change > 0:
            raise ValueError(
                f"BallDetectConfig.max_radius_change: expected > 0, got {self.max_radius_change}"
            )


def _blur(gray: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    if sigma <= 0:
        return gray
    return cv2.GaussianBlur(gray, (0, 0), sigma)


def frame_luminance(frame, box=None, ring=None) -> np.ndarray:
    """(h, w) float32 linear Rec. 709 luminance of a frame or of its window ``box = (x0, y0,
    x1, y1)``: 8-bit frames decoded from sRGB, NaN / Inf / negative values as 0; with
    ``ring = (cx, cy, r_lo, r_hi)`` (window coordinates) only the ring's pixels (0 elsewhere;
    kernels :func:`lighting._kernels.detect.ring_luminance_u8` / ``_f32``)."""
    from . import _kernels

    arr = np.asarray(frame)
    x0, y0, x1, y1 = (0, 0, arr.shape[1], arr.shape[0]) if box is None else box
    out = np.empty((y1 - y0, x1 - x0), np.float32)
    cx, cy, r_lo, r_hi = (0.0, 0.0, -1.0, np.inf) if ring is None else ring
    if arr.dtype == np.uint8:
        full = np.ascontiguousarray(arr)
        lut = srgb8_to_linear_lut()
        return _kernels.ring_luminance_u8(full, lut, y0, x0, cx, cy, r_lo, r_hi, out)
    full = np.ascontiguousarray(arr, np.float32)
    return _kernels.ring_luminance_f32(full, y0, x0, cx, cy, r_lo, r_hi, out)


def log_gray(lum: np.ndarray, stops: float = 12.0) -> np.ndarray:
    """(h, w) float32 in [0, 1]: ``1 + log2((Y + e) / white) / stops``, clipped, of a
    (blurred) linear luminance ``Y``; ``white`` is the 99.5th percentile of the positive
    values (of every 4th row and column above 64k pixels), ``e = white 2^-stops``. A ratio
    of two is ``1 / stops`` of gray everywhere."""
    sub = lum[::4, ::4] if lum.size > 65536 else lum
    pos = sub[sub > 0]
    white = float(np.percentile(pos, 99.5)) if pos.size else 1.0
    white = white if white > 0 else 1.0
    eps = np.float32(white * 2.0**-stops)
    g = np.log2(lum + eps)
    g -= np.float32(np.log2(white) - stops)
    g *= np.float32(1.0 / stops)
    return np.clip(g, 0.0, 1.0, out=g)


def detection_gray(frame, cfg: BallDetectConfig = None, box=None, ring=None) -> np.ndarray:
    """The gray image the ball's edges are fitted on: :func:`log_gray` of the frame's (or
    window's, see :func:`frame_luminance`) luminance, blurred by ``cfg.blur_sigma``.
    (h, w) float32 in [0, 1]."""
    cfg = cfg or BallDetectConfig()
    return _blur(log_gray(frame_luminance(frame, box, ring), cfg.log_stops), cfg.blur_sigma)


def _fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Algebraic (Kasa) least-squares circle through points."""
    a = np.stack([x, y, np.ones_like(x)], axis=1)
    b = x * x + y * y
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r = np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
    return float(cx), float(cy), float(r)


def probes_inside(shape, circle: BallCircle, n_rays: int) -> np.ndarray:
    """(n_rays,) bool: the edge probes whose point on ``circle`` lies in an image of
    ``shape`` (H, W) (a probe outside sees only the border's reflection)."""
    h, w = shape[:2]
    a = np.arange(n_rays) * (2 * np.pi / n_rays)
    x = circle.cx + circle.radius * np.cos(a)
    y = circle.cy + circle.radius * np.sin(a)
    return (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)


def refine_circle(
    gray: np.ndarray,
    circle: BallCircle,
    cfg: BallDetectConfig = BallDetectConfig(),
    *,
    fixed_radius: float | None = None,
    search_px: float | None = None,
    seed: int = 0,
    n_hypotheses: int = 128,
) -> BallCircle:
    """Sub-pixel circle from the ball's edge near a rough circle.

    Probes the blurred gray image along ``cfg.n_rays`` rays and keeps three edge candidates
    per probe (the ball's reflection has edges of its own); a RANSAC consensus over circles
    through three candidates picks the outline (scored by MSAC: tight fits count more),
    then a least-squares fit to its inliers (only the centre for ``fixed_radius``) refines
    it (kernels :func:`lighting._kernels.circle_fit.edge_candidates` and
    :func:`lighting._kernels.circle_fit.circle_consensus_msac`). Probes whose point on the rough circle is outside the image take no part (a ball cut by
    the image border); with fewer than a quarter of them inside, nothing is found.

    Parameters
    ----------
    gray : (H, W) float32
        Blurred gray image (:func:`detection_gray`).
    circle : BallCircle
        Rough circle (within ``search_px`` of the true outline).
    fixed_radius : float, optional
        Keep this radius and fit only the centre.
    search_px : float, optional
        Overrides ``cfg.search_px``.
    seed : int
        RANSAC sampling seed (results are deterministic).
    n_hypotheses : int
        RANSAC circles tried (the rough circle itself is always one of them).

    Returns
    -------
    BallCircle
        With ``confidence`` = fraction of the probes inside the image with an inlier edge
        (0 where nothing was found).
    """
    from . import _kernels

    search = float(cfg.search_px if search_px is None else search_px)
    n_rays = cfg.n_rays
    x = np.empty((n_rays, 3))
    y = np.empty((n_rays, 3))
    strength = np.empty((n_rays, 3))
    g = np.ascontiguousarray(gray, dtype=np.float32)
    cx0, cy0, r0 = float(circle.cx), float(circle.cy), float(circle.radius)
    fail = BallCircle(circle.cx, circle.cy, circle.radius, confidence=0.0, residual_px=np.inf)
    inside = probes_inside(g.shape, circle, n_rays)
    n_inside = int(inside.sum())
    if n_inside < max(5, n_rays // 4):
        return fail
    _kernels.edge_candidates(g, cx0, cy0, r0, search, n_rays, x, y, strength)
    good = (strength > edge_floor(strength[inside], cfg.min_edge)) & inside[:, None]
    if good.any(axis=1).sum() < 5:
        return fail
    hx, hy = ransac_triplets(x, y, good, n_hypotheses, seed)
    cx, cy, r, confidence, rms, ok = _kernels.circle_consensus_msac(
        x, y, good, hx, hy, cx0, cy0, r0, float(fixed_radius or 0.0), search, float(cfg.inlier_px)
    )
    if not ok:
        return fail
    confidence = min(1.0, confidence * n_rays / n_inside)
    return BallCircle(float(cx), float(cy), float(r), confidence=confidence, residual_px=rms)


def edge_floor(strength: np.ndarray, absolute: float = 2.0 / 255) -> float:
    """The level above which an edge candidate is clear: ``absolute`` gray levels per half
    pixel (2 of 255 by default), and a tenth of the typical strongest edge per probe
    (``strength[:, 0]``)."""
    return max(0.1 * _median(strength[:, 0].tolist()), absolute)


def _median(values: list) -> float:
    """The median of a short list (``np.median`` costs ~50 us a call on a few values)."""
    v = sorted(values)
    n = len(v)
    return float(v[n // 2]) if n % 2 else 0.5 * (float(v[n // 2 - 1]) + float(v[n // 2]))


@functools.lru_cache(maxsize=16)
def _uniform_draws(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Two (n, 3) arrays of uniform [0, 1) numbers from ``default_rng(seed)``, made once."""
    rng = np.random.default_rng(seed)
    a, b = rng.random((n, 3)), rng.random((n, 3))
    a.setflags(write=False)
    b.setflags(write=False)
    return a, b


def ransac_triplets(x, y, good, n_hypotheses: int, seed: int):
    """Three good candidates of three different probes per hypothesis, drawn from uniform
    numbers of ``default_rng(seed)`` (the same for every call): ``(hx, hy)``, each (n, 3)
    float64, n <= ``n_hypotheses``."""
    u_ray, u_pick = _uniform_draws(int(seed), int(n_hypotheses))
    ray_ok = np.flatnonzero(good.any(axis=1))
    rays = ray_ok[(u_ray * len(ray_ok)).astype(np.int64)]
    keep = (rays[:, 0] != rays[:, 1]) & (rays[:, 1] != rays[:, 2]) & (rays[:, 0] != rays[:, 2])
    rays = rays[keep]
    cand_n = good.sum(axis=1)
    # the good candidates of a probe come first (they are sorted by strength)
    picks = (u_pick[keep] * cand_n[rays]).astype(np.int64)
    return np.ascontiguousarray(x[rays, picks]), np.ascontiguousarray(y[rays, picks])


def ball_candidates(
    gray: np.ndarray,
    rmin: float,
    rmax: float,
    *,
    min_gradient: float = 0.1 / 12,
    n_centres: int = 8,
    n_radii: int = 3,
) -> np.ndarray:
    """Rough circles in a (small, blurred) gray image, by votes for their centres.

    Edge points: OpenCV's Canny on the image (its upper threshold the 90th percentile of
    the gradient and ``min_gradient`` per pixel at least, the lower half of that). Each votes
    for centres along its gradient, both ways, at every distance ``rmin .. rmax``
    (:func:`lighting._kernels.detect.hough_centre_votes`); the ``n_centres`` strongest peaks of the
    smoothed votes (at least ``max(rmin, 4)`` apart) are the centres. For each, the radii at
    which the edges whose gradient points at the centre (within 18 degrees) cover most of
    the circumference give up to ``n_radii`` circles.

    Parameters
    ----------
    gray : (H, W) float32 in [0, 1]
    rmin, rmax : float, pixels
    min_gradient : float
        Gray levels per pixel (default: a tenth of a stop of :func:`log_gray`'s 12).

    Returns
    -------
    (n, 3) float64 : ``cx, cy, r`` of each circle, strongest centre first.
    """
    import cv2

    from . import _kernels

    g = np.ascontiguousarray(gray, np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) * np.float32(1 / 8)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) * np.float32(1 / 8)
    mag = np.hypot(gx, gy)
    # Canny's gradient of the 8-bit image is 255 * 8 times this one's (Sobel unscaled)
    hi = max(float(np.percentile(mag, 90)), min_gradient) * 255 * 8
    g8 = np.clip(g * 255 + 0.5, 0, 255).astype(np.uint8)
    edges = cv2.Canny(g8, hi / 2, hi, L2gradient=True) > 0
    ey, ex = np.nonzero(edges & (mag > 0))
    if len(ex) < 8 or rmax < rmin:
        return np.zeros((0, 3))
    m = mag[ey, ex]
    ux = (gx[ey, ex] / m).astype(np.float64)
    uy = (gy[ey, ex] / m).astype(np.float64)
    exf, eyf = ex.astype(np.float64), ey.astype(np.float64)
    acc = np.zeros(g.shape, np.float64)
    _kernels.hough_centre_votes(exf, eyf, ux, uy, float(rmin), float(rmax), acc)
    acc = cv2.GaussianBlur(acc.astype(np.float32), (0, 0), 1.5)
    sep = int(np.ceil(max(rmin, 4.0)))
    top = float(acc.max())
    out = []
    n_bins = int(np.ceil(rmax)) + 2
    radii = np.arange(n_bins, dtype=np.float64)
    for _ in range(n_centres):
        i, j = np.unravel_index(int(np.argmax(acc)), acc.shape)
        if acc[i, j] <= 0.1 * top:
            break
        dx, dy = exf - j, eyf - i
        d = np.hypot(dx, dy)
        radial = np.abs(dx * ux + dy * uy) > 0.95 * np.maximum(d, 1e-9)
        sel = radial & (d >= rmin) & (d <= rmax)
        hist = np.bincount(np.round(d[sel]).astype(np.int64), minlength=n_bins)[:n_bins]
        hist = np.convolve(hist.astype(np.float64), [0.25, 0.5, 0.25], "same")
        cover = hist / np.maximum(2 * np.pi * radii, 1.0)
        cover[: int(np.ceil(rmin))] = 0
        for _ in range(n_radii):
            r = int(np.argmax(cover))
            if cover[r] <= 0.05:
                break
            out.append((float(j), float(i), float(r)))
            cover[max(0, r - 3) : r + 4] = 0
        cv2.circle(acc, (int(j), int(i)), sep, 0.0, -1)
    return np.asarray(out, np.float64).reshape(-1, 3)


def _light_fraction(lum: np.ndarray, circle: BallCircle, level: float) -> float:
    """Fraction of the pixels inside ``0.9 circle.radius`` at or above ``level``."""
    h, w = lum.shape
    r = 0.9 * circle.radius
    x0, x1 = max(int(circle.cx - r), 0), min(int(np.ceil(circle.cx + r)) + 1, w)
    y0, y1 = max(int(circle.cy - r), 0), min(int(np.ceil(circle.cy + r)) + 1, h)
    if x1 <= x0 or y1 <= y0:
        return 0.0
    ys, xs = np.mgrid[y0:y1, x0:x1]
    inside = np.hypot(xs - circle.cx, ys - circle.cy) <= r
    if not inside.any():
        return 0.0
    return float((lum[y0:y1, x0:x1][inside] >= level).mean())


def _support(c: BallCircle) -> float:
    """The length of a circle's outline with an edge on it, in radii x 2 pi."""
    return c.confidence * c.radius


def find_ball(
    frame, cfg: BallDetectConfig = BallDetectConfig(), *, name: str = "frame"
) -> BallCircle:
    """Find the mirror ball in a frame (see the section's comment above for how).

    Parameters
    ----------
    frame : (H, W, 3) uint8 sRGB or float linear RGB (an 8-bit frame decoded to linear works
        the same)
    cfg : BallDetectConfig
    name : str
        Names the frame in the error (e.g. ``"probe/000012.exr"``).

    Returns
    -------
    BallCircle
        The circle with the most supported outline (``confidence`` x ``radius``).

    Raises
    ------
    BallNotFoundError
        No circle in the radius range; none with ``cfg.min_confidence``; or only lights
        (circles filled with the frame's brightest level).
    """
    import cv2

    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"{name}: expected an RGB image (H, W, 3), got shape {arr.shape}")
    h, w = arr.shape[:2]
    rmax = cfg.max_radius_px or 0.5 * min(h, w)
    lum = frame_luminance(arr)
    s = max(1.0, max(h, w) / cfg.search_size)
    small = lum
    if s > 1:
        small = cv2.resize(lum, (round(w / s), round(h / s)), interpolation=cv2.INTER_AREA)
    coarse = log_gray(_blur(small, 1.0), cfg.log_stops)
    sx, sy = w / coarse.shape[1], h / coarse.shape[0]
    cands = ball_candidates(
        coarse, max(cfg.min_radius_px / s, 2.0), rmax / s, min_gradient=0.1 / cfg.log_stops
    )
    scored = []
    for cx, cy, r in cands:
        c = refine_circle(coarse, BallCircle(cx, cy, r), cfg, search_px=max(3.0, 0.12 * r))
        if c.confidence > 0:
            scored.append((c.confidence * c.radius, c))
    scored.sort(key=lambda t: -t[0])
    finalists: list[BallCircle] = []
    for _, c in scored:
        full = BallCircle(
            (c.cx + 0.5) * sx - 0.5, (c.cy + 0.5) * sy - 0.5, c.radius * 0.5 * (sx + sy)
        )
        if all(
            np.hypot(full.cx - f.cx, full.cy - f.cy) + abs(full.radius - f.radius) > 3 * s
            for f in finalists
        ):
            finalists.append(full)
        if len(finalists) >= cfg.finalists:
            break
    if not finalists:
        raise BallNotFoundError(
            f"{name}: no mirror ball found (no circle of radius {cfg.min_radius_px:g}-{rmax:g} px "
            "with an outline)"
        )
    gray = _blur(log_gray(lum, cfg.log_stops), cfg.blur_sigma)  # detection_gray's
    light = 0.95 * float(lum.max())
    plausible, refused = [], []
    for f in finalists:
        c = refine_circle(gray, f, cfg, search_px=max(cfg.search_px, 3 * s))
        if c.confidence <= 0:
            continue
        why = None
        if c.confidence < cfg.min_confidence:
            why = f"confidence {c.confidence:.2f} < {cfg.min_confidence:g}"
        elif not cfg.min_radius_px * 0.9 <= c.radius <= rmax * 1.1:
            why = f"radius outside {cfg.min_radius_px:g}-{rmax:g} px"
        elif light > 0 and _light_fraction(lum, c, light) > 0.5:
            why = (
                "more than half of it at the frame's brightest level: a highlight or a lamp "
                "(or a ball exposed until it clips)"
            )
        if why is not None:
            refused.append((c, why))
        else:
            plausible.append(c)
    best = max(plausible, key=_support) if plausible else None
    if best is None:
        if refused:
            c, why = max(refused, key=lambda t: t[0].confidence * t[0].radius)
            detail = f"best circle at ({c.cx:.1f}, {c.cy:.1f}) r={c.radius:.1f} px: {why}"
        else:
            detail = "no circle's outline has clear edges"
        raise BallNotFoundError(f"{name}: no mirror ball found ({detail})")
    return best


class BallTracker:
    """Follows the ball over video: a local edge fit near the last position, a whole-frame
    search (:func:`find_ball`) only when that fails, a steady radius, and a radius that
    jumps refused.

    Parameters
    ----------
    cfg : BallDetectConfig
    initial : BallCircle, optional
        A rough circle to start from (refined on the first frame); otherwise the first frame
        is searched. (A circle to be used as it is, with no search at all, is
        :class:`lighting.temporal.BallVideoLights`' ``initial``.)
    """

    def __init__(
        self, cfg: BallDetectConfig = BallDetectConfig(), initial: BallCircle | None = None
    ):
        self.cfg = cfg
        self.last = initial
        self._radii: list[float] = [] if initial is None else [initial.radius]
        self._confidences: list[float] = []  # of the recent frames' circles

    @property
    def steady_radius(self) -> float | None:
        return _median(self._radii) if self._radii else None

    def update(self, frame, *, name: str = "frame") -> BallCircle:
        """The ball in the next frame (raises :class:`BallNotFoundError` naming ``name``)."""
        cfg = self.cfg
        arr = np.asarray(frame)
        if arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError(f"{name}: expected an RGB image (H, W, 3), got shape {arr.shape}")
        circle = None
        if self.last is not None:
            last = self.last
            # Only the neighbourhood of the last circle is converted, blurred and probed.
            m = last.radius + cfg.search_px + 3 * cfg.blur_sigma + 2
            x0, y0 = max(int(last.cx - m), 0), max(int(last.cy - m), 0)
            x1 = min(int(np.ceil(last.cx + m)) + 1, arr.shape[1])
            y1 = min(int(np.ceil(last.cy + m)) + 1, arr.shape[0])
            if x1 - x0 > 8 and y1 - y0 > 8:
                ring = None
                if x0 > 0 and y0 > 0 and x1 < arr.shape[1] and y1 < arr.shape[0]:
                    # The probes read radii r +- search_px bilinearly (1.5 px more), and the
                    # blur each of those pixels from a square of its kernel's half size
                    # (border reflections only come nearer): only that ring is converted.
                    # (A window cut by the frame's border is converted whole: the probes'
                    # reflections there may leave the ring.)
                    reach = cfg.search_px + 1.5 + _blur_radius(cfg.blur_sigma) * np.sqrt(2) + 1
                    ring = (last.cx - x0, last.cy - y0, last.radius - reach, last.radius + reach)
                gray = detection_gray(arr, cfg, (x0, y0, x1, y1), ring)
                fixed = self.steady_radius if cfg.steady_radius and len(self._radii) >= 3 else None
                local = BallCircle(last.cx - x0, last.cy - y0, last.radius)
                c = refine_circle(gray, local, cfg, fixed_radius=fixed, n_hypotheses=32)
                if c.confidence >= cfg.min_confidence:
                    circle = BallCircle(c.cx + x0, c.cy + y0, c.radius, c.confidence, c.residual_px)
                if circle is not None and fixed is not None and self._doubtful(circle):
                    circle = self._recheck(arr, circle, fixed, name)
        if circle is None:
            # First frame, or lost locally: search the whole frame.
            circle = find_ball(arr, cfg, name=name)
        steady = self.steady_radius
        if steady is not None and abs(circle.radius - steady) > max(
            cfg.max_radius_change * steady, 2.0
        ):
            raise BallNotFoundError(
                f"{name}: the ball's radius jumped from {steady:.1f} px to {circle.radius:.1f} px "
                f"(circle at ({circle.cx:.1f}, {circle.cy:.1f}), confidence "
                f"{circle.confidence:.2f}; more than {100 * cfg.max_radius_change:g}% and 2 px): "
                "not the ball, or the probe camera zoomed"
            )
        self._confidences = (self._confidences + [circle.confidence])[-cfg.radius_window :]
        if cfg.steady_radius:
            self._radii = (self._radii + [circle.radius])[-cfg.radius_window :]
            r = self.steady_radius
            if abs(r - circle.radius) > 1e-9 and len(self._radii) >= 3:
                circle = BallCircle(circle.cx, circle.cy, r, circle.confidence, circle.residual_px)
        self.last = circle
        return circle

    def _doubtful(self, circle: BallCircle) -> bool:
        """Whether a local fit is less confident than the recent frames' (``cfg.recheck``)."""
        recent = self._confidences
        return len(recent) >= 2 and circle.confidence < self.cfg.recheck * _median(recent)

    def _recheck(self, arr, local: BallCircle, radius: float, name: str) -> BallCircle:
        """The more confident of ``local`` and the whole-frame search's circle, fitted again
        with the steady ``radius`` (both then score the same outline model)."""
        try:
            found = find_ball(arr, self.cfg, name=name)
        except BallNotFoundError:
            return local
        gray = detection_gray(arr, self.cfg)
        start = BallCircle(found.cx, found.cy, radius)
        c = refine_circle(gray, start, self.cfg, fixed_radius=radius, n_hypotheses=32)
        return c if c.confidence > local.confidence else local


def highlight_point(frame, circle: BallCircle, *, core: float = 0.95, rim_px: float = 2.0):
    """Where the brightest light reflects on the ball: the luminance-weighted centroid of the
    highlight's core.

    The peak of the luminance (blurred by 2 pixels) inside the ball (``rim_px`` inside its
    outline) marks the highlight; its core is the connected region around the peak at or
    above ``core`` times the ball's brightest pixel (in an 8-bit frame: the clipped pixels,
    which a sensor's highlight saturates).

    Parameters
    ----------
    frame : (H, W, 3) uint8 sRGB or float linear RGB
    circle : BallCircle

    Returns
    -------
    (x, y) : float pixel coordinates, and the core's pixel count.
    """
    import cv2

    arr = np.asarray(frame)
    h, w = arr.shape[:2]
    r = circle.radius - rim_px
    x0, x1 = max(int(circle.cx - r), 0), min(int(np.ceil(circle.cx + r)) + 1, w)
    y0, y1 = max(int(circle.cy - r), 0), min(int(np.ceil(circle.cy + r)) + 1, h)
    if r <= 0 or x1 <= x0 or y1 <= y0:
        raise ValueError("circle: the ball is not inside the frame")
    lum = frame_luminance(arr, (x0, y0, x1, y1))
    ys, xs = np.mgrid[y0:y1, x0:x1]
    lum[np.hypot(xs - circle.cx, ys - circle.cy) > r] = 0
    peak = np.unravel_index(int(np.argmax(_blur(lum, 2.0))), lum.shape)
    top = float(lum.max())
    if not top > 0:
        raise ValueError("frame: the ball is black (no highlight)")
    n, labels = cv2.connectedComponents((lum >= core * top).astype(np.uint8), connectivity=8)
    lab = labels[peak]
    if lab == 0:  # the blurred peak fell beside the core: the core component nearest to it
        cy_, cx_ = np.nonzero(labels)
        k = int(np.argmin(np.hypot(cx_ - peak[1], cy_ - peak[0])))
        lab = labels[cy_[k], cx_[k]]
    sel = labels == lab
    wgt = lum[sel].astype(np.float64)
    px = float((xs[sel] * wgt).sum() / wgt.sum())
    py = float((ys[sel] * wgt).sum() / wgt.sum())
    return px, py, int(sel.sum())


def highlight_direction(frame, geom: BallGeometry, circle: BallCircle | None = None):
    """(3,) float64 unit world direction toward the frame's brightest light: the reflected
    direction at :func:`highlight_point` (on ``circle``, default the geometry's outline)."""
    c = circle or geom.image_circle()
    px, py, _ = highlight_point(frame, c)
    d, hit = reflected_directions_at(
        geom.camera, geom.center, geom.radius, np.array([px]), np.array([py])
    )
    if not hit[0]:
        raise ValueError("frame: the highlight is not on the ball")
    return d[0]


# =============================================================================================
# Ball geometry: where the ball sits, seen by a probe camera.


@dataclass(frozen=True, eq=False)
class BallGeometry:
    """A mirror ball seen by a probe camera: everything the unwrapping needs.

    Attributes
    ----------
    camera : camera-like
        ``K``, ``R``, ``t``, ``width``, ``height`` (OpenCV), world frame.
    center : (3,) float64
        Ball centre, world, metres.
    radius : float
        Ball radius, metres (directions do not depend on the scale: any positive value
        works with a centre placed at the matching distance).
    """

    camera: object
    center: np.ndarray
    radius: float

    def __post_init__(self):
        c = np.asarray(self.center, np.float64).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"center: expected 3 finite numbers, got {self.center!r}")
        if not self.radius > 0:
            raise ValueError(f"radius: expected > 0, got {self.radius}")
        eye = _eye(self.camera)
        if np.linalg.norm(eye - c) <= self.radius * 1.0001:
            raise ValueError("center: the probe camera is inside the ball")
        object.__setattr__(self, "center", c)

    @property
    def eye(self) -> np.ndarray:
        return _eye(self.camera)

    def to_camera(self) -> np.ndarray:
        """(3,) unit vector from the ball centre toward the camera (world)."""
        v = self.eye - self.center
        return v / np.linalg.norm(v)

    def image_circle(self) -> BallCircle:
        """The ball's outline in the image (circle through the tangent cone's mid points)."""
        K, R, t = _krt(self.camera)
        c_cam = R @ self.center + t
        dist = np.linalg.norm(c_cam)
        alpha = np.arcsin(self.radius / dist)
        a = c_cam / dist
        u = np.cross(a, [0.0, 1.0, 0.0] if abs(a[1]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(a, u)
        ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        rays = np.cos(alpha) * a + np.sin(alpha) * (
            np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v
        )
        p = rays @ K.T
        x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        cx, cy, r = _fit_circle(x, y)
        return BallCircle(cx, cy, r)


def _krt(camera):
    return (np.asarray(a, dtype=np.float64) for a in (camera.K, camera.R, camera.t))


def _eye(camera) -> np.ndarray:
    _, R, t = _krt(camera)
    return -R.T @ t


def ball_from_circle(camera, circle: BallCircle, radius: float = 1.0) -> BallGeometry:
    """Place a ball of ``radius`` metres from its outline in an image of known ``camera``.

    The outline is the image of the sphere's tangent cone from the camera centre. The rays
    through points of the circle are fitted with a cone (unit axis ``a`` and half angle
    ``alpha`` with ``ray . a = cos(alpha)``, a linear least-squares problem), and the centre
    lies on the axis at ``radius / sin(alpha)``. Exact for a ball on the optical axis, and
    a close fit elsewhere (there the true outline is a slight ellipse).
    """
    K, R, t = _krt(camera)
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    pts = np.stack(
        [
            circle.cx + circle.radius * np.cos(ang),
            circle.cy + circle.radius * np.sin(ang),
            np.ones_like(ang),
        ],
        axis=1,
    )
    rays = pts @ np.linalg.inv(K).T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    w, *_ = np.linalg.lstsq(rays, np.ones(len(rays)), rcond=None)
    cos_a = 1.0 / np.linalg.norm(w)
    axis = w * cos_a
    sin_a = np.sqrt(max(1 - cos_a * cos_a, 1e-18))
    c_cam = axis * (radius / sin_a)
    return BallGeometry(camera, R.T @ (c_cam - t), radius)


#: Several views of a ball whose rays to its centre pass further apart than this many ball
#: radii, or whose circles imply radii further apart than this ratio for the ball where
#: the rays meet, are refused by :func:`check_ball_views`: a calibration error of a few
#: pixels moves either by a few per cent, a camera from another world or another view's
#: file by far more.
VIEWS_MAX_MISS_RADII = 1.0
VIEWS_MAX_RADIUS_RATIO = 1.5
#: Views whose rays to the ball are all within this many degrees of one another (or of
#: opposite directions) cannot place the ball along them: not checked.
VIEWS_MIN_ANGLE_DEG = 10.0


class ProbeViewsWarning(UserWarning):
    """Views of one mirror ball that do not agree where they show the same light."""


def check_ball_views(geoms, what: str = "ball views") -> None:
    """Refuse views of a mirror ball that cannot show one ball in one world.

    Each view's geometry (:func:`ball_from_circle`, at any radius) gives the direction
    from its camera to the ball's centre and the ball's angular radius ``a_v``. The point
    nearest all those rays (least squares) is where the ball must be; each view then
    implies a radius ``t_v sin(a_v)`` (``t_v`` its distance along its ray). Cameras
    calibrated in different worlds, or given in another order than their frames (unless
    the cameras stand alike about the ball), make rays that pass apart or radii that
    disagree: their light would be merged wrongly, so they are an error
    (:data:`VIEWS_MAX_MISS_RADII`, :data:`VIEWS_MAX_RADIUS_RATIO`).

    Parameters
    ----------
    geoms : sequence of BallGeometry
    what : str
        What the error calls the views.

    Raises
    ------
    ValueError
        Naming ``what``, how far apart the rays pass (in ball radii) and the radii.
    """
    if len(geoms) < 2:
        return
    eyes = np.array([g.eye for g in geoms])
    to_ball = np.array([g.center - g.eye for g in geoms])
    dist = np.linalg.norm(to_ball, axis=1)
    u = to_ball / dist[:, None]
    sin_a = np.array([g.radius for g in geoms]) / dist
    cos_pairs = np.abs(u @ u.T)[np.triu_indices(len(geoms), 1)]
    if np.all(cos_pairs > np.cos(np.radians(VIEWS_MIN_ANGLE_DEG))):
        return  # (anti)parallel rays: no point to meet at
    proj = np.eye(3)[None] - u[:, :, None] * u[:, None, :]  # onto the plane across each ray
    p = np.linalg.solve(proj.sum(axis=0), np.einsum("vij,vj->i", proj, eyes))
    t = np.einsum("vi,vi->v", p - eyes, u)
    miss = np.linalg.norm(p - eyes - t[:, None] * u, axis=1)
    if np.any(t <= 0):
        raise ValueError(
            f"{what}: the views' rays to the ball meet behind a camera; check that every "
            "--probe-camera is in the capture's world and given in the order of its --probe"
        )
    radii = t * sin_a
    r = float(np.median(radii))
    if miss.max() > VIEWS_MAX_MISS_RADII * r or radii.max() > VIEWS_MAX_RADIUS_RATIO * radii.min():
        listed = ", ".join(f"{x:.3g}" for x in radii)
        raise ValueError(
            f"{what}: the views do not show one ball in one world: their rays to its centre "
            f"pass up to {miss.max() / r:.1f} ball radii from the point nearest them all, and "
            f"imply radii {listed} (world units) for a ball there; check that every "
            "--probe-camera is in the capture's world and given in the order of its --probe"
        )


# =============================================================================================
# Unwrapping: from ball pixels to a lat-long map.


def reflection_points(geom: BallGeometry, directions: np.ndarray, iters: int = 8):
    """Where on the ball the camera sees each world direction reflected (inverse of
    :func:`mirror_ball_directions`, with the true perspective).

    Solves ``reflect(V, N) = d`` for the ball normal N by the fixed point
    ``N <- normalise(d - V(N))``, ``V(N) = normalise(c + r N - eye)``; it contracts by about
    r / distance per step.

    Parameters
    ----------
    geom : BallGeometry
    directions : (..., 3) float
        Unit world directions.

    Returns
    -------
    pixels : (..., 2) float64
        Image coordinates (x, y), pixel centres at integers.
    normals : (..., 3) float64
        Ball normals at the reflection points.
    visible : (...,) bool
        The point faces the camera and projects in front of it.
    """
    d = np.asarray(directions, np.float64)
    eye, c, r = geom.eye, geom.center, geom.radius
    v0 = c - eye
    v0 /= np.linalg.norm(v0)
    v = np.broadcast_to(v0, d.shape)
    n = None
    for _ in range(iters):
        n = d - v
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        e = c + r * n
        v = e - eye
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    e = c + r * n
    K, R, t = _krt(geom.camera)
    pc = e @ R.T + t
    z = pc[..., 2]
    p = pc @ K.T
    pix = p[..., :2] / np.where(np.abs(z) > 1e-12, z, 1e-12)[..., None]
    visible = (z > 0) & (np.sum(n * (eye - e), axis=-1) > 0)
    return pix, n, visible


def camera_footprint_deg(
    geom: BallGeometry, *, camera_radius_ratio: float = 1.0
) -> tuple[float, float]:
    """The two blind spots of a ball photograph, from the probe camera's real geometry.

    Seen from the camera the ball's outline is a cone of half angle
    ``alpha = asin(r / distance)`` (the probe camera's field of view over the ball).

    - **The camera's own reflection**, at the ball's centre: a camera (lens and body) of
      radius ``camera_radius_ratio`` times the ball's, at the ball's distance, covers the
      directions within ``atan(ratio r / distance)`` of the direction toward it (about
      ``alpha`` for a camera as wide as the ball: 10 degrees for a ball filling a sixth of
      a normal lens's view, a quarter of a degree through a long lens).
    - **The cone behind the ball**: the directions within ``alpha`` of straight behind are
      never reflected toward the camera (at the outline the reflection grazes along the
      view ray). Those just outside it are squeezed into the outline's last pixels, which
      the samplers leave out themselves (the pixels not wholly on the ball;
      :class:`BallUnwrapper`'s ``rim_px``): a fixed cone would mask either too little for a
      small ball's image or too much for a large one's.

    Parameters
    ----------
    geom : BallGeometry
    camera_radius_ratio : float
        The camera's radius (what it shows of itself in the ball) over the ball's.

    Returns
    -------
    (occluder_deg, blind_deg) : float
        Half angles about the direction toward the camera and the one straight behind.
    """
    dist = float(np.linalg.norm(geom.eye - geom.center))
    occluder = float(np.degrees(np.arctan(camera_radius_ratio * geom.radius / dist)))
    alpha = float(np.degrees(np.arcsin(min(geom.radius / dist, 1.0))))
    return min(occluder, 89.0), min(alpha, 89.0)


#: A view's share of the directions within this many degrees of its masks (the camera's
#: reflection, the blind spot behind the ball) fades to zero, so that where two photographs
#: of a ball meet, the merged light has no seam at a mask's edge.
SHARE_FADE_DEG = 5.0


def view_shares(geoms, masks_deg, directions, usable) -> np.ndarray:
    """How much each of several photographs of one mirror ball contributes to a direction.

    A ball photograph resolves the directions reflected near the ball's centre best and
    squeezes those behind the ball into the outline's last pixels: along the ball's radius
    a pixel spans an angle growing as ``1 / sin(a / 2)``, ``a`` the angle from straight
    behind. A view's quality for direction ``d`` is therefore
    ``((1 + d . t) / 2) ** 2 = sin(a / 2) ** 4``, ``t`` the unit direction toward its
    camera, faded to zero over :data:`SHARE_FADE_DEG` at its masks; the shares are the
    qualities of the views that can use ``d`` over their sum. They add up to 1 wherever a
    view can use ``d`` and are 0 where none can, so radiance x solid angle summed over all
    views' pixels, each pixel weighted by its view's share, counts every direction once.

    Parameters
    ----------
    geoms : sequence of BallGeometry
        V views of the same ball, in one world.
    masks_deg : sequence of (occluder_deg, blind_deg)
        Each view's masks, degrees.
    directions : (N, 3) float
        Unit world directions.
    usable : (V, N) bool
        Whether each view can use each direction (shows it in a pixel it samples).

    Returns
    -------
    (V, N) float64
    """
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    usable = np.asarray(usable, bool).reshape(len(geoms), len(d))
    q = np.empty(usable.shape)
    for v, (geom, (occluder_deg, blind_deg)) in enumerate(zip(geoms, masks_deg, strict=True)):
        cos = np.clip(d @ geom.to_camera(), -1.0, 1.0)
        toward = np.degrees(np.arccos(cos))  # 0: toward the camera, 180: straight behind
        fade = np.clip((toward - occluder_deg) / SHARE_FADE_DEG, 0.0, 1.0)
        fade *= np.clip((180.0 - toward - blind_deg) / SHARE_FADE_DEG, 0.0, 1.0)
        q[v] = ((1.0 + cos) / 2.0) ** 2 * fade
    # a direction only one view can use is that view's whatever its quality there
    q = np.where(usable, np.maximum(q, 1e-9), 0.0)
    total = q.sum(axis=0)
    return np.divide(q, total, out=np.zeros_like(q), where=total > 0)


@dataclass(frozen=True)
class UnwrapConfig:
    """How a ball frame becomes a lat-long map.

    Attributes
    ----------
    height : int
        Output map height (width 2 ``height``).
    occluder_deg : float or None
        Directions within this angle of the direction toward the probe camera are masked:
        the camera (and the photographer) reflect there. None: from the geometry
        (:func:`camera_footprint_deg` with ``camera_radius_ratio``); a number overrides it.
    blind_deg : float or None
        Directions within this angle of the direction straight behind the ball (away from
        the camera) are masked: the ball hides them. None: from the geometry (the cone the
        ball takes in the camera's view, :func:`camera_footprint_deg`); a number overrides
        it (a wider cone drops the grazing rim, seen at a slant).
    camera_radius_ratio : float
        The probe camera's radius over the ball's, for the computed ``occluder_deg``.
    rim_px : float
        Samples closer than this to the ball's outline are masked too (edge blur).
    supersample : int
        Samples per output texel along each axis.
    clip_level : int
        8-bit code at or above which a pixel counts as clipped.
    max_clipped_fraction : float
        A ball with more of its pixels clipped is rejected as saturated.
    fill : bool
        Fill masked texels smoothly from their surroundings (pull-push), so the map is
        usable everywhere; the mask says which texels were filled.

    A config is used with numbers in both angles: :meth:`resolved` fills in the computed
    ones for a ball geometry (:class:`BallUnwrapper` and
    :class:`lighting.temporal.BallVideoLights` do).
    """

    height: int = 64
    occluder_deg: float | None = None
    blind_deg: float | None = None
    camera_radius_ratio: float = 1.0
    rim_px: float = 1.5
    supersample: int = 2
    clip_level: int = 250
    max_clipped_fraction: float = 0.5
    fill: bool = True

    def __post_init__(self):
        if self.height < 2:
            raise ValueError(f"UnwrapConfig.height: expected >= 2, got {self.height}")
        for name in ("occluder_deg", "blind_deg"):
            v = getattr(self, name)
            if v is not None and not 0 <= v < 90:
                raise ValueError(
                    f"UnwrapConfig.{name}: expected None or a value in [0, 90), got {v}"
                )
        if not self.camera_radius_ratio >= 0:
            raise ValueError(
                f"UnwrapConfig.camera_radius_ratio: expected >= 0, got {self.camera_radius_ratio}"
            )
        if not 0 < self.max_clipped_fraction <= 1:
            raise ValueError("UnwrapConfig.max_clipped_fraction: expected a value in (0, 1]")

    def resolved(self, geom: BallGeometry) -> UnwrapConfig:
        """This config with the angles left None computed for ``geom``
        (:func:`camera_footprint_deg`)."""
        if self.occluder_deg is not None and self.blind_deg is not None:
            return self
        occ, blind = camera_footprint_deg(geom, camera_radius_ratio=self.camera_radius_ratio)
        return replace(
            self,
            occluder_deg=occ if self.occluder_deg is None else self.occluder_deg,
            blind_deg=blind if self.blind_deg is None else self.blind_deg,
        )


@dataclass(frozen=True, eq=False)
class UnwrappedBall:
    """A ball frame turned into a lat-long map.

    Attributes
    ----------
    env : EnvironmentMap
        Radiance (masked texels filled when ``UnwrapConfig.fill``, else zero).
    valid : (H, 2H) bool
        Texels seen on the ball (not masked).
    clipped : (H, 2H) bool
        Texels whose samples touch clipped (saturated) pixels.
    clipped_fraction : float
        Fraction of the ball's pixels that are clipped.
    """

    env: object
    valid: np.ndarray
    clipped: np.ndarray
    clipped_fraction: float


def fill_masked(data: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill texels where ``valid`` is False by pull-push (normalised averaging over a
    pyramid), wrapping in longitude. Returns (H, W, C) float32; valid texels unchanged."""
    import cv2

    data = np.asarray(data, np.float32)
    w = valid.astype(np.float32)
    if w.all():
        return data.copy()
    if not w.any():
        return np.zeros_like(data)
    levels = []
    cur_d, cur_w = data * w[..., None], w
    while min(cur_w.shape) > 1 and not (cur_w > 0).all():
        levels.append((cur_d, cur_w))
        h2, w2 = (cur_w.shape[0] + 1) // 2, (cur_w.shape[1] + 1) // 2
        cur_d = cv2.resize(cur_d, (w2, h2), interpolation=cv2.INTER_AREA)
        cur_w = cv2.resize(cur_w, (w2, h2), interpolation=cv2.INTER_AREA)
    filled = cur_d / np.maximum(cur_w, 1e-12)[..., None]
    for d_l, w_l in reversed(levels):
        up = cv2.resize(filled, (w_l.shape[1], w_l.shape[0]), interpolation=cv2.INTER_LINEAR)
        mean = d_l / np.maximum(w_l, 1e-12)[..., None]
        a = np.clip(w_l, 0, 1)[..., None]
        filled = a * mean + (1 - a) * up
    out = data.copy()
    out[~valid] = filled[~valid]
    return out


class BallUnwrapper:
    """Unwraps frames of one ball geometry (precomputes the sampling maps once).

    Parameters
    ----------
    geom : BallGeometry
    cfg : UnwrapConfig
    """

    def __init__(self, geom: BallGeometry, cfg: UnwrapConfig = UnwrapConfig()):
        from .envmap import latlong_to_direction

        cfg = cfg.resolved(geom)
        self.geom = geom
        self.cfg = cfg
        h, ss = cfg.height, max(1, int(cfg.supersample))
        w = 2 * h
        off = (np.arange(ss) + 0.5) / ss
        v = (np.arange(h)[:, None] + off[None, :]).reshape(-1)
        u = (np.arange(w)[:, None] + off[None, :]).reshape(-1)
        vv, uu = np.meshgrid(v, u, indexing="ij")
        d = latlong_to_direction(uu, vv, w, h)
        pix, _, visible = reflection_points(geom, d)
        to_cam = geom.to_camera()
        ok = visible & (d @ to_cam < np.cos(np.radians(cfg.occluder_deg)))
        ok &= d @ (-to_cam) < np.cos(np.radians(cfg.blind_deg))
        circle = geom.image_circle()
        dist_rim = circle.radius - np.hypot(pix[..., 0] - circle.cx, pix[..., 1] - circle.cy)
        ok &= dist_rim > cfg.rim_px
        cam = geom.camera
        ok &= (pix[..., 0] > -0.5) & (pix[..., 0] < cam.width - 0.5)
        ok &= (pix[..., 1] > -0.5) & (pix[..., 1] < cam.height - 0.5)
        self._mapx = np.where(ok, pix[..., 0], -10).astype(np.float32)
        self._mapy = np.where(ok, pix[..., 1], -10).astype(np.float32)
        self._ok = ok
        # A texel is valid when all of its supersamples are.
        self.valid = ok.reshape(h, ss, w, ss).all(axis=(1, 3))
        self._circle = circle
        ys, xs = np.mgrid[0 : cam.height, 0 : cam.width]
        self._ball_px = np.hypot(xs - circle.cx, ys - circle.cy) < circle.radius - cfg.rim_px

    def __call__(self, frame, *, name: str = "frame") -> UnwrappedBall:
        """Unwrap one frame ((H, W, 3) uint8 sRGB or float linear RGB, RGB order)."""
        import cv2

        from .envmap import EnvironmentMap

        cfg = self.cfg
        cam = self.geom.camera
        arr = np.asarray(frame)
        if arr.shape[:2] != (cam.height, cam.width):
            raise ValueError(
                f"{name}: expected a {cam.width}x{cam.height} frame to match the probe camera, got shape {arr.shape}"
            )
        linear, clipped = frame_to_linear(arr, clip_level=cfg.clip_level, name=name)
        frac = float(clipped[self._ball_px].mean()) if self._ball_px.any() else 0.0
        if frac > cfg.max_clipped_fraction:
            raise ValueError(
                f"{name}: the mirror ball is saturated ({100 * frac:.0f}% of its pixels clipped at 8-bit level {cfg.clip_level}, more than {100 * cfg.max_clipped_fraction:.0f}%); lower the exposure or use HDR frames"
            )
        h, ss = cfg.height, max(1, int(cfg.supersample))
        w = 2 * h
        samp = cv2.remap(
            linear, self._mapx, self._mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )
        data = samp.reshape(h, ss, w, ss, 3).mean(axis=(1, 3))
        clip_s = cv2.remap(
            clipped.astype(np.float32),
            self._mapx,
            self._mapy,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
        )
        clip_t = (clip_s.reshape(h, ss, w, ss) > 0).any(axis=(1, 3)) & self.valid
        data[~self.valid] = 0
        if cfg.fill:
            data = fill_masked(data, self.valid)
        return UnwrappedBall(EnvironmentMap(np.maximum(data, 0)), self.valid, clip_t, frac)


def unwrap_ball(
    frame, geom: BallGeometry, cfg: UnwrapConfig = UnwrapConfig(), *, name: str = "frame"
) -> UnwrappedBall:
    """Unwrap one ball frame into a lat-long map (see :class:`BallUnwrapper` for video)."""
    return BallUnwrapper(geom, cfg)(frame, name=name)
