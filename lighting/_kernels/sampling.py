"""Light sampling for ``lighting.sampling``: Debevec's median cut of a lat-long energy map on a
summed-area table (:func:`median_cut_regions`), and the per-cell weighted sums of ball-frame
pixels that LL / CA sampling reads straight from the probe image (``accumulate_cells_*`` in
parallel over cells, ``accumulate_pixels_*`` on one thread in image order; 8-bit sRGB and
linear float32 frames).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel

# ---------------------------------------------------------------------------------------------
# Median cut (Debevec 2005) on a summed-area table.


@kernel
def _sat_sum(sat, r0, r1, c0, c1):
    """Sum of the cells [r0, r1) x [c0, c1) from an (H+1, W+1) summed-area table."""
    return sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]


@kernel
def _best_cut(sat, r0, r1, c0, c1, along_rows):
    """The cut index that halves the region's energy (rows or columns); -1 if unsplittable."""
    if along_rows:
        lo, hi = r0, r1
    else:
        lo, hi = c0, c1
    if hi - lo < 2:
        return -1
    total = _sat_sum(sat, r0, r1, c0, c1)
    best = lo + 1
    best_err = np.inf
    for s in range(lo + 1, hi):
        if along_rows:
            left = _sat_sum(sat, r0, s, c0, c1)
        else:
            left = _sat_sum(sat, r0, r1, c0, s)
        err = abs(2.0 * left - total)
        if err < best_err:
            best_err = err
            best = s
    return best


@kernel
def median_cut_regions(energy, k, row_sin, by_extent):
    """Partition a lat-long energy map into ``k`` rectangles by median cuts.

    Parameters
    ----------
    energy : (H, W) float64
        Luminance x solid angle per texel (>= 0).
    k : int
        Number of regions wanted (1 <= k <= H W).
    row_sin : (H,) float64
        sin(theta) of each row's centre (a region's width in radians is scaled by it).
    by_extent : bool
        Split next the region with the largest energy x (angular extent)^2 (what a point
        light's irradiance error grows with); False: the largest energy.

    Returns
    -------
    regions : (k, 4) int64
        Rows [r0, r1) and columns [c0, c1) of every region; fewer rows when a map cannot
        be split further (all regions single texels).

    Each split cuts the region across its longer side (height in radians against width in
    radians times sin(theta) at its middle row) where the energy on both sides is closest
    to equal, as in Debevec's median cut.
    """
    h, w = energy.shape
    sat = np.zeros((h + 1, w + 1))
    for i in range(h):
        run = 0.0
        for j in range(w):
            run += energy[i, j]
            sat[i + 1, j + 1] = sat[i, j + 1] + run
    regions = np.zeros((k, 4), np.int64)
    prio = np.zeros(k)
    regions[0, 0] = 0
    regions[0, 1] = h
    regions[0, 2] = 0
    regions[0, 3] = w
    dtheta = np.pi / h
    dphi = 2 * np.pi / w
    n = 1
    prio[0] = _region_priority(sat, 0, h, 0, w, row_sin, dtheta, dphi, by_extent)
    while n < k:
        best = -1
        best_p = -1.0
        for q in range(n):
            if prio[q] > best_p:
                best_p = prio[q]
                best = q
        if best < 0:
            break
        r0, r1, c0, c1 = regions[best, 0], regions[best, 1], regions[best, 2], regions[best, 3]
        height = (r1 - r0) * dtheta
        width = (c1 - c0) * dphi * row_sin[(r0 + r1 - 1) // 2]
        along_rows = height >= width
        s = _best_cut(sat, r0, r1, c0, c1, along_rows)
        if s < 0:
            along_rows = not along_rows
            s = _best_cut(sat, r0, r1, c0, c1, along_rows)
        if s < 0:
            prio[best] = -1.0  # a single texel
            continue
        if along_rows:
            regions[best, 1] = s
            regions[n, 0] = s
            regions[n, 1] = r1
            regions[n, 2] = c0
            regions[n, 3] = c1
        else:
            regions[best, 3] = s
            regions[n, 0] = r0
            regions[n, 1] = r1
            regions[n, 2] = s
            regions[n, 3] = c1
        for q in (best, n):
            prio[q] = _region_priority(
                sat,
                regions[q, 0],
                regions[q, 1],
                regions[q, 2],
                regions[q, 3],
                row_sin,
                dtheta,
                dphi,
                by_extent,
            )
        n += 1
    return regions[:n]


@kernel
def _region_priority(sat, r0, r1, c0, c1, row_sin, dtheta, dphi, by_extent):
    if r1 - r0 < 2 and c1 - c0 < 2:
        return -1.0
    e = _sat_sum(sat, r0, r1, c0, c1)
    if not by_extent:
        return e
    height = (r1 - r0) * dtheta
    width = (c1 - c0) * dphi * row_sin[(r0 + r1 - 1) // 2]
    return e * (height * height + width * width) + 1e-300


# ---------------------------------------------------------------------------------------------
# Ball frames: per-pixel cell sums (LL / CA sampling straight from the probe image).


@kernel(parallel=True)
def accumulate_cells_u8(frame, pix, start, weight, lut, clip_level):
    """Weighted sums of linear radiance per cell from an 8-bit sRGB frame.

    Parameters
    ----------
    frame : (H, W, 3) uint8
    pix : (P,) int64
        Flat pixel indices (row * W + col), grouped by cell: cell ``c`` holds
        ``pix[start[c]:start[c + 1]]``.
    start : (n_cells + 1,) int64
        Where each cell's pixels begin in ``pix`` (and ``weight``).
    weight : (P,) float32
        Weight of each pixel (its solid angle).
    lut : (256,) float32
        sRGB code -> linear value.
    clip_level : int
        Codes at or above it count as clipped.

    Returns
    -------
    sums : (n_cells, 3) float64
        Each cell's sum runs over its pixels in the order given (a cell's sum does not
        depend on the number of threads).
    n_clipped : int
        Pixels with a clipped channel.
    """
    flat = frame.reshape(-1, 3)
    n_cells = start.shape[0] - 1
    out = np.empty((n_cells, 3))
    clipped = np.zeros(n_cells, np.int64)
    for c in prange(n_cells):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        n = 0
        for p in range(start[c], start[c + 1]):
            q = pix[p]
            wgt = weight[p]
            a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
            n += (a >= clip_level) | (b >= clip_level) | (d >= clip_level)
            s0 += wgt * lut[a]
            s1 += wgt * lut[b]
            s2 += wgt * lut[d]
        out[c, 0] = s0
        out[c, 1] = s1
        out[c, 2] = s2
        clipped[c] = n
    return out, clipped.sum()


@kernel(parallel=True)
def accumulate_cells_f32(frame, pix, start, weight):
    """As :func:`accumulate_cells_u8` for a linear float32 frame (H, W, 3).

    Returns the sums and the number of pixels with a negative or non-finite channel.
    """
    flat = frame.reshape(-1, 3)
    n_cells = start.shape[0] - 1
    out = np.empty((n_cells, 3))
    bad = np.zeros(n_cells, np.int64)
    for c in prange(n_cells):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        n = 0
        for p in range(start[c], start[c + 1]):
            q = pix[p]
            wgt = weight[p]
            a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
            # Written so that NaN fails every comparison: a pixel is good only if all hold.
            if not (a >= 0 and b >= 0 and d >= 0 and a < np.inf and b < np.inf and d < np.inf):
                n += 1
            s0 += wgt * a
            s1 += wgt * b
            s2 += wgt * d
        out[c, 0] = s0
        out[c, 1] = s1
        out[c, 2] = s2
        bad[c] = n
    return out, bad.sum()


@kernel(nogil=True)
def accumulate_pixels_u8(frame, pix, cell, weight, n_cells, lut, clip_level):
    """:func:`accumulate_cells_u8` on one thread, the pixels in image order.

    The same sums, bit for bit (each cell's pixels in the same order), in 0.6 - 0.7 times
    the time of :func:`accumulate_cells_u8` on one thread (the frame is read front to
    back); on two threads that one is faster.

    Parameters
    ----------
    frame : (H, W, 3) uint8
    pix : (P,) int64
        Flat pixel indices (row * W + col), in image order (ascending).
    cell : (P,) int32
        The cell of each pixel, in ``0 .. n_cells - 1``.
    weight : (P,) float32
        Weight of each pixel (its solid angle).
    n_cells : int
    lut : (256,) float32
        sRGB code -> linear value.
    clip_level : int
        Codes at or above it count as clipped.

    Returns
    -------
    sums : (n_cells, 3) float64
        Each cell's sum runs over its pixels in the order given; ``weight * value`` is
        taken in float32, the sum in float64.
    n_clipped : int
        Pixels with a clipped channel.
    """
    flat = frame.reshape(-1, 3)
    out = np.zeros((n_cells, 3))
    n = 0
    for p in range(pix.shape[0]):
        q = pix[p]
        c = cell[p]
        wgt = weight[p]
        a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
        n += (a >= clip_level) | (b >= clip_level) | (d >= clip_level)
        out[c, 0] += wgt * lut[a]
        out[c, 1] += wgt * lut[b]
        out[c, 2] += wgt * lut[d]
    return out, n


@kernel(nogil=True)
def accumulate_pixels_f32(frame, pix, cell, weight, n_cells):
    """As :func:`accumulate_pixels_u8` for a linear float32 frame (H, W, 3).

    Returns the sums and the number of pixels with a negative or non-finite channel.
    """
    flat = frame.reshape(-1, 3)
    out = np.zeros((n_cells, 3))
    n = 0
    for p in range(pix.shape[0]):
        q = pix[p]
        c = cell[p]
        wgt = weight[p]
        a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
        # Written so that NaN fails every comparison: a pixel is good only if all hold.
        if not (a >= 0 and b >= 0 and d >= 0 and a < np.inf and b < np.inf and d < np.inf):
            n += 1
        out[c, 0] += wgt * a
        out[c, 1] += wgt * b
        out[c, 2] += wgt * d
    return out, n
