"""Numba kernels of the lighting package (plain arrays in and out), one module per stage.

Every kernel here has a slow numpy twin in ``lighting/_reference.py``; the tests compare them.
Callers use the names below (``from . import _kernels``, ``_kernels.shade_points(...)``); each
kernel lives in its stage's module:

- :mod:`._common` — the fast-math flags ``_FM``, the bit-cast and MXCSR intrinsics, the
  vectorisable ``log2``/``exp2`` and Phong powers (shared by glossy and shading).
- :mod:`.glossy` — the glossy residual's octahedral maps: prefilter and lookup.
- :mod:`.shading` — :func:`shade_points`, :func:`shade_points_visible`, :func:`pad_lights`.
- :mod:`.shadows` — :func:`shadow_rays`, :func:`disc_polygons`.
- :mod:`.sampling` — median cut, per-cell sums of ball-frame pixels.
- :mod:`.hybrid` — the fast hybrid: moments, threshold split, moment cut.
- :mod:`.detect` — finding the ball: detection gray, ring luminance, Hough centre votes.
- :mod:`.circle_fit` — the ball's circle: edge candidates, MSAC consensus, fits.

Shading layout (:func:`shade_points`): points are processed in chunks of ``_CHUNK``; each
chunk's normals and mirrored view vectors are transposed into small structure-of-arrays
buffers that stay in L1, then the lights are walked four at a time while the innermost loop
runs over the chunk's points (so the compiler vectorises across points and every light's
numbers are broadcast once per chunk). The Phong power ``max(0, r.v)^n`` of an integer
exponent is a branch-free square-and-multiply ladder; other exponents use ``exp2(n log2 x)``
with polynomial ``exp2``/``log2`` that vectorise (the process has no vector math library).
Denormals are flushed to zero inside the kernel (x86 MXCSR, restored per chunk), because a
ladder that squares small numbers would otherwise run into microcode assists.

The optional glossy residual (``lighting.lights.GlossyResidual``) is one bilinear lookup per
point in an octahedral map at the mirrored view vector (bent toward the normal), times the
horizon fraction, both read from tables by ``n . v``; it costs nothing when absent
(``use_glossy`` False).

Numba freezes a kernel's globals from its own module's namespace: every module imports each
name its kernels use, and a kernel is registered (:data:`hullsplat.jit.KERNELS`) and cached
under its module's name, e.g. ``hullsplat.lighting._kernels.shading.shade_points``.
"""

from __future__ import annotations

from ._common import LADDER_MAX
from .circle_fit import circle_consensus_msac, edge_candidates
from .detect import (
    detection_gray_hdr,
    hough_centre_votes,
    ring_luminance_f32,
    ring_luminance_u8,
)
from .glossy import glossy_prefilter, glossy_prefilter_serial
from .hybrid import (
    accumulate_moments_f32,
    accumulate_moments_u8,
    moment_cut_regions,
    split_region_sums,
)
from .sampling import (
    accumulate_cells_f32,
    accumulate_cells_u8,
    accumulate_pixels_f32,
    accumulate_pixels_u8,
    median_cut_regions,
)
from .shading import pad_lights, shade_points, shade_points_visible
from .shadows import disc_polygons, shadow_rays

__all__ = [
    "LADDER_MAX",
    "accumulate_cells_f32",
    "accumulate_cells_u8",
    "accumulate_moments_f32",
    "accumulate_moments_u8",
    "accumulate_pixels_f32",
    "accumulate_pixels_u8",
    "circle_consensus_msac",
    "detection_gray_hdr",
    "disc_polygons",
    "edge_candidates",
    "glossy_prefilter",
    "glossy_prefilter_serial",
    "hough_centre_votes",
    "median_cut_regions",
    "moment_cut_regions",
    "pad_lights",
    "ring_luminance_f32",
    "ring_luminance_u8",
    "shade_points",
    "shade_points_visible",
    "shadow_rays",
    "split_region_sums",
]
