"""Photo-consistent depth: move the hull's surface to where the cameras agree on its colour.

The visual hull is an outer bound: wherever no camera sees along a concavity, or the rig
is sparse, its surface lies in front of the object's, and a texture blended from several
cameras at the hull's depth reads each of them at a slightly different point of the
object (ghosted, smeared detail). Like a plane sweep restricted to the hull, each pixel's
ray is stepped from the hull's surface into the hull; at each step the cameras that see
the surface point, nearest in ray angle, are compared (:func:`hull._kernels.refine.sweep_costs`);
the costs are averaged over a small window (one colour is not enough to tell depths apart,
a patch is), a small prior keeps flat or uniform regions on the hull, and the depth of the
lowest cost, refined between steps by a parabola, replaces the hull's.

Measured (``shading=unlit``, the capture's colours into a view): the shipped Panoptic
capture's quality mode, six held-out cameras rendered from the other 26 at frames 0, 20
and 39, 21.60 -> 22.16 dB in the union of the masks (``hullsplat bench real``; the rest of
the error is the hull's outline); an 8-camera synthetic ring, the texture against the
exact albedo, 19.7 -> 20.5 and 21.5 -> 22.5 dB on two frames (``tests/hull/test_refine.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .photo import _near_masks, _ray_walk_inputs
from .texture import _as_images
from .visual_hull import HullDepth, HullFrame, _row_order

#: Most points tested along a ray: the steps are the channels of one image when their costs
#: are averaged over the window (OpenCV's limit).
MAX_STEPS = 512


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the photo-consistent depth.

    Attributes
    ----------
    cameras : int
        How many cameras, of those that see a hull point, nearest in ray angle, are
        compared (default 4; at least 2).
    step_m : float
        Step along each ray, metres (default 0.005).
    depth_m : float
        How far behind the hull's surface the search goes, metres (default 0.08: the
        excess of a rig's hull over a person is a few centimetres; deeper, the prior
        alone, 0.008, outweighs most colour costs: 0.15 gave the same Panoptic figure,
        22.14 dB, for a quarter more time, before ``stride``).
    window_px : int
        Side of the square window the costs are averaged over, pixels, odd (default 5).
    stride : int
        The rays of every ``stride``-th row and column are stepped (default 2); every hull
        pixel then takes the depth whose cost, averaged over the stepped pixels of its
        window, is least. A quarter of the rays at 2: on the demo's quality mode 29.48
        against 29.37 dB relit with every ray, on the Panoptic capture 22.16 against
        22.15 (the window's average over fewer, farther points smooths the choice).
    prior : float
        Cost added per metre behind the hull's surface (default 0.1: a step of 5 mm costs
        5e-4, against colour variances of 1e-3 to 1e-2 on real captures), so that where
        the colours cannot tell depths apart the hull's own depth stays.
    visibility_tolerance : float
        Relative depth tolerance of the test that a camera sees the hull point (default
        0.02, as the texture's).
    visibility_scale : float
        Resolution of each camera's own hull depth for that test, relative to its images
        (default 0.5, the texture's, so the texture's maps are used again).
    """

    cameras: int = 4
    step_m: float = 0.005
    depth_m: float = 0.08
    window_px: int = 5
    stride: int = 2
    prior: float = 0.1
    visibility_tolerance: float = 0.02
    visibility_scale: float = 0.5

    def __post_init__(self):
        if not (
            isinstance(self.cameras, int | np.integer)
            and not isinstance(self.cameras, bool)
            and self.cameras >= 2
        ):
            raise ValueError(f"cameras: expected an integer >= 2, got {self.cameras!r}")
        w = self.window_px
        if not (isinstance(w, int | np.integer) and not isinstance(w, bool) and w >= 1 and w % 2):
            raise ValueError(f"window_px: expected an odd integer >= 1, got {w!r}")
        st = self.stride
        if not (isinstance(st, int | np.integer) and not isinstance(st, bool) and st >= 1):
            raise ValueError(f"stride: expected an integer >= 1, got {st!r}")
        for name in ("step_m", "depth_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a positive number of metres, got {v!r}")
        for name in ("prior", "visibility_tolerance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a number >= 0, got {v!r}")
        if not 0 < self.visibility_scale <= 1:
            raise ValueError(
                f"visibility_scale: expected a value in (0, 1], got {self.visibility_scale!r}"
            )
        if self.steps > MAX_STEPS:
            raise ValueError(
                f"depth_m / step_m: expected at most {MAX_STEPS - 1} steps along a ray, got "
                f"{self.depth_m!r} / {self.step_m!r} = {self.steps - 1}"
            )

    @property
    def steps(self) -> int:
        """Number of points tested along each ray (the hull's surface included)."""
        return int(np.floor(self.depth_m / self.step_m + 1e-9)) + 1


def refine_depth(
    frame: HullFrame, images, hull: HullDepth, cfg: RefineConfig = RefineConfig()
) -> HullDepth:
    """The virtual view's hull depth moved to the photo-consistent surface.

    Parameters
    ----------
    frame : HullFrame
        The frame the hull was computed from; each camera's own hull depth (for the
        visibility test) is computed once and cached in it, shared with
        :func:`hull.texture.texture` at the same ``visibility_scale``.
    images : sequence of N (H_i, W_i, 3) float32, or (N, H, W, 3)
        The reference images, linear RGB (uint8 is read as sRGB).
    hull : HullDepth
        The virtual view's hull depth (:func:`~hull.visual_hull.hull_depth`), or a crop of
        it (:meth:`~hull.visual_hull.HullDepth.cropped`).
    cfg : RefineConfig

    Returns
    -------
    HullDepth
        ``hull`` with each pixel's depth (metres along the camera's z) at or behind the
        hull's, by at most ``cfg.depth_m``; the same mask.
    """
    if not isinstance(frame, HullFrame):
        raise TypeError(
            f"frame: expected a HullFrame from prepare_frame(), got {type(frame).__name__}"
        )
    if not isinstance(hull, HullDepth):
        raise TypeError(f"hull: expected a HullDepth from hull_depth(), got {type(hull).__name__}")
    if not isinstance(cfg, RefineConfig):
        raise TypeError(f"cfg: expected a RefineConfig, got {type(cfg).__name__}")
    img, img_hw = _as_images(images, frame.cameras)
    if not hull.mask.any() or frame.empty:
        return hull
    stepped = hull
    if cfg.stride > 1:
        rows, cols = np.indices(hull.mask.shape)
        keep = hull.mask & (rows % cfg.stride == 0) & (cols % cfg.stride == 0)
        stepped = HullDepth(
            depth=np.where(keep, hull.depth, np.float32(np.nan)).astype(np.float32),
            mask=keep,
            camera=hull.camera,
            starts_inside=hull.starts_inside & keep,
        )
    cost, valid = sweep(frame, img, img_hw, stepped, cfg)
    shift = pick_depth(cost, valid, cfg, hull.mask)
    depth = np.where(hull.mask, hull.depth + shift, np.float32(np.nan)).astype(np.float32)
    return HullDepth(
        depth=depth, mask=hull.mask, camera=hull.camera, starts_inside=hull.starts_inside
    )


def sweep(
    frame: HullFrame, img, img_hw, hull: HullDepth, cfg: RefineConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, S) float32 costs and bool validity of each step of each pixel
    (:func:`hull._kernels.refine.sweep_costs`); ``img``, ``img_hw`` as
    :func:`hull.texture._as_images` gives them."""
    vis, img_off, origin, dmat, cam_p, cam_c = _ray_walk_inputs(
        frame, img_hw, hull, cfg.visibility_scale
    )
    vis_p, vis_depth, vis_off, vis_hw = vis
    near, _, _ = _near_masks(frame)
    H, W = hull.depth.shape
    cost = np.empty((H, W, cfg.steps), np.float32)
    valid = np.empty((H, W, cfg.steps), bool)
    K.sweep_costs(
        np.ascontiguousarray(hull.depth, dtype=np.float32),
        origin,
        dmat,
        cam_p,
        cam_c,
        img,
        img_off,
        img_hw,
        near,
        float(frame.cfg.threshold),
        vis_p,
        vis_depth,
        vis_off,
        vis_hw,
        float(cfg.visibility_tolerance),
        int(cfg.cameras),
        float(cfg.step_m),
        _row_order(H),
        cost,
        valid,
    )
    return cost, valid


def pick_depth(
    cost: np.ndarray, valid: np.ndarray, cfg: RefineConfig, mask: np.ndarray | None = None
) -> np.ndarray:
    """(H, W) float32: how far behind the hull's surface each pixel's surface lies, metres.

    Each step's cost is averaged over the ``window_px`` square of pixels around the pixel,
    over those where that step is valid (none: the step is not a candidate); ``prior``
    times the step's depth is added; the step of least cost wins, refined between its
    neighbours by a parabola through the three costs (where both are candidates and the
    parabola opens upward). A pixel with no candidate keeps the hull's depth (0), and so
    does every pixel off ``mask``.

    Parameters
    ----------
    cost : (H, W, S) float32; valid : (H, W, S) bool
        As :func:`sweep` gives them (for every pixel, or the stepped ones).
    cfg : RefineConfig
    mask : (H, W) bool, optional
        The pixels that get a depth (default: those with a valid step of their own).
    """
    import cv2

    H, W, S = cost.shape
    win = (int(cfg.window_px), int(cfg.window_px))
    # every step's window sums at once: the steps are the channels of one image
    box = {"ddepth": -1, "ksize": win, "normalize": False, "borderType": cv2.BORDER_CONSTANT}
    num = cv2.boxFilter(np.where(valid, cost, np.float32(0.0)), **box).reshape(H, W, S)
    den = cv2.boxFilter(valid.astype(np.float32), **box).reshape(H, W, S)
    prior = np.float32(cfg.prior * cfg.step_m) * np.arange(S, dtype=np.float32)
    score = num / np.maximum(den, np.float32(1.0)) + prior
    score[den == 0] = np.inf
    best = np.argmin(score, axis=2)[..., None]
    c0 = np.take_along_axis(score, best, 2)[..., 0]
    lo = np.take_along_axis(score, np.maximum(best - 1, 0), 2)[..., 0]
    hi = np.take_along_axis(score, np.minimum(best + 1, S - 1), 2)[..., 0]
    best = best[..., 0]
    with np.errstate(invalid="ignore"):
        curv = lo - 2.0 * c0 + hi
    ok = (best > 0) & (best < S - 1) & np.isfinite(lo) & np.isfinite(hi) & (curv > 0)
    frac = np.zeros((H, W), np.float32)
    with np.errstate(invalid="ignore"):
        np.divide(lo - hi, 2.0 * curv, out=frac, where=ok)
    shift = (best + np.clip(frac, -0.5, 0.5)) * np.float32(cfg.step_m)
    if mask is None:
        mask = valid.any(axis=2)
    shift[~np.isfinite(c0) | ~mask] = 0.0
    return shift.astype(np.float32)
