"""Small pieces shared by several stages' kernels: the fast-math flags ``_FM``, a unit tangent
of a normal (:func:`_any_tangent`, for the surfels of the simplifier and the renderer's setup)
and the row offsets of a mask's valid pixels (:func:`row_offsets`, for the surfel and the
simplified surfel grids).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

# Fast-math flags without nnan/ninf, so that NaN tests keep working inside the kernels.
_FM = {"contract", "arcp", "nsz", "afn", "reassoc"}


@kernel(inline="always", fastmath=_FM)
def _any_tangent(nx, ny, nz):
    """A unit vector perpendicular to the unit vector n: ``e_x x n``, or ``e_y x n`` where n
    is near the x axis."""
    if abs(nx) < 0.9:
        ux, uy, uz = 0.0, -nz, ny
    else:
        ux, uy, uz = nz, 0.0, -nx
    il = 1.0 / math.sqrt(ux * ux + uy * uy + uz * uz)
    return ux * il, uy * il, uz * il


@kernel
def _row_offsets(mask):
    h = mask.shape[0]
    counts = np.zeros(h + 1, np.int64)
    for i in prange(h):
        c = 0
        for j in range(mask.shape[1]):
            if mask[i, j]:
                c += 1
        counts[i + 1] = c
    for i in range(h):
        counts[i + 1] += counts[i]
    return counts


@kernel
def row_offsets(mask):
    """(H + 1,) int64 — start of each row's valid pixels in row-major order of ``mask``."""
    return _row_offsets(mask)
