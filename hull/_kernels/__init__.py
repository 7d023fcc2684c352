"""numba kernels of the visual hull and its texture (plain arrays in and out), by stage.

Callers use the names below (``from . import _kernels as K``, ``K.ibvh_depth(...)``); each
kernel lives in its stage's module:

- :mod:`._common` — helpers several stages share: the float32 threshold, the silhouette's
  box (:func:`mask_bbox`), the bilinear colour read and the ray-angle penalty.
- :mod:`.masks` — silhouette preparation: :func:`unit_mask`, :func:`unit_mask_bool`,
  :func:`inside_cells`, :func:`prepare_masks`.
- :mod:`.contours` — contour tracing (pixel and linear models) and contour loops:
  :func:`contour_pixel`, :func:`contour_linear`, :func:`chain_loops`,
  :func:`merge_collinear`, :func:`contour_loops`.
- :mod:`.bins` — epipolar bins of the contour edges: :func:`build_bins`,
  :func:`build_all_bins`.
- :mod:`.ibvh` — the image-based visual hull's ray kernel :func:`ibvh_depth`, its interval
  lists and silhouette reads, :func:`coincident_lookup`, :func:`fill_between_rays`.
- :mod:`.polyhedra` — the bounding polyhedron: :func:`clip_polyhedron`,
  :func:`convex_hull_2d`, :func:`polygon_spans`, :func:`silhouette_cut`.
- :mod:`.texture` — texture blending and the visibility z-buffers: :func:`blend_texture`,
  :func:`pool_visibility`, :func:`zbuffer_view`, :func:`zbuffer_points`.
- :mod:`.grid` — the voxel grid baseline: :func:`carve_grid`, :func:`march_grid`.
- :mod:`.photo` — photo-consistency carving of the outline: :func:`photo_carve`.
- :mod:`.refine` — photo-consistency costs along the rays inside the hull: :func:`sweep_costs`.
- :mod:`.srgb` — sRGB encoding: :func:`srgb8_encode`, :func:`srgb_display`.

Every kernel here has a slow, obviously-correct twin in :mod:`hull._reference`; the tests
compare the two. Nothing here validates input, logs, or knows about dataclasses: the stage
functions in :mod:`hull.visual_hull` and :mod:`hull.texture` do that.

Silhouette models (``model`` argument)
--------------------------------------
0 ``pixel``
    A point (u, v) is inside when the pixel it falls in, ``mask[floor(v + .5), floor(u + .5)]``,
    is at or above the threshold: the silhouette is a union of pixel squares.
1 ``linear``
    The mask is interpolated linearly over triangles (each cell between four pixel centres is
    cut along its down-right diagonal) and a point is inside where the interpolated value is
    at or above the threshold: the boundary is a polygon through sub-pixel crossing positions.

Both models treat the pixels beyond the image as outside (value 0), so every silhouette is
bounded by closed contours inside the rectangle ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.

Contours are sets of oriented edges with the inside on the left: for an edge a -> b and an
inside point x, ``cross(b - a, x - a) > 0`` with ``cross(p, q) = p_x q_y - p_y q_x`` in image
coordinates (x right, y down).

Numba freezes a kernel's globals from its own module's namespace: every module imports each
name its kernels use, and a kernel is registered (:data:`hullsplat.jit.KERNELS`) and cached
under its module's name, e.g. ``hullsplat.hull._kernels.ibvh.ibvh_depth``.
"""

from __future__ import annotations

from ._common import mask_bbox
from .bins import build_all_bins, build_bins
from .contours import (
    chain_loops,
    contour_linear,
    contour_linear_in,
    contour_loops,
    contour_pixel,
    contour_pixel_in,
    merge_collinear,
)
from .grid import carve_grid, march_grid
from .ibvh import (
    MAX_INTERVALS,
    MODEL_LINEAR,
    MODEL_PIXEL,
    coincident_lookup,
    fill_between_rays,
    ibvh_depth,
)
from .masks import inside_cells, prepare_masks, unit_mask, unit_mask_bool
from .photo import photo_carve
from .polyhedra import clip_polyhedron, convex_hull_2d, polygon_spans, silhouette_cut
from .refine import sweep_costs
from .srgb import SRGB_TABLE_STEPS, srgb8_encode, srgb_display
from .texture import blend_texture, pool_visibility, zbuffer_points, zbuffer_view

__all__ = [
    "MAX_INTERVALS",
    "MODEL_LINEAR",
    "MODEL_PIXEL",
    "SRGB_TABLE_STEPS",
    "blend_texture",
    "build_all_bins",
    "build_bins",
    "carve_grid",
    "chain_loops",
    "clip_polyhedron",
    "coincident_lookup",
    "contour_linear",
    "contour_linear_in",
    "contour_loops",
    "contour_pixel",
    "contour_pixel_in",
    "convex_hull_2d",
    "fill_between_rays",
    "ibvh_depth",
    "inside_cells",
    "march_grid",
    "mask_bbox",
    "merge_collinear",
    "photo_carve",
    "polygon_spans",
    "pool_visibility",
    "prepare_masks",
    "silhouette_cut",
    "srgb8_encode",
    "sweep_costs",
    "srgb_display",
    "unit_mask",
    "unit_mask_bool",
    "zbuffer_points",
    "zbuffer_view",
]
