"""A photo-consistent outline: carve the visual hull's excess rim with the reference colours.

Silhouettes alone leave the hull larger than the object wherever no camera looks along
the gap (between a torso and an arm, at the corners of the cones' intersection), and in
a view between the cameras that excess shows as a rim around the object. Each surface
point of that rim projects, in every camera that sees it, onto some other point of the
object, so the cameras disagree on its colour unless the object happens to be uniform
there. Walking each outline pixel's ray into the hull until the cameras nearest the
view agree, as image-based photo hulls do (Slabaugh et al. 2003), finds the pixels whose
ray meets no consistent point: those are carved, the rest keep their depth.

On the demo (8 cameras, the virtual view between two of them) this removes about half of
the excess outline and adds 1 to 1.5 dB of PSNR; uniform regions keep their excess.

The excess shrinks fast as cameras are added: the hull of a disc seen by ``n`` cameras
evenly around it is a polygon of ``2n`` sides, ``r (sec(pi / 2n) - 1)``, about
``r pi^2 / 8 n^2``, outside it. So the band is ``band_px`` for a rig of ``rig_cameras``
(8) and narrower, as ``1 / n^2``, for a denser one; under a pixel nothing is carved. On a
dense real rig the test's false carvings cost far more than the excess it removes: on
the shipped 27-camera Panoptic capture (a camera held out, the other 26 rendered into
it, the capture's own colours) a 1-pixel band still took the PSNR from 21.2 to 19.6 dB,
an 8-pixel one to 15.2 dB.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .texture import _as_images, _visibility_arrays, reference_depths
from .visual_hull import (
    HullDepth,
    HullFrame,
    _centre,
    _flat_masks,
    _projection,
    _row_order,
)


@dataclass(frozen=True)
class PhotoConfig:
    """Settings of the photo-consistent outline.

    Attributes
    ----------
    band_px : float
        Only hull pixels within this many pixels of the hull's outline are tested
        (default 8: the excess of an 8-camera rig is a few pixels wide), for a rig of
        ``rig_cameras``; see :meth:`band_width` for other rigs.
    rig_cameras : int
        The number of cameras ``band_px`` is for (default 8).
    cameras : int
        How many of the cameras that see a point, nearest in ray angle, must agree on its
        colour (default 4).
    min_cameras : int
        A point seen by fewer cameras is taken as consistent (default 2: one camera has
        nothing to disagree with).
    threshold : float
        Largest colour difference between those cameras, per channel, in square-root
        linear RGB (close to the display's encoding), for a point to be consistent
        (default 0.04, about 10 levels of 255 in mid-grey).
    step_m : float
        Step of the walk along each ray, metres (default 0.002).
    depth_m : float
        How far behind the hull's surface the walk goes, metres (default 0.12); a pixel
        whose walk finds no consistent point by then is carved.
    visibility_tolerance : float
        Relative depth tolerance of the visibility test against each camera's own hull
        (default 0.005, 2 cm at 4 m: the walk soon goes behind the hull's surface as a
        camera sees it, and a looser test lets cameras that no longer see the point vote).
    visibility_scale : float
        Resolution of those hull depth maps relative to the reference images (default 0.5,
        the texture's, so the maps the texture made are used again).
    """

    band_px: float = 8.0
    rig_cameras: int = 8
    cameras: int = 4
    min_cameras: int = 2
    threshold: float = 0.04
    step_m: float = 0.002
    depth_m: float = 0.12
    visibility_tolerance: float = 0.005
    visibility_scale: float = 0.5

    def __post_init__(self):
        for name in ("cameras", "min_cameras", "rig_cameras"):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"{name}: expected an integer >= 1, got {v!r}")
        for name in ("band_px", "threshold", "step_m", "depth_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a positive number, got {v!r}")
        if not (np.isfinite(self.visibility_tolerance) and self.visibility_tolerance >= 0):
            raise ValueError(
                f"visibility_tolerance: expected >= 0, got {self.visibility_tolerance!r}"
            )
        if not 0 < self.visibility_scale <= 1:
            raise ValueError(
                f"visibility_scale: expected a value in (0, 1], got {self.visibility_scale!r}"
            )

    def band_width(self, n_views: int) -> float:
        """The band's width in pixels for a rig whose ``n_views`` cameras see the object:
        ``band_px`` up to ``rig_cameras`` of them, ``band_px (rig_cameras / n_views)^2``
        beyond (the hull's excess falls as ``1 / n^2``; module docstring)."""
        n = max(int(n_views), 1)
        return self.band_px if n <= self.rig_cameras else self.band_px * (self.rig_cameras / n) ** 2


def outline_band(mask: np.ndarray, width_px: float) -> np.ndarray:
    """(H, W) bool: the pixels of ``mask`` within ``width_px`` pixels of its outline
    (Euclidean distance to the nearest pixel outside it, or outside the image)."""
    import cv2

    m = np.ascontiguousarray(mask, dtype=np.uint8)
    padded = cv2.copyMakeBorder(m, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return (m > 0) & (dist <= width_px)


def photo_outline(
    frame: HullFrame, images, hull: HullDepth, cfg: PhotoConfig = PhotoConfig()
) -> HullDepth:
    """The virtual view's hull depth with the photo-inconsistent outline pixels removed.

    Parameters
    ----------
    frame : HullFrame
        The frame the hull was computed from; each camera's own hull depth (for the
        visibility test) is computed once and cached in it, shared with
        :func:`hull.texture.texture` at the same ``visibility_scale``.
    images : sequence of N (H_i, W_i, 3) float32, or (N, H, W, 3)
        The reference images, linear RGB (uint8 is read as sRGB).
    hull : HullDepth
        The virtual view's hull depth (:func:`~hull.visual_hull.hull_depth`).
    cfg : PhotoConfig

    Returns
    -------
    HullDepth
        ``hull`` with the carved pixels off the mask (their depth NaN).
    """
    if not isinstance(frame, HullFrame):
        raise TypeError(
            f"frame: expected a HullFrame from prepare_frame(), got {type(frame).__name__}"
        )
    if not isinstance(hull, HullDepth):
        raise TypeError(f"hull: expected a HullDepth from hull_depth(), got {type(hull).__name__}")
    if not isinstance(cfg, PhotoConfig):
        raise TypeError(f"cfg: expected a PhotoConfig, got {type(cfg).__name__}")
    img, img_hw = _as_images(images, frame.cameras)
    if not hull.mask.any() or frame.empty:
        return hull
    band = outline_band(hull.mask, cfg.band_width(_views_of_object(frame)))
    if not band.any():
        return hull  # a dense rig: the hull's excess is under a pixel
    carved = _carved(frame, img, img_hw, hull, cfg, band)
    depth = np.where(carved, np.float32(np.nan), hull.depth).astype(np.float32, copy=False)
    return HullDepth(
        depth=depth,
        mask=hull.mask & ~carved,
        camera=hull.camera,
        starts_inside=hull.starts_inside & ~carved,
    )


def _views_of_object(frame: HullFrame) -> int:
    """How many of the frame's cameras see some of the object (a silhouette pixel)."""
    if "views_of_object" not in frame._cache:
        thr = np.float32(frame.cfg.threshold)
        frame._cache["views_of_object"] = sum(bool((m >= thr).any()) for m in frame.masks)
    return frame._cache["views_of_object"]


def _near_masks(frame: HullFrame):
    """The frame's silhouettes dilated by one pixel (3x3 maximum within the image), as one
    float32 array with offsets and sizes like :func:`hull.visual_hull._flat_masks` (cached)."""
    if "near_masks" not in frame._cache:
        import cv2

        flat, off, hw = _flat_masks(frame)
        near = np.empty_like(flat)
        box = np.ones((3, 3), np.uint8)
        for o, (h, w) in zip(off, hw, strict=True):
            m = flat[o : o + h * w].reshape(h, w)
            near[o : o + h * w] = cv2.dilate(m, box, borderType=cv2.BORDER_REPLICATE).ravel()
        frame._cache["near_masks"] = (near, off, hw)
    return frame._cache["near_masks"]


def _ray_walk_inputs(frame: HullFrame, img_hw, hull: HullDepth, visibility_scale: float):
    """What the kernels that walk the view's rays into the hull take besides the images
    (:func:`_carved`, :func:`hull.refine.sweep`): the cameras' pooled visibility maps at
    ``visibility_scale`` (cached in ``frame``, shared with the texture), the images' row
    offsets, the view's ray origin and pixel-to-ray matrix, the cameras' projections and
    centres."""
    key = ("visibility_arrays", float(visibility_scale))
    if key not in frame._cache:
        frame._cache[key] = _visibility_arrays(reference_depths(frame, visibility_scale))
    _, mask_off, mask_hw = _flat_masks(frame)
    img_off = np.concatenate([[0], np.cumsum(img_hw[:, 0] * img_hw[:, 1])[:-1]]).astype(np.int64)
    if not (np.array_equal(mask_off, img_off) and np.array_equal(mask_hw, img_hw)):
        raise ValueError("images: expected each image to be the size of its camera's mask")
    virtual = hull.camera
    Kv = np.asarray(virtual.K, np.float64)
    Rv = np.asarray(virtual.R, np.float64)
    return (
        frame._cache[key],
        img_off,
        _centre(virtual),
        Rv.T @ np.linalg.inv(Kv),
        np.array([_projection(c) for c in frame.cameras]),
        np.array([_centre(c) for c in frame.cameras]),
    )


def _carved(frame: HullFrame, img, img_hw, hull: HullDepth, cfg: PhotoConfig, band) -> np.ndarray:
    """(H, W) bool: the pixels of ``band`` (inside the hull) that
    :func:`hull._kernels.photo.photo_carve` carves; ``img``, ``img_hw`` as
    :func:`hull.texture._as_images` gives them."""
    vis, img_off, origin, dmat, cam_p, cam_c = _ray_walk_inputs(
        frame, img_hw, hull, cfg.visibility_scale
    )
    vis_p, vis_depth, vis_off, vis_hw = vis
    near, _, _ = _near_masks(frame)
    H, W = hull.depth.shape
    carved = np.empty((H, W), bool)
    K.photo_carve(
        np.ascontiguousarray(hull.depth, dtype=np.float32),
        np.ascontiguousarray(band, dtype=bool),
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
        int(cfg.min_cameras),
        float(cfg.threshold),
        float(cfg.step_m),
        int(np.floor(cfg.depth_m / cfg.step_m)) + 1,
        _row_order(H),
        carved,
    )
    return carved
