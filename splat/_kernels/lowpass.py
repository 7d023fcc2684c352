"""Depth low-pass stage (``splat.lowpass``): the check of a depth map's values inside its mask
(:func:`depth_stats`), the masked median (:func:`masked_median_at`) and the point-symmetric
bilateral mean (:func:`symmetric_bilateral`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _FM


@kernel(parallel=True)
def depth_stats(depth, mask):
    """Check the depths inside ``mask``: counts of bad values, and the range of the good ones.

    Parameters
    ----------
    depth : (H, W) float32
    mask : (H, W) bool

    Returns
    -------
    n_nonfinite, n_nonpositive, n_valid : int
    zmin, zmax : float
        Range of the finite, positive depths (inf, -inf when there are none).
    """
    h, w = depth.shape
    stats = np.zeros((h, 3), np.int64)
    lo = np.full(h, np.inf)
    hi = np.full(h, -np.inf)
    for i in prange(h):
        a = 0
        b = 0
        c = 0
        zl = np.inf
        zh = -np.inf
        for j in range(w):
            if mask[i, j]:
                z = depth[i, j]
                if not np.isfinite(z):
                    a += 1
                elif z <= 0:
                    b += 1
                else:
                    c += 1
                    zl = min(zl, z)
                    zh = max(zh, z)
        stats[i, 0] = a
        stats[i, 1] = b
        stats[i, 2] = c
        lo[i] = zl
        hi[i] = zh
    return stats[:, 0].sum(), stats[:, 1].sum(), stats[:, 2].sum(), lo.min(), hi.max()


@kernel(parallel=True)
def masked_median_at(depth, mask, where, radius, out):
    """Median of the in-mask depths of the (2 radius + 1)^2 window, at the pixels of ``where``.

    Even counts take the mean of the two middle values. Pixels of ``where`` outside ``mask``
    are left untouched, so are all pixels not in ``where``.

    Parameters
    ----------
    depth : (H, W) float32
    mask, where : (H, W) bool
    radius : int
    out : (H, W) float32, written in place.
    """
    h, w = depth.shape
    k = 2 * radius + 1
    for i in prange(h):
        buf = np.empty(k * k, np.float32)
        for j in range(w):
            if not (where[i, j] and mask[i, j]):
                continue
            n = 0
            for ii in range(max(i - radius, 0), min(i + radius + 1, h)):
                for jj in range(max(j - radius, 0), min(j + radius + 1, w)):
                    if mask[ii, jj]:
                        # insertion into the sorted prefix buf[:n]
                        v = depth[ii, jj]
                        q = n
                        while q > 0 and buf[q - 1] > v:
                            buf[q] = buf[q - 1]
                            q -= 1
                        buf[q] = v
                        n += 1
            if n % 2 == 1:
                out[i, j] = buf[n // 2]
            else:
                out[i, j] = np.float32(0.5) * (buf[n // 2 - 1] + buf[n // 2])


@kernel(inline="always", fastmath=_FM)
def _pair_term(depth, mask, ip, jp, im, jm, z0, ws, inv_r):
    """The pair's weight and its weighted ``dz+ + dz-``; (0, 0) unless both pixels are inside."""
    if not (mask[ip, jp] and mask[im, jm]):
        return np.float32(0.0), np.float32(0.0)
    dp = depth[ip, jp] - z0
    dm = depth[im, jm] - z0
    wt = ws * np.float32(math.exp(-(dp * dp + dm * dm) * inv_r))
    return wt, wt * (dp + dm)


# serial=False: compiled without numba's parallel passes it ran slower on one thread
# (a demo frame: 5.8 against 1.2 ms; hullsplat.jit)
@kernel(parallel=True, fastmath=_FM, serial=False)
def symmetric_bilateral(depth, mask, radius, sigma_space, sigma_depth, out):
    """Bilateral mean over pairs of opposite neighbours, both inside the mask.

    Pixel (i, j) averages itself (weight 1) with every pair (i + di, j + dj), (i - di,
    j - dj) of the (2 radius + 1)^2 window whose two pixels lie in ``mask``, each pair
    weighted ``exp(-(di^2 + dj^2) / (2 sigma_space^2) - (dz+^2 + dz-^2) / (2 sigma_depth^2))``
    (dz: the two depths less the centre's). The pairs are point-symmetric, so a plane comes
    out unchanged wherever the window is cut by the silhouette. Float32 sums of the depth
    differences (a few millimetres each: their rounding is far below the output's).

    Parameters
    ----------
    depth : (H, W) float32, metres (read inside ``mask`` only)
    mask : (H, W) bool
    radius : int; sigma_space : float, pixels; sigma_depth : float, metres
    out : (H, W) float32, written at the pixels of ``mask`` (the others are left untouched)
    """
    h, w = depth.shape
    inv_r = np.float32(1.0 / (2.0 * sigma_depth * sigma_depth))
    # the spatial weight of offset (di, dj), di >= 0
    ws = np.empty((radius + 1, 2 * radius + 1), np.float32)
    for di in range(radius + 1):
        for dj in range(-radius, radius + 1):
            ws[di, dj + radius] = math.exp(-(di * di + dj * dj) / (2.0 * sigma_space**2))
    for i in prange(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            z0 = depth[i, j]
            num = np.float32(0.0)  # sum of weight * (dz+ + dz-)
            den = np.float32(0.0)  # sum of the pairs' weights
            inside = radius <= i < h - radius and radius <= j < w - radius
            for di in range(0, radius + 1):
                for dj in range(-radius, radius + 1):
                    if di == 0 and dj <= 0:
                        continue  # each pair once
                    ip, jp, im, jm = i + di, j + dj, i - di, j - dj
                    if not inside and (ip >= h or im < 0 or jp < 0 or jp >= w or jm < 0 or jm >= w):
                        continue
                    wt, t = _pair_term(depth, mask, ip, jp, im, jm, z0, ws[di, dj + radius], inv_r)
                    num += t
                    den += wt
            out[i, j] = z0 + num / (np.float32(1.0) + np.float32(2.0) * den)
