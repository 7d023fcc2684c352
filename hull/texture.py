"""View-dependent texture of the visual hull: per pixel, a blend of the reference colours.

Each surface point of the virtual view's hull depth is projected into every reference
image. A camera sees the point when the point is no farther from it than that camera's own
view of the hull (its hull depth map, computed once per frame and cached in the
:class:`~hull.visual_hull.HullFrame`). The cameras that see the point are blended with
weights that fall with the angle between the virtual and the reference rays (the
unstructured-lumigraph rule over the ``blend_cameras`` nearest), so the seams where the set
of cameras changes are soft. A point that no camera sees takes the colour of the camera
nearest in angle whose image holds it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .visual_hull import (
    HullDepth,
    HullFrame,
    _centre,
    _check_camera,
    _projection,
    _row_order,
    hull_depth,
)


@dataclass(frozen=True)
class TextureConfig:
    """Settings of the view-dependent texture.

    Attributes
    ----------
    blend_cameras : int
        How many of the cameras that see a point, nearest in ray angle first, are blended
        (default 3).
    visibility_tolerance : float
        Relative depth tolerance of the visibility test (default 0.02: a point up to 2 %
        behind a camera's own hull depth still counts as seen).
    visibility_scale : float
        Resolution of the reference views' hull depth maps used for visibility, relative to
        the reference images (default 0.5; 1.0 for full resolution). Coarser maps cost less
        per frame and blur the visibility only at occlusion edges.
    visibility : str
        How each reference camera's depth for the visibility test is found. ``"hull"``
        (default): the camera's own view of the hull (:func:`reference_depths`), exact.
        ``"points"``: a z-buffer of the virtual view's hull points seen from the camera
        (:func:`point_reference_depths`), about a hundred times cheaper; it misses
        occluders the virtual view does not see itself (a point is then wrongly taken as
        visible). Use a coarse ``visibility_scale`` (0.25) so the points cover the maps.
    """

    blend_cameras: int = 3
    visibility_tolerance: float = 0.02
    visibility_scale: float = 0.5
    visibility: str = "hull"

    def __post_init__(self):
        if not (isinstance(self.blend_cameras, int | np.integer) and self.blend_cameras >= 1):
            raise ValueError(f"blend_cameras: expected an integer >= 1, got {self.blend_cameras!r}")
        if not self.visibility_tolerance >= 0:
            raise ValueError(
                f"visibility_tolerance: expected >= 0, got {self.visibility_tolerance!r}"
            )
        if self.visibility not in ("hull", "points"):
            raise ValueError(f"visibility: expected 'hull' or 'points', got {self.visibility!r}")
        if not 0 < self.visibility_scale <= 1:
            raise ValueError(
                f"visibility_scale: expected a value in (0, 1], got {self.visibility_scale!r}"
            )


@dataclass(frozen=True)
class TextureMaps:
    """The texture of a virtual view.

    Attributes
    ----------
    color : (H, W, 3) float32
        Linear RGB; 0 off the hull and where no reference image holds the point.
    seen_by : (H, W) uint64, or None
        Bit i set where reference camera i sees the surface point (not occluded, inside its
        image). 0 off the hull and where the colour came from the fallback camera. None
        when :func:`texture` was asked for the colour alone (``seen=False``).
    """

    color: np.ndarray
    seen_by: np.ndarray


def _as_images(images, cameras) -> tuple[np.ndarray, np.ndarray]:
    """The images as one (sum H_i W_i, 3) float32 array of rows, and their (N, 2) sizes.

    An (N, H, W, 3) float32 C-contiguous array is used in place (no copy).
    """
    n = len(cameras)
    if isinstance(images, np.ndarray) and images.ndim == 4:
        arr = images
        if arr.shape[0] != n:
            raise ValueError(
                f"images: expected {n} images to match {n} cameras, got {arr.shape[0]}"
            )
        seq = None
    else:
        seq = list(images)
        if len(seq) != n:
            raise ValueError(f"images: expected {n} images to match {n} cameras, got {len(seq)}")
        arr = None
    hw = np.array([(int(c.height), int(c.width)) for c in cameras], np.int64)
    for i, cam in enumerate(cameras):
        shape = (int(cam.height), int(cam.width), 3)
        got = arr.shape[1:] if arr is not None else np.shape(seq[i])
        if tuple(got) != shape:
            raise ValueError(
                f"images[{i}]: expected shape {shape} (height, width, RGB) to match its camera, got {tuple(got)}"
            )

    def linear(im, where):
        im = np.asarray(im)
        if im.dtype == np.uint8:
            from .dataset import srgb_to_linear

            return srgb_to_linear(im)
        if not np.issubdtype(im.dtype, np.floating):
            raise TypeError(
                f"{where}: expected float linear RGB (or uint8 sRGB), got dtype {im.dtype}"
            )
        return np.ascontiguousarray(im, dtype=np.float32)

    if arr is not None:
        flat = linear(arr, "images").reshape(-1, 3)
    else:
        flat = np.concatenate(
            [linear(im, f"images[{i}]").reshape(-1, 3) for i, im in enumerate(seq)]
        )
    return flat, hw


def reference_depths(frame: HullFrame, scale: float = 0.5) -> tuple[HullDepth, ...]:
    """Each reference camera's own view of the hull, cached in ``frame``.

    Parameters
    ----------
    frame : HullFrame
    scale : float
        Resolution relative to the reference images (the cameras are
        :meth:`~hull.camera.Camera.scaled`).

    Returns
    -------
    tuple of N HullDepth
    """
    key = ("reference_depths", float(scale))
    if key not in frame._cache:
        maps = []
        for cam in frame.cameras:
            c = cam.scaled(scale) if scale != 1.0 and hasattr(cam, "scaled") else cam
            maps.append(hull_depth(frame, c))
        frame._cache[key] = tuple(maps)
    return frame._cache[key]


def _visibility_arrays(refs) -> tuple:
    """The reference depth maps packed for the blending kernel: projections, pooled depths
    (:func:`hull._kernels.texture.pool_visibility`), their offsets, and the maps' sizes."""
    vis_hw = np.array([r.depth.shape for r in refs], np.int64)
    off = np.concatenate([[0], np.cumsum(vis_hw[:, 0] * vis_hw[:, 1])[:-1]]).astype(np.int64)
    depth = np.concatenate([r.depth.ravel() for r in refs]).astype(np.float32, copy=False)
    return (*_pooled(depth, off, vis_hw, [r.camera for r in refs]), vis_hw)


def _pooled(depth: np.ndarray, off: np.ndarray, hw: np.ndarray, cams) -> tuple:
    """Projections, pooled maps and their offsets for flat depth maps seen by ``cams``."""
    sizes = (hw[:, 0] + 1) * (hw[:, 1] + 1)
    pooled_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    pooled = np.empty(int(sizes.sum()), np.float32)
    K.pool_visibility(depth, off, hw, pooled, pooled_off)
    return np.array([_projection(c) for c in cams]), pooled, pooled_off


def point_reference_depths(
    frame: HullFrame, hull: HullDepth, normals: np.ndarray, scale: float = 0.25
) -> tuple[HullDepth, ...]:
    """Each reference camera's nearest depth of the virtual view's hull points (a z-buffer).

    Parameters
    ----------
    frame : HullFrame
    hull : HullDepth
        The virtual view's hull; its valid pixels, back-projected, are the points.
    normals : (H, W, 3) float
        Unit normals of those pixels in the virtual camera's space (as
        ``splat.normals.estimate_normals`` gives them). A camera draws only the points that
        face it, so the far side of the object does not pass for visible.
    scale : float
        Resolution of the z-buffers relative to the reference images.

    Returns
    -------
    tuple of N HullDepth
        Depth (float32 metres, NaN where no point landed) in each scaled reference camera.
    """
    cams = [
        ref.scaled(scale) if scale != 1.0 and hasattr(ref, "scaled") else ref
        for ref in frame.cameras
    ]
    zb, off, hw = _point_zbuffers(hull, normals, cams)
    maps = []
    for c, o, (h, w) in zip(cams, off, hw, strict=True):
        z = zb[o : o + h * w].reshape(h, w)
        maps.append(HullDepth(z, np.isfinite(z), c, np.zeros(z.shape, bool)))
    return tuple(maps)


def _point_zbuffers(hull: HullDepth, normals: np.ndarray, cams) -> tuple:
    """Z-buffers of the view's hull points in ``cams``: flat float32 maps, offsets, sizes."""
    n = np.asarray(normals)
    if n.shape != hull.depth.shape + (3,):
        raise ValueError(
            f"normals: expected shape {hull.depth.shape + (3,)} to match the hull depth, got {n.shape}"
        )
    cam = hull.camera
    Kv = np.asarray(cam.K, np.float64)
    Rv = np.asarray(cam.R, np.float64)
    hw = np.array([(int(c.height), int(c.width)) for c in cams], np.int64)
    off = np.concatenate([[0], np.cumsum(hw[:, 0] * hw[:, 1])[:-1]]).astype(np.int64)
    zb = np.empty(int((hw[:, 0] * hw[:, 1]).sum()), np.float32)
    K.zbuffer_view(
        np.ascontiguousarray(hull.depth, dtype=np.float32),
        np.ascontiguousarray(n, dtype=np.float32),
        _centre(cam),
        Rv.T @ np.linalg.inv(Kv),
        Rv,
        np.array([_centre(c) for c in cams]),
        np.array([_projection(c) for c in cams]),
        hw,
        off,
        zb,
    )
    return zb, off, hw


def texture(
    frame: HullFrame,
    images,
    hull: HullDepth,
    cfg: TextureConfig = TextureConfig(),
    normals: np.ndarray | None = None,
    *,
    seen: bool = True,
) -> TextureMaps:
    """Colour the virtual view's hull surface from the reference images.

    Parameters
    ----------
    frame : HullFrame
        The frame the hull was computed from (:func:`~hull.visual_hull.prepare_frame`).
    images : sequence of N (H_i, W_i, 3) float32, or (N, H, W, 3)
        The reference images, linear RGB (uint8 is read as sRGB).
    hull : HullDepth
        The virtual view's hull depth (:func:`~hull.visual_hull.hull_depth`).
    cfg : TextureConfig
    normals : (H, W, 3) float, optional
        Camera-space normals of the virtual view; needed by ``cfg.visibility == "points"``.
    seen : bool
        Also find every camera that sees each point (``seen_by``; default). False: the
        colour alone (the same colour), testing the cameras nearest in ray angle first only
        until ``cfg.blend_cameras + 1`` of them see the point.

    Returns
    -------
    TextureMaps
    """
    if not isinstance(frame, HullFrame):
        raise TypeError(
            f"frame: expected a HullFrame from prepare_frame(), got {type(frame).__name__}"
        )
    if not isinstance(hull, HullDepth):
        raise TypeError(f"hull: expected a HullDepth from hull_depth(), got {type(hull).__name__}")
    if len(frame.cameras) > 64:
        raise ValueError(
            f"cameras: seen_by holds at most 64 cameras as bits, got {len(frame.cameras)}"
        )
    img, img_hw = _as_images(images, frame.cameras)
    virtual = hull.camera
    _check_camera(virtual, "hull.camera")
    H, W = hull.depth.shape
    if not hull.mask.any():
        return TextureMaps(
            color=np.zeros((H, W, 3), np.float32),
            seen_by=np.zeros((H, W), np.uint64) if seen else None,
        )
    color = np.empty((H, W, 3), np.float32)
    seen_by = np.empty((H, W), np.uint64)
    N = len(frame.cameras)
    cam_p = np.array([_projection(c) for c in frame.cameras])
    cam_c = np.array([_centre(c) for c in frame.cameras])
    img_off = np.concatenate([[0], np.cumsum(img_hw[:, 0] * img_hw[:, 1])[:-1]]).astype(np.int64)
    if cfg.visibility == "points":
        if normals is None:
            raise ValueError("normals: visibility='points' needs the virtual view's normals")
        s = cfg.visibility_scale
        cams = [c.scaled(s) if s != 1.0 and hasattr(c, "scaled") else c for c in frame.cameras]
        zb, zb_off, vis_hw = _point_zbuffers(hull, normals, cams)
        vis_p, vis_depth, vis_off = _pooled(zb, zb_off, vis_hw, cams)
    else:
        key = ("visibility_arrays", float(cfg.visibility_scale))
        if key not in frame._cache:
            frame._cache[key] = _visibility_arrays(reference_depths(frame, cfg.visibility_scale))
        vis_p, vis_depth, vis_off, vis_hw = frame._cache[key]
    Kv = np.asarray(virtual.K, np.float64)
    Rv = np.asarray(virtual.R, np.float64)
    dmat = Rv.T @ np.linalg.inv(Kv)
    K.blend_texture(
        np.ascontiguousarray(hull.depth, dtype=np.float32),
        _centre(virtual),
        dmat,
        cam_p,
        cam_c,
        img,
        img_off,
        img_hw,
        vis_p,
        vis_depth,
        vis_off,
        vis_hw,
        int(min(cfg.blend_cameras, N)),
        float(cfg.visibility_tolerance),
        _row_order(H),
        bool(seen),
        color,
        seen_by,
    )
    return TextureMaps(color=color, seen_by=seen_by if seen else None)
