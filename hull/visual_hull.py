"""Image-based visual hull (Matusik et al., SIGGRAPH 2000): silhouettes to a virtual view's depth.

For every pixel of a virtual camera, the parts of its ray that lie inside every silhouette
cone are found along the ray's epipolar line in each reference image and intersected; the
start of the first part is the depth. The result is exact with respect to the silhouettes
(no voxel grid) and costs, per output pixel, a few edge tests per reference camera, however
large the scene. (``HullConfig.ray_step=2``, the fast mode's setting, traces every other
row and column and fills the pixels between where the traced rays agree: a sliver or a
hole narrower than two pixels can then be missed.)

How it is done (kernels in :mod:`hull._kernels`):

- per frame (:func:`prepare_frame`): each silhouette becomes a set of oriented contour edges
  (pixel squares, or the linearly interpolated mask's isoline for sub-pixel accuracy), and the
  hull's bounding polyhedron is cut from the cones of the silhouettes' bounding octagons;
- per virtual view (:func:`hull_depth`): for each reference camera the contour edges are sorted
  into bins of the pencil of epipolar lines through the epipole; each pixel ray looks up its
  line's bin, intersects the few edges there exactly (a side test on the two end points, then
  the depth where the ray meets the edge's plane), and turns the crossings into depth intervals.
  Rays outside the bounding polyhedron's outline do no work; a ray stops as soon as its interval
  list is empty, and the cameras are taken in the order most likely to empty it first.

Outside a reference image (and behind its camera) is "unknown" by default: it does not carve,
so a camera that sees only part of the object keeps the rest. ``outside="empty"`` carves it.
With the unknown policy a point must also lie inside at least ``min_views`` silhouettes, so
that space seen by no camera (or only one) is not taken for the object.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from . import _kernels as K
from .camera import Camera
from .rig import DEFAULT_FAR_FACTOR, rig_bounds

_OUTSIDE = ("unknown", "empty")


class HullWarning(UserWarning):
    """Raised (as a warning) for degenerate but legal input: empty silhouettes, an empty hull,
    a virtual camera inside the hull."""


@dataclass(frozen=True)
class HullConfig:
    """Settings of the visual hull.

    Attributes
    ----------
    near, far : float or None
        Depth range along the virtual camera's z, metres. ``None`` (default): from the
        bounding polyhedron of the silhouette cones (``near`` then a tiny positive depth and
        ``far`` infinite where there is none).
    bounds : ((xmin, xmax), (ymin, ymax), (zmin, zmax)) or None
        A world box known to hold the object; cut further by the silhouette cones. Default
        ``None``: the box is found from the cones of the silhouettes that lie wholly inside
        their images (such a camera is taken to see all of the object). Where those cones
        do not close (every view crops the object), the box of the space that ``min_views``
        cameras see within ``rig_far_factor`` of the rig (:func:`hull.rig.rig_bounds`) is
        used instead; a :class:`HullWarning` says so when even that does not exist.
    outside : {"unknown", "empty"}
        What a reference camera says about points outside its image or behind it. "unknown"
        (default): nothing, they are not carved. "empty": they are carved.
    min_views : int
        With ``outside="unknown"``, a point of the hull must lie inside at least this many
        silhouettes (default 2). With ``outside="empty"`` every camera must see it anyway.
    subpixel : bool
        True (default): the mask is interpolated linearly and thresholded, so the silhouette
        boundary passes between pixel centres at sub-pixel positions. False: the silhouette is
        the union of the pixel squares at or above the threshold.
    threshold : float
        Mask level of the silhouette boundary (default 0.5); masks are read as 0..1
        (bool as 0/1, uint8 / 255, uint16 / 65535, float as given).
    bounds_margin_px : float
        Margin in pixels added around each silhouette's bounding octagon when the bounding
        polyhedron is cut (default 1.0); only guards against rounding, never changes the hull.
    bins_per_edge : float
        Epipolar bins per contour edge (default 1.0), at most 4 per pixel of the view's
        longer side (a small view's few rays do not pay for the bins of a long contour:
        every camera's 128x128 hull of the demo takes 15 % less); a speed setting, results
        do not depend on it.
    ray_step : {1, 2}
        1 (default): every pixel's ray is traced; the depth is exact with respect to the
        silhouettes. 2: the rays of every other row and column are traced first; a pixel
        between them takes the harmonic mean of its traced neighbours' depths where they
        all hit and agree within ``ray_step_tolerance_px`` footprints, is a miss where they
        all miss, and is traced otherwise (the outline and the depth edges). A demo view
        takes 30 % less time (one thread: 47 -> 33 ms); a hole or a sliver of the hull
        narrower than two pixels can be missed.
    rig_far_factor : float
        With automatic bounds from the rig: how far a camera sees the object, in units of
        its distance to the point the rig looks at (default
        :data:`hull.rig.DEFAULT_FAR_FACTOR`).
    ray_step_tolerance_px : float
        With ``ray_step=2``: how far apart, in pixel footprints (depth / focal length), the
        neighbours' depths may be for a pixel between them to be filled (default 8.0: on the
        demo the relit frames' PSNR is the same as with every ray traced, 28.80 against
        28.78 dB; 4.0 traces more of the steep surface near the outline, 2-3 ms more).
    """

    near: float | None = None
    far: float | None = None
    bounds: tuple | None = None
    outside: str = "unknown"
    min_views: int = 2
    subpixel: bool = True
    threshold: float = 0.5
    bounds_margin_px: float = 1.0
    bins_per_edge: float = 1.0
    ray_step: int = 1
    ray_step_tolerance_px: float = 8.0
    rig_far_factor: float = DEFAULT_FAR_FACTOR

    def __post_init__(self):
        if self.outside not in _OUTSIDE:
            raise ValueError(f"outside: expected one of {_OUTSIDE}, got {self.outside!r}")
        if not (isinstance(self.min_views, int | np.integer) and self.min_views >= 1):
            raise ValueError(f"min_views: expected an integer >= 1, got {self.min_views!r}")
        if not 0.0 < float(self.threshold) <= 1.0:
            raise ValueError(f"threshold: expected a value in (0, 1], got {self.threshold!r}")
        for name in ("near", "far"):
            v = getattr(self, name)
            if (
                v is not None
                and not (np.isfinite(v) and v > 0)
                and not (name == "far" and v == np.inf)
            ):
                raise ValueError(f"{name}: expected a positive depth in metres, got {v!r}")
        if self.near is not None and self.far is not None and not self.near < self.far:
            raise ValueError(f"near, far: expected near < far, got {self.near} and {self.far}")
        if self.bounds is not None:
            b = np.asarray(self.bounds, dtype=np.float64)
            if b.shape != (3, 2) or not np.all(np.isfinite(b)) or not np.all(b[:, 0] < b[:, 1]):
                raise ValueError(
                    f"bounds: expected ((xmin, xmax), (ymin, ymax), (zmin, zmax)) with min < max, got {self.bounds!r}"
                )
        if not (np.isfinite(self.rig_far_factor) and self.rig_far_factor > 0):
            raise ValueError(
                f"rig_far_factor: expected a positive number, got {self.rig_far_factor!r}"
            )
        if not self.bounds_margin_px >= 0:
            raise ValueError(f"bounds_margin_px: expected >= 0, got {self.bounds_margin_px!r}")
        if not self.bins_per_edge > 0:
            raise ValueError(f"bins_per_edge: expected > 0, got {self.bins_per_edge!r}")
        if self.ray_step not in (1, 2) or isinstance(self.ray_step, bool):
            raise ValueError(f"ray_step: expected 1 or 2, got {self.ray_step!r}")
        if not (np.isfinite(self.ray_step_tolerance_px) and self.ray_step_tolerance_px >= 0):
            raise ValueError(
                f"ray_step_tolerance_px: expected a finite value >= 0, got {self.ray_step_tolerance_px!r}"
            )


@dataclass(frozen=True)
class HullDepth:
    """The hull's first surface seen by a camera.

    Attributes
    ----------
    depth : (H, W) float32
        Metres along the camera's z; NaN where the ray misses the hull.
    mask : (H, W) bool
        True where the ray hits the hull (``isfinite(depth)``).
    camera : Camera
        The camera the maps belong to.
    starts_inside : (H, W) bool
        True where the ray starts inside the hull (its depth is then the near plane): the
        camera centre lies inside the hull.
    """

    depth: np.ndarray
    mask: np.ndarray
    camera: object
    starts_inside: np.ndarray

    def cropped(self, x0: int, y0: int, width: int, height: int) -> HullDepth:
        """The maps of the sub-image ``[y0:y0+height, x0:x0+width]``, in the camera of that
        sub-image (``camera.cropped``)."""
        part = (slice(y0, y0 + height), slice(x0, x0 + width))
        return HullDepth(
            depth=np.ascontiguousarray(self.depth[part]),
            mask=np.ascontiguousarray(self.mask[part]),
            camera=self.camera.cropped(x0, y0, width, height),
            starts_inside=np.ascontiguousarray(self.starts_inside[part]),
        )


@dataclass(frozen=True, eq=False)
class HullFrame:
    """One frame's silhouettes, prepared for any number of virtual views.

    Made by :func:`prepare_frame`. Besides the prepared arrays it caches the hull depth seen
    by each reference camera (for texture visibility), so keep one per frame.

    Attributes
    ----------
    cameras : tuple of Camera, N
    masks : tuple of (H_i, W_i) float32, the silhouettes as 0..1 values
    cfg : HullConfig
    slots, is_edge, lines : tuple of (S_i, 2) float64, (S_i,) bool, (S_i, 3) float64
        The contour of each silhouette as closed loops (see
        :func:`hull._kernels.contours.chain_loops`), in image coordinates relative to the
        image centre, and each edge's homogeneous line
    fully_seen : (N,) bool, True where the silhouette lies wholly inside its image
    carve_outside : (N,) bool, True where outside the image (and behind the camera) is carved:
        every camera with ``outside="empty"``; with "unknown" and automatic bounds, the cameras
        whose silhouette lies wholly inside their image (they are taken to see all of the object)
    polyhedron : (P, 3) float64 or None, vertices of a convex polyhedron holding the hull
    box : (6,) float64 or None, its bounding box (xmin, xmax, ymin, ymax, zmin, zmax)
    empty : bool, True when the hull is known to be empty
    """

    cameras: tuple
    masks: tuple
    cfg: HullConfig
    slots: tuple
    is_edge: tuple
    lines: tuple
    fully_seen: np.ndarray
    carve_outside: np.ndarray
    polyhedron: np.ndarray | None
    box: np.ndarray | None
    empty: bool
    _cache: dict = field(default_factory=dict, repr=False, compare=False)


# ------------------------------------------------------------------------- validation
def _check_camera(cam, where: str):
    for attr in ("K", "R", "t", "width", "height"):
        if not hasattr(cam, attr):
            raise TypeError(
                f"{where}: expected a Camera (K, R, t, width, height), got {type(cam).__name__}"
            )
    Km = np.asarray(cam.K, dtype=np.float64)
    R = np.asarray(cam.R, dtype=np.float64)
    t = np.asarray(cam.t, dtype=np.float64).reshape(-1)
    if Km.shape != (3, 3) or R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(
            f"{where}: expected K (3, 3), R (3, 3), t (3,), got {Km.shape}, {R.shape}, {t.shape}"
        )
    for name, arr in (("K", Km), ("R", R), ("t", t)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{where}: expected finite {name}, got NaN or Inf in {arr.tolist()}")
    if not (Km[0, 0] > 0 and Km[1, 1] > 0):
        raise ValueError(f"{where}: expected positive focal lengths, got {Km[0, 0]}, {Km[1, 1]}")
    if int(cam.width) <= 0 or int(cam.height) <= 0:
        raise ValueError(f"{where}: expected a positive image size, got {cam.width}x{cam.height}")


def _projection(cam) -> np.ndarray:
    """(3, 4) float64 ``K [R | t]`` (read-only: a :class:`Camera` keeps its own)."""
    if isinstance(cam, Camera):
        return cam.P
    Km = np.asarray(cam.K, dtype=np.float64)
    return Km @ np.hstack(
        [np.asarray(cam.R, np.float64), np.asarray(cam.t, np.float64).reshape(3, 1)]
    )


def _centre(cam) -> np.ndarray:
    """(3,) float64 camera centre ``-R^T t`` (a writable copy: kernels take it)."""
    if isinstance(cam, Camera):
        return cam.center.copy()
    R = np.asarray(cam.R, dtype=np.float64)
    return -R.T @ np.asarray(cam.t, dtype=np.float64).reshape(3)


def _checked_mask(m, where: str, shape: tuple[int, int]) -> np.ndarray:
    arr = np.asarray(m)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise ValueError(f"{where}: expected a 2-D mask of shape {shape}, got shape {arr.shape}")
    if arr.shape != shape:
        raise ValueError(
            f"{where}: expected shape {shape} (height, width) to match its camera, got {arr.shape}"
        )
    if not (
        arr.dtype == np.bool_
        or np.issubdtype(arr.dtype, np.integer)
        or np.issubdtype(arr.dtype, np.floating)
    ):
        raise TypeError(f"{where}: expected a bool, integer or float mask, got dtype {arr.dtype}")
    return arr


_MASK_SCALE = {np.dtype(np.uint8): 1.0 / 255.0, np.dtype(np.uint16): 1.0 / 65535.0}


def _mask_into(arr: np.ndarray, out: np.ndarray, thr: float, where: str) -> np.ndarray:
    """Write a mask as 0..1 float32 values (bool as 0/1, uint8 / 255, uint16 / 65535, other
    integers and floats as given) and return the (4,) int64 box of ``out >= thr``
    (:func:`hull._kernels.masks.unit_mask`; a bool mask of a width that is a multiple of 8,
    :func:`hull._kernels.masks.unit_mask_bool`). A float mask with NaN or Inf raises ValueError
    naming ``where``."""
    if arr.dtype == np.bool_ and arr.shape[1] % 8 == 0 and 0.0 < thr <= 1.0:
        return np.array(K.unit_mask_bool(np.ascontiguousarray(arr), out), np.int64)
    scale = _MASK_SCALE.get(arr.dtype, 1.0)
    i0, i1, j0, j1, n_bad = K.unit_mask(np.ascontiguousarray(arr), scale, thr, out)
    if n_bad:
        raise ValueError(f"{where}: expected finite mask values, got {n_bad} NaN or Inf")
    return np.array([i0, i1, j0, j1], np.int64)


def _check_inputs(cameras, masks):
    """Checked cameras and masks, and room for the masks as 0..1 float32 in one flat array.

    Returns ``cameras`` (tuple), the checked mask arrays (list), their (H_i, W_i) float32
    views into the flat array (not yet written: see :func:`_mask_into`) and the flat
    array's ``(flat, offsets, sizes)``: mask i is ``flat[offsets[i]:][: H_i * W_i]``.
    """
    if isinstance(cameras, np.ndarray) or not isinstance(cameras, Sequence):
        cameras = list(cameras)
    cameras = tuple(cameras)
    if len(cameras) == 0:
        raise ValueError("cameras: expected at least one camera, got none")
    if isinstance(masks, np.ndarray) and masks.ndim == 3:
        masks = list(masks)
    masks = list(masks)
    if len(masks) != len(cameras):
        raise ValueError(
            f"masks: expected {len(cameras)} masks to match {len(cameras)} cameras, got {len(masks)}"
        )
    for i, cam in enumerate(cameras):
        _check_camera(cam, f"cameras[{i}]")
    arrs = [
        _checked_mask(m, f"masks[{i}]", (int(c.height), int(c.width)))
        for i, (m, c) in enumerate(zip(masks, cameras, strict=True))
    ]
    hw = np.array([a.shape for a in arrs], np.int64)
    sizes = hw[:, 0] * hw[:, 1]
    off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    flat = np.empty(int(sizes.sum()), np.float32)
    views = tuple(
        flat[o : o + s].reshape(int(shape[0]), int(shape[1]))
        for o, s, shape in zip(off, sizes, hw, strict=True)
    )
    return cameras, arrs, views, (flat, off, hw)


# --------------------------------------------------------------------- frame preparation
def prepare_frame(cameras, masks, cfg: HullConfig = HullConfig()) -> HullFrame:
    """Prepare one frame's silhouettes for :func:`hull_depth`.

    Parameters
    ----------
    cameras : sequence of N Camera
        The reference cameras (:class:`hull.camera.Camera` or any object with K, R, t, width,
        height).
    masks : sequence of N (H_i, W_i) arrays, or (N, H, W) array
        Silhouettes, 1 (or True, 255) on the object. Soft values are allowed: with
        ``cfg.subpixel`` the boundary is where the interpolated value crosses the threshold.
    cfg : HullConfig

    Returns
    -------
    HullFrame

    Raises
    ------
    ValueError, TypeError
        Counts that do not match, a mask of the wrong size, a camera with NaN.
    """
    cameras, arrs, fmasks, flat_masks = _check_inputs(cameras, masks)
    thr = float(cfg.threshold)
    cells = np.empty(flat_masks[0].size, np.uint8) if cfg.subpixel else None

    slots, is_edge, lines, extents, fully, nonempty = [], [], [], [], [], []
    for sl, ie, ln, bbox, ext, shape in _prepared_masks(arrs, fmasks, flat_masks, cells, thr, cfg):
        i0, i1, j0, j1 = bbox
        slots.append(sl)
        is_edge.append(ie)
        lines.append(ln)
        extents.append(ext)
        ok = bool(i0 <= i1)
        nonempty.append(ok)
        H, W = shape
        fully.append(ok and i0 > 0 and j0 > 0 and i1 < H - 1 and j1 < W - 1)
    fully = np.array(fully, dtype=bool)
    nonempty = np.array(nonempty, dtype=bool)
    empty = False
    if not nonempty.any():
        warnings.warn(
            "masks: every silhouette is empty; the hull is empty", HullWarning, stacklevel=2
        )
        empty = True
    elif cfg.outside == "empty" and not nonempty.all():
        bad = np.flatnonzero(~nonempty).tolist()
        warnings.warn(
            f"masks: silhouettes {bad} are empty and outside='empty' carves everything they see; the hull is empty",
            HullWarning,
            stacklevel=2,
        )
        empty = True
    if cfg.outside == "empty":
        carve = np.ones(len(cameras), bool)
    elif cfg.bounds is None:
        carve = fully.copy()
    else:
        carve = np.zeros(len(cameras), bool)
    poly, box = (None, None)
    if not empty:
        poly, box = _bounding_polyhedron(cameras, extents, carve & nonempty, cfg)
        rig_box = None
        if poly is None and cfg.bounds is None:
            # the cones do not close: bound the hull by the space the rig sees
            rig_box = rig_bounds(cameras, cfg.min_views, cfg.rig_far_factor)
            if rig_box is not None:
                rig_box = rig_box.reshape(3, 2)
                poly, box = _bounding_polyhedron(cameras, extents, carve & nonempty, cfg, rig_box)
        if poly is not None and carve.any() and cfg.outside == "unknown":
            if not len(poly) or _cuts_a_silhouette(
                poly, cameras, slots, nonempty, cfg.bounds_margin_px + 2.0
            ):
                # a camera whose silhouette lies inside its image did not see all of the
                # object (one of several objects left its view; two such cameras that see
                # different ones have cones with nothing in common): none carves outside
                carve[:] = False
                if rig_box is None and cfg.bounds is None:
                    rig_box = rig_bounds(cameras, cfg.min_views, cfg.rig_far_factor)
                    rig_box = None if rig_box is None else rig_box.reshape(3, 2)
                poly, box = _bounding_polyhedron(cameras, extents, carve, cfg, rig_box)
        if poly is None and cfg.bounds is None:
            warnings.warn(
                f"cameras: the silhouettes leave their images and no space is seen by "
                f"{cfg.min_views} cameras; the hull has no bounds (give HullConfig(bounds=...))",
                HullWarning,
                stacklevel=2,
            )
        if poly is not None and len(poly) == 0:
            warnings.warn(
                "masks: the silhouette cones have no common region; the hull is empty",
                HullWarning,
                stacklevel=2,
            )
            empty = True
            poly, box = None, None
    frame = HullFrame(
        cameras=cameras,
        masks=fmasks,
        cfg=cfg,
        slots=tuple(slots),
        is_edge=tuple(is_edge),
        lines=tuple(lines),
        fully_seen=fully,
        carve_outside=carve,
        polyhedron=poly,
        box=box,
        empty=empty,
    )
    frame._cache["flat_masks"] = flat_masks
    if cells is not None:
        frame._cache["flat_cells"] = cells
    return frame


def _prepared_masks(arrs, fmasks, flat_masks, cells, thr: float, cfg: HullConfig):
    """Per camera ``(slots, is_edge, lines, bbox, extents, shape)``: the masks written into
    ``fmasks`` (views of ``flat_masks``, :func:`_check_inputs`) as 0..1 float32, their
    inside cells into the flat ``cells`` (where not None), then contoured
    (:func:`_contour_loops`).

    Masks of one dtype go through :func:`hull._kernels.masks.prepare_masks`, the cameras on
    numba's threads; a mixed set, and any set in a process with one numba thread (a frame
    worker), one camera at a time: the same kernels and results, without the typed lists,
    whose numba code every process compiles anew (uncacheable: 0.4-0.6 s of each worker's
    start) and ``prepare_masks`` itself (2 s of a cold start's compiling). A mask with NaN or
    Inf raises ValueError naming it."""
    flat, off, hw = flat_masks

    def cell_views():
        if cells is None:
            return [np.empty((1, 1), np.uint8) for _ in arrs]  # not written
        return [cells[o : o + h * w].reshape(h, w) for o, (h, w) in zip(off, hw, strict=True)]

    dtypes = {a.dtype for a in arrs}
    if len(dtypes) == 1 and numba.get_num_threads() > 1:
        from numba.typed import List

        dtype = dtypes.pop()
        src = List([np.ascontiguousarray(a) for a in arrs])
        if (hw == hw[0]).all():  # one size: the flat arrays seen as (N, H, W), no lists
            out = flat.reshape(len(arrs), *hw[0])
            cell_out = (
                cells.reshape(len(arrs), *hw[0])
                if cells is not None
                else np.empty((len(arrs), 1, 1), np.uint8)
            )
        else:
            out, cell_out = List(fmasks), List(cell_views())
        contours, n_bad = K.prepare_masks(
            src,
            dtype == np.bool_,
            _MASK_SCALE.get(dtype, 1.0),
            thr,
            cfg.subpixel,
            _MERGE,
            out,
            cell_out,
        )
        for i, bad in enumerate(n_bad):
            if bad:
                raise ValueError(f"masks[{i}]: expected finite mask values, got {bad} NaN or Inf")
        return [
            (sl, ie, ln, tuple(int(b) for b in bbox), ext, fmasks[i].shape)
            for i, (sl, ie, ln, bbox, ext) in enumerate(contours)
        ]
    out = []
    views = cell_views()
    for i, a in enumerate(arrs):
        box = _mask_into(a, fmasks[i], thr, f"masks[{i}]")
        if cells is not None:
            K.inside_cells(fmasks[i], thr, box, views[i])
        out.append(_contour_loops(fmasks[i], thr, cfg.subpixel, box))
    return out


def _contour_loops(mask: np.ndarray, thr: float, subpixel: bool, box: np.ndarray):
    """A silhouette's contour as closed loops in centred image coordinates, with each edge's
    homogeneous line, the silhouette's pixel bounding box (``box``, from
    :func:`_mask_into`), the contour's extents (for the bounding octagon) and the mask's
    shape."""
    sl, ie, ln, bbox, ext = K.contour_loops(mask, thr, subpixel, box, _MERGE)
    return sl, ie, ln, tuple(int(b) for b in bbox), ext, mask.shape


# The contours join the edges of straight runs (:func:`hull._kernels.contours.merge_collinear`);
# the tests switch it off to compare.
_MERGE = True


def _image_centre(shape) -> np.ndarray:
    """(2,) the (x, y) origin of the centred image coordinates the kernels work in."""
    H, W = shape
    return np.array([(W - 1) / 2.0, (H - 1) / 2.0])


def _centred_projection(cam) -> np.ndarray:
    """(3, 4) projection to image coordinates relative to the image centre."""
    P = _projection(cam)
    c = _image_centre((int(cam.height), int(cam.width)))
    return P - np.outer(np.array([c[0], c[1], 0.0]), P[2])


def _octagon_lines(extents: np.ndarray, margin: float) -> np.ndarray:
    """(8, 3) image lines l (l . (u, v, 1) >= 0 inside) of a contour's bounding octagon.

    ``extents`` (4, 2) are the contour's [min, max] along x, y, x + y and x - y in image
    coordinates (from :func:`hull._kernels.contours.contour_loops`), widened by ``margin`` pixels.
    """
    lines = np.empty((8, 3))
    for r, (a, b) in enumerate(((1.0, 0.0), (0.0, 1.0), (1.0, 1.0), (1.0, -1.0))):
        pad = margin * (abs(a) + abs(b))
        lines[2 * r] = (a, b, -(extents[r, 0] - pad))  # a u + b v - lo >= 0
        lines[2 * r + 1] = (-a, -b, extents[r, 1] + pad)  # hi - a u - b v >= 0
    return lines


def _bounding_polyhedron(cameras, extents, use, cfg: HullConfig, bounds=None):
    """Vertices and bounding box of a convex polyhedron holding the hull, or (None, None).

    Cut from the cones of the bounding octagons of the silhouettes of the cameras in ``use``
    (those that carve outside their image), inside ``bounds`` (default ``cfg.bounds``) when
    given.
    """
    bounds = cfg.bounds if bounds is None else bounds
    planes = []
    for i in np.flatnonzero(use):
        P = _projection(cameras[i])
        planes.extend(_octagon_lines(extents[i], cfg.bounds_margin_px) @ P)
        planes.append(P[2].copy())  # in front of the camera
    centres = np.array([_centre(c) for c in cameras])
    if bounds is not None:
        b = np.asarray(bounds, dtype=np.float64)
        box0 = b.reshape(-1).copy()
        given = True
    else:
        if len(planes) == 0:
            return None, None
        mid = centres.mean(axis=0)
        spread = max(float(np.ptp(centres, axis=0).max()), 1e-9) if len(centres) > 1 else 1.0
        half = 1e3 * spread
        box0 = np.array(
            [
                mid[0] - half,
                mid[0] + half,
                mid[1] - half,
                mid[1] + half,
                mid[2] - half,
                mid[2] + half,
            ]
        )
        given = False
    if len(planes) == 0:
        corners = (
            np.array(np.meshgrid(box0[0:2], box0[2:4], box0[4:6], indexing="ij")).reshape(3, -1).T
        )
        return corners, box0
    pl = np.array(planes)
    pl /= np.linalg.norm(pl[:, :3], axis=1, keepdims=True)
    verts = K.clip_polyhedron(box0, pl)
    if len(verts) == 0:
        return verts, None
    if not given:
        size = box0[1] - box0[0]
        lo = box0[0::2]
        hi = box0[1::2]
        on_box = np.any(np.abs(verts - lo) < 1e-6 * size) or np.any(
            np.abs(verts - hi) < 1e-6 * size
        )
        if on_box:
            return None, None  # the cones do not close around the object
    box = np.empty(6)
    ext = float(np.ptp(verts, axis=0).max()) + 1e-12
    box[0::2] = verts.min(axis=0) - 1e-9 * ext
    box[1::2] = verts.max(axis=0) + 1e-9 * ext
    return verts, box


def _cuts_a_silhouette(poly, cameras, slots, nonempty, tol_px: float) -> bool:
    """True where the polyhedron ``poly`` leaves out part of a silhouette: some camera sees
    contour points (``slots``, centred image coordinates) more than ``tol_px`` outside the
    polyhedron's outline in its image, so the cones that made it did not see all of the
    object (:func:`hull._kernels.polyhedra.silhouette_cut`). More than 0.5 % of a contour's points
    (every n-th, about 256 of them) must lie outside: a stray pixel of a real mask does
    not count."""
    scale = float(np.ptp(poly, axis=0).max()) + 1e-12
    P = np.array([_centred_projection(c) for c in cameras])
    counts = np.array([len(np.asarray(s).reshape(-1, 2)) for s in slots], np.int64)
    off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    flat = np.ascontiguousarray(
        np.concatenate([np.asarray(s, np.float64).reshape(-1, 2) for s in slots])
    )
    poly = np.ascontiguousarray(poly, dtype=np.float64)
    return bool(
        K.silhouette_cut(
            poly, P, flat, off, np.asarray(nonempty, bool), 1e-6 * scale, tol_px, 0.005, 256
        )
    )


# ------------------------------------------------------------------------- per view
@functools.lru_cache(maxsize=16)
def _row_order(H: int, block: int = 8) -> np.ndarray:
    """Rows in blocks of ``block`` consecutive rows, the blocks in bit-reversed order: any
    contiguous share of the order spreads over the whole image, and neighbouring rows
    (which read neighbouring epipolar bins) run one after the other."""
    nb = (H + block - 1) // block
    bits = max(1, int(np.ceil(np.log2(max(nb, 2)))))
    idx = np.arange(1 << bits)
    rev = np.zeros_like(idx)
    for b in range(bits):
        rev |= ((idx >> b) & 1) << (bits - 1 - b)
    blocks = rev[rev < nb]
    rows = (blocks[:, None] * block + np.arange(block)[None, :]).ravel()
    return rows[rows < H].astype(np.int64)


def _ray_chunks(H: int) -> int:
    """How many chunks :func:`hull._kernels.ibvh.ibvh_depth` does its ``H`` rows in: one on
    one thread (each chunk allocates its scratch arrays once), else 16 per thread (a share
    of the row order each, handed out as threads come free: two chunks ran 10 % slower)."""
    threads = numba.get_num_threads()
    return 1 if threads == 1 else min(H, 16 * threads)


def _spans(poly: np.ndarray | None, virtual, H: int, W: int) -> np.ndarray:
    """Per row, the inclusive column range whose rays can meet the polyhedron."""
    spans = np.empty((H, 2), np.int64)
    spans[:, 0] = 0
    spans[:, 1] = W - 1
    if poly is None or len(poly) == 0:
        return spans
    R = np.asarray(virtual.R, np.float64)
    t = np.asarray(virtual.t, np.float64).reshape(3)
    pc = poly @ R.T + t
    if not np.all(pc[:, 2] > 1e-9 * np.abs(pc).max()):
        return spans  # the polyhedron reaches behind the virtual camera
    Km = np.asarray(virtual.K, np.float64)
    uv = pc @ Km.T
    u = uv[:, 0] / uv[:, 2]
    v = uv[:, 1] / uv[:, 2]
    pts = np.stack([u, v], axis=1)
    K.polygon_spans(K.convex_hull_2d(np.ascontiguousarray(pts, dtype=np.float64)), H, W, spans)
    return spans


def _flat_masks(frame: HullFrame):
    """The frame's masks as one float32 array of pixels, with offsets and sizes (cached)."""
    if "flat_masks" not in frame._cache:
        hw = np.array([m.shape for m in frame.masks], np.int64)
        off = np.concatenate([[0], np.cumsum(hw[:, 0] * hw[:, 1])[:-1]]).astype(np.int64)
        flat = np.concatenate([m.ravel() for m in frame.masks]).astype(np.float32, copy=False)
        frame._cache["flat_masks"] = (flat, off, hw)
    return frame._cache["flat_masks"]


def _centred_projections(frame: HullFrame) -> np.ndarray:
    """(N, 3, 4) every camera's :func:`_centred_projection` (cached)."""
    if "centred_P" not in frame._cache:
        frame._cache["centred_P"] = np.array([_centred_projection(c) for c in frame.cameras])
    return frame._cache["centred_P"]


def _flat_cells(frame: HullFrame) -> np.ndarray:
    """The frame's :func:`hull._kernels.masks.inside_cells` maps, flat uint8 in the layout of
    :func:`_flat_masks` (made by :func:`prepare_frame`; here where a frame lacks them)."""
    if "flat_cells" not in frame._cache:
        flat, off, hw = _flat_masks(frame)
        cells = np.empty(flat.size, np.uint8)
        thr = float(frame.cfg.threshold)
        for o, (h, w) in zip(off, hw, strict=True):
            m = flat[o : o + h * w].reshape(h, w)
            box = np.array(K.mask_bbox(m, thr), np.int64)
            K.inside_cells(m, thr, box, cells[o : o + h * w].reshape(h, w))
        frame._cache["flat_cells"] = cells
    return frame._cache["flat_cells"]


def _flat_contours(frame: HullFrame):
    """The frame's contours concatenated (cached): slots (S, 2), is_edge (S,), lines (S, 3),
    slot offsets (N + 1,) int64, each contour's mean slot (N, 2) and edge count (N,)."""
    if "flat_contours" not in frame._cache:
        counts = [len(s) for s in frame.slots]
        off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        slots = np.ascontiguousarray(np.concatenate(frame.slots).reshape(-1, 2))
        is_edge = np.ascontiguousarray(np.concatenate(frame.is_edge).astype(bool))
        lines = np.ascontiguousarray(np.concatenate(frame.lines).reshape(-1, 3))
        # per contour, in one call for all cameras: the segments between the starts of the
        # non-empty contours are those contours (the empty ones in between hold nothing)
        counts = np.diff(off)
        full = counts > 0
        means = np.zeros((len(counts), 2))
        edges = np.zeros(len(counts), np.int64)
        if full.any():
            starts = off[:-1][full]
            means[full] = np.add.reduceat(slots, starts, axis=0) / counts[full, None]
            edges[full] = np.add.reduceat(is_edge, starts, dtype=np.int64)
        frame._cache["flat_contours"] = (slots, is_edge, lines, off, means, edges)
    return frame._cache["flat_contours"]


def _view_setup(frame: HullFrame, virtual):
    """Everything :func:`hull._kernels.ibvh.ibvh_depth` needs for one virtual view."""
    cfg = frame.cfg
    H, W = int(virtual.height), int(virtual.width)
    Kv = np.asarray(virtual.K, np.float64)
    Rv = np.asarray(virtual.R, np.float64)
    origin = _centre(virtual)
    dmat = Rv.T @ np.linalg.inv(Kv)
    box = frame.box
    scene = float(np.ptp(box.reshape(3, 2), axis=1).max()) if box is not None else 1.0
    near = cfg.near if cfg.near is not None else 1e-9 * max(scene, 1e-9)
    far = cfg.far if cfg.far is not None else np.inf
    # cameras: epipole e = P [O, 1] and m = P[:, :3] dmat (x, y, 1)
    keep, coincident = [], []
    for i, cam in enumerate(frame.cameras):
        c = _centre(cam)
        if np.linalg.norm(c - origin) <= 1e-9 * max(scene, np.linalg.norm(c), 1e-12):
            coincident.append(i)
        else:
            keep.append(i)
    # order: the camera looking most like the virtual one first (it empties most rays)
    target = 0.5 * (box[0::2] + box[1::2]) if box is not None else None
    view_dir = Rv[2]
    scores = []
    for i in keep:
        cam = frame.cameras[i]
        d = (target - _centre(cam)) if target is not None else np.asarray(cam.R, np.float64)[2]
        n = np.linalg.norm(d)
        scores.append(float(np.dot(d / n, view_dir)) if n > 0 else -2.0)
    keep = [keep[k] for k in np.argsort(-np.asarray(scores), kind="stable")] if keep else []
    return H, W, origin, dmat, near, far, keep, coincident


def _boxes_in_view(box: np.ndarray | None, cams) -> np.ndarray:
    """(n,) bool: the box lies in front of each camera and inside its image."""
    out = np.zeros(len(cams), bool)
    if box is None or not len(cams):
        return out
    corners = np.array(np.meshgrid(box[0:2], box[2:4], box[4:6], indexing="ij")).reshape(3, -1).T
    P = np.array([_projection(cam) for cam in cams])  # (n, 3, 4)
    h = np.einsum("nij,cj->nci", P[:, :, :3], corners) + P[:, None, :, 3]  # (n, 8, 3)
    size = np.array([(int(cam.width), int(cam.height)) for cam in cams], np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[..., :2] / h[..., 2:]
    inside = (uv > -0.5) & (uv < size[:, None, :] - 0.5)
    out[:] = np.all(h[..., 2] > 0, axis=1) & np.all(inside, axis=(1, 2))
    return out


def hull_depth(frame: HullFrame, virtual) -> HullDepth:
    """Depth of the visual hull's first surface seen by a virtual camera.

    Parameters
    ----------
    frame : HullFrame
        From :func:`prepare_frame`.
    virtual : Camera
        The virtual camera (any size and intrinsics).

    Returns
    -------
    HullDepth
        ``depth`` (H, W) float32 metres along the virtual camera's z (NaN off the hull),
        ``mask`` (H, W) bool, ``starts_inside`` (H, W) bool.

    Warns
    -----
    HullWarning
        When the hull is empty, or when the virtual camera sits inside the hull (the rays
        that start inside get the near depth).
    """
    if not isinstance(frame, HullFrame):
        raise TypeError(
            f"frame: expected a HullFrame from prepare_frame(), got {type(frame).__name__}"
        )
    _check_camera(virtual, "virtual")
    H, W = int(virtual.height), int(virtual.width)
    if frame.empty:
        warnings.warn("the hull is empty: every depth is NaN", HullWarning, stacklevel=2)
        return _empty_depth(virtual)
    depth, starts = _run_kernel(frame, virtual)
    mask = np.isfinite(depth)
    if starts.any():
        warnings.warn(
            f"virtual: the camera centre lies inside the visual hull; {int(starts.sum())} of {H * W} rays start inside and get the near depth",
            HullWarning,
            stacklevel=2,
        )
    return HullDepth(depth=depth, mask=mask, camera=virtual, starts_inside=starts)


def _empty_depth(virtual) -> HullDepth:
    H, W = int(virtual.height), int(virtual.width)
    return HullDepth(
        depth=np.full((H, W), np.nan, np.float32),
        mask=np.zeros((H, W), bool),
        camera=virtual,
        starts_inside=np.zeros((H, W), bool),
    )


# Where every camera sees the whole bounding box, a camera cuts a ray only where the ray's
# first candidate point lies outside its silhouette (:func:`hull._kernels.ibvh.ibvh_depth`, the
# same depths); the tests switch it off to compare.
_LAZY = True


def _run_kernel(frame: HullFrame, virtual):
    """(depth, starts_inside) of ``virtual``: every ray traced, or with ``cfg.ray_step == 2``
    the grid of every other row and column first, then the pixels between that
    :func:`hull._kernels.ibvh.fill_between_rays` cannot fill."""
    cfg = frame.cfg
    trace = _tracer(frame, virtual)
    if cfg.ray_step == 1:
        return trace(None)
    H, W = int(virtual.height), int(virtual.width)
    grid = np.zeros((H, W), bool)
    grid[::2, ::2] = True
    depth, starts = trace(grid)
    focal = 0.5 * (abs(float(virtual.K[0, 0])) + abs(float(virtual.K[1, 1])))
    exact = np.empty((H, W), bool)
    if K.fill_between_rays(depth, starts, cfg.ray_step_tolerance_px / focal, exact):
        d2, s2 = trace(exact)
        np.copyto(depth, d2, where=exact)
        np.copyto(starts, s2, where=exact)
    return depth, starts


def _tracer(frame: HullFrame, virtual):
    """A function ``trace(subset)`` -> (depth, starts_inside) of ``virtual``'s rays: all of
    them (``subset`` None) or those where the (H, W) bool ``subset`` is True (NaN and False
    elsewhere). The bins and camera arrays are made once for every call."""
    cfg = frame.cfg
    H, W, origin, dmat, near, far, keep, coincident = _view_setup(frame, virtual)
    thr = float(cfg.threshold)
    model = K.MODEL_LINEAR if cfg.subpixel else K.MODEL_PIXEL
    unknown_all = ~frame.carve_outside
    # cameras whose centre is the virtual one's: each ray is wholly inside or outside
    extra = np.zeros((0, 0), np.int32)
    pre = np.zeros((0, 0), bool)
    if coincident:
        extra = np.zeros((H, W), np.int32)
        pre = np.ones((H, W), bool)
        flat, all_off, all_hw = _flat_masks(frame)
        for i in coincident:
            cam = frame.cameras[i]
            Hc, Wc = frame.masks[i].shape
            cx, cy = _image_centre((Hc, Wc))
            rect = np.array([-0.5 - cx, Wc - 0.5 - cx, -0.5 - cy, Hc - 0.5 - cy])
            K.coincident_lookup(
                _centred_projection(cam)[:, :3] @ dmat,
                flat,
                int(all_off[i]),
                int(Hc),
                int(Wc),
                model,
                thr,
                rect,
                bool(unknown_all[i]),
                pre,
                extra,
            )
    n = len(keep)
    slots, is_edge, lines, slot_off, slot_means, edge_counts = _flat_contours(frame)
    P = _centred_projections(frame)[keep]  # (n, 3, 4)
    e = P @ np.append(origin, 1.0)
    h = P[:, :, :3] @ dmat
    # a common positive scale per camera keeps the numbers near 1 (the signs carry the
    # meaning)
    sc = 1.0 / np.maximum(np.abs(e).max(axis=1), np.abs(h).max(axis=(1, 2)))
    cam_e = e * sc[:, None]
    cam_h = h * sc[:, None, None]
    # the pencil's reference direction: from the epipole toward the contour's centre
    g = slot_means[keep] * cam_e[:, 2:] - cam_e[:, :2]
    gn = np.linalg.norm(g, axis=1)
    ok = gn > 1e-300
    cam_ref = np.where(ok[:, None], g / np.where(ok, gn, 1.0)[:, None], np.array([1.0, 0.0]))
    cam_nbins = np.clip((cfg.bins_per_edge * edge_counts[keep]).astype(np.int64), 16, None)
    cam_nbins = np.minimum(cam_nbins, max(16, 4 * max(H, W)))
    hw = np.array([frame.masks[i].shape for i in keep], np.float64).reshape(n, 2)
    cx = (hw[:, 1] - 1) / 2.0
    cy = (hw[:, 0] - 1) / 2.0
    cam_rect = np.stack([-0.5 - cx, hw[:, 1] - 0.5 - cx, -0.5 - cy, hw[:, 0] - 0.5 - cy], axis=1)
    cam_full = np.zeros(n, bool)
    cam_full[:] = _boxes_in_view(frame.box, [frame.cameras[i] for i in keep])
    recs = np.zeros((len(slots), 10), np.float32)
    cam_pmin, cam_scale, bin_off, bin_start, bin_items, bin_dir, item_r, max_items = (
        K.build_all_bins(
            slots,
            is_edge,
            lines,
            slot_off,
            np.asarray(keep, np.int64),
            cam_e,
            cam_ref,
            cam_nbins,
            recs,
        )
    )
    masks, all_off, all_hw = _flat_masks(frame)
    cells = _flat_cells(frame) if model == K.MODEL_LINEAR else np.zeros(1, np.uint8)
    mask_hw = np.ascontiguousarray(all_hw[keep]) if n else np.zeros((0, 2), np.int64)
    mask_off = np.ascontiguousarray(all_off[keep]) if n else np.zeros(0, np.int64)
    spans = _spans(frame.polyhedron, virtual, H, W)
    box = frame.box if frame.box is not None else np.zeros(6)
    unknown = np.ascontiguousarray(unknown_all[keep]) if n else np.zeros(0, bool)
    min_views = int(cfg.min_views) if cfg.outside == "unknown" else 1
    rows = _row_order(H)

    def trace(subset):
        ok = pre
        if subset is not None:
            ok = subset & pre if pre.size else subset
        depth = np.empty((H, W), np.float32)
        starts_inside = np.empty((H, W), bool)
        K.ibvh_depth(
            H,
            W,
            origin,
            dmat,
            rows,
            spans,
            box,
            frame.box is not None,
            float(near),
            float(far),
            cam_h,
            cam_e,
            cam_ref,
            cam_rect,
            cam_full,
            unknown,
            cam_pmin,
            cam_scale,
            cam_nbins,
            bin_off,
            bin_start,
            bin_items,
            bin_dir,
            item_r,
            recs,
            max_items,
            masks,
            cells,
            mask_off,
            mask_hw,
            model,
            thr,
            _LAZY and model == K.MODEL_LINEAR,
            extra,
            ok,
            min_views,
            depth,
            starts_inside,
            _ray_chunks(H),
        )
        return depth, starts_inside

    return trace


# ------------------------------------------------------------------ voxels and meshes
@dataclass(frozen=True)
class VoxelGrid:
    """Values of the hull on a regular grid of points.

    Attributes
    ----------
    values : (nx, ny, nz) float32
        Occupancy (1 inside, 0 out) or, for a smooth grid, a field whose zero level is the
        hull's surface (positive inside).
    lo : (3,) float64, world position of grid point (0, 0, 0), metres
    step : (3,) float64, grid spacing along x, y, z, metres
    """

    values: np.ndarray
    lo: np.ndarray
    step: np.ndarray


@dataclass(frozen=True)
class HullMesh:
    """A triangle mesh of the visual hull.

    Attributes
    ----------
    vertices : (V, 3) float32, world positions, metres
    faces : (F, 3) int32, vertex indices, counter-clockwise seen from outside
    """

    vertices: np.ndarray
    faces: np.ndarray


def carve_voxels(frame: HullFrame, voxel_size: float, *, smooth: bool = False) -> VoxelGrid:
    """Voxel carving of the frame's hull inside its bounding box (the classic method).

    Parameters
    ----------
    frame : HullFrame
    voxel_size : float
        Grid spacing, metres.
    smooth : bool
        False: binary occupancy with nearest-pixel silhouette lookups. True: a field whose
        zero level is the hull surface (interpolated masks), for :func:`hull_mesh`.

    Returns
    -------
    VoxelGrid
    """
    if not isinstance(frame, HullFrame):
        raise TypeError(
            f"frame: expected a HullFrame from prepare_frame(), got {type(frame).__name__}"
        )
    if frame.box is None:
        raise ValueError(
            "frame: the hull has no bounding box (the silhouette cones do not close); give HullConfig(bounds=...)"
        )
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size: expected a positive length in metres, got {voxel_size!r}")
    box = frame.box
    lo = box[0::2].astype(np.float64)
    size = box[1::2] - lo
    shape = np.maximum(np.ceil(size / voxel_size).astype(np.int64) + 1, 2)
    if int(np.prod(shape)) > 400_000_000:
        raise ValueError(
            f"voxel_size: {voxel_size} m gives a grid of {shape.tolist()} points; expected at most 4e8"
        )
    step = size / (shape - 1)
    cam_p = np.array([_projection(c) for c in frame.cameras])
    masks, off, hw = _flat_masks(frame)
    out = np.empty(tuple(int(s) for s in shape), np.float32)
    cfg = frame.cfg
    K.carve_grid(
        lo,
        step,
        shape,
        cam_p,
        masks,
        off,
        hw,
        frame.carve_outside.copy(),
        float(cfg.threshold),
        int(cfg.min_views) if cfg.outside == "unknown" else 1,
        bool(smooth),
        out,
    )
    return VoxelGrid(values=out, lo=lo, step=step)


def render_voxels(grid: VoxelGrid, virtual) -> np.ndarray:
    """(H, W) float32 depth of the first occupied voxel along each pixel ray (NaN: none).

    The carving baseline's renderer: a 3-D DDA through the grid's cells. Cell (i, j, k) is
    the box centred on its grid point, ``lo + [i - 1/2, i + 1/2) * step``, occupied when
    ``values[i, j, k] > 0``; the depth is where the ray enters it.
    """
    _check_camera(virtual, "virtual")
    H, W = int(virtual.height), int(virtual.width)
    dmat = np.asarray(virtual.R, np.float64).T @ np.linalg.inv(np.asarray(virtual.K, np.float64))
    depth = np.empty((H, W), np.float32)
    corner = np.asarray(grid.lo, np.float64) - 0.5 * np.asarray(grid.step, np.float64)
    K.march_grid(H, W, _centre(virtual), dmat, corner, grid.step, grid.values, depth)
    return depth


def hull_mesh(frame: HullFrame, voxel_size: float) -> HullMesh:
    """A closed triangle mesh of the visual hull, for shadow rays and previews.

    The hull's smooth field (:func:`carve_voxels` with ``smooth=True``) is contoured at zero
    with VTK's marching cubes (through pyvista), so the surface follows the silhouettes'
    sub-pixel boundaries to within a fraction of ``voxel_size``.

    Parameters
    ----------
    frame : HullFrame
    voxel_size : float, metres

    Returns
    -------
    HullMesh (no faces when the hull is empty)
    """
    if frame.empty:
        return HullMesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))
    grid = carve_voxels(frame, voxel_size, smooth=True)
    import pyvista as pv

    vals = np.pad(grid.values, 1, constant_values=-0.5)  # closes the surface at the box
    img = pv.ImageData(
        dimensions=vals.shape, spacing=tuple(grid.step), origin=tuple(grid.lo - grid.step)
    )
    img.point_data["f"] = vals.ravel(order="F")
    surf = img.contour([0.0], scalars="f").triangulate()
    if surf.n_cells == 0:
        return HullMesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))
    faces = np.asarray(surf.faces).reshape(-1, 4)[:, 1:].astype(np.int32)
    verts = np.asarray(surf.points, np.float32)
    # orient counter-clockwise seen from outside: the field grows inward
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    c = tri.mean(axis=1)
    probe = c + 0.25 * float(grid.step.min()) * n / np.maximum(
        np.linalg.norm(n, axis=1, keepdims=True), 1e-30
    )
    inside = _sample_grid(grid, probe) > 0
    if inside.mean() > 0.5:
        faces = faces[:, ::-1].copy()
    return HullMesh(vertices=verts, faces=faces)


def _sample_grid(grid: VoxelGrid, pts: np.ndarray) -> np.ndarray:
    """Trilinear sample of a grid's values at world points (clamped at the grid's edge)."""
    f = (pts - grid.lo) / grid.step
    n = np.array(grid.values.shape)
    i0 = np.clip(np.floor(f).astype(np.int64), 0, n - 2)
    t = np.clip(f - i0, 0.0, 1.0)
    out = np.zeros(len(pts))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = (
                    (t[:, 0] if dx else 1 - t[:, 0])
                    * (t[:, 1] if dy else 1 - t[:, 1])
                    * (t[:, 2] if dz else 1 - t[:, 2])
                )
                out += w * grid.values[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
    return out
