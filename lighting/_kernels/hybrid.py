"""The fast hybrid of ``lighting.sampling.hybrid_fast``: per-cell sums and luminance moments of
ball pixels (``accumulate_moments_*``), the split of each cell's power at a threshold
(:func:`split_region_sums`), and the moment cut of the excess into regions
(:func:`moment_cut_regions`).
"""

from __future__ import annotations

import numpy as np

from hullsplat.jit import kernel

# ---------------------------------------------------------------------------------------------
# The fast hybrid (``lighting.sampling.hybrid_fast``): per-cell sums and moments of ball
# pixels, the split at a threshold, and the moment cut of the excess.


@kernel
def _sat2(a):
    """(H+1, W+1) summed-area table of an (H, W) array."""
    h, w = a.shape
    s = np.zeros((h + 1, w + 1))
    for i in range(h):
        run = 0.0
        for j in range(w):
            run += a[i, j]
            s[i + 1, j + 1] = s[i, j + 1] + run
    return s


@kernel
def _spread(se, sx, sy, sz, r0, r1, c0, c1):
    """A rectangle's energy less the length of its moment (>= 0): what a point light at the
    energy centroid misses of the region's angular spread. Below 1e-12 of the energy (the
    rounding of one texel's own direction) it is 0."""
    e = se[r1, c1] - se[r0, c1] - se[r1, c0] + se[r0, c0]
    x = sx[r1, c1] - sx[r0, c1] - sx[r1, c0] + sx[r0, c0]
    y = sy[r1, c1] - sy[r0, c1] - sy[r1, c0] + sy[r0, c0]
    z = sz[r1, c1] - sz[r0, c1] - sz[r1, c0] + sz[r0, c0]
    v = e - np.sqrt(x * x + y * y + z * z)
    return v if v > 1e-12 * e else 0.0


@kernel
def _best_moment_cut(se, sx, sy, sz, r0, r1, c0, c1):
    """(cut, children's spread): the cut of [r0, r1) x [c0, c1) whose two halves have the
    least spread in all; cut > 0 is a row, < 0 minus a column, 0 none (a single texel).
    Rows are tried first and the first minimum kept."""
    best = np.inf
    cut = 0
    for s in range(r0 + 1, r1):
        v = _spread(se, sx, sy, sz, r0, s, c0, c1) + _spread(se, sx, sy, sz, s, r1, c0, c1)
        if v < best:
            best = v
            cut = s
    for s in range(c0 + 1, c1):
        v = _spread(se, sx, sy, sz, r0, r1, c0, s) + _spread(se, sx, sy, sz, r0, r1, s, c1)
        if v < best:
            best = v
            cut = -s
    return cut, best


@kernel
def moment_cut_regions(energy, moment, k):
    """Partition a lat-long map into at most ``k`` rectangles, splitting where the energy is
    most spread out.

    A region's *spread* is its energy less the length of its moment, ``E - |M|`` with
    ``E = sum e_t`` and ``M = sum m_t`` (``m_t = e_t d_t``, d_t the texel's direction): zero
    for energy in one direction, and what a point light at the region's energy centroid
    misses of it. The region of largest spread is split next, by the cut (across rows or
    columns, anywhere) that leaves the least spread in its two halves; splitting stops at
    ``k`` regions or when no region has any spread left (a region that holds one point
    source is not split again, however large; spreads below 1e-12 of the energy count as
    none).

    Parameters
    ----------
    energy : (H, W) float64
        Energy (luminance x solid angle) per texel, >= 0.
    moment : (H, W, 3) float64
        Its moment per texel: ``energy`` x the unit direction of the energy (or a sum of
        such vectors over sub-texel samples).
    k : int
        Most regions wanted, >= 1.

    Returns
    -------
    regions : (n, 4) int64
        Rows [r0, r1) and columns [c0, c1) of each region, 1 <= n <= k.
    """
    h, w = energy.shape
    se = _sat2(energy)
    sx = _sat2(moment[:, :, 0])
    sy = _sat2(moment[:, :, 1])
    sz = _sat2(moment[:, :, 2])
    regions = np.zeros((k, 4), np.int64)
    prio = np.zeros(k)
    cuts = np.zeros(k, np.int64)
    regions[0, 1] = h
    regions[0, 3] = w
    n = 1
    a, b = 0, 0
    while True:
        for q in (a, b):
            r0, r1, c0, c1 = regions[q, 0], regions[q, 1], regions[q, 2], regions[q, 3]
            cut, _ = _best_moment_cut(se, sx, sy, sz, r0, r1, c0, c1)
            cuts[q] = cut
            prio[q] = _spread(se, sx, sy, sz, r0, r1, c0, c1) if cut != 0 else -1.0
        if n >= k:
            break
        best = -1
        best_p = 0.0
        for q in range(n):
            if prio[q] > best_p:
                best_p = prio[q]
                best = q
        if best < 0:
            break
        r0, r1, c0, c1 = regions[best, 0], regions[best, 1], regions[best, 2], regions[best, 3]
        s = cuts[best]
        regions[n, 0], regions[n, 1], regions[n, 2], regions[n, 3] = r0, r1, c0, c1
        if s > 0:
            regions[best, 1] = s
            regions[n, 0] = s
        else:
            regions[best, 3] = -s
            regions[n, 2] = -s
        a, b = best, n
        n += 1
    return regions[:n]


@kernel(nogil=True)
def _add_moments(out, c, wa, wb, wd, dirs, p):
    """Add one pixel's weighted RGB and its luminance times its direction to cell ``c``."""
    y = np.float32(0.2126) * wa + np.float32(0.7152) * wb + np.float32(0.0722) * wd
    out[c, 0] += wa
    out[c, 1] += wb
    out[c, 2] += wd
    out[c, 3] += y * dirs[p, 0]
    out[c, 4] += y * dirs[p, 1]
    out[c, 5] += y * dirs[p, 2]


@kernel(nogil=True)
def accumulate_moments_f32(frame, pix, cell, weight, dirs, n_cells):
    """Per-cell sums of radiance x weight and of its luminance moment, pixels in order.

    ``sums[c, :3] = sum_p w_p L_p`` and ``sums[c, 3:] = sum_p w_p Y(L_p) d_p`` over the
    pixels p of cell c (Y the Rec. 709 luminance), in float64.

    Parameters
    ----------
    frame : (H, W, 3) float32
        Linear RGB (a probe frame, or a lat-long map whose texels are the "pixels").
    pix : (P,) int64
        Flat pixel indices (row * W + col), ascending (the frame is read front to back).
    cell : (P,) int32
        The cell of each pixel.
    weight : (P,) float32
        Each pixel's solid angle.
    dirs : (P, 3) float32
        Each pixel's unit direction.
    n_cells : int

    Returns
    -------
    sums : (n_cells, 6) float64
    n_bad : int
        Pixels with a negative or non-finite channel.
    """
    flat = frame.reshape(-1, 3)
    out = np.zeros((n_cells, 6))
    n = 0
    for p in range(pix.shape[0]):
        q = pix[p]
        c = cell[p]
        wgt = weight[p]
        a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
        if not (a >= 0 and b >= 0 and d >= 0 and a < np.inf and b < np.inf and d < np.inf):
            n += 1
        wa, wb, wd = wgt * a, wgt * b, wgt * d
        _add_moments(out, c, wa, wb, wd, dirs, p)
    return out, n


@kernel(nogil=True)
def accumulate_moments_u8(frame, pix, cell, weight, dirs, n_cells, lut, clip_level):
    """:func:`accumulate_moments_f32` for an 8-bit sRGB frame decoded through ``lut``
    ((256,) float32); returns the sums and the number of pixels with a channel at or
    above ``clip_level``."""
    flat = frame.reshape(-1, 3)
    out = np.zeros((n_cells, 6))
    n = 0
    for p in range(pix.shape[0]):
        q = pix[p]
        c = cell[p]
        wgt = weight[p]
        ia, ib, idd = flat[q, 0], flat[q, 1], flat[q, 2]
        n += (ia >= clip_level) | (ib >= clip_level) | (idd >= clip_level)
        wa, wb, wd = wgt * lut[ia], wgt * lut[ib], wgt * lut[idd]
        _add_moments(out, c, wa, wb, wd, dirs, p)
    return out, n


@kernel(nogil=True)
def split_region_sums(power, moment, omega, tau, k):
    """The fast hybrid's split and its lights, on an H x W grid of cells.

    Every cell's luminance radiance ``Y = lum(power) / omega`` above ``tau`` goes to the
    excess (``power x (1 - tau / Y)``, its moment scaled alike), the rest to the residual;
    the excess is partitioned by :func:`moment_cut_regions` and each region's excess summed.

    Parameters
    ----------
    power : (H, W, 3) float64
        Radiance x solid angle per cell, RGB.
    moment : (H, W, 3) float64
        Luminance x solid angle x direction per cell.
    omega : (H, W) float64
        Solid angle of each cell.
    tau : float
        Threshold (luminance radiance), > 0.
    k : int

    Returns
    -------
    colors : (n, 3) float64
        Each region's excess power.
    moments : (n, 3) float64
        Each region's excess moment (its light points along it).
    residual : (H, W, 3) float64
        Power left in each cell.
    """
    h, w = omega.shape
    e = np.zeros((h, w))
    m = np.zeros((h, w, 3))
    xs = np.zeros((h, w, 3))
    residual = power.copy()
    for i in range(h):
        for j in range(w):
            y = 0.2126 * power[i, j, 0] + 0.7152 * power[i, j, 1] + 0.0722 * power[i, j, 2]
            if y > tau * omega[i, j]:
                s = 1.0 - tau * omega[i, j] / y
                for c in range(3):
                    xs[i, j, c] = s * power[i, j, c]
                    residual[i, j, c] -= xs[i, j, c]
                    m[i, j, c] = s * moment[i, j, c]
                e[i, j] = s * y
    regions = moment_cut_regions(e, m, k)
    n = regions.shape[0]
    colors = np.zeros((n, 3))
    moments = np.zeros((n, 3))
    for q in range(n):
        for i in range(regions[q, 0], regions[q, 1]):
            for j in range(regions[q, 2], regions[q, 3]):
                for c in range(3):
                    colors[q, c] += xs[i, j, c]
                    moments[q, c] += m[i, j, c]
    return colors, moments, residual
