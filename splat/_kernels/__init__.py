"""Numba kernels of the splat package: plain arrays in and out, no dataclasses, no I/O.

Every kernel has a slow, readable numpy twin in ``splat/_reference.py``; the tests compare
them. Conventions: OpenCV camera (x right, y down, z forward), pixel centres at integer
coordinates, depth in metres along +z, ``kinv`` the inverse intrinsic matrix, so the camera
ray of pixel (row i, column j) with z = 1 is ``(kinv00 j + kinv01 i + kinv02, kinv11 i + kinv12, 1)``.

Callers use the names below (``from . import _kernels``, ``_kernels.symmetric_bilateral(...)``);
each kernel lives, with the constants it uses, in its stage's module:

- :mod:`._common` — the fast-math flags ``_FM``, :func:`row_offsets` and ``_any_tangent``
  (shared by surfels, simplify and the renderer).
- :mod:`.lowpass` — depth checks (:func:`depth_stats`), masked median, symmetric bilateral.
- :mod:`.normals` — normals from depth (``METHOD_*``, :func:`normals_grid`) and their
  symmetric 3x3 mean.
- :mod:`.footprint` — the pixel-footprint ellipse and radius (:func:`_pixel_ellipse`,
  :func:`_pixel_radius`) of the surfel, contour and simplify kernels.
- :mod:`.surfels` — the surfel grid (:func:`surfels_grid`) and its checks.
- :mod:`.contour` — contour pixels and contour surfels (:func:`contour_codes`,
  :func:`contour_grid`, :func:`_contour_surfel`).
- :mod:`.simplify` — quadtree block statistics (``_NSTAT`` per block) and merged surfels.
- :mod:`.raster` — splat setup (``_NG`` per surfel), row bands, disc and EWA rasterisers.
- :mod:`.resolve` — the raster buffers resolved to compact attributes; the image filled,
  scattered and faded.

Numba freezes a kernel's globals from its own module's namespace: every module imports each
name its kernels use, and a kernel is registered (:data:`hullsplat.jit.KERNELS`) and cached
under its module's name, e.g. ``hullsplat.splat._kernels.lowpass.symmetric_bilateral``.
"""

from __future__ import annotations

from ._common import row_offsets
from .contour import _contour_surfel, _limb_depth, contour_codes, contour_grid
from .footprint import _pixel_ellipse, _pixel_radius
from .lowpass import depth_stats, masked_median_at, symmetric_bilateral
from .normals import (
    METHOD_ANGLE,
    METHOD_CROSS,
    METHOD_HEIGHT,
    _pick,
    normals_grid,
    symmetric_normal_mean,
)
from .raster import _NG, bin_rows, raster_disc, raster_ewa, splat_setup
from .resolve import (
    fade_outline,
    fill_uncovered,
    resolve_disc,
    resolve_ewa,
    row_offsets_acc,
    row_offsets_ids,
    scatter_shaded,
)
from .simplify import (
    _NSTAT,
    compact_segments,
    finite_errors,
    simplify_emit,
    simplify_level1,
    simplify_parent,
)
from .surfels import count_bad_surfels, surfels_grid

__all__ = [
    "bin_rows",
    "compact_segments",
    "contour_codes",
    "contour_grid",
    "_contour_surfel",
    "count_bad_surfels",
    "depth_stats",
    "fade_outline",
    "fill_uncovered",
    "finite_errors",
    "_limb_depth",
    "masked_median_at",
    "METHOD_ANGLE",
    "METHOD_CROSS",
    "METHOD_HEIGHT",
    "_NG",
    "normals_grid",
    "_NSTAT",
    "_pick",
    "_pixel_ellipse",
    "_pixel_radius",
    "raster_disc",
    "raster_ewa",
    "resolve_disc",
    "resolve_ewa",
    "row_offsets",
    "row_offsets_acc",
    "row_offsets_ids",
    "scatter_shaded",
    "simplify_emit",
    "simplify_level1",
    "simplify_parent",
    "splat_setup",
    "surfels_grid",
    "symmetric_bilateral",
    "symmetric_normal_mean",
]
